"""Forward accuracy of the shader's environment lighting against Mitsuba's path tracer.

The orange (its dimpled peel, radius 1) under each probe (the embedded default sky, a baked
`sunsky`, ../shared/data/probes/hall.exr when present, a synthetic probe with one small bright
spot), for Lambert only, Lambert + the glossy lobe, and the glossy material with the point light
on. Mitsuba renders the same scene with bumpfit's BSDF plugin (so both model the same BRDF) and
the `path` integrator at max_depth 2 (direct light: the convex sphere has no interreflection),
with two seeds for its own noise level. The error is mean |shader - Mitsuba| / mean(Mitsuba)
over the pixels wholly on the sphere.

    .venv/bin/python experiments/env_forward.py --out out/env_forward [--spp 2048] [--res 160]

Each case is compared with three shader variants of the sky's glossy term (sampled, the
default; prefiltered; a 64-direction quadrature). Writes table.csv, table.md and one shader /
Mitsuba / |difference| x 10 triplet PNG per case (first variant).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

PROBE_FILE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "probes" / "hall.exr"


def spot_probe(height=128, width=256, ratio=1e4):
    """A smooth sky gradient with one small bright spot ``ratio`` times the sky's mean."""
    from bumpfit._scene.environment import latlong_directions
    d = latlong_directions(height, width)
    y = d[..., 1:2]
    sky = 0.2 + 0.6 * np.clip(y, 0, 1) * np.array([0.5, 0.7, 1.0]) + 0.1 * (1 - np.abs(y))
    spot = np.array([0.5, 0.6, 0.62])
    spot /= np.linalg.norm(spot)
    peak = ratio * float(sky.mean())
    img = sky + peak * np.exp((d @ spot - 1) / 2e-5)[..., None]     # about 0.5 degrees wide
    return img.astype(np.float32)


def probes():
    from bumpfit._base.files import read_exr
    from bumpfit._scene.environment import default_environment
    from bumpfit._scene.sunsky import bake_sunsky
    out = {"default": default_environment(), "sunsky": bake_sunsky(128, 256, elevation_deg=40.0, azimuth_deg=60.0),
           "spot": spot_probe()}
    if PROBE_FILE.is_file():
        out["hall"] = read_exr(PROBE_FILE)[..., :3]
    return out


def materials():
    from bumpfit._scene.scene import Material
    lambert = Material(albedo=(0.85, 0.38, 0.06))
    glossy = Material(albedo=(0.85, 0.38, 0.06), ks=0.25, shininess=50.0)
    return {"lambert": (lambert, False), "lambert+glossy": (glossy, False), "glossy+point light": (glossy, True)}


def orange(env, material, point_light, res, T):
    from bumpfit._scene.geometry import Sphere
    from bumpfit._scene.height import HeightField, orange_peel
    from bumpfit._scene.scene import Camera, Scene, rotating_light
    lights = [rotating_light(40.0, elevation_deg=25.0, intensity=(8.0, 8.0, 8.0))] if point_light else []
    return Scene(surface=Sphere(), height=HeightField(orange_peel(128, 256, seed=0), scale=0.006, T=T),
                 material=material, lights=lights, camera=Camera(origin=(0.0, 0.6, 4.0), fov=35.0, width=res, height=res),
                 environment=env)


VARIANTS = {"sampled": dict(glossy="sampled"), "prefiltered": dict(glossy="prefiltered"),
            "quadrature-64": dict(glossy="quadrature", glossy_samples=64, glossy_rows=257)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--spp", type=int, default=2048, help="Mitsuba samples per pixel, per seed (two seeds)")
    ap.add_argument("--res", type=int, default=160)
    ap.add_argument("--supersample", type=int, default=4, help="shader samples per pixel side")
    ap.add_argument("--only", default=None, help="comma-separated probe names")
    ap.add_argument("--materials", default=None, help="comma-separated material names")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"shader variants: {', '.join(VARIANTS)}")
    ap.add_argument("--sh-order", type=int, default=None, help="spherical-harmonic bands of the diffuse sky")
    ap.add_argument("--flat", action="store_true", help="no bump (isolates the lighting from the normals)")
    args = ap.parse_args(argv)
    import bumpfit
    bumpfit.init("cpu")
    import mitsuba as mi
    from bumpfit._base.backend import array_namespace
    from bumpfit._base.files import tonemap, write_csv
    from bumpfit._fit.shader_problem import whole_pixels
    from bumpfit._render.env_lighting import EnvLightingOptions, lighting_of
    from bumpfit._render.mitsuba_plugin import scene_dict
    from bumpfit._render.shader import render, to_numpy, trace
    from bumpfit._scene.environment import LatLongEnvironment
    import imageio.v3 as iio
    T = array_namespace()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    chosen = args.only.split(",") if args.only else None
    variants = args.variants.split(",")
    extra = {"sh_order": args.sh_order} if args.sh_order is not None else {}
    for pname, img in probes().items():
        if chosen and pname not in chosen:
            continue
        env = LatLongEnvironment(img, T=T)
        light = lighting_of(env)
        for mname, (material, point) in materials().items():
            if args.materials and mname not in args.materials.split(","):
                continue
            scene = orange(env, material, point, args.res, T)
            if args.flat:
                scene = replace(scene, height=None)
            ms = mi.load_dict(scene_dict(scene, "tangent", "bicubic", "path", max_depth=2))
            t0 = time.perf_counter()
            ref = [np.array(mi.render(ms, spp=args.spp, seed=s), dtype=np.float64)[..., :3] for s in (1, 2)]
            t_mitsuba = (time.perf_counter() - t0) / 2
            # interior pixels: every sub-sample and every neighbour on the sphere (no silhouette mixing)
            mask = whole_pixels(trace(scene, T, args.supersample), scene.camera, T) & \
                np.array(trace(scene, T, 1).hit, bool).reshape(args.res, args.res)
            mean_ref = 0.5 * (ref[0] + ref[1])
            norm = float(mean_ref[mask].mean())
            row = {"probe": pname, "material": mname, "mitsuba_noise_pct": 100 * float(np.abs(ref[0] - ref[1])[mask].mean()) / norm / 2,
                   "suns": len(light.suns), "sun_power_share": light.power_share_of_suns, "spp_per_seed": args.spp,
                   "mitsuba_s_per_render": t_mitsuba}
            for name in variants:
                options = EnvLightingOptions(**VARIANTS[name], **extra)
                t0 = time.perf_counter()
                shader = sum(to_numpy(i, scene.camera) for i in render(scene, supersample=args.supersample, scheme="bicubic",
                                                                         environment_in="first", env_options=options, T=T))
                row[f"{name}_s"] = time.perf_counter() - t0
                row[f"{name}_error_pct"] = 100 * float(np.abs(shader - mean_ref)[mask].mean()) / norm
                if name == variants[0]:
                    peak = float(np.percentile(mean_ref[mask], 99.5))
                    diff = np.abs(shader - mean_ref).mean(-1) / max(peak, 1e-9)
                    heat = (np.clip(diff * 10, 0, 1)[..., None] * np.array([255, 255, 255])).astype(np.uint8)
                    strip = np.concatenate([tonemap(shader, 0.9 / peak), tonemap(mean_ref, 0.9 / peak), heat], axis=1)
                    iio.imwrite(out / f"{pname}_{mname.replace('+', '_').replace(' ', '_')}.png", strip)
            rows.append(row)
            print(row, flush=True)
    write_csv(out / "table.csv", rows)
    head = "| probe | material | " + " | ".join(f"{v} (%)" for v in variants) + " | Mitsuba noise, one seed (%) | suns (power share) |"
    lines = [head, "|" + "---|" * (4 + len(variants))]
    lines += ["| " + " | ".join([r["probe"], r["material"]] + [f"{r[f'{v}_error_pct']:.2f}" for v in variants]
                                 + [f"{r['mitsuba_noise_pct']:.2f}", f"{r['suns']} ({100 * r['sun_power_share']:.0f}%)"]) + " |"
              for r in rows]
    (out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
