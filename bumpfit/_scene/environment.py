"""Environment maps: lat-long and cube-map forms, the reflection lookup, and an embedded
procedural default.

Lat-long convention (Mitsuba's ``envmap``): for a world direction w, u = atan2(w_x, -w_z) / 2pi
(wrapped to [0, 1)) over texel-centred columns, v = acos(w_y) / pi with row 0 at +y and the last
row at -y (align-corners).
"""

from __future__ import annotations

import math

import drjit as dr
import numpy as np

from .cubemap import check_faces, face_coords, face_directions, sample_faces
from .._base.errors import BumpfitError


def reflect(incident, n):
    """Mirror direction of ``incident`` (pointing at the surface) about unit normal n:
    R = reflect(-eye, N) in the lecture's GLSL."""
    return incident - 2.0 * dr.dot(incident, n) * n


def latlong_uv_np(d: np.ndarray):
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    u = np.arctan2(d[..., 0], -d[..., 2]) / (2 * np.pi)
    return u - np.floor(u), np.arccos(np.clip(d[..., 1], -1, 1)) / np.pi


class LatLongEnvironment:
    """An (H, W, 3) radiance map in lat-long form."""

    DRJIT_STRUCT = {"data": object}     # traversable, so a frozen loss may read it

    def __init__(self, data: np.ndarray, T=None):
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

    def eval(self, w):
        """Radiance arriving from direction w (Dr.Jit Array3)."""
        T, (H, W) = self.T, self.shape
        w = dr.normalize(w)
        u = dr.atan2(w.x, -w.z) * (0.5 / math.pi)
        u = u - dr.floor(u)
        v = dr.safe_acos(dr.clip(w.y, -1.0, 1.0)) / math.pi
        x, y = u * W - 0.5, v * (H - 1)
        x0, y0 = dr.floor(x), dr.minimum(dr.floor(y), H - 2)
        fx, fy = x - x0, y - y0
        j0 = T.Int(x0)
        i0 = T.Int(y0)

        def fetch(i, j):
            j = (j % W + W) % W
            base = T.UInt(i * W + j) * 3
            return T.Array3(*(dr.gather(T.Float, self.data, base + c) for c in range(3)))
        top = dr.lerp(fetch(i0, j0), fetch(i0, j0 + 1), fx)
        bot = dr.lerp(fetch(i0 + 1, j0), fetch(i0 + 1, j0 + 1), fx)
        return dr.lerp(top, bot, fy)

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
        return CubeMapEnvironment(top * (1 - fy) + bot * fy, T=self.T)


class CubeMapEnvironment:
    """Six (R, R, 3) faces, +x -x +y -y +z -z (OpenGL convention), bilinear within a face."""

    DRJIT_STRUCT = {"data": object}

    def __init__(self, faces: np.ndarray, T=None):
        from .._base.backend import array_namespace
        faces = check_faces(faces)
        if faces.shape[3] != 3:
            raise BumpfitError(f"cube-map faces must have 3 channels, got {faces.shape[3]}")
        self.T = T or array_namespace()
        self.faces = faces
        self.res = faces.shape[1]
        self.data = self.T.Float(faces.astype(np.float64 if self.T.double else np.float32).ravel())

    def eval(self, w):
        face, s, t = face_coords(w, self.T)
        return self.T.Array3(*sample_faces(self.data, self.res, 3, face, s, t, self.T, bilinear=True))

    def to_latlong(self, height: int = 128, width: int = 256) -> LatLongEnvironment:
        """Resample into lat-long form (for Mitsuba's envmap)."""
        v = (np.arange(height) / (height - 1))[:, None]
        u = ((np.arange(width) + 0.5) / width)[None, :]
        th, ph = np.pi * v, 2 * np.pi * u
        d = np.stack(np.broadcast_arrays(np.sin(th) * np.sin(ph), np.cos(th), -np.sin(th) * np.cos(ph)), -1).reshape(-1, 3)
        w = self.T.Array3(*(self.T.Float(d[:, c]) for c in range(3)))
        rgb = self.eval(w)
        img = np.stack([np.array(c) for c in rgb], -1).reshape(height, width, 3)
        return LatLongEnvironment(img, T=self.T)

    @classmethod
    def from_strip(cls, strip: np.ndarray, T=None):
        """A horizontal strip image (R x 6R x 3), faces left to right in +x -x +y -y +z -z order."""
        strip = np.asarray(strip)
        if strip.ndim != 3 or strip.shape[1] != 6 * strip.shape[0]:
            raise BumpfitError(f"a cube-map strip must be R x 6R pixels, got {strip.shape[1]} x {strip.shape[0]}")
        R = strip.shape[0]
        return cls(np.stack([strip[:, k * R:(k + 1) * R] for k in range(6)]), T=T)

    def to_strip(self) -> np.ndarray:
        return np.concatenate(list(self.faces), axis=1)


def default_environment(height: int = 128, width: int = 256) -> np.ndarray:
    """An embedded procedural sky (no download): warm sun, blue sky gradient, horizon glow,
    a grey-green ground and a few coloured panels, so that reflections show orientation."""
    v = (np.arange(height) / (height - 1))[:, None]
    u = ((np.arange(width) + 0.5) / width)[None, :]
    theta, phi = np.pi * v, 2 * np.pi * u
    # direction with Mitsuba's convention: u = atan2(x, -z) / 2pi, v = acos(y) / pi
    d = np.stack(np.broadcast_arrays(np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)), -1)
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
