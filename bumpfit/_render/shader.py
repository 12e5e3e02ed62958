"""The deterministic per-pixel shader: bumpfit's fast, noise-free, differentiable renderer.

One analytic ray-surface hit per (sub)pixel, the height field's derivatives, a perturbed normal,
then Lambert + Blinn-Phong for each light, plus the environment's light (its suns, the sky's
diffuse irradiance and glossy reflection, and the mirror lookup: :mod:`.env_lighting`). There
are no cast shadows; the base surface's own attached shadow (n . l <= 0 for the unbumped
normal) is kept, as Mitsuba's integrators see it. Every step is Dr.Jit arithmetic, so one call records a
graph that reverse- or forward-mode AD can differentiate with respect to height texels, albedo,
specular parameters and light positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import numpy as np

from .._scene.environment import reflect
from .brdf import brdf_cos_parts, coat_transmittance, falloff_curve
from .._base.errors import BumpfitError
from .._scene.normals import MODELS, perturbed_normal
from .._scene.scene import DirectionalLight, PointLight


@dataclass
class Hits:
    """Primary-ray hits, one entry per sub-pixel sample (sample-major within a pixel)."""
    d: object            # ray directions
    hit: object          # mask
    sp: object           # SurfacePoint at the hits
    supersample: int
    width: int
    height: int
    samples_per_pixel: int = 1
    pixel_id: object = None    # UInt pixel of each sample, and which of its sub-samples it is (a UInt
    sub_sample: object = 0     # or one int for all): they place each sample's quadrature pattern


def camera_rays(camera, T, supersample: int = 1, lanes=None):
    """Origins and unit directions of ss x ss stratified samples per pixel (box filter); with
    ``lanes`` (UInt, pixel * ss^2 + sub-sample), only those samples."""
    W, H, ss = camera.width, camera.height, int(supersample)
    if ss < 1:
        raise BumpfitError("supersample must be at least 1")
    idx = dr.arange(T.UInt, W * H * ss * ss) if lanes is None else lanes
    pixel, sub = idx // (ss * ss), idx % (ss * ss)
    px, py = T.Float(pixel % W), T.Float(pixel // W)
    sx, sy = T.Float(sub % ss), T.Float(sub // ss)
    x = (px + (sx + 0.5) / ss) / W * 2 - 1            # [-1, 1], left to right
    y = (py + (sy + 0.5) / ss) / H * 2 - 1            # [-1, 1], top to bottom
    f, r, u = camera.basis()
    # opaque kernel inputs, not literals: renders from other cameras of the same size (a
    # turntable's frames) reuse one compiled kernel
    F, R, U, origin = T.vec3(f), T.vec3(r), T.vec3(u), T.vec3(camera.origin)
    dr.make_opaque(F, R, U, origin)
    aspect = H / W
    if camera.orthographic:
        s = camera.ortho_half_width
        o = origin + (x * s) * R - (y * s * aspect) * U
        return o, F + dr.zeros(T.Array3, dr.width(x))
    t = math.tan(math.radians(camera.fov) / 2)
    d = dr.normalize(F + (x * t) * R - (y * t * aspect) * U)
    return origin + dr.zeros(T.Array3, dr.width(x)), d


def trace(scene, T, supersample: int = 1, lanes=None) -> Hits:
    """Intersect the camera rays with the surface once; the bump does not move geometry. With
    ``lanes`` (see camera_rays), only those samples, ``pixel_id`` and ``sub_sample`` theirs."""
    ss = int(supersample)
    cam = scene.camera
    lane = dr.arange(T.UInt, cam.width * cam.height * ss * ss) if lanes is None else lanes
    o, d = camera_rays(cam, T, supersample, lane)
    t, hit = scene.surface.intersect(o, d, T)
    p = o + t * d
    uv = scene.surface.uv_of(p, T)
    uv = T.Array2(dr.select(hit, uv.x, 0.5), dr.select(hit, uv.y, 0.5))
    sp = scene.surface.point(uv, T)
    return Hits(d=d, hit=hit, sp=sp, supersample=int(supersample),
                width=scene.camera.width, height=scene.camera.height, samples_per_pixel=ss * ss,
                pixel_id=lane // (ss * ss), sub_sample=lane % (ss * ss))


def _vec3(value, T):
    if isinstance(value, dr.ArrayBase):
        return value
    return T.Array3(*(float(c) for c in np.broadcast_to(np.asarray(value, float), 3)))


def _albedo(material, uv, T):
    a = material.albedo
    if isinstance(a, dr.ArrayBase):
        return a
    if hasattr(a, "eval_rgb"):                    # a texture-like object
        return a.eval_rgb(uv)
    arr = np.asarray(a, float)
    if arr.shape == (3,):
        return _vec3(arr, T)
    from .._scene.height import HeightField
    chans = [HeightField(arr[..., c], wrap_u=True, T=T).eval(uv, "bilinear")[0] for c in range(3)]
    return T.Array3(*chans)


def shade_normals(scene, hits, T, normal_model="tangent", scheme="bilinear", normalizer=None):
    """Perturbed unit normals at the hits, and a mask of hits whose perturbed normal faces
    away from the camera (n' . v <= 0 although the surface faces it): what a huge bump does.
    Those points are still shaded (Lambert clamps n' . l), and the mask lets callers report them."""
    if normal_model not in MODELS:
        raise BumpfitError(f"the shader has no normal model {normal_model!r}; choose from {', '.join(MODELS)}"
                           + (" (Mitsuba's bumpmap needs --backend mitsuba)" if normal_model == "mitsuba" else ""))
    sp = hits.sp
    if scene.height is None:     # no bump: the same normalisation path with d = 0
        zero = dr.zeros(T.Float, dr.width(sp.n.x))
        d, d_u, d_v = zero, zero, zero
    else:
        d, d_u, d_v = scene.height.eval(sp.uv, scheme)
    normal, _ = perturbed_normal(normal_model, sp, d, d_u, d_v, scene.surface.orientation, normalizer)
    return normal, hits.hit & (dr.dot(normal, -hits.d) <= 0)


def light_at(light, p, T):
    """Unit direction towards the light and the irradiance it delivers (normal incidence)."""
    if isinstance(light, PointLight):
        to_light = _vec3(light.position, T) - p
        dist2 = dr.maximum(dr.squared_norm(to_light), 1e-12)   # a light on the surface stays finite
        return to_light * dr.rsqrt(dist2), _vec3(light.intensity, T) / dist2
    if isinstance(light, DirectionalLight):
        return dr.normalize(_vec3(light.direction, T)), _vec3(light.irradiance, T)
    raise BumpfitError(f"unsupported light {type(light).__name__}")


def shade(scene, hits, normal, light, T, parts=False):
    """Radiance towards the camera from one light, per sample. With ``parts``: (the diffuse
    part per unit albedo, the rest), so that a fit can solve for a constant albedo."""
    sp = hits.sp
    l, E = light_at(light, sp.p, T)
    lit = hits.hit & (dr.dot(sp.n, l) > 0)                    # the base surface's attached shadow
    m = scene.material
    diffuse, spec = brdf_cos_parts(normal, l, -hits.d, m.ks, m.shininess, m.ior, m.lobe, m.falloff)
    if parts:
        return dr.select(lit, diffuse * E, 0.0), dr.select(lit, spec * E, 0.0)
    return dr.select(lit, (_albedo(m, sp.uv, T) * diffuse + spec) * E, 0.0)


def environment_term(scene, hits, normal, T, options=None, parts=False):
    """What the environment adds towards the camera: on hits its suns, the sky's diffuse
    irradiance and glossy reflection and the mirror term kr env(reflect(-v, n')); elsewhere the
    visible background. None without an environment. With ``parts``: (the diffuse part per
    unit albedo, the rest), as shade's."""
    from .env_lighting import lighting_of
    env = scene.environment
    if env is None:
        return None
    m, sp = scene.material, hits.sp
    v = -hits.d
    light = lighting_of(env, options)
    scale = env.scale
    # a recovered falloff or a coat weighs the sky by t(n . w) on the way in (irradiance's
    # kernel) and by t(n . v) on the way out, as brdf_cos_parts weighs a light
    ndv = dr.fmax(dr.dot(normal, v), 0.0)
    if m.falloff is not None:
        outgoing = falloff_curve(ndv, m.falloff)
    elif m.ior is not None:
        outgoing = coat_transmittance(ndv, m.ior)
    else:
        outgoing = 1.0
    diffuse = light.irradiance(normal, m.ior, m.falloff) * (outgoing * scale / math.pi)
    rest = 0.0
    for sun in light.suns:
        d_sun, r_sun = shade(scene, hits, normal, DirectionalLight(sun.direction, sun.irradiance * scale), T, parts=True)
        diffuse, rest = diffuse + d_sun, rest + r_sun
    if isinstance(m.ks, dr.ArrayBase) or m.ks:
        pixel = hits.pixel_id if hits.pixel_id is not None else dr.arange(T.UInt, dr.width(v))
        rest = rest + light.glossy(normal, sp.n, v, m.ks, m.shininess, pixel, hits.sub_sample,
                                   hits.samples_per_pixel, lobe=m.lobe, ior=m.ior) * scale
    if isinstance(m.kr, dr.ArrayBase) or m.kr:
        mirror = reflect(hits.d, normal)
        seen = (dr.dot(sp.n, mirror) > 0) & (dr.dot(sp.n, v) > 0)     # the surface blocks what is below it
        rest = rest + dr.select(seen, env.eval(mirror) * m.kr, 0.0)
    background = env.eval(hits.d)
    if parts:
        return dr.select(hits.hit, T.Array3(diffuse), 0.0), dr.select(hits.hit, T.Array3(rest), background)
    return dr.select(hits.hit, _albedo(m, sp.uv, T) * diffuse + rest, background)


def pixel_average(x, hits):
    """Box-filter the sub-pixel samples down to one value per pixel."""
    n = hits.supersample ** 2
    if n == 1:
        return x
    return type(x)(*(dr.block_sum(c, n) / n for c in x))


def render(scene, *, normal_model="tangent", scheme="bilinear", normalizer=None, supersample=1,
           lights=None, T=None, hits=None, environment_in="every", env_options=None):
    """Render one image per light: a list of Dr.Jit Array3 (pixel-major, row 0 at the top).

    With ``lights`` None the scene's lights are used; with no lights at all the environment
    alone is rendered (one image). ``environment_in``: "every" image carries the environment
    term (each is a photograph under one light), or only the "first" (so that the images sum
    to the scene lit by all its lights at once).
    """
    from .._base.backend import array_namespace
    T = T or array_namespace()
    hits = hits or trace(scene, T, supersample)
    normal, _ = shade_normals(scene, hits, T, normal_model, scheme, normalizer)
    env = environment_term(scene, hits, normal, T, env_options)
    lights = scene.lights if lights is None else lights
    if len(lights) > 1:
        # the normal and the room's light, shared by every image, evaluated once: otherwise each
        # image's kernel computes (and compiles) them again, and the room's term is large (~5 s
        # a kernel to build on an AVX2 machine, for every light)
        dr.eval(normal, env)            # (env None: no room, nothing more to evaluate)
    images = []
    for k, light in enumerate(lights or [None]):
        radiance = shade(scene, hits, normal, light, T) if light is not None else dr.zeros(T.Array3, dr.width(normal.x))
        if env is not None and (k == 0 or environment_in == "every"):
            radiance = radiance + env
        images.append(pixel_average(radiance, hits))
    return images


def to_numpy(image, camera) -> np.ndarray:
    """(H, W, 3) float32 numpy image from a rendered Array3."""
    return np.stack([np.array(c, dtype=np.float32) for c in image], -1).reshape(camera.height, camera.width, 3)
