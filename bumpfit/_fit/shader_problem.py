"""The fit's objective rendered by bumpfit's deterministic shader.

How one evaluation is laid out (measured in README's profile table): the camera rays do not
depend on the height, so they are traced once, and only the pixels that lie wholly on the
surface (and inside the caller's mask) are kept. Each kept pixel is one lane; its sub-pixel
samples are unrolled, each sample's normal is computed once and shared by every light, the
pixel's average under each light is compared with its target in the same kernel, and one
reduction sums the loss. Lights are opaque kernel inputs, not literals, so problems that differ
only in their light positions reuse one compiled kernel.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import drjit as dr
import numpy as np

from .._render.env_lighting import lighting_of
from .._render.shader import Hits, environment_term, render, shade, shade_normals, to_numpy, trace
from .._scene.geometry import SurfacePoint
from .._scene.height import HeightField
from .._scene.scene import DirectionalLight, PointLight
from .config import FitConfig
from .objective import Objective, _residual_loss


def _opaque3(value, T):
    v = T.Array3(*(float(c) for c in np.broadcast_to(np.asarray(value, float), 3)))
    dr.make_opaque(v)
    return v


def device_light(light, T):
    """The light with its vectors as opaque device values (kernel inputs, not literals)."""
    if isinstance(light, PointLight):
        return PointLight(position=_opaque3(light.position, T), intensity=_opaque3(light.intensity, T))
    if isinstance(light, DirectionalLight):
        return DirectionalLight(direction=_opaque3(light.direction, T), irradiance=_opaque3(light.irradiance, T))
    return light


def whole_pixels(hits, camera, T):
    """(H, W) bool: pixels wholly on the surface or wholly off it. Silhouette pixels, part
    surface and part background, depend on how the target was antialiased, which the model does
    not know; a pixel whose sub-samples all agree may still be cut by the silhouette between
    them, so its four neighbours must agree with it too."""
    n = hits.supersample ** 2
    hit = np.array(hits.hit, dtype=bool).reshape(camera.height * camera.width, n)
    coverage = hit.mean(1).reshape(camera.height, camera.width)
    pad = np.pad(coverage, 1, mode="edge")
    nb = np.stack([pad[1:-1, :-2], pad[1:-1, 2:], pad[:-2, 1:-1], pad[2:, 1:-1], coverage])
    return (nb.min(0) == nb.max(0)) & ((coverage == 0) | (coverage == 1))


@dataclass
class ViewSamples:
    """The pixels of one camera that enter the loss, as one lane each: ``samples[s]`` holds the
    hit geometry of every lane's sub-sample s (sample-major, so each load is contiguous)."""
    pixels: np.ndarray          # flat pixel indices of the lanes
    samples: list               # Hits, one per sub-sample, each of width len(pixels)
    surface_pixels: int         # whole surface pixels (the lanes)
    whole_pixels: int           # whole pixels, surface or background (the loss's normaliser)


def view_samples(hits, camera, T, pixel_mask=None) -> ViewSamples:
    whole = whole_pixels(hits, camera, T)
    if pixel_mask is not None:      # (H, W) bool: pixels the caller trusts (a capture's mask)
        whole &= np.asarray(pixel_mask, bool)
    n = hits.supersample ** 2
    on_surface = np.array(hits.hit, dtype=bool).reshape(-1, n).all(1)
    pixels = np.flatnonzero(whole.ravel() & on_surface)
    samples = []
    for s in range(n):
        idx = T.UInt((pixels * n + s).astype(np.uint32))
        g = lambda x: dr.gather(type(x), x, idx)
        sp = hits.sp
        sub = SurfacePoint(p=g(sp.p), p_u=g(sp.p_u), p_v=g(sp.p_v), n=g(sp.n), n_u=g(sp.n_u), n_v=g(sp.n_v),
                           uv=g(sp.uv))
        d = g(hits.d)
        pixel_id = T.UInt(pixels.astype(np.uint32))
        dr.eval(sub.p, sub.p_u, sub.p_v, sub.n, sub.n_u, sub.n_v, sub.uv, d)
        hit = dr.full(T.Bool, True, len(pixels))
        dr.make_opaque(hit, pixel_id)   # evaluated: a frozen loss captures them
        samples.append(Hits(d=d, hit=hit, sp=sub, supersample=1, width=len(pixels), height=1,
                            samples_per_pixel=n, pixel_id=pixel_id, sub_sample=s))
    return ViewSamples(pixels=pixels, samples=samples, surface_pixels=len(pixels), whole_pixels=int(whole.sum()))


class ShaderProblem(Objective):
    """Loss and gradient of the shader's images against the targets, for one resolution."""

    freezable = True
    DRJIT_STRUCT = {"scene": object, "view": object, "targets": list, "device_lights": list}

    def __init__(self, scene, lights, targets, height_scale, cfg: FitConfig, T, pixel_mask=None):
        self.scene, self.lights, self.cfg, self.T = scene, lights, cfg, T
        self.height_scale = float(height_scale)
        self.wrap_u = scene.surface.wrap_u
        self.hits = trace(scene, T, cfg.supersample)    # full frame: observability and final renders
        dr.eval(self.hits.hit, self.hits.d, self.hits.sp.p, self.hits.sp.p_u, self.hits.sp.p_v, self.hits.sp.n,
                self.hits.sp.n_u, self.hits.sp.n_v, self.hits.sp.uv)
        self.view = view_samples(self.hits, scene.camera, T, pixel_mask)
        idx = self.view.pixels
        self.targets = [T.Array3(*(T.Float(np.ascontiguousarray(img.reshape(-1, 3)[idx, c])) for c in range(3)))
                        for img in targets]
        dr.make_opaque(self.targets)
        self.device_lights = [device_light(light, T) for light in lights]
        if scene.environment is not None:       # computed now: a frozen loss may only read what exists
            lighting_of(scene.environment, cfg.env)
        # normalised as before compaction: per whole pixel (surface or background), image and channel
        self.n_values = max(float(self.view.whole_pixels), 1.0) * len(targets) * 3

    def height_field(self, values, shape):
        return HeightField.from_values(values, shape, self.height_scale, self.wrap_u, T=self.T)

    def _scene_with(self, values, shape, material):
        scene = replace(self.scene, height=self.height_field(values, shape))
        return replace(scene, material=material) if material is not None else scene

    def render(self, values, shape, material=None):
        """Full-frame images under every light (for outputs and reports)."""
        return render(self._scene_with(values, shape, material), normal_model=self.cfg.normal_model,
                      scheme=self.cfg.scheme, lights=self.lights, hits=self.hits, T=self.T, env_options=self.cfg.env)

    def pixel_radiance(self, scene):
        """Per lane and light: the pixel's mean radiance (Array3 of width = lanes)."""
        T, cfg = self.T, self.cfg
        sums = [0.0] * len(self.device_lights)
        for hs in self.view.samples:
            normal, _ = shade_normals(scene, hs, T, cfg.normal_model, cfg.scheme)
            env = environment_term(scene, hs, normal, T, cfg.env)
            for k, light in enumerate(self.device_lights):
                rad = shade(scene, hs, normal, light, T)
                sums[k] = sums[k] + (rad + env if env is not None else rad)
        n = len(self.view.samples)
        return [s / n for s in sums]

    def residuals(self, images):
        """Per image, model minus target. With ``shared_weight`` w < 1 and several images, each
        residual is split into its part shared by the view's images (their mean: the
        environment's light, anything that does not follow the moving light) and the rest, and
        the shared part is weighted by w: w = 1 is the plain residual (the split is orthogonal
        for L2), w = 0 fits what the moving light changes and nothing the environment model
        could get wrong."""
        w, K = self.cfg.shared_weight, len(images)
        res = [img - tgt for img, tgt in zip(images, self.targets)]
        if w == 1.0 or K < 2:
            return res
        mean = sum(res[1:], res[0]) / K
        return [r - (1.0 - w) * mean for r in res]

    def loss(self, values, shape, material=None):
        cfg = self.cfg
        per_lane = 0.0
        for r in self.residuals(self.pixel_radiance(self._scene_with(values, shape, material))):
            for c in range(3):
                per_lane = per_lane + _residual_loss(r[c], cfg.loss, cfg.huber_delta)
        data = dr.sum(per_lane) / self.n_values
        if cfg.smoothness:
            du, dv = self.height_field(values, shape).derivative_buffers("backward")
            data += cfg.smoothness * dr.mean(du * du + dv * dv)
        if cfg.ridge:
            data += cfg.ridge * dr.mean(values * values)
        return data

    def to_numpy(self, image):
        return to_numpy(image, self.scene.camera)
