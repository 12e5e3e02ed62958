"""How far a fitted height is from the truth: gauge-aligned height error and normal error."""

from __future__ import annotations

import numpy as np

from .._scene.height import HeightField
from .._scene.normals import angular_errors_deg, perturbed_normal


def gauge_aligned(fit_world, true_world, mask):
    """(fit - truth with its mean over ``mask`` removed, the truth's spread over ``mask``): the
    height's offset is invisible to the images, so every height error is measured this way."""
    diff = fit_world - true_world
    if not mask.any():
        return diff, 0.0
    return diff - diff[mask].mean(), float(true_world[mask].std())


def height_metrics(fit_world, true_world, observed, normal_fn=None):
    """height_rel_rmse and the gauge-aligned error map over observed texels."""
    if not observed.any():
        return {"height_rel_rmse": None, "observed_fraction": 0.0}
    diff, spread = gauge_aligned(fit_world, true_world, observed)
    rel = float(np.sqrt(np.mean(diff[observed] ** 2)) / spread) if spread > 0 else None
    return {"height_rel_rmse": rel, "observed_fraction": float(observed.mean())}


def height_error_by_scale(fit_world, true_world, observed, sigma_texels=4.0, wrap_u=True):
    """The gauge-aligned height error split into its long wavelengths (a Gaussian low-pass of
    ``sigma_texels``) and the rest, each as RMSE over the observed texels / the truth's spread
    (the two add in quadrature to about the total). Shading sees the height through its slope,
    so the longest wavelengths are what the images pin least: this says where an error sits."""
    from scipy.ndimage import gaussian_filter
    if not observed.any():
        return None
    diff, spread = gauge_aligned(fit_world, true_world, observed)
    if not spread > 0:
        return None
    w = observed.astype(np.float64)
    mode = ("nearest", "wrap") if wrap_u else "nearest"      # a lat-long map wraps in longitude
    # a masked low-pass: the error and the mask blurred alike, so unobserved texels add nothing
    low = gaussian_filter(diff * w, sigma_texels, mode=mode) / np.maximum(gaussian_filter(w, sigma_texels, mode=mode), 1e-6)
    rms = lambda a: float(np.sqrt(np.mean(a[observed] ** 2)) / spread)
    return {"sigma_texels": float(sigma_texels), "lowpass": rms(low), "rest": rms(diff - low)}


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


LATITUDE_BANDS = ((90, 70), (70, 45), (45, 15), (15, -15), (-15, -45), (-45, -70), (-70, -90))


def texel_latitudes(H):
    """Latitude (degrees) of each row of an H-row lat-long map, row 0 at the pole +90."""
    return 90.0 - 180.0 * (np.arange(H) + 0.5) / H


def polar_caps(shape, cap_deg):
    """(H, W) bool: the lat-long texels within ``cap_deg`` of either pole."""
    H, W = shape
    return np.repeat((np.abs(texel_latitudes(H)) > 90.0 - cap_deg)[:, None], W, 1)


def latitude_table(fit_world, true_world, observed, fit_normals, true_normals, bands=LATITUDE_BANDS,
                   reference=None):
    """The error by latitude band of a lat-long map (row 0 at the pole +90), over the observed
    texels of each band: how much of the band is observed, its height RMSE relative to the
    spread over the ``reference`` texels (default: all observed) after the gauge offset taken
    there, its mean normal error. Pass the headline's texels as the reference so that the
    bands and the headline share one offset and one spread. The caps beyond 70 degrees are
    where the map is singular (p_u -> 0) and texels shrink."""
    lat = texel_latitudes(observed.shape[0])
    diff, spread = gauge_aligned(fit_world, true_world, observed if reference is None else reference)
    err = angular_errors_deg(fit_normals, true_normals)
    rows = []
    for hi, lo in bands:
        in_band = ((lat <= hi) & (lat > lo))[:, None] & np.ones_like(observed)
        m = in_band & observed
        rows.append({"band_deg": f"{hi} to {lo}", "texels": int(in_band.sum()),
                     "observed_fraction": float(m.sum() / max(in_band.sum(), 1)),
                     "height_rel_rmse": float(np.sqrt(np.mean(diff[m] ** 2)) / spread) if m.any() and spread > 0 else None,
                     "normal_mae_deg": float(err[m].mean()) if m.any() else None})
    return rows
