"""An independent reference: the sphere frame, the three normal models, the bilinear height and
the per-pixel shading written in JAX (float64) for small inputs. Dr.Jit's values and gradients
must agree with JAX's (jax.grad and jax.jvp)."""

import drjit as dr
import numpy as np
import pytest

jax = pytest.importorskip("jax")
jnp = jax.numpy

from bumpfit._scene.geometry import Sphere
from bumpfit._scene.height import HeightField
from bumpfit._scene.normals import perturbed_normal
from bumpfit._render.brdf import brdf_cos


def jax_frame(u, v, R):
    phi, theta = 2 * jnp.pi * u, jnp.pi * v
    n_local = jnp.stack([jnp.sin(theta) * jnp.cos(phi), jnp.sin(theta) * jnp.sin(phi), jnp.cos(theta)], -1)
    n = n_local @ R.T
    n_u = (2 * jnp.pi * jnp.stack([-jnp.sin(theta) * jnp.sin(phi), jnp.sin(theta) * jnp.cos(phi), 0 * u], -1)) @ R.T
    n_v = (jnp.pi * jnp.stack([jnp.cos(theta) * jnp.cos(phi), jnp.cos(theta) * jnp.sin(phi), -jnp.sin(theta)], -1)) @ R.T
    return n, n_u, n_v            # unit sphere: p = n, p_u = n_u, p_v = n_v


def jax_bilinear(D, u, v, scale):
    H, W = D.shape
    x, y = u * W - 0.5, v * H - 0.5
    x0, y0 = jnp.floor(x), jnp.floor(y)
    fx, fy = x - x0, y - y0
    j0, i0 = x0.astype(int), y0.astype(int)
    col = lambda j: j % W
    row = lambda i: jnp.clip(i, 0, H - 1)
    f = lambda i, j: D[row(i), col(j)]
    f00, f01, f10, f11 = f(i0, j0), f(i0, j0 + 1), f(i0 + 1, j0), f(i0 + 1, j0 + 1)
    top, bot = f00 + (f01 - f00) * fx, f10 + (f11 - f10) * fx
    d = top + (bot - top) * fy
    ddx = (f01 - f00) * (1 - fy) + (f11 - f10) * fy
    return scale * d, scale * W * ddx, scale * H * (bot - top)


def jax_normal(model, n, n_u, n_v, d, du, dv, s=-1.0):
    p_u, p_v = n_u, n_v
    if model == "exact":
        raw = s * jnp.cross(p_u + du[:, None] * n + d[:, None] * n_u, p_v + dv[:, None] * n + d[:, None] * n_v)
    else:
        sign = -1.0 if model == "tangent" else 1.0
        raw = s * (jnp.cross(p_u, p_v) + du[:, None] * jnp.cross(n, p_v) + sign * dv[:, None] * jnp.cross(n, p_u))
    return raw / jnp.linalg.norm(raw, axis=-1, keepdims=True)


def jax_shade(normal, l, v, albedo, ks, e):
    ndl = jnp.maximum(jnp.sum(normal * l, -1), 0.0)
    h = l + v
    h = h / jnp.linalg.norm(h, axis=-1, keepdims=True)
    ndh = jnp.maximum(jnp.sum(normal * h, -1), 0.0)
    spec = ks * (e + 8) / (8 * jnp.pi) * ndh ** e * ndl
    return albedo * ndl / jnp.pi + jnp.where(jnp.sum(normal * v, -1) > 0, spec, 0.0)


def _inputs(n=64, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 1, n), rng.uniform(0.1, 0.9, n), rng.normal(size=(6, 12)), rng.normal(size=(n, 3))


def _drjit_pipeline(T, model, u, v, D, l_np, v_dir, values=None):
    sphere = Sphere()
    uv = T.Array2(T.Float(u), T.Float(v))
    sp = sphere.point(uv, T)
    vals = values if values is not None else T.Float(D.ravel())
    hf = HeightField.from_values(vals, D.shape, 0.05, True, T=T)
    nrm, _ = perturbed_normal(model, sp, *hf.eval(uv, "bilinear"), sphere.orientation)
    l = T.Array3(*(T.Float(l_np[:, c]) for c in range(3)))
    vv = T.Array3(*(T.Float(v_dir[:, c]) for c in range(3)))
    return nrm, brdf_cos(nrm, l, vv, 0.7, 0.4, 20.0)


def _jax_pipeline(model, u, v, D, l_np, v_dir):
    R = jnp.asarray(Sphere().rotation)
    n, n_u, n_v = jax_frame(jnp.asarray(u), jnp.asarray(v), R)
    d, du, dv = jax_bilinear(D, jnp.asarray(u), jnp.asarray(v), 0.05)
    nrm = jax_normal(model, n, n_u, n_v, d, du, dv)
    return nrm, jax_shade(nrm, jnp.asarray(l_np), jnp.asarray(v_dir), 0.7, 0.4, 20.0)


@pytest.mark.parametrize("model", ["exact", "tangent", "lecture"])
def test_values_and_gradients_agree_with_jax(T64, model):
    with jax.enable_x64(True):   # scoped: no float64 leaks into other tests
        u, v, D, ln = _inputs()
        l_np = ln / np.linalg.norm(ln, axis=1, keepdims=True)
        l_np[:, 2] = np.abs(l_np[:, 2])
        v_dir = np.tile([0.0, 0.0, 1.0], (len(u), 1))
        nrm_dr, val_dr = _drjit_pipeline(T64, model, u, v, D, l_np, v_dir)
        nrm_j, val_j = _jax_pipeline(model, u, v, jnp.asarray(D), l_np, v_dir)
        assert np.allclose(np.stack([np.array(c) for c in nrm_dr], -1), np.asarray(nrm_j), atol=1e-12)
        assert np.allclose(np.array(val_dr), np.asarray(val_j), atol=1e-12)
        # reverse mode: gradient of the summed shading with respect to the height texels
        values = T64.Float(D.ravel())
        dr.enable_grad(values)
        _, val = _drjit_pipeline(T64, model, u, v, D, l_np, v_dir, values)
        dr.backward(dr.sum(val))
        g_dr = np.array(dr.grad(values)).reshape(D.shape)
        g_j = jax.grad(lambda DD: jnp.sum(_jax_pipeline(model, u, v, DD, l_np, v_dir)[1]))(jnp.asarray(D))
        assert np.allclose(g_dr, np.asarray(g_j), atol=1e-10)
        # forward mode along a random tangent
        t = np.random.default_rng(5).normal(size=D.shape)
        values = T64.Float(D.ravel())
        dr.enable_grad(values)
        _, val = _drjit_pipeline(T64, model, u, v, D, l_np, v_dir, values)
        out = dr.sum(val)
        dr.set_grad(values, T64.Float(t.ravel()))
        dr.forward_to(out)
        _, jvp = jax.jvp(lambda DD: jnp.sum(_jax_pipeline(model, u, v, DD, l_np, v_dir)[1]), (jnp.asarray(D),),
                         (jnp.asarray(t),))
        assert float(dr.grad(out)[0]) == pytest.approx(float(jvp), rel=1e-9, abs=1e-12)
