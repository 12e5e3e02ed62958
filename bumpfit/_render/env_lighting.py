"""Deterministic image-based lighting: what an environment map delivers to a point of a convex
surface with a perturbed normal n', as a path tracer with direct lighting sees it.

The map is split once, on the host, into
* **suns**: compact regions holding a large share of the map's power (a sun, a small lamp) are
  taken out as directional lights: their irradiance vector sum(L - background) dOmega w gives
  exact Lambert shading for any normal more than the source's radius above the horizon, and
  the Blinn-Phong highlight of a point source; they are shaded like any other light (with the
  base surface's attached shadow, which is how the sphere blocks them);
* the **sky** (the rest, with the suns' texels filled from their surroundings), whose
  - diffuse irradiance E(n') is the clamped-cosine convolution in spherical harmonics up to
    band ``sh_order`` (band 2: Ramamoorthi and Hanrahan's 9 coefficients), a polynomial in n',
    so its gradient is exact and cheap; the sky below the geometric tangent plane, which the
    sphere itself blocks, is not removed from E (a lune of width equal to the bump's tilt:
    measured in README);
  - glossy reflection (normalised Blinn-Phong about n'): ``prefiltered`` convolves the sky once
    with a normalised Phong lobe (cos^e'(R . w), e' = e / 4, the Blinn-Phong lobe's width in
    directions at normal incidence), in spherical harmonics up to band 48, at octave steps of
    e' and linear in log e' between them, read at the lobe's dominant direction (the mirror
    direction R leaned towards n' as the lobe widens) and weighted by the lobe's directional
    albedo A(e, n' . v) (a table integrated once): exact for a constant sky, smooth in n' and
    e, one trilinear lookup. With ``glossy_kernel="ggx"`` the stack is convolved with the GGX
    lobe of the same alpha instead (D of the half angle, ggx_bands): its long tails carry a
    bright window's light far from its mirror image, which a Phong stack misses (tests/test_ggx.py;
    README: it did not help the demo's fits). ``sampled`` (the default) draws ``glossy_samples`` half vectors
    from the lobe, each reading that stack a little sharper than the lobe; ``quadrature``
    averages half vectors drawn from the lobe (a rank-1 lattice shared by a pixel's
    sub-samples) over a box-filtered sky: it follows the lobe's true shape at oblique views
    and its horizon cut, but a sharp HDR sky needs many directions (README);
* the **mirror** term kr env(reflect(-v, n')) reads the full map, suns included.

Everything evaluated per point is Dr.Jit arithmetic and gathers, differentiable with respect to
the normal (hence the height), albedo, ks, shininess and the environment's scale.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import drjit as dr
import numpy as np

from .._base.backend import lerp, opaque3
from .._base.errors import BumpfitError
from .._scene.environment import (LatLongEnvironment, latlong_angles, latlong_bilinear, latlong_directions,
                                 latlong_solid_angles)
from .._scene.scene import DirectionalLight
from .brdf import FALLOFF_KNOTS, as_knots, coat_transmittance, falloff_basis, smith_g1_over_cos, transmittance

LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
GLOSSY_MODELS = ("prefiltered", "sampled", "quadrature")
GLOSSY_KERNELS = ("phong", "ggx")
PHONG_LEVELS = tuple(2.0 ** k for k in range(9))      # e' = 1 ... 256 (Blinn-Phong e = 4 ... 1024)
PREFILTER_BAND = 48                                    # spherical-harmonic bands of the prefiltered sky
PREFILTER_ROWS = 65                                    # the prefiltered maps: 65 x 128 texels


@dataclass(frozen=True)
class EnvLightingOptions:
    sh_order: int = 8              # diffuse sky: spherical-harmonic bands 0..sh_order (2 = RH01's 9)
    glossy: str = "sampled"        # the sky's glossy lobe: prefiltered | sampled | quadrature
    glossy_samples: int = 12       # sampled, quadrature: directions per sample
    glossy_kernel: str = "phong"   # prefiltered: the stack's lobe shape, phong | ggx (a GGX lobe's long tails)
    read_blur: float = 3.0         # sampled: it reads the sky prefiltered at e' = read_blur * e (>= 1)
    glossy_rows: int = 0           # quadrature: rows of the box-filtered sky it reads (0: 64)
    pixel_shift: bool = False      # quadrature: shift the pattern per pixel (noise-like error) or not (smooth in n')
    extract_suns: bool = True      # take compact bright regions out as directional lights
    sun_share: float = 0.02        # ... holding at least this share of the map's power
    sun_radius_deg: float = 6.0    # ... within this angle of their centre

    def key(self):
        return astuple(self)

    def validate(self):
        if not 0 <= self.sh_order <= 8:
            raise BumpfitError(f"sh_order must be between 0 and 8, got {self.sh_order}")
        if self.glossy_samples < 1:
            raise BumpfitError("glossy_samples must be at least 1")
        if not self.read_blur >= 1.0:
            raise BumpfitError(f"read_blur must be at least 1 (the read's blur narrower than the lobe), got {self.read_blur}")
        if self.glossy_kernel not in GLOSSY_KERNELS:
            raise BumpfitError(f"unknown glossy kernel {self.glossy_kernel!r}; choose from {', '.join(GLOSSY_KERNELS)}")
        if self.glossy not in GLOSSY_MODELS:
            raise BumpfitError(f"unknown glossy model {self.glossy!r}; choose from {', '.join(GLOSSY_MODELS)}")
        return self


# --- real spherical harmonics, written for numpy arrays and Dr.Jit arrays alike -----------------

def sh_basis(x, y, z, order):
    """Real orthonormal spherical harmonics Y_lm(x, y, z) for l <= order, in the order
    (l, m) = (0, 0), (1, -1), (1, 0), (1, 1), (2, -2), ... Polynomials in the unit vector, so the
    same code runs on numpy arrays and on Dr.Jit arrays (and differentiates)."""
    # (x + i y)^m as (re, im) pairs
    cs = [(1.0, 0.0)]
    for m in range(1, order + 1):
        re, im = cs[-1]
        cs.append((re * x - im * y, re * y + im * x))
    out = {}
    for m in range(order + 1):
        # P~_l^m(z) = P_l^m(z) / (1 - z^2)^(m/2), by the standard recurrence in l
        pmm = (-1.0) ** m * math.prod(range(1, 2 * m, 2))
        p_prev, p = None, pmm * (z * 0 + 1.0)
        for l in range(m, order + 1):
            if l == m + 1:
                p_prev, p = p, z * (2 * m + 1) * pmm
            elif l > m + 1:
                p_prev, p = p, ((2 * l - 1) * z * p - (l + m - 1) * p_prev) / (l - m)
            k = math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - m) / math.factorial(l + m))
            if m == 0:
                out[(l, 0)] = k * p
            else:
                out[(l, m)] = math.sqrt(2) * k * p * cs[m][0]
                out[(l, -m)] = math.sqrt(2) * k * p * cs[m][1]
    return [out[(l, m)] for l in range(order + 1) for m in range(-l, l + 1)]


def clamped_cosine_band(l: int) -> float:
    """A_l of the clamped cosine max(cos, 0): E = sum_l A_l sum_m L_lm Y_lm (Ramamoorthi and
    Hanrahan 2001, eq. 8): pi, 2 pi / 3, then 0 for odd l and
    2 pi (-1)^(l/2 - 1) / ((l + 2)(l - 1)) * l! / (2^l ((l/2)!)^2) for even l."""
    if l == 0:
        return math.pi
    if l == 1:
        return 2 * math.pi / 3
    if l % 2:
        return 0.0
    return 2 * math.pi * (-1) ** (l // 2 - 1) / ((l + 2) * (l - 1)) * math.factorial(l) / (
        2 ** l * math.factorial(l // 2) ** 2)


def sh_project(radiance, directions, solid_angles, order, chunk=4096):
    """(n_coefficients, 3) coefficients of an (H, W, 3) map on its texel directions."""
    d = directions.reshape(-1, 3)
    w = radiance.reshape(-1, 3) * solid_angles.reshape(-1, 1)                 # P, 3
    out = np.zeros(((order + 1) ** 2, 3))
    for a in range(0, len(d), chunk):
        basis = np.stack(sh_basis(d[a:a + chunk, 0], d[a:a + chunk, 1], d[a:a + chunk, 2], order), 0)   # K, chunk
        out += basis @ w[a:a + chunk]
    return out


def latlong_sample_np(radiance, dirs):
    """Bilinear lookup of an (H, W, 3) lat-long map (Mitsuba's layout) at (N, 3) directions."""
    H, W = radiance.shape[:2]
    d = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
    u = (np.arctan2(d[:, 0], -d[:, 2]) / (2 * np.pi)) % 1.0
    v = np.arccos(np.clip(d[:, 1], -1, 1)) / np.pi
    x, y = u * W - 0.5, v * (H - 1)
    x0, y0 = np.floor(x).astype(int), np.minimum(np.floor(y).astype(int), H - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    g = lambda i, j: radiance[i, j % W]
    top = g(y0, x0) * (1 - fx) + g(y0, x0 + 1) * fx
    bot = g(y0 + 1, x0) * (1 - fx) + g(y0 + 1, x0 + 1) * fx
    return top * (1 - fy) + bot * fy


# The prefiltered sky's projection and reconstruction run in the basis about the map's own polar
# axis (y), where the Gauss-Legendre rule and the lat-long grid are both products of a polar and
# an azimuthal set: each is then a sum over the azimuth and one over the rows, not ~2,400 basis
# functions at every point (order 48, measured here: the 76,832 nodes 1.5 -> 0.06 s a map, the
# 8,320 outputs 0.25 -> 0.05 s; equal to 4e-15). That basis is sh_basis with its axes relabelled (z -> the map's
# y, x + i y -> x + i z), a reflection of sh_basis's own: each band l spans the same functions,
# so a zonal filter (a factor per band) gives the same map in either (tests/test_environment.py).

def _y_axis_terms(order):
    """Per coefficient of the y-polar basis, in sh_basis's order: its slot among the azimuthal
    factors cos(m psi), m = 0..order, then sin(m psi), m = 1..order (psi about the map's y axis,
    atan2(z, x)), and the polar factor's index, that of (l, |m|)."""
    slot, polar = [], []
    for l in range(order + 1):
        for m in range(-l, l + 1):
            slot.append(m if m >= 0 else order - m)
            polar.append(l * l + l + abs(m))
    return np.asarray(slot), np.asarray(polar)


def _y_axis_polar(mu, order):
    """(K, len(mu)): the polar factors of the y-polar basis at mu = y, sh_basis read at psi = 0
    (where every sine term vanishes and every cosine term is its polar factor), taken for the
    sine terms from their cosine partners."""
    st = np.sqrt(np.clip(1.0 - mu * mu, 0.0, None))
    at_zero = np.stack(sh_basis(st, np.zeros_like(mu), mu, order), 0)
    return at_zero[_y_axis_terms(order)[1]]


def _azimuthal(psi, order):
    """(2 order + 1, len(psi)): cos(m psi) for m = 0..order, then sin(m psi) for m = 1..order."""
    m = np.arange(order + 1)[:, None]
    return np.concatenate([np.cos(m * psi), np.sin(m[1:] * psi)])


def sh_project_latlong(radiance, order, oversample=2):
    """Coefficients up to ``order`` in the basis about the map's y axis (see above) by a
    Gauss-Legendre rule in cos(theta) x uniform phi: exact for band-limited maps (the texel rule
    is not, and leaks a constant map into high bands). The rule has ``oversample`` times the
    nodes that degree needs, so a map's content above the band aliases less into it; the map is
    box-filtered to the rule's resolution, then sampled bilinearly at the nodes."""
    n_theta = oversample * (2 * order + 2)
    mu, w = np.polynomial.legendre.leggauss(n_theta)
    n_phi = 2 * n_theta
    phi = 2 * np.pi * (np.arange(n_phi) + 0.5) / n_phi
    st = np.sqrt(1 - mu * mu)
    # directions in the map's convention: y up, phi measured from -z towards +x
    d = np.stack(np.broadcast_arrays(st[:, None] * np.sin(phi)[None], mu[:, None], -st[:, None] * np.cos(phi)[None]), -1)
    src = downsample_latlong(radiance, n_theta + 1) if radiance.shape[0] > n_theta + 1 else radiance
    values = latlong_sample_np(src, d.reshape(-1, 3)).reshape(n_theta, n_phi, -1)
    # psi = atan2(z, x) = phi - pi / 2 on these nodes
    per_row = np.tensordot(values, _azimuthal(phi - np.pi / 2, order), axes=(1, 1)).transpose(0, 2, 1) * (2 * np.pi / n_phi)
    slot, _ = _y_axis_terms(order)
    polar = _y_axis_polar(mu, order) * w                                        # K, n_theta
    return np.einsum("ki,ikc->kc", polar, per_row[:, slot])


def sh_reconstruct_latlong(coeffs, rows, cols, order):
    """The map sum_lm c_lm Y_lm on the (rows, cols) lat-long grid of latlong_directions, for
    (n_coefficients, C) coefficients in the basis about the map's y axis: (rows, cols, C)."""
    theta, phi = latlong_angles(rows, cols)
    slot, _ = _y_axis_terms(order)
    polar = _y_axis_polar(np.cos(theta), order)                                # K, rows
    to_slot = np.zeros((2 * order + 1, len(slot)))
    to_slot[slot, np.arange(len(slot))] = 1.0
    per_slot = to_slot @ (polar[:, :, None] * coeffs[:, None, :]).reshape(len(slot), -1)    # S, rows * C
    per_slot = per_slot.reshape(-1, rows, coeffs.shape[1])
    return np.tensordot(per_slot, _azimuthal(phi - np.pi / 2, order), axes=(0, 0)).transpose(0, 2, 1)


def legendre_rows(mu, order: int) -> np.ndarray:
    """(order + 1, len(mu)): the Legendre polynomials P_0..P_order at mu, by Bonnet's recurrence."""
    P = [np.ones_like(mu), mu]
    for l in range(2, order + 1):
        P.append(((2 * l - 1) * mu * P[-1] - (l - 1) * P[-2]) / l)
    return np.stack(P[:order + 1])


def phong_bands(order: int, exponents) -> np.ndarray:
    """Funk-Hecke factors of normalised Phong lobes (e + 1) / 2pi max(mu, 0)^e, (order + 1,
    len(exponents)): lambda_l = (e + 1) int_0^1 mu^e P_l(mu) d mu (1 for l = 0), by a 256-point
    Gauss-Legendre rule on [0, 1] with P_l from Bonnet's recurrence."""
    x, w = np.polynomial.legendre.leggauss(256)
    mu, w = 0.5 * (x + 1), 0.5 * w
    P = legendre_rows(mu, order)                                            # L+1, n
    e = np.asarray(exponents, float)
    return (P * w) @ (mu[:, None] ** e[None]) * (e + 1)[None]


def ggx_bands(order: int, exponents) -> np.ndarray:
    """Funk-Hecke factors (order + 1, len(exponents)) of the GGX lobe seen from the normal, in
    place of phong_bands' Phong lobe of the same width: at v = n the light from w is weighted by
    D(h) (the cosines cancel: f cos = D G F / (4 n . v)), h at half w's angle from the mirror
    direction, cut at the tangent plane; alpha^2 = 2 / (4 e' + 2), e' the Phong exponent about
    the mirror direction (e = 4 e' about n). Normalised (lambda_0 = 1); the midpoint rule in the
    half angle, where the narrowest lobe (e' = 256, alpha 0.044) is still ~230 nodes wide."""
    nodes = 8192
    th = (np.arange(nodes) + 0.5) * (np.pi / 4) / nodes          # half angle in [0, pi / 4]: mu = cos 2 th >= 0
    w = np.full(nodes, (np.pi / 4) / nodes)
    mu = np.cos(2 * th)
    P = legendre_rows(mu, order)                                            # L+1, n
    a2 = 2.0 / (4.0 * np.asarray(exponents, float) + 2.0)
    t2 = np.tan(th) ** 2
    D = a2[None] / (np.cos(th)[:, None] ** 4 * (a2[None] + t2[:, None]) ** 2)   # n, levels (1 / pi dropped)
    dmu = (2 * np.sin(2 * th) * w)[:, None]
    K = D * dmu
    return (P @ K) / K.sum(0)[None]


COAT_IORS = np.linspace(1.0, 3.0, 41)
_COAT = {}


def kernel_band_ratios(kernel, order: int, nodes: int = 512, zero_band: float = 1.0) -> np.ndarray:
    """(order + 1,): the Funk-Hecke factors B_l = 2 pi int_0^1 kernel(mu) P_l(mu) dmu of a
    zonal kernel over those of the clamped cosine, A_l (Gauss-Legendre on [0, 1]); bands where
    A_l = 0 get ``zero_band``."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    mu, w = 0.5 * (x + 1), 0.5 * w
    P = legendre_rows(mu, order)
    A = np.array([clamped_cosine_band(l) for l in range(order + 1)])
    B = 2 * np.pi * (P * (w * kernel(mu))).sum(1)
    return np.where(A != 0, B / np.where(A != 0, A, 1.0), zero_band)


def coat_band_table(order: int) -> np.ndarray:
    """(len(COAT_IORS), order + 1): B_l(ior) / A_l, the Funk-Hecke factors of the coated
    diffuse kernel mu t(mu) / t(1) over those of the clamped cosine (bands where A_l = 0 get 1)."""
    if order not in _COAT:
        _COAT[order] = np.stack([kernel_band_ratios(lambda mu: mu * coat_transmittance(mu, n), order, nodes=256)
                                 for n in COAT_IORS])
    return _COAT[order]


def coat_band_ratios(order, ior, T, flat):
    """Per band, B_l / A_l at ``ior``: linear in ior between the table's entries. A fitted
    index (a Dr.Jit value) reads ``flat``, the table as a device array made beforehand
    (EnvironmentLighting.coat_table): made here, inside a frozen loss, its copy to the device
    cannot be recorded, and Dr.Jit aborts the process."""
    table = coat_band_table(order)
    step = COAT_IORS[1] - COAT_IORS[0]
    if not isinstance(ior, dr.ArrayBase):
        f = np.clip((float(ior) - COAT_IORS[0]) / step, 0, len(COAT_IORS) - 1.0001)
        i = int(f)
        return list((1 - (f - i)) * table[i] + (f - i) * table[i + 1])
    f = dr.clip((ior - float(COAT_IORS[0])) / float(step), 0.0, len(COAT_IORS) - 1.0001)
    i = dr.floor(f)
    t = f - i
    idx = T.UInt(i) * (order + 1)
    return [lerp(dr.gather(T.Float, flat, idx + l), dr.gather(T.Float, flat, idx + order + 1 + l), t)
            for l in range(order + 1)]


_FALLOFF = {}


def falloff_band_table(order: int) -> np.ndarray:
    """(FALLOFF_KNOTS, order + 1): per knot k, the Funk-Hecke factors of mu hat_k(mu) over those
    of the clamped cosine, hat_k the knot's basis function (brdf.falloff_basis): the bands of a
    recovered falloff's kernel mu t(mu) are these rows weighted by the knots, linear in them."""
    if order not in _FALLOFF:
        hat = lambda k: (lambda mu: mu * falloff_basis(np.sqrt(mu) * (FALLOFF_KNOTS - 1), k, FALLOFF_KNOTS))
        _FALLOFF[order] = np.stack([kernel_band_ratios(hat(k), order, zero_band=0.0) for k in range(FALLOFF_KNOTS)])
    return _FALLOFF[order]


_ALBEDO = {}


_LOBE_LOG_E = np.arange(0, 12.01, 0.5)          # the albedo tables' grid: log2 e ...
_LOBE_MUS = np.linspace(0, 1, 33)                 # ... and n . v
_LOBE_GRID = 256                                  # half vectors a cell: a 256 x 256 grid


def _lobe_table_lanes():
    """One float64 lane a (log2 e, mu, sample) of the albedo tables' grid: (T, e index, mu
    index, u1, u2). Computed by Dr.Jit, not numpy, because the 54 million samples took numpy
    4.5 s a process here (1.6 s this way, equal to 8e-14)."""
    from .._base.backend import array_namespace
    T, S = array_namespace(double=True), _LOBE_GRID * _LOBE_GRID
    idx = dr.arange(T.UInt, len(_LOBE_LOG_E) * len(_LOBE_MUS) * S)
    cell, s = idx // S, idx % S
    u1 = (T.Float(s // _LOBE_GRID) + 0.5) / _LOBE_GRID
    u2 = (T.Float(s % _LOBE_GRID) + 0.5) / _LOBE_GRID
    return T, cell // len(_LOBE_MUS), cell % len(_LOBE_MUS), u1, u2


def lobe_albedo_table():
    """A(e, mu) = int (e + 8) / 8pi (n . h)^e (n . w)+ dw for a view at n . v = mu: the
    normalised Blinn-Phong lobe's directional albedo (ks = 1), on a grid of log2 e in [0, 12]
    (step 1/2) and mu in [0, 1] (step 1/32). Integrated over half vectors drawn from the lobe
    (cos theta_h = u^(1 / (e + 1))) on a 256 x 256 grid: A = (e + 8) / (e + 1) E[(n . w)(v . h)]."""
    if "table" not in _ALBEDO:
        T, a, b, u1, u2 = _lobe_table_lanes()
        e, mu = dr.exp2(0.5 * T.Float(a)), T.Float(b) / (len(_LOBE_MUS) - 1)
        cos_h = dr.power(u1, 1.0 / (e + 1.0))
        vh = dr.safe_sqrt(1.0 - cos_h * cos_h) * dr.cos(2 * math.pi * u2) * dr.safe_sqrt(1.0 - mu * mu) + cos_h * mu
        nw = 2 * vh * cos_h - mu
        value = dr.select((vh > 0) & (nw > 0) & (mu > 0), nw * vh, 0.0)
        sums = np.array(dr.block_sum(value, _LOBE_GRID ** 2)).reshape(len(_LOBE_LOG_E), len(_LOBE_MUS))
        e = 2.0 ** _LOBE_LOG_E
        _ALBEDO["table"] = (_LOBE_LOG_E, _LOBE_MUS, ((e + 8) / (e + 1))[:, None] * sums / _LOBE_GRID ** 2)
    return _ALBEDO["table"]


def ggx_albedo_tables():
    """The GGX lobe's directional albedo (ks = 1, see brdf.ggx_lobe_cos) with the exact
    unpolarised Fresnel, E(ior, e, mu): (len(COAT_IORS), *lobe_albedo_table's grid), alpha from
    the lobe width e. Half vectors drawn from D(h) (n . h) on a 256 x 256 grid: the estimator of
    int f cos dw is F G (v . h) / ((n . v)(n . h)). F depends on v . h alone, so each (e, mu)
    bins its weights by v . h (1024 bins) and the indices take F at the bins. (Schlick's F
    here left the table 10-20% below roughplastic's albedo at n . v = 0.4-0.8, where it is
    ~25% low for a dielectric of index 1.5: tests/test_ggx.py.)"""
    if "ggx" not in _ALBEDO:
        T, a, b, u1, u2 = _lobe_table_lanes()
        bins = 1024
        a2 = 2.0 / (dr.exp2(0.5 * T.Float(a)) + 2.0)
        mu = dr.maximum(T.Float(b) / (len(_LOBE_MUS) - 1), 1e-3)
        cos_h = dr.sqrt((1 - u1) / (1 + (a2 - 1) * u1))
        vh = dr.safe_sqrt(1 - cos_h * cos_h) * dr.cos(2 * math.pi * u2) * dr.sqrt(1 - mu * mu) + cos_h * mu
        nl = 2 * vh * cos_h - mu
        g1 = lambda m: 2 * m / (m + dr.sqrt(a2 + (1 - a2) * m * m))
        w = dr.select((vh > 0) & (nl > 0), g1(dr.clip(nl, 0, 1)) * g1(mu) * vh / (mu * cos_h), 0.0)
        by_vh = dr.zeros(T.Float, len(_LOBE_LOG_E) * len(_LOBE_MUS) * bins)
        k = dr.minimum(T.UInt(dr.clip(vh, 0, 1) * bins), bins - 1)
        dr.scatter_reduce(dr.ReduceOp.Add, by_vh, w, (a * len(_LOBE_MUS) + b) * bins + k)
        by_vh = np.array(by_vh).reshape(len(_LOBE_LOG_E), len(_LOBE_MUS), bins)
        fresnel = 1.0 - transmittance(((np.arange(bins) + 0.5) / bins)[None, :], COAT_IORS[:, None])   # iors, bins
        _ALBEDO["ggx"] = np.einsum("ik,abk->iab", fresnel, by_vh) / _LOBE_GRID ** 2
    return _ALBEDO["ggx"]


# --- suns ----------------------------------------------------------------------------------------

def _components(mask):
    """Connected components (8-neighbour, wrapping in u) of an (H, W) bool mask: a label array."""
    from scipy import ndimage
    H, W = mask.shape
    tiled = np.concatenate([mask, mask], axis=1)           # unwrap the seam by tiling once
    lab, n = ndimage.label(tiled, structure=np.ones((3, 3), bool))
    # merge labels that meet across the seam: column j and column j + W are the same texel
    left, right = lab[:, :W], lab[:, W:]
    parent = np.arange(n + 1)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a
    for a, b in zip(left[mask], right[mask]):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(a) for a in range(n + 1)])
    return roots[left]


def extract_suns(radiance, directions, solid_angles, share, radius_deg):
    """Split an (H, W, 3) map into compact bright sources and the rest.

    A source is a connected region of texels brighter than 50x the map's median luminance (and
    1% of its peak), holding at least ``share`` of the map's power and lying within
    ``radius_deg`` of its power-weighted centre. Its texels are filled with the median of a
    ring around it; what they held above that level becomes a directional light whose
    irradiance vector is the sum of (L - fill) dOmega w. Returns ([(direction, rgb)], sky)."""
    Y = radiance @ LUMINANCE
    power = Y * solid_angles
    total = float(power.sum())
    if total <= 0:
        return [], radiance
    bright = (Y > 50 * max(float(np.median(Y)), 1e-12)) & (Y > 0.01 * float(Y.max()))
    if not bright.any():
        return [], radiance
    labels = _components(bright)
    sky = radiance.copy()
    suns = []
    from scipy import ndimage
    for lab in np.unique(labels[bright]):
        region = labels == lab
        if power[region].sum() < share * total:
            continue
        w = directions[region]
        centre = (w * power[region][:, None]).sum(0)
        centre /= np.linalg.norm(centre)
        if np.degrees(np.arccos(np.clip(w @ centre, -1, 1))).max() > radius_deg:
            continue                     # a window or a bright wall, not a compact source
        ring = ndimage.binary_dilation(region, np.ones((3, 3), bool), iterations=3) & ~region & ~bright
        fill = np.median(radiance[ring], axis=0) if ring.any() else np.zeros(3)
        # grow the region over the source's fringe (texels still well above the fill level)
        fill_y = max(float(fill @ LUMINANCE), 1e-12)
        for _ in range(8):
            grown = ndimage.binary_dilation(region, np.ones((3, 3), bool)) & ~region & (Y > 4 * fill_y)
            if not grown.any():
                break
            region = region | grown
        w = directions[region]
        excess = np.clip(radiance[region] - fill, 0, None) * solid_angles[region][:, None]    # P, 3
        vec = (excess @ LUMINANCE)[:, None] * w
        direction = vec.sum(0) / max(np.linalg.norm(vec.sum(0)), 1e-30)
        irradiance = (excess * (w @ direction)[:, None]).sum(0)
        sky[region] = fill
        suns.append((direction, irradiance))
    return suns, sky


def downsample_latlong(radiance, rows):
    """Box-filter an (H, W, 3) lat-long map (corner-aligned rows) to about ``rows`` rows,
    weighting by solid angle, so bright features keep their power."""
    H, W = radiance.shape[:2]
    f = max(1, int(round((H - 1) / max(rows - 1, 1))))
    if f == 1 or W % f:
        return radiance
    omega = latlong_solid_angles(H, W)
    Hn = (H - 1) // f + 1
    out = np.zeros((Hn, W // f, 3))
    wsum = np.zeros((Hn, W // f))
    # each source row goes to the nearest target row; columns in blocks of f
    target = np.clip(np.round(np.arange(H) / f).astype(int), 0, Hn - 1)
    blocks = (radiance * omega[..., None]).reshape(H, W // f, f, 3).sum(2)
    wblocks = omega.reshape(H, W // f, f).sum(2)
    np.add.at(out, target, blocks)
    np.add.at(wsum, target, wblocks)
    return out / np.maximum(wsum, 1e-30)[..., None]


# --- the lighting object ------------------------------------------------------------------------

class EnvironmentLighting:
    """An environment's suns, diffuse sky and glossy sky, ready for the shader."""

    DRJIT_STRUCT = {"sh": list, "suns": list, "glossy_sky": object, "prefiltered": object, "albedo_table": object,
                    "ggx_table": object, "coat_table": object}

    def __init__(self, env, options: EnvLightingOptions):
        options.validate()
        self.env, self.options, self.T = env, options, env.T
        radiance = np.asarray(env.radiance_np(), np.float64)
        H, W = radiance.shape[:2]
        dirs, omega = latlong_directions(H, W), latlong_solid_angles(H, W)
        if options.extract_suns:
            suns, sky = extract_suns(radiance, dirs, omega, options.sun_share, options.sun_radius_deg)
        else:
            suns, sky = [], radiance
        self.sun_local = [d for d, _ in suns]                        # the map's own frame
        self.sun_irradiance = [rgb for _, rgb in suns]              # unscaled
        self._set_frame(env)
        coeffs = sh_project(sky, dirs, omega, options.sh_order)
        bands = [clamped_cosine_band(l) for l in range(options.sh_order + 1) for _ in range(2 * l + 1)]
        self.irradiance_coefficients = coeffs * np.asarray(bands)[:, None]      # A_l L_lm, (K, 3)
        self.sh_used = [k for k, a in enumerate(bands) if a != 0]              # odd bands > 1 vanish
        self.sh_band = [l for l in range(options.sh_order + 1) for _ in range(2 * l + 1)]
        self.sh = [opaque3(self.irradiance_coefficients[k], self.T) for k in self.sh_used]
        self.sky = sky
        self._glossy = {}
        self.glossy_sky = self.glossy_map(options.glossy_rows or 64) if options.glossy == "quadrature" else None
        self.prefiltered = None
        if options.glossy in ("prefiltered", "sampled"):
            self._prefilter(sky)
        # the lobes' directional albedos (every glossy model: a GGX lobe rescales by them)
        dtype = np.float64 if self.T.double else np.float32
        self.albedo_table = self.T.Float(lobe_albedo_table()[2].astype(dtype).ravel())
        self.ggx_table = self.T.Float(ggx_albedo_tables().astype(dtype).ravel())
        # a fitted coat index's diffuse bands (coat_band_ratios), read by the frozen loss as input
        self.coat_table = self.T.Float(coat_band_table(options.sh_order).astype(dtype).ravel())
        dr.make_opaque(self.albedo_table, self.ggx_table, self.coat_table)
        self.power_share_of_suns = float(sum(e @ LUMINANCE for e in self.sun_irradiance)) / max(
            float(((radiance @ LUMINANCE) * omega).sum()), 1e-30)

    def _set_frame(self, env):
        """Everything below is kept in the map's own frame; only the suns' world directions
        depend on the environment's rotation."""
        self.env = env
        self.sun_directions = [env.rotation @ d for d in self.sun_local]      # world frame
        self.suns = [DirectionalLight(direction=opaque3(d, self.T), irradiance=opaque3(e, self.T))
                     for d, e in zip(self.sun_directions, self.sun_irradiance)]

    def framed(self, env):
        """The same terms seen through another rotation of the map (a turntable view): the
        arrays are shared, the suns turned."""
        import copy
        other = copy.copy(self)
        other._set_frame(env)
        return other

    def _prefilter(self, sky):
        """The sky convolved with normalised Phong (or GGX, options.glossy_kernel) lobes at
        PHONG_LEVELS, stacked (K, H, W, 3)."""
        T, L = self.T, PREFILTER_BAND
        coeffs = sh_project_latlong(sky, L)                                        # (L+1)^2, 3
        ls = np.concatenate([[l] * (2 * l + 1) for l in range(L + 1)])
        bands = ggx_bands if self.options.glossy_kernel == "ggx" else phong_bands
        lam = bands(L, PHONG_LEVELS)[ls]                                        # K, levels
        c = (coeffs[:, None, :] * lam[:, :, None]).reshape(len(ls), -1)          # K, levels * 3
        rows, cols = PREFILTER_ROWS, 2 * (PREFILTER_ROWS - 1)
        maps = sh_reconstruct_latlong(c, rows, cols, L).reshape(rows, cols, len(PHONG_LEVELS), 3)
        stack = np.clip(np.moveaxis(maps, 2, 0), 0, None)   # truncation can ring below zero near dark regions
        self.prefiltered = T.Float(stack.astype(np.float64 if T.double else np.float32).ravel())
        dr.make_opaque(self.prefiltered)

    def glossy_map(self, rows):
        if rows not in self._glossy:
            self._glossy[rows] = LatLongEnvironment(downsample_latlong(self.sky, rows).astype(np.float32), T=self.T)
        return self._glossy[rows]

    def irradiance(self, n, ior=None, falloff=None):
        """Diffuse irradiance of the sky at world normals n (unscaled), clamped at zero. With a
        recovered ``falloff`` (its knots) the sky is weighted by t(n . w) as well, the kernel
        mu t(mu) in place of the clamped cosine (falloff_band_table, linear in the knots);
        else with a coat's ``ior`` by t(n . w) / t(1), its bands interpolated in ior from a
        table."""
        local = self.env.to_local(n)
        order = self.options.sh_order
        basis = sh_basis(local.x, local.y, local.z, order)
        ratios = None                   # per band l: B_l / A_l of the kernel
        if falloff is not None:
            table, knots = falloff_band_table(order), as_knots(falloff)
            ratios = [sum(float(table[k, l]) * w for k, w in enumerate(knots)) for l in range(order + 1)]
        elif ior is not None:
            ratios = coat_band_ratios(order, ior, self.T, self.coat_table)
        e = 0.0
        for k, c in zip(self.sh_used, self.sh):
            term = basis[k] * c
            e = e + (term * ratios[self.sh_band[k]] if ratios is not None else term)
        return dr.fmax(e, 0.0)

    def glossy(self, n, n_geo, v, ks, shininess, pixel_id, sub_sample=0, samples_per_pixel=1, rows=None,
               lobe="phong", ior=None):
        """The specular lobe's reflection of the sky towards v (unscaled), by the chosen model.
        A GGX lobe reads the sky through the Blinn-Phong lobe of the same width and takes its
        own directional albedo (Fresnel and shadowing included): the sky is smooth against
        the difference in their tails; sharp features are the suns, shaded exactly."""
        if self.options.glossy == "quadrature":
            value = self.glossy_quadrature(n, n_geo, v, ks, shininess, pixel_id, sub_sample, samples_per_pixel, rows)
        elif self.options.glossy == "sampled":
            value = self.glossy_sampled(n, n_geo, v, ks, shininess, sub_sample, samples_per_pixel, lobe)
        else:
            value = self.glossy_prefiltered(n, v, ks, shininess)
        if lobe == "ggx":
            log_e, mu = dr.log2(dr.fmax(shininess, 1.0)), dr.clip(dr.dot(n, v), 0.0, 1.0)
            value = value * (self._ggx_albedo(log_e, mu, ior) / dr.maximum(self._albedo(log_e, mu), 1e-6))
        return value

    def _prefiltered_trilinear(self, w_local, log_e_prime):
        T = self.T
        level = dr.clip(log_e_prime, 0.0, len(PHONG_LEVELS) - 1.0)
        k0 = dr.minimum(T.Int(dr.floor(level)), len(PHONG_LEVELS) - 2)
        t = level - T.Float(k0)
        return lerp(self._prefiltered_at(w_local, k0), self._prefiltered_at(w_local, k0 + 1), t)

    def glossy_sampled(self, n, n_geo, v, ks, shininess, sub_sample=0, samples_per_pixel=1, lobe="phong"):
        """ks A(e, n . v) sum_j w_j P(w_j) / sum_j w_j: ``glossy_samples`` half vectors drawn
        from the lobe itself (its true shape at oblique views and its cut at both tangent
        planes), each reading the sky prefiltered at e' = read_blur e, a blur narrow against the
        lobe that keeps few directions smooth, and drawn from a lobe narrowed by as much. A GGX
        lobe draws GGX half vectors (D(h) n . h), weighted by Smith's G1 at w and (v . h) / (n . h),
        so its long tails and its shape at oblique views are its own (glossy() then exchanges
        the Blinn-Phong albedo for the GGX one, the weights' ratio being exact under a constant sky)."""
        T, M, S = self.T, self.options.glossy_samples, int(samples_per_pixel)
        sub = T.Float(sub_sample) if isinstance(sub_sample, dr.ArrayBase) else float(sub_sample)
        e = shininess
        log_read = dr.log2(dr.fmax(e * self.options.read_blur, 1.0))
        # the read's blur widens the lobe: at normal incidence the reflected direction's variance
        # is 4 / e (twice the half vector's angle), the blur's 1 / (read_blur e); half vectors drawn
        # from a lobe narrowed to 4 / e_s = 4 / e - 1 / (read_blur e) give the true width after it
        # (hall.exr, Lambert + glossy against Mitsuba: 1.60% -> 1.17% at the same cost, README)
        e_s = e / (1.0 - 1.0 / (4.0 * self.options.read_blur))
        draw = _ggx_sample if lobe == "ggx" else _lobe_sample

        def draw_terms(j, n, e_s, log_read):
            t, b = _frame(n, T)
            w, weight = draw(j, sub, S, M, 0.0, 0.5 / M, e_s, n, t, b, n_geo, v)
            return weight * self._prefiltered_trilinear(self.env.to_local(w), log_read), weight
        num, den = sum_over_draws(M, draw_terms, (n, e_s, log_read), (T.Array3(0.0), T.Float(0.0)), T)
        nv = dr.dot(n, v)
        albedo = self._albedo(dr.log2(dr.fmax(e, 1.0)), dr.clip(nv, 0.0, 1.0))
        return dr.select((nv > 0) & (den > 0), num * (albedo * ks) / dr.maximum(den, 1e-20), 0.0)

    def glossy_prefiltered(self, n, v, ks, shininess):
        """ks A(e, n . v) P_{e/4}(D): the lobe's albedo times the Phong-prefiltered sky at the
        lobe's dominant direction D, trilinear in (direction, log2 e')."""
        T = self.T
        nv = dr.dot(n, v)
        # the lobe weighted by n . w leans from the mirror direction R towards the normal, the more
        # the wider it is: read at normalize(lerp(n, R, f)) with Lagarde and de Rousiers' (2014)
        # fit f = (1 - a)(sqrt(1 - a) + a), a the lobe's GGX roughness sqrt(2 / (e + 2)).
        # Against Mitsuba at R instead: hall.exr 2.20% -> 1.40%, the embedded sky 0.82% -> 0.63% (README)
        a = dr.sqrt(2.0 / (dr.fmax(shininess, 0.0) + 2.0))
        f = (1.0 - a) * (dr.sqrt(dr.fmax(1.0 - a, 0.0)) + a)
        R = self.env.to_local(dr.normalize(lerp(n, 2.0 * nv * n - v, f)))
        log_e = dr.log2(dr.fmax(shininess, 1.0))
        albedo = self._albedo(log_e, dr.clip(nv, 0.0, 1.0))
        # the Blinn-Phong lobe about R is e / 4 wide in the plane of incidence and e / (4 cos^2)
        # across it: an isotropic lobe of the same solid angle has e' = e / (4 n . v)
        level = dr.clip(log_e - 2.0 - dr.log2(dr.clip(nv, 0.05, 1.0)), 0.0, len(PHONG_LEVELS) - 1.0)
        k0 = dr.minimum(T.Int(dr.floor(level)), len(PHONG_LEVELS) - 2)
        t = level - T.Float(k0)
        lo = self._prefiltered_at(R, k0)
        hi = self._prefiltered_at(R, k0 + 1)
        value = lerp(lo, hi, t) * (albedo * ks)
        return dr.select(nv > 0, value, 0.0)

    def _albedo(self, log_e, mu, table=None, offset=0):
        T = self.T
        table = self.albedo_table if table is None else table
        log_es, mus, _ = lobe_albedo_table()
        x = dr.clip(log_e, 0.0, float(log_es[-1])) / 0.5
        y = mu * (len(mus) - 1)
        i0 = dr.minimum(T.Int(dr.floor(x)), len(log_es) - 2)
        j0 = dr.minimum(T.Int(dr.floor(y)), len(mus) - 2)
        fx, fy = x - T.Float(i0), y - T.Float(j0)
        at = lambda i, j: dr.gather(T.Float, table, T.UInt(offset + i * len(mus) + j))
        return lerp(lerp(at(i0, j0), at(i0, j0 + 1), fy), lerp(at(i0 + 1, j0), at(i0 + 1, j0 + 1), fy), fx)

    def _ggx_albedo(self, log_e, mu, ior):
        """E(ior, e, mu) from ggx_albedo_tables, linear in the index between its grid's nodes
        (ior None: 1.5, plastic's; beyond the grid: its ends)."""
        T = self.T
        ior = T.Float(1.5 if ior is None else ior)          # a fitted index (a Dr.Jit value) or a number
        x = dr.clip((ior - float(COAT_IORS[0])) / float(COAT_IORS[1] - COAT_IORS[0]), 0.0, len(COAT_IORS) - 1.0)
        k0 = dr.minimum(T.Int(dr.floor(x)), len(COAT_IORS) - 2)
        t = x - T.Float(k0)
        log_es, mus, _ = lobe_albedo_table()
        size = len(log_es) * len(mus)
        lo = self._albedo(log_e, mu, self.ggx_table, offset=k0 * size)
        hi = self._albedo(log_e, mu, self.ggx_table, offset=(k0 + 1) * size)
        return lerp(lo, hi, t)

    def _prefiltered_at(self, w, level):
        """Bilinear lookup of level ``level`` (Int) of the prefiltered stack at local directions w."""
        H, W = PREFILTER_ROWS, 2 * (PREFILTER_ROWS - 1)
        return latlong_bilinear(self.prefiltered, (H, W), w, self.T, offset=level * (H * W))

    def glossy_quadrature(self, n, n_geo, v, ks, shininess, pixel_id, sub_sample=0, samples_per_pixel=1, rows=None):
        """Blinn-Phong reflection of the sky towards v (unscaled): a quadrature of
        ``glossy_samples`` half vectors drawn from the normalised lobe about n.

        The pattern: a pixel's S sub-samples together use one rank-1 lattice of M x S points
        (sub-sample s takes points j S + s: one in each of the M strata of the first
        coordinate, Fibonacci in the second), shifted per pixel by a hash of its id, so a
        pixel averages M x S well-spread directions and neighbouring pixels differ."""
        T, M, S = self.T, self.options.glossy_samples, int(samples_per_pixel)
        sky = self.glossy_map(rows) if rows else self.glossy_sky
        s1, s2 = _hash2(pixel_id, T) if self.options.pixel_shift else (0.0, 0.0)
        sub = T.Float(sub_sample) if isinstance(sub_sample, dr.ArrayBase) else float(sub_sample)
        e = shininess

        def draw_terms(j, n, e):
            t, b = _frame(n, T)
            w, weight = _lobe_sample(j, sub, S, M, s1, s2, e, n, t, b, n_geo, v)
            return (weight * sky.eval_local(self.env.to_local(w)),)
        total, = sum_over_draws(M, draw_terms, (n, e), (T.Array3(0.0),), T)
        weight = ks * (e + 8.0) / (e + 1.0) / M
        return dr.select(dr.dot(n, v) > 0, total * weight, 0.0)


def sum_over_draws(M, draw_terms, inputs, zeros, T):
    """sum_{j < M} draw_terms(j, *inputs) (j a Float; a tuple of terms, each starting at its
    ``zeros``) as one symbolic loop: the kernel holds one draw, not M. Unrolled, the defaults'
    12 draws were most of the fit's kernels (a backward pass of 28,398 operations, 13.6 s to
    build on an AVX2 machine), and LLVM's register allocation grows superlinearly in M (1024
    unrolled draws compiled for over 15 minutes). Derivatives flow to ``inputs`` only (what
    draw_terms captures is held fixed), replayed draw by draw: the draws are independent, so
    no loop state needs storing. Measured there (a GGX term of 12 draws, forward and backward
    over 33,000 lanes, medians of 15 calls): unrolled 27-34 ms a call (three runs), this 19 ms;
    in one earlier run unrolled 42 ms, Dr.Jit's own reverse-mode loop (which stores every
    iteration's state) 53 ms, this 27 ms. The first call, compile included: 5.4-8.3 s unrolled,
    under 1 s as a loop."""
    inputs = tuple(x if isinstance(x, dr.ArrayBase) else T.Float(x) for x in inputs)
    diff = tuple(bool(dr.grad_enabled(x)) for x in inputs)
    if not any(diff):
        return _accumulate(M, lambda j: draw_terms(j, *inputs), zeros, T, "draws")
    return dr.custom(_DrawSum, M, draw_terms, inputs, diff, zeros, T)


def _accumulate(M, increments, start, T, label):
    """start + sum_{j < M} increments(j) (tuples; j a Float), as one symbolic loop."""
    def body(j, *sums):
        return (j + 1, *(a + b for a, b in zip(sums, increments(T.Float(j)))))
    _, *sums = dr.while_loop((T.UInt(0), *start), lambda j, *_: j < M, body, label=label)
    return tuple(sums)


def _lane_inner(a, b):
    """a . b a lane: over the channels of a 3-vector, else the product."""
    return dr.dot(a, b) if dr.size_v(a) == 3 else a * b


class _DrawSum(dr.CustomOp):
    """sum_over_draws' derivatives: a second loop over the draws, each differentiated locally."""

    def eval(self, M, draw_terms, inputs, diff, zeros, T):
        self.args = M, draw_terms, inputs, diff, zeros, T
        return _accumulate(M, lambda j: draw_terms(j, *inputs), zeros, T, "draws")

    def _local(self):
        _, _, inputs, diff, _, _ = self.args
        local = tuple(type(x)(x) if d else x for x, d in zip(inputs, diff))
        dr.enable_grad(*(x for x, d in zip(local, diff) if d))
        return local

    def forward(self):
        M, draw_terms, inputs, diff, zeros, T = self.args
        grads_in = self.grad_in("inputs")

        def derivatives(j):
            local = self._local()
            for x, g, d in zip(local, grads_in, diff):
                if d:
                    dr.set_grad(x, g)
            terms = draw_terms(j, *local)
            # keep the interior gradients: a term may be inside another (den inside num)
            dr.forward_to(*terms, flags=dr.ADFlag.ClearEdges)
            return tuple(dr.grad(t) for t in terms)
        with dr.resume_grad():
            sums = _accumulate(M, derivatives, zeros, T, "draws_forward")
        self.set_grad_out(sums)

    def backward(self):
        M, draw_terms, inputs, diff, zeros, T = self.args
        grads_out = self.grad_out()

        def gradients(j):
            local = self._local()
            terms = draw_terms(j, *local)
            dr.backward_from(sum(_lane_inner(t, g) for t, g in zip(terms, grads_out)))
            return tuple(dr.grad(x) if d else 0 for x, d in zip(local, diff))
        with dr.resume_grad():
            sums = _accumulate(M, gradients, tuple(dr.zeros(type(x), 1) for x in inputs), T, "draws_backward")
        # an input one lane wide (a scalar spread over the lanes) takes the lanes' sum
        self.set_grad_in("inputs", tuple(dr.sum(g) if dr.width(x) == 1 < dr.width(g) else g
                                         for g, x in zip(sums, inputs)))


def _lobe_sample(j, sub, S, M, shift1, shift2, e, n, t, b, n_geo, v):
    """Point j of a pixel's rank-1 lattice of M x S half vectors (sub-sample ``sub`` takes
    points j S + sub; ``shift1``/``shift2`` move the lattice) drawn from the normalised lobe of
    width e about n (frame t, b): the reflected direction w and its weight (n . w)(v . h), zero
    where w or h fall below the perturbed or the base surface."""
    u1, u2 = _lattice(j, sub, S, M, shift1, shift2)
    cos_h = dr.power(dr.fmax(u1, 1e-7), 1.0 / (e + 1.0))
    w, vh, nw = _reflect_about(cos_h, u2, n, t, b, v)
    return w, dr.select((vh > 0) & (nw > 0) & (dr.dot(n_geo, w) > 0), nw * vh, 0.0)


def _lattice(j, sub, S, M, shift1, shift2):
    """The rank-1 lattice point (u1, u2) of draw j of sub-sample ``sub`` (S a pixel, M draws)."""
    return _frac((j + (sub + 0.5) / S) / M + shift1), _frac((j * S + sub) * _GOLDEN + shift2)


def _reflect_about(cos_h, u2, n, t, b, v):
    """The half vector at cos_h from n (azimuth 2 pi u2 in the frame t, b) and v reflected
    about it: (w, v . h, n . w)."""
    sin_h = dr.safe_sqrt(1.0 - cos_h * cos_h)
    sp, cp = dr.sincos(2.0 * math.pi * u2)
    h = (sin_h * cp) * t + (sin_h * sp) * b + cos_h * n
    vh = dr.dot(v, h)
    w = 2.0 * vh * h - v
    return w, vh, dr.dot(n, w)


def _ggx_sample(j, sub, S, M, shift1, shift2, e, n, t, b, n_geo, v):
    """_lobe_sample's lattice point drawn from the GGX lobe of width e (alpha^2 = 2 / (e + 2)):
    h from D(h) (n . h), whose estimator of int f cos dw is F G (v . h) / ((n . v)(n . h)); the
    factors common to a point's draws (F, G1(v) / n . v) cancel in the weights' ratio."""
    a2 = 2.0 / (e + 2.0)
    u1, u2 = _lattice(j, sub, S, M, shift1, shift2)
    cos_h = dr.sqrt((1.0 - u1) / dr.maximum(1.0 + (a2 - 1.0) * u1, 1e-12))
    w, vh, nw = _reflect_about(cos_h, u2, n, t, b, v)
    g1 = smith_g1_over_cos(dr.fmax(nw, 0.0), a2) * dr.fmax(nw, 0.0)
    ok = (vh > 0) & (nw > 0) & (dr.dot(n_geo, w) > 0)
    return w, dr.select(ok, g1 * vh / dr.maximum(cos_h, 1e-6), 0.0)


def lighting_of(env, options: EnvLightingOptions | None = None) -> EnvironmentLighting:
    """The environment's lighting terms: computed once per map and options (and shared by its
    rotated copies, ``with_frame``), then framed once per copy."""
    options = options or EnvLightingOptions()
    key = options.key()
    cache = env.__dict__.setdefault("_lighting", {})
    framed = env.__dict__.setdefault("_framed", {})
    if key not in framed:
        if key not in cache:
            cache[key] = EnvironmentLighting(env, options)
        base = cache[key]
        framed[key] = base if base.env is env else base.framed(env)
    return framed[key]


def _frac(x):
    return x - dr.floor(x)


_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def _hash2(pixel_id, T):
    """Two numbers in [0, 1) from a pixel's id (a 32-bit integer mix): the per-pixel shift of
    the quadrature pattern, so neighbouring pixels use different directions."""
    x = T.UInt(pixel_id) * 0x9E3779B1 + 0x7F4A7C15
    x = (x ^ (x >> 16)) * 0x85EBCA6B
    x = (x ^ (x >> 13)) * 0xC2B2AE35
    x = x ^ (x >> 16)
    y = (x ^ 0x5BD1E995) * 0x27D4EB2F
    y = y ^ (y >> 15)
    return T.Float(x >> 8) * (1.0 / 16777216.0), T.Float(y >> 8) * (1.0 / 16777216.0)


def _frame(n, T):
    """Two unit tangents completing n to an orthonormal frame (Duff et al. 2017, branch-free)."""
    sign = dr.select(n.z >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n.z)
    b = n.x * n.y * a
    t = T.Array3(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x)
    s = T.Array3(b, sign + n.y * n.y * a, -n.y)
    return t, s
