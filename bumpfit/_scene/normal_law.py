"""The tangent-plane approximation's error, derived for the sphere, and the rule that picks the
cheapest normal model for a scene.

On a sphere of radius r, n_u = p_u / r, so with k = 1 + d / r the exact tangents are
P_u = k p_u + d_u n and P_v = k p_v + d_v n, and

    P_u x P_v = k (k N + G),        G = d_u (n x p_v) + d_v (p_u x n),

while Blinn's normal is N + G. Both tilt away from n in the same direction (along G); the tilts
are tan(a_t) = s and tan(a_e) = s / k with s = |G| / |N| = |grad d| the surface slope. Hence
the error of ``tangent`` is exactly

    err = | atan(s) - atan(s / (1 + d / r)) |  ~  (|d| / r) s / (1 + s^2)   for |d| << r,

second order in the bump amplitude a (d ~ a, s ~ a k / r for k waves per radian): err ~ a^2 k / r^2.
``lecture`` flips the sign of the d_v term: its normal is N + G_u - G_v, so against ``tangent``
it errs by the angle between slopes (s_u, s_v) and (s_u, -s_v), about 2 |s_v|: first order in a.
On a flat polygon n_u = n_v = 0: k = 1 and ``tangent`` is exact.
"""

from __future__ import annotations

import math

import numpy as np


def tangent_error_rad(d_over_r, slope):
    """Exact angle between Blinn's and the exact normal on a sphere (radians). A bump deeper
    than the radius (1 + d / r <= 0) turns the surface inside out: reported as 90 degrees."""
    d_over_r, slope = np.asarray(d_over_r, float), np.asarray(slope, float)
    k = 1.0 + d_over_r
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.abs(np.arctan(slope) - np.arctan(slope / k))
    return np.where(k > 0, err, np.pi / 2)


def lecture_error_rad(slope_u, slope_v, d_over_r=0.0):
    """Angle between the lecture's normal, slopes (s_u, -s_v), and the exact one, slopes
    (s_u, s_v) / (1 + d / r) (radians). With d / r = 0 (the polygon) it is the sign flip alone:
    about 2 |s_v|."""
    su, sv, k = np.broadcast_arrays(np.asarray(slope_u, float), np.asarray(slope_v, float),
                                    1.0 + np.asarray(d_over_r, float))
    a = np.stack([su, -sv, np.ones_like(su)], -1)
    b = np.stack([su / k, sv / k, np.ones_like(su)], -1)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1))


def predicted_tangent_error_deg(amplitude, max_slope, radius):
    """Worst case of the law over a scene: |d| <= amplitude, slope <= max_slope."""
    if radius is None or math.isinf(radius):
        return 0.0
    worst = 0.0
    for d in (-amplitude, amplitude):
        k = 1.0 + d / radius
        # atan(s) - atan(s / k) peaks at s = sqrt(k): steeper slopes err less, so the scene's
        # worst case is at min(max_slope, sqrt(k)), not at its steepest texel
        s = min(max_slope, math.sqrt(k)) if k > 0 else max_slope
        worst = max(worst, float(tangent_error_rad(d / radius, s)))
    return math.degrees(worst)


def choose_normal_model(amplitude, max_slope, radius, tolerance_deg=0.1):
    """The cheapest model whose predicted error stays under the tolerance, and why.

    radius None means a flat surface (n_u = 0: tangent is exact)."""
    err = predicted_tangent_error_deg(amplitude, max_slope, radius)
    if err <= tolerance_deg:
        where = "a flat surface, where it is exact" if not radius else \
            f"amplitude {amplitude:.3g}, slope {max_slope:.3g}, radius {radius:.3g}"
        return "tangent", f"tangent: predicted error {err:.3g} deg <= {tolerance_deg} deg for {where}"
    return "exact", (f"exact: the tangent model would err by up to {err:.3g} deg (> {tolerance_deg} deg) for "
                     f"amplitude {amplitude:.3g}, slope {max_slope:.3g}, radius {radius:.3g}")


def scene_bump_statistics(scene, T, samples=200_000):
    """Max |d| and max surface slope |grad d| of a scene's height over the surface."""
    from .geometry import Sphere
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0, 1, samples), rng.uniform(0.02, 0.98, samples)
    uv = T.Array2(T.Float(u), T.Float(v))
    sp = scene.surface.point(uv, T)
    d, d_u, d_v = scene.height.eval(uv, "bicubic")
    pu = np.linalg.norm(np.stack([np.array(c) for c in sp.p_u], -1), axis=-1)
    pv = np.linalg.norm(np.stack([np.array(c) for c in sp.p_v], -1), axis=-1)
    slope = np.hypot(np.array(d_u) / np.maximum(pu, 1e-12), np.array(d_v) / np.maximum(pv, 1e-12))
    radius = scene.surface.radius if isinstance(scene.surface, Sphere) else None
    return float(np.abs(np.array(d)).max()), float(slope.max()), radius
