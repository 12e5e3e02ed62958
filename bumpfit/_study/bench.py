"""``bumpfit bench``: the speed-accuracy trade, measured in one process and one sitting so
that ratios are fair. Every clock read follows ``dr.sync_thread()``; first calls (JIT compile)
are reported apart from the median of at least five steady-state repeats."""

from __future__ import annotations

import gc
import math
import platform
import re
import time
from dataclasses import replace
from pathlib import Path

import drjit as dr
import numpy as np

from .._fit.config import FitConfig
from .._fit.driver import fit
from .._render.mitsuba_plugin import render_mitsuba
from .._render.shader import render, to_numpy
from .._scene.geometry import Sphere
from .._scene.height import HeightField, orange_peel
from .._scene.scene import Camera, Material, Scene, rotating_light

REPEATS = 5
ITERATION_REPEATS = 31     # an iteration takes 0.2-3 ms here: five of them make a noisy median
INTERLEAVED_ROUNDS = 5     # the scaling sweeps' sizes are timed in turn, this many rounds
FIT_SUPERSAMPLE = 8        # the fits' sub-samples per pixel side (see fitting)
TARGET_SAMPLER = "multijitter"   # the fit targets' Mitsuba sampler (see fitting)


def timed(fn, repeats=REPEATS):
    """(first-call seconds, median seconds, result of the last call)."""
    t0 = time.perf_counter()
    out = fn()
    dr.sync_thread()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times)), out


def _sphere_problem(T, texels=(64, 128), image=128, lights=8, seed=0, scale=0.01):
    D = orange_peel(*texels, seed=seed)
    ls = [rotating_light(360.0 * k / lights, elevation_deg=20) for k in range(lights)]
    scene = Scene(surface=Sphere(), height=HeightField(D, scale=scale, T=T),
                     material=Material(albedo=(0.8, 0.8, 0.8)), lights=ls,
                     camera=Camera(width=image, height=image))
    return scene, ls, D * scale


def _rmse(a, b):
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)))


# --- 1. forward rendering ------------------------------------------------------------------------

def forward(T, quick):
    import mitsuba as mi
    from .._render.mitsuba_plugin import scene_dict
    scene, lights, _ = _sphere_problem(T, image=64 if quick else 128)
    scene = replace(scene, lights=lights[:1], material=Material(albedo=(0.8, 0.5, 0.2), ks=0.3, shininess=40))
    ref = render_mitsuba(scene, spp=256 if quick else 2048, seed=99)[0]
    rows = []
    for ss in ((1, 2, 4) if quick else (1, 2, 3, 4, 6, 8)):
        first, med, img = timed(lambda: render(scene, supersample=ss, T=T)[0])
        rows.append({"method": "shader", "samples_per_pixel": ss * ss, "first_call_s": first, "median_s": med,
                     "rmse": _rmse(to_numpy(img, scene.camera), ref)})
    for name, model in (("mitsuba plugin (tangent)", "tangent"), ("mitsuba bumpmap", "mitsuba")):
        ms = mi.load_dict(scene_dict(scene, model, "bilinear", "direct"))
        for spp in ((1, 4, 16, 64) if quick else (1, 4, 16, 64, 256)):
            first, med, img = timed(lambda: mi.render(ms, spp=spp, seed=1))
            rows.append({"method": name, "samples_per_pixel": spp, "first_call_s": first, "median_s": med,
                         "rmse": _rmse(np.array(img)[..., :3], ref)})
    return rows, float(np.sqrt(np.mean(ref.astype(np.float64) ** 2)))


def environment_forward(T, quick):
    """Under environment light: the shader's image error and time against Mitsuba's path tracer
    (bumpfit's BSDF, max_depth 2) at increasing spp, both against a high-spp Mitsuba reference
    of the orange under the embedded sky with a glossy lobe."""
    import mitsuba as mi
    from .._render.mitsuba_plugin import scene_dict
    from .._scene.environment import LatLongEnvironment, default_environment
    scene, _, _ = _sphere_problem(T, image=48 if quick else 96)
    env = LatLongEnvironment(default_environment(64 if quick else 128, 128 if quick else 256), T=T)
    scene = replace(scene, lights=[], environment=env,
                    material=Material(albedo=(0.85, 0.38, 0.06), ks=0.25, shininess=50.0))
    ms = mi.load_dict(scene_dict(scene, "tangent", "bilinear", "path", max_depth=2))
    ref = np.mean([np.array(mi.render(ms, spp=1024 if quick else 8192, seed=100 + s))[..., :3]
                   for s in range(2)], 0)
    rows = []
    for ss in ((1, 2) if quick else (1, 2, 3, 4)):
        first, med, img = timed(lambda: render(scene, supersample=ss, T=T)[0])
        rows.append({"method": "shader (environment)", "samples_per_pixel": ss * ss, "first_call_s": first,
                     "median_s": med, "rmse": _rmse(to_numpy(img, scene.camera), ref)})
    for spp in ((4, 16, 64) if quick else (4, 16, 64, 256, 1024)):
        first, med, img = timed(lambda: mi.render(ms, spp=spp, seed=1))
        rows.append({"method": "mitsuba plugin (environment)", "samples_per_pixel": spp, "first_call_s": first,
                     "median_s": med, "rmse": _rmse(np.array(img)[..., :3], ref)})
    return rows


def environment_term_costs(T, n):
    """ns per point of each environment term (median, compile excluded): the sun as a light, the
    sky's diffuse irradiance at three spherical-harmonic orders, the glossy models, the mirror."""
    from .._render.env_lighting import EnvLightingOptions, lighting_of
    from .._render.brdf import brdf_cos
    from .._scene.environment import LatLongEnvironment, default_environment
    from .validate import _time
    rng = np.random.default_rng(5)
    def unit(a):
        return a / np.linalg.norm(a, axis=1, keepdims=True)
    n_np = unit(rng.normal(size=(n, 3)) + [0, 0, 2])
    v_np = unit(n_np + rng.normal(size=(n, 3)) * 0.3)
    N = T.Array3(*(T.Float(n_np[:, c].astype(np.float32)) for c in range(3)))
    V = T.Array3(*(T.Float(v_np[:, c].astype(np.float32)) for c in range(3)))
    dr.make_opaque(N, V)
    env = LatLongEnvironment(default_environment(), T=T)
    rows = []

    def add(what, fn):
        first, med = _time(fn)
        rows.append({"what": what, "n": n, "first_call_s": first, "median_s": med, "ns_per_point": med / n * 1e9})
    light = lighting_of(env, EnvLightingOptions())
    sun = light.suns[0]
    add("sun (a directional light, Lambert + Blinn-Phong)",
        lambda: brdf_cos(N, sun.direction, V, T.vec3((0.8, 0.5, 0.2)), 0.25, 50.0) * sun.irradiance)
    for order in (2, 6, 8):
        lit = lighting_of(env, EnvLightingOptions(sh_order=order))
        add(f"sky diffuse, spherical harmonics to band {order}", lambda: lit.irradiance(N))
    ids = dr.arange(T.UInt, n)
    for glossy, M in (("prefiltered", 1), ("sampled", 8), ("sampled", EnvLightingOptions().glossy_samples), ("quadrature", 16)):
        lit = lighting_of(env, EnvLightingOptions(glossy=glossy, glossy_samples=M))
        label = glossy if glossy == "prefiltered" else f"{glossy}, {M} directions"
        add(f"sky glossy, {label}", lambda: lit.glossy(N, N, V, 0.25, 50.0, ids))
    add("mirror lookup (full map)", lambda: env.eval(2.0 * dr.dot(N, V) * N - V))
    return rows


# --- 3. fitting -----------------------------------------------------------------------------------

def fitting(T, quick):
    from .baselines import mitsuba_recipe, photometric_stereo_sphere
    from .._fit.metrics import height_metrics
    from .._fit.observe import observed_mask
    from .._render.shader import trace
    scene, lights, truth = _sphere_problem(T)
    flat = replace(scene, height=None)
    # stratified, as the demo's photographs: at 256 spp a quarter of the independent sampler's
    # antialiasing noise, which set the fits' floor (0.020 on independent targets, README)
    targets = render_mitsuba(scene, spp=64 if quick else 256, seed=7, sampler=TARGET_SAMPLER)
    mask, _ = observed_mask(trace(scene, T, 1), lights, truth.shape, True, None, T)
    n_it = 150 if quick else 1500
    # 8 x 8 sub-samples: the targets' bilinear height turns their normals at every texel edge, and
    # fewer sub-samples alias it (4 x 4 plateaus at 0.021 on 4096-spp targets, 8 x 8 at 0.009)
    ss = FIT_SUPERSAMPLE
    # the targets' noise is their antialiasing (point lights, random positions in each pixel),
    # which the model's own variance over a pixel's sub-samples predicts: weighing each pixel by
    # it after a fifth of the iterations (README: Which settings)
    weighted = dict(reweigh_at=n_it // 5, noise_from="pixel")
    methods = [(DEFAULT_FIT, dict(optimizer="adam", levels=5, supersample=ss)),
               (WEIGHTED_FIT, dict(optimizer="adam", levels=5, supersample=ss, **weighted)),
               ("bumpfit lbfgs, pyramid 5", dict(optimizer="lbfgs", levels=5, supersample=ss))]
    if not quick:
        methods += [("bumpfit ncg, pyramid 5", dict(optimizer="ncg", levels=5, supersample=ss)),
                    ("bumpfit adam, texels, coarse-to-fine", dict(optimizer="adam", levels=1, supersample=ss,
                                                                  schedule=((16, 32), (32, 64), (64, 128)))),
                    ("bumpfit adam, pyramid 5, 4 x 4 sub-samples", dict(optimizer="adam", levels=5, supersample=4)),
                    ("bumpfit adam, pyramid 5, 1 spp", dict(optimizer="adam", levels=5, supersample=1))]
    curves, summary = {}, {}
    for name, kw in methods:
        cfg = FitConfig(iterations=n_it if kw["optimizer"] == "adam" else n_it // 2,
                           schedule=kw.pop("schedule", (truth.shape,)), **kw)
        r = fit(flat, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False)
        curves[name] = [(row["seconds"], row["height_rel_rmse"]) for row in r.log if row.get("height_rel_rmse") is not None]
        summary[name] = {k: r.metrics[k] for k in ("height_rel_rmse", "normal_mae_deg", "seconds", "iterations")}
    if not quick:
        cfg = FitConfig(iterations=100, schedule=(truth.shape,), backend="mitsuba", spp=4)
        r = fit(flat, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False)
        name = "bumpfit adam, mitsuba backend, 4 spp"
        curves[name] = [(row["seconds"], row["height_rel_rmse"]) for row in r.log if row.get("height_rel_rmse") is not None]
        summary[name] = {k: r.metrics[k] for k in ("height_rel_rmse", "normal_mae_deg", "seconds", "iterations")}
    h, log = mitsuba_recipe(flat, lights, targets, truth.shape, 0.01, iterations=40 if quick else 200, T=T,
                            on_iteration=lambda it, s, hw: height_metrics(hw, truth, mask) if (it + 1) % 10 == 0 else None)
    name = RECIPE
    curves[name] = [(row["seconds"], row["height_rel_rmse"]) for row in log if "height_rel_rmse" in row]
    summary[name] = dict(height_metrics(h, truth, mask), seconds=log[-1]["seconds"], iterations=len(log))
    t0 = time.perf_counter()
    z, _, good = photometric_stereo_sphere(flat, lights, targets, truth.shape, T)
    ps_s = time.perf_counter() - t0
    name = "peer: photometric stereo (Woodham + Frankot-Chellappa)"
    m = height_metrics(z, truth, mask & good)
    curves[name] = [(ps_s, m["height_rel_rmse"])]
    summary[name] = dict(m, seconds=ps_s, iterations=1)
    return curves, summary, float(mask.mean())


DEFAULT_FIT = "bumpfit adam, pyramid 5 (default)"
WEIGHTED_FIT = "bumpfit adam, pyramid 5, weighed by pixel variance (--reweigh-at, --noise-from pixel)"
RECIPE = "peer: Mitsuba recipe (bumpmap, direct 4 spp, Adam)"


def _at_time(curve, t):
    """A (seconds, error) curve's error at wall time t (its first point if it starts later)."""
    before = [e for s, e in curve if s <= t]
    return before[-1] if before else curve[0][1]


def ratios(curves, summary):
    """bumpfit's default against the recipe at equal wall time and to equal error (and the
    pixel-variance-weighted fit's error at the recipe's time)."""
    ours, rec = curves[DEFAULT_FIT], curves[RECIPE]
    t_rec, e_rec = rec[-1]
    ours_at_equal_time = _at_time(ours, t_rec)
    rec_best = min(e for _, e in rec)
    ours_to_rec_best = next((t for t, e in ours if e <= rec_best), None)
    rec_to_ours_final = next((t for t, e in rec if e <= ours[-1][1]), None)
    out = {"height_error_ratio_at_equal_time": ours_at_equal_time / e_rec,
           "recipe_seconds": t_rec, "recipe_final_error": e_rec, "bumpfit_error_at_that_time": ours_at_equal_time,
           "time_ratio_to_reach_recipe_best_error": (ours_to_rec_best / t_rec) if ours_to_rec_best else None,
           "recipe_reaches_bumpfit_final_error": rec_to_ours_final is not None,
           "bumpfit_final_error": ours[-1][1], "bumpfit_seconds": ours[-1][0]}
    if WEIGHTED_FIT in curves:
        e_w = _at_time(curves[WEIGHTED_FIT], t_rec)
        out.update(weighted_error_at_that_time=e_w, weighted_height_error_ratio_at_equal_time=e_w / e_rec)
    return out


# --- 4. scaling -----------------------------------------------------------------------------------

def _iteration_problem(T, image, lights, texels):
    """The bench's fit problem at one size: the sphere's shader problem (zero targets), its
    value-and-gradient's objective, and the unknowns' starting values."""
    from .._fit.shader_problem import ShaderProblem
    scene, ls, _ = _sphere_problem(T, texels=texels, image=image, lights=lights)
    targets = [np.zeros((image, image, 3), np.float32)] * lights
    cfg = FitConfig(schedule=(texels,), supersample=1)
    problem = ShaderProblem(replace(scene, height=None), ls, targets, 0.01, cfg, T)
    return problem, (lambda v, p: p.loss(v["x"], texels)), T.Float(np.zeros(texels[0] * texels[1], np.float32))


def _iteration_step(grads, problem, x):
    """One iteration as the fit runs it: fresh unknowns (a copy of ``x``), loss and gradient."""
    def step():
        v = {"x": type(x)(x)}
        dr.make_opaque(v)
        loss, g = grads(v, problem)
        dr.eval(loss, g["x"])
        return g["x"]
    return step


def iteration_cost(T, image, lights, texels, memory=False, frozen=True):
    """(first, median) seconds of one fit iteration (all lights rendered + backward), as the fit
    runs it (its value-and-gradient frozen by default: replays skip Python's tracing); with
    ``memory`` also Dr.Jit's peak allocation (MB) from building the problem to the last repeat."""
    backend = dr.JitBackend.CUDA if _variant().startswith("cuda") else dr.JitBackend.LLVM
    if memory:
        dr.sync_thread()
        dr.flush_malloc_cache()
        dr.detail.malloc_clear_statistics()
    step = iteration_step(T, image, lights, texels, frozen)
    first, med, _ = timed(step, repeats=ITERATION_REPEATS)
    if memory:
        return first, med, dr.detail.malloc_watermark(backend) / 2 ** 20
    return first, med


def iteration_step(T, image, lights, texels, frozen=True):
    """One fit iteration at a size, as a function (not yet called: its first call records)."""
    from .._fit.objective import gradient_function
    problem, objective, x = _iteration_problem(T, image, lights, texels)
    return _iteration_step(gradient_function(objective, freeze=frozen and problem.freezable), problem, x)


def interleaved_medians(steps, rounds=INTERLEAVED_ROUNDS, per_round=ITERATION_REPEATS // INTERLEAVED_ROUNDS + 1,
                        warm_up=False):
    """Median seconds of each of ``steps``, timed in ``rounds`` rounds that take each step in
    turn (with ``warm_up``, each called once first, untimed: a frozen step's first call records).
    On a VM whose speed drifts by up to 2x within minutes, sizes timed one after another read
    the drift into their ratio (three bench runs read the lights' exponent 0.59, 0.84 and 0.89);
    interleaved, every size samples the same stretch of time (two runs: 0.69, 0.73)."""
    times = [[] for _ in steps]
    if warm_up:
        for step in steps:
            step()
        dr.sync_thread()
    for _ in range(rounds):
        for i, step in enumerate(steps):
            for _ in range(per_round):
                t0 = time.perf_counter()
                step()
                dr.sync_thread()
                times[i].append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in times]


def iteration_flops(T, image, lights, texels):
    """Floating-point operations of one fit iteration, counted in its kernels' IR (see
    ``kernel_flops``; traced, not replayed: a replay's kernels carry no IR). Their growth with a
    size is what a machine without any fixed cost would show as its time exponent."""
    from .._fit.objective import gradient_function
    problem, objective, x = _iteration_problem(T, image, lights, texels)
    step = _iteration_step(gradient_function(objective, freeze=False), problem, x)
    step()
    return kernel_flops(step)[0]


# --- flops from the kernels themselves -------------------------------------------------------------

_FLOP_OPS = re.compile(r"= (fadd|fsub|fmul|fdiv|fneg) |@llvm\.(fma|fmuladd|sqrt)\.v|(rsqrt)")
FLOP_WEIGHTS = {"fadd": 1, "fsub": 1, "fmul": 1, "fdiv": 1, "fneg": 1, "fma": 2, "fmuladd": 2, "sqrt": 1,
                "rsqrt": 1}


def ir_flops_per_lane(ir: str):
    """Floating-point operations per lane in one kernel's LLVM IR as Dr.Jit emits it (before
    LLVM optimises it): each vector instruction in the kernel's straight-line body does one
    operation per lane; fma counts 2; transcendental functions appear expanded into these."""
    counts = {}
    for line in ir.splitlines():
        if line.lstrip().startswith(("declare", "attributes", "define")):
            continue                        # the intrinsics' declarations are not operations
        for m in _FLOP_OPS.finditer(line):
            k = m.group(1) or m.group(2) or m.group(3)
            counts[k] = counts.get(k, 0) + 1
    return sum(FLOP_WEIGHTS[k] * v for k, v in counts.items()), counts


def kernel_flops(fn, repeats=1):
    """Run ``fn`` with Dr.Jit's kernel history on: (total flops, kernel seconds, launches),
    flops per kernel = its IR's flops per lane x its lanes, kernel seconds as Dr.Jit measured them
    (execution only: no tracing, compilation or Python), their median over ``repeats`` runs (one
    run of a few small kernels read 2.3x its timed median once on a noisy VM)."""
    runs = []
    for run in range(repeats):
        dr.sync_thread()
        dr.kernel_history()                     # drop what came before
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            fn()
            dr.sync_thread()
            history = dr.kernel_history()
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        flops, seconds, launches = 0.0, 0.0, 0
        for k in history:
            if k.get("type") != dr.KernelType.JIT or "ir" not in k:
                continue
            if run + 1 == repeats:              # the same kernels every run: count them once
                per_lane, _ = ir_flops_per_lane(k["ir"].getvalue())
                flops += per_lane * k["size"]
            seconds += k["execution_time"] / 1e3
            launches += 1
        runs.append((flops, seconds, launches))
    flops, _, launches = runs[-1]
    return flops, float(np.median([seconds for _, seconds, _ in runs])), launches


def _variant():
    from .._base.backend import variant
    return variant()


# each axis's exponent is fitted over its sizes from these on: issue 17 asks for it between 128^2 and
# 512^2 pixels and between 4 and 32 lights; the smaller sizes are timed for the plot only
SCALING_FIT_FROM = {"pixels": 128 * 128, "lights": 4, "texels": 2 * 32 * 32}


def scaling(T, quick):
    sweeps = {"pixels": [((s, 8, (64, 128)), s * s) for s in ((64, 128, 256) if quick else (64, 128, 256, 512))],
              "lights": [((128, k, (64, 128)), k) for k in ((1, 4, 16) if quick else (1, 2, 4, 8, 16, 32))],
              "texels": [((128, 8, (h, 2 * h)), 2 * h * h) for h in ((16, 64, 256) if quick else (16, 32, 64, 128, 256))]}
    rows, exps, work = [], {}, {}
    for axis, configs in sweeps.items():
        xs, fs, axis_rows = [], [], []
        for (image, lights, texels), x in configs:
            # each size alone first, for its first call and its peak memory
            first, med, mem = iteration_cost(T, image, lights, texels, memory=True)
            flops = iteration_flops(T, image, lights, texels)
            axis_rows.append({"axis": axis, "x": x, "image": image, "lights": lights, "texels": f"{texels[0]}x{texels[1]}",
                              "first_call_s": first, "median_s_alone": med, "peak_drjit_mb": mem, "mflop": flops / 1e6})
            xs.append(x)
            fs.append(flops)
        # then the axis's sizes timed together, interleaved: the exponents are ratios between them
        steps = [iteration_step(T, image, lights, texels) for (image, lights, texels), _ in configs]
        ts = interleaved_medians(steps, warm_up=True)
        del steps
        gc.collect()        # the frozen steps sit in cycles: freed now, or the next axis's peaks include them
        for row, med in zip(axis_rows, ts):
            row["median_s"] = med
        rows += axis_rows
        exps[axis] = scaling_exponent(xs, ts, SCALING_FIT_FROM[axis])
        work[axis] = scaling_exponent(xs, fs, SCALING_FIT_FROM[axis])
    return rows, exps, work


def scaling_exponent(xs, ts, fit_from):
    """The slope of log t against log x over the sizes from ``fit_from`` on (None below two, or
    where a t is not positive)."""
    keep = [(x, t) for x, t in zip(xs, ts) if x >= fit_from]
    if len(keep) < 2 or min(t for _, t in keep) <= 0:     # (no flops counted: a backend without LLVM IR)
        return None
    x, t = np.log(np.array(keep, np.float64)).T
    return float(np.polyfit(x, t, 1)[0])


# --- 5. the machine's ceiling ---------------------------------------------------------------------

# independent fma chains per lane tried for the ceiling: one chain is bound by the fma's latency
# (4-5 cycles), not its throughput; a 2-core EPYC (AVX2) read 31.9 GFLOP/s with one chain and
# 182 with 8 (12: 183, 16: 128, its 16 vector registers spilled), so the ceiling is the best
CEILING_CHAINS = (1, 4, 8, 12, 16)


def ceiling(T, quick):
    """The machine's fma throughput (GFLOP/s): ``steps`` dependent fmas on each of ``chains``
    independent values per lane, best over CEILING_CHAINS (enough independent chains hide the
    fma's latency; too many spill registers). Returns the best and every count's reading."""
    n, steps = 1 << 20, (64 if quick else 256)
    rng = np.random.default_rng(0)
    c = T.Float(rng.uniform(0.1, 0.2, n).astype(np.float32))
    dr.make_opaque(c)
    readings = {}
    for chains in CEILING_CHAINS:
        x0 = [T.Float(rng.uniform(0.0, 0.5, n).astype(np.float32)) for _ in range(chains)]
        dr.make_opaque(*x0)

        def fma_chains():
            # y <- y * y + c: each step depends on the last and, unlike y * 0.999 + 0.001 with
            # literal constants, cannot be folded by fast-math reassociation
            ys = [T.Float(x) for x in x0]
            for _ in range(steps):
                ys = [dr.fma(y, y, c) for y in ys]
            dr.eval(ys)
            return ys
        first, med, _ = timed(fma_chains)
        readings[chains] = {"fma_gflops": 2 * steps * chains * n / med / 1e9, "first_call_s": first, "median_s": med}
    best = max(readings, key=lambda k: readings[k]["fma_gflops"])
    return dict(readings[best], chains=best, elements=n, steps=steps,
                by_chains={str(k): v["fma_gflops"] for k, v in readings.items()})


def shader_throughput(T, peak_gflops, quick):
    """Pixel-light evaluations per second, forward and forward + backward (the fit's frozen
    iteration), and the forward kernels' flops (counted in their IR, kernel_flops) per second
    of kernel execution and of wall time, against the FMA ceiling measured in the same run."""
    image, lights = (128, 8) if quick else (256, 8)
    first_f, med_f, _ = timed(lambda: _forward_only(T, image, lights), repeats=ITERATION_REPEATS)
    first_b, med_b = iteration_cost(T, image, lights, (64, 128))
    evals = image * image * lights
    flops, kernel_s, launches = kernel_flops(lambda: _forward_only(T, image, lights), repeats=ITERATION_REPEATS)
    return {"pixel_light_evals_per_s_forward": evals / med_f, "pixel_light_evals_per_s_forward_backward": evals / med_b,
            "forward_flops_ir": flops, "forward_flops_per_pixel_light": flops / evals,
            "forward_kernel_launches": launches, "forward_kernel_s": kernel_s,
            "forward_gflops_kernel": flops / max(kernel_s, 1e-12) / 1e9,
            "forward_gflops_wall": flops / med_f / 1e9,
            "fraction_of_fma_peak_forward_kernel": flops / max(kernel_s, 1e-12) / 1e9 / peak_gflops,
            "fraction_of_fma_peak_forward": flops / med_f / 1e9 / peak_gflops,
            "first_call_forward_s": first_f, "first_call_backward_s": first_b, "image": image, "lights": lights}


def _forward_only(T, image, lights):
    """The fit's loss alone (every light, one kernel), frozen as the fit's iteration is, on
    fresh unknowns copied on the device as ``_iteration_step`` takes them (the fit's unknowns
    live there: made from numpy on every call, they cost this 256^2 x 8 call 35 of ~410 us)."""
    from .._fit.shader_problem import ShaderProblem
    key = (image, lights)
    if key not in _forward_only.cache:
        scene, ls, _ = _sphere_problem(T, image=image, lights=lights)
        targets = [np.zeros((image, image, 3), np.float32)] * lights
        problem = ShaderProblem(replace(scene, height=None), ls, targets, 0.01, FitConfig(schedule=((64, 128),)), T)
        x = T.Float(np.zeros(64 * 128, np.float32))
        _forward_only.cache[key] = (problem, dr.freeze(lambda v, p: p.loss(v, (64, 128))), x)
    problem, loss_of, x = _forward_only.cache[key]
    v = type(x)(x)
    dr.make_opaque(v)
    loss = loss_of(v, problem)
    dr.eval(loss)
    return loss


_forward_only.cache = {}


# --- the report -------------------------------------------------------------------------------

def _plots(out, fwd_rows, curves, scale_rows, exps):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .._base.files import atomic_path

    def save(fig, name):
        with atomic_path(out / name, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=90, format="png")
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 5), constrained_layout=True)
    for method in sorted({r["method"] for r in fwd_rows}):
        rows = [r for r in fwd_rows if r["method"] == method]
        ax.loglog([r["median_s"] for r in rows], [r["rmse"] for r in rows], "-o", label=method)
        for r in rows:
            ax.annotate(str(r["samples_per_pixel"]), (r["median_s"], r["rmse"]), fontsize=7)
    ax.set_xlabel("seconds per image (median, compile excluded)")
    ax.set_ylabel("RMSE against a converged Mitsuba reference")
    ax.set_title("forward rendering: time against error (labels: samples per pixel)")
    ax.legend(fontsize=8)
    save(fig, "forward_pareto.png")

    fig, ax = plt.subplots(figsize=(11, 5), constrained_layout=True)
    for name, pts in curves.items():
        t, e = zip(*pts)
        ax.loglog(t, e, "o" if len(pts) == 1 else "-", label=name, ms=6)
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("height RMSE / true spread (observed texels)")
    ax.set_title("fitting: error against time, Mitsuba-rendered targets")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    save(fig, "pareto.png")

    fig, axes = plt.subplots(1, 3, figsize=(14, 4), constrained_layout=True)
    for ax, axis, label in zip(axes, ("pixels", "lights", "texels"), ("image pixels", "lights", "height-map texels")):
        rows = [r for r in scale_rows if r["axis"] == axis]
        ax.loglog([r["x"] for r in rows], [r["median_s"] for r in rows], "-o", label="seconds per iteration")
        ax.set_xlabel(label)
        ax.set_ylabel("seconds per iteration (median)")
        ax.set_title(f"{label}: exponent {exps[axis]:.2f}" if exps.get(axis) is not None else label)
        ax2 = ax.twinx()
        ax2.semilogx([r["x"] for r in rows], [r["peak_drjit_mb"] for r in rows], "C1.--")
        ax2.set_ylabel("Dr.Jit peak allocation (MB)", color="C1")
    save(fig, "scaling.png")


def _markdown(res):
    r, c, th = res["ratios"], res["ceiling"], res["throughput"]
    lines = [f"Measured {res['date']} on {res['machine']} (`bumpfit bench{' --quick' if res['quick'] else ''}`, one process).", "",
             "| comparison (same run) | result |", "|---|---|",
             f"| bumpfit default fit vs Mitsuba's recipe, at the recipe's wall time ({r['recipe_seconds']:.1f} s) | height error ratio {r['height_error_ratio_at_equal_time']:.3f} ({r['bumpfit_error_at_that_time']:.4f} vs {r['recipe_final_error']:.4f}) |",
             *([f"| the same, the fit weighed by each pixel's variance over its sub-samples | height error ratio {r['weighted_height_error_ratio_at_equal_time']:.3f} ({r['weighted_error_at_that_time']:.4f}) |"]
               if "weighted_height_error_ratio_at_equal_time" in r else []),
             "| time for bumpfit to reach the recipe's best error | "
             + (f"{r['time_ratio_to_reach_recipe_best_error']:.3f} x the recipe's time |" if r["time_ratio_to_reach_recipe_best_error"] else "n/a |"),
             f"| the recipe reaching bumpfit's final error ({r['bumpfit_final_error']:.4f}) | {'yes' if r['recipe_reaches_bumpfit_final_error'] else 'never (it plateaus)'} |",
             f"| shader vs Mitsuba at equal image error | {res['forward_equal_error']} |",
             f"| the same under environment light (embedded sky, glossy orange) | {res['environment_equal_error']} |",
             f"| shader throughput vs the measured FMA ceiling ({c['fma_gflops']:.1f} GFLOP/s, {c['chains']} independent fma chains a lane; one chain: {c['by_chains']['1']:.1f}) | {100 * th['fraction_of_fma_peak_forward']:.1f}% forward in wall time ({100 * th['fraction_of_fma_peak_forward_kernel']:.1f}% of its kernels' execution time as Dr.Jit's kernel history records it; flops counted in the kernels' IR: {th['forward_flops_per_pixel_light']:.0f} per pixel-light); {th['pixel_light_evals_per_s_forward'] / 1e6:.1f} M pixel-light evaluations/s; {th['pixel_light_evals_per_s_forward_backward'] / 1e6:.1f} M/s forward+backward) |",
             "", "| method | height RMSE / spread | normal MAE (deg) | seconds | iterations |", "|---|---|---|---|---|"]
    for name, s in res["fit_summary"].items():
        nm = s.get("normal_mae_deg")
        lines.append(f"| {name} | {s['height_rel_rmse']:.4f} | {nm:.3f} |" if nm is not None else f"| {name} | {s['height_rel_rmse']:.4f} | - |")
        lines[-1] += f" {s['seconds']:.1f} | {s['iterations']} |"
    lines += ["", "| per-point cost (ns, median, compile excluded) | |", "|---|---|"]
    lines += [f"| {r['what']} | {r['ns_per_normal']:.2f} |" for r in res["normal_models"]]
    lines += [f"| {r['what']} | {r['ns_per_point']:.2f} |" for r in res["environment_terms"]]
    lines += ["", "Derivative schemes, mean normal error against the analytic derivative (deg; sine of k waves on a "
              "64 x 128 grid, amplitude 0.01): " + "; ".join(f"{r['scheme']} k={r['frequency']}: {r['mean_deg']:.3g}"
                                                           for r in res["scheme_errors"]) + "."]
    lines += ["", "Scaling exponents (time per iteration ~ x^e): " + ", ".join(f"{k} {v:.2f}" for k, v in res["scaling_exponents"].items() if v is not None) + "."]
    lines += ["Work exponents (the iteration's kernels' floating-point operations ~ x^e, counted in their IR: "
              "what a machine without fixed costs would show): " + ", ".join(
                  f"{k} {v:.2f}" for k, v in res["work_exponents"].items() if v is not None) + "."]
    return "\n".join(lines) + "\n"


def _equal_error(fwd_rows, shader_name="shader", mitsuba_name="mitsuba plugin (tangent)"):
    """Time ratio shader : Mitsuba plugin at the shader's best error (interpolated on Mitsuba's curve)."""
    sh = [r for r in fwd_rows if r["method"] == shader_name]
    mi_rows = sorted([r for r in fwd_rows if r["method"] == mitsuba_name], key=lambda r: r["median_s"])
    best = min(sh, key=lambda r: r["rmse"])
    for a, b in zip(mi_rows, mi_rows[1:]):
        if a["rmse"] >= best["rmse"] >= b["rmse"]:
            t = (math.log(best["rmse"]) - math.log(a["rmse"])) / (math.log(b["rmse"]) - math.log(a["rmse"]))
            t_mi = math.exp(math.log(a["median_s"]) + t * (math.log(b["median_s"]) - math.log(a["median_s"])))
            return (f"shader {best['samples_per_pixel']} spp reaches RMSE {best['rmse']:.2e} in {best['median_s'] * 1e3:.1f} ms; "
                    f"Mitsuba needs ~{t_mi * 1e3:.0f} ms: time ratio {best['median_s'] / t_mi:.3f}")
    m = min(mi_rows, key=lambda r: r["rmse"])
    if m["rmse"] > best["rmse"]:
        return (f"Mitsuba never reaches the shader's RMSE {best['rmse']:.2e} within {m['samples_per_pixel']} spp "
                f"(best {m['rmse']:.2e} in {m['median_s'] * 1e3:.0f} ms vs the shader's {best['median_s'] * 1e3:.1f} ms)")
    return "Mitsuba's curve does not bracket the shader's error"


def _machine():
    import os
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from .._base.backend import variant
    return f"{model}, {os.cpu_count()} cores, Dr.Jit {dr.__version__} {variant()}"


def run_bench(out, quick=False, progress=True):
    from tqdm.auto import tqdm
    from .._base.backend import array_namespace
    from .._base.files import write_json
    from .._base.files import write_csv
    from .validate import time_models
    T = array_namespace()
    out = Path(out)
    res = {"date": time.strftime("%Y-%m-%d"), "quick": quick, "machine": _machine()}
    steps = tqdm(total=6, desc="bench", disable=not progress)
    fwd_rows, ref_rms = forward(T, quick)
    res["forward"], res["forward_reference_rms"] = fwd_rows, ref_rms
    res["forward_equal_error"] = _equal_error(fwd_rows)
    steps.update()
    env_rows = environment_forward(T, quick)
    res["environment_forward"] = env_rows
    res["environment_equal_error"] = _equal_error(env_rows, "shader (environment)", "mitsuba plugin (environment)")
    res["environment_terms"] = environment_term_costs(T, n=100_000 if quick else 1_000_000)
    steps.update()
    res["normal_models"] = time_models(T, n=200_000 if quick else 2_000_000)
    from .validate import sweep_schemes
    res["scheme_errors"] = sweep_schemes(array_namespace(True), 0.01, frequencies=(4, 16) if quick else (2, 8, 32))
    steps.update()
    curves, summary, observed = fitting(T, quick)
    res["fit_curves"], res["fit_summary"], res["observed_fraction"] = curves, summary, observed
    res["ratios"] = ratios(curves, summary)
    steps.update()
    scale_rows, exps, work = scaling(T, quick)
    res["scaling"], res["scaling_exponents"], res["work_exponents"] = scale_rows, exps, work
    steps.update()
    res["ceiling"] = ceiling(T, quick)
    res["throughput"] = shader_throughput(T, res["ceiling"]["fma_gflops"], quick)
    steps.update()
    steps.close()
    write_json(out / "bench.json", res)
    write_csv(out / "forward.csv", fwd_rows)
    write_csv(out / "normal_models.csv", res["normal_models"])
    write_csv(out / "environment.csv", res["environment_forward"] + res["environment_terms"])
    write_csv(out / "scaling.csv", scale_rows)
    write_csv(out / "fit.csv", [dict(method=k, **v) for k, v in summary.items()])
    _plots(out, fwd_rows, curves, scale_rows, exps)
    (out / "bench.md").write_text(_markdown(res))
    return res
