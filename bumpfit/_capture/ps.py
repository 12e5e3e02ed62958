"""Photometric stereo on captures in the DiLiGenT layout: the lecture's single polygon (the
image plane, seen by an orthographic camera) with a height field over the masked pixels, lit by
the capture's directional lights.

Model, per masked pixel and light k:  I_k = albedo max(max(n . l_k, 0) - c, 0),
with n = (-d_x, -d_y, 1)/|.| the exact normal of the height field's graph (p'_u x p'_v for
p' = (x, y, d(x, y))), an RGB albedo per pixel, and a light-independent shading offset c
(c < 0 is ambient light; c > 0 a dark bias, which the bunny sets turned out to carry).

What the data need, and why (measured on the three bunny sets, see README):
- attached shadows (n . l <= 0) and hard cast shadows give dark observations that carry no
  linear equation: dropped (at or below ``dark`` x the pixel's brightest, or predicted n . l <= 0);
- the cast-shadow set's "soft attenuation" is an offset: its images are about
  albedo (n . l - 0.11), median residual 0.16% of the albedo. Plain Lambert misreads it as tilted
  normals (3.57 deg); one offset c for the capture (``offset="global"``, estimated as the median
  of per-pixel 4-unknown fits) brings the error to 0.15 deg. ``"pixel"`` keeps one c per pixel
  (spatially varying ambient light), at the price of a fourth unknown in every pixel;
- specular highlights are sparse outliers of the Lambertian model: the slopes minimise the L1
  residual (iteratively reweighted least squares) instead of L2. No lobe is fitted: the set's
  specular part is sparkle that a Blinn-Phong lobe of the true normals misses by 93%.
The normals come from the fit; ``height.exr`` integrates them over the mask (weighted least
squares, ``_integrate``), and ``height_normal_mae_deg`` says how far its own normals are off.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass

import numpy as np

from .diligent import PSData, load_diligent, select_lights
from .._base.errors import BumpfitError
from .._scene.normals import angular_errors_deg
from .ps_report import ps_report

__all__ = ["PSConfig", "PSData", "fit_ps", "load_diligent", "ps_report", "select_lights"]

OFFSET_MODELS = ("none", "global", "pixel")
CHECKPOINT = "checkpoint.npz"


@dataclass
class PSConfig:
    rounds: int = 30              # IRLS rounds of each L1 stage
    dark: float = 1e-3            # observations at or below this x the pixel's brightest: shadows
    irls_floor: float = 1e-3      # residual floor of the IRLS weights, x the median radiance
    offset: str = "global"        # shading offset c: none (c = 0) | global (one c) | pixel (one per pixel)
    checkpoint_every: int = 10    # rounds between checkpoints (0: none)

    def validate(self):
        if self.offset not in OFFSET_MODELS:
            raise BumpfitError(f"offset must be one of {', '.join(OFFSET_MODELS)}, got {self.offset!r}")
        if self.rounds < 1 or not 0 <= self.dark < 1 or self.irls_floor <= 0:
            raise BumpfitError("rounds >= 1, 0 <= dark < 1 and irls_floor > 0 are required")
        return self


def _weighted_ls(target, A, w):
    """Per-pixel weighted least squares target_k ~ x . A_k: (P, m) solutions and which pixels
    had at least m observations (the rest get x = 0)."""
    m = A.shape[1]
    M = np.einsum("pk,ki,kj->pij", w, A, A)
    r = np.einsum("pk,pk,ki->pi", w, target, A)
    ok = (w > 0).sum(1) >= m
    # a scale-free singularity test, far cheaper than a condition number per pixel
    tr = np.trace(M, axis1=1, axis2=2)
    ok &= np.linalg.det(M) > 1e-12 * np.maximum(tr / m, 1e-300) ** m
    M[~ok] = np.eye(m)
    x = np.linalg.solve(M, r[..., None])[..., 0]
    x[~ok] = 0.0
    return x, ok


def _irls_round(grey, bright, L, x, c, floor, first):
    """One L1 round. x: (P, 3) = albedo n with c fixed per pixel, or (P, 4) = (albedo n, e) with
    the offset free (e = -albedo c). Observations in predicted attached shadow are not used."""
    free_offset = x.shape[1] == 4
    A = np.hstack([L, np.ones((len(L), 1))]) if free_offset else L
    b = x[:, :3]
    use = bright if first else bright & (b @ L.T > 0)
    target = grey if free_offset else grey + c[:, None] * np.linalg.norm(b, axis=1)[:, None]
    res = np.abs(target - x @ A.T)
    w = use.astype(float) if first else use / np.maximum(res, floor)
    x_new, ok = _weighted_ls(target, A, w)
    return x_new, ok, float(res[use].mean()) if use.any() else 0.0


def _offset_from_pixel_fits(x4, ok, used, global_only):
    """c per pixel (-e / albedo) from the 4-unknown fits. The capture's c is the median over
    pixels with at least 4 lit observations (exactly determined ones are noisy one by one, not in
    the median); a pixel keeps its own c only with a spare observation (5 or more)."""
    rho = np.linalg.norm(x4[:, :3], axis=1)
    good = ok & (used >= 4) & (rho > 0)
    if not good.any():
        return np.zeros(len(x4)), 0.0
    c_pixel = -x4[:, 3] / np.maximum(rho, 1e-30)
    c = float(np.median(c_pixel[good]))
    if global_only:
        return np.full(len(x4), c), c
    return np.where(good & (used >= 5), c_pixel, c), c


def _fingerprint(cfg, data, grey):
    opts = {k: v for k, v in asdict(cfg).items() if k != "checkpoint_every"}
    return json.dumps({"options": opts, "images": data.names, "pixels": int(grey.shape[0]),
                       "checksum": float(np.round(grey.sum(), 6))}, sort_keys=True)


def _save_checkpoint(path, fingerprint, stage, rnd, x, c, log, elapsed):
    from .._base.files import write_checkpoint
    write_checkpoint(path, fingerprint, {"stage": np.array(stage), "round": np.array(rnd), "x": x, "c": c,
                                         "log": np.array(json.dumps(log)), "elapsed": np.array(elapsed)})


def _load_checkpoint(path, fingerprint):
    from .._base.files import read_checkpoint
    state = read_checkpoint(path, fingerprint, "was written for other images or options; rerun with the same ones to resume")
    return {"stage": int(state["stage"]), "round": int(state["round"]), "x": state["x"], "c": state["c"],
            "log": json.loads(str(state["log"])), "elapsed": float(state["elapsed"])}


def fit_ps(data: PSData, cfg: PSConfig, progress=True, checkpoint=None, resume=False):
    """Robust (L1) photometric stereo with a shading offset. Returns a dict with normals, albedo,
    height, renders, error map, per-round log and metrics (the Woodham baseline too).
    checkpoint: a path written every ``cfg.checkpoint_every`` rounds and on Ctrl-C; resume=True
    continues from it."""
    from tqdm.auto import tqdm
    from .woodham import woodham_normals
    from .integrate import height_normals, integrate_normals, interior
    cfg.validate()
    t0 = time.perf_counter()
    K, H, W, _ = data.radiance.shape
    m = data.mask.ravel()
    I = data.radiance.reshape(K, H * W, 3)[:, m].astype(np.float64)     # K, P, 3
    grey = I.mean(-1).T                                                   # P, K
    L = data.lights
    P = grey.shape[0]
    bright = grey > cfg.dark * grey.max(1, keepdims=True)
    floor = cfg.irls_floor * (float(np.median(grey[bright])) if bright.any() else 1.0)
    # stage 0 estimates the offset with a fourth unknown per pixel (needs 4 lights); stage 1 fits
    # the normals with the offset fixed
    stages = [0, 1] if cfg.offset != "none" and K >= 4 else [1]
    fp = _fingerprint(cfg, data, grey)
    stage, rnd, x, c, log, elapsed0 = stages[0], 0, None, np.zeros(P), [], 0.0
    if resume:
        state = _load_checkpoint(checkpoint, fp)
        stage, rnd, x, c, log, elapsed0 = (state["stage"], state["round"], state["x"], state["c"], state["log"],
                                           state["elapsed"])
    c_global = float(np.median(c)) if P else 0.0
    bar = tqdm(total=len(stages) * cfg.rounds, desc="fit-ps", disable=not progress, unit="round",
               initial=stages.index(stage) * cfg.rounds + rnd)
    try:
        for s in stages[stages.index(stage):]:
            if x is None or x.shape[1] != (4 if s == 0 else 3):
                x = np.zeros((P, 4 if s == 0 else 3))
                rnd = 0
            while rnd < cfg.rounds:
                x, ok, l1 = _irls_round(grey, bright, L, x, c, floor, first=rnd == 0)
                rnd += 1
                log.append({"stage": "offset" if s == 0 else "normals", "round": rnd,
                            "seconds": elapsed0 + time.perf_counter() - t0, "l1_residual": l1,
                            "offset_median": c_global})
                bar.update(1)
                if checkpoint and cfg.checkpoint_every and rnd % cfg.checkpoint_every == 0 and rnd < cfg.rounds:
                    _save_checkpoint(checkpoint, fp, s, rnd, x, c, log, elapsed0 + time.perf_counter() - t0)
            if s == 0:
                used = (bright & (x[:, :3] @ L.T > 0)).sum(1)
                c, c_global = _offset_from_pixel_fits(x, ok, used, cfg.offset == "global")
                x = None
                if checkpoint and cfg.checkpoint_every:
                    _save_checkpoint(checkpoint, fp, 1, 0, np.zeros((P, 3)), c, log,
                                     elapsed0 + time.perf_counter() - t0)
    except KeyboardInterrupt:
        if checkpoint and x is not None:
            _save_checkpoint(checkpoint, fp, s, rnd, x, c, log, elapsed0 + time.perf_counter() - t0)
        raise
    finally:
        bar.close()
    # pixels left with fewer than 3 lit observations (few lights, most in shadow): their dark
    # observations become equations b . l = 0, as in Woodham's least squares
    fallback = ~ok
    if fallback.any():
        x_all, ok_all = _weighted_ls(grey[fallback], L, np.ones((int(fallback.sum()), K)))
        x[fallback] = x_all
        ok = ok.copy()
        ok[fallback] = ok_all
    rho = np.linalg.norm(x, axis=1)
    ok &= rho > 0
    n = np.where(ok[:, None], x / np.maximum(rho, 1e-30)[:, None], (0.0, 0.0, 1.0))
    shading = np.clip(np.clip(n @ L.T, 0, None) - c[:, None], 0, None)   # P, K
    # the albedo with the fit's L1 weights, so highlights and shadow edges do not inflate it
    grey_res = grey - rho[:, None] * shading
    wts = bright * shading / np.maximum(np.abs(grey_res), floor)
    albedo = np.stack([(wts * I[..., ch].T).sum(1) / np.maximum((wts * shading).sum(1), 1e-12) for ch in range(3)], -1)
    normals = np.zeros((H * W, 3))
    normals[:, 2] = 1.0
    normals[m] = n
    alb = np.zeros((H * W, 3))
    alb[m] = albedo
    height = integrate_normals(normals.reshape(H, W, 3), data.mask)
    renders = []
    for k in range(K):
        img = np.zeros((H * W, 3))
        img[m] = albedo * shading[:, k:k + 1]
        renders.append(img.reshape(H, W, 3).astype(np.float32))
    seconds = elapsed0 + time.perf_counter() - t0
    n_wood, _ = woodham_normals(list(grey.T[:, :, None]), L)
    n_wood = n_wood[:, 0]
    metrics = {"seconds": seconds, "lights": K, "pixels": int(P), "unconstrained_pixels": int((~ok).sum()),
               "shadow_constrained_pixels": int(fallback.sum() - (~ok).sum()),
               "shading_offset": c_global, "options": asdict(cfg)}
    warnings = []
    if cfg.offset != "none" and K < 4:
        warnings.append("fewer than 4 lights: the shading offset cannot be estimated, c = 0 used")
    if (~ok).any():
        warnings.append(f"{int((~ok).sum())} of {P} pixels have too few distinct lit observations: "
                        "their normals face the camera")
    if warnings:
        metrics["warning"] = "; ".join(warnings)
    error_map = None
    if data.normal_gt is not None:
        gt = data.normal_gt.reshape(H * W, 3)[m]
        err, errw = angular_errors_deg(n, gt), angular_errors_deg(n_wood, gt)
        metrics.update(normal_mae_deg=float(err.mean()), normal_median_deg=float(np.median(err)),
                       baseline_l2_mae_deg=float(errw.mean()), baseline_l2_median_deg=float(np.median(errw)))
        inner = interior(data.mask).ravel()[m]
        if inner.any():
            herr = angular_errors_deg(height_normals(height).reshape(H * W, 3)[m][inner], gt[inner])
            metrics.update(height_normal_mae_deg=float(herr.mean()))
        emap = np.zeros(H * W)
        emap[m] = err
        error_map = emap.reshape(H, W)
    return {"normals": normals.reshape(H, W, 3), "albedo": alb.reshape(H, W, 3), "height": height,
            "renders": renders, "metrics": metrics, "log": log, "error_map": error_map}
