"""The fit: the JAX bridge, convergence on a tiny scene, checkpoint and resume, the CLI."""

from dataclasses import replace

import numpy as np
import pytest

from bumpfit._fit.config import FitConfig, parse_schedule
from bumpfit._fit.shader_problem import ShaderProblem
from bumpfit._fit.driver import fit
from bumpfit._fit.checkpoint import load_checkpoint
from bumpfit._scene.geometry import Quad, Sphere
from bumpfit._scene.height import HeightField, orange_peel
from bumpfit._scene.scene import Camera, Material, Scene, rotating_light
from bumpfit._render.shader import render, to_numpy


def tiny_problem(T, surface=None, texels=(16, 32), image=48, lights=8, ks=0.0):
    surface = surface or Sphere()
    sphere = isinstance(surface, Sphere)
    D = orange_peel(*texels, seed=1, sphere=sphere, pit_radius=0.2)
    scene = Scene(surface=surface, height=HeightField(D, scale=0.01, wrap_u=sphere, T=T),
                  material=Material(albedo=(0.8, 0.8, 0.8), ks=ks, shininess=30),
                  camera=Camera(width=image, height=image))
    ls = [rotating_light(360 * k / lights, elevation_deg=25) for k in range(lights)]
    targets = [to_numpy(i, scene.camera) for i in render(scene, lights=ls, T=T)]
    return replace(scene, height=None), ls, targets, D * 0.01


def fit_interrupted(stop_after, *args, **kwargs):
    """fit(*args, **kwargs) stopped by a KeyboardInterrupt right after it wrote its
    ``stop_after``-th checkpoint (what a user's Ctrl-C leaves behind)."""
    import bumpfit._fit.driver as F
    real, calls = F._save_checkpoint, {"n": 0}

    def save_then_stop(*a, **k):
        real(*a, **k)
        calls["n"] += 1
        if calls["n"] == stop_after:
            raise KeyboardInterrupt
    F._save_checkpoint = save_then_stop
    try:
        with pytest.raises(KeyboardInterrupt):
            fit(*args, **kwargs)
    finally:
        F._save_checkpoint = real


def test_bridge_value_and_gradient_match_drjit(T):
    import jax
    import jax.numpy as jnp
    from bumpfit._fit.jax_bridge import make_jax_objective
    scene, lights, targets, _ = tiny_problem(T, texels=(8, 16), image=24)
    cfg = FitConfig(schedule=((8, 16),))
    problem = ShaderProblem(scene, lights, targets, 0.01, cfg, T)
    x0 = np.random.default_rng(0).normal(size=8 * 16) * 0.3
    loss_dr, grad_dr = problem.value_and_grad(x0, (8, 16))
    f = make_jax_objective(lambda x: problem.value_and_grad(x, (8, 16)), x0.size)
    x = jnp.asarray(x0, jnp.float32)
    for fn in (jax.value_and_grad(f), jax.jit(jax.value_and_grad(f))):       # eager, then jitted
        value, grad = fn(x)
        assert float(value) == pytest.approx(loss_dr, rel=1e-6)                # float32 transfer
        assert np.allclose(np.asarray(grad), grad_dr, rtol=1e-5, atol=1e-6 * np.abs(grad_dr).max())
    # a cotangent other than 1 scales the gradient
    g2 = jax.grad(lambda y: 3.0 * f(y))(x)
    assert np.allclose(np.asarray(g2), 3 * grad_dr, rtol=1e-5, atol=3e-6 * np.abs(grad_dr).max())


@pytest.mark.parametrize("optimizer", ["adam", "lbfgs"])
def test_tiny_fit_converges_from_flat(T, optimizer):
    scene, lights, targets, truth = tiny_problem(T)
    cfg = FitConfig(optimizer=optimizer, iterations=300, schedule=((16, 32),), levels=3)
    result = fit(scene, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False)
    m = result.metrics
    assert m["observed_fraction"] > 0.1
    # flat start: relative error 1 by construction; noise-free, same model: it must get close
    assert m["height_rel_rmse"] < 0.05, m
    assert m["normal_mae_deg"] < 0.1, m
    assert np.all(np.isfinite(result.height)) and all(np.all(np.isfinite(r)) for r in result.renders)
    assert result.log[0]["loss"] > 10 * result.log[-1]["loss"]


def test_render_images_renders_only_the_chosen_images(T):
    scene, lights, targets, truth = tiny_problem(T, texels=(8, 16), image=24, lights=4)
    cfg = FitConfig(iterations=4, schedule=((8, 16),), levels=2)
    every = fit(scene, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False)
    some = fit(scene, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False, render_images=[1, 3])
    assert [r is None for r in some.renders] == [True, False, True, False]
    for k in (1, 3):        # the same image as when every image is rendered
        np.testing.assert_allclose(some.renders[k], every.renders[k], rtol=1e-5, atol=1e-7)


def test_huber_knee_follows_the_exposure(T):
    """--huber-delta is relative to the targets' mean radiance: an exposure 4x brighter moves
    the knee with it, and the loss at any height scales as the images do (Huber is linear in
    the residual's scale once the knee scales too)."""
    scene, lights, targets, truth = tiny_problem(T, texels=(8, 16), image=24, lights=4)
    cfg = FitConfig(schedule=((8, 16),), loss="huber", huber_delta=0.05, smoothness=0.0)
    dim = ShaderProblem(scene, lights, targets, 0.01, cfg, T)
    bright = ShaderProblem(replace(scene, material=replace(scene.material, albedo=(3.2, 3.2, 3.2))), lights,
                           [4.0 * t for t in targets], 0.01, cfg, T)
    assert bright.huber_delta == pytest.approx(4.0 * dim.huber_delta, rel=1e-5)
    x = np.random.default_rng(0).normal(size=8 * 16) * 0.5
    assert bright.value_and_grad(x, (8, 16))[0] == pytest.approx(4.0 * dim.value_and_grad(x, (8, 16))[0], rel=1e-4)


def test_coarse_to_fine_schedule_runs_and_converges(T):
    scene, lights, targets, truth = tiny_problem(T)
    cfg = FitConfig(iterations=300, schedule=((4, 8), (8, 16), (16, 32)), levels=2)
    result = fit(scene, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False)
    assert [r["resolution"] for r in result.log[::100]] == ["4x8", "8x16", "16x32"]
    assert result.metrics["height_rel_rmse"] < 0.1


def test_polygon_fit(T):
    scene, lights, targets, truth = tiny_problem(T, surface=Quad(), texels=(16, 16))
    cfg = FitConfig(iterations=300, schedule=((16, 16),), levels=3)
    m = fit(scene, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False).metrics
    assert m["height_rel_rmse"] < 0.05, m


def test_resume_reproduces_the_uninterrupted_run(T, tmp_path):
    scene, lights, targets, truth = tiny_problem(T)
    cfg = FitConfig(iterations=60, schedule=((8, 16), (16, 32)), levels=2, checkpoint_every=10)
    full = fit(scene, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False)
    ckpt = tmp_path / "checkpoint.npz"
    # inside the second stage: stage 1 writes at 10, 20 and its boundary; stage 2 at 10 -> stop
    fit_interrupted(4, scene, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False, checkpoint=ckpt)
    state = load_checkpoint(ckpt, cfg)
    assert state["stage"] == 1 and state["it"] == 10
    resumed = fit(scene, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False, checkpoint=ckpt, resume=True)
    # same arithmetic from the same state; reverse-mode scatter-adds may sum in another order
    # across threads, so allow float32 rounding of the height (scale 0.01: ~1e-9)
    assert np.allclose(resumed.height, full.height, atol=1e-8, rtol=0)
    assert len(resumed.log) == len(full.log)


def test_checkpoint_with_other_options_is_refused(T, tmp_path):
    from bumpfit._base.errors import BumpfitError
    scene, lights, targets, truth = tiny_problem(T, texels=(8, 16), image=24)
    ckpt = tmp_path / "c.npz"
    cfg = FitConfig(iterations=20, schedule=((8, 16),), checkpoint_every=5)
    F = pytest.importorskip("bumpfit._fit.checkpoint")
    F._save_checkpoint(ckpt, cfg, 0, 5, {"x": np.zeros(8 * 16)}, None, [], 1.0)
    with pytest.raises(BumpfitError, match="different fit options"):
        load_checkpoint(ckpt, replace(cfg, lr=0.5))


def test_unobserved_input_is_reported_not_hidden(T):
    """All lights behind the sphere: nothing is lit, so nothing is observed; the fit says so."""
    scene, _, _, truth = tiny_problem(T, texels=(8, 16), image=24)
    lights = [rotating_light(180, elevation_deg=0)] * 3
    targets = [to_numpy(i, scene.camera) for i in render(scene, lights=lights, T=T)]
    result = fit(scene, lights, targets, 0.01, FitConfig(iterations=10, schedule=((8, 16),)), truth=truth, T=T,
                 progress=False)
    assert result.metrics["observed_fraction"] == 0.0 and "warning" in result.metrics
    assert result.metrics["height_rel_rmse"] is None and np.all(np.isfinite(result.height))


def test_parse_schedule():
    assert parse_schedule("16x32,64x128") == ((16, 32), (64, 128))
    from bumpfit._base.errors import BumpfitError
    for bad in ("16", "0x4", "axb", ""):
        with pytest.raises(BumpfitError):
            parse_schedule(bad)


def specular_targets(T, lobe, **tiny):
    """Noise-free targets of the tiny sphere with albedo (0.7, 0.5, 0.3) and a ks 0.3, e 40 lobe
    of the given family; (a grey start without a lobe, the lights, the targets, the true height)."""
    scene, lights, _, truth = tiny_problem(T, **tiny)
    truth_scene = replace(scene, height=HeightField(truth / 0.01, scale=0.01, T=T),
                          material=Material(albedo=(0.7, 0.5, 0.3), ks=0.3, shininess=40, lobe=lobe))
    targets = [to_numpy(i, scene.camera) for i in render(truth_scene, lights=lights, T=T)]
    return replace(scene, material=Material(albedo=(0.5, 0.5, 0.5), ks=0.0, shininess=40)), lights, targets, truth


def test_joint_albedo_and_specular_recovery(T):
    """Albedo and the specular lobe, started from grey 0.5 and ks 0.05, recovered with D."""
    start, lights, targets, truth = specular_targets(T, "phong")
    cfg = FitConfig(iterations=1000, schedule=((16, 32),), levels=3, fit_albedo="constant", fit_specular=True)
    m = fit(start, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False).metrics
    # noise-free targets from the same model: everything is identifiable; 1% is far from the start
    assert np.allclose(m["fitted_albedo"], (0.7, 0.5, 0.3), rtol=0.01), m
    assert m["fitted_ks"] == pytest.approx(0.3, rel=0.02) and m["fitted_shininess"] == pytest.approx(40, rel=0.05)
    # the height converges more slowly when the albedo moves with it (seen 0.104 after 400
    # iterations, 0.070 after 1000, against 0.02 after 300 with the albedo known)
    assert m["height_rel_rmse"] < 0.1


@pytest.mark.parametrize("lobe", ["phong", "ggx"])
def test_auto_lobe_keeps_the_lobe_that_rendered_the_targets(T, tmp_path, monkeypatch, lobe):
    """cfg.lobe "auto": each lobe's material warmed up alone and the better fit kept. The
    winner's warm-up is the fit's own (logged as its first iterations, Adam going on from its
    state), so the fit is the one the right lobe named outright would give; a resume keeps
    the choice (made before the interrupt) or makes it again (interrupted while choosing)."""
    import bumpfit._fit.driver as F
    start, lights, targets, truth = specular_targets(T, lobe)
    cfg = FitConfig(iterations=200, schedule=((16, 32),), levels=3, fit_albedo="constant", fit_specular=True,
                    lobe="auto", checkpoint_every=50)
    run = lambda c, **k: fit(start, lights, targets, 0.01, c, truth=truth, T=T, progress=False, **k)
    auto = run(cfg)
    choice = auto.metrics["lobe_choice"]
    other = ({"phong", "ggx"} - {lobe}).pop()
    assert choice["lobe"] == lobe == auto.metrics["fitted_lobe"] and choice["iterations"] == 100
    assert choice["losses"][other] > 3 * choice["losses"][lobe], choice
    assert [row["iteration"] for row in auto.log] == list(range(1, 201))
    named = run(replace(cfg, lobe=lobe))
    assert np.allclose(auto.height, named.height, atol=1e-7, rtol=0)
    assert auto.metrics["height_rel_rmse"] < 0.5 * (auto.log[99]["height_rel_rmse"])
    # checkpoints every 50: each lobe's warm-up writes one (at 50, before the choice), the fit
    # its next at 150 (with the choice)
    for stop_after, chosen_before in ((1, False), (3, True)):
        ckpt = tmp_path / f"ck{stop_after}.npz"
        fit_interrupted(stop_after, start, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False,
                        checkpoint=ckpt)
        assert (load_checkpoint(ckpt, cfg)["lobe_choice"] is not None) == chosen_before
        real, calls = F._choose_lobe, []
        with monkeypatch.context() as patch:
            patch.setattr(F, "_choose_lobe", lambda *a, **k: calls.append(1) or real(*a, **k))
            resumed = run(cfg, checkpoint=ckpt, resume=True)
        assert len(calls) == (0 if chosen_before else 1)
        assert resumed.metrics["lobe_choice"]["lobe"] == lobe
        assert np.allclose(resumed.height, auto.height, atol=1e-7, rtol=0)


def test_a_lobe_whose_warm_up_diverges_is_not_chosen(T, monkeypatch):
    """A non-finite warm-up loss must lose the lobe choice (min() over a NaN depends on the
    order) and be reported as None (JSON has no NaN): the right lobe's warm-up made to read NaN."""
    import bumpfit._fit.driver as F
    start, lights, targets, truth = specular_targets(T, "phong", texels=(8, 16), image=24)
    cfg = FitConfig(iterations=40, schedule=((8, 16),), levels=2, fit_albedo="constant", fit_specular=True,
                    lobe="auto")
    real, calls = F._run_adam, []

    def phong_reads_nan(*a, **k):
        calls.append(1)
        if len(calls) == 1:         # the first warm-up is Blinn-Phong's (LOBES' order)
            record = a[7]
            a = a[:7] + (lambda it, loss, h: record(it, float("nan"), h),) + a[8:]
        return real(*a, **k)
    monkeypatch.setattr(F, "_run_adam", phong_reads_nan)
    m = fit(start, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False).metrics
    assert m["lobe_choice"]["lobe"] == "ggx" and m["lobe_choice"]["losses"]["phong"] is None
    assert np.isfinite(m["lobe_choice"]["losses"]["ggx"])


def test_a_pixel_subset_reads_every_kth_pixel_and_weighs_as_the_whole(T):
    """ShaderProblem(pixel_stride=k, pixel_offset=j): every k-th of the loss's pixels (in texel
    order) from the j-th, the offsets parting them, with the whole problem's Huber knee; the
    same lanes shade alike, and its loss per value is about the whole's (the normaliser scaled
    alike)."""
    from bumpfit._fit.objective import gradient_function
    start, lights, targets, truth = specular_targets(T, "ggx", texels=(8, 16), image=32)
    cfg = FitConfig(schedule=((8, 16),), loss="huber", fit_albedo="constant", fit_specular=True)
    whole = ShaderProblem(start, lights, targets, 0.01, cfg, T)
    part = ShaderProblem(start, lights, targets, 0.01, cfg, T, pixel_stride=3, huber_knee=whole.huber_delta)
    pixels = whole.views[0].samples.pixels
    assert np.array_equal(part.views[0].samples.pixels, pixels[::3]) and part.huber_delta == whole.huber_delta
    parts = [ShaderProblem(start, lights, targets, 0.01, cfg, T, pixel_stride=3, pixel_offset=j).views[0].samples.pixels
             for j in range(3)]
    assert np.array_equal(np.sort(np.concatenate(parts)), np.sort(pixels)) and np.array_equal(parts[0], pixels[::3])
    x = T.Float(np.random.default_rng(0).normal(0.0, 0.5, 8 * 16).astype(np.float32))
    # the same lanes shade alike (the material stated: a closed-form albedo is solved per pixel set)
    stated = replace(cfg, fit_albedo="none", fit_specular=False)
    images = [[np.array(c) for c in p.model_images(x, (8, 16))[0][2]] for p in (
        ShaderProblem(start, lights, targets, 0.01, stated, T, pixel_stride=k) for k in (1, 3))]
    assert np.allclose(images[1], np.asarray(images[0])[:, ::3], rtol=1e-6, atol=1e-7)

    grads = gradient_function(lambda v, p: p.loss(v["x"], (8, 16)), freeze=True)
    losses = [float(grads({"x": T.Float(x)}, problem)[0][0]) for problem in (whole, part)]
    assert losses[1] == pytest.approx(losses[0], rel=0.25), losses     # unscaled: ~1/3


def test_adam_takes_the_early_gradients_before_their_iteration_and_the_whole_after(T):
    """_run_adam(early=...): an iteration for which it gives gradients (the warm-up's, a subset's)
    takes them, every other one (and a run resumed past them) the whole problem's, in one run."""
    from bumpfit._fit.driver import _run_adam
    goal = {"x": np.linspace(-1.0, 1.0, 12), "m": np.array([0.3, -0.2])}
    calls = []

    def gradients(name):
        def grads(v):
            calls.append(name)
            g = {k: 2.0 * (np.array(v[k], np.float64) - goal[k]) for k in v}
            return T.Float([sum(float(np.sum(d * d)) / 4 for d in g.values())]), {k: T.Float(g[k]) for k in g}
        return grads

    class Identity:
        compose = staticmethod(lambda x: x)
    start = {"x": np.zeros(12), "m": np.zeros(2)}
    for first in (0, 15):
        calls.clear()
        out = _run_adam(gradients("whole"), Identity, FitConfig(lr=0.05), start, first, 40, None, lambda *row: None,
                        lambda *state: None, T, warmup=10, early=lambda it, g=gradients("subset"): g if it < 10 else None)
        assert calls == ["subset"] * max(10 - first, 0) + ["whole"] * (40 - max(first, 10))
    assert np.all(np.abs(out["m"] - goal["m"]) < np.abs(goal["m"]))      # it moved towards the goal


def test_the_polish_holds_the_material_or_moves_it_with_the_height(T):
    """_run_optimistix(fixed=...) leaves the material where it is; (joint=...) minimises it with
    the height as one vector, and hands each part back under its name."""
    from bumpfit._fit.driver import _run_optimistix
    goal = {"x": np.linspace(-1.0, 1.0, 12), "m": np.array([0.3, -0.2, 0.5])}
    stiff = {"x": 1.0, "m": 40.0}          # the material's curvature unlike the height's, as in a fit
    seen = []

    def grads(v):
        seen.append(sorted(v))
        d = {k: np.array(v[k], np.float64) - goal[k] for k in v}
        loss = sum(stiff[k] * float(np.sum(d[k] ** 2)) for k in d if k in goal)
        return T.Float([loss]), {k: T.Float(2.0 * stiff[k] * d[k]) for k in d}

    class Identity:
        compose = staticmethod(lambda x: x)
    cfg = FitConfig(optimizer="lbfgs")
    start_m = np.zeros(3)
    x_held = _run_optimistix(grads, Identity, cfg, np.zeros(12), 40, lambda *row: None, T, fixed={"m": start_m})
    assert np.allclose(x_held, goal["x"], atol=1e-3)
    x, moved = _run_optimistix(grads, Identity, cfg, np.zeros(12), 40, lambda *row: None, T, joint={"m": start_m})
    assert set(moved) == {"m"} and moved["m"].shape == (3,)
    assert np.allclose(x, goal["x"], atol=1e-3) and np.allclose(moved["m"], goal["m"], atol=1e-3)
    assert all(keys == ["m", "x"] for keys in seen)      # every evaluation read both


def test_the_subsets_read_in_turn_the_warm_up_first_then_each_offset_until_the_reweighing(monkeypatch):
    """Which pixels each Adam iteration reads (_subset_gradients): the warm-up subset 0, then
    with cfg.subset_until the offsets 0..k-1 in turn, then every pixel; both stop at the
    reweighing (its noise weights and prior live in the whole problem); none at a stride of 1."""
    import bumpfit._fit.driver as F
    monkeypatch.setattr(F, "gradient_function", lambda objective, freeze: objective)
    monkeypatch.setattr(F, "partial_context", lambda grads, context: context[0])     # -> the subset itself
    subsets = lambda stage, offset=0: ("subset", offset)
    read = lambda cfg, warmup=6, start=0, last=True: [
        (lambda e: e and e(it))(F._subset_gradients(subsets, 0, cfg, warmup, start, last, None, None, None))
        for it in range(20)]
    cycle = FitConfig(subset_stride=3, subset_until=14)
    assert read(cycle) == [("subset", 0)] * 6 + [("subset", it % 3) for it in range(6, 14)] + [None] * 6
    assert read(FitConfig(subset_stride=3)) == [("subset", 0)] * 6 + [None] * 14
    assert read(replace(cycle, reweigh_at=10))[9:11] == [("subset", 0), None]
    assert read(replace(cycle, reweigh_at=10), last=False)[13:15] == [("subset", 1), None]
    assert read(replace(cycle, reweigh_at=4))[3:5] == [("subset", 0), None]
    assert F._subset_gradients(subsets, 0, cycle, 6, 14, True, None, None, None) is None       # resumed past both
    assert F._subset_gradients(lambda *a: None, 0, cycle, 6, 0, True, None, None, None) is None


def test_the_material_warm_up_runs_on_a_subset_and_fits_as_the_whole_does(T, monkeypatch):
    """cfg.subset_stride: the material warm-up (and lobe auto's) on one pixel in k, then the
    rest on every pixel; on noise-free targets the material and height come out as with the
    warm-up on every pixel, and as with the iterations after it cycling through the k subsets
    (cfg.subset_until) too."""
    import drjit as dr
    import bumpfit._fit.driver as F
    made = []

    class Recorded(ShaderProblem):
        def __init__(self, *a, pixel_stride=1, pixel_offset=0, **k):
            made.append((pixel_stride, pixel_offset))
            super().__init__(*a, pixel_stride=pixel_stride, pixel_offset=pixel_offset, **k)
    monkeypatch.setattr(F, "ShaderProblem", Recorded)
    start, lights, targets, truth = specular_targets(T, "phong")
    cfg = FitConfig(iterations=600, schedule=((16, 32),), levels=3, fit_albedo="constant", fit_specular=True,
                    material_warmup=100)
    runs, kernels = {}, {}
    for name, options, problems in (("whole", dict(subset_stride=1), [(1, 0)]),
                                    ("warm-up", dict(subset_stride=4), [(1, 0), (4, 0)]),
                                    ("cycled", dict(subset_stride=4, subset_until=400), [(1, 0)] + [(4, j) for j in range(4)])):
        made.clear()
        dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            runs[name] = fit(start, lights, targets, 0.01, replace(cfg, **options), truth=truth, T=T, progress=False)
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        # the subsets replay the whole problem's kernels (as literals, the loss's normaliser and
        # Huber's knee made them all compile again: ~10 s with an empty cache on issue 13's fits)
        kernels[name] = {k["hash"] for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT
                         and k["operation_count"] > 500}
        assert made == problems, name
        assert [row["iteration"] for row in runs[name].log] == list(range(1, 601))
    # the log says which iterations read a subset: the warm-up's 100, and the cycle's up to the 400th
    share = lambda name: [row["pixels_read"] for row in runs[name].log]
    assert share("whole") == [1.0] * 600
    assert share("warm-up") == [0.25] * 100 + [1.0] * 500
    assert share("cycled") == [0.25] * 400 + [1.0] * 200
    b = runs["whole"].metrics
    for name in ("warm-up", "cycled"):
        assert len(kernels[name]) == len(kernels["whole"]), (name, len(kernels[name]), len(kernels["whole"]))
        a = runs[name].metrics
        assert np.allclose(a["fitted_albedo"], b["fitted_albedo"], rtol=0.01), name
        assert np.allclose(a["fitted_albedo"], (0.7, 0.5, 0.3), rtol=0.02), name
        assert a["fitted_ks"] == pytest.approx(b["fitted_ks"], rel=0.02), name
        assert a["height_rel_rmse"] < 1.2 * b["height_rel_rmse"] + 0.01, (name, a["height_rel_rmse"], b["height_rel_rmse"])


def test_an_index_that_enters_nothing_is_not_reported_as_fitted(T):
    """With Blinn-Phong and a recovered falloff the coat's index enters no term (GGX's Fresnel
    and a coat without a falloff read it), so metrics.json must not report its start as fitted."""
    from bumpfit._fit.params import MaterialParam
    base = Material(albedo=(0.5, 0.5, 0.5), ks=0.1, shininess=20)
    observed = np.ones((4, 8), bool)
    for lobe, falloff, reported in (("phong", True, False), ("ggx", True, True), ("phong", False, True)):
        cfg = FitConfig(fit_specular=True, fit_ior=True, fit_falloff=falloff, lobe=lobe)
        mp = MaterialParam(base, cfg, (4, 8), True, T)
        assert ("fitted_ior" in mp.describe(mp.initial(), observed)) == reported, (lobe, falloff)


def test_joint_fitting_needs_adam():
    from bumpfit._base.errors import BumpfitError
    with pytest.raises(BumpfitError, match="adam"):
        FitConfig(optimizer="lbfgs", fit_albedo="texel").validate()
    with pytest.raises(BumpfitError, match="adam"):
        FitConfig(optimizer="lbfgs", fit_specular=True).validate()
    # a constant albedo is solved in closed form inside the objective, so any optimiser takes it
    FitConfig(optimizer="lbfgs", fit_albedo="constant").validate()


def test_noise_weight_weighs_bright_pixels_down(T):
    """noise_weight K: each lane's residual is weighed by 1 / (1 + K Y / Y_mean); K = 0 is the
    plain loss, and any K leaves the exact model's data term at zero."""
    scene, lights, targets, truth = tiny_problem(T, texels=(8, 16), image=24, lights=3, ks=0.3)
    problem = ShaderProblem(scene, lights, targets, 0.01, FitConfig(schedule=((8, 16),), noise_weight=2.0), T)
    view = problem.views[0]
    y = targets[0].reshape(-1, 3)[view.samples.pixels].mean(1)
    ref = np.mean(np.concatenate([t.reshape(-1, 3)[view.samples.pixels].mean(1) for t in targets]))
    assert ref > 0 and np.allclose(np.array(view.weights[0]), 1.0 / (1.0 + 2.0 * y / ref), rtol=1e-5)
    plain = ShaderProblem(scene, lights, targets, 0.01, FitConfig(schedule=((8, 16),)), T)
    assert plain.views[0].weights is None
    flat = np.zeros(8 * 16)
    weighted, unweighted = problem.value_and_grad(flat, (8, 16))[0], plain.value_and_grad(flat, (8, 16))[0]
    assert 0 < weighted < unweighted                   # every weight is below 1
    # at the truth the data term vanishes under any weights: only the (unweighted) prior is left
    exact = (truth / 0.01).ravel()
    assert problem.value_and_grad(exact, (8, 16))[0] == pytest.approx(plain.value_and_grad(exact, (8, 16))[0],
                                                                        rel=1e-3)


def test_moving_light_snr_reads_the_signal_and_the_noise(T):
    """moving_light_snr: targets with Gaussian noise of standard deviation s, each image its own;
    at the true height the noise it reads is s and the signal the noise-free targets' spread
    between the images (rms over the loss's lanes, images and channels), so the ratio halves
    when s doubles; one image gives no ratio; a fit reports it in its metrics."""
    scene, lights, clean, truth = tiny_problem(T, texels=(8, 16), image=48, lights=4, ks=0.3)
    cfg = FitConfig(schedule=((8, 16),), iterations=4)
    exact = T.Float((truth / 0.01).ravel().astype(np.float32))
    rng = np.random.default_rng(2)
    ratios = []
    for s in (0.004, 0.008):
        targets = [t + s * rng.standard_normal(t.shape) for t in clean]
        problem = ShaderProblem(scene, lights, targets, 0.01, cfg, T)
        got = problem.moving_light_snr(exact, (8, 16))
        idx = problem.views[0].samples.pixels
        lanes = np.stack([t.reshape(-1, 3)[idx] for t in clean])
        signal = np.sqrt(np.mean((lanes - lanes.mean(0)) ** 2))
        assert got["noise_rms"] == pytest.approx(s, rel=0.05)
        assert got["signal_rms"] == pytest.approx(signal, rel=0.05)
        ratios.append(got["snr"])
    assert ratios[0] / ratios[1] == pytest.approx(2.0, rel=0.1)
    one = ShaderProblem(scene, lights[:1], clean[:1], 0.01, cfg, T)
    assert one.moving_light_snr(exact, (8, 16)) is None
    r = fit(scene, lights, clean, 0.01, replace(cfg, checkpoint_every=0), truth=truth, T=T, progress=False)
    assert np.isfinite(r.metrics["moving_light"]["signal_rms"]) and np.isfinite(r.metrics["moving_light"]["noise_rms"])


def test_reweigh_by_noise_recovers_inverse_noise_variance(T):
    """reweigh_by_noise: targets with Gaussian noise of standard deviation s on the frame's left
    half and 2 s on its right; at the true height the estimated weights (inverse variances,
    median-normalised) differ by 4x between the halves; an out-of-range iteration or another
    backend is refused; in a fit the weights are estimated once, at the asked iteration."""
    from bumpfit._base.errors import BumpfitError
    scene, lights, clean, truth = tiny_problem(T, texels=(8, 16), image=48, lights=4, ks=0.3)
    rng = np.random.default_rng(1)
    col = np.arange(48)[None, :, None]
    sigma = np.where(col < 24, 0.004, 0.008)
    targets = [t + sigma * rng.standard_normal(t.shape) for t in clean]
    cfg = FitConfig(schedule=((8, 16),), reweigh_at=1, iterations=4)
    problem = ShaderProblem(scene, lights, targets, 0.01, cfg, T)
    view = problem.views[0]
    assert np.all(np.array(view.weights[0]) == 1.0)        # ones until reweighed
    exact = T.Float((truth / 0.01).ravel().astype(np.float32))
    p5, p50, p95 = problem.reweigh_by_noise(exact, (8, 16))
    w = np.array(view.weights[0])
    cols = view.samples.pixels % 48
    left, right = np.median(w[cols < 20]), np.median(w[cols >= 28])     # away from the window's overlap
    assert left / right == pytest.approx(4.0, rel=0.25)
    assert np.all(np.isfinite(w)) and p5 <= p50 <= p95
    with pytest.raises(BumpfitError):
        FitConfig(schedule=((8, 16),), reweigh_at=10, iterations=10).validate()
    with pytest.raises(BumpfitError):
        FitConfig(schedule=((8, 16),), reweigh_at=2, iterations=10, backend="mitsuba").validate()
    # in a fit: reweighed once at the asked iteration, reported, and finite
    r = fit(scene, lights, targets, 0.01, replace(cfg, iterations=6, reweigh_at=3, checkpoint_every=0), truth=truth,
            T=T, progress=False)
    assert r.metrics["noise_weights"]["at_iteration"] == 3
    assert np.all(np.isfinite(r.height)) and np.isfinite(r.metrics["final_loss"])


def test_pixel_variance_predicts_a_path_tracers_antialiasing_noise(T):
    """pixel_variance over N: the noise of a Mitsuba render that averages each pixel by N random
    samples (point lights, bumpfit's BSDF: antialiasing is its only noise), at the true height;
    reweigh_by_pixel_variance then weighs the noisy pixels least, a pixel of the median lit
    variance 1, within the clip; without sub-samples it is refused."""
    from bumpfit._base.errors import BumpfitError
    from bumpfit._render.mitsuba_plugin import render_mitsuba
    scene, lights, _, truth = tiny_problem(T, texels=(16, 32), image=48, lights=4, ks=0.3)
    lights = [lights[0], lights[1]]             # the front and the side: 180 deg lights only the back
    true_scene = replace(scene, height=HeightField(truth / 0.01, scale=0.01, T=T))
    spp = 16
    noisy = render_mitsuba(true_scene, spp=spp, seed=1, lights=lights)
    reference = render_mitsuba(true_scene, spp=1024, seed=2, lights=lights)
    cfg = FitConfig(schedule=((16, 32),), supersample=8, reweigh_at=1, iterations=4, noise_from="pixel")
    problem = ShaderProblem(scene, lights, noisy, 0.01, cfg, T)
    view = problem.views[0]
    exact = T.Float((truth / 0.01).ravel().astype(np.float32))
    predicted = problem.pixel_variance(exact, (16, 32))[0]
    for k in range(2):
        err = (noisy[k] - reference[k]).reshape(-1, 3)[view.samples.pixels]
        observed = (err ** 2).mean(1)                     # per pixel, the channels averaged
        ratio = observed.mean() / (predicted[k].mean() / spp)
        assert 0.6 < ratio < 1.6, ratio
        assert np.corrcoef(observed, predicted[k])[0, 1] > 0.3
    p5, p50, p95 = problem.reweigh_by_pixel_variance(exact, (16, 32))
    w, v = np.array(view.weights[0]), predicted[0]
    lit = v > 0
    assert np.all(np.isfinite(w)) and w.min() >= 1 / 20 - 1e-6 and w.max() <= 20 + 1e-6 and p5 <= p50 <= p95
    assert np.median(w[lit & (v > np.percentile(v[lit], 90))]) < 0.5 * np.median(w[lit & (v < np.percentile(v[lit], 10))])
    with pytest.raises(BumpfitError, match="sub-samples"):
        FitConfig(schedule=((16, 32),), reweigh_at=1, iterations=4, noise_from="pixel").validate()
    with pytest.raises(BumpfitError, match="noise-from"):
        FitConfig(noise_from="photons").validate()
    with pytest.raises(BumpfitError, match="reweigh-at"):          # else it would silently do nothing
        FitConfig(supersample=8, noise_from="pixel").validate()


def test_env_blur_continuation_blurs_the_room_per_stage(T):
    """env_blur: the environment blurred per stage (a continuation); the blur keeps the map's
    power and spreads a spike; one blur per stage or a clear error."""
    from bumpfit._base.errors import BumpfitError
    from bumpfit._fit.driver import blurred_environment
    from bumpfit._scene.environment import LatLongEnvironment, latlong_solid_angles
    img = np.full((33, 64, 3), 0.1, np.float32)
    img[10, 20] = 100.0
    env = LatLongEnvironment(img, T=T, scale=2.0)
    out = blurred_environment(env, 6.0)
    b = out.radiance_np()
    w = latlong_solid_angles(33, 64)[..., None]
    assert b.shape == img.shape and out.scale == env.scale
    assert b.max() < 0.2 * img.max() and np.all(np.isfinite(b))
    assert (b * w).sum() == pytest.approx((img * w).sum(), rel=0.02)
    with pytest.raises(BumpfitError):
        FitConfig(schedule=((8, 16), (8, 16)), env_blur=(4.0,)).validate()
    scene, lights, targets, truth = tiny_problem(T, texels=(8, 16), image=24, lights=3)
    room = LatLongEnvironment(img, T=T, scale=0.05)
    lit = [to_numpy(i, scene.camera) for i in render(replace(scene, height=HeightField(truth / 0.01, scale=0.01, T=T),
                                                                  environment=room), lights=lights, T=T)]
    cfg = FitConfig(iterations=20, schedule=((8, 16), (8, 16)), env_blur=(8.0, 0.0), levels=2)
    result = fit(replace(scene, environment=room), lights, lit, 0.01, cfg, truth=truth, T=T, progress=False)
    assert len(result.log) == 20 and np.all(np.isfinite(result.height))


def test_frozen_loss_replays_what_an_unfrozen_evaluation_gives(T):
    """The frozen loss finds its inputs by traversing only the arrays each view declares
    (View.DRJIT_STRUCT: its lanes', lights' and targets' arrays as one flat tuple, its weights
    and environment): two views under an environment with per-image weights, recorded at one
    height and replayed at another, and again after the weights are replaced (what
    reweigh_by_noise does), agree with unfrozen evaluations; the flattened fields cannot be
    replaced (a replay would go on reading the old arrays)."""
    from bumpfit._fit.objective import gradient_function
    from bumpfit._scene.environment import LatLongEnvironment
    scene, lights, _, truth = tiny_problem(T, texels=(8, 16), image=32, lights=3, ks=0.3)
    v = np.linspace(0, 1, 16)[:, None, None]
    env = LatLongEnvironment(np.broadcast_to(0.2 + 0.8 * v, (16, 32, 3)).astype(np.float32), T=T)
    scene = replace(scene, environment=env)
    cams = [None] * 3 + [replace(scene.camera, origin=(2.0, 1.0, 3.0))] * 3
    targets = [to_numpy(i, scene.camera) for i in render(replace(scene, height=HeightField(truth / 0.01, scale=0.01,
                                                                                          T=T)), lights=lights, T=T)] * 2
    cfg = FitConfig(schedule=((8, 16),), reweigh_at=1, iterations=4)
    problem = ShaderProblem(scene, lights * 2, targets, 0.01, cfg, T, cameras=cams)
    assert len(problem.views) == 2

    def objective(values, p):
        return p.loss(values["x"], (8, 16))
    frozen, plain = gradient_function(objective, freeze=True), gradient_function(objective, freeze=False)
    rng = np.random.default_rng(3)
    for step in range(3):
        if step == 2:       # new weights, as reweigh_by_noise sets them
            for view in problem.views:
                view.weights = [T.Float(rng.uniform(0.5, 2.0, len(np.array(w))).astype(np.float32)) for w in view.weights]
        x = rng.normal(size=8 * 16).astype(np.float32)
        (lf, gf), (lp, gp) = (fn({"x": T.Float(x)}, problem) for fn in (frozen, plain))
        assert float(lf[0]) == pytest.approx(float(lp[0]), rel=1e-5)
        assert np.allclose(np.array(gf["x"]), np.array(gp["x"]), rtol=1e-4, atol=1e-6 * np.abs(np.array(gp["x"])).max())
    with pytest.raises(AttributeError, match="fixed once the view is made"):
        problem.views[0].targets = list(problem.views[0].targets)


def test_a_views_lights_reach_the_loss_as_one_array_and_unpack_to_their_values(T):
    """A view's lights enter the loss as one device array (View.light_pack: a frozen loss walks
    each input array on every call, and 8 lights as size-1 vectors were 48 of them), read back
    as each light's fields in order, a scalar broadcast to the three channels."""
    import drjit as dr
    from bumpfit._fit.shader_problem import pack_lights, unpack_lights
    from bumpfit._scene.scene import DirectionalLight, PointLight
    lights = [PointLight(position=(1.0, 2.0, 3.0), intensity=(4.0, 5.0, 6.0)),
              DirectionalLight(direction=(0.0, 0.6, 0.8), irradiance=2.5)]
    pack = pack_lights(lights, T)
    assert dr.width(pack) == 12
    point, sun = unpack_lights(lights, pack, T)
    assert (type(point), type(sun)) == (PointLight, DirectionalLight)
    for got, want in ((point.position, (1, 2, 3)), (point.intensity, (4, 5, 6)), (sun.direction, (0, 0.6, 0.8)),
                      (sun.irradiance, (2.5, 2.5, 2.5))):
        assert np.allclose(np.array(got).ravel(), want)
    scene, lights, targets, _ = tiny_problem(T, texels=(8, 16), image=32, lights=3)
    view = ShaderProblem(scene, lights, targets, 0.01, FitConfig(schedule=((8, 16),)), T).views[0]
    assert sum(a is view.light_pack for a in view.fixed_inputs) == 1 and dr.width(view.light_pack) == 18
    for host, device in zip(lights, view.device_lights(T)):
        assert np.allclose(np.array(device.position).ravel(), host.position, rtol=1e-6)
        assert np.allclose(np.array(device.intensity).ravel(), host.intensity, rtol=1e-6)


def test_lanes_in_texel_order_change_costs_not_results(T, monkeypatch):
    """The loss's lanes are ordered by the texel their bilinear footprint starts at, row by row
    of the height map (so the lookup's backward scatter-adds find a packet's lanes on few
    texels); every reader goes through ``pixels``, so the loss and its gradient are the frame
    order's to float precision, noise weights and moving-light readings included."""
    import bumpfit._fit.shader_problem as sp
    scene, lights, targets, _ = tiny_problem(T, texels=(8, 16), image=32, lights=4, ks=0.3)
    noisy = [t + np.random.default_rng(k).normal(0, 0.01, t.shape).astype(np.float32) for k, t in enumerate(targets)]
    cfg = FitConfig(schedule=((8, 16),), reweigh_at=1)
    ordered = ShaderProblem(scene, lights, noisy, 0.01, cfg, T)
    frame_order = sp.view_samples
    monkeypatch.setattr(sp, "view_samples", lambda *a, **k: frame_order(*a, **{**k, "texels": None}))
    raster = ShaderProblem(scene, lights, noisy, 0.01, cfg, T)
    pa, pb = ordered.views[0].samples.pixels, raster.views[0].samples.pixels
    assert np.all(np.diff(pb) > 0) and not np.all(np.diff(pa) > 0) and set(pa) == set(pb)
    uv = ordered.views[0].samples.hits.sp.uv
    row = np.floor(np.array(uv.y) * 8 - 0.5).astype(int)
    col = np.floor(np.array(uv.x) * 16 - 0.5).astype(int)
    key = row * 100 + col
    assert np.all(np.diff(key) >= 0)
    x = np.random.default_rng(2).normal(size=8 * 16) * 0.3
    (la, ga), (lb, gb) = ordered.value_and_grad(x, (8, 16)), raster.value_and_grad(x, (8, 16))
    assert la == pytest.approx(lb, rel=1e-5)
    assert np.allclose(ga, gb, rtol=1e-4, atol=1e-6 * np.abs(gb).max())
    values = T.Float(x.astype(np.float32))
    for p in (ordered, raster):
        p.reweigh_by_noise(values, (8, 16))
    wa = np.array(ordered.views[0].weights[1])[np.argsort(pa)]       # back to the frame's order
    wb = np.array(raster.views[0].weights[1])
    assert np.allclose(wa, wb, rtol=1e-4) and wb.std() > 0.01
    snr = [p.moving_light_snr(values, (8, 16))["snr"] for p in (ordered, raster)]
    assert snr[0] == pytest.approx(snr[1], rel=1e-4)


def test_extend_at_snr_doubles_the_rest_of_a_well_lit_fit_only(T, tmp_path):
    """cfg.extend_at_snr: the moving light's signal-to-noise read at the reweighing decides the
    last stage's budget: well above the bar, Adam's iterations and the polish double (the log,
    the metrics and the progress total follow); with noise 25x larger, under the bar, the fit
    runs as planned. A run interrupted after the decision resumes with the doubled budget and
    the weights the reweighing set (both kept by the checkpoint) and reproduces the
    uninterrupted run."""
    scene, lights, clean, truth = tiny_problem(T, texels=(8, 16), image=32, lights=4, ks=0.3)
    cfg = FitConfig(schedule=((8, 16),), iterations=30, reweigh_at=5, extend_at_snr=20.0, checkpoint_every=10)
    rng = np.random.default_rng(4)
    runs = {}
    for s in (0.002, 0.05):
        targets = [t + s * rng.standard_normal(t.shape) for t in clean]
        runs[s] = (targets, fit(scene, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False))
    quiet, loud = runs[0.002][1], runs[0.05][1]
    assert quiet.metrics["budget"]["extended"] and quiet.metrics["budget"]["snr_at_reweigh"] >= 20.0
    assert quiet.metrics["iterations"] == 60 and len(quiet.log) == 60
    assert not loud.metrics["budget"]["extended"] and loud.metrics["budget"]["snr_at_reweigh"] < 20.0
    assert loud.metrics["iterations"] == 30 and len(loud.log) == 30
    with pytest.raises(Exception, match="needs --reweigh-at"):
        replace(cfg, reweigh_at=0).validate()

    ckpt = tmp_path / "checkpoint.npz"
    # iteration 30: past the reweighing and the planned end
    fit_interrupted(3, scene, lights, runs[0.002][0], 0.01, cfg, truth=truth, T=T, progress=False, checkpoint=ckpt)
    state = load_checkpoint(ckpt, cfg)
    assert state["it"] == 30 and state["reweighed"]["budget"]["extended"]
    assert len(state["reweighed"]["weights"][0]) == 4       # the weights it set, one array an image
    resumed = fit(scene, lights, runs[0.002][0], 0.01, cfg, truth=truth, T=T, progress=False, checkpoint=ckpt,
                  resume=True)
    assert resumed.metrics["iterations"] == 60 and len(resumed.log) == 60
    # two uninterrupted runs differ by ~1e-7 here (the backward pass's per-thread sums are added
    # in the order the threads finish); weights estimated again at the resume moved it by 6e-6
    assert np.allclose(resumed.height, quiet.height, atol=1e-6, rtol=0)


def test_auto_polish_moves_the_material_where_the_fit_was_extended_only(T):
    """cfg.polish_material "auto": the polish minimises the material with the height where the
    moving light's signal-to-noise doubled the fit, and holds it where it did not."""
    scene, lights, clean, truth = tiny_problem(T, texels=(8, 16), image=32, lights=4, ks=0.3)
    cfg = FitConfig(schedule=((8, 16),), iterations=30, reweigh_at=12, extend_at_snr=8.0, fit_specular=True, material_warmup=4,
                    polish_iterations=10, polish_material="auto")
    rng = np.random.default_rng(4)
    for s, extended in ((0.0005, True), (0.05, False)):
        targets = [t + s * rng.standard_normal(t.shape) for t in clean]
        m = fit(scene, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False).metrics
        assert m["budget"]["extended"] == extended, m["budget"]
        assert m["polish"] == {"iterations": 20 if extended else 10, "material": "joint" if extended else "held"}
        assert np.isfinite(m["final_loss"])


def test_height_prior_pins_what_the_noise_leaves_and_survives_a_resume(T, tmp_path):
    """cfg.height_prior: from the reweighing on, a Gaussian prior on the height and its slopes,
    weighed by the noise the reweighing measured over the fitted height's own spreads. On noisy
    targets it takes more than a third off the height's error and the normals' (noise the fit
    would otherwise follow); its weights are the Bayes weights' formula times the factor; a fit
    interrupted after the reweighing resumes with the weights the checkpoint kept."""
    scene, lights, clean, truth = tiny_problem(T, texels=(16, 32), image=48, lights=8, ks=0.3)
    rng = np.random.default_rng(4)
    targets = [t + 0.05 * rng.standard_normal(t.shape) for t in clean]
    cfg = FitConfig(schedule=((16, 32),), iterations=60, reweigh_at=10, checkpoint_every=20)
    plain = fit(scene, lights, targets, 0.01, cfg, truth=truth, T=T, progress=False)
    prior_cfg = replace(cfg, height_prior=0.5)
    pinned = fit(scene, lights, targets, 0.01, prior_cfg, truth=truth, T=T, progress=False)
    assert "height_prior" not in plain.metrics["noise_weights"]
    assert pinned.metrics["height_rel_rmse"] < 0.65 * plain.metrics["height_rel_rmse"]
    assert pinned.metrics["normal_mae_deg"] < 0.65 * plain.metrics["normal_mae_deg"]
    p = pinned.metrics["noise_weights"]["height_prior"]
    problem = ShaderProblem(scene, lights, targets, 0.01, prior_cfg, T)
    unit = 0.5 * p["noise_level"] * 16 * 32 / problem.n_values                  # factor c N / n
    assert p["height_weight"] == pytest.approx(unit / p["height_spread"], rel=1e-12)
    assert p["slope_weight"] == pytest.approx(unit / p["slope_spread"], rel=1e-12)
    assert all(np.isfinite(v) and v > 0 for v in p.values())
    # read off a height that has not grown yet, the prior's variances are floored: not a weight
    # that would hold it flat (nor an infinite one)
    from bumpfit._fit.shader_problem import HEIGHT_PRIOR_FLOOR
    flat = T.Float(np.zeros(16 * 32))
    problem.reweigh_by_noise(flat, (16, 32))
    held = problem.set_height_prior(flat, (16, 32), np.ones((16, 32), bool), 0.5)
    assert held["height_spread"] == held["slope_spread"] == HEIGHT_PRIOR_FLOOR
    assert np.isfinite(held["height_weight"]) and held["height_weight"] == pytest.approx(
        0.5 * problem.noise_level * 16 * 32 / problem.n_values / HEIGHT_PRIOR_FLOOR)
    with pytest.raises(Exception, match="--height-prior weighs"):
        replace(prior_cfg, reweigh_at=0).validate()
    with pytest.raises(Exception, match="finite number >= 0"):
        replace(prior_cfg, height_prior=float("nan")).validate()

    ckpt = tmp_path / "checkpoint.npz"
    # iteration 40: past the reweighing
    fit_interrupted(2, scene, lights, targets, 0.01, prior_cfg, truth=truth, T=T, progress=False, checkpoint=ckpt)
    kept = load_checkpoint(ckpt, prior_cfg)["reweighed"]["height_prior"]
    # (a run's weights match another's to the backward pass's summation order, ~1e-7)
    assert kept == pytest.approx(p, rel=1e-4)
    resumed = fit(scene, lights, targets, 0.01, prior_cfg, truth=truth, T=T, progress=False, checkpoint=ckpt,
                  resume=True)
    assert resumed.metrics["noise_weights"]["height_prior"] == kept       # read back, not estimated again
    assert np.allclose(resumed.height, pinned.height, atol=1e-6, rtol=0)
