"""Surfaces with exact differential geometry: p, p_u, p_v, n, n_u, n_v at (u, v).

Both follow Mitsuba's own parametrisations, so a height map lines up texel for texel between the
shader and Mitsuba:

* Sphere: in its local frame u = phi / 2pi, v = theta / pi about the local z axis (the poles).
  ``pole`` names the world direction of local +z (theta = 0, row 0 of the height map); the
  default +y puts an orange's stem at the top. p_u = 2pi r (-y, x, 0)_local vanishes at the poles.
* Quad: Mitsuba's ``rectangle``, local [-1, 1]^2 in the xy plane, u = (x + 1) / 2,
  v = (y + 1) / 2, normal +z local. Flat, so n_u = n_v = 0 and Blinn's approximation is exact.

``orientation`` is the sign s with s (p_u x p_v) . n > 0 (n the outward normal): -1 for the
sphere in this parametrisation, +1 for the quad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import drjit as dr
import numpy as np

from .._base.errors import BumpfitError


def _orthonormal_frame(forward, hint):
    """A right-handed rotation matrix (columns ex, ey, ez) with ez = forward."""
    ez = np.asarray(forward, float)
    if np.linalg.norm(ez) == 0:
        raise BumpfitError("a surface axis must be a non-zero vector")
    ez = ez / np.linalg.norm(ez)
    ex = np.asarray(hint, float) - ez * np.dot(hint, ez)
    if np.linalg.norm(ex) < 1e-6:  # hint parallel to the axis: pick any perpendicular
        ex = np.cross(ez, [1.0, 0, 0] if abs(ez[0]) < 0.9 else [0, 1.0, 0])
    ex = ex / np.linalg.norm(ex)
    ey = np.cross(ez, ex)
    return np.stack([ex, ey, ez], axis=1)


@dataclass
class SurfacePoint:
    """Differential geometry at a hit (all world space, Dr.Jit arrays)."""
    p: object
    p_u: object
    p_v: object
    n: object
    n_u: object
    n_v: object
    uv: object


def _mat_vec(m, v, T):
    """Apply a numpy 3x3 matrix to a Dr.Jit Array3 (as Python floats: numpy scalars would
    try to broadcast the Dr.Jit array)."""
    m = np.asarray(m, float).tolist()
    return T.Array3(*(m[i][0] * v.x + m[i][1] * v.y + m[i][2] * v.z for i in range(3)))


@dataclass
class Sphere:
    center: tuple = (0.0, 0.0, 0.0)
    radius: float = 1.0
    pole: tuple = (0.0, 1.0, 0.0)       # world direction of theta = 0 (the stem)
    seam: tuple = (0.0, 0.0, -1.0)      # world direction of u = 0 (phi = 0), projected
    rotation: np.ndarray = field(init=False, repr=False)

    orientation = -1.0
    wrap_u = True                       # u is periodic on the sphere

    def __post_init__(self):
        if not self.radius > 0:
            raise BumpfitError(f"sphere radius must be positive, got {self.radius}")
        self.rotation = _orthonormal_frame(self.pole, self.seam)

    def to_world_matrix(self) -> np.ndarray:
        """4x4 local-to-world matrix as Mitsuba's sphere wants it (unit sphere -> this one)."""
        m = np.eye(4)
        m[:3, :3] = self.rotation * self.radius
        m[:3, 3] = self.center
        return m

    def intersect(self, o, d, T):
        """Nearest positive hit of rays o + t d (d unit). Returns (t, hit mask)."""
        c = T.vec3(self.center)
        oc = o - c
        b = dr.dot(oc, d)
        disc = b * b - (dr.squared_norm(oc) - self.radius ** 2)
        hit = disc >= 0
        sq = dr.safe_sqrt(disc)
        t0, t1 = -b - sq, -b + sq
        t = dr.select(t0 > 1e-6, t0, t1)
        hit &= t > 1e-6
        return dr.select(hit, t, 0.0), hit

    def uv_of(self, p, T):
        """(u, v) of world points on the sphere."""
        local = _mat_vec(self.rotation.T, (p - T.vec3(self.center)) / self.radius, T)
        phi = dr.atan2(local.y, local.x)
        phi = dr.select(phi < 0, phi + 2 * math.pi, phi)
        theta = dr.safe_acos(dr.clip(local.z, -1.0, 1.0))
        return T.Array2(phi / (2 * math.pi), theta / math.pi)

    def point(self, uv, T) -> SurfacePoint:
        """Exact differential geometry at (u, v)."""
        phi, theta = 2 * math.pi * uv.x, math.pi * uv.y
        sp, cp = dr.sincos(phi)
        st, ct = dr.sincos(theta)
        r, R = self.radius, self.rotation
        n_local = T.Array3(st * cp, st * sp, ct)
        n = _mat_vec(R, n_local, T)
        p = T.vec3(self.center) + r * n
        # d/du of r n_local = 2pi r (-st sp, st cp, 0); d/dv = pi r (ct cp, ct sp, -st)
        n_u = _mat_vec(R, T.Array3(-st * sp, st * cp, 0.0) * (2 * math.pi), T)
        n_v = _mat_vec(R, T.Array3(ct * cp, ct * sp, -st) * math.pi, T)
        return SurfacePoint(p=p, p_u=r * n_u, p_v=r * n_v, n=n, n_u=n_u, n_v=n_v, uv=uv)

    def mitsuba_dict(self) -> dict:
        import mitsuba as mi
        return {"type": "sphere", "to_world": mi.ScalarTransform4f(self.to_world_matrix().tolist())}


@dataclass
class Quad:
    """A flat rectangle: center, unit normal, in-plane 'up' hint, half extents (world units)."""
    center: tuple = (0.0, 0.0, 0.0)
    normal: tuple = (0.0, 0.0, 1.0)
    up: tuple = (0.0, 1.0, 0.0)          # world direction of +v
    half_size: tuple = (1.0, 1.0)
    rotation: np.ndarray = field(init=False, repr=False)

    orientation = 1.0
    wrap_u = False                       # the polygon's height map is clamped at its edges

    def __post_init__(self):
        if not (self.half_size[0] > 0 and self.half_size[1] > 0):
            raise BumpfitError(f"quad half sizes must be positive, got {self.half_size}")
        # columns: local x (u), local y (v), local z (normal)
        frame = _orthonormal_frame(self.normal, self.up)   # ex ~ up
        self.rotation = np.stack([-frame[:, 1], frame[:, 0], frame[:, 2]], axis=1)

    def to_world_matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation @ np.diag([self.half_size[0], self.half_size[1], 1.0])
        m[:3, 3] = self.center
        return m

    def intersect(self, o, d, T):
        c, nrm = T.vec3(self.center), T.vec3(self.rotation[:, 2])
        denom = dr.dot(d, nrm)
        ok = dr.abs(denom) > 1e-12
        t = dr.dot(c - o, nrm) / dr.select(ok, denom, 1.0)
        hit = ok & (t > 1e-6)
        uv = self.uv_of(o + t * d, T)
        hit &= (uv.x >= 0) & (uv.x <= 1) & (uv.y >= 0) & (uv.y <= 1)
        return dr.select(hit, t, 0.0), hit

    def uv_of(self, p, T):
        local = _mat_vec(self.rotation.T, p - T.vec3(self.center), T)
        return T.Array2(0.5 * local.x / self.half_size[0] + 0.5, 0.5 * local.y / self.half_size[1] + 0.5)

    def point(self, uv, T) -> SurfacePoint:
        R, (hx, hy) = self.rotation, self.half_size
        ex, ey, ez = (T.vec3(R[:, i]) for i in range(3))
        p = T.vec3(self.center) + (2 * uv.x - 1) * hx * ex + (2 * uv.y - 1) * hy * ey
        zero = dr.zeros(T.Array3, dr.width(uv.x))
        n = ez + zero  # broadcast to the batch
        return SurfacePoint(p=p, p_u=2 * hx * ex + zero, p_v=2 * hy * ey + zero, n=n,
                            n_u=zero, n_v=zero, uv=uv)

    def mitsuba_dict(self) -> dict:
        import mitsuba as mi
        return {"type": "rectangle", "to_world": mi.ScalarTransform4f(self.to_world_matrix().tolist())}
