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
                 normalization="exact", integrator=None, passes="separate", environment_emitter=None,
                 sampler="independent"):
    """Render the scene's lights together (summed) into an (H, W, 3) float32 array.

    Mitsuba, ``passes="separate"`` (default): light is additive, so the environment (``path``
    at max_depth 2: direct light, which is all a convex surface receives) and each light
    (``direct``) are rendered apart, each at ``spp`` with its own seed, and summed. Rendered
    together, the path tracer picks one emitter per sample, and that choice puts noise of
    about 1 / sqrt(spp / emitters) on every light's share; ``"joint"`` keeps that.
    ``environment_emitter``: Mitsuba, a function of the scene's environment (turned to this
    image) giving the emitter that lights the environment pass in its place (sunsky_emitter:
    the emitter a map was baked from). ``sampler``: Mitsuba's; a stratified one rounds ``spp``
    up to its grid (mitsuba_plugin.sample_count)."""
    import numpy as np
    if backend == "shader" and getattr(scene, "target_bsdf", None) is not None:
        raise BumpfitError(f"Mitsuba's {scene.target_bsdf.type} is not a material the shader models; "
                           "render it with --backend mitsuba")
    if backend == "shader":
        from .shader import render, to_numpy
        ss = max(1, math.ceil(math.sqrt(spp)))
        imgs = render(scene, normal_model=normal_model, scheme=scheme, supersample=ss,
                      normalizer=make_normalizer(normalization), environment_in="first")
        return sum(to_numpy(i, scene.camera) for i in imgs).astype(np.float32)
    if backend == "mitsuba":
        import mitsuba as mi
        from .mitsuba_plugin import sample_count, scene_dict
        spp = sample_count(sampler, spp)          # a stratified sampler's own count, without its warning
        if normalization not in (None, "exact"):
            raise BumpfitError("normalization cube maps are a shader feature; use --backend shader")
        from dataclasses import replace
        if environment_emitter is not None and passes == "joint":
            raise BumpfitError("an environment emitter replaces the environment pass: use passes='separate'")
        if passes == "joint" or (scene.environment is None and len(scene.lights) <= 1):
            integ = integrator or ("path" if scene.environment is not None else "direct")
            img = mi.render(mi.load_dict(scene_dict(scene, normal_model, scheme, integ, max_depth=2, sampler=sampler)), spp=spp, seed=seed)
            return np.array(img, dtype=np.float32)[..., :3]
        parts = []
        if scene.environment is not None:
            parts.append((replace(scene, lights=[]), integrator or "path"))
        parts += [(replace(scene, lights=[light], environment=None), integrator or "direct") for light in scene.lights]
        total = 0.0
        for k, (part, integ) in enumerate(parts):
            d = scene_dict(part, normal_model, scheme, integ, max_depth=2, sampler=sampler)
            if environment_emitter is not None and part.environment is not None:
                d["environment"] = environment_emitter(part.environment)
            ms = mi.load_dict(d)
            total = total + np.array(mi.render(ms, spp=spp, seed=seed * 1000 + k), dtype=np.float64)[..., :3]
        return np.asarray(total, dtype=np.float32)
    raise BumpfitError(f"unknown backend {backend!r}; choose shader or mitsuba")


def choose_backend(scene, T, shadow_fraction=0.02):
    """The shader unless the scene holds light it does not model, and why.

    The shader models point, directional and environment light (suns, sky, mirror) on a convex
    surface; what it leaves out is the bump's shadowing of itself. A bump of slope s can shadow
    a point only from directions less than atan(s) above the tangent plane, and about half of
    such points are in a shadow; weighting by the shading cos(n, l) turns that into a share of
    the image's light, for each light and for the environment's sky (its texels as directions,
    its suns as lights). If that share exceeds ``shadow_fraction`` (2%) anywhere, Mitsuba is
    needed. Near a sphere's terminator every bump is at risk, but there the shading is dim,
    hence the weight.
    """
    import numpy as np
    from .._scene.normal_law import scene_bump_statistics
    from .shader import light_at, trace
    if scene.height is None:
        return "shader", "shader: no bump to cast shadows"
    _, slope, _ = scene_bump_statistics(scene, T)
    hits = trace(scene, T, 1)
    n = np.stack([np.array(c) for c in hits.sp.n], -1)
    hit = np.array(hits.hit, dtype=bool)
    lights = list(scene.lights)
    worst, sources = 0.0, "light"
    if scene.environment is not None:
        from .env_lighting import lighting_of
        from .._scene.environment import latlong_directions, latlong_solid_angles
        from .._scene.scene import DirectionalLight
        light = lighting_of(scene.environment)
        lights += [DirectionalLight(direction=tuple(d), irradiance=tuple(e))
                   for d, e in zip(light.sun_directions, light.sun_irradiance)]
        sky = light.glossy_map(33).array.mean(-1)             # a coarse copy is enough for a share
        h, w = sky.shape
        dirs = latlong_directions(h, w).reshape(-1, 3) @ scene.environment.rotation.T
        weight = sky.ravel() * latlong_solid_angles(h, w).ravel()
        pick = np.flatnonzero(hit)[:: max(1, int(hit.sum()) // 2000)]      # a sample of the visible points
        cos = np.clip(n[pick] @ dirs.T, 0, None)
        at_risk = np.arcsin(np.clip(cos, 0, 1)) < np.arctan(slope)
        total = (cos * weight).sum(1)
        share = 0.5 * (cos * at_risk * weight).sum(1) / np.maximum(total, 1e-30)
        worst, sources = float(share.mean()) if len(share) else 0.0, "sky"
    for light in lights:
        l, _ = light_at(light, hits.sp.p, T)
        cos = np.sum(n * np.stack([np.array(c) for c in l], -1), -1)
        lit = hit & (cos > 0)
        if lit.any():
            c = np.clip(cos[lit], 0, 1)
            at_risk = np.arcsin(c) < np.arctan(slope)
            share = 0.5 * float(np.sum(c * at_risk) / np.sum(c))
            if share > worst:
                worst, sources = share, "light"
    if worst > shadow_fraction:
        return "mitsuba", (f"mitsuba: the bump (slope up to {slope:.3g}) shadows itself on about {100 * worst:.1f}% "
                           f"of the {sources}'s light (> {100 * shadow_fraction:g}%)")
    return "shader", (f"shader: the bump's self-shadowing touches at most about {100 * worst:.2f}% of a light's "
                      f"or the sky's light (<= {100 * shadow_fraction:g}%)")
