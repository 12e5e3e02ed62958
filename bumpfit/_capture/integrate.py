"""Height from per-pixel normals over a masked region: weighted least squares on the
neighbour differences (a screened Poisson problem on the mask only).

Frankot-Chellappa assumes a periodic, integrable field on the whole rectangle; an object's mask
has borders and occluding contours where the slopes run to infinity, and there the Fourier
projection spreads their error over the whole object. Here each difference h_b - h_a between
4-neighbours inside the mask must match the mean slope of the two pixels, weighted by
(n_z,a n_z,b)^2: a slope tan(theta) errs by delta / cos^2(theta) for a normal error delta, so
near-grazing pixels (creases, silhouettes) hardly pull and the height may jump there."""

from __future__ import annotations

import numpy as np


def integrate_normals(normals, mask, min_nz=1e-3):
    """normals: (H, W, 3) in image axes (x right, y up, z toward the viewer); mask: (H, W) bool.
    Returns the height (H, W) in pixel units, zero mean over the mask, zero outside it."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve
    H, W = mask.shape
    nz = np.maximum(normals[..., 2], min_nz)
    gx = -normals[..., 0] / nz                     # dh/dx, x to the right
    gy_rows = normals[..., 1] / nz                 # dh/d(row): rows go down, y goes up
    index = -np.ones((H, W), np.int64)
    index[mask] = np.arange(int(mask.sum()))
    rows, cols, vals, rhs, wts = [], [], [], [], []
    eq = 0
    for slope, (di, dj) in ((gx, (0, 1)), (gy_rows, (1, 0))):
        a = mask[:H - di, :W - dj] & mask[di:, dj:]
        ia, ib = index[:H - di, :W - dj][a], index[di:, dj:][a]
        s = 0.5 * (slope[:H - di, :W - dj][a] + slope[di:, dj:][a])
        w = (nz[:H - di, :W - dj][a] * nz[di:, dj:][a]) ** 2
        k = np.arange(eq, eq + len(ia))
        rows += [k, k]
        cols += [ib, ia]
        vals += [np.ones(len(k)), -np.ones(len(k))]
        rhs.append(s)
        wts.append(w)
        eq += len(k)
    n = int(mask.sum())
    w = np.concatenate(wts)
    D = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(eq, n))
    # normal equations, solved directly (iterative solvers crawl when a few pixels are grazing);
    # a faint pull of every height toward zero fixes the gauge and isolated pixels
    M = (D.T @ sp.diags(w) @ D + sp.identity(n) * (1e-9 * max(float(w.mean()), 1e-30) if eq else 1.0)).tocsc()
    h = spsolve(M, D.T @ (w * np.concatenate(rhs))) if eq else np.zeros(n)
    out = np.zeros((H, W))
    out[mask] = h - h.mean()
    return out


def height_normals(height):
    """Unit normals of a height map (pixel units, image axes) by central differences; the
    border rows and columns use one-sided ones."""
    dx = np.gradient(height, axis=1)
    dy = -np.gradient(height, axis=0)              # rows go down, y goes up
    n = np.stack([-dx, -dy, np.ones_like(height)], -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def interior(mask):
    """Mask pixels whose four neighbours are in the mask too: where height_normals' central
    differences see the surface only."""
    inner = mask.copy()
    inner[1:-1, 1:-1] &= mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    inner[[0, -1], :] = False
    inner[:, [0, -1]] = False
    return inner
