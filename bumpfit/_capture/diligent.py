"""The DiLiGenT photometric-stereo layout: NNN.png images (16-bit, linear), filenames.txt,
light_directions.txt, light_intensities.txt, mask.png and an optional Normal_gt.mat."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._base.errors import BumpfitError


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
    from .._base.files import read_image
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
