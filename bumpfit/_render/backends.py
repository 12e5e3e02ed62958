"""One front door to both renderers, returning numpy images."""

from __future__ import annotations

import math

from .._base.errors import BumpfitError


def make_normalizer(spec: str):
    """'exact' -> None (normalize); 'cubemap:RES' or 'cubemap-bilinear:RES' -> a lookup table."""
    from .._scene.cubemap import NormalizationCubeMap
    if spec in (None, "exact"):
        return None
    kind, _, res = spec.partition(":")
    if kind in ("cubemap", "cubemap-bilinear") and res.isdigit() and int(res) >= 1:
        return NormalizationCubeMap(int(res), bilinear=kind == "cubemap-bilinear")
    raise BumpfitError(f"unknown normalization {spec!r}; use 'exact', 'cubemap:RES' or 'cubemap-bilinear:RES'")


def render_scene(scene, backend="shader", normal_model="tangent", scheme="bilinear", spp=16, seed=0,
                 normalization="exact", integrator=None):
    """Render the scene's lights together (summed) into an (H, W, 3) float32 array."""
    import numpy as np
    if backend == "shader":
        from .shader import render, to_numpy
        ss = max(1, math.ceil(math.sqrt(spp)))
        imgs = render(scene, normal_model=normal_model, scheme=scheme, supersample=ss,
                      normalizer=make_normalizer(normalization), environment_in="first")
        return sum(to_numpy(i, scene.camera) for i in imgs).astype(np.float32)
    if backend == "mitsuba":
        import mitsuba as mi
        from .mitsuba_plugin import scene_dict
        if normalization not in (None, "exact"):
            raise BumpfitError("normalization cube maps are a shader feature; use --backend shader")
        integ = integrator or ("path" if scene.environment is not None else "direct")
        img = mi.render(mi.load_dict(scene_dict(scene, normal_model, scheme, integ)), spp=spp, seed=seed)
        return np.array(img, dtype=np.float32)[..., :3]
    raise BumpfitError(f"unknown backend {backend!r}; choose shader or mitsuba")


def choose_backend(scene, T, shadow_fraction=0.02):
    """The shader unless the scene holds light it does not model, and why.

    * environment illumination: with an environment map and a non-zero albedo the diffuse
      environment light (which the shader omits; it models the mirror lookup only) changes the
      image, so Mitsuba's path tracer is needed;
    * cast shadows from the bump: a bump of slope s can shadow itself only where the light
      stands less than atan(s) above the tangent plane, and about half of such points are in a
      shadow; weighting by the shading cos(n, l) turns that into a share of the image's light.
      If that share exceeds ``shadow_fraction`` (2%) for some light, Mitsuba is needed. Near a
      sphere's terminator every bump is at risk, but there the shading is dim, hence the weight.
    """
    import numpy as np
    from .._scene.normal_law import scene_bump_statistics
    from .shader import light_at, trace
    if scene.environment is not None and float(np.max(scene.material.albedo)) > 0:
        return "mitsuba", "mitsuba: the environment lights the diffuse surface, which the shader does not model"
    if scene.height is None or not scene.lights:
        return "shader", "shader: no bump to cast shadows and no environment light"
    _, slope, _ = scene_bump_statistics(scene, T)
    hits = trace(scene, T, 1)
    n = np.stack([np.array(c) for c in hits.sp.n], -1)
    hit = np.array(hits.hit, dtype=bool)
    worst = 0.0
    for light in scene.lights:
        l, _ = light_at(light, hits.sp.p, T)
        cos = np.sum(n * np.stack([np.array(c) for c in l], -1), -1)
        lit = hit & (cos > 0)
        if lit.any():
            c = np.clip(cos[lit], 0, 1)
            at_risk = np.arcsin(c) < np.arctan(slope)
            worst = max(worst, 0.5 * float(np.sum(c * at_risk) / np.sum(c)))
    if worst > shadow_fraction:
        return "mitsuba", (f"mitsuba: the bump (slope up to {slope:.3g}) shadows itself on about {100 * worst:.1f}% "
                           f"of the image's light (> {100 * shadow_fraction:g}%)")
    return "shader", (f"shader: the bump's self-shadowing touches about {100 * worst:.2f}% of the image's light "
                      f"(<= {100 * shadow_fraction:g}%) and there is no environment light")
