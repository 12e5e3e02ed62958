"""The stress matrix: every configuration must give finite images and gradients and sane
physics (non-negative radiance, darkness where the light is behind the surface, an energy
bound), at the numerical extremes users will hit."""

import math
from dataclasses import replace

import drjit as dr
import numpy as np
import pytest

from bumpfit._scene.cubemap import NormalizationCubeMap
from bumpfit._scene.environment import LatLongEnvironment, default_environment
from bumpfit._scene.geometry import Quad, Sphere
from bumpfit._scene.height import HeightField, orange_peel
from bumpfit._scene.scene import Camera, DirectionalLight, Material, PointLight, Scene, rotating_light
from bumpfit._render.shader import render, shade_normals, to_numpy, trace


def base(surface=None, scale=0.01, texels=(16, 32), res=24, lights=None, material=None, camera=None, env=None):
    surface = surface or Sphere()
    sphere = isinstance(surface, Sphere)
    D = orange_peel(*texels, seed=4, sphere=sphere) if min(texels) > 2 else np.linspace(0, 1, texels[0] * texels[1]).reshape(texels)
    return Scene(surface=surface, height=HeightField(D, scale=scale, wrap_u=sphere),
                 material=material or Material(albedo=(0.8, 0.6, 0.4), ks=0.3, shininess=40),
                 lights=lights if lights is not None else [rotating_light(40, elevation_deg=20)],
                 camera=camera or Camera(width=res, height=res), environment=env)


def nyquist(k_factor, scheme):
    H, W = 16, 32
    u = (np.arange(W) + 0.5) / W
    D = np.tile(np.sin(2 * np.pi * (W / 2) * k_factor * u + 0.3), (H, 1))
    s = base()
    return replace(s, height=HeightField(D, scale=0.02)), {"scheme": scheme}


POLE_SPHERE = Sphere(pole=(0, 0, 1), seam=(1, 0, 0))
CONFIGS = {
    **{f"pole facing camera, {m}": (lambda m=m: (base(POLE_SPHERE), {"normal_model": m})) for m in ("exact", "tangent", "lecture")},
    **{f"pole facing camera, sampled peel, {s}": (lambda s=s: (base(POLE_SPHERE, texels=(32, 64)), {"scheme": s}))
       for s in ("backward", "central", "bilinear", "bicubic")},
    "grazing view of the polygon (89.5 deg)": lambda: (base(Quad(), camera=Camera(origin=(0, 4 * math.cos(math.radians(89.5)) * 0 + 0.035, 4), target=(0, 0, 0), up=(0, 1, 0), fov=20, width=24, height=24)), {}),
    "polygon seen edge-on": lambda: (base(Quad(normal=(0, 1, 0), up=(0, 0, 1)), camera=Camera(origin=(0, 0, 4))), {}),
    "sphere silhouette at 128 px (n.v -> 0)": lambda: (base(res=128), {"normal_model": "exact"}),
    "light behind the surface": lambda: (base(lights=[rotating_light(180, elevation_deg=0)]), {"dark": True}),
    "light at grazing incidence": lambda: (base(lights=[DirectionalLight(direction=(1, 0, 0))]), {}),
    "light placed on the surface": lambda: (base(lights=[PointLight(position=(0, 0, 1.0), intensity=(5, 5, 5))]), {}),
    "light inside the sphere": lambda: (base(lights=[PointLight(position=(0, 0, 0), intensity=(5, 5, 5))]), {"dark": True}),
    "d = 0": lambda: (base(scale=0.0), {}),
    "d = 0, exact, bicubic": lambda: (base(scale=0.0), {"normal_model": "exact", "scheme": "bicubic"}),
    **{f"huge d (scale {s:g}), {m}": (lambda s=s, m=m: (base(scale=s), {"normal_model": m, "flipped": True}))
       for s, m in ((10.0, "exact"), (10.0, "tangent"), (1e3, "lecture"))},
    **{f"frequency {f:g} x Nyquist, {s}": (lambda f=f, s=s: nyquist(f, s)) for f in (1.0, 2.0) for s in ("backward", "bicubic")},
    **{f"{h}x{w} height grid, {s}": (lambda h=h, w=w, s=s: (base(texels=(h, w)), {"scheme": s}))
       for h, w in ((1, 1), (2, 2)) for s in ("backward", "central", "bilinear", "bicubic")},
    "1 x 1 image": lambda: (base(res=1), {}),
    "float32 near overflow (scale 1e30)": lambda: (base(scale=1e30), {"normal_model": "exact"}),
    "float32 near underflow (scale 1e-38)": lambda: (base(scale=1e-38), {"normal_model": "exact"}),
    "very bright light (1e30 W/sr)": lambda: (base(lights=[rotating_light(30, intensity=(1e30,) * 3)]), {}),
    "zero albedo": lambda: (base(material=Material(albedo=(0, 0, 0), ks=0.3)), {}),
    "zero albedo and no specular": lambda: (base(material=Material(albedo=(0, 0, 0), ks=0.0)), {"dark": True}),
    "shininess 1e4": lambda: (base(material=Material(albedo=(0.5,) * 3, ks=1.0, shininess=1e4)), {}),
    "shininess 0.01": lambda: (base(material=Material(albedo=(0.5,) * 3, ks=1.0, shininess=0.01)), {}),
    "bright environment, mirror": lambda: (base(material=Material(albedo=(0.2,) * 3, kr=1.0), env=LatLongEnvironment(default_environment(16, 32) * 1e4)), {}),
    "normalization cube map of resolution 1": lambda: (base(), {"normalizer": NormalizationCubeMap(1)}),
    "camera inside the sphere": lambda: (base(camera=Camera(origin=(0, 0, 0.5), target=(0, 0, 1))), {"flipped": True}),
    "single light": lambda: (base(lights=[rotating_light(0)]), {}),
    "lights all at one angle": lambda: (base(lights=[rotating_light(20)] * 4), {}),
    "no lights (environment only)": lambda: (base(lights=[], env=LatLongEnvironment(default_environment(16, 32))), {}),
    "huge sphere (radius 1e4)": lambda: (base(Sphere(radius=1e4), camera=Camera(origin=(0, 0, 3e4))), {}),
    "tiny sphere (radius 1e-4)": lambda: (base(Sphere(radius=1e-4), scale=1e-6, camera=Camera(origin=(0, 0, 4e-4)),
                                               lights=[PointLight(position=(1e-3, 0, 1e-3), intensity=(1e-6,) * 3)]), {}),
}


def test_the_matrix_is_large_enough():
    assert len(CONFIGS) >= 40


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_stress(T, name):
    scene, opts = CONFIGS[name]()
    kw = {k: opts[k] for k in ("normal_model", "scheme", "normalizer") if k in opts}
    values = dr.detach(scene.height.values)
    dr.enable_grad(values)
    hf = HeightField.from_values(values, scene.height.shape, scene.height.scale, scene.height.wrap_u, T=T)
    s = replace(scene, height=hf)
    images = render(s, T=T, **kw)
    loss = sum(dr.sum(dr.sum(img)) for img in images)
    # some configurations do not depend on the height at all (d = 0 is folded away, nearest
    # cube-map lookups have no derivative): a zero gradient is then the right answer
    dr.backward(loss, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
    grad = np.array(dr.grad(values))
    for img in images:
        a = to_numpy(img, scene.camera)
        assert np.all(np.isfinite(a)), "image has NaN/Inf"
        assert a.min() >= 0, "negative radiance"
        if opts.get("dark"):
            assert a.max() == 0, "lit where the light is behind the surface"
    assert np.all(np.isfinite(grad)), "gradient has NaN/Inf"
    normal, flipped = shade_normals(s, trace(s, T), T, kw.get("normal_model", "tangent"), kw.get("scheme", "bilinear"))
    n = np.stack([np.array(c) for c in normal], -1)
    assert np.all(np.isfinite(n)) and np.allclose(np.linalg.norm(n, axis=1), 1, atol=1e-3 if "normalizer" in kw else 1e-5)
    if opts.get("flipped"):
        assert np.array(flipped).any(), "normals turned away from the viewer must be flagged"
    # energy: a Lambertian pixel can't exceed albedo / pi x the largest irradiance
    if scene.lights and not scene.material.ks and not scene.environment:
        from bumpfit._render.shader import light_at
        E = max(float(np.max(np.array(c))) for c in light_at(scene.lights[0], trace(s, T).sp.p, T)[1])
        assert to_numpy(images[0], scene.camera).max() <= max(scene.material.albedo) / math.pi * E * (1 + 1e-5)


@pytest.mark.parametrize("lights,ok", [([rotating_light(20)] * 4, False), ([rotating_light(0)], False),
                                       ([rotating_light(a, elevation_deg=25) for a in (0, 60, 120, 300)], True)])
def test_ill_posed_fits_are_reported(T, lights, ok):
    from bumpfit._fit.config import FitConfig
    from bumpfit._fit.driver import fit
    scene = base(texels=(8, 16))
    targets = [to_numpy(i, scene.camera) for i in render(scene, lights=lights, T=T)]
    r = fit(replace(scene, height=None), lights, targets, 0.01, FitConfig(iterations=5, schedule=((8, 16),), levels=2),
            truth=scene.height.numpy() * 0.01, T=T, progress=False)
    assert np.all(np.isfinite(r.height))
    assert ("warning" not in r.metrics) == ok
    assert (r.metrics["observed_fraction"] > 0) == ok


@pytest.mark.parametrize("name", ["pole facing camera, exact", "huge d (scale 10, exact)", "light placed on the surface"])
def test_stress_mitsuba(name):
    from bumpfit._render.mitsuba_plugin import render_mitsuba
    key = name if name in CONFIGS else "huge d (scale 10), exact"
    scene, opts = CONFIGS[key]()
    img = render_mitsuba(scene, normal_model=opts.get("normal_model", "tangent"), spp=4)[0]
    assert np.all(np.isfinite(img)) and img.min() >= 0
