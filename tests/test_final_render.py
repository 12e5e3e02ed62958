"""A fit's final renders read the fitted material as opaque Dr.Jit values: their kernels are
compiled once, not once per fitted value (as literals, the renders of a 72-s fit took 30 s of it
on an AVX2 machine, every fit anew)."""

from dataclasses import replace

import drjit as dr
import numpy as np

from bumpfit._fit.shader_problem import _opaque_material
from bumpfit._render.brdf import FALLOFF_KNOTS
from bumpfit._render.shader import render, to_numpy
from bumpfit._scene.environment import LatLongEnvironment, default_environment
from bumpfit._scene.geometry import Sphere
from bumpfit._scene.height import HeightField, orange_peel
from bumpfit._scene.scene import Camera, Material, Scene, rotating_light


def _scene(T, albedo):
    falloff = list(np.linspace(0.4, 1.0, FALLOFF_KNOTS))
    return Scene(surface=Sphere(), height=HeightField(orange_peel(8, 16, seed=2, pit_radius=0.3), scale=0.05, T=T),
                 material=Material(albedo=albedo, ks=0.3, shininess=30.0, lobe="ggx", ior=1.5, falloff=falloff),
                 lights=[rotating_light(30, elevation_deg=25)], camera=Camera(width=12, height=12),
                 environment=LatLongEnvironment(default_environment(16, 32), T=T))


def _rendered(scene, T):
    """The image, and the hashes of the kernels it launched (the same code, the same hash: a
    kernel built once in this process, or read from the disk cache, is replayed)."""
    dr.kernel_history()                 # (clears it)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        image = to_numpy(render(scene, T=T)[0], scene.camera)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    hashes = {k["hash"] for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT}
    assert hashes
    return image, hashes


def test_a_material_made_opaque_renders_the_same_and_compiles_once(T):
    scene = _scene(T, (0.7, 0.5, 0.3))
    opaque = _opaque_material(replace(scene.material, kr=0.0), T)
    assert isinstance(opaque.ks, dr.ArrayBase) and isinstance(opaque.albedo, dr.ArrayBase)
    assert all(isinstance(k, dr.ArrayBase) for k in opaque.falloff)
    assert opaque.kr == 0.0 and not isinstance(opaque.kr, dr.ArrayBase)      # a zero term stays left out
    literal_image, literal_kernels = _rendered(scene, T)
    image, kernels = _rendered(replace(scene, material=_opaque_material(scene.material, T)), T)
    np.testing.assert_allclose(image, literal_image, rtol=1e-5, atol=1e-7)
    # another fitted albedo: the opaque material's kernels are the ones it already ran ...
    other = _scene(T, (0.61, 0.43, 0.27))
    _, other_kernels = _rendered(replace(other, material=_opaque_material(other.material, T)), T)
    assert other_kernels <= kernels
    # ... where the literal one's are other code (what the test would miss if it could not fail)
    _, other_literal_kernels = _rendered(other, T)
    assert not other_literal_kernels <= literal_kernels
