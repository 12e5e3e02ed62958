"""Height-field interpolation and derivative schemes against analytic functions."""

import numpy as np
import pytest

from bumpfit._base.errors import BumpfitError
from bumpfit._scene.height import HeightField, procedural_height
from helpers import to_np


def _sampled_sine(res, k=2):
    u = (np.arange(res) + 0.5) / res
    return np.sin(2 * np.pi * k * u)[None, :].repeat(8, 0)


def _deriv_error(T, scheme, res, k=2):
    hf = HeightField(_sampled_sine(res, k), scale=1.0, wrap_u=True)
    u = np.linspace(0, 1, 997, endpoint=False) + 0.3 / 997
    uv = T.Array2(T.Float(u), T.Float(np.full_like(u, 0.5)))
    _, du, _ = hf.eval(uv, scheme)
    exact = 2 * np.pi * k * np.cos(2 * np.pi * k * u)
    return np.abs(to_np(du) - exact).max() / (2 * np.pi * k)


def test_backward_is_first_order_and_central_second_order(T):
    b = [_deriv_error(T, "backward", r) for r in (32, 64, 128)]
    c = [_deriv_error(T, "central", r) for r in (32, 64, 128)]
    q = [_deriv_error(T, "bicubic", r) for r in (32, 64, 128)]
    # halving the texel size halves a first-order error and quarters a second-order one
    assert 1.7 < b[0] / b[1] < 2.3 and 1.7 < b[1] / b[2] < 2.3, b
    assert 3.4 < c[0] / c[1] < 4.6, c
    assert q[2] < c[2] < b[2], (q, c, b)


def test_bilinear_derivative_is_the_interpolants_slope(T):
    rng = np.random.default_rng(0)
    data = rng.normal(size=(6, 9))
    hf = HeightField(data, scale=0.5, wrap_u=True)
    u, v = rng.uniform(0.05, 0.95, 200), rng.uniform(0.1, 0.9, 200)
    h = 1e-3
    f = lambda du, dv: to_np(hf.eval(T.Array2(T.Float(u + du), T.Float(v + dv)), "bilinear")[0])
    _, du, dv = hf.eval(T.Array2(T.Float(u), T.Float(v)), "bilinear")
    fd_u, fd_v = (f(h, 0) - f(-h, 0)) / (2 * h), (f(0, h) - f(0, -h)) / (2 * h)
    # points within h of a texel edge see a kink; elsewhere the interpolant is linear in u
    ok_u = np.abs(((u * 9 - 0.5) % 1) - 0.5) < 0.5 - 9 * h
    ok_v = np.abs(((v * 6 - 0.5) % 1) - 0.5) < 0.5 - 6 * h
    assert np.allclose(to_np(du)[ok_u], fd_u[ok_u], atol=2e-3) and ok_u.sum() > 150
    assert np.allclose(to_np(dv)[ok_v], fd_v[ok_v], atol=2e-3) and ok_v.sum() > 150


def test_u_wraps_on_the_sphere_and_clamps_on_the_polygon(T):
    data = np.tile(np.arange(4.0), (2, 1))
    uv = T.Array2(T.Float([0.01, 0.99]), T.Float([0.5, 0.5]))
    wrapped = to_np(HeightField(data, wrap_u=True).eval(uv)[0])
    clamped = to_np(HeightField(data, wrap_u=False).eval(uv)[0])
    assert np.allclose(wrapped, [0.0 * 0.54 + 3 * 0.46, 3 * 0.54 + 0 * 0.46], atol=1e-5)
    assert np.allclose(clamped, [0.0, 3.0])


@pytest.mark.parametrize("shape", [(1, 1), (2, 2), (1, 7)])
def test_tiny_grids_are_finite(T, shape, ):
    hf = HeightField(np.ones(shape), scale=2.0)
    uv = T.Array2(T.Float(np.linspace(0, 1, 11)), T.Float(np.linspace(0, 1, 11)))
    for scheme in ("backward", "central", "bilinear", "bicubic"):
        d, du, dv = (to_np(x) for x in hf.eval(uv, scheme))
        # Catmull-Rom weights sum to 1 only up to float32 rounding: ~1e-7 x scale x resolution
        assert np.allclose(d, 2.0, atol=1e-6) and np.allclose(du, 0, atol=1e-5) and np.allclose(dv, 0, atol=1e-5)


def test_constant_offset_changes_no_derivative(T):
    rng = np.random.default_rng(3)
    data = rng.normal(size=(16, 32))
    uv = T.Array2(T.Float(rng.uniform(0, 1, 500)), T.Float(rng.uniform(0, 1, 500)))
    for scheme in ("backward", "central", "bilinear", "bicubic"):
        a = HeightField(data, scale=0.01).eval(uv, scheme)
        b = HeightField(data + 5.0, scale=0.01).eval(uv, scheme)
        # float32: (x + 5) - (y + 5) rounds at ~5 x 6e-8 per texel, times the W/H scaling
        assert np.allclose(to_np(a[1]), to_np(b[1]), atol=32 * 0.01 * 1e-6 * 8)
        assert np.allclose(to_np(a[2]), to_np(b[2]), atol=16 * 0.01 * 1e-6 * 8)


def test_bad_height_input_is_a_clear_error():
    with pytest.raises(BumpfitError, match="NaN or Inf"):
        HeightField(np.array([[0.0, np.nan]]))
    with pytest.raises(BumpfitError, match="2-D"):
        HeightField(np.zeros(5))
    with pytest.raises(BumpfitError, match="unknown procedural"):
        procedural_height("pineapple()")


def test_procedural_orange_is_seeded():
    a, b = procedural_height("orange(seed=1, height=16, width=32)"), procedural_height("orange(seed=1, height=16, width=32)")
    c = procedural_height("orange(seed=2, height=16, width=32)")
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.shape == (16, 32) and a.min() == pytest.approx(-1) and a.max() == pytest.approx(0)
