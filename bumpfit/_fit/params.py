"""The unknowns of a fit and how they make a height and a material: the height pyramid (a sum of
upsampled grids), the material vector (albedo, specular lobe) and bilinear resampling between
resolutions."""

from __future__ import annotations

import math

import drjit as dr
import numpy as np

from .._scene.height import HeightField
from .._render.brdf import FALLOFF_KNOTS, ggx_alpha
from .._scene.scene import Material


def resample(height: np.ndarray, shape, wrap_u: bool, T) -> np.ndarray:
    """Bilinear resampling of a height array to ``shape`` (same texel-centre convention)."""
    H, W = shape
    v, u = np.meshgrid((np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W, indexing="ij")
    hf = HeightField(np.asarray(height, np.float64), wrap_u=wrap_u, T=T)
    d, _, _ = hf.eval(T.Array2(T.Float(u.ravel()), T.Float(v.ravel())), "bilinear")
    return np.array(d, dtype=np.float64).reshape(H, W)


class Pyramid:
    """Height as a sum of bilinearly upsampled grids at 1, 1/2, 1/4, ... resolution.

    Image losses constrain slopes, so the low-frequency part of the height is what gradient
    descent on texels learns slowest; in this parametrisation a coarse coefficient moves a whole
    region at once, and every level converges at a similar rate. The gauge is applied to the
    composed height: its mean over observed texels is zero.
    """

    DRJIT_STRUCT = {"uv": object, "mask": object}     # what a frozen loss reads (see objective)

    def __init__(self, shape, levels, wrap_u, mask, T):
        H, W = shape
        self.shape, self.wrap_u, self.T = tuple(shape), wrap_u, T
        self.shapes = []
        for level in range(levels):
            s = (max(1, H >> level), max(1, W >> level))
            if s in self.shapes:
                break
            self.shapes.append(s)
        self.offsets = np.cumsum([0] + [h * w for h, w in self.shapes]).tolist()
        v, u = np.meshgrid((np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W, indexing="ij")
        self.uv = T.Array2(T.Float(u.ravel()), T.Float(v.ravel()))
        self.mask = T.Float(mask.ravel().astype(np.float32))
        dr.make_opaque(self.uv, self.mask)      # evaluated: a frozen loss may capture them
        self.count = max(float(mask.sum()), 1.0)

    @property
    def size(self):
        return self.offsets[-1]

    def initial(self, height: np.ndarray) -> np.ndarray:
        """Coefficients whose composition is ``height`` (all of it in the finest level)."""
        x = np.zeros(self.size)
        x[:self.offsets[1]] = np.asarray(height, float).ravel()
        return x

    def compose(self, coeffs):
        T = self.T
        D = 0.0
        for k, shape in enumerate(self.shapes):
            part = dr.gather(T.Float, coeffs, dr.arange(T.UInt, self.offsets[k], self.offsets[k + 1]))
            if k == 0:
                D = D + part
            else:
                D = D + HeightField.from_values(part, shape, 1.0, self.wrap_u, T=T).eval(self.uv, "bilinear")[0]
        return D - dr.sum(D * self.mask) / self.count


class MaterialParam:
    """The appearance unknowns as one vector: albedo (constant or per texel of the final
    resolution; log, so positive), the specular lobe (ks through |.|, log shininess), a
    dielectric coat's index (1 + exp(q)) and the environment's scale (log). Starts from grey
    0.5, ks 0.05, shininess 20, index 1.5 and the scene's scale (and the scene's values for
    whatever is not fitted).

    No exposure unknown: every term of the image is linear in the reflectances (albedo, ks, kr),
    so a global exposure is absorbed by them; what the lights alone do not fix, the environment's
    brightness relative to theirs, is the scale."""

    def __init__(self, material, cfg, shape, wrap_u, T, env_scale=1.0):
        self.base, self.cfg, self.shape, self.wrap_u, self.T = material, cfg, tuple(shape), wrap_u, T
        self.base_env_scale = env_scale
        self.lobe = cfg.lobe if cfg.fit_specular else material.lobe
        # a constant albedo is solved for in closed form inside the loss (ShaderProblem.loss)
        n_albedo = {"none": 0, "constant": 0, "texel": 3 * shape[0] * shape[1]}[cfg.fit_albedo]
        self.n_albedo = n_albedo
        self.slots = {}
        k = n_albedo
        for name, n in (("specular", 2 if cfg.fit_specular else 0), ("ior", 1 if cfg.fit_ior else 0),
                        ("env_scale", 1 if cfg.fit_env_scale else 0),
                        ("falloff", FALLOFF_KNOTS - 1 if cfg.fit_falloff else 0)):
            if n:
                self.slots[name] = k
                k += n
        self.size = k

    def initial(self):
        x = np.zeros(self.size)
        x[:self.n_albedo] = math.log(0.5)
        if "specular" in self.slots:
            x[self.slots["specular"]:self.slots["specular"] + 2] = (0.05, math.log(20.0))
        if "ior" in self.slots:
            x[self.slots["ior"]] = math.log(0.5)
        if "env_scale" in self.slots:
            x[self.slots["env_scale"]] = math.log(float(self.base_env_scale))
        return x

    def _at(self, m, k):
        return dr.gather(self.T.Float, m, k)

    def material(self, m):
        """A Material whose fitted fields are Dr.Jit expressions of m."""
        cfg = self.cfg
        albedo, ks, e, ior = self.base.albedo, self.base.ks, self.base.shininess, self.base.ior
        falloff = self.base.falloff
        if cfg.fit_albedo == "texel":
            albedo = AlbedoTexture(self, m)
        if "specular" in self.slots:
            ks = dr.abs(self._at(m, self.slots["specular"]))
            e = dr.exp(self._at(m, self.slots["specular"] + 1))
        if "ior" in self.slots:
            ior = 1.0 + dr.exp(self._at(m, self.slots["ior"]))
        if "falloff" in self.slots:         # log knots, the last (normal incidence) fixed at 1
            k0 = self.slots["falloff"]
            falloff = [dr.exp(self._at(m, k0 + k)) for k in range(FALLOFF_KNOTS - 1)] + [1.0]
        return Material(albedo=albedo, ks=ks, shininess=e, kr=self.base.kr, ior=ior, lobe=self.lobe, falloff=falloff)

    def env_scale(self, m):
        """The environment's scale as a Dr.Jit expression of m, or None when it is not fitted."""
        return dr.exp(self._at(m, self.slots["env_scale"])) if "env_scale" in self.slots else None

    def values(self, m_np):
        """The fitted values: albedo ((3,) or (H, W, 3)), ks, shininess, ior, env_scale."""
        m_np = np.asarray(m_np, float)
        out = {}
        if self.cfg.fit_albedo == "texel":
            out["albedo"] = np.exp(m_np[:self.n_albedo]).reshape(*self.shape, 3)
        if "specular" in self.slots:
            out["ks"] = float(abs(m_np[self.slots["specular"]]))
            out["shininess"] = float(np.exp(m_np[self.slots["specular"] + 1]))
        if "ior" in self.slots:
            out["ior"] = float(1.0 + np.exp(m_np[self.slots["ior"]]))
        if "env_scale" in self.slots:
            out["env_scale"] = float(np.exp(m_np[self.slots["env_scale"]]))
        if "falloff" in self.slots:
            k0 = self.slots["falloff"]
            out["falloff"] = np.exp(m_np[k0:k0 + FALLOFF_KNOTS - 1]).tolist() + [1.0]
        return out

    def describe(self, m_np, observed):
        v = self.values(m_np)
        out = {}
        if self.cfg.fit_albedo == "texel":
            per_texel = v["albedo"].reshape(-1, 3)
            keep = observed.ravel() if observed.any() else np.ones(len(per_texel), bool)
            out["fitted_albedo_mean_observed"] = per_texel[keep].mean(0).tolist()
        if "ior" in v and self.lobe != "ggx" and "falloff" in self.slots:
            # the index enters GGX's Fresnel and a coat's falloff; with Blinn-Phong and a fitted
            # falloff it enters nothing and stays at its start: not a recovered value
            del v["ior"]
        for key in ("ks", "shininess", "ior", "env_scale", "falloff"):
            if key in v:
                out[f"fitted_{key}"] = v[key]
        if "shininess" in v:
            out["fitted_lobe"] = self.lobe
            if self.lobe == "ggx":
                out["fitted_ggx_alpha"] = ggx_alpha(v["shininess"])
        return out


class AlbedoTexture:
    """Per-texel RGB albedo (exp of the unknowns), bilinear over (u, v) like the height."""

    def __init__(self, param, m):
        T, (H, W) = param.T, param.shape
        idx = dr.arange(T.UInt, H * W)
        self.channels = [HeightField.from_values(dr.exp(dr.gather(T.Float, m, idx * 3 + c)), (H, W), 1.0,
                                                 param.wrap_u, T=T) for c in range(3)]
        self.T = T

    def eval_rgb(self, uv):
        return self.T.Array3(*(ch.eval(uv, "bilinear")[0] for ch in self.channels))
