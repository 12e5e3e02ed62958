"""The fit's objective rendered by bumpfit's deterministic shader."""

from __future__ import annotations

from dataclasses import replace

import drjit as dr
import numpy as np

from .._render.shader import render, to_numpy, trace
from .._scene.height import HeightField
from .config import FitConfig
from .objective import Objective, _residual_loss


class ShaderProblem(Objective):
    """Loss and gradient of the shader's images against the targets, for one resolution."""

    def __init__(self, scene, lights, targets, height_scale, cfg: FitConfig, T, pixel_mask=None):
        self.scene, self.lights, self.cfg, self.T = scene, lights, cfg, T
        self.height_scale = float(height_scale)
        self.hits = trace(scene, T, cfg.supersample)
        dr.eval(self.hits.hit, self.hits.d, self.hits.sp.p, self.hits.sp.p_u, self.hits.sp.p_v, self.hits.sp.n,
                self.hits.sp.n_u, self.hits.sp.n_v, self.hits.sp.uv)
        self.targets = [T.Array3(*(T.Float(np.ascontiguousarray(img[..., c]).ravel()) for c in range(3)))
                        for img in targets]
        self.wrap_u = scene.surface.wrap_u
        # Silhouette pixels, partly surface and partly background, depend on how the target was
        # antialiased, which the model does not know; only whole pixels enter the loss.
        n = self.hits.supersample ** 2
        coverage = dr.block_sum(T.Float(dr.select(self.hits.hit, 1.0, 0.0)), n) / n if n > 1 else \
            T.Float(dr.select(self.hits.hit, 1.0, 0.0))
        whole = (coverage == 0) | (coverage == 1)
        if cfg.supersample == 1:        # one sample: look at the neighbours instead
            cov = np.array(coverage).reshape(scene.camera.height, scene.camera.width)
            pad = np.pad(cov, 1, mode="edge")
            nb = np.stack([pad[1:-1, :-2], pad[1:-1, 2:], pad[:-2, 1:-1], pad[2:, 1:-1], cov])
            whole = T.Bool((nb.min(0) == nb.max(0)).ravel())
        if pixel_mask is not None:      # (H, W) bool: pixels the caller trusts (a capture's mask)
            whole &= T.Bool(np.asarray(pixel_mask, bool).ravel())
        self.weight = T.Float(dr.select(whole, 1.0, 0.0))
        self.n_values = max(float(dr.sum(self.weight)[0]), 1.0) * len(targets) * 3

    def height_field(self, values, shape):
        return HeightField.from_values(values, shape, self.height_scale, self.wrap_u, T=self.T)

    def render(self, values, shape, material=None):
        scene = replace(self.scene, height=self.height_field(values, shape))
        if material is not None:
            scene = replace(scene, material=material)
        return render(scene, normal_model=self.cfg.normal_model, scheme=self.cfg.scheme, lights=self.lights,
                      hits=self.hits, T=self.T)

    def loss(self, values, shape, material=None):
        total = 0.0
        for img, tgt in zip(self.render(values, shape, material), self.targets):
            r = img - tgt
            for c in range(3):
                total += dr.sum(self.weight * _residual_loss(r[c], self.cfg.loss, self.cfg.huber_delta))
        data = total / self.n_values
        if self.cfg.smoothness:
            du, dv = self.height_field(values, shape).derivative_buffers("backward")
            data += self.cfg.smoothness * dr.mean(du * du + dv * dv)
        return data

    def to_numpy(self, image):
        return to_numpy(image, self.scene.camera)
