"""Environment light in the shader: spherical harmonics, suns, glossy models, the environment's
frame and scale, gradients against finite differences, extremes, and the environment carried
through scene files, target manifests and the command line."""

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import drjit as dr
import numpy as np
import pytest

from bumpfit._base.files import read_exr, write_exr
from bumpfit._render.env_lighting import (EnvLightingOptions, clamped_cosine_band, extract_suns, lighting_of,
                                          latlong_sample_np, lobe_albedo_table, phong_bands, sh_basis,
                                          sh_project_latlong, sh_reconstruct_latlong)
from bumpfit._render.shader import render, to_numpy, trace
from bumpfit._scene.environment import (LatLongEnvironment, latlong_directions,
                                        latlong_solid_angles)
from bumpfit._scene.geometry import Sphere
from bumpfit._scene.height import HeightField, orange_peel
from bumpfit._scene.scene import Camera, Material, Scene, rotating_light
from bumpfit.cli import main
from helpers import central_difference, fd_step, one_line_error


def sky(h=32, w=64):
    d = latlong_directions(h, w)
    return (0.3 + 0.5 * np.clip(d[..., 1:2], 0, 1) * np.array([0.4, 0.6, 1.0]) + 0.1 * d[..., 0:1] ** 2).astype(np.float32)


def spot(h=64, w=128, direction=(0.3, 0.8, 0.52), ratio=1e4):
    d = latlong_directions(h, w)
    s = np.asarray(direction, float) / np.linalg.norm(direction)
    base = sky(h, w)
    return (base + ratio * base.mean() * np.exp((d @ s - 1) / 2e-4)[..., None]).astype(np.float32), s


def brute_irradiance(radiance, normals):
    h, w = radiance.shape[:2]
    d = latlong_directions(h, w).reshape(-1, 3)
    om = latlong_solid_angles(h, w).reshape(-1)
    return np.clip(normals @ d.T, 0, None) @ (radiance.reshape(-1, 3) * om[:, None])


def test_the_prefiltered_skys_separable_sums_match_the_basis_summed_at_every_direction():
    # the prefiltered sky is projected and rebuilt in the basis about the map's y axis, as a sum
    # over the azimuth and one over the rows: the same as sh_basis (its axes relabelled) summed
    # at every node and every output texel, and, under a zonal filter (a factor per band), the
    # same map as through sh_basis's own z axis
    order, rng = 8, np.random.default_rng(3)
    radiance = rng.uniform(0.0, 1.0, (40, 80, 3)) ** 3
    n_theta = 2 * (2 * order + 2)
    mu, w = np.polynomial.legendre.leggauss(n_theta)
    phi = 2 * np.pi * (np.arange(2 * n_theta) + 0.5) / (2 * n_theta)
    st = np.sqrt(1 - mu * mu)
    d = np.stack(np.broadcast_arrays(st[:, None] * np.sin(phi), mu[:, None], -st[:, None] * np.cos(phi)), -1).reshape(-1, 3)
    f = latlong_sample_np(radiance, d) * np.repeat(w * np.pi / n_theta, 2 * n_theta)[:, None]
    y_axis = lambda v: np.stack(sh_basis(v[:, 0], v[:, 2], v[:, 1], order), 1)      # relabelled
    z_axis = lambda v: np.stack(sh_basis(v[:, 0], v[:, 1], v[:, 2], order), 1)      # sh_basis's own
    c = sh_project_latlong(radiance, order)
    assert np.allclose(c, y_axis(d).T @ f, rtol=0, atol=1e-12 * np.abs(c).max())
    out = latlong_directions(17, 32).reshape(-1, 3)
    assert np.allclose(sh_reconstruct_latlong(c, 17, 32, order).reshape(-1, 3), y_axis(out) @ c, rtol=0, atol=1e-12)
    bands = phong_bands(order, (8.0,))[np.concatenate([[l] * (2 * l + 1) for l in range(order + 1)]), 0]
    through_z = z_axis(out) @ ((z_axis(d).T @ f) * bands[:, None])
    assert np.allclose(sh_reconstruct_latlong(c * bands[:, None], 17, 32, order).reshape(-1, 3), through_z,
                       rtol=0, atol=1e-12 * np.abs(through_z).max())
    # and a filter that is not zonal would tell the two bases apart (the check can fail)
    tilt = np.linspace(0.5, 1.5, len(bands))
    assert not np.allclose(y_axis(out) @ (c * tilt[:, None]), z_axis(out) @ ((z_axis(d).T @ f) * tilt[:, None]), atol=1e-6)


def test_spherical_harmonics_are_orthonormal_and_the_cosine_bands_exact():
    # integrate products of the basis with the exact rule: the identity
    order = 6
    c = sh_project_latlong(np.ones((33, 64, 3)), order)
    assert c[0, 0] == pytest.approx(math.sqrt(4 * math.pi), rel=1e-9) and np.abs(c[1:]).max() < 1e-9
    rng = np.random.default_rng(0)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    B = np.stack(sh_basis(n[:, 0], n[:, 1], n[:, 2], 2), 1)
    # Y_00 = 1/(2 sqrt(pi)), Y_10 = sqrt(3/4pi) y (the y-up convention of the maps)
    assert np.allclose(B[:, 0], 0.5 / math.sqrt(math.pi)) and np.allclose(B[:, 2], math.sqrt(3 / (4 * math.pi)) * n[:, 2])
    assert clamped_cosine_band(0) == pytest.approx(math.pi) and clamped_cosine_band(3) == 0
    assert clamped_cosine_band(2) == pytest.approx(math.pi / 4) and clamped_cosine_band(4) == pytest.approx(-math.pi / 24)


def test_sun_is_taken_out_with_its_direction_and_power():
    img, s = spot()
    h, w = img.shape[:2]
    dirs, om = latlong_directions(h, w), latlong_solid_angles(h, w)
    suns, rest = extract_suns(img.astype(np.float64), dirs, om, 0.02, 6.0)
    assert len(suns) == 1
    direction, rgb = suns[0]
    assert np.degrees(np.arccos(np.clip(direction @ s, -1, 1))) < 0.6       # within half a texel
    excess = (img - sky(h, w)).astype(np.float64)
    expected = (excess * om[..., None] * (dirs @ direction)[..., None]).sum((0, 1))
    assert np.allclose(rgb, expected, rtol=0.02)
    assert rest.max() < 1e-3 * img.max()                                     # the spike is gone


def _sphere_scene(T, env, material, res=24, height=None, lights=()):
    return Scene(surface=Sphere(), height=height, material=material, lights=list(lights),
                 camera=Camera(origin=(0.0, 0.6, 4.0), width=res, height=res), environment=env)


def test_diffuse_environment_matches_brute_force_irradiance(T):
    img = sky(48, 96)
    env = LatLongEnvironment(img, T=T, scale=2.0)
    scene = _sphere_scene(T, env, Material(albedo=(1.0, 1.0, 1.0)))
    shaded = to_numpy(render(scene, env_options=EnvLightingOptions(sh_order=8), T=T)[0], scene.camera).reshape(-1, 3)
    hits = trace(scene, T)
    hit = np.array(hits.hit, bool)
    n = np.stack([np.array(c) for c in hits.sp.n], -1)[hit]
    expected = 2.0 * brute_irradiance(img.astype(np.float64), n) / math.pi
    assert np.abs(shaded[hit] - expected).max() / expected.mean() < 0.003


@pytest.mark.parametrize("model", ["prefiltered", "sampled", "quadrature"])
def test_glossy_models_are_exact_under_a_constant_sky(T, model):
    """For L = 1 the glossy radiance is ks times the lobe's directional albedo, which the table
    integrates; every model must reproduce it (the sampled one by construction, the others
    within their quadrature)."""
    env = LatLongEnvironment(np.ones((33, 64, 3), np.float32), T=T)
    m = Material(albedo=(0.0, 0.0, 0.0), ks=0.5, shininess=40.0)
    scene = _sphere_scene(T, env, m, res=16)
    opts = EnvLightingOptions(glossy=model, glossy_samples=64)
    img = to_numpy(render(scene, env_options=opts, T=T)[0], scene.camera).reshape(-1, 3)[:, 0]
    hits = trace(scene, T)
    hit = np.array(hits.hit, bool)
    nv = np.sum(np.stack([np.array(c) for c in hits.sp.n], -1) * -np.stack([np.array(c) for c in hits.d], -1), -1)
    log_e, mus, table = lobe_albedo_table()
    row = np.array([np.interp(math.log2(40.0), log_e, table[:, j]) for j in range(len(mus))])
    expected = 0.5 * np.interp(nv[hit], mus, row)
    inner = nv[hit] > 0.3
    tol = {"prefiltered": 0.01, "sampled": 0.01, "quadrature": 0.06}[model]
    assert np.abs(img[hit][inner] - expected[inner]).max() / expected[inner].max() < tol


@pytest.mark.parametrize("model", ["prefiltered", "sampled"])
def test_glossy_models_follow_the_lobe_under_a_sky_brighter_above(T, model):
    """Under a smooth sky with a gradient (L = 1 + 0.9 w_y) the fast glossy models agree with a
    1024-direction quadrature of the lobe itself, at every view up to n . v = 0.3. The lobe,
    weighted by n . w, leans from the mirror direction towards the normal: read at the mirror
    direction the prefiltered model erred 3.6% here (now 0.8%)."""
    d = latlong_directions(65, 128)
    env = LatLongEnvironment(np.repeat(1.0 + 0.9 * d[..., 1:2], 3, -1).astype(np.float32), T=T)
    scene = _sphere_scene(T, env, Material(albedo=(0.0, 0.0, 0.0), ks=0.5, shininess=20.0), res=32)
    shade = lambda **o: to_numpy(render(scene, env_options=EnvLightingOptions(extract_suns=False, **o), T=T)[0],
                                 scene.camera).reshape(-1, 3)[:, 0]
    fast, ref = shade(glossy=model), shade(glossy="quadrature", glossy_samples=1024)
    hits = trace(scene, T)
    nv = np.sum(np.stack([np.array(c) for c in hits.sp.n], -1) * -np.stack([np.array(c) for c in hits.d], -1), -1)
    inner = np.array(hits.hit, bool) & (nv > 0.3)
    assert np.abs(fast[inner] - ref[inner]).max() / ref[inner].max() < 0.02


def test_draws_summed_in_a_loop_match_the_unrolled_sum_and_its_derivatives(T):
    """The glossy terms sum their draws in one symbolic loop (the kernel holds one draw) and
    differentiate it draw by draw: its value, its reverse-mode gradient (to a per-lane input and
    to a scalar one) and its forward-mode derivative are those of the same terms unrolled."""
    from bumpfit._render.env_lighting import sum_over_draws
    x0, s0 = dr.linspace(T.Float, 0.1, 2.0, 257), 0.7

    def terms(j, x, s):
        w = dr.exp(-0.3 * j * x * s) * dr.sin(x + j)
        return T.Array3(w * x, w, w * w), w

    def summed(how, x, s):
        if how == "loop":
            return sum_over_draws(12, terms, (x, s), (T.Array3(0.0), T.Float(0.0)), T)
        return [sum(parts) for parts in zip(*(terms(T.Float(j), x, s) for j in range(12)))]

    def loss(sums):
        num, den = sums
        return dr.sum(num.x * num.y + num.z) + dr.sum(den * den)

    results = {}
    for how in ("loop", "unrolled"):
        x, s = T.Float(x0), T.Float(s0)
        dr.enable_grad(x, s)
        sums = summed(how, x, s)
        dr.backward(loss(sums))
        reverse = np.array(dr.grad(x)), float(dr.grad(s)[0])
        x, s = T.Float(x0), T.Float(s0)
        dr.enable_grad(x, s)
        dr.set_grad(x, dr.cos(x0))
        sums = summed(how, x, s)
        forward = np.array(dr.forward_to(sums[1]))
        results[how] = np.array(sums[1]), reverse, forward
    (value, (gx, gs), fwd), (value_u, (gx_u, gs_u), fwd_u) = results["loop"], results["unrolled"]
    assert np.abs(value_u).max() > 0.5 and np.abs(gx_u).max() > 0.5 and abs(gs_u) > 0.5 and np.abs(fwd_u).max() > 0.5
    np.testing.assert_allclose(value, value_u, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(gx, gx_u, rtol=1e-4, atol=1e-5 * np.abs(gx_u).max())
    assert gs == pytest.approx(gs_u, rel=1e-4)
    np.testing.assert_allclose(fwd, fwd_u, rtol=1e-4, atol=1e-5 * np.abs(fwd_u).max())


def test_environment_rotation_turns_the_lighting(T):
    """to_world turns the map: its sun comes from the rotated direction; what is not a rotation
    is refused."""
    img, _ = spot(64, 128, direction=(1.0, 0.3, 0.0), ratio=1e4)
    rot = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])     # +x -> -z
    env_r = LatLongEnvironment(img, T=T, to_world=rot)
    lit = lighting_of(env_r)
    assert len(lit.sun_directions) == 1
    d = lit.sun_directions[0]
    assert np.allclose(d / np.linalg.norm(d), rot @ (np.array([1.0, 0.3, 0.0]) / np.linalg.norm([1.0, 0.3, 0.0])), atol=0.02)
    with pytest.raises(Exception, match="not a rotation"):
        LatLongEnvironment(img, T=T, to_world=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(Exception, match="not a rotation"):
        LatLongEnvironment(img, T=T, to_world=2 * np.eye(3))


def _env_loss(T64, texels, values, albedo, ks, shininess, scale, env, glossy, ior=None):
    """A tiny env-lit loss whose every input may be a Dr.Jit variable (a GGX lobe with an ior)."""
    import drjit as dr
    env = env.with_frame(scale=scale)
    m = Material(albedo=albedo, ks=ks, shininess=shininess, kr=0.05, ior=ior, lobe="phong" if ior is None else "ggx")
    hf = HeightField.from_values(values, texels, 0.01, True, T=T64)
    scene = _sphere_scene(T64, env, m, res=12, height=hf, lights=[rotating_light(30, elevation_deg=20)])
    imgs = render(scene, scheme="bicubic", env_options=EnvLightingOptions(glossy=glossy, glossy_samples=4), T=T64)
    return sum(dr.sum(dr.square(c)) for c in imgs[0])


@pytest.mark.parametrize("glossy,lobe", [("sampled", "phong"), ("prefiltered", "phong"), ("sampled", "ggx"),
                                         ("prefiltered", "ggx")])
def test_environment_terms_gradients_match_central_differences(T64, glossy, lobe):
    """The GGX lobe adds its coat index, read through the albedo table linearly in the index."""
    import drjit as dr
    rng = np.random.default_rng(3)
    texels = (6, 12)
    D0 = rng.normal(size=texels[0] * texels[1]) * 0.5
    env_img, _ = spot(16, 32, ratio=50)
    env = LatLongEnvironment(env_img, T=T64)
    params = {"height": D0, "albedo": np.array([0.6, 0.4, 0.2]), "ks": np.array([0.3]), "shininess": np.array([30.0]),
              "scale": np.array([1.5])}
    if lobe == "ggx":
        params["ior"] = np.array([1.52])               # between the table's nodes (1.50, 1.55)

    def loss_at(p, grad_key=None):
        arrays = {}
        for k, v in p.items():
            # opaque: a size-1 array is otherwise a literal, folded into the kernels, and every
            # finite-difference step compiled them anew (~1 s each on an AVX2 machine: 290 s)
            a = T64.Float(np.asarray(v, np.float64))
            dr.make_opaque(a)
            if k == grad_key:
                dr.enable_grad(a)
            arrays[k] = a
        # the material spread to the frame's 12 x 12 lanes, as the fit spreads it: a size-1 value
        # read by wide expressions makes the backward pass one reduction kernel per use (the
        # index's backward alone compiled 169 kernels)
        lanes = dr.zeros(T64.UInt, 12 * 12)
        spread = lambda k, c=0: dr.gather(T64.Float, arrays[k], lanes + c)
        albedo = T64.Array3(*(spread("albedo", c) for c in range(3)))
        L = _env_loss(T64, texels, arrays["height"], albedo, spread("ks"), spread("shininess"),
                      dr.gather(T64.Float, arrays["scale"], 0), env, glossy, spread("ior") if "ior" in arrays else None)
        if grad_key is None:
            return float(L[0])
        dr.backward(L)
        return float(L[0]), np.array(dr.grad(arrays[grad_key]))

    for key, value in params.items():
        _, g = loss_at(params, key)
        assert np.all(np.isfinite(g))
        for idx in ([0, 17, 40] if key == "height" else range(len(value))):
            direction = np.zeros_like(value)
            direction[idx] = 1.0
            eps = fd_step(max(abs(value[idx]), 1.0)) if key != "ior" else 1e-4     # within one table cell
            fd = central_difference(lambda x: loss_at(dict(params, **{key: x})), value, direction, eps)
            assert g[idx] == pytest.approx(fd, rel=1e-5, abs=1e-9 * max(1.0, abs(fd))), (key, idx, g[idx], fd)


@pytest.mark.parametrize("case", ["grazing", "pole", "bright sun"])
def test_no_nan_at_the_extremes(T, case):
    import drjit as dr
    img = sky(32, 64)
    if case == "bright sun":
        img, _ = spot(32, 64, ratio=1e5)
    env = LatLongEnvironment(img, T=T)
    cam = {"grazing": Camera(origin=(0.0, 0.0, 1.02), fov=150.0, width=24, height=24),
           "pole": Camera(origin=(0.0, 4.0, 0.0), up=(0.0, 0.0, 1.0), width=24, height=24),
           "bright sun": Camera(width=24, height=24)}[case]
    m = Material(albedo=(0.7, 0.5, 0.3), ks=0.4, shininess=200.0, kr=0.1)
    D = T.Float(orange_peel(16, 32, seed=1).ravel().astype(np.float32))
    dr.enable_grad(D)
    scene = Scene(surface=Sphere(), height=HeightField.from_values(D, (16, 32), 0.02, True, T=T), material=m,
                  lights=[rotating_light(10, elevation_deg=5)], camera=cam, environment=env)
    for glossy in ("sampled", "prefiltered", "quadrature"):
        imgs = render(scene, supersample=2, env_options=EnvLightingOptions(glossy=glossy), T=T)
        loss = sum(dr.sum(c) for c in imgs[0])
        dr.backward(loss)
        assert np.all(np.isfinite(to_numpy(imgs[0], cam))), glossy
        assert np.all(np.isfinite(np.array(dr.grad(D)))), glossy


def test_scene_file_envmap_reads_the_same_in_mitsuba(tmp_path, T):
    """scale and a <rotate> to_world mean the same to Mitsuba's loader and to bumpfit's."""
    import mitsuba as mi
    from bumpfit._render.mitsuba_plugin import register
    from bumpfit._scene.scene_xml import load_scene
    register()
    img, _ = spot(16, 32, ratio=20)
    write_exr(tmp_path / "env.exr", img)
    xml = Path("scenes/orange.xml").read_text().replace(
        "</scene>", '<emitter type="envmap"><string name="filename" value="env.exr"/><float name="scale" value="1.7"/>'
                    '<transform name="to_world"><rotate y="1" angle="35"/><rotate x="1" angle="-20"/></transform>'
                    '</emitter></scene>')
    (tmp_path / "s.xml").write_text(xml)
    ours = load_scene(tmp_path / "s.xml")[0].environment
    ours = LatLongEnvironment(ours.array, T=T, to_world=ours.rotation, scale=ours.scale)
    theirs = [e for e in mi.load_file(str(tmp_path / "s.xml")).emitters() if e.is_environment()][0]
    rng = np.random.default_rng(0)
    d = rng.normal(size=(64, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    import drjit as dr
    si = dr.zeros(mi.SurfaceInteraction3f, len(d))
    si.wi = mi.Vector3f(*(-d.T.astype(np.float32)))
    ref = np.array(theirs.eval(si)).T
    mine = np.stack([np.array(c) for c in ours.eval(T.Array3(*(T.Float(d[:, i].astype(np.float32)) for i in range(3))))], -1)
    assert np.allclose(mine, ref, rtol=1e-4, atol=1e-5 * ref.max())


@pytest.fixture(scope="module")
def env_targets(tmp_path_factory):
    base = tmp_path_factory.mktemp("envt")
    write_exr(base / "sky.exr", sky(16, 32))
    out = base / "targets"
    assert main(["render", "scenes/orange.xml", "--lights", "2", "--out", str(out), "--res", "16", "16", "--spp", "1",
                 "--envmap", str(base / "sky.exr"), "--env-scale", "1.5"]) == 0
    return out


def test_manifest_carries_the_environment(env_targets):
    from bumpfit._fit.targets import load_targets
    m = json.loads((env_targets / "manifest.json").read_text())
    assert m["version"] == 2 and m["scene"]["environment"]["file"] == "environment.exr"
    assert m["scene"]["environment"]["scale"] == 1.5
    t = load_targets(env_targets)
    assert t.scene.environment is not None and t.scene.environment.scale == 1.5
    assert np.allclose(t.scene.environment.array, sky(16, 32))


def test_version_one_manifest_still_loads(env_targets, tmp_path):
    from bumpfit._fit.targets import load_targets
    folder = tmp_path / "v1"
    shutil.copytree(env_targets, folder)
    m = json.loads((folder / "manifest.json").read_text())
    m["version"] = 1
    del m["scene"]["environment"]
    (folder / "manifest.json").write_text(json.dumps(m))
    assert load_targets(folder).scene.environment is None


def test_a_coat_index_fitted_without_a_falloff_records_its_frozen_loss(env_targets, tmp_path):
    """`--fit-ior` alone under an environment: the coat's diffuse bands were copied to the device
    inside the frozen loss, which Dr.Jit cannot record; it aborted the process (SIGABRT, no
    message). Run in a process of its own, so that an abort fails this test alone."""
    out = tmp_path / "fit"
    cli = str(Path(sys.executable).with_name("bumpfit"))
    done = subprocess.run([cli, "fit", "--targets", str(env_targets), "--out", str(out), "--iterations", "8",
                           "--fit-ior", "--no-progress"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-400:]
    assert np.isfinite(json.loads((out / "metrics.json").read_text())["fitted_ior"])


def _edit(key_path, value=None, delete=False):
    def f(folder):
        m = json.loads((folder / "manifest.json").read_text())
        node = m
        for k in key_path[:-1]:
            node = node[k]
        if delete:
            del node[key_path[-1]]
        else:
            node[key_path[-1]] = value
        (folder / "manifest.json").write_text(json.dumps(m))
    return f


def _env_image(array):
    return lambda folder: write_exr(folder / "environment.exr", array)


MANIFEST_CASES = {
    "unknown version": (_edit(["version"], 99), "version 99"),
    "unknown top-level key": (_edit(["cameras"], []), "unknown key(s) 'cameras'"),
    "unknown scene key": (_edit(["scene", "lights"], []), "unknown key(s) 'lights'"),
    "unknown camera key": (_edit(["scene", "camera", "focus"], 2.0), "unknown key(s) 'focus'"),
    "unknown light key": (_edit(["images", 0, "light", "colour"], 1), "unknown key(s) 'colour'"),
    "unknown image key": (_edit(["images", 1, "exposure"], 2.0), "unknown key(s) 'exposure'"),
    "unknown environment key": (_edit(["scene", "environment", "blur"], 1), "unknown key(s) 'blur'"),
    "environment file missing": (lambda f: (f / "environment.exr").unlink(), "no such image"),
    "environment file corrupt": (lambda f: (f / "environment.exr").write_bytes(b"v/1\x01" + b"x" * 64), "cannot read EXR"),
    "environment not RGB": (_env_image(np.ones((8, 16), np.float32)), "must be an RGB image"),
    "environment 1 x 1": (_env_image(np.ones((1, 1, 3), np.float32)), "at least 2 x 2"),
    "environment with NaN": (_env_image(np.full((8, 16, 3), np.nan, np.float32)), "NaN or Inf"),
    "environment with Inf": (_env_image(np.full((8, 16, 3), np.inf, np.float32)), "NaN or Inf"),
    "environment negative": (_env_image(-np.ones((8, 16, 3), np.float32)), "negative"),
    "environment to_world a mirror": (_edit(["scene", "environment", "to_world"], np.diag([1, 1, -1, 1]).tolist()), "not a rotation"),
    "environment scale zero": (_edit(["scene", "environment", "scale"], 0), "finite and positive"),
}


@pytest.mark.parametrize("case", sorted(MANIFEST_CASES))
def test_bad_environment_targets(case, env_targets, tmp_path, capsys):
    from test_bad_input import snapshot
    folder = tmp_path / "targets"
    shutil.copytree(env_targets, folder)
    breaker, message = MANIFEST_CASES[case]
    breaker(folder)
    before = snapshot(folder)
    out = tmp_path / "out"
    assert main(["fit", "--targets", str(folder), "--out", str(out), "--iterations", "2", "--no-progress"]) == 2
    assert message in one_line_error(capsys)
    assert snapshot(folder) == before


@pytest.mark.parametrize("args,message", [
    (["--envmap", "nope.exr"], "no such image"),
    (["--envmap", "scenes/orange.xml"], "must be a lat-long .exr or .hdr"),
    (["--envmap", "scenes/default_env.exr", "--env-scale", "0"], "--env-scale must be a positive, finite"),
    (["--envmap", "scenes/default_env.exr", "--env-scale", "-2"], "--env-scale must be a positive, finite"),
    (["--envmap", "scenes/default_env.exr", "--env-scale", "nan"], "--env-scale must be a positive, finite"),
    (["--env-scale", "2"], "needs an environment"),
])
def test_bad_environment_on_the_command_line(args, message, tmp_path, capsys):
    out = tmp_path / "t"
    code = main(["render", "scenes/orange.xml", "--lights", "2", "--out", str(out), "--res", "8", "8", "--spp", "1",
                 *args])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())


def test_fit_renders_with_the_environment(env_targets, tmp_path):
    """A fit on targets with an environment uses it: its renders match the targets at the
    true height far better than the same scene without the environment would."""
    from bumpfit._fit.targets import load_targets
    t = load_targets(env_targets)
    out = tmp_path / "fit"
    assert main(["fit", "--targets", str(env_targets), "--out", str(out), "--iterations", "20", "--no-progress"]) == 0
    fit0 = read_exr(out / "fit_000.exr")
    assert np.abs(fit0 - t.images[0]).mean() < 0.2 * np.abs(t.images[0]).mean()
    metrics = json.loads((out / "metrics.json").read_text())
    assert np.isfinite(metrics["final_loss"])


def test_fit_reads_the_sky_through_a_ggx_stack(env_targets, tmp_path):
    out = tmp_path / "fit"
    assert main(["fit", "--targets", str(env_targets), "--out", str(out), "--iterations", "3", "--no-progress",
                 "--env-glossy", "prefiltered", "--env-glossy-kernel", "ggx"]) == 0
    assert np.isfinite(json.loads((out / "metrics.json").read_text())["final_loss"])


def test_fit_defaults_follow_what_the_targets_state(env_targets, tmp_path):
    """`bumpfit fit` under an environment: the residual a view's images share (the room's) left
    out where the stated material has a mirror term (its image of a sharp probe traps the
    height), else weighed 0.03, with Huber's loss; the pixels weighed by their noise from a
    quarter into Adam's iterations (material stated) or midway between the material's warm-up
    and the polish (unknown: its shared weight and loss stay 0.1 and L2). No environment: the
    plain defaults. Given options win."""
    from bumpfit._cli_fit import ENV_SHARED_WEIGHT, EXTEND_AT_SNR, HEIGHT_PRIOR, config_from_args
    from bumpfit._fit.config import FitConfig
    from bumpfit.cli import build_parser
    out = tmp_path / "fit"
    assert main(["fit", "--targets", str(env_targets), "--out", str(out), "--iterations", "8", "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["shared_weight"] == ENV_SHARED_WEIGHT and m["loss"] == "huber"          # kr 0, material stated
    assert m["noise_weights"]["at_iteration"] == 2 and m["noise_weights"]["from"] == "residuals"
    assert "height_prior" in m["noise_weights"]      # the height prior on (None here: no texel is observed)
    args = build_parser().parse_args(["fit", "--targets", "t", "--out", "o", "--iterations", "40"])
    cfg = lambda **kw: config_from_args(args, (8, 16), "tangent", "bicubic", **kw)
    assert cfg(material_known=True, environment=True, mirror=True).shared_weight == 0.0
    known = cfg(material_known=True, environment=True, mirror=False)
    assert (known.shared_weight, known.loss, known.reweigh_at) == (ENV_SHARED_WEIGHT, "huber", 10)
    unknown = cfg(material_known=False, environment=True, mirror=True)
    # 40 iterations: 24 of L-BFGS polish, Adam's 16 with a warm-up of 8: midway 12
    assert (unknown.shared_weight, unknown.loss, unknown.reweigh_at) == (FitConfig.shared_weight, FitConfig.loss, 12)
    assert unknown.polish_iterations == 24
    # a schedule of two stages: the polish is 60% of the last (it had been 60% of all 40, which
    # left the last stage's Adam a single step and the reweighing at 0)
    args.schedule = "4x8,8x16"
    staged = cfg(material_known=False, environment=True, mirror=True)
    assert staged.stage_iterations() == [20, 20] and staged.polish_iterations == 12 and staged.reweigh_at == 4
    args.schedule = None
    # the budget doubled from the reweighing on where the moving light reads >= 20: the unknown
    # material's fits alone (where it was measured)
    assert (unknown.extend_at_snr, known.extend_at_snr) == (EXTEND_AT_SNR, 0.0)
    # the height prior wherever the noise weights are (under an environment, either material)
    assert (unknown.height_prior, known.height_prior) == (HEIGHT_PRIOR, HEIGHT_PRIOR)
    plain = cfg(material_known=True, environment=False, mirror=True)
    assert (plain.shared_weight, plain.loss, plain.reweigh_at, plain.extend_at_snr, plain.height_prior) == \
        (FitConfig.shared_weight, FitConfig.loss, 0, 0.0, 0.0)
    args.extend_at_snr = 50.0
    assert cfg(material_known=False, environment=True, mirror=False).extend_at_snr == 50.0
    args.shared_weight, args.loss, args.reweigh_at, args.extend_at_snr = 0.5, "l1", 0, None
    given = cfg(material_known=True, environment=True, mirror=True)
    assert (given.shared_weight, given.loss, given.reweigh_at, given.height_prior) == (0.5, "l1", 0, 0.0)
    args.reweigh_at, args.height_prior = None, 0.0
    assert cfg(material_known=False, environment=True, mirror=False).height_prior == 0.0
    # the specular lobe: chosen by the fit where the material is unknown, phong beside a stated one
    assert (unknown.lobe, known.lobe) == ("auto", FitConfig.lobe)
    args.lobe = "ggx"
    assert cfg(material_known=False, environment=True, mirror=False).lobe == "ggx"


def test_fit_summary_says_what_the_height_prior_weighed(capsys):
    """The summary names the height prior's two weights where the fit set it, and nothing
    where it did not (no prior, or none set: targets without noise)."""
    from bumpfit._cli_fit import _summary
    prior = {"height_weight": 2.54e-05, "slope_weight": 1.2e-04, "noise_level": 6.5e-05,
             "height_spread": 0.0271, "slope_spread": 0.00577}
    for weights, said in ((prior, True), (None, False)):
        _summary({"height_rel_rmse": 0.5, "noise_weights": {"at_iteration": 180, "height_prior": weights}}, "o", [])
        lines = [line for line in capsys.readouterr().out.splitlines() if "height prior" in line]
        assert bool(lines) == said
        if said:
            assert "2.54e-05 on the height" in lines[0] and "0.00012 on its slopes" in lines[0]
