"""One front door to both renderers, returning numpy images."""

from __future__ import annotations

import math

from ._errors import BumpfitError


def make_normalizer(spec: str):
    """'exact' -> None (normalize); 'cubemap:RES' or 'cubemap-bilinear:RES' -> a lookup table."""
    from ._cubemap import NormalizationCubeMap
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
        from ._shader import render, to_numpy
        ss = max(1, math.ceil(math.sqrt(spp)))
        imgs = render(scene, normal_model=normal_model, scheme=scheme, supersample=ss,
                      normalizer=make_normalizer(normalization))
        # the environment term is inside every per-light image: count it once
        total = to_numpy(imgs[0], scene.camera)
        if len(imgs) > 1:
            env_only = 0
            if scene.environment is not None:
                env_only = to_numpy(render(scene, normal_model=normal_model, scheme=scheme, supersample=ss,
                                           normalizer=make_normalizer(normalization), lights=[])[0], scene.camera)
            total = sum(to_numpy(i, scene.camera) for i in imgs) - (len(imgs) - 1) * env_only
        return total.astype(np.float32)
    if backend == "mitsuba":
        import mitsuba as mi
        from ._mitsuba import scene_dict
        if normalization not in (None, "exact"):
            raise BumpfitError("normalization cube maps are a shader feature; use --backend shader")
        integ = integrator or ("path" if scene.environment is not None else "direct")
        img = mi.render(mi.load_dict(scene_dict(scene, normal_model, scheme, integ)), spp=spp, seed=seed)
        return np.array(img, dtype=np.float32)[..., :3]
    raise BumpfitError(f"unknown backend {backend!r}; choose shader or mitsuba")
