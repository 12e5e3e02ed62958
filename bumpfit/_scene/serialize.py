"""Scenes to and from plain JSON (for target manifests and checkpoints)."""

from __future__ import annotations

import numpy as np

from .._base.errors import BumpfitError


def _f(v):
    return [float(x) for x in np.asarray(v, float).ravel()]


def scene_to_json(scene) -> dict:
    from .geometry import Quad, Sphere
    s = scene.surface
    if isinstance(s, Sphere):
        surface = {"type": "sphere", "center": _f(s.center), "radius": float(s.radius), "pole": _f(s.pole), "seam": _f(s.seam)}
    elif isinstance(s, Quad):
        surface = {"type": "quad", "center": _f(s.center), "normal": _f(s.normal), "up": _f(s.up), "half_size": _f(s.half_size)}
    else:
        raise BumpfitError(f"cannot serialise surface {type(s).__name__}")
    m, c = scene.material, scene.camera
    albedo = np.asarray(m.albedo, float)
    if albedo.shape != (3,):
        raise BumpfitError("target manifests support a constant albedo only")
    return {"surface": surface,
            "material": {"albedo": _f(albedo), "ks": float(m.ks), "shininess": float(m.shininess), "kr": float(m.kr)},
            "camera": {"origin": _f(c.origin), "target": _f(c.target), "up": _f(c.up), "fov": float(c.fov),
                       "width": int(c.width), "height": int(c.height), "orthographic": bool(c.orthographic),
                       "ortho_half_width": float(c.ortho_half_width)}}


def light_to_json(light) -> dict:
    from .scene import DirectionalLight, PointLight
    if isinstance(light, PointLight):
        return {"type": "point", "position": _f(light.position), "intensity": _f(light.intensity)}
    if isinstance(light, DirectionalLight):
        return {"type": "directional", "direction": _f(light.direction), "irradiance": _f(light.irradiance)}
    raise BumpfitError(f"cannot serialise light {type(light).__name__}")


def _vec(d, key, n, where):
    v = d.get(key)
    try:
        arr = np.asarray(v, float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise BumpfitError(f"{where}: '{key}' must be a list of {n} finite numbers, got {v!r}")
    return tuple(arr.tolist())


def light_from_json(d, where="manifest") -> object:
    from .scene import DirectionalLight, PointLight
    if not isinstance(d, dict):
        raise BumpfitError(f"{where}: a light must be an object, got {d!r}")
    if d.get("type") == "point":
        light = PointLight(position=_vec(d, "position", 3, where), intensity=_vec(d, "intensity", 3, where))
        power = light.intensity
    elif d.get("type") == "directional":
        light = DirectionalLight(direction=_vec(d, "direction", 3, where), irradiance=_vec(d, "irradiance", 3, where))
        power = light.irradiance
    else:
        raise BumpfitError(f"{where}: light type must be 'point' or 'directional', got {d.get('type')!r}")
    if min(power) <= 0:
        raise BumpfitError(f"{where}: light intensities must be positive, got {list(power)}")
    return light


def scene_from_json(d, where="manifest"):
    from .geometry import Quad, Sphere
    from .scene import Camera, Material, Scene
    try:
        s, m, c = d["surface"], d["material"], d["camera"]
        if s["type"] == "sphere":
            surface = Sphere(center=_vec(s, "center", 3, where), radius=float(s["radius"]),
                             pole=_vec(s, "pole", 3, where), seam=_vec(s, "seam", 3, where))
        elif s["type"] == "quad":
            surface = Quad(center=_vec(s, "center", 3, where), normal=_vec(s, "normal", 3, where),
                           up=_vec(s, "up", 3, where), half_size=_vec(s, "half_size", 2, where))
        else:
            raise BumpfitError(f"{where}: unknown surface type {s['type']!r}")
        material = Material(albedo=_vec(m, "albedo", 3, where), ks=float(m.get("ks", 0)),
                            shininess=float(m.get("shininess", 32)), kr=float(m.get("kr", 0)))
        camera = Camera(origin=_vec(c, "origin", 3, where), target=_vec(c, "target", 3, where),
                        up=_vec(c, "up", 3, where), fov=float(c.get("fov", 35)), width=int(c["width"]),
                        height=int(c["height"]), orthographic=bool(c.get("orthographic", False)),
                        ortho_half_width=float(c.get("ortho_half_width", 1.0)))
    except (KeyError, TypeError, ValueError) as e:
        raise BumpfitError(f"{where}: the scene description is incomplete or malformed ({type(e).__name__}: {e})") from None
    return Scene(surface=surface, height=None, material=material, camera=camera)
