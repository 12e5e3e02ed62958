"""Synthetic photometric-stereo captures of a ball in the DiLiGenT layout, rendered by Mitsuba's
own BSDFs (``diffuse``, ``roughplastic``, the built-in ``bumpmap`` over a ``bitmap`` height), so
that the sphere fit meets images that share no shading code with bumpfit's shader.

What a capture holds (the layout ``_capture.diligent`` reads): NNN.png (16-bit, linear),
filenames.txt, light_directions.txt (towards the lights, DiLiGenT axes: x right, y up, z toward
the viewer), light_intensities.txt, mask.png, Normal_gt.mat (key Normal_gt, H x W x 3), and,
beyond DiLiGenT, height_true.exr (the bump's d(u, v) in units of the radius, on the fit's
lat-long map) and ball.json (what was rendered).

Rendering: Mitsuba's ``orthographic`` sensor framed so that one pixel is 1 / r of the radius,
the unit sphere at the origin with bumpfit's default orientation (pole +y, seam -z), one
``directional`` emitter per image, the ``direct`` integrator, a box filter and a stratified
sampler (the images are pixel averages). Radiance = png / intensity with intensity = the
emitter's irradiance x the gain that maps the brightest pixel to 0.95.

The bump: Mitsuba's bumpmap tilts the normal by the bilinear texture's derivative (Blinn's
tangent-plane model); its two departures from the textbook model, the shadow-terminator
softening and the flipping of normals that face away from the viewer, are turned off, and its
one wrap mode is ``clamp`` (the sphere's u seam sits at the back, unseen; v must not join the
poles). Normal_gt is the normalised mean over each pixel of that normal at 8 x 8 sub-pixel
points, computed from the same geometry; ``normal_agreement`` measures how well it and
Mitsuba's own ``aov`` shading normals explain Mitsuba's images.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .._base.errors import BumpfitError


@dataclass(frozen=True)
class Ball:
    name: str
    bsdf: str = "diffuse"                   # diffuse | roughplastic (Mitsuba plugins)
    albedo: tuple = (0.75, 0.55, 0.35)      # diffuse reflectance
    alpha: float = 0.15                     # roughplastic's GGX roughness
    bump_depth: float = 0.0                 # peel depth, radius units (0: a smooth ball)
    texels: tuple = (128, 256)              # the height map, H x W over the whole sphere
    pit_radius: float = 0.08                # peel pits, radians on the sphere
    seed: int = 0


@dataclass(frozen=True)
class Framing:
    width: int = 200
    height: int = 200
    centre: tuple = (101.3, 98.6)           # pixels (x right, y down), off the pixel grid on purpose
    radius: float = 88.0                    # pixels
    spp: int = 64                           # stratified samples per pixel (a square number)


BALLS = {
    "smooth": Ball("smooth"),
    "glossy": Ball("glossy", bsdf="roughplastic"),
    "bumpy": Ball("bumpy", bump_depth=0.006),
}


def bump_height(ball: Ball):
    """The bump d(u, v) in radius units (H x W), or None: a seeded orange peel of depth ``bump_depth``."""
    if not ball.bump_depth:
        return None
    from .._scene.height import orange_peel
    return ball.bump_depth * orange_peel(*ball.texels, seed=ball.seed, pit_radius=ball.pit_radius)


def _camera(framing: Framing):
    from .._capture.circle import Circle
    from .._fit.capture_sphere import Crop, sphere_camera
    circle = Circle(cx=framing.centre[0], cy=framing.centre[1], r=framing.radius)
    return sphere_camera(circle, Crop(0, 0, framing.width, framing.height))


def sensor_dict(framing: Framing) -> dict:
    """Mitsuba's orthographic sensor with the same pixels as bumpfit's camera for this framing:
    its local x runs to the image's left and its [-1, 1] square spans the width, so a scale of
    W / (2 r) makes a pixel 1 / r of the radius."""
    import mitsuba as mi
    cam = _camera(framing)
    s = cam.ortho_half_width
    n = int(round(math.sqrt(framing.spp)))
    if n * n != framing.spp:
        raise BumpfitError(f"spp must be a square number for the stratified sampler, got {framing.spp}")
    return {"type": "orthographic",
            "to_world": mi.ScalarTransform4f().look_at(origin=list(cam.origin), target=list(cam.target),
                                                      up=list(cam.up)) @ mi.ScalarTransform4f().scale([s, s, 1.0]),
            "film": {"type": "hdrfilm", "width": framing.width, "height": framing.height,
                     "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": "stratified", "sample_count": framing.spp}}


def bsdf_dict(ball: Ball) -> dict:
    import mitsuba as mi
    rgb = {"type": "rgb", "value": list(map(float, ball.albedo))}
    if ball.bsdf == "diffuse":
        base = {"type": "diffuse", "reflectance": rgb}
    elif ball.bsdf == "roughplastic":
        base = {"type": "roughplastic", "distribution": "ggx", "alpha": float(ball.alpha), "diffuse_reflectance": rgb}
    else:
        raise BumpfitError(f"unknown ball BSDF {ball.bsdf!r}; choose diffuse or roughplastic")
    d = bump_height(ball)
    if d is None:
        return base
    texture = {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(d, np.float32)[..., None]), "raw": True,
               "filter_type": "bilinear", "wrap_mode": "clamp"}
    return {"type": "bumpmap", "texture": texture, "scale": 1.0, "bsdf": base,
            "flip_invalid_normals": False, "use_shadowing_function": False}


def scene_dict(ball: Ball, framing: Framing, integrator=None) -> dict:
    from .._scene.geometry import Sphere
    return {"type": "scene", "integrator": integrator or {"type": "direct"}, "sensor": sensor_dict(framing),
            "ball": dict(Sphere().mitsuba_dict(), bsdf=bsdf_dict(ball)),
            "sun": {"type": "directional", "direction": [0.0, 0.0, -1.0],
                    "irradiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}}


def render_ball(ball: Ball, framing: Framing, directions, irradiance, progress=False):
    """One Mitsuba image (H, W, 3) per light; directions point towards the lights."""
    import mitsuba as mi
    from tqdm.auto import tqdm
    scene = mi.load_dict(scene_dict(ball, framing))
    params = mi.traverse(scene)
    images = []
    for k in tqdm(range(len(directions)), desc=f"render {ball.name}", disable=not progress, unit="img"):
        travel = -np.asarray(directions[k], float)
        up = [0.0, 1.0, 0.0] if abs(travel[1]) < 0.9 else [1.0, 0.0, 0.0]
        params["sun.to_world"] = mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=travel.tolist(), up=up)
        params["sun.irradiance.value"] = mi.Color3f(*map(float, irradiance[k]))
        params.update()
        images.append(np.array(mi.render(scene, params, spp=framing.spp, seed=k), dtype=np.float64)[..., :3])
    return images


def disc_mask(framing: Framing):
    """Pixels whose centre lies inside the silhouette circle."""
    y, x = np.mgrid[0:framing.height, 0:framing.width]
    cx, cy = framing.centre
    return (x + 0.5 - cx) ** 2 + (y + 0.5 - cy) ** 2 < framing.radius ** 2


def true_normals(ball: Ball, framing: Framing, supersample=8, centre_only=False):
    """Image-space normals of the ball (its bump by Blinn's tangent-plane model on the bilinear
    texture, as Mitsuba's bumpmap): the normalised mean over ss x ss points of each pixel, or
    the value at the pixel centre. Zero off the mask."""
    from .._base.backend import array_namespace
    from .._fit.capture_sphere import pixel_normals
    from .._fit.config import FitConfig
    from .._scene.geometry import Sphere
    from .._scene.scene import Scene
    T = array_namespace()
    d = bump_height(ball)
    height = np.zeros(ball.texels) if d is None else d
    scene = Scene(surface=Sphere(), height=None, camera=_camera(framing))
    n, _ = pixel_normals(scene, height, FitConfig(normal_model="tangent", scheme="bilinear"), T,
                         1 if centre_only else supersample)
    return np.where(disc_mask(framing)[..., None], n, 0.0)


def aov_normals(ball: Ball, framing: Framing):
    """Mitsuba's own shading normals (``aov`` integrator, sh_normal), pixel means, renormalised.
    For the bumpmap they come in the unperturbed shading frame (s along dp_du, n the sphere's
    normal); the geometric normal and dp_du AOVs rebuild that frame in world space."""
    import mitsuba as mi
    integ = {"type": "aov", "aovs": "sh:sh_normal,gn:geo_normal,du:dp_du"}
    scene = mi.load_dict(scene_dict(ball, framing, integrator=integ))
    out = np.array(mi.render(scene, spp=framing.spp), dtype=np.float64)
    local, n, du = out[..., 0:3], out[..., 3:6], out[..., 6:9]
    if ball.bump_depth:
        n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-30)
        s = du - n * np.sum(n * du, -1, keepdims=True)
        s /= np.maximum(np.linalg.norm(s, axis=-1, keepdims=True), 1e-30)
        t = np.cross(n, s)
        world = local[..., :1] * s + local[..., 1:2] * t + local[..., 2:3] * n
    else:
        world = local
    world /= np.maximum(np.linalg.norm(world, axis=-1, keepdims=True), 1e-30)
    return np.where(disc_mask(framing)[..., None], world, 0.0)


def normal_agreement(images, directions, irradiance, albedo, normals, mask, min_cos=0.15):
    """How well a normal field explains Lambertian images: mean |image - albedo/pi E max(n.l, 0)|
    over mask pixels and lights that light them well (n.l >= min_cos), relative to the mean image."""
    res, ref = [], []
    for img, l, E in zip(images, directions, irradiance):
        ndl = normals @ np.asarray(l, float)
        use = mask & (ndl >= min_cos)
        pred = np.asarray(albedo)[None, :] / math.pi * np.asarray(E)[None, :] * ndl[use][:, None]
        res.append(np.abs(img[use] - pred).ravel())
        ref.append(img[use].ravel())
    return float(np.concatenate(res).mean() / np.concatenate(ref).mean())


def read_light_set(folder):
    """Light directions and intensities of an existing DiLiGenT-layout folder (e.g. the bunny sets)."""
    folder = Path(folder)
    try:
        L = np.loadtxt(folder / "light_directions.txt", ndmin=2)
        E = np.loadtxt(folder / "light_intensities.txt", ndmin=2)
    except OSError as e:
        raise BumpfitError(f"cannot read the light set in {folder}: {e}") from None
    return L / np.linalg.norm(L, axis=1, keepdims=True), E


def grid_lights(count=96, max_polar_deg=45.0, seed=0):
    """A DiLiGenT-like light set: ``count`` directions on a jittered grid within ``max_polar_deg``
    of the view axis, unit irradiance (for size and timing runs, where the directions matter little)."""
    rng = np.random.default_rng(seed)
    side = int(math.ceil(math.sqrt(count * 4 / math.pi)))
    xs = np.linspace(-1, 1, side)
    pts = np.array([(x, y) for y in xs for x in xs if x * x + y * y <= 1.0])
    pts = pts[np.round(np.linspace(0, len(pts) - 1, count)).astype(int)]
    pts = pts + rng.uniform(-0.02, 0.02, pts.shape)
    s = math.sin(math.radians(max_polar_deg))
    xy = pts * s
    L = np.column_stack([xy, np.sqrt(np.clip(1 - (xy ** 2).sum(1), 0, None))])
    return L, np.ones((count, 3))


@dataclass
class CaptureInfo:
    folder: Path
    ball: Ball
    framing: Framing
    seconds: float
    gain: float
    agreement: dict = field(default_factory=dict)


def write_capture(folder, ball: Ball, framing: Framing, directions, intensities, progress=False,
                  measure_normals=False) -> CaptureInfo:
    """Render and write one capture (the folder must not exist, or be empty)."""
    import time
    import scipy.io
    from .._base.files import atomic_path, write_exr, write_json, write_png16
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if any(folder.iterdir()):
        raise BumpfitError(f"{folder} is not empty")
    t0 = time.perf_counter()
    directions = np.asarray(directions, float)
    intensities = np.asarray(intensities, float)
    images = render_ball(ball, framing, directions, intensities, progress=progress)
    seconds = time.perf_counter() - t0
    gain = 0.95 / max(max(float(img.max()) for img in images), 1e-12)
    names = []
    for k, img in enumerate(images):
        names.append(f"{k + 1:03d}.png")
        write_png16(folder / names[-1], img * gain)
    (folder / "filenames.txt").write_text("\n".join(names) + "\n")
    np.savetxt(folder / "light_directions.txt", directions, fmt="%.8f")
    np.savetxt(folder / "light_intensities.txt", intensities * gain, fmt="%.8e")
    mask = disc_mask(framing)
    write_png16(folder / "mask.png", mask.astype(float))
    normals = true_normals(ball, framing)
    with atomic_path(folder / "Normal_gt.mat", suffix=".mat") as tmp:
        scipy.io.savemat(tmp, {"Normal_gt": normals})
    d = bump_height(ball)
    if d is not None:
        write_exr(folder / "height_true.exr", d.astype(np.float32))
    info = CaptureInfo(folder=folder, ball=ball, framing=framing, seconds=seconds, gain=gain)
    if measure_normals and ball.bsdf == "diffuse":
        candidates = {"analytic_pixel_mean": normals, "analytic_pixel_centre": true_normals(ball, framing, centre_only=True),
                      "mitsuba_aov_sh_normal": aov_normals(ball, framing)}
        info.agreement = {k: normal_agreement(images, directions, intensities, ball.albedo, v, mask)
                          for k, v in candidates.items()}
        from .._scene.normals import angular_errors_deg
        info.agreement["aov_vs_analytic_mean_deg"] = float(angular_errors_deg(
            candidates["mitsuba_aov_sh_normal"][mask], normals[mask]).mean())
    write_json(folder / "ball.json", {"ball": asdict(ball), "framing": asdict(framing), "gain": gain,
                                      "render_seconds": seconds, "normal_agreement": info.agreement,
                                      "height_true": "height_true.exr (radius units)" if d is not None else None})
    return info
