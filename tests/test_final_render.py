"""A fit's final renders read the fitted material as opaque Dr.Jit values: their kernels are
compiled once, not once per fitted value (as literals, the renders of a 72-s fit took 30 s of it
on an AVX2 machine, every fit anew)."""

from dataclasses import replace

import drjit as dr
import numpy as np
import pytest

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


def test_the_views_of_a_turntable_share_their_backward_kernels(T):
    # the same shading in several views (the same lanes, each its room's rotation) must be the
    # same kernel: the demo's 12 views built 12 backward kernels of ~10,500 operations (~2.1 s
    # each with an empty cache) where 1 does, because dr.lerp's backward leaves two edges between
    # the same pair of variables in no fixed order (bumpfit._base.backend.lerp), and because an
    # unturned room left its rotation out (_Rotated._init_frame's opaque_identity)
    from bumpfit._fit.config import FitConfig
    from bumpfit._fit.objective import gradient_function
    from bumpfit._fit.shader_problem import ShaderProblem
    from bumpfit._render.env_lighting import EnvLightingOptions
    from bumpfit._scene.turntable import turntable
    scene = replace(_scene(T, (0.7, 0.5, 0.3)), height=None, camera=Camera(width=24, height=24))
    shots = turntable(scene, 3, 2, [10.0])
    cfg = FitConfig(supersample=2, schedule=((8, 16),), env=EnvLightingOptions(glossy="prefiltered", sh_order=4))
    problem = ShaderProblem(scene, [s.light for s in shots], [np.zeros((24, 24, 3), np.float32)] * len(shots), 0.05,
                            cfg, T, cameras=[s.camera for s in shots], env_rotations=[s.env_rotation for s in shots])
    lanes = {dr.width(v.samples.hits.hit) for v in problem.views}
    assert len(problem.views) == 3 and len(lanes) == 1          # the same lanes: only the code can differ
    grads = gradient_function(lambda v, p: p.loss(v["x"], (8, 16)), freeze=False)
    x = T.Float(np.random.default_rng(0).normal(0.0, 0.3, 8 * 16).astype(np.float32))
    dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        loss, g = grads({"x": x}, problem)
        dr.eval(loss, g["x"])
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    hashes = [k["hash"] for k in dr.kernel_history()
              if k.get("type") == dr.KernelType.JIT and k["size"] in lanes and k["operation_count"] > 500]
    # a forward and a backward kernel per view, and every view replays the first's: with
    # dr.lerp the turned views' backward passes differed (6,806 against 6,810 operations here),
    # and view 0, whose room is not turned, skipped the rotation before it read it as opaque
    assert len(hashes) == 2 * len(problem.views) and len(set(hashes)) == 2
    assert np.all(np.isfinite(np.array(g["x"])))


def test_two_problems_made_from_one_turntable_scene_each_freeze(T):
    # the fit's material warm-up reads a subset of the pixels, a second problem made from the
    # same scene: an unturned view's room shares the map's lighting terms framed for its frame,
    # which must read rotation inputs that either problem's frozen loss traverses (with_frame:
    # the second problem's recording raised "created before recording ... not an input")
    from bumpfit._fit.config import FitConfig
    from bumpfit._fit.objective import gradient_function
    from bumpfit._fit.shader_problem import ShaderProblem
    from bumpfit._render.env_lighting import EnvLightingOptions
    from bumpfit._scene.turntable import turntable
    scene = replace(_scene(T, (0.7, 0.5, 0.3)), height=None, camera=Camera(width=24, height=24))
    shots = turntable(scene, 3, 1, [10.0])
    cfg = FitConfig(schedule=((8, 16),), env=EnvLightingOptions(glossy="prefiltered", sh_order=4))
    make = lambda stride: ShaderProblem(scene, [s.light for s in shots], [np.full((24, 24, 3), 0.2, np.float32)] * 3,
                                        0.05, cfg, T, cameras=[s.camera for s in shots],
                                        env_rotations=[s.env_rotation for s in shots], pixel_stride=stride)
    problems = [make(1), make(2)]
    objective = lambda v, p: p.loss(v["x"], (8, 16))
    frozen, plain = gradient_function(objective, freeze=True), gradient_function(objective, freeze=False)
    x = np.random.default_rng(1).normal(0.0, 0.3, 8 * 16).astype(np.float32)
    for problem in reversed(problems):          # the subset's first, as the fit runs them
        (lf, gf), (lp, gp) = (fn({"x": T.Float(x)}, problem) for fn in (frozen, plain))
        assert float(lf[0]) == pytest.approx(float(lp[0]), rel=1e-5)
        assert np.allclose(np.array(gf["x"]), np.array(gp["x"]), rtol=1e-4, atol=1e-6 * np.abs(np.array(gp["x"])).max())
