"""Images in and out: float32 EXR through OpenEXR, tone-mapped 8-bit PNG previews, 16-bit PNG
reading, JSON; every write goes to a temporary file in the same folder and is renamed into
place, so a crash or a full disk never leaves a partial file under the final name."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import BumpfitError

_EXR_CHANNELS = {1: "Y", 3: "RGB", 4: "RGBA"}


@contextlib.contextmanager
def atomic_path(path, suffix=None):
    """Yield a temporary path beside ``path``; rename it over ``path`` only on success."""
    path = Path(path)
    suffix = suffix or path.suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)      # mkstemp's 0600 would surprise users
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _writing(path, writer):
    try:
        with atomic_path(path) as tmp:
            writer(tmp)
    except OSError as e:
        raise BumpfitError(f"cannot write {path}: {e.strerror or e}") from None


def write_exr(path, image: np.ndarray) -> None:
    """Write an (H, W), (H, W, 1), (H, W, 3) or (H, W, 4) array as a float32 EXR."""
    import OpenEXR
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4):
        raise BumpfitError(f"cannot write an image of shape {image.shape} as EXR")
    if img.shape[2] == 2:
        channels = {"U": img[..., 0].copy(), "V": img[..., 1].copy()}
    elif img.shape[2] == 1:
        channels = {"Y": np.ascontiguousarray(img[..., 0])}
    else:
        channels = {_EXR_CHANNELS[img.shape[2]]: np.ascontiguousarray(img)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}

    def writer(tmp):
        with OpenEXR.File(header, channels) as f:
            f.write(tmp)
    _writing(path, writer)


def read_exr(path) -> np.ndarray:
    """Read an EXR as float32: (H, W) for one channel, else (H, W, C)."""
    import OpenEXR
    path = Path(path)
    if not path.is_file():
        raise BumpfitError(f"no such image: {path}")
    try:
        with OpenEXR.File(str(path)) as f:
            chans = f.channels()
            if "RGB" in chans or "RGBA" in chans:
                img = chans.get("RGBA", chans.get("RGB")).pixels
            elif len(chans) == 1:
                img = next(iter(chans.values())).pixels
            else:
                img = np.stack([chans[k].pixels for k in sorted(chans)], -1)
    except BumpfitError:
        raise
    except Exception as e:  # OpenEXR raises bare RuntimeErrors for corrupt files
        raise BumpfitError(f"cannot read EXR {path}: {str(e).splitlines()[0] if str(e) else 'corrupt file'}") from None
    return np.asarray(img, dtype=np.float32)


def read_hdr(path) -> np.ndarray:
    """A Radiance .hdr (RGBE) image as (H, W, 3) float32, read by Mitsuba's own Bitmap (which
    the project has anyway; Pillow cannot read RGBE)."""
    path = Path(path)
    if not path.is_file():
        raise BumpfitError(f"no such image: {path}")
    try:
        import mitsuba as mi
        img = np.array(mi.Bitmap(str(path)), dtype=np.float32)
    except Exception as e:   # Mitsuba raises RuntimeError for unreadable files
        raise BumpfitError(f"cannot read HDR image {path}: {str(e).splitlines()[0] if str(e) else 'corrupt file'}") from None
    return img


def read_image(path) -> np.ndarray:
    """EXR (linear float) or PNG (16-bit kept at full depth, scaled to [0, 1])."""
    path = Path(path)
    if path.suffix.lower() == ".exr":
        return read_exr(path)
    if path.suffix.lower() == ".hdr":
        return read_hdr(path)
    if not path.is_file():
        raise BumpfitError(f"no such image: {path}")
    if path.suffix.lower() == ".png":
        return _read_png(path)
    import imageio.v3 as iio
    try:
        img = iio.imread(path)
    except Exception as e:
        raise BumpfitError(f"cannot read image {path}: {e}") from None
    scale = 65535.0 if img.dtype == np.uint16 else 255.0 if img.dtype == np.uint8 else 1.0
    return img.astype(np.float32) / scale


def _read_png(path) -> np.ndarray:
    """PNG through pypng, which keeps 16-bit samples (Pillow would round RGB to 8 bits)."""
    import png
    try:
        with open(path, "rb") as f:        # pypng's filename= form leaves the file open
            width, height, rows, info = png.Reader(file=f).asDirect()
            data = np.vstack([np.asarray(r, dtype=np.uint32) for r in rows])
    except (png.Error, ValueError, OSError, EOFError) as e:
        raise BumpfitError(f"cannot read image {path}: {e}") from None
    planes = info["planes"]
    img = data.reshape(height, width, planes).astype(np.float32) / float(2 ** info["bitdepth"] - 1)
    return img[..., 0] if planes == 1 else img


def write_png16(path, image: np.ndarray) -> None:
    """A 16-bit PNG of values in [0, 1] (grey or RGB)."""
    import png
    img = np.clip(np.nan_to_num(np.asarray(image, np.float64)), 0, 1)
    q = np.round(img * 65535).astype(np.uint16)
    grey = q.ndim == 2
    rows = q.reshape(q.shape[0], -1)

    def writer(tmp):
        with open(tmp, "wb") as f:
            png.Writer(q.shape[1], q.shape[0], greyscale=grey, bitdepth=16).write(f, rows.tolist())
    _writing(path, writer)


def tonemap(image: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """Linear radiance to 8-bit sRGB (clipped), NaN-safe."""
    x = np.nan_to_num(np.asarray(image, np.float32) * exposure, nan=0.0, posinf=1.0, neginf=0.0)
    x = np.clip(x, 0, 1)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return (srgb * 255 + 0.5).astype(np.uint8)


def write_png(path, image: np.ndarray, exposure: float = 1.0, linear: bool = True) -> None:
    """A preview PNG; ``linear`` images are tone-mapped, others written as 8-bit [0, 1]."""
    import imageio.v3 as iio
    img = tonemap(image, exposure) if linear else (np.clip(np.nan_to_num(image), 0, 1) * 255 + 0.5).astype(np.uint8)
    _writing(path, lambda tmp: iio.imwrite(tmp, img, extension=".png"))


def write_csv(path, rows) -> None:
    """Rows of dicts as CSV; the columns are the union of the rows' keys, in first-seen order."""
    import csv
    import io
    keys = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys)
    writer.writeheader()
    writer.writerows(rows)
    _writing(path, lambda tmp: Path(tmp).write_text(buf.getvalue()))


def write_json(path, obj) -> None:
    def writer(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=2, sort_keys=True, allow_nan=False)
            f.write("\n")
    _writing(path, writer)


def write_checkpoint(path, fingerprint: str, arrays: dict) -> None:
    """Arrays and the fingerprint of the run that wrote them, as one .npz written atomically."""
    def writer(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, fingerprint=np.array(fingerprint), **arrays)
    _writing(path, writer)


def read_checkpoint(path, fingerprint: str, mismatch: str) -> dict:
    """The arrays of a checkpoint written by write_checkpoint; ``mismatch`` is the error when its
    fingerprint is not ``fingerprint`` (another run's options or inputs)."""
    try:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise BumpfitError(f"cannot read the checkpoint {path}: {e}") from None
    if str(arrays.pop("fingerprint", "")) != fingerprint:
        raise BumpfitError(f"{path} {mismatch}")
    return arrays


def read_json(path):
    path = Path(path)
    if not path.is_file():
        raise BumpfitError(f"no such file: {path}")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BumpfitError(f"{path} is not valid JSON: {e}") from None
