"""The ``bumpfit`` command line. Every user-fixable problem ends as one line on stderr and exit
status 2; nothing a user already has is overwritten without --force."""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

from ._base.errors import BumpfitError
from ._scene.scene import MITSUBA_SAMPLERS

NORMAL_MODELS = ("exact", "tangent", "lecture", "mitsuba", "auto")
SCHEMES = ("backward", "central", "bilinear", "bicubic")


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def _finite_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def _add_device_options(p):
    p.add_argument("--device", choices=("cpu", "gpu", "auto"), default="cpu",
                   help="cpu: Dr.Jit's LLVM backend (default); gpu: CUDA (cuda_ad_rgb); auto: GPU when present")
    p.add_argument("--threads", type=_positive_int, default=None, help="CPU worker threads (default: all cores)")


def _check_output(path: Path, force: bool):
    if path.exists() and not force:
        raise BumpfitError(f"{path} exists; pass --force to overwrite it")
    if not path.parent.is_dir():
        raise BumpfitError(f"the output folder {path.parent} does not exist")


def _scene_from_args(args):
    """The scene file with the command line's overrides (resolution, environment)."""
    from ._scene.ops import with_resolution
    from ._scene.scene_xml import load_scene
    scene, settings = load_scene(args.scene)
    if args.res:
        scene = with_resolution(scene, *args.res)
    if args.env_scale is not None and not (math.isfinite(args.env_scale) and args.env_scale > 0):
        raise BumpfitError(f"--env-scale must be a positive, finite number, got {args.env_scale}")
    if args.material != "bumpfit":
        if args.backend != "mitsuba":
            raise BumpfitError(f"--material {args.material} is one of Mitsuba's own BSDFs: add --backend mitsuba")
        from ._scene.scene import MitsubaMaterial
        scene = replace(scene, target_bsdf=MitsubaMaterial(args.material, alpha=args.alpha, int_ior=args.coat_ior))
    if args.envmap:
        from ._scene.environment import load_environment
        scene = replace(scene, environment=load_environment(args.envmap, scale=args.env_scale or 1.0))
    elif args.env_scale is not None:
        if scene.environment is None:
            raise BumpfitError("--env-scale needs an environment (the scene has none; pass --envmap FILE)")
        scene = replace(scene, environment=scene.environment.with_frame(scale=args.env_scale))
    return scene, settings


def cmd_render(args):
    if (args.views or args.rings) and not args.lights:
        raise BumpfitError("--views and --rings make a targets folder: add --lights N")
    if args.rings and not args.views:
        raise BumpfitError("--rings needs --views V")
    if args.lights:
        return cmd_render_targets(args)
    from ._base.backend import init
    out = Path(args.out)
    if out.suffix.lower() != ".exr":
        raise BumpfitError(f"--out must name an .exr file, got {out}")
    preview = out.with_suffix(".png")
    for p in (out, preview):
        _check_output(p, args.force)
    init(args.device, args.threads)
    from ._base.files import write_exr, write_png
    from ._scene.ops import check_finite, rotate_lights
    from ._render.backends import render_scene
    scene, settings = _scene_from_args(args)
    if args.light_angle is not None:
        scene = rotate_lights(scene, args.light_angle)
    model = args.normal_model or settings["normal_model"]
    scheme = args.scheme or settings["scheme"]
    if model == "auto":
        from ._base.backend import array_namespace
        from ._scene.normal_law import choose_normal_model, scene_bump_statistics
        model, why = choose_normal_model(*scene_bump_statistics(scene, array_namespace()), args.tolerance)
        print(f"normal model auto -> {why}")
    backend = args.backend
    if backend == "auto":
        from ._base.backend import array_namespace
        from ._render.backends import choose_backend
        backend, why = choose_backend(scene, array_namespace())
        print(f"backend auto -> {why}")
    image = render_scene(scene, backend=backend, normal_model=model, scheme=scheme, spp=args.spp,
                         seed=args.seed, normalization=args.normalization, sampler=args.sampler)
    check_finite(image)
    write_exr(out, image)
    write_png(preview, image, exposure=args.exposure)
    print(f"wrote {out} and {preview} ({scene.camera.width} x {scene.camera.height}, {backend}, "
          f"normal model {model}, scheme {scheme})")


def cmd_render_targets(args):
    """--lights N: a targets folder for `bumpfit fit` (images, manifest, true height)."""
    from ._base.backend import init
    from ._base.outdir import prepare_out_dir
    out = prepare_out_dir(args.out, args.force, resume=False)
    init(args.device, args.threads)
    from tqdm.auto import tqdm
    from ._scene.ops import rotate_lights
    from ._fit.targets import write_targets
    from ._render.backends import render_scene
    scene, settings = _scene_from_args(args)
    if not scene.lights or scene.height is None:
        raise BumpfitError("--lights needs a scene with a light to rotate and a sampled height field")
    model = args.normal_model or settings["normal_model"]
    scheme = args.scheme or settings["scheme"]
    if scene.target_bsdf is not None:      # Mitsuba's bumpmap: Blinn's model on the bilinear texture's derivative
        model, scheme = "tangent", "bilinear"
    if args.views:
        return _render_turntable(args, out, scene, model, scheme)
    start = args.light_angle or 0.0
    angles = [start + 360.0 * k / args.lights for k in range(args.lights)]
    lights, images = [], []
    for k, a in enumerate(tqdm(angles, desc="targets", unit="img", disable=args.no_progress)):
        lit = rotate_lights(replace(scene, lights=scene.lights[:1]), a)
        # each image its own seed: like photographs, no two share their noise
        images.append(render_scene(lit, backend=args.backend, normal_model=model, scheme=scheme, spp=args.spp,
                                   seed=args.seed * len(angles) + k, sampler=args.sampler))
        lights.append(lit.lights[0])
    h = scene.height
    write_targets(out, scene, lights, images, angles, h.shape, h.scale, model, scheme,
                  true_height=h.numpy() * h.scale, renderer=_renderer(args, scene))
    print(f"wrote {len(images)} targets, manifest.json and height_true.exr to {out}/")


def _renderer(args, scene):
    """How the targets were rendered, for the manifest (read back only by reports)."""
    if args.backend == "shader":
        return {"backend": "shader", "supersample": max(1, math.ceil(math.sqrt(args.spp)))}
    bsdf = scene.target_bsdf.type if scene.target_bsdf is not None else "bumpfit plugin"
    from ._render.mitsuba_plugin import sample_count
    return {"backend": "mitsuba", "spp": sample_count(args.sampler, args.spp), "sampler": args.sampler, "bsdf": bsdf,
            "integrator": ("path (environment pass, max_depth 2) + direct (light pass)" if scene.environment is not None
                           else "direct")}


def _render_turntable(args, out, scene, model, scheme):
    """--views V [--rings ...]: a turntable plan (_scene/turntable), one camera per view."""
    from tqdm.auto import tqdm
    from ._fit.targets import write_targets
    from ._render.backends import render_scene
    from ._scene.turntable import parse_rings, turntable
    rings = parse_rings(args.rings) if args.rings else None
    shots = turntable(scene, args.views, args.lights, rings)
    env = scene.environment
    images, rotations = [], []
    for k, shot in enumerate(tqdm(shots, desc="targets", unit="img", disable=args.no_progress)):
        shot_scene = replace(scene, camera=shot.camera, lights=[shot.light])
        if env is not None:
            rotations.append(shot.env_rotation @ env.rotation)
            shot_scene = replace(shot_scene, environment=env.with_frame(to_world=rotations[-1]))
        images.append(render_scene(shot_scene, backend=args.backend, normal_model=model, scheme=scheme, spp=args.spp,
                                   seed=args.seed * len(shots) + k, sampler=args.sampler))
    h = scene.height
    write_targets(out, scene, [s.light for s in shots], images, [s.light_deg for s in shots], h.shape, h.scale, model,
                  scheme, true_height=h.numpy() * h.scale, cameras=[s.camera for s in shots],
                  env_rotations=rotations or None, views=[s.view for s in shots], renderer=_renderer(args, scene))
    n_rings = len(rings) if rings else 1
    print(f"wrote {len(images)} targets ({n_rings} ring(s) x {args.views} views x {args.lights} lights), manifest.json "
          f"and height_true.exr to {out}/")


def cmd_envmap(args):
    from ._scene.environment import default_environment
    from ._base.files import write_exr
    out = Path(args.out)
    if out.suffix.lower() != ".exr":
        raise BumpfitError(f"--out must name an .exr file, got {out}")
    _check_output(out, args.force)
    W, H = args.res
    if H < 2 or W < 2:
        raise BumpfitError("an environment map needs at least 2 x 2 texels")
    if args.sky == "sunsky":
        from ._base.backend import init
        from ._scene.sunsky import bake_sunsky
        init("cpu")
        img = bake_sunsky(H, W, elevation_deg=args.sun_elevation, azimuth_deg=args.sun_azimuth,
                          turbidity=args.turbidity)
        what = f"Mitsuba's sunsky, sun at {args.sun_elevation:g} deg elevation, {args.sun_azimuth:g} deg azimuth"
    else:
        img = default_environment(H, W)
        what = "the embedded procedural sky"
    write_exr(out, img)
    print(f"wrote {out} ({W} x {H} lat-long, linear RGB: {what})")


def cmd_validate_normals(args):
    from ._base.backend import init
    from ._base.outdir import prepare_out_dir
    out = prepare_out_dir(args.out, args.force, resume=False)
    init(args.device, args.threads)
    from ._study.validate import validate_normals
    s = validate_normals(out, quick=args.quick)
    t = s["models"]["tangent"]
    print(f"tangent: error exponent in amplitude {t['fitted_amplitude_exponent']:.3f}; mean error passes 0.1 deg at "
          f"amplitude {t['amplitude_mean_error_exceeds_0.1deg']} and 1 deg at {t['amplitude_mean_error_exceeds_1deg']} "
          f"(radius 1); law deviation {100 * s['law_check']['tangent_worst_relative_deviation_float32']:.3g}%")
    print(f"lecture: exponent {s['models']['lecture']['fitted_amplitude_exponent']:.3f} (the sign flip is first order)")
    print(f"wrote normal_error.csv, schemes.csv, cubemap.csv, timing.csv, normal_error.png, summary.json to {out}/")


def cmd_bench(args):
    from ._base.backend import init
    from ._base.outdir import prepare_out_dir
    out = prepare_out_dir(args.out, args.force, resume=False)
    init(args.device, args.threads)
    from ._study.bench import run_bench
    run_bench(out, quick=args.quick, progress=not args.no_progress)
    print((out / "bench.md").read_text())
    print(f"wrote bench.json, bench.md, forward.csv, normal_models.csv, environment.csv, scaling.csv, fit.csv, forward_pareto.png, "
          f"pareto.png, scaling.png to {out}/")


def build_parser():
    parser = argparse.ArgumentParser(
        prog="bumpfit", description="A differentiable renderer for fitting bump maps (Blinn's method, measured).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    r = sub.add_parser("render", help="render a scene XML to EXR (plus a PNG preview)",
                       description="Render a scene from scenes/ (Mitsuba XML) with the shader or Mitsuba.")
    r.add_argument("scene", help="scene XML file, e.g. scenes/orange.xml")
    r.add_argument("--out", required=True, help="output .exr path (a tone-mapped .png preview is written beside "
                                                "it), or with --lights a new folder of targets")
    r.add_argument("--lights", type=_positive_int, default=None, metavar="N",
                   help="write a targets folder for `bumpfit fit`: N images with the light rotated by 360/N "
                        "degrees about the y axis, manifest.json and the true height")
    r.add_argument("--views", type=_positive_int, default=None, metavar="V",
                   help="with --lights: a turntable plan, V camera azimuths about the surface's pole per ring, the "
                        "light rig turning with the camera and the room (environment) with them, in the object's frame")
    r.add_argument("--rings", default=None, metavar="E1,E2,...",
                   help="with --views: camera elevations in degrees, one ring each (default: the scene camera's)")
    r.add_argument("--material", choices=("bumpfit", "diffuse", "roughplastic"), default="bumpfit",
                   help="bumpfit: the scene's own material (Lambert + Blinn-Phong, its BSDF plugin); diffuse / "
                        "roughplastic: Mitsuba's own BSDF over Mitsuba's built-in bumpmap, with the scene's albedo "
                        "(--backend mitsuba; the targets' manifest then leaves the material unknown)")
    r.add_argument("--alpha", type=_finite_float, default=0.15, help="roughplastic: GGX roughness (default 0.15)")
    r.add_argument("--coat-ior", type=_finite_float, default=1.49,
                   help="roughplastic: the coat's refractive index (default 1.49)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--backend", choices=("shader", "mitsuba", "auto"), default="shader",
                   help="shader: deterministic Dr.Jit shader, no cast shadows, environment as mirror reflection "
                        "(default); mitsuba: Mitsuba 3 integrators with bumpfit's BSDF plugin; auto: the shader unless the scene "
                        "has environment light on a diffuse surface or the bump's self-shadowing touches more than 2%% of the "
                        "image's light (README)")
    r.add_argument("--normal-model", choices=NORMAL_MODELS, default=None,
                   help="exact: p'_u x p'_v; tangent: Blinn's approximation; lecture: the lecture's sign-flipped "
                        "formula; mitsuba: Mitsuba's built-in bumpmap (mitsuba backend only); auto: the cheapest model "
                        "whose predicted error (README) stays under --tolerance. Default: the scene's")
    r.add_argument("--tolerance", type=_finite_float, default=0.1,
                   help="with --normal-model auto: the largest predicted normal error allowed, degrees (default 0.1)")
    r.add_argument("--scheme", choices=SCHEMES, default=None,
                   help="height-derivative scheme (default: the scene's)")
    r.add_argument("--normalization", default="exact",
                   help="'exact' (normalize) or 'cubemap:RES' (the lecture's normalization cube map; shader only)")
    r.add_argument("--light-angle", type=_finite_float, default=None, metavar="DEG",
                   help="rotate the scene's lights by DEG degrees about the y (stem) axis")
    r.add_argument("--res", type=_positive_int, nargs=2, metavar=("W", "H"), help="image size in pixels")
    r.add_argument("--envmap", default=None, metavar="FILE",
                   help="a lat-long environment (.exr or .hdr) lighting the scene, replacing the scene's own")
    r.add_argument("--env-scale", type=float, default=None, metavar="S",
                   help="multiply the environment's radiance by S (> 0)")
    r.add_argument("--spp", type=_positive_int, default=16,
                   help="samples per pixel (Mitsuba: random; shader: a ceil(sqrt) x ceil(sqrt) grid); default 16")
    r.add_argument("--seed", type=int, default=0, help="Mitsuba's sampler seed")
    r.add_argument("--sampler", choices=MITSUBA_SAMPLERS, default="independent",
                   help="Mitsuba's sampler (default independent; multijitter: stratified, at 64 spp less noise under "
                        "a sky than independent at 256, README)")
    r.add_argument("--exposure", type=_finite_float, default=1.0, help="preview PNG exposure multiplier")
    r.add_argument("--force", action="store_true", help="overwrite existing output files")
    _add_device_options(r)
    r.set_defaults(func=cmd_render)

    e = sub.add_parser("envmap", help="write an embedded environment (the procedural sky, or Mitsuba's sunsky) as a lat-long EXR")
    e.add_argument("--out", required=True, help="output .exr path")
    e.add_argument("--res", type=_positive_int, nargs=2, default=(256, 128), metavar=("W", "H"))
    e.add_argument("--sky", choices=("default", "sunsky"), default="default",
                   help="default: bumpfit's procedural sky; sunsky: Mitsuba's Hosek-Wilkie sky and sun, baked")
    e.add_argument("--sun-elevation", type=_finite_float, default=40.0, metavar="DEG", help="sunsky: the sun's elevation")
    e.add_argument("--sun-azimuth", type=_finite_float, default=60.0, metavar="DEG",
                   help="sunsky: the sun's azimuth from -z towards +x")
    e.add_argument("--turbidity", type=_finite_float, default=3.0, help="sunsky: atmospheric turbidity (1 to 10)")
    e.add_argument("--force", action="store_true")
    e.set_defaults(func=cmd_envmap)

    v = sub.add_parser("validate-normals", help="measure every normal model, scheme and cube map against the exact normal",
                       description="Sweep amplitude, frequency, latitude, surface, scheme and precision; compare "
                                   "with the derived error law; write CSVs, normal_error.png and summary.json.")
    v.add_argument("--out", required=True, help="output folder (must not exist unless --force)")
    v.add_argument("--quick", action="store_true", help="a coarser sweep (seconds)")
    v.add_argument("--force", action="store_true")
    _add_device_options(v)
    v.set_defaults(func=cmd_validate_normals)

    b = sub.add_parser("bench", help="measure the speed-accuracy trade against the peers (one process)",
                       description="Forward rendering, normal models, fitting (with Mitsuba's recipe and photometric "
                                   "stereo as peers), scaling and the machine's FMA ceiling, in one sitting.")
    b.add_argument("--out", default="bumpfit-bench", help="output folder (default ./bumpfit-bench)")
    b.add_argument("--quick", action="store_true", help="a small configuration (under 2 minutes)")
    b.add_argument("--force", action="store_true")
    b.add_argument("--no-progress", action="store_true")
    _add_device_options(b)
    b.set_defaults(func=cmd_bench)

    from . import _cli_fit
    _cli_fit.add_commands(sub, _add_device_options, _positive_int, _finite_float)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        args.func(args)
    except BumpfitError as e:
        print(f"bumpfit: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bumpfit: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:           # `bumpfit ... | head`: the reader left; no traceback
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    return 0


if __name__ == "__main__":
    sys.exit(main())
