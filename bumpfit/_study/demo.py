"""The orange-texture recovery demo: bumpfit's main job, on embedded defaults.

What a user with a real orange would do, simulated end to end without an inverse crime:
- the photographs: a procedural orange (seeded dimpled peel) rendered by Mitsuba, not by
  bumpfit: its own ``roughplastic`` (GGX) BSDF over its built-in ``bumpmap``, the path
  integrator for the environment (Mitsuba's ``sunsky``, baked at run time, or any probe) and
  the direct integrator for a light on a rig around the lens, with Monte Carlo noise;
- the plan: a turntable (the fruit turns, camera and lights stay, the room turns with them in
  the fruit's frame), three camera rings, a few lights per view;
- the fit: bumpfit's deterministic shader recovers the height map from flat, with the albedo,
  the specular lobe, the coat's index, the diffuse falloff and the environment's brightness
  unknown (started from grey and a default lobe);
- what the user sees: report.png, orange.gif (the photographs beside the recovered orange
  turning under the moving light, and the lecture's baked texture whose shading never moves),
  metrics.json saying what rendered the photographs, what was known and what was recovered.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from .._base.errors import BumpfitError


@dataclass
class DemoConfig:
    texels: tuple = (128, 256)          # height map H x W
    image: int = 256                    # square photographs
    amplitude: float = 0.006            # peel depth, in sphere radii
    albedo: tuple = (0.85, 0.38, 0.06)
    alpha: float = 0.15                 # roughplastic's GGX roughness
    coat_ior: float = 1.49
    rings: tuple = (-25.0, 10.0, 45.0)  # camera elevations of the turntable plan (README: why these)
    views: int = 4                      # azimuths per ring
    lights: int = 3                     # lights of the rig per view
    spp: int | None = None              # Mitsuba samples per pixel, per pass; None: the fewest of SPP_CHOICES
    noise_target: float = 0.055         # ... whose room noise is below this share of the mean pixel (README)
    sampler: str = "multijitter"        # stratified: at 64 spp less noise than "independent" at 256 (README)
    sun_elevation: float = 40.0
    sun_azimuth: float = 60.0
    env_scale: float = 0.3              # the room's radiance against sunsky's outdoor level (README)
    iterations: int = 300               # 200 left seed 0's low-pass error unsettled (0.038 against 0.027, README)
    subset_until: int = 220             # the iterations before this one read a quarter of the pixels in turn (README)
    lr: float = 0.03                    # Adam's first step, decaying to a tenth
    supersample: int = 2                # the fit's sub-samples per pixel side: the photographs average their pixels
    material_warmup: int = 60
    polish: int = 0                     # final L-BFGS iterations on the height (none: see huber_delta)
    huber_delta: float = 0.005          # the robust loss's knee, relative to the photographs' mean radiance (README)
    shared_weight: float = 0.03         # the residual a view's images share (the room's): 0 fits the rig light alone (README)
    levels: int = 7
    gif_size: int = 384
    gif_frames: int = 8
    gif_spp: int = 32

    @classmethod
    def quick(cls):
        return cls(texels=(32, 64), image=64, rings=(5.0,), views=3, lights=2, spp=32, iterations=80, subset_until=0,
                   supersample=1, material_warmup=30, polish=0, levels=4, gif_size=384, gif_frames=4, gif_spp=8)


def orange_scene(cfg: DemoConfig, seed: int, env, T):
    """The true orange: its peel, Mitsuba's roughplastic over its bumpmap, the rig's light."""
    from .._scene.geometry import Sphere
    from .._scene.height import HeightField, orange_peel
    from .._scene.scene import Camera, Material, MitsubaMaterial, PointLight, Scene
    peel = orange_peel(*cfg.texels, seed=seed)
    return Scene(surface=Sphere(), height=HeightField(peel, scale=cfg.amplitude, T=T),
                 material=Material(albedo=cfg.albedo),
                 lights=[PointLight(position=(2.5, 1.5, 3.0), intensity=(20.0, 20.0, 20.0))],
                 camera=Camera(origin=(0.0, 0.6, 4.0), fov=35.0, width=cfg.image, height=cfg.image),
                 environment=env, name=f"orange-seed{seed}",
                 target_bsdf=MitsubaMaterial("roughplastic", alpha=cfg.alpha, int_ior=cfg.coat_ior))


def demo_environment(cfg: DemoConfig, envmap, T):
    """The room: (the map the fit is told, the emitter that lights the photographs or None for
    the map itself, a description). A probe file lights both; by default Mitsuba's sunsky
    (licence-free, a real sun) lights the photographs as Mitsuba's own emitter, sun disk and
    all, and the fit is told its lat-long bake."""
    from .._scene.environment import LatLongEnvironment, load_environment
    if envmap:
        return load_environment(envmap, T=T), None, f"{envmap}"
    from .._scene.sunsky import bake_sunsky, sunsky_emitter
    sky = bake_sunsky(128, 256, elevation_deg=cfg.sun_elevation, azimuth_deg=cfg.sun_azimuth)

    def emitter(env):
        scale = float(np.asarray(env.scale).ravel()[0])
        return dict(sunsky_emitter(cfg.sun_elevation, cfg.sun_azimuth, to_world=env.to_world_matrix()),
                    sun_scale=scale, sky_scale=scale)
    return LatLongEnvironment(sky, T=T), emitter, (
        f"Mitsuba's sunsky emitter (sun at {cfg.sun_elevation:g} deg elevation, {cfg.sun_azimuth:g} deg azimuth); "
        f"the fit is told its 128 x 256 lat-long bake")


def _in_view(scene, shot):
    """The scene as one shot of the plan sees it (camera, light, the room turned)."""
    shot_scene = replace(scene, camera=shot.camera, lights=[shot.light])
    env = scene.environment
    if env is not None:
        shot_scene = replace(shot_scene, environment=env.with_frame(to_world=shot.env_rotation @ env.rotation))
    return shot_scene


SPP_CHOICES = (64, 256, 1024)            # the photographs' samples per pixel the demo picks from


def room_noise(scene, shot, emitter, spp, sampler, T):
    """The room's share of a photograph's noise: the environment pass (where it all is: the rig
    light's pass holds ~0.2%) of one shot rendered twice at ``spp``, rms(a - b) / sqrt(2) over
    the sphere's pixels, over their mean."""
    from .._render.backends import render_scene
    from .._render.shader import trace
    env_only = replace(_in_view(scene, shot), lights=[])
    a, b = (render_scene(env_only, backend="mitsuba", spp=spp, seed=9000 + k, environment_emitter=emitter,
                         sampler=sampler).astype(np.float64) for k in range(2))
    sphere = np.array(trace(env_only, T, 1).hit, bool).reshape(a.shape[:2])
    return float(np.sqrt(np.mean((a - b)[sphere] ** 2) / 2) / max(float(((a + b) / 2)[sphere].mean()), 1e-12))


def choose_spp(cfg, scene, shots, emitter, T):
    """(spp, the room's noise at SPP_CHOICES[0], why): the fewest samples in SPP_CHOICES whose
    noise, from one shot measured at the first and falling as 1 / sqrt(spp) (stratified
    samples fall faster), is under cfg.noise_target; the last choice if none is."""
    first = SPP_CHOICES[0]
    noise = room_noise(scene, shots[len(shots) // 2], emitter, first, cfg.sampler, T)
    for spp in SPP_CHOICES:
        if noise * math.sqrt(first / spp) <= cfg.noise_target:
            return spp, noise, f"the room's noise {100 * noise:.1f}% of the mean pixel at {first} spp"
    return SPP_CHOICES[-1], noise, (f"the room's noise {100 * noise:.1f}% of the mean pixel at {first} spp; "
                                    f"above {100 * cfg.noise_target:.1f}% even at {SPP_CHOICES[-1]}")


def photographs(scene, shots, spp, seed, progress, desc, emitter=None, sampler="independent"):
    """Mitsuba renders of the true orange, one per shot, each with its own noise."""
    from tqdm.auto import tqdm
    from .._render.backends import render_scene
    return [render_scene(_in_view(scene, shot), backend="mitsuba", normal_model="tangent", scheme="bilinear",
                         spp=spp, seed=seed * 100003 + k, environment_emitter=emitter, sampler=sampler)
            for k, shot in enumerate(tqdm(shots, desc=desc, unit="img", disable=not progress))]


def demo_fit_config(cfg: DemoConfig, **overrides):
    """How the demo fits: the shader, a constant albedo, a GGX lobe, the coat's index, the
    diffuse falloff and the room's brightness recovered with the height; a Huber loss, because a
    path tracer's noise is heavy-tailed (in the demo's photographs the brightest 1% of the noise,
    the sun's glints, holds ~90% of its variance, and under L2 those pixels steer the height)."""
    from .._fit.config import FitConfig
    H, W = cfg.texels
    return replace(FitConfig(iterations=cfg.iterations, lr=cfg.lr, supersample=cfg.supersample, schedule=((H, W),), normal_model="tangent", scheme="bilinear",
                             levels=cfg.levels, fit_albedo="constant", fit_specular=True, lobe="ggx", fit_ior=True,
                             subset_until=cfg.subset_until,
                             fit_env_scale=True, fit_falloff=True, material_warmup=cfg.material_warmup,
                             polish_iterations=cfg.polish, loss="huber", huber_delta=cfg.huber_delta,
                             shared_weight=cfg.shared_weight,
                             lr_decay=True,       # at a fixed step Adam's last 100 steps oscillated (loss x2)
                             checkpoint_every=0,
                             # the room's model the demo's numbers were measured with (README): 6 bands
                             # of diffuse sky, not the default 8 (under the sunsky both err 0.50% forward)
                             env=replace(FitConfig().env, glossy="prefiltered", sh_order=6)), **overrides)


def demo_plan(cfg: DemoConfig, seed: int, envmap, T):
    """The true orange and its turntable plan: (the room's map, the emitter lighting the
    photographs or None, the room's description, the true scene, the shots)."""
    from .._scene.turntable import turntable
    env, emitter, env_what = demo_environment(cfg, envmap, T)
    # the photographs' room is the map at the plan's brightness; the fit starts from the map's own
    scene = orange_scene(cfg, seed, env.with_frame(scale=cfg.env_scale), T)
    return env, emitter, env_what, scene, turntable(scene, cfg.views, cfg.lights, list(cfg.rings))


def fit_photographs(scene, env, shots, targets, truth, cfg: DemoConfig, fcfg, T, progress=True, **options):
    """The demo's fit of the photographs: (the scene the fit starts from, its FitResult). What
    the fit is told: geometry, cameras, light positions and the room's map; the material (a
    grey start) and the room's brightness are its unknowns. ``options`` go to fit()."""
    from .._fit.driver import fit
    start = replace(scene, height=None, target_bsdf=None, material=replace(scene.material, albedo=(0.5, 0.5, 0.5)),
                    environment=env)
    return start, fit(start, [s.light for s in shots], targets, cfg.amplitude, fcfg, truth=truth, T=T,
                      progress=progress, cameras=[s.camera for s in shots],
                      env_rotations=[s.env_rotation @ env.rotation for s in shots], **options)


def fitted_material(base, values: dict):
    """The recovered material as a Material the shader renders."""
    return replace(base, albedo=tuple(float(a) for a in values["albedo"]), ks=values.get("ks", base.ks),
                   shininess=values.get("shininess", base.shininess), ior=values.get("ior", base.ior),
                   lobe="ggx", falloff=values.get("falloff"))


def gif_shots(scene, cfg: DemoConfig):
    """Frames of the animation: the fruit turning once on the turntable (camera at the scene's
    elevation) while the rig's light circles the lens once."""
    from .._scene.turntable import turntable
    cam = replace(scene.camera, width=cfg.gif_size, height=cfg.gif_size)
    shots = turntable(replace(scene, camera=cam), cfg.gif_frames, cfg.gif_frames)
    return [shots[k * cfg.gif_frames + k] for k in range(cfg.gif_frames)]


def recovered_frames(recovered, frames, env_options, T, supersample=2):
    """The recovered orange in each frame of the animation, by the shader with the fit's own
    environment model (``env_options``). The light's vectors are opaque kernel inputs (and so
    are the camera's, see camera_rays): the frames share one compiled kernel."""
    from .._fit.shader_problem import device_light
    from .._render.shader import render, to_numpy
    out = []
    for shot in frames:
        scene = _in_view(recovered, shot)
        img, = render(scene, supersample=supersample, lights=[device_light(shot.light, T)], T=T,
                      env_options=env_options)
        out.append(to_numpy(img, scene.camera))
    return out


def baked_texture(scene, T, env_options=None):
    """The texture-mapping alternative: the shading under the scene's light baked into a colour
    texture over (u, v) once, seen from the scene's camera."""
    from .._render.shader import Hits, shade, shade_normals, environment_term
    import drjit as dr
    H, W = scene.height.shape
    v, u = np.meshgrid((np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W, indexing="ij")
    uv = T.Array2(T.Float(u.ravel()), T.Float(v.ravel()))
    sp = scene.surface.point(uv, T)
    d = dr.normalize(sp.p - T.vec3(scene.camera.origin))
    hits = Hits(d=d, hit=dr.full(T.Bool, True, H * W), sp=sp, supersample=1, width=W, height=H)
    normal, _ = shade_normals(scene, hits, T, "tangent", "bicubic")
    radiance = shade(scene, hits, normal, scene.lights[0], T)
    env = environment_term(scene, hits, normal, T, env_options)
    if env is not None:
        radiance = radiance + env
    return np.stack([np.array(c) for c in radiance], -1).reshape(H, W, 3)


def render_baked(scene, texture, T, supersample=2):
    """The baked texture pasted on the smooth sphere, seen from the scene's camera: its
    highlights and pit shadows turn with the fruit and never follow the light."""
    import drjit as dr
    from .._render.shader import pixel_average, to_numpy, trace
    from .._scene.height import HeightField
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
    if args.views is not None:
        cfg = replace(cfg, views=args.views)
    if args.lights is not None:
        cfg = replace(cfg, lights=args.lights)
    if args.spp is not None:
        cfg = replace(cfg, spp=args.spp)
    if args.shared_weight is not None:
        cfg = replace(cfg, shared_weight=args.shared_weight)
    demo_fit_config(cfg).validate()             # a bad setting fails before any photograph is taken
    out = prepare_out_dir(args.out, args.force, resume=False)
    t0 = time.perf_counter()
    init(args.device, args.threads)
    from .._base.backend import array_namespace
    from .._fit.fit_report import report_image_picks
    from .._fit.metrics import texel_normals
    from .._fit.outputs import write_fit_outputs
    from .._scene.height import HeightField
    from .._base.files import write_exr, write_json
    T = array_namespace()
    progress = not args.no_progress
    from .._render.mitsuba_plugin import sample_count
    env, emitter, env_what, scene, shots = demo_plan(cfg, args.seed, args.envmap, T)
    noise, why = None, ""
    if cfg.spp is None:             # enough samples that the room's noise is the sky's at 64 (README)
        spp, noise, why = choose_spp(cfg, scene, shots, emitter, T)
        cfg, why = replace(cfg, spp=spp), f"; {why}"
    cfg = replace(cfg, spp=sample_count(cfg.sampler, cfg.spp))          # what Mitsuba takes (multijitter: 128 -> 132)
    why = f"{cfg.spp} spp ({cfg.sampler}{why})"
    print(f"bumpfit demo: an orange (seed {args.seed}) photographed by Mitsuba on a turntable, "
          f"{len(cfg.rings)} rings x {cfg.views} views x {cfg.lights} lights = {len(shots)} images of "
          f"{cfg.image}x{cfg.image} at {why}; room: {env_what} -> {out}/")

    t_render = time.perf_counter()
    targets = photographs(scene, shots, cfg.spp, args.seed, progress, "photographs", emitter, cfg.sampler)
    render_seconds = time.perf_counter() - t_render
    truth = scene.height.numpy() * cfg.amplitude
    t_fit = time.perf_counter()
    fcfg = demo_fit_config(cfg)
    start, result = fit_photographs(scene, env, shots, targets, truth, cfg, fcfg, T, progress,
                                    render_images=report_image_picks(len(shots)))   # the report shows these; all 36 cost 9 s
    fit_seconds = time.perf_counter() - t_fit
    normals = texel_normals(scene, result.height, "tangent", "bilinear", T)

    # the animation: photographs, the recovered orange, the baked texture
    t_fig = time.perf_counter()
    frames = gif_shots(scene, cfg)
    photos = photographs(scene, frames, cfg.gif_spp, args.seed + 1, progress, "animation", emitter, cfg.sampler)
    recovered = replace(start, height=HeightField(result.height / cfg.amplitude, scale=cfg.amplitude, T=T),
                        material=fitted_material(start.material, result.material),
                        environment=env.with_frame(scale=result.material.get("env_scale", 1.0)))
    fits = recovered_frames(recovered, tqdm(frames, desc="recovered", unit="img", disable=not progress), fcfg.env, T)
    baked_scene = _in_view(recovered, frames[0])
    texture = baked_texture(baked_scene, T, fcfg.env)
    baked = [render_baked(_in_view(replace(recovered, lights=[frames[0].light]), s), texture, T) for s in frames]
    from .demo_figures import turning_orange
    written_gif = turning_orange(out, photos, fits, baked, [s.azimuth_deg for s in frames])

    import mitsuba as mi
    true_material = scene.target_bsdf.describe(cfg.albedo)
    recovered_material = {k: (np.asarray(v).tolist() if not isinstance(v, float) else v)
                          for k, v in result.material.items()}
    result.metrics.update(
        seed=args.seed, targets_renderer={
            "renderer": f"Mitsuba {mi.__version__}",
            "integrators": "path (environment pass, max_depth 2) + direct (light pass)", "spp": cfg.spp,
            "sampler": cfg.sampler, "room_noise_at_64_spp": noise,
            "bsdf": "roughplastic (GGX) over Mitsuba's built-in bumpmap", "environment": env_what},
        true_material=true_material, recovered_material=recovered_material,
        known=["sphere geometry", "cameras", "light positions and intensities (up to the unknown reflectances)",
               "the room's map (not its brightness)"],
        recovered=["height map", "albedo (constant RGB)", "GGX lobe (ks, alpha)", "coat index (its Fresnel)",
                   "diffuse falloff t(n.l) t(n.v)", "environment brightness"],
        shared_weight=cfg.shared_weight, images=len(shots), plan=f"{len(cfg.rings)} rings {list(cfg.rings)} x {cfg.views} views x {cfg.lights} lights",
        render_seconds=render_seconds, fit_seconds=fit_seconds)
    caption = (f"photographs: Mitsuba roughplastic alpha {cfg.alpha:g}, coat {cfg.coat_ior:g}, albedo "
               f"{tuple(round(a, 2) for a in cfg.albedo)}; recovered: GGX alpha "
               f"{result.metrics.get('fitted_ggx_alpha', float('nan')):.3f}, coat "
               f"{result.material.get('ior', float('nan')):.2f}, ks {result.material.get('ks', float('nan')):.2f}, "
               f"albedo {tuple(round(float(a), 2) for a in result.material['albedo'])}")
    written = write_fit_outputs(out, result, normals, targets=targets, true_height=truth, wrap_u=True,
                                caption=caption, renders=False)
    write_exr(out / "height_true.exr", truth.astype(np.float32))
    result.metrics["figure_seconds"] = time.perf_counter() - t_fig
    result.metrics["demo_seconds"] = time.perf_counter() - t0
    write_json(out / "metrics.json", result.metrics)
    m = result.metrics
    print(f"\nrecovered the peel in {fit_seconds:.1f} s (photographs {render_seconds:.1f} s, "
          f"{m['demo_seconds']:.1f} s in all):")
    for k, label in (("height_rel_rmse", "height RMSE / true spread"), ("normal_mae_deg", "mean normal error (deg)"),
                     ("observed_fraction", "observed texels")):
        print(f"  {label:28s} {m[k]:.4g}")
    print("  " + caption)
    print(f"wrote to {out}/: " + ", ".join(written + written_gif + ["height_true.exr"]))
    if m.get("height_rel_rmse") is None or not np.isfinite(m["height_rel_rmse"]):
        raise BumpfitError("the fit observed no texel or produced a non-finite height error")
