"""Scenes as Mitsuba XML, read by Mitsuba's own loader *and* by bumpfit.

bumpfit reads a deliberately small part of the format, the part its scenes use:
``<default>`` substitution; a ``perspective`` or ``orthographic`` sensor with a ``lookat``
transform and an ``hdrfilm``; one ``sphere`` or ``rectangle`` whose ``to_world`` is a
``<matrix>``, carrying a ``bumpfit`` BSDF (height from a nested ``bitmap`` texture or a
``procedural`` string); ``point``, ``directional`` and ``envmap`` emitters (an envmap with a
``filename``, an optional ``scale`` and an optional ``to_world`` made of ``<matrix>`` and
``<rotate>`` steps that must amount to a rotation). Anything else is a clear error rather than a
silent misreading.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .._base.errors import BumpfitError

_NUM = re.compile(r"[,\s]+")


def _floats(text: str, n: int | None = None, what: str = "value"):
    try:
        vals = [float(x) for x in _NUM.split(text.strip()) if x]
    except ValueError:
        raise BumpfitError(f"expected numbers in {what}, got {text!r}") from None
    if n is not None and len(vals) == 1 and n > 1:
        vals = vals * n
    if n is not None and len(vals) != n:
        raise BumpfitError(f"expected {n} numbers in {what}, got {text!r}")
    return vals


def _props(elem, defaults):
    """Mitsuba-style named children as a dict name -> (tag, element with substituted values)."""
    out = {}
    for child in elem:
        for k, v in child.attrib.items():
            child.set(k, re.sub(r"\$(\w+)", lambda m: defaults.get(m.group(1), m.group(0)), v))
        if "name" in child.attrib:
            out[child.get("name")] = child
    return out


def _value(props, name, kind, default=None, n=None):
    el = props.get(name)
    if el is None:
        return default
    if kind == "float":
        return _floats(el.get("value", ""), 1, name)[0]
    if kind == "int":
        return int(_floats(el.get("value", ""), 1, name)[0])
    if kind == "vec":
        return tuple(_floats(el.get("value", ""), n or 3, name))
    if kind == "bool":
        return el.get("value", "").lower() == "true"
    return el.get("value")


def _matrix(transform, what):
    if transform is None:
        raise BumpfitError(f"{what} needs a <transform name=\"to_world\"> with a <matrix>")
    m = transform.find("matrix")
    if m is None:
        raise BumpfitError(f"bumpfit reads {what}'s to_world as a <matrix value=\"16 numbers\"/>")
    return np.array(_floats(m.get("value", ""), 16, f"{what} matrix")).reshape(4, 4)


def _rotation(transform, what):
    """A 3 x 3 rotation from a to_world of <matrix> and <rotate> steps, composed in order as
    Mitsuba does (each step applied after the ones before it)."""
    from .environment import check_rotation
    m = np.eye(4)
    for step in transform:
        if step.tag == "matrix":
            t = np.array(_floats(step.get("value", ""), 16, f"{what} matrix")).reshape(4, 4)
        elif step.tag == "rotate":
            if "value" in step.attrib:
                axis = np.array(_floats(step.get("value"), 3, f"{what} rotate axis"))
            else:
                axis = np.array([float(step.get(k, "0")) for k in "xyz"])
            if abs(np.linalg.norm(axis) - 1) > 1e-6:
                raise BumpfitError(f"{what}: a rotate axis must be a unit vector (Mitsuba does not normalise it), "
                                   f"got {axis.tolist()}")
            a = np.radians(_floats(step.get("angle", ""), 1, f"{what} rotate angle")[0])
            k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            t = np.eye(4)
            t[:3, :3] = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k)
        else:
            raise BumpfitError(f"{what}: bumpfit reads <matrix> and <rotate> in an environment's to_world, "
                               f"not <{step.tag}>")
        m = t @ m
    return check_rotation(m, f"{what}'s to_world")


def load_scene(path):
    """Parse a bumpfit scene XML into a :class:`Scene` (and the BSDF's render settings).

    Returns (scene, settings) where settings holds normal_model and scheme named in the file.
    """
    from .environment import load_environment
    from .geometry import Quad, Sphere
    from .height import HeightField, procedural_height
    from .._base.files import read_exr
    from .scene import Camera, DirectionalLight, Material, PointLight, Scene

    path = Path(path)
    if not path.is_file():
        raise BumpfitError(f"no such scene file: {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise BumpfitError(f"{path} is not valid XML: {e}") from None
    if root.tag != "scene":
        raise BumpfitError(f"{path}: the root element must be <scene>, got <{root.tag}>")
    defaults = {d.get("name"): d.get("value") for d in root.findall("default")}
    base = path.parent
    camera = surface = height = material = env = None
    lights, settings = [], {"normal_model": "tangent", "scheme": "bilinear"}
    for el in root:
        tag, typ = el.tag, el.get("type")
        props = _props(el, defaults)
        if tag in ("default", "integrator"):
            continue
        if tag == "sensor":
            if typ not in ("perspective", "orthographic"):
                raise BumpfitError(f"{path}: unsupported sensor type {typ!r}")
            la = el.find("transform/lookat")
            if la is None:
                raise BumpfitError(f"{path}: the sensor needs <transform name=\"to_world\"><lookat .../></transform>")
            film = _props(el.find("film"), defaults) if el.find("film") is not None else {}
            camera = Camera(origin=tuple(_floats(la.get("origin", ""), 3, "lookat origin")),
                            target=tuple(_floats(la.get("target", ""), 3, "lookat target")),
                            up=tuple(_floats(la.get("up", "0,1,0"), 3, "lookat up")),
                            fov=_value(props, "fov", "float", 35.0),
                            width=_value(film, "width", "int", 128), height=_value(film, "height", "int", 128),
                            orthographic=typ == "orthographic")
        elif tag == "shape":
            m = _matrix(el.find("transform"), f"shape {typ!r}")
            R = m[:3, :3]
            if typ == "sphere":
                r = float(np.linalg.norm(R[:, 0]))
                surface = Sphere(center=tuple(m[:3, 3]), radius=r, pole=tuple(R[:, 2] / r), seam=tuple(R[:, 0] / r))
            elif typ == "rectangle":
                hx, hy = float(np.linalg.norm(R[:, 0])), float(np.linalg.norm(R[:, 1]))
                surface = Quad(center=tuple(m[:3, 3]), normal=tuple(R[:, 2] / np.linalg.norm(R[:, 2])),
                               up=tuple(R[:, 1] / hy), half_size=(hx, hy))
            else:
                raise BumpfitError(f"{path}: unsupported shape type {typ!r} (sphere or rectangle)")
            bsdf = el.find("bsdf")
            if bsdf is None or bsdf.get("type") != "bumpfit":
                raise BumpfitError(f"{path}: the shape needs a <bsdf type=\"bumpfit\">")
            bp = _props(bsdf, defaults)
            material = Material(albedo=_value(bp, "albedo", "vec", (0.8, 0.8, 0.8)), ks=_value(bp, "ks", "float", 0.0),
                                shininess=_value(bp, "shininess", "float", 32.0), kr=_value(bp, "kr", "float", 0.0))
            settings["normal_model"] = _value(bp, "normal_model", "str", "tangent")
            settings["scheme"] = _value(bp, "scheme", "str", "bilinear")
            if "height" in bp:
                fn = _value(_props(bp["height"], defaults), "filename", "str")
                if not fn:
                    raise BumpfitError(f"{path}: the height texture needs a filename")
                data = read_exr(base / fn)
                data = data[..., 0] if data.ndim == 3 else data
            elif "procedural" in bp:
                data = procedural_height(_value(bp, "procedural", "str"))
            else:
                data = None
            if data is not None:
                height = HeightField(data, scale=_value(bp, "scale", "float", 1.0), wrap_u=surface.wrap_u)
        elif tag == "emitter":
            if typ == "point":
                lights.append(PointLight(position=_value(props, "position", "vec"),
                                         intensity=_value(props, "intensity", "vec", (10.0, 10.0, 10.0))))
            elif typ == "directional":
                d = _value(props, "direction", "vec")
                lights.append(DirectionalLight(direction=tuple(-c for c in d),
                                               irradiance=_value(props, "irradiance", "vec", (1.0, 1.0, 1.0))))
            elif typ == "envmap":
                fn = _value(props, "filename", "str")
                if not fn:
                    raise BumpfitError(f"{path}: the envmap needs a filename")
                tw = el.find("transform")
                rot = _rotation(tw, f"{path}: the envmap") if tw is not None else None
                env = load_environment(base / fn, to_world=rot, scale=_value(props, "scale", "float", 1.0))
            else:
                raise BumpfitError(f"{path}: unsupported emitter type {typ!r}")
        else:
            raise BumpfitError(f"{path}: unsupported element <{tag}>")
    if surface is None:
        raise BumpfitError(f"{path}: the scene has no shape")
    scene = Scene(surface=surface, height=height, material=material, lights=lights,
                  camera=camera or Camera(), environment=env, name=path.stem)
    return scene, settings
