"""Perturbed normals of the displaced surface p' = p + d n.

With P_u = p_u + d_u n + d n_u and P_v = p_v + d_v n + d n_v the exact normal is P_u x P_v.
Dropping the d n_u, d n_v terms (Blinn's tangent-plane approximation) and expanding:

    (p_u + d_u n) x (p_v + d_v n) = p_u x p_v + d_u (n x p_v) + d_v (p_u x n)      [n x n = 0]
                                  = N + d_u (n x p_v) - d_v (n x p_u)

The lecture prints ``N + d_u (n x p_v) + d_v (n x p_u)``: its second term has the wrong sign,
kept here as the ``lecture`` model so that the error can be measured. ``s`` (the surface's
orientation) makes every model point outwards.
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from .._base.errors import BumpfitError

MODELS = ("exact", "tangent", "lecture")

# Below this squared length (relative to |p_u||p_v|) the perturbed normal is degenerate, e.g. at
# a sphere pole where p_u = 0; the unperturbed normal is used there instead.
_DEGENERATE = 1e-12
_POLE = 1e-8           # |p_u|^2 / |p_v|^2 below this counts as the pole (theta < ~5e-5 rad)


def angular_errors_deg(a, b):
    """Angles between rows of two numpy (..., 3) arrays, in degrees, via atan2(|a x b|, a . b):
    arccos loses half the digits near zero, and the ratio makes lengths irrelevant."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1)))


def unnormalized_normal(model: str, sp, d, d_u, d_v, orientation: float):
    """The perturbed normal before normalisation, in world space."""
    n, p_u, p_v = sp.n, sp.p_u, sp.p_v
    if model == "exact":
        P_u = p_u + d_u * n + d * sp.n_u                  # exact tangents of p + d n
        P_v = p_v + d_v * n + d * sp.n_v
        return orientation * dr.cross(P_u, P_v)
    N = orientation * dr.cross(p_u, p_v)                  # unperturbed, outward, |N| = |p_u x p_v|
    if model == "tangent":                                # Blinn, correctly signed
        return N + orientation * (d_u * dr.cross(n, p_v) - d_v * dr.cross(n, p_u))
    if model == "lecture":                                # as printed: + d_v (n x p_u)
        return N + orientation * (d_u * dr.cross(n, p_v) + d_v * dr.cross(n, p_u))
    raise BumpfitError(f"unknown normal model {model!r}; choose from {', '.join(MODELS)}")


def perturbed_normal(model: str, sp, d, d_u, d_v, orientation: float, normalizer=None):
    """Unit perturbed normal and a mask of points where it is not on n's side (n' . n <= 0;
    the tangent-plane models only tilt within the hemisphere, so this flags numerical trouble).

    normalizer: None for exact normalisation, or a :class:`NormalizationCubeMap` (the lecture's
    lookup table). Degenerate points (poles) fall back to the unperturbed normal.
    """
    # At a pole p_u -> 0 while a sampled height's d_u need not (row 0 of a lat-long grid spans
    # every phi), so d_u n would tip the normal into the tangent plane. The u-derivative means
    # nothing there: drop it within float precision of the pole, leaving a degenerate normal
    # that falls back to n below.
    at_pole = dr.squared_norm(sp.p_u) < _POLE * dr.squared_norm(sp.p_v)
    d_u = dr.select(at_pole, 0.0, d_u)
    raw = unnormalized_normal(model, sp, d, d_u, d_v, orientation)
    # Divide by the largest component before squaring: float32 squares overflow beyond ~1e19
    # and underflow below ~1e-19, and normalisation does not care about scale. A non-finite
    # component (an overflowed height) or a (numerically) zero vector falls back to n.
    big = dr.maximum(dr.maximum(dr.abs(raw.x), dr.abs(raw.y)), dr.abs(raw.z))
    ref_len2 = dr.squared_norm(dr.cross(sp.p_u, sp.p_v))
    degenerate = ~dr.isfinite(big) | ~(big * big > _DEGENERATE * (ref_len2 + 1e-20))
    scaled = raw / dr.select(degenerate, 1.0, big)
    if normalizer is None:
        unit = scaled * dr.rsqrt(dr.select(degenerate, 1.0, dr.squared_norm(scaled)))
    else:
        unit = normalizer.lookup(dr.select(degenerate, sp.n, scaled))
    unit = dr.select(degenerate, sp.n, unit)
    flipped = dr.dot(unit, sp.n) <= 0
    return unit, flipped
