"""Cube-map addressing (OpenGL's face convention) shared by environment cube maps and the
lecture's normalization cube map.

Faces in order +x, -x, +y, -y, +z, -z; each face is R x R texels, row 0 at the top (t = 0).
For a direction with major axis m: s = (sc / |m| + 1) / 2, t = (tc / |m| + 1) / 2 with
(sc, tc) = +x: (-z, -y)  -x: (z, -y)  +y: (x, z)  -y: (x, -z)  +z: (x, -y)  -z: (-x, -y).
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from .._base.backend import lerp
from .._base.errors import BumpfitError


def face_coords(d, T):
    """(face index, s, t) in [0, 1] for Dr.Jit directions d (any length but zero)."""
    ax, ay, az = dr.abs(d.x), dr.abs(d.y), dr.abs(d.z)
    is_x = (ax >= ay) & (ax >= az)
    is_y = ~is_x & (ay >= az)
    pos_x, pos_y, pos_z = d.x > 0, d.y > 0, d.z > 0
    face = dr.select(is_x, dr.select(pos_x, 0, 1), dr.select(is_y, dr.select(pos_y, 2, 3), dr.select(pos_z, 4, 5)))
    face = T.UInt(face)
    ma = dr.select(is_x, ax, dr.select(is_y, ay, az))
    sc = dr.select(is_x, dr.select(pos_x, -d.z, d.z), dr.select(is_y, d.x, dr.select(pos_z, d.x, -d.x)))
    tc = dr.select(is_x, -d.y, dr.select(is_y, dr.select(pos_y, d.z, -d.z), -d.y))
    inv = 1.0 / dr.maximum(ma, 1e-30)
    return face, 0.5 * (sc * inv + 1.0), 0.5 * (tc * inv + 1.0)


def face_directions(res: int) -> np.ndarray:
    """(6, res, res, 3) unnormalised directions through each texel centre."""
    c = (np.arange(res) + 0.5) / res * 2 - 1
    t, s = np.meshgrid(c, c, indexing="ij")           # rows: t, columns: s
    one = np.ones_like(s)
    faces = [(one, -t, -s), (-one, -t, s), (s, one, t), (s, -one, -t), (s, -t, one), (-s, -t, -one)]
    return np.stack([np.stack(f, -1) for f in faces])


def check_faces(faces: np.ndarray) -> np.ndarray:
    faces = np.asarray(faces, dtype=np.float32)
    if faces.ndim == 3:
        faces = faces[..., None]
    if faces.ndim != 4 or faces.shape[0] != 6 or faces.shape[1] != faces.shape[2]:
        raise BumpfitError(f"a cube map needs 6 square faces, got an array of shape {faces.shape}")
    return faces


def sample_faces(data, res: int, channels: int, face, s, t, T, bilinear: bool):
    """Look up flat face data (6*res*res*channels) at (face, s, t); clamps within a face."""
    def fetch(i, j):
        i, j = dr.clip(i, 0, res - 1), dr.clip(j, 0, res - 1)
        base = (face * res * res + T.UInt(i) * res + T.UInt(j)) * channels
        return [dr.gather(T.Float, data, base + c) for c in range(channels)]
    x, y = s * res - 0.5, t * res - 0.5
    if not bilinear:
        return fetch(T.Int(dr.floor(y + 0.5)), T.Int(dr.floor(x + 0.5)))
    x0, y0 = dr.floor(x), dr.floor(y)
    fx, fy = x - x0, y - y0
    j0, i0 = T.Int(x0), T.Int(y0)
    f00, f01, f10, f11 = fetch(i0, j0), fetch(i0, j0 + 1), fetch(i0 + 1, j0), fetch(i0 + 1, j0 + 1)
    return [lerp(lerp(a, b, fx), lerp(c, e, fx), fy) for a, b, c, e in zip(f00, f01, f10, f11)]


class NormalizationCubeMap:
    """The lecture's lookup table: each texel stores the unit vector through its centre, so
    ``lookup(v)`` returns approximately v / |v| without a square root. Nearest lookup has an
    angular error of up to half a texel (about 45 / res degrees near face centres). ``bilinear``
    blends four unit vectors: smaller angular error, but the result is slightly shorter than
    unit length; both costs are measured, not hidden by a final normalize."""

    def __init__(self, resolution: int, bilinear: bool = False, T=None):
        from .._base.backend import array_namespace
        if resolution < 1:
            raise BumpfitError("a normalization cube map needs resolution >= 1")
        self.T = T or array_namespace()
        self.res, self.bilinear = int(resolution), bilinear
        dirs = face_directions(self.res)
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        self.data = self.T.Float(dirs.astype(np.float64 if self.T.double else np.float32).ravel())

    def lookup(self, v):
        face, s, t = face_coords(v, self.T)
        x, y, z = sample_faces(self.data, self.res, 3, face, s, t, self.T, self.bilinear)
        return self.T.Array3(x, y, z)
