"""Reverse- and forward-mode AD of the shader against central finite differences, in float64.

Finite differences use the helper's step eps ~ u^(1/3) x scale, which balances truncation
(eps^2) against rounding (u / eps); with u = 2.2e-16 the relative error of the difference is
~1e-10, so 1e-6 relative tolerances leave ample room while still catching any missing term.
"""

from dataclasses import replace

import drjit as dr
import numpy as np
import pytest

from bumpfit._scene.geometry import Sphere
from bumpfit._scene.height import HeightField, orange_peel
from bumpfit._scene.scene import Camera, Material, PointLight, Scene, rotating_light
from bumpfit._render.shader import render
from helpers import central_difference, fd_step

MODELS = ["exact", "tangent", "lecture"]
SCHEMES = ["backward", "central", "bilinear", "bicubic"]


def _scene(T, surface=None, ks=0.4):
    surface = surface or Sphere()
    D = orange_peel(8, 16, seed=2, sphere=isinstance(surface, Sphere), pit_radius=0.3)
    return Scene(surface=surface, height=HeightField(D, scale=0.05, wrap_u=surface.wrap_u, T=T),
                 material=Material(albedo=(0.7, 0.5, 0.3), ks=ks, shininess=20),
                 lights=[rotating_light(30, elevation_deg=25), rotating_light(-60, elevation_deg=10)],
                 camera=Camera(width=12, height=12))


def _weights(T, n, seed=0):
    w = np.random.default_rng(seed).uniform(0.5, 1.5, (n, 3))
    return T.Array3(*(T.Float(w[:, c]) for c in range(3)))


def _image_functional(T, scene, **kw):
    """A fixed random linear functional of all rendered images: its gradient is a generic
    vector-Jacobian product of the renderer."""
    imgs = render(scene, T=T, **kw)
    n = scene.camera.width * scene.camera.height
    return sum(dr.sum(dr.sum(img * _weights(T, n, k))) for k, img in enumerate(imgs))


def _heights_fn(T, scene, model, scheme):
    shape, wrap = scene.height.shape, scene.height.wrap_u

    def f(values):
        hf = HeightField.from_values(T.Float(values), shape, scene.height.scale, wrap, T=T)
        return float(_image_functional(T, replace(scene, height=hf), normal_model=model, scheme=scheme)[0])
    return f


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("scheme", SCHEMES)
def test_height_gradient_matches_finite_differences(T64, model, scheme):
    T = T64
    scene = _scene(T)
    x0 = scene.height.numpy().ravel()
    values = T.Float(x0)
    dr.enable_grad(values)
    hf = HeightField.from_values(values, scene.height.shape, scene.height.scale, True, T=T)
    y = _image_functional(T, replace(scene, height=hf), normal_model=model, scheme=scheme)
    dr.backward(y)
    grad = np.array(dr.grad(values))
    f = _heights_fn(T, scene, model, scheme)
    rng = np.random.default_rng(7)
    worst = 0.0
    for trial in range(3):
        t = rng.normal(size=x0.size)
        t /= np.linalg.norm(t)
        fd = central_difference(f, x0, t, fd_step(1.0))
        ad = float(grad @ t)
        worst = max(worst, abs(ad - fd) / max(abs(fd), 1e-12))
    # single texels too: the one with the largest gradient
    k = int(np.argmax(np.abs(grad)))
    e = np.zeros_like(x0)
    e[k] = 1.0
    fd = central_difference(f, x0, e, fd_step(1.0))
    worst = max(worst, abs(grad[k] - fd) / max(abs(fd), 1e-12))
    assert worst < 1e-6, worst


@pytest.mark.parametrize("model", MODELS)
def test_forward_mode_matches_reverse_mode(T64, model):
    T = T64
    scene = _scene(T)
    x0 = scene.height.numpy().ravel()
    t = np.random.default_rng(3).normal(size=x0.size)
    values = T.Float(x0)
    dr.enable_grad(values)
    hf = HeightField.from_values(values, scene.height.shape, scene.height.scale, True, T=T)
    y = _image_functional(T, replace(scene, height=hf), normal_model=model, scheme="bicubic")
    dr.set_grad(values, T.Float(t))
    dr.forward_to(y)
    jvp = float(dr.grad(y)[0])
    values2 = T.Float(x0)
    dr.enable_grad(values2)
    hf2 = HeightField.from_values(values2, scene.height.shape, scene.height.scale, True, T=T)
    y2 = _image_functional(T, replace(scene, height=hf2), normal_model=model, scheme="bicubic")
    dr.backward(y2)
    vjp = float(np.array(dr.grad(values2)) @ t)
    assert abs(jvp - vjp) < 1e-10 * max(abs(vjp), 1.0)


@pytest.mark.parametrize("what", ["albedo", "ks", "light_position"])
def test_material_and_light_gradients(T64, what):
    T = T64
    scene = _scene(T)
    base = {"albedo": np.array([0.7, 0.5, 0.3]), "ks": np.array([0.4]),
            "light_position": np.array(rotating_light(30, elevation_deg=25).position)}[what]

    def build(v):
        if what == "albedo":
            return replace(scene, material=replace(scene.material, albedo=T.Array3(v[0], v[1], v[2])))
        if what == "ks":
            return replace(scene, material=replace(scene.material, ks=v[0]))
        return replace(scene, lights=[PointLight(position=T.Array3(v[0], v[1], v[2]), intensity=(20.0, 20.0, 20.0))])

    f = lambda x: float(_image_functional(T, build([T.Float(float(c)) for c in x]), normal_model="exact")[0])
    v = [T.Float(float(c)) for c in base]
    for c in v:
        dr.enable_grad(c)
    y = _image_functional(T, build(v), normal_model="exact")
    dr.backward(y)
    grad = np.array([float(dr.grad(c)[0]) for c in v])
    for i in range(len(base)):
        e = np.zeros(len(base))
        e[i] = 1.0
        fd = central_difference(f, base, e, fd_step(float(np.abs(base).max())))
        assert abs(grad[i] - fd) < 1e-6 * max(abs(fd), 1e-3), (i, grad[i], fd)


@pytest.mark.parametrize("model", ["tangent", "exact"])
def test_mitsuba_height_gradient_matches_finite_differences(T, model):
    """Mitsuba (float32 only) with the same seed on both sides of the difference: the sampling
    is then identical and the image a smooth function of the heights. The step is 1e-2 in
    height units (D ~ 1): float32 rounding of the summed image (~1e-7 relative, ~1e-4 of the
    sum here, so the sum is taken in float64) divided by 2 eps stays below the 1% tolerance, and the truncation error (eps^2 x
    third derivative) is smaller still."""
    import mitsuba as mi
    from bumpfit._render.mitsuba_plugin import scene_dict
    scene = _scene(T, ks=0.0)
    scene = replace(scene, camera=Camera(width=24, height=24), lights=scene.lights[:1])
    ms = mi.load_dict(scene_dict(scene, model, "bilinear", "direct"))
    params = mi.traverse(ms)
    key = "surface.bsdf.height"
    x0 = np.array(params[key])
    w = mi.TensorXf(np.random.default_rng(1).uniform(0.5, 1.5, (24, 24, 3)).astype(np.float32))

    def f(x, grad=False):
        val = mi.Float(np.asarray(x, np.float32))
        if grad:
            dr.enable_grad(val)
        params[key] = val
        params.update()
        # mi.render decorrelates the differential pass from the primal one (seed_grad defaults to
        # a hash of seed, and seed_grad == seed is refused): ask for the gradient of the image
        # that seed 3 renders, which is what the finite differences see
        img = mi.render(ms, params, spp=16, seed=4 if grad else 3, seed_grad=3 if grad else 0)
        if grad:
            dr.backward(dr.sum(img * w, axis=None))
            return np.array(dr.grad(val), dtype=np.float64)
        # sum in float64: a float32 total would round at ~1e-4 of itself, which / 2 eps swamps
        # the difference
        return float(np.sum(np.array(img, np.float64) * np.array(w, np.float64)))
    g = f(x0, grad=True)
    t = np.random.default_rng(2).normal(size=x0.size)
    t /= np.linalg.norm(t)
    fd = central_difference(f, x0, t, 1e-2)     # float32 inputs: the step of the docstring
    assert abs(g @ t - fd) < 0.01 * abs(fd), (g @ t, fd)


def test_footprint_mean_height_gradient_matches_finite_differences(T64):
    """--pixel-area slopes: the height seen through each pixel's footprint (FootprintMean) is
    differentiated like the height itself."""
    from bumpfit._scene.height import FootprintMean
    T = T64
    scene = _scene(T)
    n = scene.camera.width * scene.camera.height
    rng = np.random.default_rng(3)
    dx, dy = (T.Array2(T.Float(rng.uniform(-0.03, 0.03, n)), T.Float(rng.uniform(-0.03, 0.03, n))) for _ in range(2))
    shape, x0 = scene.height.shape, scene.height.numpy().ravel()

    def functional(values):
        hf = HeightField.from_values(values, shape, scene.height.scale, True, T=T)
        return _image_functional(T, replace(scene, height=FootprintMean(hf, dx, dy)), normal_model="tangent",
                                 scheme="bilinear")
    values = T.Float(x0)
    dr.enable_grad(values)
    dr.backward(functional(values))
    grad = np.array(dr.grad(values))
    assert np.abs(grad).max() > 0
    f = lambda v: float(functional(T.Float(v))[0])
    for t in rng.normal(size=(3, x0.size)):
        t /= np.linalg.norm(t)
        fd = central_difference(f, x0, t, fd_step(1.0))
        assert abs(float(grad @ t) - fd) < 1e-6 * max(abs(fd), 1e-12), (float(grad @ t), fd)
