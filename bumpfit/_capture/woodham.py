"""Classic photometric stereo, the baseline every capture fit is compared with: per-pixel
least-squares normals (Woodham 1980) and Frankot-Chellappa integration of a gradient field."""

from __future__ import annotations

import numpy as np

from .._base.errors import BumpfitError


def woodham_normals(images, light_dirs, mask=None):
    """Least-squares normals and albedo from K images (H, W) under unit light directions (K, 3)."""
    I = np.stack([np.asarray(i, float) for i in images], -1)          # H, W, K
    L = np.asarray(light_dirs, float)
    if L.shape != (I.shape[-1], 3):
        raise BumpfitError(f"need one light direction per image, got {L.shape} for {I.shape[-1]} images")
    G = I.reshape(-1, I.shape[-1]) @ np.linalg.pinv(L).T               # albedo * n
    rho = np.linalg.norm(G, axis=1)
    n = G / np.maximum(rho, 1e-12)[:, None]
    n = n.reshape(*I.shape[:2], 3)
    if mask is not None:
        n[~mask] = (0, 0, 1)
    return n, rho.reshape(I.shape[:2])


def frankot_chellappa(p, q):
    """Integrable surface z from gradients p = dz/dx, q = dz/dy (Fourier projection)."""
    H, W = p.shape
    wx = np.fft.fftfreq(W) * 2 * np.pi
    wy = np.fft.fftfreq(H) * 2 * np.pi
    u, v = np.meshgrid(wx, wy)
    denom = u ** 2 + v ** 2
    denom[0, 0] = 1.0
    Z = (-1j * u * np.fft.fft2(p) - 1j * v * np.fft.fft2(q)) / denom
    Z[0, 0] = 0.0
    return np.real(np.fft.ifft2(Z))
