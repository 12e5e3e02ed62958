"""``bumpfit fit --capture FOLDER --surface sphere``: the sphere model (a sphere carrying a height
field d(u, v), per-texel albedo, a Blinn-Phong lobe) fitted to a photometric-stereo capture in
the DiLiGenT layout, read by the same reader as ``fit-ps``.

How highlights and shadows are handled (``--highlights``), measured on Mitsuba-rendered balls
(docs/captures.md): attached shadows are in the model (the shader clamps n . l, and the base
sphere's own shadow is kept); ``lobe`` (default) fits the lobe with the L2 loss, which leaves
Lambertian balls as accurate as no lobe (the lobe's ks goes to 0); ``robust`` drops the lobe
and takes the L1 loss (highlights as outliers, as fit-ps does); ``both`` fits the lobe under the
L1 loss, the best on a glossy plastic ball but worse on matte ones. ``--fresnel-ior N`` gives
the ball a dielectric coat (plastic, paint) of index N and ``--fit-ior`` recovers it: the
shader's diffuse term is then Lambert times the Fresnel transmittance in and out (Material.ior),
which a glossy plastic ball needs.
"""

from __future__ import annotations

import numpy as np

from .._base.errors import BumpfitError

HIGHLIGHTS = ("lobe", "robust", "both", "none")
DEFAULT_HEIGHT_SCALE = 0.02        # radius units: also the unit of Adam's step (--lr)
TRUE_HEIGHT = "height_true.exr"    # optional, beside a synthetic capture: d(u, v) in radius units


def add_capture_options(parser):
    g = parser.add_argument_group("captures (--capture)")
    g.add_argument("--capture", default=None, metavar="DIR",
                   help="a DiLiGenT-layout capture folder to fit instead of --targets")
    g.add_argument("--surface", choices=("sphere",), default="sphere",
                   help="the surface model fitted to a capture (default sphere)")
    g.add_argument("--lights", default=None, metavar="SPEC",
                   help="capture lights to use: a count (evenly spread) or 1-based indices like 1,5,9 (default: all)")
    g.add_argument("--highlights", choices=HIGHLIGHTS, default="lobe",
                   help="lobe: fit a Blinn-Phong lobe (L2 loss; default); robust: no lobe, L1 loss; both: lobe and "
                        "L1 loss; none: Lambert, L2. An explicit --loss l1/huber replaces the loss")
    g.add_argument("--fresnel-ior", type=float, default=None, metavar="N",
                   help="the ball is coated (plastic, paint) with this refractive index: its diffuse light is "
                        "Lambert x Fresnel transmittance at incidence (default: plain Lambert)")
    g.add_argument("--height-scale", type=float, default=DEFAULT_HEIGHT_SCALE, metavar="H",
                   help=f"nominal height in units of the radius, the unit of --lr (default {DEFAULT_HEIGHT_SCALE})")
    g.add_argument("--texels", default=None, metavar="HxW",
                   help="the lat-long height map (default: the power of two nearest pi r / 2 rows, twice as many "
                        "columns: about 2 px per texel where the view axis meets the ball)")


def _texels(args, radius_px):
    from .capture_sphere import default_texels
    from .config import parse_schedule
    if args.texels and args.schedule:
        raise BumpfitError("give --texels or --schedule, not both")
    if args.texels or args.schedule:
        return parse_schedule(args.texels or args.schedule)
    return (default_texels(radius_px),)


def capture_config(args, radius_px):
    """The FitConfig of a capture fit from the fit command's options."""
    from .config import FitConfig
    loss = args.loss or ("l1" if args.highlights in ("robust", "both") else "l2")
    return FitConfig(optimizer=args.optimizer, iterations=args.iterations, schedule=_texels(args, radius_px), lr=args.lr,
                     smoothness=args.smoothness, loss=loss, backend="shader",
                     normal_model=args.normal_model or "tangent", scheme=args.scheme or "bilinear",
                     checkpoint_every=args.checkpoint_every, levels=args.levels,
                     # a capture's albedo is never known: 'none' (the fit command's default) means per texel
                     fit_albedo="texel" if args.fit_albedo == "none" else args.fit_albedo,
                     fit_specular=args.fit_specular or args.highlights in ("lobe", "both"),
                     fit_ior=args.fit_ior, lobe=getattr(args, "lobe", None) or "phong",
                     supersample=getattr(args, "supersample", 1)).validate()


def _check_options(args):
    if args.backend != "shader":
        raise BumpfitError("fit --capture renders with the shader (it needs the capture's pixel mask); drop --backend")
    if args.scene:
        raise BumpfitError("fit --capture builds its scene from the capture; --scene does not apply")
    if not args.height_scale > 0 or not np.isfinite(args.height_scale):
        raise BumpfitError(f"--height-scale must be positive, got {args.height_scale}")
    if args.fresnel_ior is not None and not (1.0 < args.fresnel_ior < 4.0):
        raise BumpfitError(f"--fresnel-ior must lie between 1 and 4, got {args.fresnel_ior}")


def load_capture(folder, lights=None, progress=True):
    """The capture, its ball's circle and the true height (when the folder has one): every check
    that can fail on the input runs here, before anything is written."""
    from .._base.files import read_exr
    from .._capture.circle import fit_circle
    from .._capture.diligent import load_diligent
    from .capture_sphere import MIN_LIGHTS
    data = load_diligent(folder, lights=lights, progress=progress)
    if len(data.lights) < MIN_LIGHTS:
        raise BumpfitError(f"{data.folder} has {len(data.lights)} light{'s' if len(data.lights) != 1 else ''}; the "
                           f"sphere fit needs at least {MIN_LIGHTS} (two slopes and an albedo per texel)")
    circle = fit_circle(data.mask, f"{data.folder}/mask.png")
    truth = None
    if (data.folder / TRUE_HEIGHT).is_file():
        truth = read_exr(data.folder / TRUE_HEIGHT).astype(np.float64)
        truth = truth[..., 0] if truth.ndim == 3 else truth
        if not np.all(np.isfinite(truth)):
            raise BumpfitError(f"{data.folder / TRUE_HEIGHT} has NaN or Inf texels")
    return data, circle, truth


def write_capture_outputs(out, data, sphere_fit):
    """Every output file, each written atomically; returns their names."""
    from .._base.files import write_csv, write_exr, write_json, write_png
    from .capture_report import capture_report
    mask = data.mask
    normals = sphere_fit.normals
    write_exr(out / "normals.exr", normals.astype(np.float32))
    write_png(out / "normals.png", np.where(mask[..., None], (normals + 1) / 2, 0), linear=False)
    result = sphere_fit.result
    write_exr(out / "height.exr", result.height.astype(np.float32))
    write_png(out / "observed.png", result.observed.astype(np.float32), linear=False)
    write_exr(out / "albedo.exr", sphere_fit.albedo.astype(np.float32))
    written = ["normals.exr", "normals.png", "height.exr", "observed.png", "albedo.exr"]
    if sphere_fit.error_map is not None:
        write_exr(out / "normal_error.exr", np.nan_to_num(sphere_fit.error_map).astype(np.float32))
        written.append("normal_error.exr")
    K = len(data.radiance)
    shown = sorted(set(np.linspace(0, K - 1, min(3, K)).round().astype(int).tolist()))
    for k in shown:                       # the report's three lights (all K would be ~1 MB each)
        write_exr(out / f"fit_{k + 1:03d}.exr", sphere_fit.renders[k].astype(np.float32))
        write_png(out / f"fit_{k + 1:03d}.png", sphere_fit.renders[k])
    written.append("fit_" + ",".join(f"{k + 1:03d}" for k in shown) + ".exr/.png")
    capture_report(out / "report.png", data, sphere_fit,
                   f"bumpfit fit --capture {data.folder.name} --surface sphere ({K} lights)")
    write_csv(out / "log.csv", result.log)
    write_json(out / "metrics.json", _finite(sphere_fit.metrics))
    return written + ["report.png", "log.csv", "metrics.json"]


def _finite(obj):
    """Metrics with any non-finite number as None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def cmd_fit_capture(args):
    from .._base.backend import init
    from .._base.outdir import prepare_out_dir
    from .capture_sphere import fit_sphere_capture
    from .checkpoint import CHECKPOINT, checkpointed
    _check_options(args)
    progress = not getattr(args, "no_progress", False)
    data, circle, truth = load_capture(args.capture, args.lights, progress)
    cfg = capture_config(args, circle.r)
    out = prepare_out_dir(args.out, args.force, args.resume)
    init(args.device, args.threads)
    with checkpointed(out, CHECKPOINT, args.resume) as ckpt:
        sphere_fit = fit_sphere_capture(data, cfg, args.height_scale, circle=circle, truth=truth,
                                        fresnel_ior=args.fresnel_ior, checkpoint=ckpt, resume=args.resume,
                                        progress=progress)
        sphere_fit.metrics.update(folder=str(data.folder), light_selection=args.lights, highlights=args.highlights)
        written = write_capture_outputs(out, data, sphere_fit)
    m = sphere_fit.metrics
    for k in ("normal_mae_deg", "normal_median_deg", "height_rel_rmse", "observed_fraction", "circle_r",
              "circle_rms_px", "seconds"):
        if isinstance(m.get(k), float):
            print(f"  {k:20s} {m[k]:.4g}")
    if m.get("warning"):
        print(f"  warning: {m['warning']}")
    print(f"wrote to {out}/: " + ", ".join(written))
