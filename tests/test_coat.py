"""The dielectric coat of the diffuse term (Material.ior): against Mitsuba's own smooth
``plastic`` (whose diffuse light passes its interface twice), its gradient, and its limit."""

import numpy as np
import pytest

from bumpfit._render.brdf import coat_factor, transmittance
from bumpfit._render.shader import render, to_numpy, trace
from bumpfit._scene.geometry import Sphere
from bumpfit._scene.scene import Camera, DirectionalLight, Material, Scene
from helpers import central_difference, fd_step


def test_transmittance_limits():
    mu = np.linspace(0.05, 1, 20)
    assert np.allclose(transmittance(mu, 1.0), 1.0)                       # no interface, no loss
    t = transmittance(mu, 1.5)
    assert t[-1] == pytest.approx(1 - (0.5 / 2.5) ** 2) and np.all(np.diff(t) > 0)
    assert coat_factor(1.0, 1.0, 1.5) == pytest.approx(1.0)               # normalised at normal incidence


def test_coat_follows_mitsubas_smooth_plastic(T):
    """Mitsuba's smooth plastic under a directional light shows only its diffuse part (its
    specular is a delta the light never hits): it must be the shader's coated Lambert up to one
    constant (Mitsuba's internal-scattering normalisation, which the albedo absorbs)."""
    import mitsuba as mi
    light = DirectionalLight(direction=(0.3, 0.4, 0.87), irradiance=(2.0, 2.0, 2.0))
    cam = Camera(width=48, height=48)
    scene = Scene(surface=Sphere(), height=None, material=Material(albedo=(0.5, 0.5, 0.5), ior=1.49),
                  lights=[light], camera=cam)
    ours = to_numpy(render(scene, supersample=4, T=T)[0], cam)[..., 0].astype(np.float64)
    d = {"type": "scene", "integrator": {"type": "direct"},
         "sensor": {"type": "perspective", "fov": cam.fov, "fov_axis": "x",
                    "to_world": mi.ScalarTransform4f().look_at(origin=list(cam.origin), target=list(cam.target), up=list(cam.up)),
                    "film": {"type": "hdrfilm", "width": 48, "height": 48, "rfilter": {"type": "box"}}},
         "ball": {"type": "sphere", "bsdf": {"type": "plastic", "diffuse_reflectance": {"type": "rgb", "value": 0.5},
                                             "int_ior": 1.49, "ext_ior": 1.0, "nonlinear": False}},
         "sun": {"type": "directional", "direction": [-c for c in light.direction], "irradiance": {"type": "rgb", "value": 2.0}}}
    theirs = np.array(mi.render(mi.load_dict(d), spp=256), dtype=np.float64)[..., 0]
    hits = trace(scene, T, 1)
    n = np.stack([np.array(c) for c in hits.sp.n], -1).reshape(48, 48, 3)
    lit = np.array(hits.hit, bool).reshape(48, 48) & ((n @ np.asarray(light.direction) / np.linalg.norm(light.direction)) > 0.15)
    inner = lit & (np.abs(np.gradient(lit.astype(float))[0]) + np.abs(np.gradient(lit.astype(float))[1]) == 0)
    ratio = theirs[inner] / ours[inner]
    assert ratio.std() / ratio.mean() < 0.02                             # one constant across the ball
    plain = to_numpy(render(Scene(surface=Sphere(), height=None, material=Material(albedo=(0.5,) * 3),
                                  lights=[light], camera=cam), supersample=4, T=T)[0], cam)[..., 0]
    r0 = theirs[inner] / plain[inner]
    assert r0.std() / r0.mean() > 3 * ratio.std() / ratio.mean()         # plain Lambert does not follow it


def test_coat_index_gradient_matches_central_differences(T64):
    import drjit as dr
    light = DirectionalLight(direction=(0.5, 0.3, 0.8), irradiance=(1.0, 1.0, 1.0))

    def loss(ior_value, grad=False):
        ior = T64.Float(ior_value)
        if grad:
            dr.enable_grad(ior)
        scene = Scene(surface=Sphere(), height=None, material=Material(albedo=(0.6, 0.5, 0.4), ior=ior),
                      lights=[light], camera=Camera(width=10, height=10))
        img = render(scene, T=T64)[0]
        L = sum(dr.sum(dr.square(c)) for c in img)
        if grad:
            dr.backward(L)
            return float(dr.grad(ior)[0])
        return float(L[0])
    g = loss(1.6, grad=True)
    fd = central_difference(lambda x: loss(float(x[0])), np.array([1.6]), np.array([1.0]), fd_step(1.6))
    assert g == pytest.approx(fd, rel=1e-6)
