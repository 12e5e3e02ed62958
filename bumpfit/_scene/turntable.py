"""A turntable capture plan: the object turns on a stand about its pole axis, the camera sits
at a few elevations (rings), and a rig of lights stands around the turntable.

Everything is expressed in the object's frame, where the fit works. Turning the object by an
angle a about its pole is, in that frame, turning the camera, the light rig and the room (the
environment) by -a together; so a view at azimuth phi has its camera, its lights and its
environment rotated by phi about the pole. Moving the camera to another ring tilts the camera
and, with the default rig (``"camera"``: lights on a cone around the lens, as photometric
stereo rigs mount them), its lights; the room does not tilt. The ``"stand"`` rig keeps the
lights at one elevation about the pole whatever the ring, as lamps on the turntable's stand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .._base.errors import BumpfitError
from .scene import DirectionalLight, PointLight


@dataclass
class Shot:
    """One target image of a plan: which view (ring, azimuth) and which light of the rig."""
    camera: object              # Camera
    light: object               # PointLight or DirectionalLight
    env_rotation: np.ndarray    # 3 x 3: the environment's rotation in the object frame, this view
    view: int
    ring_deg: float
    azimuth_deg: float
    light_deg: float


def axis_rotation(axis, angle_deg: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = math.radians(angle_deg)
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)


def parse_rings(text: str) -> tuple:
    """'-40,0,40' -> (-40.0, 0.0, 40.0), each strictly between -90 and 90 degrees."""
    try:
        rings = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise BumpfitError(f"--rings takes elevations in degrees like -40,0,40; got {text!r}") from None
    if not rings or any(not (-90 < r < 90) for r in rings):
        raise BumpfitError(f"ring elevations must lie strictly between -90 and 90 degrees; got {text!r}")
    return rings


RIGS = ("camera", "stand")


def turntable(scene, views: int, lights: int, rings=None, light_elevation_deg: float | None = None,
              rig: str = "camera", cone_deg: float = 35.0) -> list:
    """The shots of a plan: ``len(rings)`` rings x ``views`` azimuths x ``lights`` lights.

    The scene's camera fixes the distance and, with no rings given, the one elevation; its
    azimuth is view 0. Odd rings are turned by half a view step, so that their views fall
    between the even rings'. The rig's lights take the scene's first light's distance and
    intensity. ``rig="camera"``: ``lights`` lights on a cone of half-angle ``cone_deg`` about
    the camera's direction, spread evenly around it (the first above the camera); ``"stand"``:
    at ``light_elevation_deg`` above the pole's equator (default: the scene light's own), at
    azimuths spread evenly around the camera's."""
    if rig not in RIGS:
        raise BumpfitError(f"unknown light rig {rig!r}; choose from {', '.join(RIGS)}")
    if views < 1 or lights < 1:
        raise BumpfitError("a turntable plan needs at least one view and one light")
    if not scene.lights:
        raise BumpfitError("a turntable plan takes its rig's light from the scene, which has none")
    pole = np.asarray(scene.surface.pole if hasattr(scene.surface, "pole") else scene.surface.normal, float)
    pole /= np.linalg.norm(pole)
    centre = np.asarray(scene.surface.center, float)
    cam = scene.camera
    offset = np.asarray(cam.origin, float) - centre
    distance = float(np.linalg.norm(offset))
    if distance == 0:
        raise BumpfitError("the scene's camera sits at the surface's centre")
    along = float(offset @ pole)
    flat = offset - along * pole
    if np.linalg.norm(flat) < 1e-9:
        raise BumpfitError("the scene's camera looks along the pole axis: a turntable cannot turn it")
    e1 = flat / np.linalg.norm(flat)
    base_elevation = math.degrees(math.asin(np.clip(along / distance, -1, 1)))
    rings = tuple(rings) if rings else (base_elevation,)
    first = scene.lights[0]
    to_first = np.asarray(getattr(first, "position", None) if hasattr(first, "position") else first.direction, float)
    to_first = to_first - centre if hasattr(first, "position") else to_first
    radius = float(np.linalg.norm(to_first)) if hasattr(first, "position") else 4.0
    if light_elevation_deg is None:
        light_elevation_deg = math.degrees(math.asin(np.clip(to_first @ pole / np.linalg.norm(to_first), -1, 1)))
    intensity = getattr(first, "intensity", None)
    shots, view = [], 0
    for r, elevation in enumerate(rings):
        el = math.radians(elevation)
        for v in range(views):
            azimuth = 360.0 * (v + (0.5 if r % 2 else 0.0)) / views
            R = axis_rotation(pole, azimuth)
            direction = R @ (math.cos(el) * e1 + math.sin(el) * pole)
            camera = replace(cam, origin=tuple(centre + distance * direction), target=tuple(centre),
                             up=tuple(pole))
            start = R @ e1
            for k in range(lights):
                angle = 360.0 * k / lights
                if rig == "camera":        # on a cone about the view direction, turning with the camera
                    up = pole - (pole @ direction) * direction
                    up /= np.linalg.norm(up)
                    side = np.cross(direction, up)
                    a, c = math.radians(angle), math.radians(cone_deg)
                    toward = math.cos(c) * direction + math.sin(c) * (math.cos(a) * up + math.sin(a) * side)
                else:                      # at one elevation about the pole, around the camera's azimuth
                    a, el_l = math.radians(angle), math.radians(light_elevation_deg)
                    around = math.cos(a) * start + math.sin(a) * np.cross(pole, start)
                    toward = math.cos(el_l) * around + math.sin(el_l) * pole
                if intensity is not None:
                    light = PointLight(position=tuple(centre + radius * toward), intensity=tuple(intensity))
                else:
                    light = DirectionalLight(direction=tuple(toward), irradiance=tuple(first.irradiance))
                shots.append(Shot(camera=camera, light=light, env_rotation=R, view=view, ring_deg=elevation,
                                  azimuth_deg=azimuth, light_deg=angle))
            view += 1
    return shots
