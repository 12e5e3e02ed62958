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
    from bumpfit._render.env_lighting import COAT_IORS, ggx_albedo_tables
    from bumpfit._render.brdf import schlick_f0
    E = ggx_albedo_tables()                                     # (iors, widths, view cosines)
    assert np.all(np.isfinite(E)) and np.all(E >= 0) and np.all(E <= 1.0 + 1e-9)
    assert np.all(E[0] < 1e-9)                                   # index 1: nothing reflects
    # a denser coat reflects more, at every view short of grazing (there Brewster's angle moves through)
    assert np.all(np.diff(E[:, :, 8:], axis=0) > 0)
    # a narrow lobe at normal view reflects F0, more towards grazing
    k = int(np.argmin(np.abs(COAT_IORS - 1.5)))
    assert E[k, -1, -1] == pytest.approx(schlick_f0(1.5), rel=0.03)
    assert E[k, -1, 4] > E[k, -1, -1]


def test_ggx_albedo_table_is_roughplastics_albedo():
    """The table against a direct 2D quadrature of F D G / (4 n . v) over the reflected
    directions with the exact unpolarised Fresnel, as roughplastic evaluates it (Schlick's F
    left the table 10-20% low at n . v = 0.4-0.8 for index 1.49)."""
    import math
    from bumpfit._render.brdf import transmittance
    from bumpfit._render.env_lighting import COAT_IORS, ggx_albedo_tables, lobe_albedo_table
    log_e, mus, _ = lobe_albedo_table()
    E = ggx_albedo_tables()
    th = np.linspace(0, np.pi / 2, 1500)[:, None]
    ph = np.linspace(0, 2 * np.pi, 1500, endpoint=False)[None, :]
    w = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th) * np.ones_like(ph)], -1)
    for ior in (1.5, 2.0):
        k = int(np.argmin(np.abs(COAT_IORS - ior)))
        for le, mu in ((5.0, 0.6), (7.0, 0.4), (7.0, 0.8), (3.0, 0.25)):
            a2 = 2.0 / (2.0 ** le + 2.0)
            v = np.array([math.sqrt(1 - mu * mu), 0.0, mu])
            h = w + v
            h /= np.linalg.norm(h, axis=-1, keepdims=True)
            nh, nl, vh = h[..., 2], w[..., 2], h @ v
            g1 = lambda c: 2 * c / (c + np.sqrt(a2 + (1 - a2) * c * c))
            f = (1 - transmittance(vh, COAT_IORS[k])) * a2 / (np.pi * (nh * nh * (a2 - 1) + 1) ** 2) * g1(nl) * g1(mu) / (4 * mu)
            direct = (f * np.sin(th)).sum() * (th[1, 0] - th[0, 0]) * (ph[0, 1] - ph[0, 0])
            table = np.interp(mu, mus, E[k, list(log_e).index(le)])
            assert table == pytest.approx(direct, rel=0.02), (ior, le, mu)


@pytest.mark.parametrize("model", ["prefiltered", "sampled", "quadrature"])
def test_ggx_under_a_constant_sky_is_its_directional_albedo(T, model):
    """For L = 1 the GGX lobe's glossy radiance is ks E(e, n . v) (the table), under every
    glossy model: each reads the sky through the Blinn-Phong lobe of the same width and then
    takes the GGX albedo, so this checks that exchange (and that quadrature gets its tables)."""
    import math
    from bumpfit._render.env_lighting import COAT_IORS, EnvLightingOptions, ggx_albedo_tables, lobe_albedo_table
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
    E = ggx_albedo_tables()[int(np.argmin(np.abs(COAT_IORS - 1.5)))]
    row = np.array([np.interp(math.log2(40.0), log_e, E[:, j]) for j in range(len(mus))])
    expected = 0.5 * np.interp(nv[hit], mus, row)
    inner = nv[hit] > 0.3
    tol = {"prefiltered": 0.01, "sampled": 0.01, "quadrature": 0.06}[model]
    assert np.abs(img[hit][inner] - expected[inner]).max() / expected[inner].max() < tol


def test_ggx_bands_are_the_lobes_convolution():
    """ggx_bands' Funk-Hecke factors against a direct 2D quadrature of the GGX kernel (D of the
    half angle, cut at the tangent plane) on P_l: by Funk-Hecke, convolving P_l(w . c) with the
    normalised kernel about R gives lambda_l P_l(R . c); here R = c."""
    from bumpfit._render.env_lighting import ggx_bands
    order, e_prime = 12, 16.0
    lam = ggx_bands(order, [e_prime])[:, 0]
    a2 = 2.0 / (4 * e_prime + 2)
    gamma = np.linspace(0.0, np.pi / 2, 20001)                  # angle from R, the trapezoid rule in gamma
    th = gamma / 2
    D = a2 / (np.cos(th) ** 4 * (a2 + np.tan(th) ** 2) ** 2)
    weight = D * np.sin(gamma)
    mu = np.cos(gamma)
    for l in (0, 1, 2, 5, 12):
        P = np.polynomial.legendre.Legendre.basis(l)(mu)
        direct = np.trapezoid(weight * P, gamma) / np.trapezoid(weight, gamma)
        assert lam[l] == pytest.approx(direct, abs=2e-4)
    assert lam[0] == pytest.approx(1.0)
    assert np.all(np.diff(lam) < 0)                              # a blur: every band damped, the finer the more


def _coat_against_roughplastic(T, env, ior, res, spp, alpha=0.15):
    """A smooth sphere under ``env``: the shader's scene with a GGX coat alone (black base,
    ks 1), Mitsuba's roughplastic render of it (multijitter), and each pixel's n . v."""
    from bumpfit._render.backends import render_scene
    from bumpfit._scene.scene import MitsubaMaterial
    cam = Camera(width=res, height=res)
    theirs = render_scene(Scene(surface=Sphere(), height=None, camera=cam, environment=env, material=Material(albedo=(0.0,) * 3),
                                target_bsdf=MitsubaMaterial("roughplastic", alpha=alpha, int_ior=ior)),
                          backend="mitsuba", spp=spp, sampler="multijitter")[..., 0].astype(np.float64)
    scene = Scene(surface=Sphere(), height=None, camera=cam, environment=env,
                  material=Material(albedo=(0.0,) * 3, ks=1.0, shininess=2.0 / alpha ** 2 - 2.0, ior=ior, lobe="ggx"))
    hits = trace(scene, T, 1)
    nv = np.sum(np.stack([np.array(c) for c in hits.sp.n], -1) * -np.stack([np.array(c) for c in hits.d], -1), -1)
    return scene, theirs, nv


@pytest.mark.parametrize("ior", [1.49, 2.2])
def test_ggx_under_a_constant_sky_matches_roughplastic(T, ior):
    """Mitsuba's roughplastic (black base, path tracer) under a uniform sky against the shader's
    GGX lobe: the directional albedo at every view, by rings of n . v (a Schlick-Fresnel table
    was 11-19% dark at n . v = 0.3-0.85)."""
    from bumpfit._scene.environment import LatLongEnvironment
    res = 48
    env = LatLongEnvironment(np.ones((33, 64, 3), np.float32), T=T)
    scene, theirs, nv = _coat_against_roughplastic(T, env, ior, res, spp=256)
    ours = to_numpy(render(scene, supersample=4, T=T)[0], scene.camera)[..., 0].astype(np.float64)
    hits = trace(scene, T, 1)
    inner = np.array(hits.hit, bool).reshape(res, res)
    inner &= np.roll(inner, 1, 0) & np.roll(inner, -1, 0) & np.roll(inner, 1, 1) & np.roll(inner, -1, 1)
    nv = nv.reshape(res, res)
    for lo, hi in ((0.15, 0.5), (0.5, 0.7), (0.7, 0.85), (0.85, 1.01)):
        ring = inner & (nv >= lo) & (nv < hi)
        assert ring.sum() >= 40
        assert ours[ring].sum() / theirs[ring].sum() == pytest.approx(1.0, abs=0.02), (lo, hi)


def _window_sky(h=65, w=128):
    """A dim sky with one bright rectangular window (30x the sky, ~23 x 17 deg): extended, so
    it stays in the sky rather than being taken out as a sun."""
    from bumpfit._scene.environment import latlong_directions
    d = latlong_directions(h, w)
    win = (np.abs(np.arctan2(d[..., 0], d[..., 2]) - 0.6) < 0.2) & (np.abs(d[..., 1] - 0.35) < 0.15)
    return (0.2 + 0.3 * np.clip(d[..., 1:2], 0, 1) + 30.0 * win[..., None] * np.array([1.0, 0.95, 0.9])).astype(np.float32)


def test_ggx_prefiltered_sky_follows_roughplastic_under_a_window(T):
    """A window's reflection in a GGX coat: Mitsuba's roughplastic (black base, path tracer)
    against the shader's prefiltered glossy term read through a Phong-shaped stack and through
    a GGX-shaped one (glossy_kernel="ggx"). The GGX lobe's long tails carry the window's light
    far from its mirror image; the Phong stack misses it. Measured over the pixels seen within
    45 deg of their normal, where the stack's isotropic read is valid."""
    from bumpfit._render.env_lighting import EnvLightingOptions
    from bumpfit._scene.environment import LatLongEnvironment
    res = 32
    env = LatLongEnvironment(_window_sky(), T=T)
    scene, theirs, nv = _coat_against_roughplastic(T, env, 1.49, res, spp=1024)
    hits = trace(scene, T, 1)
    cam = scene.camera
    front = (np.array(hits.hit, bool) & (nv > 0.7)).reshape(res, res)

    def error(kernel):
        opts = EnvLightingOptions(glossy="prefiltered", glossy_kernel=kernel, extract_suns=False)
        ours = to_numpy(render(scene, supersample=4, env_options=opts, T=T)[0], cam)[..., 0].astype(np.float64)
        assert np.all(np.isfinite(ours))
        return np.abs(ours - theirs)[front].sum() / theirs[front].sum()
    ggx, phong = error("ggx"), error("phong")
    assert ggx < 0.12
    assert ggx < 0.6 * phong
