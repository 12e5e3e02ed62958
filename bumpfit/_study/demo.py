"""The orange-texture recovery demo: bumpfit's main job, on embedded defaults.

A procedural orange (seeded dimpled peel, orange albedo with a glossy lobe, the embedded
environment as a faint reflection) is rendered under a light circling its stem axis; the peel's
height map is recovered from flat; a report and the lecture's point (a baked "photo" texture
against the bump map as the light moves) are written.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .._base.errors import BumpfitError


@dataclass
class DemoConfig:
    texels: tuple = (128, 256)          # height map H x W
    image: int = 256                    # square target images
    amplitude: float = 0.006            # peel depth, in sphere radii
    iterations: int = 600
    target_supersample: int = 2         # targets: 4 samples per pixel
    fit_supersample: int = 2            # the fit renders the same 4 samples per pixel
    elevation_deg: float = 25.0
    frames: int = 12

    @classmethod
    def quick(cls):
        return cls(texels=(32, 64), image=64, iterations=300, target_supersample=2, fit_supersample=1, frames=4)


def orange_scene(cfg: DemoConfig, seed: int, env, T):
    from .._scene.geometry import Sphere
    from .._scene.height import HeightField, orange_peel
    from .._scene.scene import Camera, Material, Scene
    peel = orange_peel(*cfg.texels, seed=seed)
    return Scene(surface=Sphere(), height=HeightField(peel, scale=cfg.amplitude, T=T),
                 material=Material(albedo=(0.85, 0.38, 0.06), ks=0.25, shininess=50.0, kr=0.03),
                 camera=Camera(origin=(0.0, 0.6, 4.0), fov=35.0, width=cfg.image, height=cfg.image),
                 environment=env, name=f"orange-seed{seed}")


def demo_lights(k: int, elevation: float, offset: float = 0.0):
    from .._scene.scene import rotating_light
    angles = [offset + 360.0 * i / k for i in range(k)]
    return angles, [rotating_light(a, elevation_deg=elevation, intensity=(20.0, 20.0, 20.0)) for a in angles]


def baked_photo(scene, light, T, supersample=2):
    """The texture-mapping alternative: shading under one light baked into a colour texture,
    then pasted on a smooth sphere. Returns a function angle -> image that ignores the angle,
    which is the point: the baked highlights and pit shadows never move."""
    import drjit as dr
    from .._render.shader import Hits, shade, shade_normals, environment_term, pixel_average, to_numpy, trace
    from .._scene.height import HeightField
    H, W = scene.height.shape
    v, u = np.meshgrid((np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W, indexing="ij")
    uv = T.Array2(T.Float(u.ravel()), T.Float(v.ravel()))
    sp = scene.surface.point(uv, T)
    d = dr.normalize(sp.p - T.vec3(scene.camera.origin))
    hits = Hits(d=d, hit=dr.full(T.Bool, True, H * W), sp=sp, supersample=1, width=W, height=H)
    normal, _ = shade_normals(scene, hits, T, "tangent", "bicubic")
    radiance = shade(scene, hits, normal, light, T)
    env = environment_term(scene, hits, normal, T)
    if env is not None:
        radiance = radiance + env
    texture = np.stack([np.array(c) for c in radiance], -1).reshape(H, W, 3)
    chans = [HeightField(texture[..., c], T=T) for c in range(3)]
    view = trace(replace(scene, height=None), T, supersample)
    rgb = T.Array3(*(dr.select(view.hit, ch.eval(view.sp.uv, "bilinear")[0], 0.0) for ch in chans))
    if scene.environment is not None:
        rgb = dr.select(view.hit, rgb, scene.environment.eval(view.d))
    return to_numpy(pixel_average(rgb, view), scene.camera)


def run_demo(args):
    from tqdm.auto import tqdm
    from .._base.backend import init
    from .._base.outdir import prepare_out_dir
    cfg = DemoConfig.quick() if args.quick else DemoConfig()
    out = prepare_out_dir(args.out, args.force, resume=False)
    t0 = time.perf_counter()
    init(args.device, args.threads)
    from .._base.backend import array_namespace
    from .._scene.environment import LatLongEnvironment, default_environment
    from .._fit.config import FitConfig
    from .._fit.driver import fit
    from .._fit.metrics import texel_normals
    from .._scene.normals import angular_errors_deg
    from .._base.files import read_exr, write_exr, write_json
    from .._base.files import write_csv
    from .report import fit_report
    from .._render.shader import render, to_numpy
    T = array_namespace()
    if args.envmap:
        env_img = read_exr(args.envmap)
        if env_img.ndim != 3 or env_img.shape[2] < 3:
            raise BumpfitError(f"{args.envmap}: the environment must be an RGB lat-long image")
        env = LatLongEnvironment(env_img[..., :3], T=T)
    else:
        env = LatLongEnvironment(default_environment(), T=T)
    scene = orange_scene(cfg, args.seed, env, T)
    angles, lights = demo_lights(args.lights, cfg.elevation_deg)
    progress = not args.no_progress

    print(f"bumpfit demo: an orange (seed {args.seed}), {args.lights} light positions, "
          f"{cfg.image}x{cfg.image} images, {cfg.texels[0]}x{cfg.texels[1]} height map -> {out}/")
    targets = [to_numpy(img, scene.camera) for img in
               tqdm(render(scene, lights=lights, supersample=cfg.target_supersample, normal_model="tangent",
                           scheme="bicubic", T=T), desc="targets", disable=not progress, unit="img")]
    truth = scene.height.numpy() * cfg.amplitude
    H, W = cfg.texels
    fcfg = FitConfig(optimizer="adam", iterations=cfg.iterations, schedule=((H, W),), normal_model="tangent",
                     scheme="bicubic", supersample=cfg.fit_supersample)
    t_fit = time.perf_counter()
    result = fit(replace(scene, height=None), lights, targets, cfg.amplitude, fcfg, truth=truth, T=T,
                 progress=progress)
    fit_seconds = time.perf_counter() - t_fit

    n_fit = texel_normals(scene, result.height, "tangent", "bicubic", T)
    n_true = texel_normals(scene, truth, "tangent", "bicubic", T)
    nerr = angular_errors_deg(n_fit, n_true)
    metrics = dict(result.metrics, seed=args.seed, lights=args.lights, demo_seconds=None)

    # the lecture's point: baked photo versus bump map as the light moves
    photo = baked_photo(scene, lights[0], T)
    frame_angles = [360.0 * i / cfg.frames for i in range(cfg.frames)]
    from .._scene.scene import rotating_light
    from .._scene.height import HeightField
    fitted_scene = replace(scene, height=HeightField(result.height / cfg.amplitude, scale=cfg.amplitude, T=T))
    frames = []
    for a in tqdm(frame_angles, desc="frames", disable=not progress, unit="frame"):
        light = rotating_light(a, elevation_deg=cfg.elevation_deg, intensity=(20.0, 20.0, 20.0))
        bump = to_numpy(render(fitted_scene, lights=[light], supersample=2, scheme="bicubic", T=T)[0], scene.camera)
        frames.append((a, bump))
    from .demo_figures import photo_vs_bump
    written = photo_vs_bump(out, photo, frames, angles[0])

    write_exr(out / "height_true.exr", truth.astype(np.float32))
    write_exr(out / "height_fit.exr", result.height.astype(np.float32))
    write_exr(out / "normals_fit.exr", n_fit.astype(np.float32))
    write_csv(out / "log.csv", result.log)
    metrics["demo_seconds"] = time.perf_counter() - t0
    metrics["fit_seconds"] = fit_seconds
    fit_report(out / "report.png", targets, result.renders, angles, truth, result.height, result.observed, nerr,
               result.log, {k: metrics[k] for k in ("height_rel_rmse", "normal_mae_deg", "observed_fraction",
                                                   "final_loss", "iterations", "fit_seconds", "optimizer")},
               f"bumpfit demo: recovering an orange's peel (seed {args.seed}) from {args.lights} images "
               f"under a light circling the stem axis")
    write_json(out / "metrics.json", metrics)
    written = ["report.png"] + written + ["height_true.exr", "height_fit.exr", "normals_fit.exr", "metrics.json",
                                          "log.csv"]
    print(f"\nrecovered the peel in {fit_seconds:.1f} s ({metrics['demo_seconds']:.1f} s in all):")
    for k, label in (("height_rel_rmse", "height RMSE / true spread"), ("normal_mae_deg", "mean normal error (deg)"),
                     ("observed_fraction", "observed texels")):
        print(f"  {label:28s} {metrics[k]:.4g}")
    print(f"wrote to {out}/: " + ", ".join(written))
