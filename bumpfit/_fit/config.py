"""What a fit is asked to do: optimiser, schedule, loss, parametrisation, models (FitConfig)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field

import numpy as np

from .._base.errors import BumpfitError
from .._render.env_lighting import EnvLightingOptions
from .._scene.scene import LOBES
from .observe import ObservePolicy


OPTIMIZERS = ("adam", "lbfgs", "ncg")


FIT_LOBES = LOBES + ("auto",)     # auto: the lobe whose material warm-up fits the targets better


LOSSES = ("l2", "l1", "huber")


PIXEL_AREA = ("centre", "corrected", "slopes")
POLISH_MATERIAL = ("held", "joint", "auto")


NOISE_FROM = ("residuals", "pixel")


@dataclass
class FitConfig:
    optimizer: str = "adam"
    iterations: int = 300                 # total, split over the schedule's stages
    schedule: tuple = ((64, 128),)        # coarse-to-fine stages (H, W); the pyramid does the rest
    lr: float = 0.02                      # Adam step, in units of height_scale
    lr_decay: bool = False
    fit_albedo: str = "none"              # none (known) | constant | texel: recovered jointly
    fit_specular: bool = False            # recover ks and the shininess jointly
    fit_ior: bool = False                 # recover a dielectric coat's index (Material.ior) jointly
    fit_env_scale: bool = False           # recover the environment's brightness relative to the lights
    fit_falloff: bool = False             # recover the diffuse term's falloff towards grazing (Material.falloff)
    material_lr_scale: float = 10.0       # the material unknowns' step relative to lr (see _run_adam)
    material_warmup: int = 150             # iterations in which only the material unknowns move
    subset_stride: int = 4                # the warm-ups (material_warmup, lobe auto's) read one pixel in this many
                                          # (a few global unknowns need few pixels; 1: all), and so do the
                                          # iterations before subset_until; shader backend, not a per-texel albedo
    subset_until: int = 0                 # > 0: each stage's Adam iterations before this one (after the warm-up) cycle
                                          # through subset_stride disjoint subsets of the pixels, each at about
                                          # 1/subset_stride of an iteration's cost (minibatches; README: the demo)
    polish_iterations: int = 0            # adam: the last stage's final iterations as L-BFGS on the height
    polish_material: str = "held"         # the polish's material unknowns: held where Adam left them, "joint":
                                          # minimised with the height, "auto": joint where extend_at_snr doubled
                                          # the fit (a well-lit one; the noisier lose by it: README)
    env_blur: tuple = ()                  # per stage, the environment's blur in degrees (0: sharp): a continuation
    levels: int = 5                       # pyramid levels of the height parametrisation (1: plain texels)
    smoothness: float = 1e-6
    loss: str = "l2"
    shared_weight: float = 0.1            # weight of the residual the images of a view share (see ShaderProblem.residuals)
    noise_weight: float = 0.0             # > 0: residuals weighed by 1 / (1 + noise_weight Y / Y_mean) (ShaderProblem)
    reweigh_at: int = 0                   # > 0: at this Adam iteration of the last stage, each pixel's residual is
                                          # weighed by its inverse noise variance, estimated from the residuals
                                          # (ShaderProblem.reweigh_by_noise: iteratively reweighted least squares)
    extend_at_snr: float = 0.0            # > 0 (with reweigh_at): a moving light's signal-to-noise of at least this,
                                          # read at the reweighing, doubles the last stage's Adam iterations and
                                          # its polish: well-lit targets pay for a longer fit, noisy ones lose
                                          # by it (the fit follows their noise further; README)
    height_prior: float = 0.0             # > 0 (with reweigh_at): from the reweighing on, a zero-mean Gaussian prior
                                          # on the height and its slopes, each this times its Bayes weight (the noise
                                          # the reweighing measured over the fitted height's own spreads;
                                          # ShaderProblem.set_height_prior): shading reads slopes, so noise piles
                                          # up in the height's long wavelengths
    noise_from: str = "residuals"         # reweigh_at's noise estimate: "residuals" (how a view's images spread) or
                                          # "pixel" (the model's variance over a pixel's sub-samples: the targets'
                                          # antialiasing noise; ShaderProblem.reweigh_by_pixel_variance)
    huber_delta: float = 0.04             # Huber's knee, relative to the targets' mean radiance (the loss's pixels)
    lobe: str = "phong"                   # the specular lobe fitted when the material is unknown: phong, ggx or
                                          # auto (each warmed up on the material, the lower loss kept: driver)
    polar_cap_deg: float = 20.0          # lat-long texels this close to a pole are scored apart (metrics)
    min_view_cos: float = 0.0             # pixels seen more grazing than this (smooth n . v) stay out of the loss
    normal_model: str = "tangent"
    scheme: str = "bilinear"
    backend: str = "shader"
    supersample: int = 1
    pixel_area: str = "centre"            # shader: the samples as they are; "corrected" to the pixel's area mean
                                          # to second order from the neighbouring pixels; "slopes": the height's
                                          # value and slopes averaged over the pixel's footprint (over each sub-sample's
                                          # share of it with supersample > 1; ShaderProblem, README)
    spp: int = 4                          # Mitsuba backend samples per pixel
    checkpoint_every: int = 25
    observe: ObservePolicy = field(default_factory=ObservePolicy)
    env: EnvLightingOptions = field(default_factory=EnvLightingOptions)   # how the environment's light is modelled

    def validate(self):
        if self.optimizer not in OPTIMIZERS:
            raise BumpfitError(f"unknown optimizer {self.optimizer!r}; choose from {', '.join(OPTIMIZERS)}")
        if self.loss not in LOSSES:
            raise BumpfitError(f"unknown loss {self.loss!r}; choose from {', '.join(LOSSES)}")
        if self.backend not in ("shader", "mitsuba"):
            raise BumpfitError(f"unknown backend {self.backend!r}; choose shader or mitsuba")
        if not 0.0 <= self.shared_weight <= 1.0:
            raise BumpfitError(f"--shared-weight must be between 0 and 1, got {self.shared_weight}")
        if self.iterations < len(self.schedule):
            raise BumpfitError(f"need at least one iteration per stage ({len(self.schedule)} stages)")
        if self.fit_albedo not in ("none", "constant", "texel"):
            raise BumpfitError(f"--fit-albedo must be none, constant or texel, got {self.fit_albedo!r}")
        if (self.fit_albedo != "none" or self.fit_specular or self.fit_ior or self.fit_env_scale or self.fit_falloff) \
                and self.backend != "shader":
            raise BumpfitError("recovering the material is implemented for the shader backend only")
        if (self.fit_albedo not in ("none", "constant") or self.fit_specular or self.fit_ior or self.fit_env_scale or self.fit_falloff) \
                and self.optimizer != "adam":
            raise BumpfitError("joint albedo / specular fitting is implemented for --optimizer adam only")
        if not 0.0 <= self.polar_cap_deg < 90.0:
            raise BumpfitError(f"the polar cap must lie in [0, 90) degrees, got {self.polar_cap_deg}")
        if self.lobe not in FIT_LOBES:
            raise BumpfitError(f"--lobe must be {', '.join(FIT_LOBES)}, got {self.lobe!r}")
        if not 0.0 <= self.min_view_cos < 1.0:
            raise BumpfitError(f"--min-view-cos must lie in [0, 1), got {self.min_view_cos}")
        if not 0 <= self.polish_iterations <= max(self.iterations - 1, 0):
            raise BumpfitError(f"--polish must lie in [0, iterations), got {self.polish_iterations}")
        if self.polish_iterations and self.optimizer != "adam":
            raise BumpfitError("--polish follows Adam: use it with --optimizer adam")
        if not (self.noise_weight >= 0 and np.isfinite(self.noise_weight)):
            raise BumpfitError(f"noise_weight must be >= 0, got {self.noise_weight}")
        if self.env_blur and (len(self.env_blur) != len(self.schedule) or min(self.env_blur) < 0):
            raise BumpfitError("env_blur needs one blur (degrees, >= 0) per stage of the schedule")
        if self.env_blur and self.backend != "shader":
            raise BumpfitError("env_blur (a continuation) is implemented for the shader backend only")
        if self.polish_material not in POLISH_MATERIAL:
            raise BumpfitError(f"--polish-material must be one of {', '.join(POLISH_MATERIAL)}, got {self.polish_material!r}")
        if self.pixel_area not in PIXEL_AREA:
            raise BumpfitError(f"--pixel-area must be one of {', '.join(PIXEL_AREA)}, got {self.pixel_area!r}")
        if self.pixel_area != "centre" and self.backend != "shader":
            raise BumpfitError(f"--pixel-area {self.pixel_area} is implemented for the shader backend only")
        if self.reweigh_at < 0 or (self.reweigh_at and self.reweigh_at >= self.stage_iterations()[-1] - self.polish_iterations):
            raise BumpfitError(f"--reweigh-at must lie in [0, the last stage's Adam iterations), got {self.reweigh_at}")
        if self.reweigh_at and (self.backend != "shader" or self.optimizer != "adam"):
            raise BumpfitError("--reweigh-at is implemented for the shader backend with --optimizer adam")
        if not self.extend_at_snr >= 0.0 or (self.extend_at_snr and not self.reweigh_at):
            raise BumpfitError(f"--extend-at-snr must be >= 0 and needs --reweigh-at, got {self.extend_at_snr}")
        if self.noise_from not in NOISE_FROM:
            raise BumpfitError(f"--noise-from must be one of {', '.join(NOISE_FROM)}, got {self.noise_from!r}")
        if self.noise_from == "pixel" and not self.reweigh_at:
            raise BumpfitError("--noise-from pixel sets the weights --reweigh-at N applies: pass --reweigh-at "
                               "(a fifth of the iterations, say)")
        if self.noise_from == "pixel" and self.supersample < 2:
            raise BumpfitError("--noise-from pixel needs sub-samples to measure a pixel's variance: pass --supersample 2 or more")
        if self.height_prior < 0 or not np.isfinite(self.height_prior):
            raise BumpfitError(f"--height-prior must be a finite number >= 0, got {self.height_prior}")
        if self.height_prior and not (self.reweigh_at and self.noise_from == "residuals"):
            raise BumpfitError("--height-prior weighs the prior by the noise --reweigh-at N measures from the "
                               "residuals: pass --reweigh-at (and --noise-from residuals), or --height-prior 0")
        if not (self.huber_delta > 0 and np.isfinite(self.huber_delta)):
            raise BumpfitError(f"--huber-delta must be > 0, got {self.huber_delta}")
        if self.subset_stride < 1:
            raise BumpfitError(f"--subset-stride must be at least 1, got {self.subset_stride}")
        if self.subset_until < 0 or (self.subset_until and (self.backend != "shader" or self.optimizer != "adam")):
            raise BumpfitError("--subset-until must be >= 0, and is implemented for the shader backend with "
                               "--optimizer adam")
        if self.levels < 1:
            raise BumpfitError("levels must be at least 1")
        if not self.schedule or any(min(s) < 1 for s in self.schedule):
            raise BumpfitError("the resolution schedule needs positive H x W entries")
        if self.smoothness < 0 or (self.optimizer == "adam" and not self.lr > 0):
            raise BumpfitError("smoothness must be >= 0 and lr > 0")
        self.env.validate()
        return self

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True, default=str).encode()).hexdigest()[:16]

    def stage_iterations(self):
        n = len(self.schedule)
        base = [self.iterations // n] * n
        base[-1] += self.iterations - sum(base)       # the finest stage takes the remainder
        return base

    def adam_share(self, stage: int) -> tuple:
        """(Adam's iterations, the material warm-up's) in ``stage``: the last stage ends in the
        L-BFGS polish; the warm-up, in which only the material moves, is the first stage's, at
        most half of Adam's, where the material has unknowns of its own (a constant albedo is
        solved in closed form inside the loss)."""
        iters = self.stage_iterations()[stage]
        polish = min(self.polish_iterations, iters - 1) if stage == len(self.schedule) - 1 else 0
        adam = iters - polish
        moving = self.fit_albedo == "texel" or self.fit_specular or self.fit_ior or self.fit_env_scale or self.fit_falloff
        return adam, (min(self.material_warmup, adam // 2) if stage == 0 and moving else 0)


def parse_schedule(text: str):
    """'16x32,32x64,64x128' -> ((16, 32), (32, 64), (64, 128)) as H x W."""
    try:
        stages = tuple(tuple(int(x) for x in s.lower().split("x")) for s in text.split(","))
    except ValueError:
        raise BumpfitError(f"a schedule is HxW[,HxW...], e.g. 16x32,64x128; got {text!r}") from None
    if not stages or any(len(s) != 2 or min(s) < 1 for s in stages):
        raise BumpfitError(f"a schedule is HxW[,HxW...] with positive sizes; got {text!r}")
    return stages
