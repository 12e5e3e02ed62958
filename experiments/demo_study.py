"""Where the demo's height error comes from, and what the fit's knobs buy on it.

Renders the demo's photographs once (Mitsuba, as `bumpfit demo` does; cached under --cache),
then runs the demo's fit with overrides of its FitConfig, one variant per --variant, and
reports per variant: height error, normal error, final loss, fit time, and the height error
split into a low-pass part (a Gaussian of --lowpass texels) and the rest. ``--at-truth`` adds
the loss at the true height with the material fitted to it (the height held): if the fit's
loss is below it, the remaining error is what the photographs' noise and the model's mismatch
allow, not the optimiser's shortfall. ``--bootstrap N`` adds the photographs' noise's own share
(the fit's wild bootstrap, as ``bumpfit fit --bootstrap``).

    .venv/bin/python experiments/demo_study.py --cache /tmp/demo_cache --at-truth \
        --variant base --variant huber_delta=0.02 --variant "rings=[-25,5,35],lr_decay=false"
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def parse_variant(text):
    """'name' or 'key=value,key=value' (FitConfig fields; 'spp', 'seed', 'lights', 'rings', 'sampler' go to the photographs)."""
    if text == "base":
        return {}
    out, items, depth, start = {}, [], 0, 0
    for i, ch in enumerate(text + ","):          # split at the commas outside brackets
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
    for item in items:
        key, value = item.split("=")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def demo_problem(seed, spp, cache, envmap=None, lights=None, rings=None, sampler=None):
    from bumpfit._base.backend import array_namespace
    from bumpfit._study.demo import DemoConfig, demo_plan, photographs
    T = array_namespace()
    cfg = replace(DemoConfig(), spp=spp, lights=lights or DemoConfig.lights, rings=tuple(rings or DemoConfig.rings),
                  sampler=sampler or DemoConfig.sampler)
    env, emitter, _, scene, shots = demo_plan(cfg, seed, envmap, T)
    # the cache's name carries the whole plan: a changed default must not reuse other photographs
    plan = f"{cfg.views}v{cfg.lights}l-rings{'_'.join(f'{r:g}' for r in cfg.rings)}"
    sampled = "" if cfg.sampler == "independent" else f"-{cfg.sampler}"
    name = f"seed{seed}-spp{spp}{sampled}-{Path(envmap).stem if envmap else 'sunsky'}-{plan}.npz"
    path = Path(cache) / name
    if path.exists():
        targets = list(np.load(path)["targets"])
    else:
        targets = photographs(scene, shots, cfg.spp, seed, True, "photographs", emitter, cfg.sampler)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, targets=np.stack(targets))
    return cfg, env, scene, shots, targets, T


def fit_config(cfg, **overrides):
    """The demo's FitConfig with overrides ('env.KEY' for its EnvLightingOptions)."""
    from bumpfit._study.demo import demo_fit_config
    base = demo_fit_config(cfg)
    env_keys = {k[4:]: v for k, v in overrides.items() if k.startswith("env.")}
    rest = {k: v for k, v in overrides.items() if not k.startswith("env.")}
    if "schedule" in rest:
        rest["schedule"] = tuple(tuple(s) for s in rest["schedule"])
    if "env_blur" in rest:
        rest["env_blur"] = tuple(rest["env_blur"])
    return replace(base, env=replace(base.env, **env_keys), **rest)


def noise_share(scene_start, shots, targets, truth, cfg, env, fcfg, result, draws, T):
    """`bumpfit fit --bootstrap`'s wild bootstrap on the demo's fit: what the photographs'
    noise alone moves (median height RMSE / spread and normal MAE of the refits)."""
    from bumpfit._fit.bootstrap import bootstrap
    from bumpfit._fit.targets import Targets
    targets = Targets(scene=scene_start, lights=[s.light for s in shots], images=list(targets),
                      angles=[s.light_deg for s in shots], height_shape=truth.shape, height_scale=cfg.amplitude,
                      normal_model=fcfg.normal_model, scheme=fcfg.scheme, true_height=truth, folder=None,
                      cameras=[s.camera for s in shots], env_rotations=[s.env_rotation @ env.rotation for s in shots],
                      views=[s.view for s in shots])
    b = bootstrap(targets, fcfg, result, draws, progress=False, T=T).summary()
    return {k: b[k] for k in ("draws", "height_rel_rmse", "normal_mae_deg")}


def run_variant(name, overrides, cache, lowpass, seed0, spp0, envmap, bootstrap_draws=0):
    from bumpfit._fit.metrics import height_error_by_scale
    from bumpfit._study.demo import fit_photographs
    seed, spp, lights = overrides.pop("seed", seed0), overrides.pop("spp", spp0), overrides.pop("lights", None)
    cfg, env, scene, shots, targets, T = demo_problem(seed, spp, cache, envmap, lights, overrides.pop("rings", None),
                                                      overrides.pop("sampler", None))
    fcfg = fit_config(cfg, **overrides)
    truth = scene.height.numpy() * cfg.amplitude
    t0 = time.perf_counter()
    start, result = fit_photographs(scene, env, shots, targets, truth, cfg, fcfg, T, progress=False)
    seconds = time.perf_counter() - t0
    m = result.metrics
    row = {"variant": name, "seed": seed, "spp": spp, "height_rel_rmse": m["height_rel_rmse"],
           "normal_mae_deg": m["normal_mae_deg"], "observed_fraction": m["observed_fraction"],
           "final_loss": m["final_loss"], "fit_seconds": seconds,
           "error_split": dict(total=m["height_rel_rmse"], **height_error_by_scale(result.height, truth, result.observed, lowpass)),
           "bands": [(b["band_deg"], round(b["height_rel_rmse"] or -1, 3)) for b in m["latitude_bands"]],
           "trace": [(r["iteration"], r["height_rel_rmse"]) for r in result.log if r.get("height_rel_rmse") is not None][::4]}
    if bootstrap_draws:
        row["bootstrap"] = noise_share(start, shots, targets, truth, cfg, env, fcfg, result, bootstrap_draws, T)
    return row, (cfg, env, scene, shots, targets, T, fcfg, truth)


def loss_at_truth(problem_parts, iterations=150):
    """The loss with the height held at the truth and the material fitted to it (Adam on the
    material alone: the height's step is ~0)."""
    from bumpfit._study.demo import fit_photographs
    cfg, env, scene, shots, targets, T, fcfg, truth = problem_parts
    held = replace(fcfg, iterations=iterations, polish_iterations=0, material_warmup=iterations,
                   lr=1e-9, material_lr_scale=fcfg.lr * fcfg.material_lr_scale / 1e-9)
    _, r = fit_photographs(scene, env, shots, targets, truth, cfg, held, T, progress=False, start_height=truth)
    return {"loss_at_truth": r.metrics["final_loss"], "height_rel_rmse_held": r.metrics["height_rel_rmse"]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default="/tmp/demo_cache")
    ap.add_argument("--variant", action="append", default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--spp", type=int, default=None, help="the photographs' samples per pixel (default: the demo's)")
    ap.add_argument("--envmap", default=None)
    ap.add_argument("--lowpass", type=float, default=4.0, help="the low-pass Gaussian's sigma, texels")
    ap.add_argument("--at-truth", action="store_true")
    ap.add_argument("--bootstrap", type=int, default=0, metavar="N",
                    help="after each variant's fit, N wild-bootstrap refits (bumpfit fit --bootstrap): the noise's share")
    ap.add_argument("--out", default=None, help="append each row to this JSON-lines file")
    args = ap.parse_args()
    if args.spp is None:
        from bumpfit._study.demo import SPP_CHOICES
        args.spp = SPP_CHOICES[0]          # the demo's choice under the sky (it measures the room's noise; this does not)
    from bumpfit._base.backend import init
    init("cpu", None)
    parts = None
    for text in args.variant or ["base"]:
        row, parts = run_variant(text, parse_variant(text), args.cache, args.lowpass, args.seed, args.spp, args.envmap,
                                 bootstrap_draws=args.bootstrap)
        print(json.dumps(row), flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")
    if args.at_truth and parts is not None:
        print(json.dumps(loss_at_truth(parts)), flush=True)


if __name__ == "__main__":
    main()
