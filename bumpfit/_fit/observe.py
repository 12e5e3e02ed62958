"""Which texels the targets actually constrain.

A texel is *observed* when the camera sees it with a real footprint (enough sub-pixel samples,
not at grazing view) and at least ``min_lights`` lights shine on it well enough (n . l above a
threshold, for the unbumped normal). Texels the circling light only grazes, or the camera
never sees, are regularised by the prior and excluded from every metric; the observed fraction
is always reported beside the error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._render.shader import light_at


@dataclass
class ObservePolicy:
    min_footprint_px: float = 0.5     # pixel area per texel, summed over its samples
    min_cos_view: float = 0.3          # n . v
    min_cos_light: float = 0.2         # n . l for a light to count
    min_lights: int = 2                # lights needed: two slopes need two shading equations


def distinct_lights(lights, min_angle_deg: float = 1.0):
    """Lights whose directions (seen from the origin) differ by at least ``min_angle_deg``."""
    from .._scene.scene import PointLight
    kept, dirs = [], []
    for light in lights:
        v = np.asarray(light.position if isinstance(light, PointLight) else light.direction, float)
        v = v / max(np.linalg.norm(v), 1e-30)
        if all(np.degrees(np.arccos(np.clip(v @ w, -1, 1))) >= min_angle_deg for w in dirs):
            kept.append(light)
            dirs.append(v)
    return kept


def observed_mask(hits, lights, shape, wrap_u=True, policy: ObservePolicy | None = None, T=None,
                  with_coverage=False):
    """(H, W) bool mask of observed texels and per-texel footprint (pixels); with
    ``with_coverage`` also the (H, W) count of lights that light each texel seen with a
    footprint (the view's share of the coverage map)."""
    policy = policy or ObservePolicy()
    sp = hits.sp
    n = np.stack([np.array(c) for c in sp.n], -1)
    v = -np.stack([np.array(c) for c in hits.d], -1)
    hit = np.array(hits.hit, dtype=bool)
    cos_view = np.sum(n * v, -1)
    good = hit & (cos_view >= policy.min_cos_view)
    lit_count = np.zeros(hit.shape)
    for light in distinct_lights(lights):       # a repeated light adds no second equation
        l, _ = light_at(light, sp.p, T)
        l = np.stack([np.array(c) for c in l], -1)
        lit_count += np.sum(n * l, -1) >= policy.min_cos_light
    H, W = shape
    uv = np.stack([np.array(c) for c in sp.uv], -1)
    j = np.clip((uv[:, 0] * W).astype(int), 0, W - 1)
    i = np.clip((uv[:, 1] * H).astype(int), 0, H - 1)
    idx = i * W + j
    per_sample_px = 1.0 / hits.supersample ** 2
    footprint = np.bincount(idx[good], minlength=H * W) * per_sample_px
    lit_sum = np.bincount(idx[good], weights=lit_count[good], minlength=H * W)
    samples = np.bincount(idx[good], minlength=H * W)
    mean_lit = np.where(samples > 0, lit_sum / np.maximum(samples, 1), 0)
    mask = (footprint >= policy.min_footprint_px) & (mean_lit >= policy.min_lights)
    if with_coverage:
        coverage = np.where(footprint >= policy.min_footprint_px, np.round(mean_lit), 0).astype(int)
        return mask.reshape(H, W), footprint.reshape(H, W), coverage.reshape(H, W)
    return mask.reshape(H, W), footprint.reshape(H, W)
