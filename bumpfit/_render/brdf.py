"""The reflectance both renderers share: Lambert (optionally under a dielectric coat) plus a
specular lobe, normalised Blinn-Phong or a GGX microfacet lobe, f(l, v) max(n . l, 0), for
Dr.Jit (and, for the coat's Fresnel transmittance, numpy) arrays."""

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


def coat_transmittance(mu, ior):
    """t(mu) / t(1): the coat's transmittance normalised at normal incidence, so that the albedo
    keeps its meaning there (numpy or Dr.Jit arrays)."""
    return transmittance(mu, ior) / (1.0 - schlick_f0(ior))


def coat_factor(ndl, ndv, ior):
    """The dielectric coat's diffuse factor t(n . l) t(n . v) / t(1)^2 (1 without a coat)."""
    if ior is None:
        return 1.0
    return coat_transmittance(ndl, ior) * coat_transmittance(ndv, ior)


FALLOFF_KNOTS = 9      # knots of a recovered diffuse falloff, uniform in sqrt(mu): dense at grazing


def as_knots(knots):
    """A falloff's knots as Dr.Jit values or Python floats (numpy scalars do not mix with Dr.Jit)."""
    return [k if isinstance(k, dr.ArrayBase) else float(k) for k in knots]


def _catmull_rom_cardinal(d, absolute, select, minimum):
    """The Catmull-Rom spline through a unit impulse at 0 (Keys' cubic, a = -1/2), at offset d:
    1 at 0, 0 at every other integer, C1, support (-2, 2)."""
    a = absolute(d)
    near = (1.5 * a - 2.5) * a * a + 1.0
    b = minimum(a, 2.0)                          # the outer piece is 0 at 2: clamping ends it there
    far = ((-0.5 * b + 2.5) * b - 4.0) * b + 2.0
    return select(a <= 1.0, near, far)


def falloff_basis(x, k, K, absolute=np.abs, select=np.where, minimum=np.minimum):
    """Knot k's basis function of a falloff at x = sqrt(mu) (K - 1): the Catmull-Rom cardinal
    spline (the K functions sum to 1 and reproduce lines). A C1 curve: piecewise-linear hats
    put kinks at the knots, which a fit read as rings of residual round each light's and the
    camera's direction and bent the height to explain (README). numpy by default; Dr.Jit with
    (dr.abs, dr.select, dr.minimum)."""
    cardinal = lambda d: _catmull_rom_cardinal(d, absolute, select, minimum)
    b = cardinal(x - k)
    if k in (0, 1, K - 2, K - 1):
        below, above = cardinal(x + 1.0), cardinal(x - K)
        # the knots beyond the ends extrapolated linearly (2 t_0 - t_1, 2 t_{K-1} - t_{K-2}): the
        # end slopes are the end secants, as the hats had them, and lines are reproduced exactly
        b = b + {0: 2.0 * below, 1: -1.0 * below, K - 2: -1.0 * above, K - 1: 2.0 * above}[k]
    return b


def falloff_curve(mu, knots):
    """A diffuse term's angular falloff t(mu) through ``knots`` (t at sqrt(mu) = k / (K - 1),
    k = 0..K-1), C1 between them (falloff_basis), as a sum of basis functions so that its
    gradient with respect to each knot is a reduction, not a scatter into K slots shared by
    every lane."""
    knots = as_knots(knots)
    K = len(knots)
    # clipped off 0: sqrt's derivative there is infinite, and a clamped cosine's zero times it a NaN
    x = dr.sqrt(dr.clip(mu, 1e-12, 1.0)) * (K - 1)
    t = 0.0
    for k, w in enumerate(knots):
        t = t + w * falloff_basis(x, k, K, dr.abs, dr.select, dr.minimum)
    return t


def ggx_alpha(shininess):
    """The GGX roughness whose lobe is as wide as Blinn-Phong's of exponent e: alpha^2 = 2 / (e + 2)."""
    return dr.sqrt(2.0 / (shininess + 2.0)) if isinstance(shininess, dr.ArrayBase) else math.sqrt(2.0 / (shininess + 2.0))


def schlick_f0(ior):
    """Normal-incidence reflectance of a dielectric of index ``ior`` (None: 1.5, plastic's)."""
    n = 1.5 if ior is None else ior
    return ((n - 1.0) / (n + 1.0)) ** 2


def smith_g1_over_cos(mu, alpha2):
    """G1(mu) / mu for GGX (Smith, height-uncorrelated): 2 / (mu + sqrt(alpha^2 + (1 - alpha^2) mu^2)),
    finite at grazing mu -> 0, where G1 / mu would divide by zero."""
    return 2.0 / (mu + dr.sqrt(alpha2 + (1.0 - alpha2) * mu * mu))


def ggx_lobe_cos(ndl, ndv, ndh, vdh, shininess, ior):
    """The GGX microfacet lobe (per unit ks) times n . l: F D G / (4 n . v), with the exact
    dielectric Fresnel at h . v, the GGX distribution and Smith's separable shadowing-masking; the form of
    Mitsuba's roughplastic specular, alpha from the lobe width (ggx_alpha)."""
    a2 = 2.0 / (shininess + 2.0)
    fresnel = 1.0 - transmittance(vdh, 1.5 if ior is None else ior)     # exact, unpolarised
    q = ndh * ndh * (a2 - 1.0) + 1.0
    D = a2 / (math.pi * dr.maximum(q * q, 1e-20))
    # G1(l) G1(v) / (4 n . v)  =  (G1(l) / n . l) (G1(v) / n . v) n . l / 4: finite as n . v -> 0
    G = smith_g1_over_cos(ndl, a2) * smith_g1_over_cos(ndv, a2) * ndl
    return fresnel * D * G * 0.25


def brdf_cos_parts(normal, l, v, ks, shininess: float, ior=None, lobe="phong", falloff=None):
    """The two parts of f(l, v) max(n . l, 0): the diffuse term per unit albedo (Lambert,
    optionally under a dielectric coat or with a recovered separable falloff t(n . l) t(n . v),
    see Material) and the specular lobe about the unit normal (normalised Blinn-Phong, or GGX:
    ggx_lobe_cos). Apart, so that a fit can solve for a constant albedo in closed form."""
    ndl = dr.fmax(dr.dot(normal, l), 0.0)
    diffuse = ndl / math.pi
    if falloff is not None:
        diffuse = diffuse * falloff_curve(ndl, falloff) * falloff_curve(dr.fmax(dr.dot(normal, v), 0.0), falloff)
    elif ior is not None:
        diffuse = diffuse * coat_factor(ndl, dr.fmax(dr.dot(normal, v), 0.0), ior)
    spec = 0.0
    if isinstance(ks, dr.ArrayBase) or ks:
        h = l + v
        h = h * dr.rsqrt(dr.maximum(dr.squared_norm(h), 1e-20))   # l = -v gives h = 0: no NaN
        ndh = dr.fmax(dr.dot(normal, h), 0.0)
        if lobe == "ggx":
            spec = ks * ggx_lobe_cos(ndl, dr.fmax(dr.dot(normal, v), 0.0), ndh, dr.fmax(dr.dot(v, h), 0.0),
                                     shininess, ior)
        else:
            spec = ks * (shininess + 8) / (8 * math.pi) * dr.power(ndh, shininess) * ndl
        spec = dr.select(dr.dot(normal, v) > 0, spec, 0.0)
    return diffuse, spec


def brdf_cos(normal, l, v, albedo, ks: float, shininess: float, ior=None, lobe="phong", falloff=None):
    """f(l, v) max(n . l, 0): albedo times the diffuse part plus the specular lobe (brdf_cos_parts)."""
    diffuse, spec = brdf_cos_parts(normal, l, v, ks, shininess, ior, lobe, falloff)
    return albedo * diffuse + spec
