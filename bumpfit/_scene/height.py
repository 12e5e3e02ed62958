"""Height fields d(u, v) with their derivatives d_u, d_v.

A sampled array D (H rows x W columns; row i at v = (i + 0.5) / H, column j at u = (j + 0.5) / W,
as Mitsuba's textures place texels) times ``scale`` gives world-unit heights. u wraps on the
sphere and is clamped on the polygon; v is always clamped (no joining of the sphere's poles).

Derivative schemes, cheapest first:

* ``backward``: the lecture's d_ij - d_(i-1)j pre-pass (an "embossing" buffer) in u and v, looked
  up bilinearly. First order: the difference sits half a texel off the sample it is stored at.
* ``central``: (d_(i+1)j - d_(i-1)j) / 2 pre-pass, second order.
* ``bilinear``: the exact derivative of the bilinear interpolant (what Mitsuba's bumpmap uses);
  discontinuous across texel edges.
* ``bicubic``: the exact derivative of a Catmull-Rom interpolant: C1, so normals are continuous.

Analytic heights (:class:`SineBump`, :class:`WaveBump`) have exact derivatives, for validation.
Everything is plain Dr.Jit arithmetic and gathers, so gradients flow to the texels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import numpy as np

from .._base.backend import lerp
from .._base.errors import BumpfitError

SCHEMES = ("backward", "central", "bilinear", "bicubic")


def _catmull_rom(t):
    """Weights of the 4 taps at offsets -1, 0, 1, 2, and their derivatives in t."""
    t2, t3 = t * t, t * t * t
    w = ((-t3 + 2 * t2 - t) * 0.5, (3 * t3 - 5 * t2 + 2) * 0.5,
         (-3 * t3 + 4 * t2 + t) * 0.5, (t3 - t2) * 0.5)
    dw = ((-3 * t2 + 4 * t - 1) * 0.5, (9 * t2 - 10 * t) * 0.5,
          (-9 * t2 + 8 * t + 1) * 0.5, (3 * t2 - 2 * t) * 0.5)
    return w, dw


class HeightField:
    """A sampled height array, differentiable in its texels.

    data: (H, W) array (numpy or a Dr.Jit Float of H*W values); scale: world units per data unit.
    """

    def __init__(self, data, scale: float = 1.0, wrap_u: bool = True, T=None):
        from .._base.backend import array_namespace
        self.T = T or array_namespace()
        if isinstance(data, np.ndarray):
            if data.ndim != 2 or data.size == 0:
                raise BumpfitError(f"a height array must be 2-D and non-empty, got shape {data.shape}")
            if not np.all(np.isfinite(data)):
                raise BumpfitError("the height array contains NaN or Inf")
            self.shape = data.shape
            self.values = self.T.Float(np.ascontiguousarray(data, dtype=np.float64 if self.T.double else np.float32).ravel())
        else:
            raise BumpfitError("HeightField data must be a numpy array; use from_values for Dr.Jit arrays")
        self.scale = float(scale)
        self.wrap_u = wrap_u

    @classmethod
    def from_values(cls, values, shape, scale=1.0, wrap_u=True, T=None):
        """Wrap an existing Dr.Jit Float (e.g. a parameter being optimised) without copying."""
        self = cls.__new__(cls)
        from .._base.backend import array_namespace
        self.T = T or array_namespace()
        self.values, self.shape, self.scale, self.wrap_u = values, tuple(shape), float(scale), wrap_u
        return self

    def numpy(self) -> np.ndarray:
        return np.array(self.values).reshape(self.shape)

    # --- texel addressing -------------------------------------------------------------
    def _col(self, j):
        W = self.shape[1]
        if self.wrap_u:
            return (j % W + W) % W  # C-style %: shift into range first (offsets are >= -2)
        return dr.clip(j, 0, W - 1)

    def _row(self, i):
        return dr.clip(i, 0, self.shape[0] - 1)

    def _fetch(self, values, i, j):
        T = self.T
        idx = T.UInt(self._row(i) * self.shape[1] + self._col(j))
        return dr.gather(T.Float, values, idx)

    def _coords(self, uv):
        H, W = self.shape
        x, y = uv.x * W - 0.5, uv.y * H - 0.5
        x0, y0 = dr.floor(x), dr.floor(y)
        return self.T.Int(x0), self.T.Int(y0), x - x0, y - y0

    def _bilinear(self, values, uv):
        """Bilinear value and its derivative in texel units (d/dx, d/dy)."""
        j, i, fx, fy = self._coords(uv)
        f00, f01 = self._fetch(values, i, j), self._fetch(values, i, j + 1)
        f10, f11 = self._fetch(values, i + 1, j), self._fetch(values, i + 1, j + 1)
        top, bot = lerp(f00, f01, fx), lerp(f10, f11, fx)
        ddx = lerp(f01 - f00, f11 - f10, fy)
        return lerp(top, bot, fy), ddx, bot - top

    def _bicubic(self, uv):
        j, i, fx, fy = self._coords(uv)
        wx, dwx = _catmull_rom(fx)
        wy, dwy = _catmull_rom(fy)
        val = ddx = ddy = 0.0
        for a in range(4):
            row_val = row_dx = 0.0
            for b in range(4):
                f = self._fetch(self.values, i + (a - 1), j + (b - 1))
                row_val += wx[b] * f
                row_dx += dwx[b] * f
            val += wy[a] * row_val
            ddx += wy[a] * row_dx
            ddy += dwy[a] * row_val
        return val, ddx, ddy

    def derivative_buffers(self, scheme: str):
        """The pre-pass: finite-difference derivative arrays (texel units) for a FD scheme."""
        T, (H, W) = self.T, self.shape
        idx = dr.arange(T.Int, H * W)
        i, j = idx // W, idx % W
        here = self._fetch(self.values, i, j)
        if scheme == "backward":      # the lecture: d_ij - d_(i-1)j
            du = here - self._fetch(self.values, i, j - 1)
            dv = here - self._fetch(self.values, i - 1, j)
        elif scheme == "central":
            du = 0.5 * (self._fetch(self.values, i, j + 1) - self._fetch(self.values, i, j - 1))
            dv = 0.5 * (self._fetch(self.values, i + 1, j) - self._fetch(self.values, i - 1, j))
        else:
            raise BumpfitError(f"{scheme!r} has no derivative pre-pass")
        return du, dv

    def eval(self, uv, scheme: str = "bilinear"):
        """(d, d_u, d_v) at uv, in world units (derivatives per unit of u and v)."""
        H, W = self.shape
        if scheme == "bilinear":
            d, ddx, ddy = self._bilinear(self.values, uv)
        elif scheme == "bicubic":
            d, ddx, ddy = self._bicubic(uv)
        elif scheme in ("backward", "central"):
            du_buf, dv_buf = self.derivative_buffers(scheme)
            d, _, _ = self._bilinear(self.values, uv)
            ddx, _, _ = self._bilinear(du_buf, uv)
            ddy, _, _ = self._bilinear(dv_buf, uv)
        else:
            raise BumpfitError(f"unknown derivative scheme {scheme!r}; choose from {', '.join(SCHEMES)}")
        s = self.scale
        return s * d, s * W * ddx, s * H * ddy


class FootprintMean:
    """A height field seen through each lane's pixel: (d, d_u, d_v) averaged over an n x n grid
    of points across the pixel's footprint in (u, v), ``dx`` and ``dy`` the change of (u, v)
    per pixel across and down (Array2 per lane). A photograph's pixel averages the shading over
    its area; where the height's slopes jump (the bilinear scheme, at every texel edge) one
    sample at the centre errs to first order in the jump, the mean slope to second order."""

    def __init__(self, field, dx, dy, n=4):
        self.field, self.dx, self.dy, self.n = field, dx, dy, int(n)

    def eval(self, uv, scheme: str = "bilinear"):
        n = self.n
        total = None
        for a in range(n):
            for b in range(n):
                ox, oy = (b + 0.5) / n - 0.5, (a + 0.5) / n - 0.5
                at = self.field.T.Array2(uv.x + ox * self.dx.x + oy * self.dy.x, uv.y + ox * self.dx.y + oy * self.dy.y)
                part = self.field.eval(at, scheme)
                total = part if total is None else tuple(t + p for t, p in zip(total, part))
        return tuple(t * (1.0 / (n * n)) for t in total)


@dataclass
class SineBump:
    """d = a sin(2 pi k_u u + phase) * cos(pi k_v v): exact derivatives, for validation.

    With k_v = 0 this is the closed form d = a sin(k phi) on the sphere (phi = 2 pi u).
    """
    amplitude: float
    k_u: float = 8.0
    k_v: float = 0.0
    phase: float = 0.0

    def eval(self, uv, scheme=None):
        a, ku, kv = self.amplitude, self.k_u, self.k_v
        su, cu = dr.sincos(2 * math.pi * ku * uv.x + self.phase)
        sv, cv = dr.sincos(math.pi * kv * uv.y)
        return a * su * cv, a * 2 * math.pi * ku * cu * cv, -a * math.pi * kv * su * sv


@dataclass
class WaveBump:
    """The lecture's wave-motion shader: d = h sin(t + xs u) + h sin(t + zs v)."""
    h: float
    xs: float = 20.0
    zs: float = 20.0
    t: float = 0.0

    def eval(self, uv, scheme=None):
        su, cu = dr.sincos(self.t + self.xs * uv.x)
        sv, cv = dr.sincos(self.t + self.zs * uv.y)
        return self.h * (su + sv), self.h * self.xs * cu, self.h * self.zs * cv


def orange_peel(height: int = 64, width: int = 128, seed: int = 0, pits: int | None = None,
                pit_radius: float = 0.045, sphere: bool = True) -> np.ndarray:
    """A procedural, seeded orange peel in [-1, 0]: dense shallow pits (oil glands), a dimple at
    the stem end (v = 0). Distances are measured on the unit sphere so pits stay round near the
    poles; the array is meant to be scaled to a few thousandths of the radius."""
    if height < 1 or width < 1:
        raise BumpfitError("the peel needs at least one texel in each direction")
    rng = np.random.default_rng(seed)
    pits = pits if pits is not None else int(0.6 / pit_radius ** 2)
    v = (np.arange(height) + 0.5) / height
    u = (np.arange(width) + 0.5) / width
    theta, phi = np.meshgrid(np.pi * v, 2 * np.pi * u, indexing="ij")
    if sphere:
        pts = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
        z = rng.uniform(-1, 1, pits)                     # uniform on the sphere
        a = rng.uniform(0, 2 * np.pi, pits)
        centres = np.stack([np.sqrt(1 - z ** 2) * np.cos(a), np.sqrt(1 - z ** 2) * np.sin(a), z], -1)
    else:
        pts = np.stack([u[None, :].repeat(height, 0), v[:, None].repeat(width, 1), np.zeros((height, width))], -1)
        centres = np.stack([rng.uniform(0, 1, pits), rng.uniform(0, 1, pits), np.zeros(pits)], -1)
    radii = pit_radius * rng.uniform(0.7, 1.3, pits)
    depth = rng.uniform(0.6, 1.0, pits)
    d = np.zeros((height, width))
    flat = pts.reshape(-1, 3)
    for c, r, w in zip(centres, radii, depth):
        dist2 = np.sum((flat - c) ** 2, axis=1)
        d -= (w * np.exp(-dist2 / (r * r))).reshape(height, width)   # smooth Gaussian pits
    if sphere:  # the stem end: a broad shallow dimple around theta = 0
        d -= 1.5 * np.exp(-(theta / 0.25) ** 2)
    d -= d.max()
    return d / max(-d.min(), 1e-12)


_PROCEDURAL = {}


def _procedural(fn):
    _PROCEDURAL[fn.__name__] = fn
    return fn


@_procedural
def orange(height=64, width=128, seed=0):
    return orange_peel(int(height), int(width), int(seed))


@_procedural
def sine(height=64, width=128, k_u=8.0, k_v=0.0):
    v = (np.arange(int(height)) + 0.5) / int(height)
    u = (np.arange(int(width)) + 0.5) / int(width)
    return np.sin(2 * np.pi * float(k_u) * u)[None, :] * np.cos(np.pi * float(k_v) * v)[:, None]


@_procedural
def wave(height=64, width=64, xs=20.0, zs=20.0, t=0.0):
    v = (np.arange(int(height)) + 0.5) / int(height)
    u = (np.arange(int(width)) + 0.5) / int(width)
    return np.sin(float(t) + float(xs) * u)[None, :] + np.sin(float(t) + float(zs) * v)[:, None]


@_procedural
def dimples(height=64, width=64, seed=0):
    return orange_peel(int(height), int(width), int(seed), sphere=False, pit_radius=0.08)


def procedural_height(spec: str) -> np.ndarray:
    """A sampled height array from a spec such as ``orange(seed=3, height=64, width=128)``.
    Known generators: orange, sine, wave (the lecture's wave shader), dimples (flat peel)."""
    spec = spec.strip()
    name, _, rest = spec.partition("(")
    name = name.strip()
    if name not in _PROCEDURAL or (rest and not rest.endswith(")")):
        raise BumpfitError(f"unknown procedural height {spec!r}; known: {', '.join(sorted(_PROCEDURAL))}")
    kwargs = {}
    for item in filter(None, (s.strip() for s in rest[:-1].split(","))):
        key, eq, value = item.partition("=")
        if not eq:
            raise BumpfitError(f"procedural height arguments are key=value, got {item!r}")
        kwargs[key.strip()] = value.strip()
    try:
        return _PROCEDURAL[name](**kwargs)
    except (TypeError, ValueError) as e:
        raise BumpfitError(f"bad arguments in procedural height {spec!r}: {e}") from None
