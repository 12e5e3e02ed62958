"""Photometric stereo on captures in the DiLiGenT layout: the lecture's single polygon (the
image plane, seen by an orthographic camera) with a height field over the masked pixels, lit by
the capture's directional lights.

Model, per masked pixel and light k (view v = +z):

    I_k = albedo * max(n . l_k, 0) + ks (e + 8) / (8 pi) max(n . h_k, 0)^e max(n . l_k, 0)

with n = (-d_x, -d_y, 1) / |.| the exact normal of the height field's graph (p'_u x p'_v for
p' = (x, y, d(x, y))); the free variables are the height's slopes (d_x, d_y) per pixel, the RGB
albedo per pixel, and one specular lobe (ks, e) shared by the object. Why this model: the data
are Lambertian with attached shadows (n . l <= 0, modelled by the max), cast shadows (dark where
the model predicts light: observations at or below the dark threshold carry no equation), and a
specular lobe (modelled, with a Huber loss for what the lobe misses). The slopes are integrated
into ``height.exr`` by Frankot-Chellappa for output only; the normals come straight from the fit.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import drjit as dr
import numpy as np

from ._errors import BumpfitError


@dataclass
class PSData:
    radiance: np.ndarray          # K, H, W, 3 (png / 65535 / intensity)
    lights: np.ndarray            # K, 3 unit directions towards the lights
    mask: np.ndarray              # H, W bool
    normal_gt: np.ndarray | None  # H, W, 3
    names: list
    folder: Path


def _read_table(path, cols, what):
    if not path.is_file():
        raise BumpfitError(f"{path.parent} has no {path.name} ({what})")
    try:
        arr = np.loadtxt(path, ndmin=2)
    except ValueError as e:
        raise BumpfitError(f"{path} is not a table of numbers: {e}") from None
    if arr.shape[1] != cols:
        raise BumpfitError(f"{path}: expected {cols} columns, got {arr.shape[1]}")
    return arr


def select_lights(spec, k_total):
    """'1,5,9' (1-based indices) or 'N' (N evenly spread over the sequence) -> 0-based indices."""
    if spec is None:
        return list(range(k_total))
    spec = str(spec).strip()
    try:
        if "," in spec:
            idx = [int(s) - 1 for s in spec.split(",") if s.strip()]
        else:
            n = int(spec)
            if not 1 <= n <= k_total:
                raise BumpfitError(f"--lights {n}: the capture has {k_total} lights")
            idx = np.unique(np.round(np.linspace(0, k_total - 1, n)).astype(int)).tolist()
    except ValueError:
        raise BumpfitError(f"--lights takes a count or 1-based indices like 1,5,9; got {spec!r}") from None
    if not idx or min(idx) < 0 or max(idx) >= k_total or len(set(idx)) != len(idx):
        raise BumpfitError(f"--lights {spec}: indices must be distinct and between 1 and {k_total}")
    return idx


def load_diligent(folder, lights=None, progress=True) -> PSData:
    from tqdm.auto import tqdm
    from ._io import read_image
    folder = Path(folder)
    if not folder.is_dir():
        raise BumpfitError(f"no such capture folder: {folder}")
    fn = folder / "filenames.txt"
    if not fn.is_file():
        raise BumpfitError(f"{folder} has no filenames.txt (is it in the DiLiGenT layout?)")
    names = [s.strip() for s in fn.read_text().splitlines() if s.strip()]
    L = _read_table(folder / "light_directions.txt", 3, "one unit light direction per image")
    E = _read_table(folder / "light_intensities.txt", 3, "RGB intensity per image")
    if not (len(names) == len(L) == len(E)):
        raise BumpfitError(f"{folder}: {len(names)} images, {len(L)} light directions and {len(E)} intensities disagree")
    if np.any(E <= 0) or not np.all(np.isfinite(E)):
        raise BumpfitError(f"{folder}/light_intensities.txt: intensities must be positive and finite")
    norms = np.linalg.norm(L, axis=1)
    if np.any(np.abs(norms - 1) > 1e-3):
        raise BumpfitError(f"{folder}/light_directions.txt: directions must be unit vectors")
    idx = select_lights(lights, len(names))
    mpath = folder / "mask.png"
    if not mpath.is_file():
        raise BumpfitError(f"{folder} has no mask.png")
    mask = read_image(mpath)
    mask = (mask.mean(-1) if mask.ndim == 3 else mask) > 0.5
    imgs = []
    for k in tqdm(idx, desc="reading", disable=not progress, unit="img"):
        img = read_image(folder / names[k])
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, -1)
        img = img[..., :3]
        if img.shape[:2] != mask.shape:
            raise BumpfitError(f"{names[k]} is {img.shape[1]} x {img.shape[0]} but mask.png is {mask.shape[1]} x {mask.shape[0]}")
        imgs.append(img / E[k][None, None, :].astype(np.float32))
    gt = None
    gpath = folder / "Normal_gt.mat"
    if gpath.is_file():
        import scipy.io
        try:
            gt = np.asarray(scipy.io.loadmat(gpath)["Normal_gt"], float)
        except (KeyError, ValueError, OSError) as e:
            raise BumpfitError(f"{gpath}: cannot read key 'Normal_gt' ({e})") from None
        if gt.shape != mask.shape + (3,):
            raise BumpfitError(f"{gpath}: Normal_gt is {gt.shape}, expected {mask.shape + (3,)}")
    if not mask.any():
        raise BumpfitError(f"{mpath} selects no pixel")
    return PSData(radiance=np.stack(imgs), lights=L[idx] / norms[idx, None], mask=mask, normal_gt=gt,
                  names=[names[k] for k in idx], folder=folder)


def angular_errors_deg(a, b):
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1)))


def woodham(I_grey, L):
    """Least squares over all observations (the classic baseline): (P, 3) normals, albedo."""
    G = I_grey @ np.linalg.pinv(L).T
    rho = np.linalg.norm(G, axis=1)
    return G / np.maximum(rho, 1e-12)[:, None], rho


def lit_least_squares(I_grey, L, dark):
    """Per-pixel least squares over the observations brighter than ``dark`` (shadows dropped)."""
    P = I_grey.shape[0]
    lit = I_grey > dark
    G = np.zeros((P, 3))
    # group pixels by their set of lit lights would be faster; the bunny has 20k pixels: loop
    # over pixels in blocks with a masked normal-equation solve
    A = np.einsum("pk,ki,kj->pij", lit.astype(float), L, L)
    b = np.einsum("pk,pk,ki->pi", lit.astype(float), I_grey, L)
    ok = lit.sum(1) >= 3
    A[~ok] = np.eye(3)
    G = np.linalg.solve(A, b[..., None])[..., 0]
    G[~ok] = (0, 0, 1e-3)
    rho = np.linalg.norm(G, axis=1)
    return G / np.maximum(rho, 1e-12)[:, None], rho


def trimmed_least_squares(I_grey, L, dark, low=0.95, high=1.1, rounds=10):
    """Per-pixel least squares that drops, round by round, observations darker than ``low`` x
    the model (cast shadows only darken) or brighter than ``high`` x it (highlights only
    brighten); a pixel left with fewer than four observations keeps its previous weights."""
    w = (I_grey > dark).astype(float)
    n, rho = _weighted_ls(I_grey, L, w)
    for _ in range(rounds):
        pred = rho[:, None] * np.clip(n @ L.T, 0, None)
        w_new = ((I_grey > dark) & (I_grey >= low * pred) & (I_grey <= high * pred + 1e-9)).astype(float)
        enough = w_new.sum(1) >= 4
        w = np.where(enough[:, None], w_new, w)
        n, rho = _weighted_ls(I_grey, L, w)
    return n, rho, w


def _weighted_ls(I_grey, L, w):
    A = np.einsum("pk,ki,kj->pij", w, L, L)
    b = np.einsum("pk,pk,ki->pi", w, I_grey, L)
    ok = (w > 0).sum(1) >= 3
    A[~ok] = np.eye(3)
    G = np.linalg.solve(A, b[..., None])[..., 0]
    G[~ok] = (0, 0, 1e-3)
    rho = np.linalg.norm(G, axis=1)
    return G / np.maximum(rho, 1e-12)[:, None], rho


@dataclass
class PSConfig:
    iterations: int = 300
    lr: float = 0.01
    dark: float = 1e-3            # observations at or below this (relative to the pixel's max) are shadows
    huber_delta: float = 0.01     # relative to the mean radiance
    darker_weight: float = 0.1    # residuals where the image is darker than the model (soft cast shadows)
    specular: bool = True


def fit_ps(data: PSData, cfg: PSConfig, progress=True):
    """Returns dict with normals (H, W, 3), albedo (H, W, 3), height (H, W), renders, metrics, log."""
    from tqdm.auto import tqdm
    from drjit.opt import Adam
    from ._backend import array_namespace
    from ._baselines import frankot_chellappa
    T = array_namespace()
    t0 = time.perf_counter()
    K, H, W, _ = data.radiance.shape
    m = data.mask.ravel()
    I = data.radiance.reshape(K, H * W, 3)[:, m]                         # K, P, 3
    grey = I.mean(-1).T                                                   # P, K
    P = grey.shape[0]
    scale = float(np.mean(grey[grey > 0])) if np.any(grey > 0) else 1.0
    dark = cfg.dark * grey.max(1, keepdims=True)
    n0, _, _ = trimmed_least_squares(grey, data.lights, dark)
    nz = np.maximum(n0[:, 2], 0.05)
    slopes0 = -n0[:, :2] / nz[:, None]
    # albedo per channel from the lit observations, given the initial normals
    shading = np.clip(n0 @ data.lights.T, 0, None)                       # P, K
    w = (grey > dark) * shading
    albedo0 = np.stack([(w * I[..., c].T).sum(1) / np.maximum((w * shading).sum(1), 1e-12) for c in range(3)], -1)
    # Dr.Jit unknowns
    F = T.Float
    opt = Adam(lr=cfg.lr)
    opt["p"], opt["q"] = F(slopes0[:, 0].astype(np.float32)), F(slopes0[:, 1].astype(np.float32))
    opt["log_albedo"] = F(np.log(np.maximum(albedo0, 1e-4)).astype(np.float32).ravel())
    if cfg.specular:
        opt["ks"], opt["log_e"] = F([0.01]), F([math.log(20.0)])
    obs = [[F(np.ascontiguousarray(I[k, :, c]).astype(np.float32)) for c in range(3)] for k in range(K)]
    weight = [F(((grey[:, k] > dark[:, 0])).astype(np.float32)) for k in range(K)]
    pix = dr.arange(T.UInt, P)
    log = []
    n_obs = float(sum((grey > dark).sum() for _ in [0])) * 3

    def model(k, p, q, alb, ks, e):
        n = T.Array3(-p, -q, 1.0)
        n = n * dr.rsqrt(dr.squared_norm(n))
        l = T.vec3(data.lights[k])
        ndl = dr.fmax(dr.dot(n, l), 0.0)
        out = [alb[c] * ndl for c in range(3)]
        if cfg.specular:
            h = T.vec3((data.lights[k] + np.array([0, 0, 1.0])) / np.linalg.norm(data.lights[k] + np.array([0, 0, 1.0])))
            spec = ks * (e + 8) / (8 * math.pi) * dr.power(dr.fmax(dr.dot(n, h), 0.0), e) * ndl
            out = [o + spec for o in out]
        return out

    bar = tqdm(range(cfg.iterations), desc="fit-ps", disable=not progress, unit="it")
    delta = cfg.huber_delta * scale
    for it in bar:
        p, q = opt["p"], opt["q"]
        la = opt["log_albedo"]
        alb = [dr.exp(dr.gather(F, la, pix * 3 + c)) for c in range(3)]
        ks = dr.maximum(opt["ks"], 0.0) if cfg.specular else None
        e = dr.exp(opt["log_e"]) if cfg.specular else None
        loss = 0.0
        for k in range(K):
            pred = model(k, p, q, alb, ks, e)
            for c in range(3):
                r = (pred[c] - obs[k][c]) * weight[k]
                a = dr.abs(r)
                # cast shadows only darken: where the image is darker than the model, trust it less
                w_side = dr.select(r > 0, cfg.darker_weight, 1.0)
                loss += dr.sum(w_side * dr.select(a < delta, 0.5 * r * r, delta * (a - 0.5 * delta)))
        loss = loss / (n_obs * scale * scale)
        dr.backward(loss)
        opt.step()
        value = float(loss[0])
        log.append({"iteration": it + 1, "seconds": time.perf_counter() - t0, "loss": value})
        bar.set_postfix(loss=f"{value:.3e}", refresh=False)
    p, q = np.array(opt["p"], np.float64), np.array(opt["q"], np.float64)
    n = np.stack([-p, -q, np.ones_like(p)], -1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    normals = np.zeros((H * W, 3))
    normals[:, 2] = 1.0
    normals[m] = n
    albedo = np.zeros((H * W, 3))
    albedo[m] = np.exp(np.array(opt["log_albedo"], np.float64).reshape(P, 3))
    # height for output: Frankot-Chellappa on the slopes (image rows go down, y goes up)
    gx = np.zeros(H * W)
    gy = np.zeros(H * W)
    gx[m], gy[m] = p, -q
    height = frankot_chellappa(gx.reshape(H, W), gy.reshape(H, W))
    height = np.where(data.mask, height - height[data.mask].mean(), 0.0)
    renders = []
    alb_np = albedo[m]
    ks = float(np.maximum(np.array(opt["ks"])[0], 0)) if cfg.specular else 0.0
    e = float(np.exp(np.array(opt["log_e"])[0])) if cfg.specular else 1.0
    for k in range(K):
        ndl = np.clip(n @ data.lights[k], 0, None)
        hv = data.lights[k] + np.array([0, 0, 1.0])
        hv /= np.linalg.norm(hv)
        pred = alb_np * ndl[:, None] + (ks * (e + 8) / (8 * math.pi) * np.clip(n @ hv, 0, None) ** e * ndl)[:, None]
        img = np.zeros((H * W, 3))
        img[m] = pred
        renders.append(img.reshape(H, W, 3))
    seconds = time.perf_counter() - t0
    n_wood, _ = woodham(grey, data.lights)
    metrics = {"seconds": seconds, "iterations": cfg.iterations, "lights": K, "pixels": int(P),
               "specular_ks": ks, "specular_exponent": e, "options": asdict(cfg)}
    if data.normal_gt is not None:
        gt = data.normal_gt.reshape(H * W, 3)[m]
        err = angular_errors_deg(n, gt)
        err0 = angular_errors_deg(n0, gt)
        errw = angular_errors_deg(n_wood, gt)
        metrics.update(normal_mae_deg=float(err.mean()), normal_median_deg=float(np.median(err)),
                       baseline_l2_mae_deg=float(errw.mean()), baseline_l2_median_deg=float(np.median(errw)),
                       initial_lit_ls_mae_deg=float(err0.mean()))
        emap = np.zeros(H * W)
        emap[m] = err
        metrics_map = emap.reshape(H, W)
    else:
        metrics_map = None
    return {"normals": normals.reshape(H, W, 3), "albedo": albedo.reshape(H, W, 3), "height": height,
            "renders": renders, "metrics": metrics, "log": log, "error_map": metrics_map}
