"""Environment maps: lat-long and cube-map forms with a rotation and a scale, the reflection
lookup, and an embedded procedural default.

Lat-long convention (Mitsuba's ``envmap``, read in its source and checked against its ``eval``):
for a direction w in the map's own frame, u = atan2(w_x, -w_z) / 2pi (wrapped to [0, 1)) over
texel-centred columns, v = acos(w_y) / pi with row 0 at +y and the last row at -y (rows sit on
the corners: row r is at v = r / (H - 1)); bilinear, periodic across the seam.

``to_world`` (a rotation) and ``scale`` follow Mitsuba's envmap too: the radiance arriving from
world direction w is ``scale * map(to_world^-1 w)``.
"""

from __future__ import annotations

import math

import drjit as dr
import numpy as np

from .._base.backend import lerp
from .._base.errors import BumpfitError
from .cubemap import check_faces, face_coords, face_directions, sample_faces


def reflect(incident, n):
    """Mirror direction of ``incident`` (pointing at the surface) about unit normal n:
    R = reflect(-eye, N) in the lecture's GLSL."""
    return incident - 2.0 * dr.dot(incident, n) * n


def latlong_uv_np(d: np.ndarray):
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    u = np.arctan2(d[..., 0], -d[..., 2]) / (2 * np.pi)
    return u - np.floor(u), np.arccos(np.clip(d[..., 1], -1, 1)) / np.pi


def latlong_angles(height: int, width: int):
    """A lat-long map's texel rows' polar angles theta (from +y, corner-aligned: the first and
    last rows sit on the poles) and its columns' azimuths phi (texel centres, from -z towards
    +x): ((H,), (W,)) radians."""
    return np.pi * (np.arange(height) / (height - 1)), 2 * np.pi * ((np.arange(width) + 0.5) / width)


def latlong_directions(height: int, width: int) -> np.ndarray:
    """(H, W, 3) unit directions of a lat-long map's texels (in the map's frame)."""
    theta, phi = latlong_angles(height, width)
    theta, phi = theta[:, None], phi[None, :]
    return np.stack(np.broadcast_arrays(np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)), -1)


def latlong_solid_angles(height: int, width: int) -> np.ndarray:
    """(H, W) solid angle each texel carries under bilinear interpolation: the integral of its
    tent (linear in theta between neighbouring rows, half a tent at the poles) times sin(theta)."""
    dt = math.pi / (height - 1)
    theta = np.arange(height) * dt
    # integral of the tent centred at theta_r over [theta_r - dt, theta_r + dt] (clipped to [0, pi])
    # of sin(theta); closed form of the two linear halves
    def half(a, b, at):           # integral over [a, b] of (1 - |t - at| / dt) sin t dt
        t = np.linspace(a, b, 65)
        w = np.clip(1 - np.abs(t - at) / dt, 0, None) * np.sin(t)
        return np.trapezoid(w, t, axis=0)
    lo = np.maximum(theta - dt, 0.0)
    hi = np.minimum(theta + dt, math.pi)
    rows = half(lo, theta, theta) + half(theta, hi, theta)
    return np.repeat((rows * 2 * math.pi / width)[:, None], width, axis=1)


def check_rotation(to_world, what: str = "the environment's to_world") -> np.ndarray:
    """A 3 x 3 rotation from a 3 x 3 or 4 x 4 matrix (translation ignored, as for directions);
    anything else (a scale, a shear, a mirror) is refused."""
    m = np.asarray(to_world, dtype=np.float64)
    if m.shape == (4, 4):
        if not np.allclose(m[3], (0, 0, 0, 1)):
            raise BumpfitError(f"{what} must be an affine 4 x 4 matrix (last row 0 0 0 1)")
        m = m[:3, :3]
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise BumpfitError(f"{what} must be a finite 3 x 3 or 4 x 4 matrix, got shape {m.shape}")
    if not np.allclose(m @ m.T, np.eye(3), atol=1e-5) or np.linalg.det(m) < 0:
        raise BumpfitError(f"{what} is not a rotation (it scales, shears or mirrors directions)")
    return m


def check_scale(scale, what: str = "the environment's scale"):
    if isinstance(scale, dr.ArrayBase):       # a parameter being fitted
        return scale
    try:
        s = float(scale)
    except (TypeError, ValueError):
        raise BumpfitError(f"{what} must be a number, got {scale!r}") from None
    if not (math.isfinite(s) and s > 0):
        raise BumpfitError(f"{what} must be finite and positive, got {scale!r}")
    return s


class _Rotated:
    """What both environment forms share: the frame and the scale (and a cache that the
    renderer fills with the map's lighting terms, :func:`bumpfit._render.env_lighting.lighting_of`)."""

    def _init_frame(self, to_world, scale, opaque_identity=False):
        self.rotation = check_rotation(np.eye(3) if to_world is None else to_world)
        self.scale = check_scale(scale)
        # the rotation's entries as kernel inputs, not literals: the views of a turntable plan
        # then share their kernels instead of compiling one each (the first fit iteration's cost).
        # The identity is left out of the kernels (9 products fewer a read), unless
        # ``opaque_identity``: a view whose room is not turned then shares its kernels with
        # the turned views (the demo: 1 backward kernel instead of 2)
        self._opaque_identity = bool(opaque_identity)
        self._rotation_inputs = None
        if opaque_identity or not np.allclose(self.rotation, np.eye(3)):
            import drjit as dr
            self._rotation_inputs = [self.T.Float(float(x)) for x in self.rotation.ravel()]
            dr.make_opaque(*self._rotation_inputs)
        self._lighting = {}         # lighting terms by options, in the map's own frame
        self._framed = {}           # the same, seen through this copy's rotation

    def to_world_matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        return m

    def to_local(self, w):
        """World directions (Dr.Jit Array3) into the map's frame (to_world^-1 = transpose)."""
        if self._rotation_inputs is None:
            return w
        r = self._rotation_inputs             # row-major 3 x 3
        return self.T.Array3(*(r[i] * w.x + r[3 + i] * w.y + r[6 + i] * w.z for i in range(3)))

    def with_frame(self, to_world=None, scale=None, opaque_identity=None):
        """The same map with another rotation and/or scale (the lighting terms are recomputed);
        ``opaque_identity``: see _init_frame (None: as this map)."""
        clone = self.__class__.__new__(self.__class__)
        clone.__dict__.update(self.__dict__)
        cache, framed = self._lighting, self._framed
        clone._init_frame(self.rotation if to_world is None else to_world, self.scale if scale is None else scale,
                          self._opaque_identity if opaque_identity is None else opaque_identity)
        clone._lighting = cache             # shared: the terms depend on neither the frame nor the scale
        if np.array_equal(clone.rotation, self.rotation) and \
                (clone._rotation_inputs is None) == (self._rotation_inputs is None):
            # ... and a rescaled copy sees them through the same frame: the same rotation inputs
            # too, which the framed terms read (a frozen loss must find them among its inputs;
            # new ones would leave the terms reading arrays that only the first copy holds)
            clone._rotation_inputs = self._rotation_inputs
            clone._framed = framed
        return clone


def latlong_bilinear(data, shape, w, T, offset=0):
    """Bilinear lookup of an RGB lat-long map stored flat in ``data`` (Dr.Jit Float, row-major,
    H x W x 3 starting at texel ``offset``: one level of a stack) towards local directions w:
    columns texel-centred and wrapping, rows corner-aligned from the +y pole (Mitsuba's envmap)."""
    H, W = shape
    w = w * dr.rsqrt(dr.maximum(dr.squared_norm(w), 1e-30))
    u = dr.atan2(w.x, -w.z) * (0.5 / math.pi)
    u = u - dr.floor(u)
    v = dr.safe_acos(dr.clip(w.y, -1.0, 1.0)) / math.pi
    x, y = u * W - 0.5, v * (H - 1)
    x0, y0 = dr.floor(x), dr.minimum(dr.floor(y), H - 2)
    fx, fy = x - x0, y - y0
    j0, i0 = T.Int(x0), T.Int(y0)

    def fetch(i, j):
        j = (j % W + W) % W
        idx = T.UInt((offset + i * W + j) * 3)
        return T.Array3(*(dr.gather(T.Float, data, idx + c) for c in range(3)))
    top = lerp(fetch(i0, j0), fetch(i0, j0 + 1), fx)
    bot = lerp(fetch(i0 + 1, j0), fetch(i0 + 1, j0 + 1), fx)
    return lerp(top, bot, fy)


class LatLongEnvironment(_Rotated):
    """An (H, W, 3) radiance map in lat-long form, with Mitsuba's ``to_world`` and ``scale``."""

    DRJIT_STRUCT = {"data": object, "_lighting": dict, "_framed": dict,     # traversable for a frozen loss
                    "_rotation_inputs": object}

    def __init__(self, data: np.ndarray, T=None, to_world=None, scale=1.0):
        from .._base.backend import array_namespace
        data = np.asarray(data, dtype=np.float32)
        if data.ndim != 3 or data.shape[2] != 3 or data.shape[0] < 2 or data.shape[1] < 2:
            raise BumpfitError(f"a lat-long environment must be an H x W x 3 image (H, W >= 2), got {data.shape}")
        if not np.all(np.isfinite(data)) or data.min() < 0:
            raise BumpfitError("the environment map has negative, NaN or Inf pixels")
        self.T = T or array_namespace()
        self.array = data
        self.shape = data.shape[:2]
        self.data = self.T.Float(data.astype(np.float64 if self.T.double else np.float32).ravel())
        self._init_frame(to_world, scale)

    def eval(self, w):
        """Radiance arriving from world direction w (Dr.Jit Array3), scale included."""
        return self.eval_local(self.to_local(w)) * self.scale

    def eval_local(self, w):
        """The map's value towards w in its own frame (no scale)."""
        return latlong_bilinear(self.data, self.shape, w, self.T)

    def to_cubemap(self, res: int) -> "CubeMapEnvironment":
        """Resample into six faces (bilinear in the lat-long map)."""
        dirs = face_directions(res)
        u, v = latlong_uv_np(dirs)
        H, W = self.shape
        x, y = u * W - 0.5, np.clip(v * (H - 1), 0, H - 1)
        x0, y0 = np.floor(x).astype(int), np.minimum(np.floor(y).astype(int), H - 2)
        fx, fy = (x - x0)[..., None], (y - y0)[..., None]
        a = self.array
        g = lambda i, j: a[i, j % W]
        top = g(y0, x0) * (1 - fx) + g(y0, x0 + 1) * fx
        bot = g(y0 + 1, x0) * (1 - fx) + g(y0 + 1, x0 + 1) * fx
        return CubeMapEnvironment(top * (1 - fy) + bot * fy, T=self.T, to_world=self.rotation, scale=self.scale)

    def radiance_np(self) -> np.ndarray:
        """The map itself, (H, W, 3) in its own frame (no scale), for precomputations."""
        return self.array


class CubeMapEnvironment(_Rotated):
    """Six (R, R, 3) faces, +x -x +y -y +z -z (OpenGL convention), bilinear within a face, with
    a ``to_world`` rotation and a ``scale`` as for lat-long maps."""

    DRJIT_STRUCT = {"data": object, "_lighting": dict, "_framed": dict, "_rotation_inputs": object}

    def __init__(self, faces: np.ndarray, T=None, to_world=None, scale=1.0):
        from .._base.backend import array_namespace
        faces = check_faces(faces)
        if faces.shape[3] != 3:
            raise BumpfitError(f"cube-map faces must have 3 channels, got {faces.shape[3]}")
        self.T = T or array_namespace()
        if not np.all(np.isfinite(faces)) or faces.min() < 0:
            raise BumpfitError("the cube map has negative, NaN or Inf pixels")
        self.faces = faces
        self.res = faces.shape[1]
        self.data = self.T.Float(faces.astype(np.float64 if self.T.double else np.float32).ravel())
        self._init_frame(to_world, scale)

    def eval(self, w):
        return self.eval_local(self.to_local(w)) * self.scale

    def eval_local(self, w):
        face, s, t = face_coords(w, self.T)
        return self.T.Array3(*sample_faces(self.data, self.res, 3, face, s, t, self.T, bilinear=True))

    def to_latlong(self, height: int = 128, width: int = 256) -> LatLongEnvironment:
        """Resample into lat-long form (for Mitsuba's envmap), keeping the frame and scale."""
        d = latlong_directions(height, width).reshape(-1, 3)
        w = self.T.Array3(*(self.T.Float(d[:, c]) for c in range(3)))
        img = np.stack([np.array(c) for c in self.eval_local(w)], -1).reshape(height, width, 3)
        return LatLongEnvironment(img, T=self.T, to_world=self.rotation, scale=self.scale)

    def radiance_np(self, height: int | None = None) -> np.ndarray:
        """The map resampled to lat-long, (H, W, 3) in its own frame (no scale)."""
        height = height or max(16, 2 * self.res)
        return self.to_latlong(height, 2 * height).array

    @classmethod
    def from_strip(cls, strip: np.ndarray, T=None, **frame):
        """A horizontal strip image (R x 6R x 3), faces left to right in +x -x +y -y +z -z order."""
        strip = np.asarray(strip)
        if strip.ndim != 3 or strip.shape[1] != 6 * strip.shape[0]:
            raise BumpfitError(f"a cube-map strip must be R x 6R pixels, got {strip.shape[1]} x {strip.shape[0]}")
        R = strip.shape[0]
        return cls(np.stack([strip[:, k * R:(k + 1) * R] for k in range(6)]), T=T, **frame)

    def to_strip(self) -> np.ndarray:
        return np.concatenate(list(self.faces), axis=1)


def load_environment(path, to_world=None, scale=1.0, T=None) -> LatLongEnvironment:
    """A lat-long environment from an EXR or Radiance HDR file, checked: RGB, at least 2 x 2,
    finite and non-negative; a rotation for to_world, a positive scale."""
    from pathlib import Path
    from .._base.files import read_image
    path = Path(path)
    if path.suffix.lower() not in (".exr", ".hdr"):
        raise BumpfitError(f"{path}: an environment map must be a lat-long .exr or .hdr file")
    img = read_image(path)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise BumpfitError(f"{path}: an environment map must be an RGB image, got "
                           f"{1 if img.ndim == 2 else img.shape[2]} channel(s)")
    img = img[..., :3]
    if img.shape[0] < 2 or img.shape[1] < 2:
        raise BumpfitError(f"{path}: an environment map needs at least 2 x 2 pixels, got {img.shape[1]} x {img.shape[0]}")
    if not np.all(np.isfinite(img)):
        raise BumpfitError(f"{path}: the environment map has NaN or Inf pixels")
    if img.min() < 0:
        raise BumpfitError(f"{path}: the environment map has negative pixels")
    return LatLongEnvironment(img, T=T, to_world=to_world, scale=check_scale(scale))


def default_environment(height: int = 128, width: int = 256) -> np.ndarray:
    """An embedded procedural sky (no download): warm sun, blue sky gradient, horizon glow,
    a grey-green ground and a few coloured panels, so that reflections show orientation."""
    d = latlong_directions(height, width)
    y = d[..., 1:2]
    sky = np.where(y > 0, (1 - y) * np.array([0.9, 0.95, 1.0]) + y * np.array([0.25, 0.45, 0.95]),
                   np.array([0.28, 0.3, 0.22]) * (1 + 0.5 * y))
    glow = 0.6 * np.exp(-(y / 0.06) ** 2) * np.array([1.0, 0.85, 0.6])
    sun_dir = np.array([0.45, 0.7, 0.55]) / np.linalg.norm([0.45, 0.7, 0.55])
    sun = 40.0 * np.exp((d @ sun_dir - 1) / 0.0015)[..., None] * np.array([1.0, 0.9, 0.75])
    img = sky + glow + sun
    for centre, colour in (([1, 0.1, 0], [0.9, 0.15, 0.1]), ([-1, 0.1, 0.2], [0.1, 0.7, 0.2]), ([0, 0.2, 1], [0.15, 0.2, 0.9])):
        c = np.asarray(centre, float) / np.linalg.norm(centre)
        panel = np.exp((d @ c - 1) / 0.01)[..., None]
        img = img * (1 - panel) + panel * np.asarray(colour)
    return img.astype(np.float32)
