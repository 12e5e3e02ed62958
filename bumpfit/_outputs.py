"""Writing a fit's results into an output folder (every file atomically)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ._errors import BumpfitError
from ._io import write_csv, write_exr, write_json, write_png


# atomic_path's temporaries: ".<final name>.<8 random characters><suffix>"
_TEMPORARY = re.compile(r"^\.[^/]+\.[a-z0-9_]{8}\.(npz|exr|png|json|csv|gif)$")


def prepare_out_dir(out, force: bool, resume: bool) -> Path:
    """Create ``out``; refuse an existing one unless --force (or --resume, which needs it)."""
    out = Path(out)
    if resume:
        if not out.is_dir():
            raise BumpfitError(f"--resume needs the earlier run's folder, and {out} does not exist")
        for stale in out.iterdir():       # temporaries of writes that a kill interrupted
            if _TEMPORARY.match(stale.name):
                stale.unlink(missing_ok=True)
        return out
    if out.exists() and not force:
        raise BumpfitError(f"{out} exists; pass --force to write into it (or --resume to continue a fit)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BumpfitError(f"cannot create {out}: {e.strerror or e}") from None
    probe = out / ".bumpfit-write-test"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise BumpfitError(f"{out} is not writable: {e.strerror or e}") from None
    return out


def write_fit_outputs(out, result, normals):
    out = Path(out)
    written = []
    write_exr(out / "height.exr", result.height.astype(np.float32))
    write_exr(out / "normals.exr", normals.astype(np.float32))
    write_png(out / "observed.png", result.observed.astype(np.float32), linear=False)
    written += ["height.exr", "normals.exr", "observed.png"]
    for k, img in enumerate(result.renders):
        write_exr(out / f"fit_{k:03d}.exr", img)
        write_png(out / f"fit_{k:03d}.png", img)
    written.append(f"fit_000..{len(result.renders) - 1:03d}.exr/.png")
    write_csv(out / "log.csv", result.log)
    write_json(out / "metrics.json", result.metrics)
    written += ["log.csv", "metrics.json"]
    return written
