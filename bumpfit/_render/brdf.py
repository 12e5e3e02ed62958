"""The reflectance both renderers share: Lambert (optionally under a dielectric coat) plus a
normalised Blinn-Phong lobe, f(l, v) max(n . l, 0), for Dr.Jit (and, for the coat's Fresnel
transmittance, numpy) arrays."""

from __future__ import annotations

import math

import drjit as dr
import numpy as np


def transmittance(mu, ior):
    """t(mu) = 1 - F(mu): the unpolarised Fresnel transmittance into a smooth dielectric of
    index ``ior`` at incidence cosine mu (numpy or Dr.Jit arrays)."""
    if isinstance(mu, dr.ArrayBase) or isinstance(ior, dr.ArrayBase):
        c, sqrt = dr.clip(mu, 1e-6, 1.0), dr.safe_sqrt
    else:
        c, sqrt = np.clip(mu, 1e-6, 1.0), (lambda x: np.sqrt(np.maximum(x, 0.0)))
    sin_t = sqrt(1.0 - c * c) / ior
    cos_t = sqrt(1.0 - sin_t * sin_t)
    rs = (c - ior * cos_t) / (c + ior * cos_t)
    rp = (ior * c - cos_t) / (ior * c + cos_t)
    return 1.0 - 0.5 * (rs * rs + rp * rp)


def coat_factor(ndl, ndv, ior):
    """The dielectric coat's diffuse factor t(n . l) t(n . v) / t(1)^2 (1 without a coat)."""
    if ior is None:
        return 1.0
    t1 = 1.0 - ((ior - 1.0) / (ior + 1.0)) ** 2
    return transmittance(ndl, ior) * transmittance(ndv, ior) / (t1 * t1)


def brdf_cos(normal, l, v, albedo, ks: float, shininess: float, ior=None):
    """f(l, v) max(n . l, 0) for Lambert (optionally under a dielectric coat, see Material) +
    normalised Blinn-Phong about the unit normal."""
    ndl = dr.fmax(dr.dot(normal, l), 0.0)
    value = albedo * (ndl / math.pi)
    if ior is not None:
        value = value * coat_factor(ndl, dr.fmax(dr.dot(normal, v), 0.0), ior)
    if isinstance(ks, dr.ArrayBase) or ks:
        h = l + v
        h = h * dr.rsqrt(dr.maximum(dr.squared_norm(h), 1e-20))   # l = -v gives h = 0: no NaN
        ndh = dr.fmax(dr.dot(normal, h), 0.0)
        spec = ks * (shininess + 8) / (8 * math.pi) * dr.power(ndh, shininess) * ndl
        value += dr.select(dr.dot(normal, v) > 0, spec, 0.0)
    return value
