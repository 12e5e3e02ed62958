"""What a scene is: surface, height, material, lights, camera, environment.

Plain dataclasses with numbers in them; both renderers (the Dr.Jit shader and Mitsuba) read the
same object, so a scene is defined once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._base.errors import BumpfitError


LOBES = ("phong", "ggx")      # the specular lobes both renderers evaluate (_render/brdf)


@dataclass
class Material:
    """Lambert + normalised Blinn-Phong + a mirror (environment reflection) weight.

    albedo: RGB (3,) constant, or an (H, W, 3) texture over (u, v).
    ks, shininess: f_s = ks (e + 8) / (8 pi) max(n . h, 0)^e.  kr: weight of env(reflect(-v, n)).
    ior: None for Lambert's diffuse term, or the refractive index of a dielectric coat (plastic,
    paint, a fruit's waxy skin): the diffuse light then passes the coat twice, Lambert times
    t(n . l) t(n . v) / t(1)^2 with t = 1 - F the Fresnel transmittance (normalised so that the
    albedo keeps its meaning at normal incidence), which is how Mitsuba's plastic BSDFs darken
    towards grazing angles.
    lobe: "phong" (the above) or "ggx": a microfacet lobe, ks F D G / (4 n . l n . v), the
    exact Fresnel from ior (1.5 without one), GGX roughness alpha = sqrt(2 / (e + 2)) from the
    shininess (same width), as Mitsuba's roughplastic has it.
    falloff: None, or the knots of a separable diffuse falloff t(n . l) t(n . v) replacing the
    coat's (brdf.falloff_curve): what a fit recovers when the diffuse term's darkening towards
    grazing angles is not a smooth coat's (a rough coat's transmittance, a fruit's skin).
    """
    albedo: object = (0.8, 0.8, 0.8)
    ks: float = 0.0
    shininess: float = 32.0
    kr: float = 0.0
    ior: object = None
    lobe: str = "phong"
    falloff: object = None

    def __post_init__(self):
        import drjit as dr
        if self.lobe not in LOBES:
            raise BumpfitError(f"unknown lobe {self.lobe!r}; choose {' or '.join(LOBES)}")
        if hasattr(self.albedo, "eval_rgb") or any(isinstance(v, dr.ArrayBase) for v in
                                                   (self.albedo, self.ks, self.shininess, self.kr, self.ior)):
            return          # differentiable parameters being optimised or checked: not user input
        a = np.asarray(self.albedo, dtype=float)
        if not (a.shape == (3,) or (a.ndim == 3 and a.shape[2] == 3)):
            raise BumpfitError(f"albedo must be RGB or an H x W x 3 texture, got shape {a.shape}")
        if not np.all(np.isfinite(a)) or a.min() < 0:
            raise BumpfitError("albedo must be finite and non-negative")
        if self.ks < 0 or self.kr < 0 or not self.shininess > 0:
            raise BumpfitError("ks and kr must be >= 0 and shininess > 0")
        if self.ior is not None and not (1.0 <= float(self.ior) < 4.0):
            raise BumpfitError(f"a coat's refractive index must lie in [1, 4), got {self.ior}")


MITSUBA_MATERIALS = ("diffuse", "roughplastic")
# Mitsuba's samplers for target renders: independent draws, or stratified ones (less noise at equal spp)
MITSUBA_SAMPLERS = ("independent", "stratified", "multijitter", "ldsampler", "orthogonal")


@dataclass
class MitsubaMaterial:
    """A material bumpfit does not model, for targets: one of Mitsuba's own BSDFs over Mitsuba's
    built-in ``bumpmap`` of the scene's height (so that the fit's Blinn-Phong is wrong the way it
    is wrong on a photograph). ``roughplastic``: GGX microfacets of roughness ``alpha`` on a
    dielectric coat of index ``int_ior`` over a diffuse base of the scene material's albedo."""
    type: str = "roughplastic"
    alpha: float = 0.15
    int_ior: float = 1.49

    def __post_init__(self):
        if self.type not in MITSUBA_MATERIALS:
            raise BumpfitError(f"unknown Mitsuba material {self.type!r}; choose from {', '.join(MITSUBA_MATERIALS)}")
        if not (0.001 <= self.alpha <= 1.0) or not (1.0 < self.int_ior < 4.0):
            raise BumpfitError(f"roughplastic needs alpha in [0.001, 1] and an index in (1, 4), got {self.alpha}, "
                               f"{self.int_ior}")

    def describe(self, albedo) -> dict:
        d = {"type": self.type, "diffuse_reflectance": [float(a) for a in np.asarray(albedo, float)],
             "bumpmap": "Mitsuba's built-in (shadowing function and flipping off)"}
        if self.type == "roughplastic":
            d.update(distribution="ggx", alpha=float(self.alpha), int_ior=float(self.int_ior))
        return d


@dataclass
class PointLight:
    position: tuple
    intensity: tuple = (10.0, 10.0, 10.0)   # radiant intensity (W/sr); E = I cos / r^2


@dataclass
class DirectionalLight:
    direction: tuple                       # towards the light
    irradiance: tuple = (1.0, 1.0, 1.0)


def rotating_light(angle_deg: float, radius: float = 4.0, elevation_deg: float = 20.0,
                   axis: tuple = (0.0, 1.0, 0.0), start: tuple = (0.0, 0.0, 1.0),
                   intensity=(20.0, 20.0, 20.0), directional: bool = False):
    """A light circling ``axis`` (through the origin) at ``elevation`` above the plane
    perpendicular to it; angle 0 is the ``start`` direction (default: beside the camera)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    e1 = np.asarray(start, float) - axis * np.dot(start, axis)
    if np.linalg.norm(e1) < 1e-9:
        raise BumpfitError("the light's start direction must not lie on its rotation axis")
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    a, el = math.radians(angle_deg), math.radians(elevation_deg)
    direction = math.cos(el) * (math.cos(a) * e1 + math.sin(a) * e2) + math.sin(el) * axis
    if directional:
        return DirectionalLight(direction=tuple(direction), irradiance=tuple(np.broadcast_to(intensity, 3) / radius ** 2))
    return PointLight(position=tuple(radius * direction), intensity=tuple(np.broadcast_to(intensity, 3).astype(float)))


@dataclass
class Camera:
    origin: tuple = (0.0, 0.0, 4.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    fov: float = 35.0                      # horizontal, degrees (Mitsuba's fov_axis='x')
    width: int = 128
    height: int = 128
    orthographic: bool = False
    ortho_half_width: float = 1.0          # world half-width of the view (orthographic only)

    def __post_init__(self):
        if self.width < 1 or self.height < 1:
            raise BumpfitError(f"image size must be at least 1 x 1, got {self.width} x {self.height}")
        if not 0 < self.fov < 180:
            raise BumpfitError(f"fov must be in (0, 180) degrees, got {self.fov}")

    def basis(self):
        f = np.asarray(self.target, float) - np.asarray(self.origin, float)
        if np.linalg.norm(f) == 0:
            raise BumpfitError("camera origin and target coincide")
        f /= np.linalg.norm(f)
        r = np.cross(f, self.up)
        if np.linalg.norm(r) < 1e-9:
            raise BumpfitError("camera up vector is parallel to the view direction")
        r /= np.linalg.norm(r)
        return f, r, np.cross(r, f)


@dataclass
class Scene:
    surface: object                        # Sphere or Quad
    height: object                         # HeightField, SineBump, WaveBump or None (smooth)
    material: Material = field(default_factory=Material)
    lights: list = field(default_factory=list)
    camera: Camera = field(default_factory=Camera)
    environment: object = None             # LatLongEnvironment / CubeMapEnvironment / None
    name: str = "scene"
    target_bsdf: object = None             # MitsubaMaterial: Mitsuba renders it instead of bumpfit's material
