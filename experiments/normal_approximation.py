"""How small must d be? The tangent-plane approximation (and the lecture's formula, every
derivative scheme and the normalization cube map) against the exact normal, beside the derived
law. The same sweep as `bumpfit validate-normals`.

    .venv/bin/python experiments/normal_approximation.py --out out/normals [--quick]
"""

import argparse
from pathlib import Path


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/normals")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    import bumpfit
    bumpfit.init()
    from bumpfit._study.validate import validate_normals
    Path(args.out).mkdir(parents=True, exist_ok=True)
    s = validate_normals(args.out, quick=args.quick)
    print({k: v for k, v in s.items() if k in ("law_check", "auto")})


if __name__ == "__main__":
    main()
