"""The derived error law of the tangent-plane approximation, pinned on a few configurations, so
that a regression in any normal model fails; and the auto rule that uses it."""

import numpy as np
import pytest

from bumpfit._scene.geometry import Quad, Sphere
from bumpfit._scene.height import HeightField, SineBump, orange_peel
from bumpfit._scene.normal_law import choose_normal_model, lecture_error_rad, scene_bump_statistics, tangent_error_rad
from bumpfit._scene.normals import perturbed_normal
from bumpfit._scene.scene import Scene
from helpers import to_np


def _measure(T, surface, bump, n=3000):
    rng = np.random.default_rng(0)
    uv = T.Array2(T.Float(rng.uniform(0, 1, n)), T.Float(rng.uniform(0.1, 0.9, n)))
    sp = surface.point(uv, T)
    d, d_u, d_v = bump.eval(uv)
    out = {m: to_np(perturbed_normal(m, sp, d, d_u, d_v, surface.orientation)[0]) for m in ("exact", "tangent", "lecture")}
    pu, pv = np.linalg.norm(to_np(sp.p_u), axis=1), np.linalg.norm(to_np(sp.p_v), axis=1)
    return out, to_np(d), to_np(d_u) / pu, to_np(d_v) / pv


def _ang(a, b):
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, 1))


@pytest.mark.parametrize("radius", [0.5, 1.0, 3.0])
@pytest.mark.parametrize("amplitude,k", [(1e-3, 4), (1e-2, 8), (0.05, 2), (0.2, 3)])
def test_tangent_error_follows_the_law(T64, radius, amplitude, k):
    sphere = Sphere(radius=radius)
    n, d, su, sv = _measure(T64, sphere, SineBump(amplitude, k_u=k, k_v=k))
    measured = _ang(n["tangent"], n["exact"])
    law = tangent_error_rad(d / radius, np.hypot(su, sv))
    # float64: the law is exact, not asymptotic, so only rounding separates the two
    assert np.allclose(measured, law, rtol=1e-6, atol=1e-13)


@pytest.mark.parametrize("amplitude", [1e-3, 1e-2, 0.3])
def test_lecture_error_is_the_sign_flip(T64, amplitude):
    for surface, radius in ((Sphere(), 1.0), (Quad(), None)):
        n, d, su, sv = _measure(T64, surface, SineBump(amplitude, k_u=3, k_v=5))
        measured = _ang(n["lecture"], n["exact"])
        law = lecture_error_rad(su, sv, d / radius if radius else 0.0)
        assert np.allclose(measured, law, rtol=1e-6, atol=1e-13)
        # and it is first order: far larger than the tangent model's second-order error
        assert measured.mean() > 10 * _ang(n["tangent"], n["exact"]).mean()


def test_law_scaling_exponents(T64):
    errs = []
    amps = [1e-4, 1e-3, 1e-2]
    for a in amps:
        n, *_ = _measure(T64, Sphere(), SineBump(a, k_u=4, k_v=4))
        errs.append(_ang(n["tangent"], n["exact"]).mean())
    slope = np.polyfit(np.log(amps), np.log(errs), 1)[0]
    assert abs(slope - 2) < 0.01


def test_auto_picks_tangent_on_a_shallow_peel_and_exact_on_a_deep_bump(T):
    shallow = Scene(surface=Sphere(), height=HeightField(orange_peel(32, 64, seed=0), scale=0.004, T=T))
    model, why = choose_normal_model(*scene_bump_statistics(shallow, T), 0.1)
    assert model == "tangent" and "predicted error" in why
    deep = Scene(surface=Sphere(), height=HeightField(orange_peel(32, 64, seed=0), scale=0.3, T=T))
    model, why = choose_normal_model(*scene_bump_statistics(deep, T), 0.1)
    assert model == "exact" and "would err" in why
    flat = Scene(surface=Quad(), height=HeightField(orange_peel(32, 32, seed=0, sphere=False), scale=0.3, wrap_u=False, T=T))
    assert choose_normal_model(*scene_bump_statistics(flat, T), 0.1)[0] == "tangent"


@pytest.mark.parametrize("amplitude", [1e-3, 3e-2, 0.1, 0.3])
def test_auto_choice_keeps_the_measured_error_under_tolerance(T64, amplitude):
    bump = SineBump(amplitude, k_u=6, k_v=3)
    n, d, su, sv = _measure(T64, Sphere(), bump)
    model, _ = choose_normal_model(amplitude, float(np.hypot(su, sv).max()), 1.0, 0.1)
    assert np.degrees(_ang(n[model], n["exact"])).max() <= 0.1


def test_backend_auto_rule(T):
    from dataclasses import replace
    from bumpfit._scene.environment import LatLongEnvironment, default_environment
    from bumpfit._render.backends import choose_backend
    from bumpfit._scene.scene import Material, rotating_light, Camera
    peel = Scene(surface=Sphere(), height=HeightField(orange_peel(32, 64, seed=0), scale=0.004, T=T),
                 lights=[rotating_light(30, elevation_deg=20)], camera=Camera(width=32, height=32))
    assert choose_backend(peel, T)[0] == "shader"
    env = replace(peel, environment=LatLongEnvironment(default_environment(16, 32), T=T))
    assert choose_backend(env, T)[0] == "shader"              # the shader models environment light
    mirror = replace(env, material=Material(albedo=(0, 0, 0), kr=1.0))
    assert choose_backend(mirror, T)[0] == "shader"
    deep = replace(peel, height=HeightField(orange_peel(32, 64, seed=0), scale=0.2, T=T))
    backend, why = choose_backend(deep, T)
    assert backend == "mitsuba" and "shadows itself" in why
    # under a sky alone (no light to rotate) a deep bump still shadows itself: the sky's share
    backend, why = choose_backend(replace(deep, lights=[], environment=env.environment), T)
    assert backend == "mitsuba" and "sky" in why, why


def test_cli_backend_auto(tmp_path, capsys):
    from bumpfit.cli import main
    assert main(["render", "scenes/sphere_env.xml", "--out", str(tmp_path / "a.exr"), "--res", "16", "16",
                 "--backend", "auto", "--spp", "1"]) == 0
    assert "backend auto -> mitsuba" in capsys.readouterr().out
