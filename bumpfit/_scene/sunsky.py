"""A licence-free, physically based environment: Mitsuba's ``sunsky`` emitter (Hosek-Wilkie sky
and a sun disk) baked into a lat-long map at run time.

Point-sampling the emitter at texel centres gets the sun wrong: its disk (about 0.54 degrees)
is a third of a texel at 128 x 256, so a bake either misses it or, when a centre lands inside,
overstates its power by the texel's solid angle over the disk's (about 9x). So the sky is baked
with the sun off, and the sun's irradiance, integrated on a fine grid over its disk, is
deposited into the four texels around its direction (bilinear weights, divided by their solid
angle): the map then carries the sun's power exactly, spread over about two texels.
"""

from __future__ import annotations

import math

import numpy as np

from .._base.errors import BumpfitError
from .environment import latlong_directions, latlong_solid_angles


def sun_direction(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """World direction (y up) towards a sun at an elevation above the horizon and an azimuth
    measured from -z towards +x (the lat-long map's u = 0 towards u = 0.25)."""
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    return np.array([math.cos(el) * math.sin(az), math.sin(el), -math.cos(el) * math.cos(az)])


def _eval(emitter, dirs):
    import drjit as dr
    import mitsuba as mi
    si = dr.zeros(mi.SurfaceInteraction3f, len(dirs))
    si.wi = mi.Vector3f(*(-np.asarray(dirs, np.float32).T))
    return np.array(emitter.eval(si), dtype=np.float64).T


def sunsky_emitter(elevation_deg: float = 40.0, azimuth_deg: float = 60.0, turbidity: float = 3.0,
                   ground_albedo: float = 0.3, to_world=None) -> dict:
    """Mitsuba's own ``sunsky`` emitter as a scene-dict entry, in the frame of the lat-long map
    bake_sunsky makes of it, turned by ``to_world`` (4 x 4, the map's own rotation): a renderer
    can light a scene with the emitter itself (its sun disk sampled as Mitsuba does) while a
    fit is told only the baked map."""
    import mitsuba as mi
    # sunsky's own frame is z up: rotate it so that z becomes y
    frame = mi.ScalarTransform4f().rotate([1, 0, 0], -90.0)
    s = sun_direction(elevation_deg, azimuth_deg)
    if to_world is not None:
        M = np.asarray(to_world, float)
        frame = mi.ScalarTransform4f(M.tolist()) @ frame
        s = M[:3, :3] @ s           # sunsky takes its sun's direction in world space
    return {"type": "sunsky", "to_world": frame, "sun_direction": [float(c) for c in s],
            "turbidity": float(turbidity), "albedo": float(ground_albedo)}


def bake_sunsky(height: int = 128, width: int = 256, elevation_deg: float = 40.0, azimuth_deg: float = 60.0,
                turbidity: float = 3.0, ground_albedo: float = 0.3, sun_scale: float = 1.0,
                sky_scale: float = 1.0) -> np.ndarray:
    """An (H, W, 3) float32 lat-long map of Mitsuba's sunsky (y up, Mitsuba's envmap layout).
    Needs the Mitsuba variant set (bumpfit.init)."""
    import mitsuba as mi
    if not (0 < elevation_deg < 90):
        raise BumpfitError(f"the sun's elevation must be between 0 and 90 degrees, got {elevation_deg}")
    if not (1 <= turbidity <= 10) or not (0 <= ground_albedo <= 1):
        raise BumpfitError("sunsky needs turbidity in [1, 10] and a ground albedo in [0, 1]")
    s = sun_direction(elevation_deg, azimuth_deg)
    common = sunsky_emitter(elevation_deg, azimuth_deg, turbidity, ground_albedo)
    sky_only = mi.load_dict(dict(common, sun_scale=0.0, sky_scale=float(sky_scale)))
    with_sun = mi.load_dict(dict(common, sun_scale=float(sun_scale), sky_scale=0.0))
    dirs = latlong_directions(height, width)
    img = _eval(sky_only, dirs.reshape(-1, 3)).reshape(height, width, 3)
    if sun_scale > 0:
        # the sun's irradiance at normal incidence, integrated over a 1.2-degree square around it
        t = np.cross(s, [0.0, 1.0, 0.0])
        t /= np.linalg.norm(t)
        b = np.cross(s, t)
        n, half = 96, math.radians(0.6)
        g = (np.arange(n) + 0.5) / n * 2 * half - half
        gu, gv = np.meshgrid(g, g)
        d = s[None] + gu.reshape(-1, 1) * t + gv.reshape(-1, 1) * b
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        cell = (2 * half / n) ** 2
        e_sun = (_eval(with_sun, d) * (d @ s)[:, None]).sum(0) * cell
        # deposit it bilinearly around its (u, v), as radiance over each texel's solid angle
        u = (math.atan2(s[0], -s[2]) / (2 * math.pi)) % 1.0
        v = math.acos(s[1]) / math.pi
        x, y = u * width - 0.5, v * (height - 1)          # as the map is read: columns texel-centred, rows corner-aligned
        x0, y0 = math.floor(x), math.floor(y)
        omega = latlong_solid_angles(height, width)
        for dy, wy in ((0, 1 - (y - y0)), (1, y - y0)):
            for dx, wx in ((0, 1 - (x - x0)), (1, x - x0)):
                i, j = min(y0 + dy, height - 1), (x0 + dx) % width
                img[i, j] += wx * wy * e_sun / omega[i, j]
    return img.astype(np.float32)
