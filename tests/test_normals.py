"""Normal models against analytic answers and against each other."""

import numpy as np
import pytest

from bumpfit._scene.geometry import Quad, Sphere
from bumpfit._scene.height import HeightField, SineBump
from bumpfit._scene.normals import perturbed_normal, unnormalized_normal
from helpers import to_np


def _uv_grid(T, n=41, v_lo=0.05, v_hi=0.95):
    u, v = np.meshgrid(np.linspace(0.01, 0.99, n), np.linspace(v_lo, v_hi, n))
    return T.Array2(T.Float(u.ravel()), T.Float(v.ravel())), u.ravel(), v.ravel()


def _angles_deg(a, b):
    """Angle between row vectors via atan2(|a x b|, a . b): arccos loses half the digits near 0."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1)))


@pytest.mark.parametrize("amplitude", [1e-3, 0.05, 0.3])
@pytest.mark.parametrize("k", [1, 4, 9])
@pytest.mark.parametrize("double", [False, True])
def test_exact_matches_analytic_sphere_normal(double, amplitude, k):
    """d = a sin(k phi) on the unit sphere: the displaced surface is r(theta, phi) = 1 + d(phi),
    whose normal (from the gradient of |x| - r) is r_hat - (dr/dphi) / (r sin(theta)) phi_hat."""
    from bumpfit._base.backend import array_namespace
    T = array_namespace(double)
    sphere = Sphere()                       # poles on +y, Mitsuba's (u, v) = (phi/2pi, theta/pi)
    uv, u, v = _uv_grid(T)
    if not double:                          # the reference sees the inputs the model sees
        u, v = u.astype(np.float32).astype(float), v.astype(np.float32).astype(float)
    bump = SineBump(amplitude, k_u=k)
    sp = sphere.point(uv, T)
    d, d_u, d_v = bump.eval(uv)
    n, _ = perturbed_normal("exact", sp, d, d_u, d_v, sphere.orientation)
    phi, theta = 2 * np.pi * u, np.pi * v
    r = 1 + amplitude * np.sin(k * phi)
    drdphi = amplitude * k * np.cos(k * phi)
    R = sphere.rotation
    r_hat = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1) @ R.T
    phi_hat = np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], -1) @ R.T
    expected = r_hat - (drdphi / (r * np.sin(theta)))[:, None] * phi_hat
    err = _angles_deg(to_np(n), expected)
    if double:
        assert err.max() < 1e-9, err.max()  # float64: the formula itself (seen: 3e-13 deg)
    else:
        # float32 rounding amplified by slopes up to ~18 (a = 0.3, k = 9): seen 1.2e-3 deg at
        # worst, 2e-5 deg for shallow bumps; the float64 case above pins the formula
        assert err.max() < 2e-3, err.max()


@pytest.mark.parametrize("amplitude", [1e-4, 1e-2, 1.0, 30.0])
def test_tangent_equals_exact_on_the_polygon(T, amplitude):
    quad = Quad(normal=(0.3, 0.2, 1.0), up=(0, 1, 0), half_size=(1.5, 0.7))
    uv, _, _ = _uv_grid(T, v_lo=0.0, v_hi=1.0)
    bump = SineBump(amplitude, k_u=3, k_v=5, phase=0.4)
    sp = quad.point(uv, T)
    d, d_u, d_v = bump.eval(uv)
    a, _ = perturbed_normal("exact", sp, d, d_u, d_v, quad.orientation)
    b, _ = perturbed_normal("tangent", sp, d, d_u, d_v, quad.orientation)
    # n_u = n_v = 0: the same normal up to float32 rounding. The two formulas sum the same
    # terms in a different order; with slopes s = |grad d| the terms reach ~s times the result,
    # so rounding is ~1.2e-7 (1 + s) per component (x2 for the two roundings)
    slope = np.hypot(to_np(d_u) / (2 * 1.5), to_np(d_v) / (2 * 0.7))
    assert np.all(np.abs(to_np(a) - to_np(b)).max(axis=1) < 2.4e-7 * (1 + slope) * 4)


def test_tangent_and_lecture_differ_by_the_sign_of_the_dv_term(T):
    sphere = Sphere()
    uv, _, _ = _uv_grid(T)
    bump = SineBump(0.05, k_u=3, k_v=4)
    sp = sphere.point(uv, T)
    d, d_u, d_v = bump.eval(uv)
    tangent = to_np(unnormalized_normal("tangent", sp, d, d_u, d_v, sphere.orientation))
    lecture = to_np(unnormalized_normal("lecture", sp, d, d_u, d_v, sphere.orientation))
    lecture_flipped = to_np(unnormalized_normal("lecture", sp, d, d_u, -d_v, sphere.orientation))
    assert np.abs(tangent - lecture_flipped).max() < 1e-5 * np.abs(tangent).max()
    # and the flip matters: the two models really disagree where d_v != 0
    assert np.abs(tangent - lecture).max() > 1e-2 * np.abs(tangent).max()


def test_exact_normal_is_perpendicular_to_the_displaced_surface(T64):
    """Independent of any formula: P_u and P_v by finite differences of p + d n."""
    T = T64
    sphere = Sphere(center=(0.2, -0.1, 0.3), radius=1.7, pole=(0.3, 1, 0.2))
    uv, u, v = _uv_grid(T, n=15)
    bump = SineBump(0.2, k_u=2, k_v=3, phase=0.3)

    def displaced(du, dv):
        q = T.Array2(uv.x + du, uv.y + dv)
        sp = sphere.point(q, T)
        return to_np(sp.p + bump.eval(q)[0] * sp.n)
    h = 1e-6
    P_u = (displaced(h, 0) - displaced(-h, 0)) / (2 * h)
    P_v = (displaced(0, h) - displaced(0, -h)) / (2 * h)
    sp = sphere.point(uv, T)
    n, _ = perturbed_normal("exact", sp, *bump.eval(uv), sphere.orientation)
    n = to_np(n)
    tol = 1e-7 * np.linalg.norm(P_u, axis=1)   # FD truncation ~h^2 x third derivative, rounding ~1e-16/h
    assert np.all(np.abs(np.sum(n * P_u, 1)) < tol) and np.all(np.abs(np.sum(n * P_v, 1)) < 1e-7 * np.linalg.norm(P_v, axis=1))
    assert np.all(np.sum(n * to_np(sp.n), 1) > 0)          # outward


def test_pole_is_finite_and_falls_back_to_the_base_normal(T):
    sphere = Sphere()
    uv = T.Array2(T.Float([0.3, 0.7, 0.0]), T.Float([0.0, 1.0, 0.0]))
    sp = sphere.point(uv, T)
    for model in ("exact", "tangent", "lecture"):
        n, _ = perturbed_normal(model, sp, *SineBump(0.1, k_u=3).eval(uv), sphere.orientation)
        n = to_np(n)
        assert np.all(np.isfinite(n))
        assert np.allclose(np.abs(n[:, 1]), 1, atol=1e-6)   # poles on +-y


@pytest.mark.parametrize("scheme", ["backward", "central", "bilinear", "bicubic"])
@pytest.mark.parametrize("model", ["exact", "tangent", "lecture"])
def test_zero_height_reproduces_the_unbumped_normal(T, scheme, model):
    sphere = Sphere()
    uv, _, _ = _uv_grid(T)
    sp = sphere.point(uv, T)
    hf = HeightField(np.zeros((16, 32)), scale=0.1)
    d, d_u, d_v = hf.eval(uv, scheme)
    assert np.all(to_np(d) == 0) and np.all(to_np(d_u) == 0) and np.all(to_np(d_v) == 0)
    n, _ = perturbed_normal(model, sp, d, d_u, d_v, sphere.orientation)
    assert np.abs(to_np(n) - to_np(sp.n)).max() < 1e-6     # float32 rounding of |p_u x p_v|


def test_normalization_cube_map_error_falls_with_resolution(T, rng):
    from bumpfit._scene.cubemap import NormalizationCubeMap
    v = rng.normal(size=(5000, 3))
    w = T.Array3(*(T.Float(v[:, c]) for c in range(3)))
    errs = []
    for res in (8, 32, 128):
        got = to_np(NormalizationCubeMap(res).lookup(w))
        assert np.allclose(np.linalg.norm(got, axis=1), 1, atol=1e-6)   # table entries are unit
        errs.append(_angles_deg(got, v).max())
    # nearest lookup: worst error ~ half a texel's angle, ~ 1/res; allow 30% slack for the
    # face-edge texels, which subtend less than face-centre ones
    assert errs[0] / errs[1] > 4 * 0.7 and errs[1] / errs[2] > 4 * 0.7, errs
    # worst case is the half diagonal of a face-centre texel: sqrt(2) / res radians
    assert errs[2] < np.degrees(np.sqrt(2) / 128) * 1.05
