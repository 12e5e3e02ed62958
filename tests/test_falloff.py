"""The recovered diffuse falloff t(n . l) t(n . v) (Material.falloff): its gradient with respect
to each knot against central finite differences (float64, point light and environment), unit
knots reproducing Lambert exactly, and the split of shading into its diffuse and other parts."""


import drjit as dr
import numpy as np
import pytest

from bumpfit._render.brdf import FALLOFF_KNOTS, brdf_cos, falloff_curve
from bumpfit._render.env_lighting import falloff_band_table
from bumpfit._render.shader import environment_term, render, shade, shade_normals, trace
from bumpfit._scene.environment import LatLongEnvironment, default_environment
from bumpfit._scene.geometry import Sphere
from bumpfit._scene.height import HeightField, orange_peel
from bumpfit._scene.scene import Camera, Material, Scene, rotating_light
from helpers import central_difference, fd_step


def _scene(T, env=True, falloff=None):
    D = orange_peel(8, 16, seed=2, pit_radius=0.3)
    environment = LatLongEnvironment(default_environment(16, 32), T=T, to_world=None) if env else None
    return Scene(surface=Sphere(), height=HeightField(D, scale=0.05, T=T),
                 material=Material(albedo=(0.7, 0.5, 0.3), ks=0.3, shininess=30.0, lobe="ggx", ior=1.5,
                                   falloff=falloff),
                 lights=[rotating_light(30, elevation_deg=25)], camera=Camera(width=12, height=12),
                 environment=environment)


def _functional(T, scene):
    imgs = render(scene, T=T, normal_model="tangent", scheme="bilinear")
    w = np.random.default_rng(0).uniform(0.5, 1.5, (12 * 12, 3))
    return sum(dr.sum(dr.sum(img * T.Array3(*(T.Float(w[:, c]) for c in range(3))))) for img in imgs)


def test_unit_knots_are_lambert(T):
    n = T.Array3(0.0, 0.0, 1.0)
    for theta in (0.0, 0.4, 1.2, 1.5):
        l = T.Array3(float(np.sin(theta)), 0.0, float(np.cos(theta)))
        v = T.Array3(float(-np.sin(0.3)), 0.0, float(np.cos(0.3)))
        a = brdf_cos(n, l, v, 0.8, 0.0, 20.0, falloff=[1.0] * FALLOFF_KNOTS)
        b = brdf_cos(n, l, v, 0.8, 0.0, 20.0)
        assert abs(float(a[0]) - float(b[0])) < 1e-7
    # the basis functions interpolate the knots and partition unity
    mu = T.Float(np.linspace(0, 1, 101))
    assert np.allclose(np.array(falloff_curve(mu, [1.0] * FALLOFF_KNOTS)), 1.0, atol=1e-6)
    knots = list(np.linspace(0.2, 1.0, FALLOFF_KNOTS))
    at = T.Float(((np.arange(FALLOFF_KNOTS)) / (FALLOFF_KNOTS - 1)) ** 2)
    assert np.allclose(np.array(falloff_curve(at, knots)), knots, atol=1e-6)
    # the sky's kernel mu t(mu) with t = 1 is the clamped cosine: its band ratios are 1
    assert np.allclose(falloff_band_table(6).sum(0)[[0, 1, 2, 4, 6]], 1.0, atol=1e-9)


def test_falloff_is_smooth_through_its_knots_and_finite_at_grazing(T):
    """C1: at every inner knot the slopes from the left and the right agree (piecewise-linear
    hats' slopes jumped there, and a fit read the kinks as rings of residual, README); a line
    through the knots is reproduced; at n . l <= 0 (a clamped cosine) the gradient is 0, not the
    NaN of sqrt's infinite derivative at 0 times 0."""
    import drjit as dr
    from bumpfit._render.brdf import falloff_basis
    K = FALLOFF_KNOTS
    knots = np.random.default_rng(4).uniform(0.2, 1.0, K)
    t = lambda x: sum(w * falloff_basis(x, k, K) for k, w in enumerate(knots))
    h = 1e-6
    for k in range(1, K - 1):
        left, right = (t(k) - t(k - h)) / h, (t(k + h) - t(k)) / h
        assert abs(left - right) < 1e-4 * max(1.0, abs(left)), (k, left, right)
    x = np.linspace(0, K - 1, 301)
    assert np.allclose(sum(k * falloff_basis(x, k, K) for k in range(K)), x, atol=1e-12)
    mu = T.Float(np.array([-0.2, 0.0, 1e-9, 0.3], np.float32))
    dr.enable_grad(mu)
    dr.backward(dr.sum(falloff_curve(dr.fmax(mu, 0.0), list(knots))))
    g = np.array(dr.grad(mu))
    assert np.all(np.isfinite(g)) and g[0] == 0.0 and g[1] == 0.0


@pytest.mark.parametrize("env", [False, True])
def test_knot_gradients_match_finite_differences(T64, env):
    T = T64
    base = np.linspace(0.3, 1.0, FALLOFF_KNOTS)
    # the knots opaque (a literal is folded into the kernels, compiled anew at every step) and
    # spread to the frame's 12 x 12 lanes, as a fit spreads its material (a scalar read by wide
    # expressions costs the backward pass a reduction kernel per use: 199 kernels)
    lanes = dr.zeros(T.UInt, 12 * 12)
    spread = lambda values: [dr.gather(T.Float, v, lanes) for v in values]
    f = lambda x: float(_functional(T, _scene(T, env, spread(dr.opaque(T.Float, float(c)) for c in x)))[0])
    knots = [dr.opaque(T.Float, float(c)) for c in base]
    for k in knots:
        dr.enable_grad(k)
    dr.backward(_functional(T, _scene(T, env, spread(knots))))
    grad = np.array([float(dr.grad(k)[0]) for k in knots])
    assert np.all(np.isfinite(grad)) and np.abs(grad).max() > 0
    for i in (0, FALLOFF_KNOTS // 2, FALLOFF_KNOTS - 1):        # grazing, middle, normal incidence
        e = np.zeros(FALLOFF_KNOTS)
        e[i] = 1.0
        fd = central_difference(f, base, e, fd_step(1.0))
        # FD's rounding is ~u |f| / eps: relative to the largest knot's gradient, not a small one's
        assert abs(grad[i] - fd) < 1e-6 * max(abs(fd), np.abs(grad).max()), (i, grad[i], fd)


@pytest.mark.parametrize("falloff", [None, list(np.linspace(0.3, 1.0, FALLOFF_KNOTS))])
def test_parts_recombine_to_the_radiance(T, falloff):
    """shade / environment_term with parts=True: albedo x diffuse + rest is the radiance."""
    scene = _scene(T, True, falloff)
    hits = trace(scene, T)
    normal, _ = shade_normals(scene, hits, T, "tangent", "bilinear")
    albedo = T.Array3(*scene.material.albedo)
    for whole, (diffuse, rest) in ((shade(scene, hits, normal, scene.lights[0], T),
                                    shade(scene, hits, normal, scene.lights[0], T, parts=True)),
                                   (environment_term(scene, hits, normal, T),
                                    environment_term(scene, hits, normal, T, parts=True))):
        a = np.stack([np.array(c) for c in whole])
        b = np.stack([np.array(c) for c in albedo * diffuse + rest])
        assert np.all(np.isfinite(b)) and np.allclose(a, b, rtol=1e-5, atol=1e-7)


def test_sunsky_emitter_turns_with_its_map(T):
    """The emitter a map was baked from, turned by R, shows at R d what the unturned one shows
    at d (its sun included): the frame sunsky_emitter gives matches the map's."""
    import mitsuba as mi
    from bumpfit._scene.sunsky import _eval, sun_direction, sunsky_emitter
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.eye(4)
    R[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    plain = mi.load_dict(sunsky_emitter(40.0, 60.0))
    turned = mi.load_dict(sunsky_emitter(40.0, 60.0, to_world=R))
    d = np.random.default_rng(1).normal(size=(64, 3))
    d = np.vstack([d / np.linalg.norm(d, axis=1, keepdims=True), sun_direction(40.0, 60.0)[None]])
    a, b = _eval(plain, d), _eval(turned, d @ R[:3, :3].T)
    assert np.allclose(a, b, rtol=1e-3, atol=1e-4)
    assert a[-1].max() > 100 * np.median(a)          # the last direction looks at the sun
