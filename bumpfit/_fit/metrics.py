"""How far a fitted height is from the truth: gauge-aligned height error and normal error."""

from __future__ import annotations

import numpy as np

from .._scene.height import HeightField
from .._scene.normals import angular_errors_deg, perturbed_normal


def height_metrics(fit_world, true_world, observed, normal_fn=None):
    """height_rel_rmse and the gauge-aligned error map over observed texels."""
    if not observed.any():
        return {"height_rel_rmse": None, "observed_fraction": 0.0}
    diff = fit_world - true_world
    diff = diff - diff[observed].mean()
    spread = true_world[observed].std()
    rel = float(np.sqrt(np.mean(diff[observed] ** 2)) / spread) if spread > 0 else None
    return {"height_rel_rmse": rel, "observed_fraction": float(observed.mean())}


def texel_normals(scene, height_world, model, scheme, T):
    """Perturbed unit normals at texel centres, (H, W, 3)."""
    H, W = height_world.shape
    v, u = np.meshgrid((np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W, indexing="ij")
    uv = T.Array2(T.Float(u.ravel()), T.Float(v.ravel()))
    sp = scene.surface.point(uv, T)
    hf = HeightField(np.asarray(height_world, np.float64), wrap_u=scene.surface.wrap_u, T=T)
    n, _ = perturbed_normal(model, sp, *hf.eval(uv, scheme), scene.surface.orientation)
    return np.stack([np.array(c) for c in n], -1).reshape(H, W, 3)


def normal_mae_deg(a, b, mask):
    if not mask.any():
        return None
    return float(angular_errors_deg(a, b)[mask].mean())
