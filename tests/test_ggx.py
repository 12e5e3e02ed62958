"""The GGX microfacet lobe (Material(lobe="ggx")): against Mitsuba's own roughplastic, its
gradients, its grazing limit, and its directional-albedo table for environment light."""

import numpy as np
import pytest

from bumpfit._render.brdf import brdf_cos, ggx_alpha
from bumpfit._render.shader import render, to_numpy, trace
from bumpfit._scene.geometry import Sphere
from bumpfit._scene.scene import Camera, Material, PointLight, Scene
from helpers import central_difference, fd_step


def _mitsuba_roughplastic(cam, light, alpha, ior, spp=256):
    import mitsuba as mi
    d = {"type": "scene", "integrator": {"type": "direct"},
         "sensor": {"type": "perspective", "fov": cam.fov, "fov_axis": "x",
                    "to_world": mi.ScalarTransform4f().look_at(origin=list(cam.origin), target=list(cam.target), up=list(cam.up)),
                    "film": {"type": "hdrfilm", "width": cam.width, "height": cam.height, "rfilter": {"type": "box"}}},
         "ball": {"type": "sphere", "bsdf": {"type": "roughplastic", "distribution": "ggx", "alpha": alpha,
                                             "diffuse_reflectance": {"type": "rgb", "value": 0.0},
                                             "int_ior": ior, "ext_ior": 1.0, "nonlinear": False}},
         "lamp": {"type": "point", "position": list(light.position), "intensity": {"type": "rgb", "value": 20.0}}}
    return np.array(mi.render(mi.load_dict(d), spp=spp), dtype=np.float64)[..., 0]


def test_ggx_lobe_follows_mitsubas_roughplastic(T):
    """With a black base, roughplastic is its specular lobe alone: F D G / (4 cos_v) with the
    exact Fresnel and Smith shadowing. The shader's GGX lobe (ks 1, the same alpha and index)
    must match it pixel by pixel, the highlight included; Blinn-Phong of the same width must not."""
    alpha, ior = 0.15, 1.49
    e = 2.0 / alpha ** 2 - 2.0
    assert ggx_alpha(e) == pytest.approx(alpha)
    light = PointLight(position=(2.5, 1.5, 3.0), intensity=(20.0, 20.0, 20.0))
    cam = Camera(width=48, height=48)
    hits = trace(Scene(surface=Sphere(), height=None, camera=cam), T, 1)
    inner = np.array(hits.hit, bool).reshape(48, 48)
    inner &= np.roll(inner, 1, 0) & np.roll(inner, -1, 0) & np.roll(inner, 1, 1) & np.roll(inner, -1, 1)
    theirs = _mitsuba_roughplastic(cam, light, alpha, ior)

    def ours(lobe):
        scene = Scene(surface=Sphere(), height=None, lights=[light], camera=cam,
                      material=Material(albedo=(0.0,) * 3, ks=1.0, shininess=e, ior=ior, lobe=lobe))
        return to_numpy(render(scene, supersample=4, T=T)[0], cam)[..., 0].astype(np.float64)
    ggx, phong = ours("ggx"), ours("phong")
    rel = lambda img: np.abs(img - theirs)[inner].sum() / theirs[inner].sum()
    assert rel(ggx) < 0.03
    assert rel(phong) > 5 * rel(ggx)


def test_ggx_gradients_match_central_differences(T64):
    import drjit as dr
    light = PointLight(position=(1.5, 2.0, 3.0), intensity=(5.0, 5.0, 5.0))

    def loss(x, grad_index=None):
        vals = [T64.Float(float(v)) for v in x]
        if grad_index is not None:
            dr.enable_grad(vals[grad_index])
        ks, e, ior = vals
        scene = Scene(surface=Sphere(), height=None, lights=[light], camera=Camera(width=10, height=10),
                      material=Material(albedo=(0.3, 0.2, 0.1), ks=ks, shininess=e, ior=ior, lobe="ggx"))
        img = render(scene, T=T64)[0]
        L = sum(dr.sum(dr.square(c)) for c in img)
        if grad_index is not None:
            dr.backward(L)
            return float(dr.grad(vals[grad_index])[0])
        return float(L[0])
    x0 = np.array([0.7, 60.0, 1.5])
    for i in range(3):
        fd = central_difference(lambda x: loss(x), x0, np.eye(3)[i], fd_step(x0[i]))
        assert loss(x0, grad_index=i) == pytest.approx(fd, rel=1e-5), i


def test_ggx_is_finite_at_grazing_and_extreme_widths(T):
    import drjit as dr
    n = T.Array3(0.0, 0.0, 1.0)
    for e in (1.0, 20.0, 4096.0, 1e6):
        for cv, cl in ((1e-7, 1.0), (1.0, 1e-7), (0.0, 0.0), (1e-7, 1e-7), (1.0, 1.0)):
            v = T.Array3(float(np.sqrt(1 - cv * cv)), 0.0, cv)
            l = T.Array3(-float(np.sqrt(1 - cl * cl)), 0.0, cl)
            value = brdf_cos(n, l, v, T.Array3(0.5, 0.5, 0.5), 1.0, e, 1.5, "ggx")
            assert all(np.isfinite(np.array(c)).all() for c in value), (e, cv, cl)
            assert float(dr.min(value[0])[0]) >= 0.0


def test_ggx_albedo_table_is_a_reflectance():
    from bumpfit._render.env_lighting import ggx_albedo_tables, lobe_albedo_table
    log_e, mus, _ = lobe_albedo_table()
    e1, e2 = ggx_albedo_tables()
    E = 0.04 * e1 + 0.96 * e2
    assert np.all(np.isfinite(e1)) and np.all(e1 >= 0) and np.all(e1 <= 1.0 + 1e-9)
    assert np.all(E[:, 1:] <= e1[:, 1:] + 1e-12) and np.all(e2 <= e1 + 1e-12)
    # a narrow lobe at normal view reflects F0 (e1 -> 1 as shadowing vanishes), more towards grazing
    assert e1[-1, -1] == pytest.approx(1.0, abs=0.02)
    assert E[-1, 4] > E[-1, -1]


@pytest.mark.parametrize("model", ["prefiltered", "sampled", "quadrature"])
def test_ggx_under_a_constant_sky_is_its_directional_albedo(T, model):
    """For L = 1 the GGX lobe's glossy radiance is ks E(e, n . v) (the table), under every
    glossy model: each reads the sky through the Blinn-Phong lobe of the same width and then
    takes the GGX albedo, so this checks that exchange (and that quadrature gets its tables)."""
    import math
    from bumpfit._render.env_lighting import EnvLightingOptions, ggx_albedo_tables, lobe_albedo_table
    from bumpfit._scene.environment import LatLongEnvironment
    env = LatLongEnvironment(np.ones((33, 64, 3), np.float32), T=T)
    scene = Scene(surface=Sphere(), height=None, camera=Camera(width=16, height=16), environment=env,
                  material=Material(albedo=(0.0,) * 3, ks=0.5, shininess=40.0, ior=1.5, lobe="ggx"))
    img = to_numpy(render(scene, env_options=EnvLightingOptions(glossy=model, glossy_samples=64), T=T)[0],
                   scene.camera).reshape(-1, 3)[:, 0]
    assert np.all(np.isfinite(img))
    hits = trace(scene, T)
    hit = np.array(hits.hit, bool)
    nv = np.sum(np.stack([np.array(c) for c in hits.sp.n], -1) * -np.stack([np.array(c) for c in hits.d], -1), -1)
    log_e, mus, _ = lobe_albedo_table()
    e1, e2 = ggx_albedo_tables()
    f0 = 0.04
    row = np.array([np.interp(math.log2(40.0), log_e, f0 * e1[:, j] + (1 - f0) * e2[:, j]) for j in range(len(mus))])
    expected = 0.5 * np.interp(nv[hit], mus, row)
    inner = nv[hit] > 0.3
    tol = {"prefiltered": 0.01, "sampled": 0.01, "quadrature": 0.06}[model]
    assert np.abs(img[hit][inner] - expected[inner]).max() / expected[inner].max() < tol
