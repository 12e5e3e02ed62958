"""bumpfit: a differentiable renderer for fitting bump maps.

Call :func:`init` once (it picks a safe libLLVM and sets the Mitsuba variant) before rendering.
"""

from ._backend import array_namespace, init
from ._cubemap import NormalizationCubeMap
from ._environment import CubeMapEnvironment, LatLongEnvironment, default_environment, reflect
from ._errors import BumpfitError
from ._fit import FitConfig, FitResult, fit
from ._geometry import Quad, Sphere
from ._height import SCHEMES, HeightField, SineBump, WaveBump, orange_peel, procedural_height
from ._io import read_exr, read_image, write_exr, write_png
from ._mitsuba import render_mitsuba, scene_dict
from ._normals import MODELS, perturbed_normal, unnormalized_normal
from ._scene import Camera, DirectionalLight, Material, PointLight, Scene, rotating_light
from ._shader import render, to_numpy
from ._targets import load_targets, write_targets
from ._xml import load_scene

__all__ = [
    "BumpfitError", "Camera", "CubeMapEnvironment", "DirectionalLight", "FitConfig", "FitResult",
    "HeightField", "LatLongEnvironment", "MODELS", "Material", "NormalizationCubeMap", "PointLight",
    "Quad", "SCHEMES", "Scene", "SineBump", "Sphere", "WaveBump", "array_namespace",
    "default_environment", "fit", "init", "load_scene", "load_targets", "orange_peel",
    "perturbed_normal", "procedural_height", "read_exr", "read_image", "reflect", "render",
    "render_mitsuba", "rotating_light", "scene_dict", "to_numpy", "unnormalized_normal", "write_exr", "write_png",
    "write_targets",
]
