"""The gradient loop: recover d(u, v) from images under a rotating light.

Unknown: the height map D (in units of the nominal ``height_scale``), coarse to fine over a
schedule of resolutions. Objective: image loss (L2, L1 or Huber) over every pixel of every
target plus ``smoothness`` x mean squared texel difference of D. Gauge: a constant offset of
D is invisible to the tangent model on any surface and to every model on the polygon, and all
but invisible to the exact model on the sphere (through d n_u); after every step D is shifted so
that its mean over observed texels is zero, and metrics compare heights after removing the
mean difference over observed texels.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace

import drjit as dr
import numpy as np

from ._errors import BumpfitError
from ._height import HeightField
from ._observe import ObservePolicy, observed_mask
from ._shader import render, trace

OPTIMIZERS = ("adam", "lbfgs", "ncg")
LOSSES = ("l2", "l1", "huber")


@dataclass
class FitConfig:
    optimizer: str = "adam"
    iterations: int = 300                 # total, split over the schedule's stages
    schedule: tuple = ((64, 128),)        # coarse-to-fine stages (H, W); the pyramid does the rest
    lr: float = 0.02                      # Adam step, in units of height_scale
    lr_decay: bool = False
    fit_albedo: str = "none"              # none (known) | constant | texel: recovered jointly
    fit_specular: bool = False            # recover ks and the shininess jointly
    levels: int = 5                       # pyramid levels of the height parametrisation (1: plain texels)
    smoothness: float = 1e-6
    loss: str = "l2"
    huber_delta: float = 0.01
    normal_model: str = "tangent"
    scheme: str = "bilinear"
    backend: str = "shader"
    supersample: int = 1
    spp: int = 4                          # Mitsuba backend samples per pixel
    checkpoint_every: int = 25
    observe: ObservePolicy = field(default_factory=ObservePolicy)

    def validate(self):
        if self.optimizer not in OPTIMIZERS:
            raise BumpfitError(f"unknown optimizer {self.optimizer!r}; choose from {', '.join(OPTIMIZERS)}")
        if self.loss not in LOSSES:
            raise BumpfitError(f"unknown loss {self.loss!r}; choose from {', '.join(LOSSES)}")
        if self.backend not in ("shader", "mitsuba"):
            raise BumpfitError(f"unknown backend {self.backend!r}; choose shader or mitsuba")
        if self.iterations < len(self.schedule):
            raise BumpfitError(f"need at least one iteration per stage ({len(self.schedule)} stages)")
        if self.fit_albedo not in ("none", "constant", "texel"):
            raise BumpfitError(f"--fit-albedo must be none, constant or texel, got {self.fit_albedo!r}")
        if (self.fit_albedo != "none" or self.fit_specular) and self.optimizer != "adam":
            raise BumpfitError("joint albedo / specular fitting is implemented for --optimizer adam only")
        if self.levels < 1:
            raise BumpfitError("levels must be at least 1")
        if not self.schedule or any(min(s) < 1 for s in self.schedule):
            raise BumpfitError("the resolution schedule needs positive H x W entries")
        if self.smoothness < 0 or (self.optimizer == "adam" and not self.lr > 0):
            raise BumpfitError("smoothness must be >= 0 and lr > 0")
        return self

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True, default=str).encode()).hexdigest()[:16]

    def stage_iterations(self):
        n = len(self.schedule)
        base = [self.iterations // n] * n
        base[-1] += self.iterations - sum(base)       # the finest stage takes the remainder
        return base


def parse_schedule(text: str):
    """'16x32,32x64,64x128' -> ((16, 32), (32, 64), (64, 128)) as H x W."""
    try:
        stages = tuple(tuple(int(x) for x in s.lower().split("x")) for s in text.split(","))
    except ValueError:
        raise BumpfitError(f"a schedule is HxW[,HxW...], e.g. 16x32,64x128; got {text!r}") from None
    if not stages or any(len(s) != 2 or min(s) < 1 for s in stages):
        raise BumpfitError(f"a schedule is HxW[,HxW...] with positive sizes; got {text!r}")
    return stages


def resample(height: np.ndarray, shape, wrap_u: bool, T) -> np.ndarray:
    """Bilinear resampling of a height array to ``shape`` (same texel-centre convention)."""
    H, W = shape
    v, u = np.meshgrid((np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W, indexing="ij")
    hf = HeightField(np.asarray(height, np.float64), wrap_u=wrap_u, T=T)
    d, _, _ = hf.eval(T.Array2(T.Float(u.ravel()), T.Float(v.ravel())), "bilinear")
    return np.array(d, dtype=np.float64).reshape(H, W)


def _residual_loss(r, kind, delta):
    if kind == "l2":
        return r * r
    if kind == "l1":
        return dr.sqrt(r * r + 1e-12)
    a = dr.abs(r)
    return dr.select(a < delta, 0.5 * r * r / delta, a - 0.5 * delta)


class Pyramid:
    """Height as a sum of bilinearly upsampled grids at 1, 1/2, 1/4, ... resolution.

    Image losses constrain slopes, so the low-frequency part of the height is what gradient
    descent on texels learns slowest; in this parametrisation a coarse coefficient moves a whole
    region at once, and every level converges at a similar rate. The gauge is applied to the
    composed height: its mean over observed texels is zero.
    """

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
    """Albedo (constant or per texel of the final resolution) and specular lobe as one vector of
    unknowns: log albedo (positive), ks through |.|, log shininess. Starts from grey 0.5, ks 0.05,
    shininess 20 (or the scene's values for whatever is not fitted)."""

    def __init__(self, material, cfg, shape, wrap_u, T):
        self.base, self.cfg, self.shape, self.wrap_u, self.T = material, cfg, tuple(shape), wrap_u, T
        n_albedo = {"none": 0, "constant": 3, "texel": 3 * shape[0] * shape[1]}[cfg.fit_albedo]
        self.n_albedo = n_albedo
        self.size = n_albedo + (2 if cfg.fit_specular else 0)

    def initial(self):
        x = np.zeros(self.size)
        x[:self.n_albedo] = math.log(0.5)
        if self.cfg.fit_specular:
            x[self.n_albedo:] = (0.05, math.log(20.0))
        return x

    def material(self, m):
        """A Material whose fitted fields are Dr.Jit expressions of m."""
        T, cfg = self.T, self.cfg
        albedo, ks, e = self.base.albedo, self.base.ks, self.base.shininess
        if cfg.fit_albedo == "constant":
            albedo = T.Array3(*(dr.exp(dr.gather(T.Float, m, c)) for c in range(3)))
        elif cfg.fit_albedo == "texel":
            albedo = AlbedoTexture(self, m)
        if cfg.fit_specular:
            ks = dr.abs(dr.gather(T.Float, m, self.n_albedo))
            e = dr.exp(dr.gather(T.Float, m, self.n_albedo + 1))
        return _material(albedo, ks, e, self.base.kr)

    def describe(self, m_np, observed):
        out = {}
        if self.cfg.fit_albedo == "constant":
            out["fitted_albedo"] = np.exp(m_np[:3]).tolist()
        elif self.cfg.fit_albedo == "texel":
            per_texel = np.exp(m_np[:self.n_albedo]).reshape(-1, 3)
            keep = observed.ravel() if observed.any() else np.ones(len(per_texel), bool)
            out["fitted_albedo_mean_observed"] = per_texel[keep].mean(0).tolist()
        if self.cfg.fit_specular:
            out["fitted_ks"] = float(abs(m_np[self.n_albedo]))
            out["fitted_shininess"] = float(np.exp(m_np[self.n_albedo + 1]))
        return out


def _material(albedo, ks, shininess, kr):
    from ._scene import Material
    return Material(albedo=albedo, ks=ks, shininess=shininess, kr=kr)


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


class Objective:
    """What the optimisers need from a problem: ``loss(values, shape)`` (a Dr.Jit scalar) and,
    for the JAX bridge, the value and gradient at numpy values."""

    def value_and_grad(self, values_np, shape):
        values = self.T.Float(np.asarray(values_np, np.float32).ravel())
        dr.enable_grad(values)
        loss = self.loss(values, shape)
        dr.backward(loss)
        return float(loss[0]), np.array(dr.grad(values), dtype=np.float64)


class ShaderProblem(Objective):
    """Loss and gradient of the shader's images against the targets, for one resolution."""

    def __init__(self, scene, lights, targets, height_scale, cfg: FitConfig, T):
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
        from ._shader import to_numpy
        return to_numpy(image, self.scene.camera)


@dataclass
class FitResult:
    height: np.ndarray            # world units, finest resolution
    observed: np.ndarray          # bool mask
    log: list                     # dict rows
    metrics: dict
    renders: list                 # (H, W, 3) fitted images


def height_metrics(fit_world, true_world, observed, normal_fn=None):
    """height_rel_rmse and the gauge-aligned error map over observed texels."""
    if not observed.any():
        return {"height_rel_rmse": None, "observed_fraction": 0.0}
    diff = fit_world - true_world
    diff = diff - diff[observed].mean()
    spread = true_world[observed].std()
    rel = float(np.sqrt(np.mean(diff[observed] ** 2)) / spread) if spread > 0 else None
    return {"height_rel_rmse": rel, "observed_fraction": float(observed.mean())}


def texel_normals(scene, height_world, model, scheme, T):
    """Perturbed unit normals at texel centres, (H, W, 3)."""
    H, W = height_world.shape
    v, u = np.meshgrid((np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W, indexing="ij")
    uv = T.Array2(T.Float(u.ravel()), T.Float(v.ravel()))
    from ._normals import perturbed_normal
    sp = scene.surface.point(uv, T)
    hf = HeightField(np.asarray(height_world, np.float64), wrap_u=scene.surface.wrap_u, T=T)
    n, _ = perturbed_normal(model, sp, *hf.eval(uv, scheme), scene.surface.orientation)
    return np.stack([np.array(c) for c in n], -1).reshape(H, W, 3)


def normal_mae_deg(a, b, mask):
    if not mask.any():
        return None
    from ._normals import angular_errors_deg
    return float(angular_errors_deg(a, b)[mask].mean())


# --- the driver -------------------------------------------------------------------------------

CHECKPOINT = "checkpoint.npz"


def _save_checkpoint(path, cfg, stage, it, variables, adam, log, elapsed, height=None, material=None):
    """variables/adam: the optimiser's arrays and Adam states by name, mid-stage; or, at a
    stage boundary, None plus the composed height (and material unknowns) the next stage starts from."""
    from ._io import write_checkpoint
    payload = {"stage": np.array(stage), "it": np.array(it),
               "elapsed": np.array(elapsed), "log": np.array(json.dumps(log))}
    for key, value in (variables or {}).items():
        payload[f"var_{key}"] = np.asarray(value, np.float64)
    for key, (t, m, v) in (adam or {}).items():
        payload.update({f"adam_{key}_t": np.array(t), f"adam_{key}_m": np.asarray(m, np.float32),
                        f"adam_{key}_v": np.asarray(v, np.float32)})
    if height is not None:
        payload["height"] = np.asarray(height, np.float64)
    if material is not None:
        payload["material"] = np.asarray(material, np.float64)
    write_checkpoint(path, cfg.fingerprint(), payload)


def load_checkpoint(path, cfg):
    from ._io import read_checkpoint
    data = read_checkpoint(path, cfg.fingerprint(),
                           "was written with different fit options; rerun with the same options to resume")
    variables = {k[4:]: v for k, v in data.items() if k.startswith("var_")} or None
    adam = {k[5:-2]: (int(data[k]), data[k[:-2] + "_m"], data[k[:-2] + "_v"]) for k in data
            if k.startswith("adam_") and k.endswith("_t")} or None
    return {"stage": int(data["stage"]), "it": int(data["it"]), "values": variables, "adam": adam,
            "height": data.get("height"), "material": data.get("material"), "log": json.loads(str(data["log"])),
            "elapsed": float(data["elapsed"])}


def _adam_states(opt):
    out = {}
    for key in opt.keys():
        t, m, v, _ = opt.state[key][3]
        out[key] = (int(np.array(t).ravel()[0]) if isinstance(t, dr.ArrayBase) else int(t), np.array(m), np.array(v))
    return out


def _restore_adam(opt, adam, T):
    for key, (t, m, v) in adam.items():
        # drjit 1.5's Adam keeps (value, promoted, lr, (t, m, v, v_max)) per parameter
        value, promoted, lr, (t0, _, _, _) = opt.state[key]
        opt.state[key] = (value, promoted, lr, (T.UInt([t]) if isinstance(t0, dr.ArrayBase) else t,
                                                T.Float(m), T.Float(v), None))


def fit(scene, lights, targets, height_scale, cfg: FitConfig, *, truth=None, T=None, progress=True,
        checkpoint=None, resume=False):
    """Recover the height map. ``truth`` (world units, any resolution) enables error metrics.

    checkpoint: a path written every ``cfg.checkpoint_every`` iterations and on Ctrl-C;
    resume: continue from it (same options required).
    """
    from tqdm.auto import tqdm
    from ._backend import array_namespace
    cfg.validate()
    T = T or array_namespace()
    if cfg.backend == "mitsuba":
        from ._fit_mitsuba import MitsubaProblem
        problem = MitsubaProblem(scene, lights, targets, height_scale, cfg, T)
    else:
        problem = ShaderProblem(scene, lights, targets, height_scale, cfg, T)
    wrap_u = scene.surface.wrap_u
    stage_iters = cfg.stage_iterations()
    state = {"stage": 0, "it": 0, "values": None, "adam": None, "height": None, "log": [], "elapsed": 0.0}
    if resume:
        state = load_checkpoint(checkpoint, cfg)
    log = state["log"]
    done = sum(stage_iters[:state["stage"]]) + state["it"]
    bar = tqdm(total=cfg.iterations, initial=done, disable=not progress, desc="fit", unit="it",
               dynamic_ncols=True, leave=True)
    t_start = time.perf_counter() - state["elapsed"]
    # optimiser variables mid-stage (by name); composed height (D units) and material unknowns
    variables, height, mvalues = state["values"], state["height"], state.get("material")
    mparam = MaterialParam(scene.material, cfg, tuple(cfg.schedule[-1]), wrap_u, T)
    if mvalues is None:
        mvalues = mparam.initial()
    try:
        for s in range(state["stage"], len(cfg.schedule)):
            shape = tuple(cfg.schedule[s])
            mask, _ = observed_mask(problem.hits, lights, shape, wrap_u, cfg.observe, T)
            param = Pyramid(shape, cfg.levels, wrap_u, mask, T)
            truth_s = resample(truth, shape, wrap_u, T) if truth is not None else None
            resuming = s == state["stage"] and variables is not None
            if not resuming:
                start = np.zeros(shape) if height is None else resample(height, shape, wrap_u, T)
                variables = {"x": param.initial(start)}
                if mparam.size:
                    variables["m"] = mvalues
            start_it = state["it"] if resuming else 0

            def record(it, loss, height_of):
                """Log one iteration; height_of() gives the current height (D units), asked for
                only when metrics are due."""
                row = {"stage": s, "iteration": sum(stage_iters[:s]) + it + 1, "resolution": f"{shape[0]}x{shape[1]}",
                       "seconds": time.perf_counter() - t_start, "loss": loss}
                if truth_s is not None and ((it + 1) % 10 == 0 or it + 1 == stage_iters[s]):
                    row.update(height_metrics(height_of().reshape(shape) * height_scale, truth_s, mask))
                log.append(row)
                bar.set_postfix(res=row["resolution"], loss=f"{loss:.3e}", refresh=False)
                bar.update(1)

            def save(it, vals, adam):
                if checkpoint:
                    _save_checkpoint(checkpoint, cfg, s, it, vals, adam, log, time.perf_counter() - t_start)

            def objective(v):
                material = mparam.material(v["m"]) if "m" in v else None
                return problem.loss(param.compose(v["x"]), shape, material)
            if cfg.optimizer == "adam":
                variables = _run_adam(objective, param, cfg, variables, start_it, stage_iters[s],
                                      state["adam"] if resuming else None, record, save, T)
            else:
                variables = {"x": _run_optimistix(lambda x: objective({"x": x}), param, cfg, variables["x"],
                                                  stage_iters[s], record, T)}
            coeffs = variables["x"]
            mvalues = variables.get("m", mvalues)
            height = np.array(param.compose(T.Float(coeffs.astype(np.float32))), dtype=np.float64).reshape(shape)
            if s + 1 < len(cfg.schedule) and checkpoint:
                _save_checkpoint(checkpoint, cfg, s + 1, 0, None, None, log, time.perf_counter() - t_start,
                                 height=height, material=mvalues)
    finally:
        bar.close()
    shape = tuple(cfg.schedule[-1])
    world = height * height_scale
    fitted_material = mparam.material(T.Float(np.asarray(mvalues, np.float32))) if mparam.size else None
    renders = [problem.to_numpy(img) for img in
               problem.render(T.Float(height.ravel().astype(np.float32)), shape, fitted_material)]
    metrics = {"final_loss": log[-1]["loss"] if log else None, "iterations": cfg.iterations,
               "seconds": time.perf_counter() - t_start, "optimizer": cfg.optimizer, "backend": cfg.backend,
               "observed_fraction": float(mask.mean()), "normal_model": cfg.normal_model, "scheme": cfg.scheme,
               "resolution": f"{shape[0]}x{shape[1]}", "levels": cfg.levels, **mparam.describe(np.asarray(mvalues), mask)}
    if truth is not None:
        truth_f = resample(truth, shape, wrap_u, T)
        metrics.update(height_metrics(world, truth_f, mask))
        metrics["normal_mae_deg"] = normal_mae_deg(
            texel_normals(scene, world, cfg.normal_model, cfg.scheme, T),
            texel_normals(scene, truth_f, cfg.normal_model, cfg.scheme, T), mask)
    if not mask.any():
        metrics["warning"] = "no texel is observed: the targets constrain nothing (check lights and camera)"
    return FitResult(height=world, observed=mask, log=log, metrics=metrics, renders=renders)


def _run_adam(objective, param, cfg, variables, start_it, n_iters, adam, record, save, T):
    """Adam over named variables ('x': height coefficients, 'm': material unknowns)."""
    from drjit.opt import Adam
    opt = Adam(lr=cfg.lr)
    for key, value in variables.items():
        opt[key] = T.Float(np.asarray(value, np.float32))
    if adam is not None:
        _restore_adam(opt, adam, T)
    snapshot = lambda: {k: np.array(opt[k], dtype=np.float64) for k in variables}
    it = start_it
    try:
        while it < n_iters:
            # optionally decay the step to 1/10 over the stage: late steps polish
            opt.set_learning_rate(cfg.lr * 0.1 ** (it / max(n_iters - 1, 1)) if cfg.lr_decay else cfg.lr)
            loss = objective({k: opt[k] for k in variables})
            dr.backward(loss)
            opt.step()
            dr.eval(*[opt[k] for k in variables])
            it += 1
            x = opt["x"]
            record(it - 1, float(loss[0]), lambda: np.array(param.compose(x), dtype=np.float64))
            if cfg.checkpoint_every and it % cfg.checkpoint_every == 0 and it < n_iters:
                save(it, snapshot(), _adam_states(opt))
    except KeyboardInterrupt:
        save(it, snapshot(), _adam_states(opt))
        raise
    return snapshot()


def _run_optimistix(objective, param, cfg, coeffs, n_iters, record, T):
    from ._jax_bridge import minimise
    evals = {"n": 0}

    def value_and_grad(x):
        x = T.Float(np.asarray(x, np.float32))
        dr.enable_grad(x)
        loss = objective(x)
        dr.backward(loss)
        value = float(loss[0])
        if evals["n"] < n_iters:          # an iteration = one loss-and-gradient evaluation
            record(evals["n"], value, lambda: np.array(param.compose(dr.detach(x)), dtype=np.float64))
        evals["n"] += 1
        return value, np.array(dr.grad(x), dtype=np.float64)
    x, _ = minimise(value_and_grad, coeffs, cfg.optimizer, max_steps=n_iters)
    return x
