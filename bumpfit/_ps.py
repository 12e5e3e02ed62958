"""Photometric stereo on captures in the DiLiGenT layout: the lecture's single polygon (the
image plane, seen by an orthographic camera) with a height field over the masked pixels, lit by
the capture's directional lights.

Model, per masked pixel and light k: I_k = albedo max(n . l_k, 0), with n = (-d_x, -d_y, 1)/|.|
the exact normal of the height field's graph (p'_u x p'_v for p' = (x, y, d(x, y))); the unknowns
are the height's slopes per pixel and the RGB albedo per pixel.

What the data need, and what was chosen (measured on the three bunny sets, see the issue notes):
attached shadows (n . l <= 0) give dark observations that carry no linear equation, so they are
dropped (at or below 1e-3 of the pixel's brightest); cast shadows and specular highlights are
sparse outliers of the Lambertian model, so the slopes minimise the L1 residual (iteratively
reweighted least squares) instead of L2. A fitted Blinn-Phong lobe and one-sided (darker-only)
weights were tried and did worse; soft cast shadows remain the main error. The slopes are
integrated into ``height.exr`` by Frankot-Chellappa for output; the normals come from the fit.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ._errors import BumpfitError
from ._normals import angular_errors_deg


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


def woodham(I_grey, L):
    """Least squares over all observations (the classic baseline): (P, 3) normals, albedo."""
    G = I_grey @ np.linalg.pinv(L).T
    rho = np.linalg.norm(G, axis=1)
    return G / np.maximum(rho, 1e-12)[:, None], rho


def _weighted_ls(I_grey, L, w):
    """Per-pixel weighted least squares for b = albedo x normal: (normals, albedo)."""
    A = np.einsum("pk,ki,kj->pij", w, L, L)
    b = np.einsum("pk,pk,ki->pi", w, I_grey, L)
    ok = (w > 0).sum(1) >= 3
    A[~ok] = np.eye(3)
    G = np.linalg.solve(A, b[..., None])[..., 0]
    G[~ok] = (0, 0, 1e-3)            # too few lit observations: facing the camera, flagged
    rho = np.linalg.norm(G, axis=1)
    return G / np.maximum(rho, 1e-12)[:, None], rho, ok


@dataclass
class PSConfig:
    rounds: int = 30              # IRLS rounds of the L1 fit
    dark: float = 1e-3            # observations at or below this x the pixel's brightest: shadows
    irls_floor: float = 1e-3      # residual floor of the IRLS weights, x the median radiance


def fit_ps(data: PSData, cfg: PSConfig, progress=True):
    """Robust (L1) photometric stereo on the height field's slopes. Returns a dict with normals,
    albedo, height, renders, error map, per-round log and metrics (the Woodham baseline too)."""
    from tqdm.auto import tqdm
    from ._baselines import frankot_chellappa
    t0 = time.perf_counter()
    K, H, W, _ = data.radiance.shape
    m = data.mask.ravel()
    I = data.radiance.reshape(K, H * W, 3)[:, m].astype(np.float64)     # K, P, 3
    grey = I.mean(-1).T                                                   # P, K
    L = data.lights
    lit = (grey > cfg.dark * grey.max(1, keepdims=True)).astype(float)
    n, rho, ok = _weighted_ls(grey, L, lit)
    scale = float(np.median(grey[lit > 0])) if lit.any() else 1.0
    log = []
    for r in tqdm(range(cfg.rounds), desc="fit-ps", disable=not progress, unit="round"):
        res = grey - (n * rho[:, None]) @ L.T
        w = lit / np.maximum(np.abs(res), cfg.irls_floor * scale)       # IRLS weights of |res|
        n, rho, ok = _weighted_ls(grey, L, w)
        log.append({"round": r + 1, "seconds": time.perf_counter() - t0,
                    "l1_residual": float(np.sum(lit * np.abs(res)) / max(lit.sum(), 1))})
    shading = np.clip(n @ L.T, 0, None)                                   # P, K
    wts = lit * shading
    albedo = np.stack([(wts * I[..., c].T).sum(1) / np.maximum((wts * shading).sum(1), 1e-12) for c in range(3)], -1)
    normals = np.zeros((H * W, 3))
    normals[:, 2] = 1.0
    normals[m] = n
    alb = np.zeros((H * W, 3))
    alb[m] = albedo
    nz = np.maximum(n[:, 2], 1e-3)
    gx, gy = np.zeros(H * W), np.zeros(H * W)
    gx[m], gy[m] = -n[:, 0] / nz, n[:, 1] / nz          # image rows go down, y goes up
    height = frankot_chellappa(gx.reshape(H, W), gy.reshape(H, W))
    height = np.where(data.mask, height - height[data.mask].mean(), 0.0)
    renders = []
    for k in range(K):
        img = np.zeros((H * W, 3))
        img[m] = albedo * np.clip(n @ L[k], 0, None)[:, None]
        renders.append(img.reshape(H, W, 3).astype(np.float32))
    seconds = time.perf_counter() - t0
    n_wood, _ = woodham(grey, L)
    metrics = {"seconds": seconds, "lights": K, "pixels": int(m.sum()), "unconstrained_pixels": int((~ok).sum()),
               "options": asdict(cfg)}
    error_map = None
    if data.normal_gt is not None:
        gt = data.normal_gt.reshape(H * W, 3)[m]
        err, errw = angular_errors_deg(n, gt), angular_errors_deg(n_wood, gt)
        metrics.update(normal_mae_deg=float(err.mean()), normal_median_deg=float(np.median(err)),
                       baseline_l2_mae_deg=float(errw.mean()), baseline_l2_median_deg=float(np.median(errw)))
        emap = np.zeros(H * W)
        emap[m] = err
        error_map = emap.reshape(H, W)
    return {"normals": normals.reshape(H, W, 3), "albedo": alb.reshape(H, W, 3), "height": height,
            "renders": renders, "metrics": metrics, "log": log, "error_map": error_map}


def ps_report(path, data, result):
    """Input, fit and error for a few lights; normals, ground truth, error map; metrics."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ._io import atomic_path, tonemap
    K = len(data.radiance)
    picks = sorted(set(np.linspace(0, K - 1, min(3, K)).round().astype(int).tolist()))
    fig, axes = plt.subplots(2, 3 * 2, figsize=(18, 6.5), constrained_layout=True)
    peak = float(np.percentile(data.radiance[:, data.mask], 99.5)) or 1.0
    for c, k in enumerate(picks):
        axes[0, 2 * c].imshow(tonemap(data.radiance[k], 0.9 / peak))
        axes[0, 2 * c].set_title(f"input: {data.names[k]}", fontsize=9)
        axes[0, 2 * c + 1].imshow(tonemap(result["renders"][k], 0.9 / peak))
        axes[0, 2 * c + 1].set_title("fit (Lambertian re-render)", fontsize=9)
    for ax in axes[0]:
        ax.axis("off")
    enc = lambda nn: np.where(data.mask[..., None], (nn + 1) / 2, 1.0)
    axes[1, 0].imshow(enc(result["normals"]))
    axes[1, 0].set_title("recovered normals ((n + 1) / 2)", fontsize=9)
    if data.normal_gt is not None:
        axes[1, 1].imshow(enc(data.normal_gt))
        axes[1, 1].set_title("ground-truth normals", fontsize=9)
        h = axes[1, 2].imshow(np.where(data.mask, result["error_map"], np.nan), cmap="magma", vmin=0,
                              vmax=max(5.0, float(np.percentile(result["error_map"][data.mask], 99))))
        axes[1, 2].set_title("angular error (degrees)", fontsize=9)
        fig.colorbar(h, ax=axes[1, 2], fraction=0.046).set_label("degrees")
    h = axes[1, 3].imshow(np.where(data.mask, result["height"], np.nan), cmap="viridis")
    axes[1, 3].set_title("height (Frankot-Chellappa, pixel units)", fontsize=9)
    fig.colorbar(h, ax=axes[1, 3], fraction=0.046)
    axes[1, 4].imshow(np.clip(result["albedo"] / max(result["albedo"][data.mask].max(), 1e-12), 0, 1))
    axes[1, 4].set_title("albedo (RGB, normalised)", fontsize=9)
    for ax in axes[1, :5]:
        ax.axis("off")
    axes[1, 5].axis("off")
    axes[1, 5].text(0, 1, "\n".join(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}"
                                     for k, v in sorted(result["metrics"].items()) if k != "options"),
                    va="top", family="monospace", fontsize=8)
    fig.suptitle(f"bumpfit fit-ps: {data.folder.name} ({K} lights)", fontsize=12)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)
