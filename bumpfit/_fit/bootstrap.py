"""How much of a fit is the targets' noise: a wild bootstrap (``bumpfit fit --bootstrap N``).

Photographs and path-traced targets carry noise; with no true height to score against, a user
still needs to know how far the noise alone could have moved the fit. Each draw builds new
targets from the fit's own images plus the residual each image does not share with its view
(its noise: what the view's images share, the room's light and its model's error, stays out),
each pixel's residual with a random sign (Rademacher, one sign for its three channels, which a
path tracer's noise moves together), and fits them again from the fitted height with the same
options. How far the draws land from the fit estimates the error the noise leaves (Wu 1986,
"Jackknife, bootstrap and other resampling plans in regression analysis"; the wild
bootstrap keeps each pixel's own variance). It does not see what the model gets wrong: a
shared bias, the pixel's sampling, a trap the fit fell into (README: the noise budget).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._base.errors import BumpfitError
from .metrics import height_metrics, normal_mae_deg, texel_normals


@dataclass
class Bootstrap:
    draws: list              # per draw: {"height_rel_rmse": ..., "normal_mae_deg": ...} against the fit
    height_std: np.ndarray   # (H, W) world units: the draws' spread about the fit, per texel

    def summary(self):
        def median(key):
            vals = [d[key] for d in self.draws if d[key] is not None]
            return float(np.median(vals)) if vals else None
        return {"draws": len(self.draws), "height_rel_rmse": median("height_rel_rmse"),
                "normal_mae_deg": median("normal_mae_deg"), "per_draw": self.draws,
                "note": "the fit's spread under its targets' own noise, resampled (wild bootstrap); "
                        "blind to what the model gets wrong"}


def view_groups(views, cameras, n):
    """Image indices per view: the manifest's view index, else the camera each image has."""
    views, cameras = views or [None] * n, cameras or [None] * n
    groups = {}
    for k, (v, c) in enumerate(zip(views, cameras)):
        key = v if v is not None else (None if c is None else (tuple(c.origin), tuple(c.target), tuple(c.up)))
        groups.setdefault(key, []).append(k)
    return list(groups.values())


def check_resamplable(targets):
    """The noise is told from the view's shared light by the view's other images: a view of one
    image has none to compare with."""
    groups = view_groups(targets.views, targets.cameras, len(targets.images))
    if all(len(g) < 2 for g in groups):
        raise BumpfitError("--bootstrap needs views of at least two images (the noise is what a view's images "
                           "do not share); every view here has one")
    return groups


def view_means(images, groups):
    """Per image, the mean of its view's images (the part they share)."""
    out = [None] * len(images)
    for group in groups:
        mean = sum(np.asarray(images[k], np.float64) for k in group) / len(group)
        for k in group:
            out[k] = mean
    return out


def own_residuals(targets, renders, groups):
    """Per image, target - fit less its view's mean of that (the part the view's images share),
    scaled by sqrt(K / (K - 1)) to the variance of one image's noise; zero for a lone image."""
    res = [np.asarray(t, np.float64) - np.asarray(r, np.float64) for t, r in zip(targets, renders)]
    size = {k: len(g) for g in groups for k in g}
    return [(r - m) * np.sqrt(size[k] / (size[k] - 1)) if size[k] > 1 else np.zeros_like(r)
            for k, (r, m) in enumerate(zip(res, view_means(res, groups)))]


def resampled_targets(renders, residuals, rng):
    """One draw: each image's fit plus its own residual, every pixel's with a random sign."""
    out = []
    for r, e in zip(renders, residuals):
        sign = rng.choice(np.array([-1.0, 1.0]), size=e.shape[:2] + (1,))
        out.append(np.asarray(r + sign * e, np.float32))
    return out


def bootstrap(targets, cfg, result, n, *, seed=0, progress=True, T=None):
    """``n`` wild-bootstrap refits of ``result`` (a FitResult whose renders hold every image)
    on ``targets`` (a Targets), each from the fitted height with ``cfg``."""
    from tqdm.auto import tqdm
    from .._base.backend import array_namespace
    from .driver import fit
    T = T or array_namespace()
    if any(r is None for r in result.renders):
        raise ValueError("the bootstrap needs the fit's render of every image")
    groups = check_resamplable(targets)
    residuals = own_residuals(targets.images, result.renders, groups)
    rng = np.random.default_rng(seed)
    normals_fit = texel_normals(targets.scene, result.height, cfg.normal_model, cfg.scheme, T)
    draws, heights = [], []
    for _ in tqdm(range(n), desc="bootstrap", unit="fit", disable=not progress, dynamic_ncols=True):
        drawn = fit(targets.scene, targets.lights, resampled_targets(result.renders, residuals, rng),
                    targets.height_scale, cfg, truth=None, T=T, progress=False, cameras=targets.cameras,
                    env_rotations=targets.env_rotations, start_height=result.height, render_images=[])
        h = drawn.height
        normals = texel_normals(targets.scene, h, cfg.normal_model, cfg.scheme, T)
        draws.append({"height_rel_rmse": height_metrics(h, result.height, result.observed)["height_rel_rmse"],
                      "normal_mae_deg": normal_mae_deg(normals, normals_fit, result.observed)})
        heights.append(h - h[result.observed].mean() if result.observed.any() else h)
    centre = result.height - (result.height[result.observed].mean() if result.observed.any() else 0.0)
    spread = np.sqrt(np.mean([(h - centre) ** 2 for h in heights], axis=0)) if heights else np.zeros_like(centre)
    return Bootstrap(draws=draws, height_std=spread)
