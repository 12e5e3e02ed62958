"""The sphere model on a photometric-stereo capture: a ball seen by an orthographic camera under
directional lights, fitted as bumpfit's sphere carrying a height field d(u, v).

Geometry, from the capture alone:
- the ball's silhouette circle (centre (cx, cy), radius r, pixels; ``_capture.circle``);
- world units of the radius, the sphere at the origin, DiLiGenT's axes (x right, y up, z toward
  the viewer): pixel (i, j) looks along -z at X = (j + 0.5 - cx) / r, Y = (cy - i - 0.5) / r;
- the camera sees only the circle's bounding box (plus a margin): pixels off the ball cost
  time and say nothing;
- bumpfit's default sphere (pole +y, seam -z) puts the view axis +z on the equator at
  (u, v) = (0.5, 0.5), 90 degrees from both poles and 180 degrees from the seam, so the visible
  hemisphere is u in [0.25, 0.75], the middle half of the lat-long map, with the poles at the
  top and bottom of the silhouette where the view grazes anyway (``view_axis_uv`` checks it).

Photometry: radiance = png / 65535 / intensity (the reader), so every light is a directional
light of unit irradiance and the fitted albedo is the reflectance in the shader's units
(f = albedo / pi). The radiance is divided by one number (``radiance_scale``) that brings the
albedo near the fit's starting value 0.5; fitted albedo and lobe are scaled back for output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._base.errors import BumpfitError

MIN_LIGHTS = 3
CROP_MARGIN_PX = 2


@dataclass(frozen=True)
class Crop:
    """The image window the fit renders: rows y0 .. y0 + height, columns x0 .. x0 + width."""
    x0: int
    y0: int
    width: int
    height: int

    def take(self, image):
        return image[..., self.y0:self.y0 + self.height, self.x0:self.x0 + self.width, :] if image.ndim >= 3 \
            else image[self.y0:self.y0 + self.height, self.x0:self.x0 + self.width]

    def paste(self, window, shape, fill=0.0):
        out = np.full(tuple(shape) + window.shape[2:], fill, dtype=np.float64)
        out[self.y0:self.y0 + self.height, self.x0:self.x0 + self.width] = window
        return out


def crop_around(circle, image_shape, margin=CROP_MARGIN_PX) -> Crop:
    H, W = image_shape
    x0 = max(0, int(math.floor(circle.cx - circle.r)) - margin)
    y0 = max(0, int(math.floor(circle.cy - circle.r)) - margin)
    x1 = min(W, int(math.ceil(circle.cx + circle.r)) + margin)
    y1 = min(H, int(math.ceil(circle.cy + circle.r)) + margin)
    return Crop(x0=x0, y0=y0, width=x1 - x0, height=y1 - y0)


def sphere_camera(circle, crop: Crop):
    """The orthographic camera whose pixels are the crop's, for the unit sphere at the origin."""
    from .._scene.scene import Camera
    r = float(circle.r)
    ox = (crop.x0 + crop.width / 2 - circle.cx) / r
    oy = (circle.cy - crop.y0 - crop.height / 2) / r
    return Camera(origin=(ox, oy, 3.0), target=(ox, oy, 0.0), up=(0.0, 1.0, 0.0), width=crop.width,
                  height=crop.height, orthographic=True, ortho_half_width=crop.width / (2 * r))


def view_axis_uv(sphere):
    """(u, v) of the view axis +z on the sphere's map, and its angle from the nearer pole (deg)."""
    local = sphere.rotation.T @ np.array([0.0, 0.0, 1.0])
    phi = math.atan2(local[1], local[0]) % (2 * math.pi)
    theta = math.acos(float(np.clip(local[2], -1, 1)))
    return (phi / (2 * math.pi), theta / math.pi), math.degrees(min(theta, math.pi - theta))


def default_texels(radius_px: float):
    """A lat-long map whose texels are about 2 px at the centre of the view: H the power of two
    nearest pi r / 2, W = 2 H (the visible hemisphere is the middle half of the columns)."""
    H = int(2 ** round(math.log2(max(math.pi * radius_px / 2, 4))))
    return H, 2 * H


def radiance_scale(data) -> float:
    """One number that brings the albedo of ``radiance / scale`` near 0.5: radiance is at most
    albedo / pi, so pi x (median over the mask of each pixel's brightest observation) / 0.5."""
    grey = data.radiance.mean(-1)[:, data.mask]            # K, P
    peak = float(np.median(grey.max(0))) if grey.size else 0.0
    return max(math.pi * peak / 0.5, 1e-12)


@dataclass
class SphereFit:
    circle: object
    crop: Crop
    scene: object                 # the fitted scene (sphere, height, albedo texture), camera on the crop
    result: object                # the driver's FitResult (height in radius units, renders of the crop)
    normals: np.ndarray           # H, W, 3 image-space normals (x right, y up, z to the viewer); 0 off the mask
    albedo: np.ndarray            # H, W, 3 image-space albedo (f = albedo / pi), 0 off the mask
    error_map: np.ndarray | None  # H, W angular error (deg) against Normal_gt, NaN off the mask
    renders: list                 # K fitted images (H, W, 3) in the capture's radiance units, 0 off the crop
    metrics: dict
    scale: float


def capture_scene(circle, crop, lights, T, ior=None):
    from .._scene.geometry import Sphere
    from .._scene.scene import DirectionalLight, Material, Scene
    material = Material(albedo=(0.5, 0.5, 0.5), ks=0.0, shininess=32.0, ior=ior)
    return Scene(surface=Sphere(), height=None, material=material,
                 lights=[DirectionalLight(direction=tuple(map(float, l)), irradiance=(1.0, 1.0, 1.0)) for l in lights],
                 camera=sphere_camera(circle, crop), name="capture")


def pixel_normals(scene, height_world, cfg, T, supersample):
    """Unit normals of the sphere + height at the camera's pixels (mean over ss x ss samples,
    renormalised), and the fraction of each pixel's samples on the sphere."""
    from dataclasses import replace
    from .._render.shader import shade_normals, trace
    from .._scene.height import HeightField
    fitted = replace(scene, height=HeightField(np.asarray(height_world, np.float64), 1.0, scene.surface.wrap_u, T=T))
    hits = trace(fitted, T, supersample)
    n, _ = shade_normals(fitted, hits, T, cfg.normal_model, cfg.scheme)
    cam = scene.camera
    hit = np.array(hits.hit, dtype=bool).reshape(cam.height * cam.width, -1)
    nn = np.stack([np.array(c, dtype=np.float64) for c in n], -1).reshape(cam.height * cam.width, -1, 3)
    total = (nn * hit[..., None]).sum(1)
    length = np.linalg.norm(total, axis=-1, keepdims=True)
    unit = np.where(length > 0, total / np.maximum(length, 1e-30), 0.0)
    return unit.reshape(cam.height, cam.width, 3), hit.mean(1).reshape(cam.height, cam.width)


def rim_normals(circle, shape):
    """The sphere's own normal at every pixel, put on the silhouette (n_z = 0) outside the circle:
    what a mask pixel just off the fitted circle gets."""
    H, W = shape
    y, x = np.mgrid[0:H, 0:W]
    X, Y = (x + 0.5 - circle.cx) / circle.r, (circle.cy - y - 0.5) / circle.r
    rho = np.hypot(X, Y)
    Z = np.sqrt(np.clip(1 - rho ** 2, 0, None))
    s = np.where(rho > 1, 1 / np.maximum(rho, 1e-30), 1.0)
    return np.stack([X * s, Y * s, Z], -1)


def pixel_albedo(scene, albedo_texels, T, supersample=1):
    """The fitted per-texel albedo (H_t, W_t, 3) at the camera's pixels (bilinear in (u, v),
    averaged over a pixel's samples on the sphere); 0 where no sample hits."""
    from .._render.shader import trace
    from .._scene.height import HeightField
    hits = trace(scene, T, supersample)
    cam = scene.camera
    hit = np.array(hits.hit, dtype=bool).reshape(cam.height * cam.width, -1)
    chans = []
    for c in range(3):
        hf = HeightField(np.asarray(albedo_texels[..., c], np.float64), 1.0, scene.surface.wrap_u, T=T)
        a = np.array(hf.eval(hits.sp.uv, "bilinear")[0], dtype=np.float64).reshape(hit.shape)
        chans.append((a * hit).sum(1) / np.maximum(hit.sum(1), 1))
    return np.stack(chans, -1).reshape(cam.height, cam.width, 3)


def fit_sphere_capture(data, cfg, height_scale, *, circle=None, truth=None, fresnel_ior=None, checkpoint=None,
                       resume=False, progress=True, T=None) -> SphereFit:
    """Fit the sphere + height field + albedo (and lobe, if cfg says so) to a PSData capture.

    cfg: a FitConfig (its schedule's last entry is the map's resolution; supersample is used for
    the fit and for the output normals). height_scale: the height's nominal size (radius units).
    circle: the ball's circle (default: fitted to the mask). truth: the true height map (radius
    units, any resolution) for height metrics. fresnel_ior: the ball's dielectric coat (its
    diffuse term through the coat, Material.ior; recovered when cfg.fit_ior, starting from 1.5);
    None: Lambert's."""
    from .._base.backend import array_namespace
    from .._capture.circle import fit_circle
    from .._scene.normals import angular_errors_deg
    from .driver import fit
    T = T or array_namespace()
    K, H, W, _ = data.radiance.shape
    if K < MIN_LIGHTS:
        raise BumpfitError(f"{data.folder}: {K} light{'s' if K != 1 else ''}; the sphere fit needs at least "
                           f"{MIN_LIGHTS} (two slopes and an albedo per texel)")
    circle = circle or fit_circle(data.mask, f"{data.folder}/mask.png")
    crop = crop_around(circle, (H, W))
    if cfg.fit_ior and fresnel_ior is None:
        fresnel_ior = 1.5                 # the starting point; the fit moves it (1: no coat)
    scene = capture_scene(circle, crop, data.lights, T, ior=fresnel_ior)
    scale = radiance_scale(data)
    targets = [crop.take(img) / scale for img in data.radiance]
    targets = [np.ascontiguousarray(t, dtype=np.float32) for t in targets]
    result = fit(scene, scene.lights, targets, height_scale, cfg, truth=truth, checkpoint=checkpoint,
                 resume=resume, progress=progress, pixel_mask=crop.take(data.mask), T=T)
    window, coverage = pixel_normals(scene, result.height, cfg, T, cfg.supersample)
    normals = crop.paste(window, (H, W))
    covered = crop.paste(coverage, (H, W)) > 0
    off_sphere = data.mask & ~covered
    normals[off_sphere] = rim_normals(circle, (H, W))[off_sphere]
    normals[~data.mask] = 0.0
    m = result.metrics
    ks = m.get("fitted_ks", 0.0)
    fitted_albedo = result.material.get("albedo")
    if fitted_albedo is None or np.ndim(fitted_albedo) == 1:
        fitted_albedo = np.broadcast_to(np.asarray(fitted_albedo if fitted_albedo is not None
                                                   else scene.material.albedo, float), (*cfg.schedule[-1], 3))
    albedo_img = pixel_albedo(scene, np.asarray(fitted_albedo) * scale, T, cfg.supersample)
    renders = [crop.paste(r * scale, (H, W)) for r in result.renders]    # in the capture's radiance units
    albedo_img = crop.paste(albedo_img, (H, W)) * data.mask[..., None]
    (u, v), pole_deg = view_axis_uv(scene.surface)
    metrics = {**{k: val for k, val in m.items() if k != "normal_mae_deg"},
               **circle.describe(), "lights": K, "pixels": int(data.mask.sum()),
               "mask_pixels_off_sphere": int(off_sphere.sum()), "radiance_scale": scale,
               "crop": [crop.x0, crop.y0, crop.width, crop.height], "height_scale": height_scale,
               "view_axis_uv": [u, v], "view_axis_from_pole_deg": pole_deg, "supersample": cfg.supersample,
               "loss": cfg.loss, "fit_specular": cfg.fit_specular, "fresnel_ior": fresnel_ior}
    if "normal_mae_deg" in m:
        metrics["texel_normal_mae_deg"] = m["normal_mae_deg"]        # on the map, against the true height's
    if "fitted_albedo_mean_observed" in m:
        metrics["fitted_albedo_mean_observed"] = [a * scale for a in m["fitted_albedo_mean_observed"]]
    if "fitted_albedo" in m:
        metrics["fitted_albedo"] = [a * scale for a in m["fitted_albedo"]]
    if "fitted_ks" in m:
        metrics["fitted_ks"] = ks * scale
    error_map = None
    if data.normal_gt is not None:
        err = angular_errors_deg(normals[data.mask], data.normal_gt[data.mask])
        metrics.update(normal_mae_deg=float(err.mean()), normal_median_deg=float(np.median(err)),
                       normal_p95_deg=float(np.percentile(err, 95)))
        error_map = np.full((H, W), np.nan)
        error_map[data.mask] = err
    return SphereFit(circle=circle, crop=crop, scene=scene, result=result, normals=normals, albedo=albedo_img,
                     error_map=error_map, renders=renders, metrics=metrics, scale=scale)
