"""The gradient loop: recover d(u, v) from images under a rotating light.

Unknown: the height map D (in units of the nominal ``height_scale``), coarse to fine over a
schedule of resolutions. Objective: image loss (L2, L1 or Huber) over every pixel of every
target plus ``smoothness`` x mean squared texel difference of D. Gauge: a constant offset of
D is invisible to the tangent model on any surface and to every model on the polygon, and all
but invisible to the exact model on the sphere (through d n_u); after every step D is shifted so
that its mean over observed texels is zero, and metrics compare heights after removing the
mean difference over observed texels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import drjit as dr
import numpy as np

from .._base.backend import aligned_float
from .._base.errors import BumpfitError
from .checkpoint import _adam_states, _restore_adam, _save_checkpoint, load_checkpoint
from .config import FitConfig
from .objective import gradient_function
from .metrics import height_error_by_scale, height_metrics, latitude_table, normal_mae_deg, polar_caps, texel_normals
from .params import MaterialParam, Pyramid, resample
from .shader_problem import ShaderProblem


LOBE_CHOICE_ITERATIONS = 150       # cfg.lobe "auto" without a warm-up: each lobe's material steps (the warm-up's)


@dataclass
class FitResult:
    height: np.ndarray            # world units, finest resolution
    observed: np.ndarray          # bool mask
    log: list                     # dict rows
    metrics: dict
    renders: list                 # (H, W, 3) fitted images
    coverage: np.ndarray = None   # (H, W) int: (view, light) pairs that see and light each texel
    material: dict = None         # the fitted appearance: albedo ((3,) or per texel), ks, shininess, ior, env_scale


def fit(scene, lights, targets, height_scale, cfg: FitConfig, *, truth=None, T=None, progress=True,
        checkpoint=None, resume=False, pixel_mask=None, cameras=None, env_rotations=None, start_height=None,
        render_images=None):
    """Recover the height map. ``truth`` (world units, any resolution) enables error metrics.

    checkpoint: a path written every ``cfg.checkpoint_every`` iterations and on Ctrl-C;
    resume: continue from it (same options required). pixel_mask: (H, W) bool of the pixels that
    may enter the loss (default: every pixel wholly on the surface or wholly off it).
    cameras / env_rotations: per image, its own camera and the environment's rotation (a
    turntable plan), or None for the scene's. render_images: the indices of the targets whose
    fitted image FitResult.renders holds (None in the other places; default: every image).
    """
    from tqdm.auto import tqdm
    from .._base.backend import array_namespace
    cfg.validate()
    T = T or array_namespace()
    if cfg.backend == "mitsuba":
        from .mitsuba_problem import MitsubaProblem
        if pixel_mask is not None or any(c is not None for c in (cameras or [])) or \
                any(r is not None for r in (env_rotations or [])):
            raise BumpfitError("pixel masks and per-image cameras are implemented for the shader backend only")
        problem = MitsubaProblem(scene, lights, targets, height_scale, cfg, T)
    else:
        problem = ShaderProblem(scene, lights, targets, height_scale, cfg, T, pixel_mask=pixel_mask, cameras=cameras,
                                env_rotations=env_rotations)
    stage_problems, subset_problems, stage_scenes = {0.0: problem}, {}, {0.0: scene}

    def blur_of(stage):
        """With cfg.env_blur, the stage's environment blur in degrees (a continuation: a sharp
        probe's mirror and glossy terms make the loss non-convex in the normal); else 0."""
        return (cfg.env_blur[stage] if cfg.env_blur else 0.0) if scene.environment is not None else 0.0

    def stage_scene(blur):
        if blur not in stage_scenes:
            stage_scenes[blur] = replace(scene, environment=blurred_environment(scene.environment, blur))
        return stage_scenes[blur]

    def problem_for(stage):
        """The stage's problem (its environment blurred by blur_of(stage))."""
        blur = blur_of(stage)
        if blur not in stage_problems:
            stage_problems[blur] = ShaderProblem(stage_scene(blur), lights, targets, height_scale, cfg, T,
                                                 pixel_mask=pixel_mask, cameras=cameras, env_rotations=env_rotations)
        return stage_problems[blur]

    def subset_problem(stage, offset=0):
        """The stage's problem on one pixel in cfg.subset_stride, from the offset-th on (its
        material warm-ups: the height is held, and a few global unknowns need few pixels; and
        cfg.subset_until's iterations), with the whole problem's Huber knee and kernels
        (ShaderProblem.loss_constants). None where the whole problem stands: a stride of 1, a
        per-texel albedo (its texels need every pixel), or the Mitsuba backend (no such subset)."""
        whole = problem_for(stage)
        if cfg.subset_stride == 1 or cfg.fit_albedo == "texel" or not isinstance(whole, ShaderProblem):
            return None
        key = (blur_of(stage), offset)
        if key not in subset_problems:
            subset_problems[key] = ShaderProblem(
                stage_scene(key[0]), lights, targets, height_scale, cfg, T, pixel_mask=pixel_mask, cameras=cameras,
                env_rotations=env_rotations, pixel_stride=cfg.subset_stride, pixel_offset=offset,
                huber_knee=whole.huber_delta)
        return subset_problems[key]
    wrap_u = scene.surface.wrap_u
    stage_iters = cfg.stage_iterations()
    reweighed = {}          # cfg.reweigh_at: the noise weights' spread, for the metrics
    polished = {}           # the polish's length and whether it moved the material, for the metrics
    state = {"stage": 0, "it": 0, "values": None, "adam": None, "height": None, "log": [], "elapsed": 0.0}
    if resume:
        state = load_checkpoint(checkpoint, cfg)
    log = state["log"]
    # cfg.reweigh_at: what the reweighing set (weights, their spread, with cfg.extend_at_snr the
    # last stage's budget), kept by checkpoints so that a resumed fit goes on with it
    restored = dict(state.get("reweighed") or {})
    budget = dict(restored.get("budget") or {})
    reweigh_state = {}
    stage_total = list(stage_iters)     # the iterations each stage runs: the last one's as decided
    if budget.get("extended"):
        stage_total[-1] = budget["adam"] + budget["polish"]
    done = sum(stage_iters[:state["stage"]]) + state["it"]
    bar = tqdm(total=sum(stage_total), initial=done, disable=not progress, desc="fit", unit="it",
               dynamic_ncols=True, leave=True)
    t_start = time.perf_counter() - state["elapsed"]
    # optimiser variables mid-stage (by name); composed height (D units) and material unknowns
    variables, height, mvalues = state["values"], state["height"], state.get("material")
    if height is None and start_height is not None:     # a starting height (world units), any resolution
        height = np.asarray(start_height, np.float64) / height_scale
    env_scale0 = scene.environment.scale if scene.environment is not None else 1.0
    if cfg.fit_env_scale and scene.environment is None:
        raise BumpfitError("--fit-env-scale needs targets with an environment")

    def material_param(lobe):
        return MaterialParam(scene.material, replace(cfg, lobe=lobe), tuple(cfg.schedule[-1]), wrap_u, T,
                             env_scale=env_scale0)
    # cfg.lobe "auto": the lobe is chosen by the first stage's material warm-up (a checkpoint keeps it)
    lobe_choice = state.get("lobe_choice")
    choose_lobe = cfg.lobe == "auto" and cfg.fit_specular and not lobe_choice
    lobe = lobe_choice["lobe"] if lobe_choice else cfg.lobe
    # (while the choice is pending, any lobe stands in: the choice replaces it before the first step)
    mparam = material_param("ggx" if lobe == "auto" else lobe)
    if mvalues is None:
        mvalues = mparam.initial()
    try:
        for s in range(state["stage"], len(cfg.schedule)):
            shape = tuple(cfg.schedule[s])
            problem = problem_for(s)
            mask, coverage = problem.observation(shape, cfg.observe)
            caps = polar_caps(shape, cfg.polar_cap_deg) if wrap_u else np.zeros(shape, bool)
            scored = mask & ~caps           # the caps are fitted with the rest but scored apart
            param = Pyramid(shape, cfg.levels, wrap_u, mask, T)
            truth_s = resample(truth, shape, wrap_u, T) if truth is not None else None
            resuming = s == state["stage"] and variables is not None
            if not resuming:
                start = np.zeros(shape) if height is None else resample(height, shape, wrap_u, T)
                variables = {"x": param.initial(start)}
                if mparam.size:
                    variables["m"] = mvalues
            start_it = state["it"] if resuming else 0
            adam_state = state["adam"] if resuming else None

            # the share of the pixels the iteration's loss reads: a subset's loss (cfg.subset_stride)
            # estimates the whole's from its share of them, so it is noisier; logged and shown
            reading = {"pixels": 1.0}

            def share_note():
                return {"pixels": f"1/{cfg.subset_stride}"} if reading["pixels"] < 1 else {}

            def log_row(it, loss, height_of, seconds=None):
                """Log one iteration; height_of() gives the current height (D units), asked for
                only when metrics are due."""
                row = {"stage": s, "iteration": sum(stage_iters[:s]) + it + 1, "resolution": f"{shape[0]}x{shape[1]}",
                       "seconds": time.perf_counter() - t_start if seconds is None else seconds, "loss": loss,
                       "pixels_read": reading["pixels"]}
                if truth_s is not None and ((it + 1) % 10 == 0 or it + 1 == stage_total[s]):
                    row.update(height_metrics(height_of().reshape(shape) * height_scale, truth_s, scored))
                log.append(row)
                return row

            def record(it, loss, height_of):
                row = log_row(it, loss, height_of)
                bar.set_postfix(res=row["resolution"], loss=f"{loss:.3e}", **share_note(), refresh=False)
                bar.update(1)

            def save(it, vals, adam):
                if checkpoint:
                    _save_checkpoint(checkpoint, cfg, s, it, vals, adam, log, time.perf_counter() - t_start,
                                     reweighed=reweigh_state, lobe_choice=lobe_choice)

            def objective(v, context):
                problem, param, mparam = context
                material = mparam.material(v["m"]) if "m" in v else None
                env_scale = mparam.env_scale(v["m"]) if "m" in v else None
                return problem.loss(param.compose(v["x"]), shape, material, env_scale)
            if choose_lobe:         # (fit_specular implies Adam: FitConfig.validate)
                # each lobe's warm-up run; the winner's is this stage's warm-up, logged as such
                start_values, warmup = dict(variables), cfg.adam_share(s)[1]
                subset = subset_problem(s)
                reading["pixels"] = 1.0 / cfg.subset_stride if subset is not None else 1.0
                mparam, variables["m"], lobe_choice, rows, warmed_adam = _choose_lobe(
                    objective, subset or problem, param, variables["x"], material_param, cfg,
                    warmup or LOBE_CHOICE_ITERATIONS, T, bar, counted=bool(warmup),
                    on_interrupt=lambda *a: save(0, start_values, None), note=share_note())
                if warmup:
                    start = np.array(param.compose(T.Float(np.asarray(variables["x"], np.float32))), np.float64)
                    for it, loss, seconds in rows:
                        log_row(it, loss, lambda: start, seconds - t_start)
                    start_it, adam_state = warmup, warmed_adam
                reading["pixels"] = 1.0
                choose_lobe = False
            grads = partial_context(gradient_function(objective, freeze=problem.freezable), (problem, param, mparam))
            # the first call traces the loss and compiles its kernels (~30 s on a 2-core AVX2
            # machine with an empty kernel cache, README): say so while the bar stands still
            bar.set_postfix_str(f"{shape[0]}x{shape[1]}: first call (tracing, compiling)")
            if cfg.optimizer == "adam":
                # the material alone for at most half of Adam's share: the height moves with it after
                adam_iters, warmup = cfg.adam_share(s)
                polish = stage_iters[s] - adam_iters
                if resuming and budget.get("extended"):
                    adam_iters, polish = budget["adam"], budget["polish"]
                def reweigh(v):
                    """The loss's weights from the noise the current fit leaves (IRLS); with
                    cfg.extend_at_snr, the rest of the fit doubled where the moving light's
                    signal-to-noise, read here, is at least that. Returns Adam's new end, or None."""
                    nonlocal adam_iters, polish
                    if restored.get("weights") is not None:     # a resume past it: what it set
                        problem.restore_noise_weights(restored["weights"])
                        reweighed.update({k: v for k, v in restored.items() if k not in ("weights", "budget")})
                        if reweighed.get("height_prior"):
                            problem.restore_height_prior(reweighed["height_prior"])
                        reweigh_state.update(restored, budget=budget)
                        return None
                    material = mparam.material(v["m"]) if "m" in v else None
                    env_scale = mparam.env_scale(v["m"]) if "m" in v else None
                    how = problem.reweigh_by_pixel_variance if cfg.noise_from == "pixel" else problem.reweigh_by_noise
                    compose = param.compose(v["x"])
                    reweighed["weights_p5_p50_p95"] = how(compose, shape, material, env_scale)
                    if cfg.height_prior:
                        reweighed["height_prior"] = problem.set_height_prior(compose, shape, mask, cfg.height_prior)
                    # what a checkpoint keeps: the metrics' part of it, the weights and the budget
                    reweigh_state.update(reweighed, weights=problem.noise_weights(), budget=budget)
                    if not cfg.extend_at_snr:
                        return None
                    snr = problem.moving_light_snr(compose, shape, material, env_scale)
                    budget.update(decided=True, snr=snr["snr"] if snr else None, extended=False)
                    if not (snr and snr["snr"] is not None and snr["snr"] >= cfg.extend_at_snr):
                        return None
                    adam_iters, polish = 2 * adam_iters, 2 * polish
                    budget.update(extended=True, adam=adam_iters, polish=polish)
                    stage_total[s] = adam_iters + polish
                    bar.total = sum(stage_total)
                    bar.refresh()
                    return adam_iters
                last = s + 1 == len(cfg.schedule)
                early = _subset_gradients(subset_problem, s, cfg, warmup, start_it, last, objective, param, mparam)

                def early_read(it):
                    subset = early(it)
                    reading["pixels"] = 1.0 / cfg.subset_stride if subset is not None else 1.0
                    return subset
                if start_it < adam_iters:
                    variables = _run_adam(grads, param, cfg, variables, start_it, adam_iters,
                                          adam_state, record, save, T, warmup=warmup,
                                          reweigh=reweigh if cfg.reweigh_at and last else None,
                                          early=early_read if early else None)
                subset_problems.clear()         # (their lanes: a whole problem's more memory)
                reading["pixels"] = 1.0
                if polish:
                    # the height's low frequencies converge slowly under Adam (its steps do not
                    # shrink with the curvature): quasi-Newton steps on the height, and on the
                    # material with it where cfg.polish_material says so
                    others = {k: v for k, v in variables.items() if k != "x"}
                    polish_cfg, log_it = replace(cfg, optimizer="lbfgs"), lambda it, *a: record(adam_iters + it, *a)
                    joint = bool(others) and (cfg.polish_material == "joint" or
                                              (cfg.polish_material == "auto" and bool(budget.get("extended"))))
                    polished.update(iterations=polish, material="joint" if joint else "held")
                    if joint:
                        # the material with the height: held, the height must absorb what the
                        # material's last error leaves (README: the sunsky's joint polish)
                        x, moved = _run_optimistix(grads, param, polish_cfg, variables["x"], polish, log_it, T, joint=others)
                        variables = dict(variables, x=x, **moved)
                    else:
                        x = _run_optimistix(grads, param, polish_cfg, variables["x"], polish, log_it, T, fixed=others)
                        variables = dict(variables, x=x)
            else:
                variables = {"x": _run_optimistix(grads, param, cfg, variables["x"], stage_iters[s], record, T)}
            coeffs = variables["x"]
            mvalues = variables.get("m", mvalues)
            height = np.array(param.compose(T.Float(coeffs.astype(np.float32))), dtype=np.float64).reshape(shape)
            if s + 1 < len(cfg.schedule) and checkpoint:
                _save_checkpoint(checkpoint, cfg, s + 1, 0, None, None, log, time.perf_counter() - t_start,
                                 height=height, material=mvalues, lobe_choice=lobe_choice)
    finally:
        bar.close()
    shape = tuple(cfg.schedule[-1])
    world = height * height_scale
    m_fitted = T.Float(np.asarray(mvalues, np.float32))
    fitted_material = mparam.material(m_fitted) if mparam.size else None
    fitted_env_scale = mparam.env_scale(m_fitted) if mparam.size else None
    D_final = T.Float(height.ravel().astype(np.float32))
    material_values = mparam.values(mvalues) if mparam.size else {}
    if cfg.fit_albedo == "constant":        # projected out during the fit: solve it once more at the end
        a, _ = problem.solve_albedo(D_final, shape, fitted_material, fitted_env_scale)
        a_np = [float(np.array(c)[0]) for c in a]
        fitted_material = replace(fitted_material or scene.material, albedo=tuple(a_np))
        material_values["albedo"] = np.asarray(a_np)
    renders = problem.render_numpy(D_final, shape, fitted_material, fitted_env_scale, only=render_images)
    # the lat-long chart is singular at the poles (p_u -> 0: texels shrink to nothing and a
    # texel's slope is ill-defined): texels beyond cfg.polar_cap_deg of latitude are fitted like
    # the rest but scored apart, so that "observed" means the part of the map the fit can stand by
    seen = mask
    metrics = {"final_loss": log[-1]["loss"] if log else None, "iterations": sum(stage_total),
               "seconds": time.perf_counter() - t_start, "optimizer": cfg.optimizer, "backend": cfg.backend,
               "observed_fraction": float(scored.mean()), "normal_model": cfg.normal_model, "scheme": cfg.scheme,
               "resolution": f"{shape[0]}x{shape[1]}", "levels": cfg.levels, "shared_weight": cfg.shared_weight, "loss": cfg.loss,
               "supersample": cfg.supersample, **mparam.describe(np.asarray(mvalues), mask)}
    if wrap_u:
        metrics["seen_fraction_with_caps"] = float(seen.mean())
    snr = problem.moving_light_snr(D_final, shape, fitted_material, fitted_env_scale)
    if snr is not None:
        metrics["moving_light"] = snr
    if reweighed:
        metrics["noise_weights"] = {"at_iteration": cfg.reweigh_at, "from": cfg.noise_from, **reweighed}
    if budget.get("decided"):
        metrics["budget"] = {"extend_at_snr": cfg.extend_at_snr, "snr_at_reweigh": budget.get("snr"),
                             "extended": bool(budget.get("extended")), "planned_iterations": cfg.iterations}
    if lobe_choice:
        metrics["lobe_choice"] = lobe_choice
    if polished:
        metrics["polish"] = polished
    if cfg.fit_albedo == "constant":
        metrics["fitted_albedo"] = material_values["albedo"].tolist()
    if truth is not None:
        truth_f = resample(truth, shape, wrap_u, T)
        metrics.update(height_metrics(world, truth_f, scored))
        metrics["height_error_by_scale"] = height_error_by_scale(world, truth_f, scored, wrap_u=wrap_u)
        n_fit = texel_normals(scene, world, cfg.normal_model, cfg.scheme, T)
        n_true = texel_normals(scene, truth_f, cfg.normal_model, cfg.scheme, T)
        metrics["normal_mae_deg"] = normal_mae_deg(n_fit, n_true, scored)
        if wrap_u:          # a lat-long map: the error by latitude, the caps apart
            cap = 90.0 - cfg.polar_cap_deg
            # one offset and one spread with the headline (the scored texels): the caps' stem
            # dimple would otherwise widen the spread and shrink every band's figure
            metrics["latitude_bands"] = latitude_table(world, truth_f, seen, n_fit, n_true, reference=scored)
            cap_rows = latitude_table(world, truth_f, seen, n_fit, n_true, bands=((90, cap), (-cap, -90)),
                                      reference=scored)
            metrics["polar_caps"] = {"cap_deg": cfg.polar_cap_deg, "seen_fraction": float((seen & caps).sum() / max(caps.sum(), 1)),
                                     "bands": cap_rows}
    if not scored.any():
        metrics["warning"] = "no texel is observed: the targets constrain nothing (check lights and camera)"
    return FitResult(height=world, observed=scored, log=log, metrics=metrics, renders=renders, coverage=coverage,
                     material=material_values)


def blurred_environment(env, sigma_deg: float):
    """The map Gaussian-blurred by about ``sigma_deg`` (in texels of latitude: wrapping in
    longitude, clamped at the poles), same frame and scale."""
    from scipy.ndimage import gaussian_filter
    from .._scene.environment import LatLongEnvironment
    img = np.asarray(env.radiance_np(), np.float64)
    H, W = img.shape[:2]
    sv, su = sigma_deg * (H - 1) / 180.0, sigma_deg * W / 360.0
    out = gaussian_filter(img, (sv, su, 0), mode=("nearest", "wrap", "nearest"))
    return LatLongEnvironment(out.astype(np.float32), T=env.T, to_world=env.rotation, scale=env.scale)


def _subset_gradients(subset_problem, stage, cfg, warmup, start_it, last, objective, param, mparam):
    """For _run_adam's ``early``: iteration -> the gradients of the pixel subset it reads, or
    None for the whole problem's. The warm-up reads subset_problem(stage)'s pixels, the
    iterations after it before cfg.subset_until each of cfg.subset_stride disjoint subsets in
    turn; both stop at the reweighing, whose weights (and prior) the whole problem holds."""
    k = cfg.subset_stride
    end_warm, end_cycle = warmup, cfg.subset_until
    if cfg.reweigh_at and last:
        end_warm, end_cycle = min(end_warm, cfg.reweigh_at), min(end_cycle, cfg.reweigh_at)
    if max(end_warm, end_cycle) <= start_it or subset_problem(stage) is None:
        return None
    cache = {}

    def grads_of(offset):
        if offset not in cache:
            cache[offset] = partial_context(gradient_function(objective, freeze=True),
                                            (subset_problem(stage, offset), param, mparam))
        return cache[offset]

    def early(it):
        if it < end_warm:
            return grads_of(0)
        return grads_of(it % k) if it < end_cycle else None
    return early


def partial_context(grads, context):
    return lambda variables: grads(variables, context)


def _choose_lobe(objective, problem, param, x, material_param, cfg, n_iters, T, bar, counted, on_interrupt,
                 note=None):
    """cfg.lobe "auto": each specular lobe's material warmed up alone (``n_iters`` Adam steps,
    the height held at ``x``) and the one whose loss ends lower kept. Neither lobe mimics the
    other: GGX fitted to a Blinn-Phong material bent the height to 4.0 x its spread, Blinn-Phong
    fitted to Mitsuba's roughplastic to 5.8, and at the warm-up's end the right lobe's loss was
    14x and 300x lower (README). ``counted``: the progress bar already counts one warm-up (the
    winner's stands for the stage's own). Returns (its MaterialParam, its warmed-up values, what
    metrics.json reports: {"lobe", "losses": per lobe, "iterations"}, its (iteration, loss,
    clock) rows, its Adam states (the stage goes on from them, as from its own warm-up)).
    ``note``: shown beside the loss (the share of the pixels a subset's ``problem`` reads)."""
    from .._scene.scene import LOBES
    losses, warmed = {}, {}
    bar.total += n_iters * (len(LOBES) - 1 if counted else len(LOBES))
    for lobe in LOBES:
        mparam = material_param(lobe)
        grads = partial_context(gradient_function(objective, freeze=problem.freezable), (problem, param, mparam))
        bar.set_postfix_str(f"lobe {lobe}: first call (tracing, compiling)")
        rows, final = [], {}

        def record(it, loss, height_of):
            rows.append((it, loss, time.perf_counter()))
            bar.set_postfix(lobe=lobe, loss=f"{loss:.3e}", **(note or {}), refresh=False)
            bar.update(1)
        values = _run_adam(grads, param, cfg, {"x": x, "m": mparam.initial()}, 0, n_iters, None, record,
                           on_interrupt, T, warmup=n_iters, final=final)
        # a lobe whose warm-up diverged (a non-finite loss) cannot win
        losses[lobe] = rows[-1][1] if np.isfinite(rows[-1][1]) else float("inf")
        warmed[lobe] = (mparam, values["m"], rows, final["adam"])
    best = min(losses, key=losses.get)
    mparam, values, rows, adam = warmed[best]
    reported = {k: (v if np.isfinite(v) else None) for k, v in losses.items()}     # JSON has no inf
    return mparam, values, {"lobe": best, "losses": reported, "iterations": n_iters}, rows, adam


def _run_adam(grads, param, cfg, variables, start_it, n_iters, adam, record, save, T, warmup=0, reweigh=None,
              final=None, early=None):
    """Adam over named variables ('x': height coefficients, 'm': material unknowns); ``grads``
    is a :func:`gradient_function`. For the first ``warmup`` iterations only the material moves:
    from a grey start, the first steps' residual is the material's, and a height free to move
    then bends the normals to explain it, and keeps the bend (measured: README). ``reweigh``
    (values -> None, or a new end for Adam: cfg.extend_at_snr) is called at iteration
    cfg.reweigh_at, or at a resume past it (then it sets the weights the checkpoint kept). ``final``
    (a dict), if given, receives the Adam states at the end, for a run that goes on from them.
    ``early`` (iteration -> gradients, or None for ``grads``): those of a subset of the pixels
    (_subset_gradients)."""
    from drjit.opt import Adam
    opt = Adam(lr=cfg.lr)
    for key, value in variables.items():
        opt[key] = aligned_float(T, value)
    if adam is not None:
        _restore_adam(opt, adam, T)
    snapshot = lambda: {k: np.array(opt[k], dtype=np.float64) for k in variables}
    it = start_it
    try:
        while it < n_iters:
            # optionally decay the step to 1/10 over the stage: late steps polish
            opt.set_learning_rate(cfg.lr * 0.1 ** (it / max(n_iters - 1, 1)) if cfg.lr_decay else cfg.lr)
            if "m" in variables:
                # the material first alone; a scalar material (a few well-determined unknowns) in
                # larger steps: at the height's rate a coat index took ~150 steps to settle and the
                # height bent meanwhile (measured: README); a per-texel albedo keeps the height's rate
                scale = cfg.material_lr_scale if cfg.fit_albedo != "texel" else 1.0
                opt.set_learning_rate(x=0.0 if it < warmup else None, m=opt.lr * scale)
            values = {k: dr.detach(opt[k]) for k in variables}
            dr.make_opaque(values)          # evaluated, so a frozen loss sees the same layout every time
            if reweigh is not None and (it == cfg.reweigh_at or (it == start_it and it > cfg.reweigh_at)):
                n_iters = reweigh(values) or n_iters
            loss, g = ((early and early(it)) or grads)(values)
            for k in variables:
                dr.set_grad(opt[k], g[k])
            opt.step()
            dr.eval(*[opt[k] for k in variables])
            it += 1
            x = opt["x"]
            record(it - 1, float(loss[0]), lambda: np.array(param.compose(x), dtype=np.float64))
            if cfg.checkpoint_every and it % cfg.checkpoint_every == 0 and it < n_iters:
                save(it, snapshot(), _adam_states(opt))
    except KeyboardInterrupt:
        save(it, snapshot(), _adam_states(opt))
        raise
    if final is not None:
        final["adam"] = _adam_states(opt)
    return snapshot()


def _run_optimistix(grads, param, cfg, coeffs, n_iters, record, T, fixed=None, joint=None):
    """An optimistix minimiser over the height coefficients; ``fixed``: other named variables
    (the material) held at their values; ``joint``: other named variables minimised with the
    height, as one vector after it. Returns the height's coefficients, or with ``joint`` the
    pair (coefficients, {name: values})."""
    from .jax_bridge import minimise
    evals = {"n": 0}
    held = {k: aligned_float(T, v) for k, v in (fixed or {}).items()}
    dr.make_opaque(held)
    names = list(joint or {})
    sizes = [np.asarray(coeffs).size] + [np.asarray(joint[k]).size for k in names]
    cuts = np.cumsum(sizes)[:-1]

    def value_and_grad(vector):
        x, *rest = (aligned_float(T, part) for part in np.split(np.asarray(vector, np.float64), cuts))
        moving = dict(zip(names, rest))
        dr.make_opaque(x, moving)
        loss, g = grads({"x": x, **held, **moving})
        value = float(loss[0])
        if evals["n"] < n_iters:          # an iteration = one loss-and-gradient evaluation
            record(evals["n"], value, lambda: np.array(param.compose(x), dtype=np.float64))
        evals["n"] += 1
        return value, np.concatenate([np.array(g[k], dtype=np.float64) for k in ["x", *names]])
    start = np.concatenate([np.asarray(coeffs, np.float64).ravel()] + [np.asarray(joint[k], np.float64).ravel() for k in names])
    vector, _ = minimise(value_and_grad, start, cfg.optimizer, max_steps=n_iters)
    x, *rest = np.split(np.asarray(vector), cuts)
    return (x, dict(zip(names, rest))) if joint is not None else x
