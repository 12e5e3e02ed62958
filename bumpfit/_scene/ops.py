"""Small scene operations the CLI and experiments share."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .._base.errors import BumpfitError
from .scene import DirectionalLight, PointLight


def rotate_about_y(v, angle_deg: float):
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    x, y, z = (float(t) for t in v)
    return (c * x + s * z, y, -s * x + c * z)


def rotate_lights(scene, angle_deg: float):
    """The scene with every light rotated by ``angle_deg`` about the y axis (the stem axis)."""
    if not scene.lights:
        raise BumpfitError("the scene has no light to rotate (light angle needs a point or directional light)")
    lights = []
    for light in scene.lights:
        if isinstance(light, PointLight):
            lights.append(replace(light, position=rotate_about_y(light.position, angle_deg)))
        elif isinstance(light, DirectionalLight):
            lights.append(replace(light, direction=rotate_about_y(light.direction, angle_deg)))
    return replace(scene, lights=lights)


def with_resolution(scene, width: int, height: int):
    return replace(scene, camera=replace(scene.camera, width=int(width), height=int(height)))


def check_finite(image: np.ndarray, what: str = "image") -> np.ndarray:
    """Guard: no NaN or Inf may leave bumpfit."""
    if not np.all(np.isfinite(image)):
        raise BumpfitError(f"internal error: the {what} contains NaN or Inf; please report this scene")
    return image
