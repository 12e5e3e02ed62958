"""bumpfit: a differentiable renderer for fitting bump maps.

Call :func:`init` once (it picks a safe libLLVM and sets the Mitsuba variant) before rendering.
"""

from ._base.backend import array_namespace, init
from ._base.errors import BumpfitError
from ._base.files import read_exr, read_image, write_exr, write_png
from ._scene.cubemap import NormalizationCubeMap
from ._scene.environment import CubeMapEnvironment, LatLongEnvironment, default_environment, reflect
from ._scene.geometry import Quad, Sphere
from ._scene.height import SCHEMES, HeightField, SineBump, WaveBump, orange_peel, procedural_height
from ._scene.normals import MODELS, perturbed_normal, unnormalized_normal
from ._scene.scene import Camera, DirectionalLight, Material, PointLight, Scene, rotating_light
from ._scene.scene_xml import load_scene
from ._render.mitsuba_plugin import render_mitsuba, scene_dict
from ._render.shader import render, to_numpy
from ._fit.config import FitConfig
from ._fit.driver import FitResult, fit
from ._fit.targets import load_targets, write_targets

__all__ = [
    "BumpfitError", "Camera", "CubeMapEnvironment", "DirectionalLight", "FitConfig", "FitResult",
    "HeightField", "LatLongEnvironment", "MODELS", "Material", "NormalizationCubeMap", "PointLight",
    "Quad", "SCHEMES", "Scene", "SineBump", "Sphere", "WaveBump", "array_namespace",
    "default_environment", "fit", "init", "load_scene", "load_targets", "orange_peel",
    "perturbed_normal", "procedural_height", "read_exr", "read_image", "reflect", "render",
    "render_mitsuba", "rotating_light", "scene_dict", "to_numpy", "unnormalized_normal", "write_exr", "write_png",
    "write_targets",
]
