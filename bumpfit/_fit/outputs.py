"""Writing a fit's results into an output folder (every file atomically)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._base.files import write_csv, write_exr, write_json, write_png


def write_fit_outputs(out, result, normals, *, targets=None, true_height=None, wrap_u=True, caption=None,
                      renders=True):
    """Every output of a fit; with ``targets`` (the target images, in the order of the
    renders) also report.png, with the height error maps when ``true_height`` is given and
    ``caption`` under its title. ``renders``: also each image's fit as fit_NNN.exr / .png."""
    out = Path(out)
    written = []
    write_exr(out / "height.exr", result.height.astype(np.float32))
    write_exr(out / "normals.exr", normals.astype(np.float32))
    write_png(out / "observed.png", result.observed.astype(np.float32), linear=False)
    written += ["height.exr", "normals.exr", "observed.png"]
    if renders:
        for k, img in enumerate(result.renders):
            write_exr(out / f"fit_{k:03d}.exr", img)
            write_png(out / f"fit_{k:03d}.png", img)
        written.append(f"fit_000..{len(result.renders) - 1:03d}.exr/.png")
    write_csv(out / "log.csv", result.log)
    write_json(out / "metrics.json", result.metrics)
    written += ["log.csv", "metrics.json"]
    if targets is not None:
        from .fit_report import fit_report
        fit_report(out / "report.png", result, targets, true_height=true_height, wrap_u=wrap_u, caption=caption)
        written.append("report.png")
    return written
