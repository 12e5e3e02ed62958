"""Scenes to and from plain JSON (for target manifests and checkpoints).

Readers are strict: a key they do not know is an error, never silently dropped, because a
field bumpfit ignores (a per-image camera, an environment, a newer material) would make a fit
misread its targets without a word."""

from __future__ import annotations

import numpy as np

from .._base.errors import BumpfitError


SURFACE_KEYS = {"sphere": {"type", "center", "radius", "pole", "seam"},
                "quad": {"type", "center", "normal", "up", "half_size"}}
MATERIAL_KEYS = {"albedo", "ks", "shininess", "kr", "ior", "lobe"}
CAMERA_KEYS = {"origin", "target", "up", "fov", "width", "height", "orthographic", "ortho_half_width"}
LIGHT_KEYS = {"point": {"type", "position", "intensity"}, "directional": {"type", "direction", "irradiance"}}
ENVIRONMENT_KEYS = {"file", "scale", "to_world"}
SCENE_KEYS = {"surface", "material", "camera", "environment"}


def check_keys(d, allowed, where):
    """A one-line error naming the keys of ``d`` that a reader does not know."""
    if not isinstance(d, dict):
        raise BumpfitError(f"{where}: expected an object, got {type(d).__name__}")
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        raise BumpfitError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))} (known: {', '.join(sorted(allowed))})")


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
    out = {"surface": surface, "camera": camera_to_json(c)}
    if getattr(scene, "target_bsdf", None) is not None:
        return out              # a material bumpfit does not model: the manifest leaves it unknown
    albedo = np.asarray(m.albedo, float)
    if albedo.shape != (3,):
        raise BumpfitError("target manifests support a constant albedo only")
    out["material"] = {"albedo": _f(albedo), "ks": float(m.ks), "shininess": float(m.shininess), "kr": float(m.kr)}
    if m.ior is not None:
        out["material"]["ior"] = float(m.ior)
    if m.lobe != "phong":
        out["material"]["lobe"] = m.lobe
    return out


def light_to_json(light) -> dict:
    from .scene import DirectionalLight, PointLight
    if isinstance(light, PointLight):
        return {"type": "point", "position": _f(light.position), "intensity": _f(light.intensity)}
    if isinstance(light, DirectionalLight):
        return {"type": "directional", "direction": _f(light.direction), "irradiance": _f(light.irradiance)}
    raise BumpfitError(f"cannot serialise light {type(light).__name__}")


def camera_to_json(c) -> dict:
    return {"origin": _f(c.origin), "target": _f(c.target), "up": _f(c.up), "fov": float(c.fov),
            "width": int(c.width), "height": int(c.height), "orthographic": bool(c.orthographic),
            "ortho_half_width": float(c.ortho_half_width)}


def camera_from_json(c, where):
    from .scene import Camera
    check_keys(c, CAMERA_KEYS, f"{where} camera")
    try:
        return Camera(origin=_vec(c, "origin", 3, where), target=_vec(c, "target", 3, where),
                      up=_vec(c, "up", 3, where), fov=float(c.get("fov", 35)), width=int(c["width"]),
                      height=int(c["height"]), orthographic=bool(c.get("orthographic", False)),
                      ortho_half_width=float(c.get("ortho_half_width", 1.0)))
    except (KeyError, TypeError, ValueError) as e:
        raise BumpfitError(f"{where}: the camera is incomplete or malformed ({type(e).__name__}: {e})") from None


def environment_to_json(env, file_name: str) -> dict:
    """The manifest's environment entry: the image file (relative to the folder), scale, to_world."""
    import drjit as dr
    scale = env.scale
    if isinstance(scale, dr.ArrayBase):
        scale = float(np.array(scale).ravel()[0])
    return {"file": file_name, "scale": float(scale), "to_world": env.to_world_matrix().tolist()}


def environment_from_json(d, folder, where, T=None):
    from .environment import load_environment
    check_keys(d, ENVIRONMENT_KEYS, f"{where} environment")
    if not isinstance(d.get("file"), str) or not d["file"]:
        raise BumpfitError(f"{where}: the environment needs a 'file' (an image in the targets folder)")
    try:
        to_world = np.asarray(d.get("to_world", np.eye(4).tolist()), float)
    except (TypeError, ValueError):
        raise BumpfitError(f"{where}: the environment's to_world must be a 4 x 4 list of numbers") from None
    return load_environment(folder / d["file"], to_world=to_world, scale=d.get("scale", 1.0), T=T)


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
    if d.get("type") in LIGHT_KEYS:
        check_keys(d, LIGHT_KEYS[d["type"]], f"{where} light")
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


def scene_from_json(d, where="manifest", folder=None, T=None):
    """The scene of a manifest. ``folder`` resolves the environment's file (version 2)."""
    from .geometry import Quad, Sphere
    from .scene import Material, Scene
    check_keys(d, SCENE_KEYS, f"{where} scene")
    try:
        s, c = d["surface"], d["camera"]
        m = d.get("material")
        if not isinstance(s, dict) or s.get("type") not in SURFACE_KEYS:
            raise BumpfitError(f"{where}: unknown surface type {s.get('type') if isinstance(s, dict) else s!r}")
        check_keys(s, SURFACE_KEYS[s["type"]], f"{where} surface")
        if m is not None:
            check_keys(m, MATERIAL_KEYS, f"{where} material")
        if s["type"] == "sphere":
            surface = Sphere(center=_vec(s, "center", 3, where), radius=float(s["radius"]),
                             pole=_vec(s, "pole", 3, where), seam=_vec(s, "seam", 3, where))
        else:
            surface = Quad(center=_vec(s, "center", 3, where), normal=_vec(s, "normal", 3, where),
                           up=_vec(s, "up", 3, where), half_size=_vec(s, "half_size", 2, where))
        if m is None:           # unknown: the fit recovers it (a neutral start)
            material = Material(albedo=(0.5, 0.5, 0.5), ks=0.0, shininess=20.0)
        else:
            material = Material(albedo=_vec(m, "albedo", 3, where), ks=float(m.get("ks", 0)),
                                shininess=float(m.get("shininess", 32)), kr=float(m.get("kr", 0)),
                                ior=None if m.get("ior") is None else float(m["ior"]), lobe=str(m.get("lobe", "phong")))
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise BumpfitError(f"{where}: the scene description is incomplete or malformed ({type(e).__name__}: {e})") from None
    camera = camera_from_json(c, where)
    env = None
    if d.get("environment") is not None:
        if folder is None:
            raise BumpfitError(f"{where}: an environment needs the folder its file is in")
        env = environment_from_json(d["environment"], folder, where, T)
    return Scene(surface=surface, height=None, material=material, camera=camera, environment=env)
