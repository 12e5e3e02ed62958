"""Photometric stereo on the bunny sets (../shared/data/bunny-ps, when present): mean angular
error of `bumpfit fit-ps` for each shading-offset model and light count, beside Woodham least
squares on the same lights, and where the remaining error sits (silhouette rim, creases, rest).

    .venv/bin/python experiments/ps_study.py --out out/ps_study
"""

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

SETS = ("lambert_noshadowPNG", "lambertPNG", "specularPNG")
COUNTS = (3, 4, 6, 12, 25, 50)


def subset(data, idx):
    return replace(data, radiance=data.radiance[idx], lights=data.lights[idx], names=[data.names[k] for k in idx])


def error_regions(data, error_map, rim_px=2, crease_deg=20.0):
    """Pixels within rim_px of the mask's edge; pixels whose true normal turns by more than
    crease_deg to a neighbour (occluding contours inside the object); the rest."""
    from scipy import ndimage
    from bumpfit._scene.normals import angular_errors_deg
    m = data.mask
    gt = data.normal_gt
    turn = np.zeros(m.shape)
    for axis in (0, 1):
        for shift in (1, -1):
            turn = np.maximum(turn, angular_errors_deg(gt, np.roll(gt, shift, axis=axis)))
    rim = m & (ndimage.distance_transform_edt(m) <= rim_px)
    crease = m & ~rim & (turn > crease_deg)
    total = error_map[m].sum()
    rows = []
    for name, sel in (("rim", rim), ("crease", crease), ("rest", m & ~rim & ~crease)):
        rows.append({"region": name, "pixel_share": sel.sum() / m.sum(), "error_share": error_map[sel].sum() / total,
                     "mean_deg": float(error_map[sel].mean())})
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared/data/bunny-ps"))
    ap.add_argument("--out", default="out/ps_study")
    args = ap.parse_args()
    from bumpfit._base.files import write_csv
    from bumpfit._capture.ps import PSConfig, fit_ps, load_diligent, select_lights
    data_dir = Path(args.data)
    if not data_dir.is_dir():
        raise SystemExit(f"no bunny-ps data at {data_dir} (pass --data)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, regions = [], []
    for name in SETS:
        full = load_diligent(data_dir / name, progress=False)
        for count in COUNTS:
            data = subset(full, select_lights(str(count), len(full.names)))
            for offset in ("none", "global", "pixel"):
                t = time.perf_counter()
                r = fit_ps(data, PSConfig(offset=offset), progress=False)
                m = r["metrics"]
                rows.append({"set": name, "lights": count, "offset": offset, "mae_deg": m["normal_mae_deg"],
                             "median_deg": m["normal_median_deg"], "height_normal_mae_deg": m["height_normal_mae_deg"], "woodham_mae_deg": m["baseline_l2_mae_deg"],
                             "shading_offset": m["shading_offset"], "seconds": time.perf_counter() - t})
                print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rows[-1].items()),
                      flush=True)
                if count == len(full.names) and offset == "global":
                    for reg in error_regions(data, r["error_map"]):
                        regions.append({"set": name, **reg})
    write_csv(out / "lights.csv", rows)
    write_csv(out / "regions.csv", regions)
    for reg in regions:
        print(f"{reg['set']:20s} {reg['region']:7s} {100 * reg['pixel_share']:5.1f}% of pixels "
              f"{100 * reg['error_share']:5.1f}% of error, mean {reg['mean_deg']:.3f} deg")
    print(f"wrote {out}/lights.csv, {out}/regions.csv")


if __name__ == "__main__":
    main()
