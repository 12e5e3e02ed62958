"""The two renderers against each other and against invariants of the model."""

from dataclasses import replace

import numpy as np
import pytest

from bumpfit._scene.environment import LatLongEnvironment, default_environment
from bumpfit._scene.geometry import Quad, Sphere
from bumpfit._scene.height import HeightField, orange_peel
from bumpfit._render.mitsuba_plugin import render_mitsuba, scene_dict
from bumpfit._scene.scene import Camera, Material, Scene, rotating_light
from bumpfit._render.shader import render, to_numpy


def _scene(surface, amplitude=0.01, res=48, ks=0.3):
    sphere = isinstance(surface, Sphere)
    D = orange_peel(32, 64, seed=5, sphere=sphere)
    return Scene(surface=surface, height=HeightField(D, scale=amplitude, wrap_u=sphere),
                 material=Material(albedo=(0.9, 0.45, 0.1), ks=ks, shininess=40),
                 lights=[rotating_light(60, elevation_deg=30)], camera=Camera(width=res, height=res))


def _shader_image(scene, **kw):
    return to_numpy(render(scene, **kw)[0], scene.camera)


@pytest.mark.parametrize("surface", [Sphere(), Quad()], ids=["sphere", "quad"])
@pytest.mark.parametrize("model", ["tangent", "exact"])
def test_shader_matches_mitsuba_under_direct_lighting(surface, model):
    scene = _scene(surface)
    a = _shader_image(scene, normal_model=model, supersample=8)
    b = render_mitsuba(scene, normal_model=model, spp=256)[0]
    # Mitsuba at 256 spp: pixel-filter noise at the silhouette and highlight ~0.5% (seen 0.35-0.47%);
    # the issue's bar is 1% of the mean pixel value
    assert np.abs(a - b).mean() <= 0.01 * b.mean()


def test_mirror_sphere_matches_mitsubas_smooth_conductor():
    import mitsuba as mi
    env = LatLongEnvironment(default_environment(64, 128))
    scene = Scene(surface=Sphere(), height=None, material=Material(albedo=(0, 0, 0), kr=1.0),
                  camera=Camera(width=48, height=48), environment=env)
    a = _shader_image(scene, supersample=8)
    d = scene_dict(scene)
    d["surface"]["bsdf"] = {"type": "conductor", "material": "none"}   # a perfect mirror
    b = np.array(mi.render(mi.load_dict(d), spp=256), dtype=np.float32)[..., :3]
    # seen 0.2%: the difference is pixel-filter noise at the silhouette
    assert np.abs(a - b).mean() <= 0.01 * b.mean()


def test_cube_map_and_lat_long_lookups_agree(T, rng):
    env = LatLongEnvironment(default_environment(64, 128))
    cube = env.to_cubemap(96)
    v = rng.normal(size=(4000, 3))
    w = T.Array3(*(T.Float(v[:, c]) for c in range(3)))
    a = np.stack([np.array(c) for c in env.eval(w)], -1)
    b = np.stack([np.array(c) for c in cube.eval(w)], -1)
    # two bilinear resamplings of a smooth map (the sun is a narrow peak: exclude it via median)
    assert np.median(np.abs(a - b)) < 0.01 * np.median(a)
    assert np.abs(a - b).mean() < 0.03 * a.mean()
    back = cube.to_latlong(64, 128).array
    assert np.median(np.abs(back - env.array)) < 0.02 * np.median(env.array)


def test_cube_map_strip_round_trip(rng):
    faces = rng.uniform(size=(6, 4, 4, 3)).astype(np.float32)
    from bumpfit._scene.environment import CubeMapEnvironment
    cube = CubeMapEnvironment(faces)
    assert np.array_equal(CubeMapEnvironment.from_strip(cube.to_strip()).faces, faces)


@pytest.mark.parametrize("model", ["exact", "tangent", "lecture"])
@pytest.mark.parametrize("scheme", ["backward", "central", "bilinear", "bicubic"])
def test_zero_height_renders_like_no_bump(model, scheme):
    scene = _scene(Sphere(), res=24)
    flat = replace(scene, height=HeightField(np.zeros((8, 16)), scale=0.3))
    none = replace(scene, height=None)
    a = _shader_image(flat, normal_model=model, scheme=scheme)
    b = _shader_image(none, normal_model=model, scheme=scheme)
    assert np.array_equal(a, b)        # d = d_u = d_v = 0 exactly: bit-identical


@pytest.mark.parametrize("scheme", ["backward", "central", "bilinear", "bicubic"])
def test_constant_offset_leaves_tangent_render_unchanged(scheme):
    scene = _scene(Sphere(), res=32)
    D = scene.height.numpy()
    shifted = replace(scene, height=HeightField(D + 3.0, scale=scene.height.scale))
    a = _shader_image(scene, scheme=scheme)
    b = _shader_image(shifted, scheme=scheme)
    # the tangent model reads only d_u, d_v; float32 differences of offset texels round at
    # ~3 x 6e-8, scaled by the resolution and the slope's influence on shading
    assert np.abs(a - b).max() < 1e-4 * a.max()
    # while the exact model does see the offset (d n_u), as it should
    c = _shader_image(scene, normal_model="exact", scheme=scheme)
    d = _shader_image(shifted, normal_model="exact", scheme=scheme)
    assert np.abs(c - d).max() > 1e-3 * c.max()


def test_images_are_finite_and_black_where_unlit():
    scene = _scene(Sphere(), res=32)
    behind = replace(scene, lights=[rotating_light(180, elevation_deg=0)])   # light behind the sphere
    img = _shader_image(behind, normal_model="exact")
    assert np.all(np.isfinite(img))
    # the camera sees the unlit hemisphere except a thin crescent at the limb
    assert img.mean() < 0.02 * _shader_image(scene).mean()


@pytest.mark.parametrize("orthographic", [False, True])
def test_trace_of_chosen_lanes_is_the_full_trace_at_those_lanes(T, orthographic):
    """trace(lanes=...) (what a fit traces once its pixels are chosen, instead of keeping the
    full frame's geometry) gives each chosen sample's ray, surface point and indices exactly."""
    import drjit as dr
    from bumpfit._render.shader import trace
    cam = Camera(origin=(0.3, 0.8, 3.5), width=20, height=16, orthographic=orthographic, ortho_half_width=1.2)
    scene = Scene(surface=Sphere(), height=None, material=Material(), camera=cam)
    full = trace(scene, T, 2)
    lanes = np.flatnonzero(np.array(full.hit, dtype=bool))[::3].astype(np.uint32)
    assert lanes.size > 20
    some = trace(scene, T, 2, lanes=T.UInt(lanes))
    idx = T.UInt(lanes)
    for name in ("p", "p_u", "p_v", "n", "n_u", "n_v", "uv"):
        a, b = getattr(full.sp, name), getattr(some.sp, name)
        assert np.array_equal(np.array(dr.gather(type(a), a, idx)), np.array(b)), name
    assert np.array_equal(np.array(dr.gather(type(full.d), full.d, idx)), np.array(some.d))
    assert np.array_equal(np.array(some.pixel_id), lanes // 4) and np.array_equal(np.array(some.sub_sample), lanes % 4)
    assert np.all(np.array(some.hit))
