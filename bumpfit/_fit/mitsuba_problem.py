"""The fit's objective rendered by Mitsuba instead of the shader: for targets whose images hold
cast shadows or environment illumination that the shader does not model.

One Mitsuba scene per light (each with bumpfit's BSDF plugin) shares the height parameter;
every evaluation renders all of them with a fresh seed, so gradients are unbiased but noisy.
"""

from __future__ import annotations

from dataclasses import replace

import drjit as dr
import numpy as np

from .._base.errors import BumpfitError
from .objective import Objective
from .._scene.height import HeightField
from .._render.shader import trace

KEY = "surface.bsdf.height"


class MitsubaProblem(Objective):
    def __init__(self, scene, lights, targets, height_scale, cfg, T):
        self.scene, self.lights, self.cfg, self.T = scene, lights, cfg, T
        self.height_scale = float(height_scale)
        self.hits = trace(scene, T, 1)             # same geometry: the observed mask is shared
        self.targets = [T.Float(np.ascontiguousarray(img, dtype=np.float32).ravel()) for img in targets]
        self.n_values = targets[0].size * len(targets)
        # Huber's knee relative to the targets' mean radiance over the surface's pixels (only the
        # Huber loss reads it)
        self.huber_delta = None
        if cfg.loss == "huber":
            on = np.array(self.hits.hit, dtype=bool)
            mean = float(np.mean([np.asarray(img, np.float64)[..., :3].reshape(-1, 3)[on].mean()
                                  for img in targets])) if on.any() else 1.0
            self.huber_delta = cfg.huber_delta * max(mean, 1e-12)
        self.integrator = "path" if scene.environment is not None else "direct"
        self._scenes = {}
        self.evaluations = 0

    def _mitsuba_scenes(self, shape):
        import mitsuba as mi
        from .._render.mitsuba_plugin import scene_dict
        if shape not in self._scenes:
            flat = HeightField(np.zeros(shape), scale=self.height_scale, wrap_u=self.scene.surface.wrap_u, T=self.T)
            self._scenes[shape] = [mi.load_dict(scene_dict(replace(self.scene, height=flat, lights=[light]),
                                                           self.cfg.normal_model, self.cfg.scheme, self.integrator))
                                   for light in self.lights]
        return self._scenes[shape]

    def _render_all(self, values, shape, seed):
        import mitsuba as mi
        images = []
        for ms in self._mitsuba_scenes(shape):
            params = mi.traverse(ms)
            params[KEY] = values
            params.update()
            images.append(mi.render(ms, params, spp=self.cfg.spp, seed=seed))
        return images

    def loss(self, values, shape, material=None, env_scale=None):
        if material is not None or env_scale is not None:
            raise BumpfitError("joint albedo / specular fitting is implemented for the shader backend only")
        from .objective import _residual_loss
        self.evaluations += 1
        total = 0.0
        for img, tgt in zip(self._render_all(values, shape, self.evaluations), self.targets):
            total += dr.sum(_residual_loss(img.array - tgt, self.cfg.loss, self.huber_delta))
        data = total / self.n_values
        if self.cfg.smoothness:
            hf = HeightField.from_values(values, shape, self.height_scale, self.scene.surface.wrap_u, T=self.T)
            du, dv = hf.derivative_buffers("backward")
            data += self.cfg.smoothness * dr.mean(du * du + dv * dv)
        return data

    def render(self, values, shape, material=None):
        return self._render_all(values, shape, 10_000 + self.evaluations)

    def render_numpy(self, values, shape, material=None, env_scale=None, only=None):
        imgs = [self.to_numpy(img) for img in self.render(values, shape, material)]
        if only is None:
            return imgs
        wanted = set(only)
        return [img if k in wanted else None for k, img in enumerate(imgs)]

    def observation(self, shape, policy):
        from .observe import observed_mask
        mask, _, coverage = observed_mask(self.hits, self.lights, shape, self.scene.surface.wrap_u, policy, self.T,
                                          with_coverage=True)
        return mask, coverage

    def to_numpy(self, image):
        return np.array(image, dtype=np.float32)[..., :3]
