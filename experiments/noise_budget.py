"""What limits a fit on path-traced targets: their noise, or what the shader gets wrong?

Takes a targets folder rendered by Mitsuba with bumpfit's own BSDF (material stated, true height
given), renders its noise-free twin with the shader (same scene, lights, cameras and room, the
true height, 4 x 4 sub-samples a pixel), and splits Mitsuba's images into twin + shared part +
noise, per view:

    mitsuba_k = twin_k + s_v + e_k,  s_v = mean over the view's images of (mitsuba - twin)

s_v is what the view's images share (the room's model error and the mean of their noise); e_k
is each image's own noise (and the moving light's model error, small: README's forward table).
Then it fits, with `bumpfit fit --targets` and the given options, each of

    twin            the shader's own targets: what the fit reaches without noise
    twin + shared   the shared part alone
    twin + noise    each image's own deviation alone (scaled by sqrt(n / (n - 1)), its variance)
    twin + gauss    white Gaussian noise of the same per-pixel variance, each channel apart
    mitsuba         the targets as they are

and prints one row each. If `twin + noise` errs like `mitsuba` and `twin` far less, the noise
of the targets, not the shader's model, is what the fit cannot get past.

    .venv/bin/python experiments/noise_budget.py TARGETS --out /tmp/budget [-- FIT OPTIONS]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np


VARIANTS = ("twin", "twin + shared", "twin + noise", "twin + gauss", "mitsuba")


def twin_images(t):
    """The shader's noise-free images of the targets' manifest, at the true height, and per image
    the mask of the pixels whose centre sees the surface."""
    from bumpfit._base.backend import array_namespace
    from bumpfit._render.backends import render_scene
    from bumpfit._render.shader import trace
    from bumpfit._scene.height import HeightField
    T = array_namespace()
    height = HeightField(np.asarray(t.true_height, np.float64) / t.height_scale, t.height_scale)
    out, masks = [], []
    for k, light in enumerate(t.lights):
        scene = replace(t.scene, height=height, lights=[light])
        if t.cameras and t.cameras[k] is not None:
            scene = replace(scene, camera=t.cameras[k])
        if t.env_rotations and t.env_rotations[k] is not None:
            scene = replace(scene, environment=scene.environment.with_frame(to_world=t.env_rotations[k]))
        out.append(render_scene(scene, backend="shader", normal_model=t.normal_model, scheme=t.scheme, spp=16))
        cam = scene.camera
        masks.append(np.array(trace(scene, T, 1).hit, bool).reshape(cam.height, cam.width))
    return out, masks


def variants(t, twin, masks, seed=0):
    from bumpfit._fit.bootstrap import own_residuals, view_groups, view_means
    groups = view_groups(t.views, t.cameras, len(t.images))
    mits = [np.asarray(m, np.float64) for m in t.images]
    noise = own_residuals(mits, twin, groups)          # each image's own deviation, to one image's variance
    shared = view_means([m - s for m, s in zip(mits, twin)], groups)
    moving = [s - m for s, m in zip(twin, view_means(twin, groups))]   # the moving light's part of an image
    var = np.mean([e ** 2 for e in noise], axis=0)
    rng = np.random.default_rng(seed)

    def rms_over_mean(parts):     # over the surface's pixels, against the targets' mean there
        return float(np.sqrt(np.mean([(p[m] ** 2).mean() for p, m in zip(parts, masks)])) /
                     np.mean([x[m].mean() for x, m in zip(mits, masks)]))
    return {"twin": twin,
            "twin + shared": [s + d for s, d in zip(twin, shared)],
            "twin + noise": [s + e for s, e in zip(twin, noise)],
            "twin + gauss": [s + rng.standard_normal(s.shape) * np.sqrt(var) for s in twin],
            "mitsuba": mits}, {
        "noise_rms_over_mean": rms_over_mean(noise), "shared_rms_over_mean": rms_over_mean(shared),
        "moving_light_rms_over_mean": rms_over_mean(moving)}


def write_variant(src: Path, dst: Path, images, files):
    from bumpfit._base.files import write_exr
    shutil.copytree(src, dst)
    for name, img in zip(files, images):
        write_exr(dst / name, np.asarray(img, np.float32))
        (dst / name).with_suffix(".png").unlink(missing_ok=True)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    extra = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("targets", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="a new folder for the variants and their fits")
    ap.add_argument("--only", default=None, help="comma-separated variant names to fit (default: all)")
    args = ap.parse_args(argv)
    from bumpfit._base.backend import init
    from bumpfit._base.errors import BumpfitError
    init()
    from bumpfit._fit.targets import load_targets
    try:
        t = load_targets(args.targets)
        if not t.material_known or t.true_height is None:
            raise BumpfitError("the targets must state their material and give the true height")
        if args.out.exists():
            raise BumpfitError(f"{args.out} exists: give a new folder")
    except BumpfitError as e:
        sys.exit(f"noise_budget: {e}")
    wanted = set(args.only.split(",")) if args.only else set(VARIANTS)
    if wanted - set(VARIANTS):
        sys.exit(f"noise_budget: unknown variant(s) {', '.join(sorted(wanted - set(VARIANTS)))}; "
                 f"choose from {', '.join(VARIANTS)}")
    files = [json.loads((args.targets / "manifest.json").read_text())["images"][k]["file"] for k in range(len(t.images))]
    sets, levels = variants(t, *twin_images(t))
    print("over the surface's pixels, rms / their mean: per-image noise {noise_rms_over_mean:.4f}, shared part "
          "{shared_rms_over_mean:.4f}, the moving light's part of an image (noise-free) {moving_light_rms_over_mean:.4f}"
          .format(**levels), flush=True)
    rows = []
    for name, images in sets.items():
        if name not in wanted:
            continue
        slug = name.replace(" + ", "_")
        folder, fit_out = args.out / slug, args.out / f"fit_{slug}"
        args.out.mkdir(parents=True, exist_ok=True)
        write_variant(args.targets, folder, images, files)
        cmd = [str(Path(sys.executable).with_name("bumpfit")), "fit", "--targets", str(folder), "--out", str(fit_out),
               "--no-progress", *extra]
        if subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode != 0:
            sys.exit(f"noise_budget: the fit of {name!r} failed (its command: {' '.join(cmd)})")
        m = json.loads((fit_out / "metrics.json").read_text())
        rows.append({"variant": name, "height_rel_rmse": m["height_rel_rmse"], "normal_mae_deg": m["normal_mae_deg"],
                     "final_loss": m["final_loss"], "fit_seconds": m.get("seconds")})
        print(f"| {name} | {m['height_rel_rmse']:.3f} | {m['normal_mae_deg']:.3f} deg | {m['final_loss']:.3g} |",
              flush=True)
    (args.out / "budget.json").write_text(json.dumps({"targets": str(args.targets), "fit_options": extra,
                                                     **levels, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
