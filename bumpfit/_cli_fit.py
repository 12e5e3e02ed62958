"""CLI commands that fit: ``fit``, ``fit-ps`` and ``demo``."""

from __future__ import annotations

import numpy as np

from ._base.errors import BumpfitError


# Under an environment the residual a view's images share is mostly the room's model error and
# its noise, and a path tracer's noise varies ~25x over the sphere (README: the whole peel):
# measured on Mitsuba's targets (material stated: the 48-image turntable 0.116 -> 0.053, one view
# under the sunsky 0.036 -> 0.035, under hall.exr 0.54 -> 0.45; roughplastic, material unknown,
# one view, the noise weights alone: under the sunsky 0.20-0.22 -> 0.11-0.13)
ENV_SHARED_WEIGHT = 0.03
ENV_LOSS = "huber"
ENV_REWEIGH_FRACTION = 0.25      # of the last stage's Adam iterations, the material known
EXTEND_AT_SNR = 20.0            # the moving light's signal-to-noise from which a longer fit pays (README)
HEIGHT_PRIOR = 0.5              # under an environment: the height prior at half its Bayes weight per term (README)


def add_fit_options(p, positive_int, finite_float, iterations):
    from ._fit.config import FIT_LOBES, NOISE_FROM, PIXEL_AREA, POLISH_MATERIAL, FitConfig
    d = FitConfig()
    p.add_argument("--optimizer", choices=("adam", "lbfgs", "ncg"), default=d.optimizer,
                   help=f"adam: Dr.Jit's Adam; lbfgs / ncg: optimistix through the JAX bridge (default {d.optimizer})")
    p.add_argument("--iterations", type=positive_int, default=iterations,
                   help=f"loss-and-gradient evaluations over all stages (default {iterations})")
    p.add_argument("--schedule", default=None,
                   help="height-map resolutions, coarse to fine, as HxW,HxW,... (default: the targets' height "
                        "resolution alone; the pyramid parametrisation already works coarse to fine)")
    p.add_argument("--lr", type=finite_float, default=d.lr, help=f"Adam step in units of the height scale (default {d.lr})")
    p.add_argument("--smoothness", type=finite_float, default=d.smoothness,
                   help=f"weight of the smoothness prior on D (default {d.smoothness})")
    p.add_argument("--loss", choices=("l2", "l1", "huber"), default=None,
                   help="image loss (default: huber for targets under an environment whose material they state, "
                        f"else {d.loss}; README)")
    p.add_argument("--huber-delta", type=finite_float, default=d.huber_delta, metavar="F",
                   help="--loss huber: its knee as a fraction of the targets' mean radiance; larger residuals (a path "
                        f"tracer's fireflies, glints) pull linearly, not quadratically (default {d.huber_delta})")
    p.add_argument("--shared-weight", type=finite_float, default=None, metavar="W",
                   help="weight of the residual a view's images share (the environment's light): 1 fits images as they "
                        "are, 0 only what the moving light changes (default: under an environment whose material the "
                        f"targets state 0 if it has a mirror term, kr > 0, else {ENV_SHARED_WEIGHT}; otherwise "
                        f"{d.shared_weight}; README)")
    p.add_argument("--backend", choices=("shader", "mitsuba"), default=d.backend,
                   help="shader: deterministic, fast (default); mitsuba: for targets with shadows or environment light")
    p.add_argument("--normal-model", choices=("exact", "tangent", "lecture"), default=None,
                   help="normal model of the fit (default: the targets')")
    p.add_argument("--scheme", choices=("backward", "central", "bilinear", "bicubic"), default=None,
                   help="height-derivative scheme (default: the targets')")
    p.add_argument("--fit-albedo", choices=("none", "constant", "texel"), default=d.fit_albedo,
                   help="recover the albedo jointly: one RGB value or one per texel (default none: the targets' albedo)")
    p.add_argument("--fit-specular", action="store_true", help="recover the specular lobe (ks, shininess) jointly")
    p.add_argument("--fit-ior", action="store_true",
                   help="recover a dielectric coat's refractive index jointly (the diffuse term through the coat)")
    p.add_argument("--fit-env-scale", action="store_true",
                   help="recover the environment's brightness relative to the lights jointly")
    p.add_argument("--noise-weight", type=float, default=d.noise_weight, metavar="K",
                   help="weigh each residual by 1 / (1 + K Y / Y_mean), Y the target pixel's brightness: noise "
                        "that grows with brightness (shot noise, a path tracer's) (default 0: uniform)")
    p.add_argument("--reweigh-at", type=int, default=None, metavar="N",
                   help="at Adam iteration N of the last stage, weigh each pixel by its inverse noise variance, "
                        "estimated from how the residuals of a view's images spread about their mean (iteratively "
                        "reweighted least squares, for a path tracer's uneven noise; README) (default under an "
                        "environment: a quarter into Adam's iterations, or with the material unknown midway between "
                        "its warm-up and the polish; else 0: off)")
    p.add_argument("--extend-at-snr", type=finite_float, default=None, metavar="S",
                   help="at --reweigh-at, a moving light's signal-to-noise of at least S (the fit's own reading, as "
                        "metrics.json's moving_light) doubles the rest of the fit: Adam's iterations and the polish "
                        f"(default {EXTEND_AT_SNR:g} for targets under an environment that do not state their "
                        "material, else 0: off; README)")
    p.add_argument("--height-prior", type=finite_float, default=None, metavar="F",
                   help="from --reweigh-at on, a zero-mean Gaussian prior on the height and on its slopes, each F "
                        "times its Bayes weight (the noise the reweighing measures over the fitted height's own spread): "
                        "shading reads slopes, so noise piles up in the height's long wavelengths (default "
                        f"{HEIGHT_PRIOR:g} under an environment with --reweigh-at, else 0: off; README)")
    p.add_argument("--noise-from", choices=NOISE_FROM, default=d.noise_from,
                   help="--reweigh-at's noise estimate: 'residuals' (how a view's images spread about their mean: a "
                        "path tracer's environment noise) or 'pixel' (the model's own variance over each pixel's "
                        "sub-samples: the antialiasing noise of targets that average their pixels by random samples; "
                        f"needs --supersample 4 or more to measure it well; README) (default {d.noise_from})")
    p.add_argument("--env-blur", default=None, metavar="D1,D2,...",
                   help="a continuation: per stage of --schedule, blur the environment by D degrees (0: sharp), "
                        "e.g. --schedule 128x256,128x256,128x256 --env-blur 8,2,0")
    p.add_argument("--fit-falloff", action="store_true",
                   help="recover the diffuse term's falloff towards grazing angles, t(n.l) t(n.v) on 9 knots "
                        "(default for targets that do not state their material)")
    p.add_argument("--polish", type=int, default=None, metavar="N",
                   help="Adam: the last N iterations as L-BFGS on the height (the material: --polish-material) (default: 60%% "
                        "of the last stage's iterations for targets that do not state their material, else 0)")
    p.add_argument("--polish-material", choices=POLISH_MATERIAL, default=None,
                   help="the --polish's material unknowns: held where Adam left them, joint (minimised with "
                        "the height), or auto: joint where --extend-at-snr doubled the fit (default: auto for "
                        "targets that do not state their material, else held; README)")
    p.add_argument("--levels", type=positive_int, default=d.levels,
                   help=f"pyramid levels of the height parametrisation; 1 = plain texels (default {d.levels})")
    p.add_argument("--spp", type=positive_int, default=d.spp, help="Mitsuba backend samples per pixel")
    p.add_argument("--material-warmup", type=int, default=d.material_warmup, metavar="N",
                   help="with material unknowns: the first N iterations (at most half of Adam's) move "
                        f"only the material (default {d.material_warmup})")
    p.add_argument("--subset-stride", type=positive_int, default=d.subset_stride, metavar="K",
                   help="the material warm-ups read one pixel in K, at about 1/K of an iteration's cost: a few "
                        f"global unknowns need few pixels (1: every pixel; default {d.subset_stride})")
    p.add_argument("--subset-until", type=int, default=d.subset_until, metavar="N",
                   help="the Adam iterations before N (after the warm-up) cycle through K disjoint subsets of "
                        f"the pixels (--subset-stride), each at about 1/K of the cost (default {d.subset_until}: none)")
    p.add_argument("--lobe", choices=FIT_LOBES, default=None,
                   help="the specular lobe fitted with --fit-specular or an unknown material; auto: each "
                        "lobe's material warmed up, the one that fits better kept (default: auto for an "
                        "unknown material, whose highlights may come from either; phong otherwise)")
    p.add_argument("--min-view-cos", type=float, default=d.min_view_cos, metavar="C",
                   help="shader: leave pixels seen at n . v below C (grazing) out of the loss "
                        f"(default {d.min_view_cos})")
    p.add_argument("--supersample", type=positive_int, default=d.supersample, metavar="N",
                   help=f"shader: N x N samples per pixel, as the targets' pixels average their area (default {d.supersample})")
    p.add_argument("--pixel-area", choices=PIXEL_AREA, default=d.pixel_area,
                   help="shader: corrected = each pixel's area mean to second order from its neighbours "
                        "(about 1.5x an iteration; README: against --supersample); slopes = the height's value "
                        "and slopes averaged over each pixel's footprint (4 x 4 points), shaded once, or at each of "
                        "--supersample's sub-samples over its share (where a bilinear height's slopes jump at "
                        f"texel edges) (default {d.pixel_area})")
    p.add_argument("--env-glossy", choices=("prefiltered", "sampled", "quadrature"), default=d.env.glossy,
                   help=f"how the shader integrates the environment's glossy reflection (default {d.env.glossy}; README)")
    p.add_argument("--env-glossy-kernel", choices=("phong", "ggx"), default=d.env.glossy_kernel,
                   help="prefiltered: the lobe the sky's stack is convolved with; ggx for a GGX material under a "
                        f"room with windows (default {d.env.glossy_kernel}; README)")
    p.add_argument("--env-samples", type=positive_int, default=d.env.glossy_samples,
                   help=f"sampled / quadrature: directions per sample (default {d.env.glossy_samples})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--checkpoint-every", type=positive_int, default=d.checkpoint_every,
                   help=f"iterations between checkpoints (default {d.checkpoint_every})")


def parse_blur(text):
    """'8,2,0' -> (8.0, 2.0, 0.0); None -> ()."""
    if not text:
        return ()
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise BumpfitError(f"--env-blur takes degrees per stage, e.g. 8,2,0; got {text!r}") from None


def config_from_args(args, height_shape, normal_model, scheme, material_known=True, environment=False,
                     mirror=False):
    """The FitConfig of the fit command. Targets that do not state their material (a photograph,
    or Mitsuba's own BSDFs) have it recovered: one albedo (per texel with --fit-albedo texel),
    the specular lobe, a dielectric coat's index, the diffuse falloff and, under an environment,
    its scale; and the last 60% of the last stage's iterations become L-BFGS polish (--polish)."""
    from dataclasses import replace
    from ._fit.config import FitConfig, parse_schedule
    H, W = height_shape
    schedule = parse_schedule(args.schedule) if args.schedule else ((H, W),)
    unknown = not material_known
    if args.shared_weight is not None:
        shared_weight = args.shared_weight
    elif environment and material_known and mirror:
        # the room's light enters every image of a view alike; fitted, a sharp probe's mirror image
        # traps the height (bumpfit's own targets, kr 0.1 under hall.exr: 1.29 at 0.1, 0.024 at 0)
        shared_weight = 0.0
    elif environment and material_known:
        # a little of the shared part: steadier than at 0 (README: the room's share of the residual)
        shared_weight = ENV_SHARED_WEIGHT
    else:
        # an unknown material's albedo and the room's scale are read from the shared part too (at
        # 0.03 one view's normals under the probe at 10x went 2.0 -> 3.1 deg; README)
        shared_weight = FitConfig.shared_weight
    # a path tracer's environment noise, uneven over the sphere, with its glints: each pixel
    # weighed by its noise (below) and, with the material stated, Huber's loss (README: the whole
    # peel). Not with it unknown: there the L-BFGS polish on Huber's loss fell into a second
    # minimum in half the runs of one target set (roughplastic under the sunsky 0.10 or 1.1-1.3)
    loss = args.loss or (ENV_LOSS if environment and material_known else FitConfig.loss)
    cfg = FitConfig(optimizer=args.optimizer, iterations=args.iterations, schedule=schedule, lr=args.lr,
                     smoothness=args.smoothness, loss=loss, huber_delta=args.huber_delta, shared_weight=shared_weight, backend=args.backend,
                     normal_model=args.normal_model or normal_model, scheme=args.scheme or scheme,
                     spp=args.spp, supersample=args.supersample, pixel_area=args.pixel_area, min_view_cos=args.min_view_cos, material_warmup=args.material_warmup, subset_stride=args.subset_stride, subset_until=args.subset_until, lobe=args.lobe or ("auto" if unknown else FitConfig.lobe), checkpoint_every=args.checkpoint_every, levels=args.levels,
                     fit_albedo=args.fit_albedo if (args.fit_albedo != "none" or not unknown) else "constant",
                     fit_specular=args.fit_specular or unknown, fit_ior=args.fit_ior or unknown,
                     fit_env_scale=args.fit_env_scale or (unknown and environment),
                     fit_falloff=args.fit_falloff or unknown, noise_weight=args.noise_weight, reweigh_at=args.reweigh_at or 0, noise_from=args.noise_from,
                     env_blur=parse_blur(args.env_blur),
                     polish_material=args.polish_material or ("auto" if unknown else FitConfig.polish_material),
                     polish_iterations=args.polish or 0,
                     env=replace(FitConfig().env, glossy=args.env_glossy, glossy_samples=args.env_samples,
                                 glossy_kernel=args.env_glossy_kernel))
    if args.polish is None and unknown and cfg.optimizer == "adam":
        # 60% of the last stage, which the polish ends (of every iteration, a schedule of several
        # stages left the last one a single Adam step)
        cfg = replace(cfg, polish_iterations=3 * cfg.stage_iterations()[-1] // 5)
    if args.reweigh_at is None and environment and cfg.optimizer == "adam" and cfg.backend == "shader":
        cfg = replace(cfg, reweigh_at=env_reweigh_at(cfg, material_known))
    if args.extend_at_snr is not None:
        cfg = replace(cfg, extend_at_snr=args.extend_at_snr)
    elif unknown and environment and cfg.reweigh_at:
        # one view of 8 lights, roughplastic (README, issue 13): 1200 iterations against 600 paid in
        # all six fits read at 30-100 and lost in five of six read at 3-9
        cfg = replace(cfg, extend_at_snr=EXTEND_AT_SNR)
    if args.height_prior is not None:
        cfg = replace(cfg, height_prior=args.height_prior)
    elif environment and cfg.reweigh_at and cfg.noise_from == "residuals":
        # one view of 8 lights (README, issues 12 and 13): the height's error halved under hall.exr
        # and the 10x room, ~15% better under the embedded probe, the sunsky's 0-20% worse
        cfg = replace(cfg, height_prior=HEIGHT_PRIOR)
    return cfg.validate()


def env_reweigh_at(cfg, material_known):
    """The Adam iteration of the last stage at which an environment-lit fit weighs its pixels by
    their noise: a quarter into Adam's share with the material known; with it unknown, midway
    between the material's warm-up (the residuals are the material's before) and the polish."""
    adam, warmup = cfg.adam_share(len(cfg.schedule) - 1)
    return int(ENV_REWEIGH_FRACTION * adam) if material_known else (warmup + adam) // 2


def run_fit(targets, cfg, out, resume, progress=True):
    from ._fit.checkpoint import CHECKPOINT, checkpointed
    from ._fit.driver import fit
    from ._fit.metrics import texel_normals
    from ._fit.outputs import write_fit_outputs
    from ._base.backend import array_namespace
    with checkpointed(out, CHECKPOINT, resume) as ckpt:
        result = fit(targets.scene, targets.lights, targets.images, targets.height_scale, cfg,
                     truth=targets.true_height, checkpoint=ckpt, resume=resume, progress=progress,
                     cameras=targets.cameras, env_rotations=targets.env_rotations)
        normals = texel_normals(targets.scene, result.height, cfg.normal_model, cfg.scheme, array_namespace())
        result.metrics.update(material_known=targets.material_known, true_material=targets.true_material,
                              targets_renderer=targets.renderer, images=len(targets.images),
                              views=len({v for v in (targets.views or []) if v is not None}) or 1)
        written = write_fit_outputs(out, result, normals, targets=targets.images,
                                    true_height=targets.true_height, wrap_u=targets.scene.surface.wrap_u)
    return result, written


def cmd_fit(args):
    if (args.targets is None) == (args.capture is None):
        raise BumpfitError("fit needs exactly one of --targets DIR (rendered targets) or --capture DIR (a DiLiGenT capture)")
    if args.capture is not None:
        from ._fit.capture import cmd_fit_capture
        return cmd_fit_capture(args)
    from ._base.backend import init
    from ._base.outdir import prepare_out_dir
    from ._fit.targets import load_targets
    init(args.device, args.threads)
    targets = load_targets(args.targets)             # bad input stops here, before anything is written
    if args.scene:              # override the manifest's surface, material and camera (not the lights)
        from dataclasses import replace
        from ._scene.scene_xml import load_scene
        scene, _ = load_scene(args.scene)
        cam = replace(scene.camera, width=targets.scene.camera.width, height=targets.scene.camera.height)
        targets = replace(targets, scene=replace(targets.scene, surface=scene.surface, material=scene.material,
                                                 camera=cam, environment=scene.environment))
    known = targets.material_known or bool(args.scene)
    cfg = config_from_args(args, targets.height_shape, targets.normal_model, targets.scheme, material_known=known,
                           environment=targets.scene.environment is not None,
                           mirror=targets.scene.material is not None and targets.scene.material.kr > 0)
    if args.bootstrap:
        from ._fit.bootstrap import check_resamplable
        check_resamplable(targets)
    out = prepare_out_dir(args.out, args.force, args.resume)    # after the options are checked: nothing written before
    if not known:
        what = ["albedo" if cfg.fit_albedo == "constant" else "albedo per texel", "specular lobe", "coat index",
                "diffuse falloff"]
        print("the targets do not state their material: recovering " + ", ".join(
            what + (["environment scale"] if cfg.fit_env_scale else [])) + " with the height")
    result, written = run_fit(targets, cfg, out, args.resume, progress=not args.no_progress)
    if args.bootstrap:
        written += _run_bootstrap(targets, cfg, result, out, args.bootstrap, progress=not args.no_progress)
    _summary(result.metrics, out, written)


def _run_bootstrap(targets, cfg, result, out, n, progress):
    """--bootstrap N: the refits, then metrics.json again with their summary (atomic rewrite)."""
    from ._base.files import write_exr, write_json
    from ._fit.bootstrap import bootstrap
    from ._fit.fit_report import fit_report
    b = bootstrap(targets, cfg, result, n, progress=progress)
    result.metrics["bootstrap"] = b.summary()
    write_exr(out / "height_noise_std.exr", b.height_std.astype(np.float32))
    write_json(out / "metrics.json", result.metrics)
    fit_report(out / "report.png", result, targets.images, true_height=targets.true_height,
               wrap_u=targets.scene.surface.wrap_u, noise_std=b.height_std)      # again, with the spread
    return ["height_noise_std.exr"]


LOW_SNR = 30.0      # the moving light's signal-to-noise below which the summary says the noise rules


def _summary(metrics, out, written):
    def fmt(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)
    keys = ("height_rel_rmse", "normal_mae_deg", "observed_fraction", "final_loss", "iterations", "seconds",
            "optimizer", "backend")
    print("\n".join([f"  {k:18s} {fmt(metrics[k])}" for k in keys if k in metrics]))
    if metrics.get("height_error_by_scale"):
        e = metrics["height_error_by_scale"]
        print(f"  height error       {fmt(e['lowpass'])} in wavelengths beyond ~{e['sigma_texels']:g} texels, "
              f"{fmt(e['rest'])} in the rest")
    if metrics.get("moving_light") and metrics["moving_light"].get("snr") is not None:
        snr = metrics["moving_light"]["snr"]
        print(f"  moving light       signal-to-noise {fmt(snr)} (its spread between a view's targets / what "
              f"the fit leaves of it)")
        if snr < LOW_SNR:
            print("  note: the height follows the targets' noise here (one view of 8 lights: 0.41 at 10.6, 0.099 "
                  "at 42, README); more views, samples or a brighter moving light pay")
    if metrics.get("budget"):
        b = metrics["budget"]
        read = f"signal-to-noise {fmt(b['snr_at_reweigh'])} at the reweighing"
        print(f"  budget             {metrics['iterations']} iterations ({read}, " +
              (f">= {b['extend_at_snr']:g}: doubled from {b['planned_iterations']}" if b["extended"] else
               f"under {b['extend_at_snr']:g}: as planned; --extend-at-snr sets the bar") + ")")
    if metrics.get("lobe_choice"):
        c = metrics["lobe_choice"]
        print(f"  specular lobe      {c['lobe']}, the better fit after each lobe's material warm-up (loss " +
              ", ".join(f"{k} {fmt(v) if v is not None else 'not finite'}" for k, v in c["losses"].items()) +
              "; --lobe sets it)")
    prior = (metrics.get("noise_weights") or {}).get("height_prior")
    if prior:
        print(f"  height prior       weights {fmt(prior['height_weight'])} on the height, {fmt(prior['slope_weight'])} "
              f"on its slopes (from the noise at the reweighing; --height-prior 0: off)")
    if metrics.get("bootstrap"):
        b = metrics["bootstrap"]
        print(f"  bootstrap          the noise alone: height {fmt(b['height_rel_rmse'])}, normals "
              f"{fmt(b['normal_mae_deg'])} deg (median of {b['draws']} refits)")
    if metrics.get("warning"):
        print(f"  warning: {metrics['warning']}")
    print(f"wrote to {out}/: " + ", ".join(written))


def cmd_fit_ps(args):
    from ._base.outdir import prepare_out_dir
    from ._base.files import write_csv, write_exr, write_json, write_png
    from ._capture.ps import CHECKPOINT, PSConfig, fit_ps, load_diligent, ps_report
    from ._fit.checkpoint import checkpointed
    out = prepare_out_dir(args.out, args.force, args.resume)
    cfg = PSConfig(rounds=args.rounds, offset=args.offset, checkpoint_every=args.checkpoint_every).validate()
    data = load_diligent(args.folder, lights=args.lights, progress=not args.no_progress)
    with checkpointed(out, CHECKPOINT, args.resume) as ckpt:
        result = fit_ps(data, cfg, progress=not args.no_progress, checkpoint=ckpt, resume=args.resume)
        write_exr(out / "normals.exr", result["normals"].astype(np.float32))
        write_png(out / "normals.png", np.where(data.mask[..., None], (result["normals"] + 1) / 2, 0), linear=False)
        write_exr(out / "height.exr", result["height"].astype(np.float32))
        write_exr(out / "albedo.exr", result["albedo"].astype(np.float32))
        ps_report(out / "report.png", data, result)
        write_csv(out / "log.csv", result["log"])
        m = dict(result["metrics"], folder=str(data.folder), light_selection=args.lights)
        write_json(out / "metrics.json", m)
    for k in ("normal_mae_deg", "normal_median_deg", "baseline_l2_mae_deg", "shading_offset", "seconds"):
        if k in m:
            print(f"  {k:22s} {m[k]:.4g}")
    if m.get("warning"):
        print(f"  warning: {m['warning']}")
    print(f"wrote to {out}/: normals.exr, normals.png, height.exr, albedo.exr, report.png, log.csv, metrics.json")


def cmd_demo(args):
    from ._study.demo import run_demo
    run_demo(args)


def add_commands(sub, add_device_options, positive_int, finite_float):
    f = sub.add_parser("fit", help="recover a height map from a targets folder",
                       description="Fit d(u, v) to target images (a folder with manifest.json, as "
                                   "`bumpfit render SCENE --lights N --out DIR` writes).")
    f.add_argument("--targets", default=None, help="targets folder (images + manifest.json)")
    from ._fit.capture import add_capture_options
    add_capture_options(f)
    f.add_argument("--out", required=True, help="output folder (must not exist, unless --force or --resume)")
    f.add_argument("--scene", default=None, help="a scene XML whose surface, material, camera and environment replace "
                                                 "the manifest's (the lights stay the targets')")
    add_fit_options(f, positive_int, finite_float, iterations=600)
    f.add_argument("--resume", action="store_true", help="continue an interrupted fit in --out from its checkpoint")
    f.add_argument("--bootstrap", type=positive_int, default=None, metavar="N",
                   help="after the fit, N refits on its own images plus each image's residual with random signs "
                        "(a wild bootstrap): how far the targets' noise alone moves the height, without a true "
                        "height (metrics.json 'bootstrap', height_noise_std.exr; each costs about a fit)")
    f.add_argument("--force", action="store_true", help="write into an existing output folder")
    add_device_options(f)
    f.set_defaults(func=cmd_fit)

    from ._capture.ps import OFFSET_MODELS, PSConfig
    ps_defaults = PSConfig()
    p = sub.add_parser("fit-ps", help="photometric stereo on a capture in the DiLiGenT layout",
                       description="Recover normals (a height field's slopes), albedo and height from a DiLiGenT-style "
                                   "folder (NNN.png, filenames.txt, light_directions.txt, light_intensities.txt, "
                                   "mask.png, optional Normal_gt.mat), beside the Woodham least-squares baseline.")
    p.add_argument("folder", help="capture folder")
    p.add_argument("--out", required=True, help="output folder (must not exist, unless --force or --resume)")
    p.add_argument("--lights", default=None, help="a count (evenly spread) or 1-based indices like 1,5,9 (default: all)")
    p.add_argument("--offset", choices=OFFSET_MODELS, default=ps_defaults.offset,
                   help="shading offset c in I = albedo max(max(n.l, 0) - c, 0): none (plain Lambert), global (one c "
                        "for the capture, estimated; default) or pixel (one c per pixel: varying ambient light)")
    p.add_argument("--rounds", type=positive_int, default=ps_defaults.rounds,
                   help=f"IRLS rounds of each L1 stage (default {ps_defaults.rounds})")
    p.add_argument("--checkpoint-every", type=positive_int, default=ps_defaults.checkpoint_every,
                   help=f"rounds between checkpoints (default {ps_defaults.checkpoint_every})")
    p.add_argument("--resume", action="store_true", help="continue an interrupted fit-ps in --out from its checkpoint")
    p.add_argument("--force", action="store_true", help="write into an existing output folder")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_fit_ps)

    d = sub.add_parser("demo", help="the orange-texture recovery demo (no files needed)",
                       description="Photograph a procedural orange with Mitsuba (its own glossy BSDF over its "
                                   "bumpmap, a real sky, a turntable and a light rig), recover its peel's height "
                                   "map and material from flat with bumpfit's shader, and report.")
    d.add_argument("--out", default="bumpfit-demo", help="output folder (default ./bumpfit-demo)")
    d.add_argument("--seed", type=int, default=0, help="seed of the procedural peel and the photographs' noise "
                                                       "(default 0)")
    d.add_argument("--envmap", default=None, help="a lat-long HDR probe (.exr or .hdr) for the room (default: "
                                                  "Mitsuba's sunsky, baked at run time)")
    d.add_argument("--views", type=positive_int, default=None, help="turntable azimuths per camera ring (default 4)")
    d.add_argument("--lights", type=positive_int, default=None, help="lights of the rig per view (default 3)")
    d.add_argument("--spp", type=positive_int, default=None,
                   help="the photographs' samples per pixel, per pass (default: the fewest of 64, 256, 1024 at which "
                        "the room's noise, measured on one shot, is under 5.5%% of the mean pixel: 64 under the "
                        "sunsky, 1024 under hall.exr)")
    d.add_argument("--shared-weight", type=finite_float, default=None, metavar="W",
                   help="weight of the residual a view's images share, the room's light (default 0.03; 0 fits what "
                        "the rig light changes alone, and leaves the room's brightness unfitted; README)")
    d.add_argument("--quick", action="store_true", help="a small configuration: a look in under 30 s")
    d.add_argument("--force", action="store_true", help="write into an existing output folder")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_device_options(d)
    d.set_defaults(func=cmd_demo)
