"""Issue 4's bar, in one run: the dimpled sphere (64 x 128 height map, 8 light positions,
128 x 128 images), recovered from flat by bumpfit's default fit, against Mitsuba's recipe
(built-in bumpmap, direct integrator at 4 spp, Adam), on noise-free shader targets and on
Mitsuba-rendered targets.

    .venv/bin/python experiments/fit_bar.py --out out/fit_bar
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/fit_bar")
    ap.add_argument("--iterations", type=int, default=1500)
    ap.add_argument("--recipe-iterations", type=int, default=200)
    ap.add_argument("--target-spp", type=int, default=256)
    args = ap.parse_args()
    import bumpfit as bf
    bf.init()
    from bumpfit._study.baselines import mitsuba_recipe
    from bumpfit._fit.metrics import height_metrics, normal_mae_deg, texel_normals
    from bumpfit._scene.normals import angular_errors_deg
    from bumpfit._fit.observe import observed_mask
    from bumpfit._study.report import fit_report
    from bumpfit._render.shader import trace
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    T = bf.array_namespace()
    D = bf.orange_peel(64, 128, seed=0)
    scale = 0.01
    truth = D * scale
    lights = [bf.rotating_light(a, elevation_deg=20) for a in np.arange(8) * 45.0]
    scene = bf.Scene(surface=bf.Sphere(), height=bf.HeightField(D, scale=scale), material=bf.Material(albedo=(0.8, 0.8, 0.8)),
                     lights=lights, camera=bf.Camera(width=128, height=128))
    flat = replace(scene, height=None)
    mask, _ = observed_mask(trace(scene, T, 1), lights, D.shape, True, None, T)
    shader_targets = [bf.to_numpy(i, scene.camera) for i in bf.render(scene, supersample=4, T=T)]
    t0 = time.perf_counter()
    mitsuba_targets = bf.render_mitsuba(scene, spp=args.target_spp)
    print(f"Mitsuba targets at {args.target_spp} spp: {time.perf_counter() - t0:.1f} s")
    results = {"machine": "2-core AMD EPYC (llvm_ad_rgb)", "date": time.strftime("%Y-%m-%d"),
               "observed_fraction": float(mask.mean()), "config": vars(args)}
    n_true = texel_normals(scene, truth, "tangent", "bilinear", T)

    def evaluate(h):
        m = height_metrics(h, truth, mask)
        m["normal_mae_deg"] = normal_mae_deg(texel_normals(scene, h, "tangent", "bilinear", T), n_true, mask)
        return m

    for name, targets in (("shader_targets", shader_targets), ("mitsuba_targets", mitsuba_targets)):
        cfg = bf.FitConfig(iterations=args.iterations, schedule=((64, 128),), supersample=4)
        r = bf.fit(flat, lights, targets, scale, cfg, truth=truth, T=T)
        m = dict(r.metrics)
        m["seconds_per_iteration"] = m["seconds"] / m["iterations"]
        m["trace"] = [(row["seconds"], row["height_rel_rmse"]) for row in r.log if row.get("height_rel_rmse") is not None]
        results[f"bumpfit_{name}"] = m
        print(f"bumpfit on {name}: height_rel_rmse {m['height_rel_rmse']:.4f}, normal_mae_deg "
              f"{m['normal_mae_deg']:.4f}, {m['seconds']:.1f} s ({1000 * m['seconds_per_iteration']:.1f} ms/it)")
        nerr = angular_errors_deg(texel_normals(scene, r.height, "tangent", "bilinear", T), n_true)
        fit_report(out / f"bumpfit_{name}.png", targets, r.renders, [0, 45, 90, 135, 180, 225, 270, 315][:len(targets)],
                   truth, r.height, r.observed, nerr, r.log, {k: v for k, v in m.items() if k != "trace"},
                   f"bumpfit default fit on {name.replace('_', ' ')}")
        h, log = mitsuba_recipe(flat, lights, targets, D.shape, scale, iterations=args.recipe_iterations, T=T,
                                on_iteration=lambda it, s, h: evaluate(h) if (it + 1) % 10 == 0 else None)
        mr = evaluate(h)
        mr.update(seconds=log[-1]["seconds"], seconds_per_iteration=log[-1]["seconds"] / len(log),
                  iterations=len(log), trace=[(row["seconds"], row["height_rel_rmse"]) for row in log if "height_rel_rmse" in row])
        results[f"recipe_{name}"] = mr
        print(f"Mitsuba recipe on {name}: height_rel_rmse {mr['height_rel_rmse']:.4f}, normal_mae_deg "
              f"{mr['normal_mae_deg']:.4f}, {mr['seconds']:.1f} s ({1000 * mr['seconds_per_iteration']:.1f} ms/it)")
    (out / "fit_bar.json").write_text(json.dumps(results, indent=2))
    print(f"wrote {out}/fit_bar.json and the report figures")


if __name__ == "__main__":
    main()
