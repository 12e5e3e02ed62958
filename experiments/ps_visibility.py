"""Exploratory (issue 8, not in the CLI): soft cast-shadow visibility from the integrated height.

Normals (L1 photometric stereo) -> Frankot-Chellappa height -> for each pixel and light, the
light's elevation above the height field's horizon along the light's image-plane direction ->
a monotone visibility curve V(margin) estimated from the data itself -> refit with I = V rho n.l.
Measured: lambert 3.56 -> 3.39 deg, specular 4.67 -> 3.99, noshadow unchanged (0.13), 9 s each.

    .venv/bin/python experiments/ps_visibility.py lambertPNG specularPNG
"""

import sys
import time

import numpy as np

from bumpfit._baselines import frankot_chellappa
from bumpfit._ps import _weighted_ls, angular_errors_deg, load_diligent

def horizon_margins(h, m, L, steps=160):
    H, W = h.shape; ys, xs = np.nonzero(m); K = len(L)
    hh = np.where(m, h, -1e9); h0 = hh[ys, xs]; out = np.zeros((len(ys), K))
    for k, l in enumerate(L):
        planar = np.hypot(l[0], l[1])
        if planar < 1e-6: out[:, k] = 90; continue
        dx, dy, rise = l[0] / planar, -l[1] / planar, l[2] / planar
        best = np.full(len(ys), -np.inf)
        for t in range(1, steps):
            xx = np.clip(np.round(xs + t * dx).astype(int), 0, W - 1); yy = np.clip(np.round(ys + t * dy).astype(int), 0, H - 1)
            best = np.maximum(best, (hh[yy, xx] - h0) / t)
        out[:, k] = np.degrees(np.arctan(rise) - np.arctan(best))
    return out
def l1_fit(I, A_rows_scale, L, lit, n, rho, rounds=20, eps=1e-3):
    # model I_k = V_k * b . l_k ; V known: scale rows
    Ls = A_rows_scale[..., None] * L[None]        # P, K, 3
    scale = np.median(I[lit > 0])
    for _ in range(rounds):
        res = I - np.einsum('pkj,pj->pk', Ls, n * rho[:, None])
        w = lit / np.maximum(np.abs(res), eps * scale)
        A = np.einsum('pk,pki,pkj->pij', w, Ls, Ls); b = np.einsum('pk,pk,pki->pi', w, I, Ls)
        ok = (w > 0).sum(1) >= 3; A[~ok] = np.eye(3)
        G = np.linalg.solve(A, b[..., None])[..., 0]; G[~ok] = (0, 0, 1e-3)
        rho = np.linalg.norm(G, axis=1); n = G / np.maximum(rho, 1e-12)[:, None]
    return n, rho

def main():
    import bumpfit as bf
    bf.init()
    for s in sys.argv[1:]:
        d = load_diligent(s if '/' in s else f'../shared/data/bunny-ps/{s}', progress=False)
        K, H, W, _ = d.radiance.shape; m = d.mask; mf = m.ravel()
        I = d.radiance.reshape(K, H*W, 3)[:, mf].mean(-1).T; gt = d.normal_gt.reshape(H*W, 3)[mf]
        L = d.lights
        t0 = time.time()
        lit = (I > 1e-3 * I.max(1, keepdims=True)).astype(float)
        V = np.ones_like(I)
        n, rho, _ = _weighted_ls(I, L, lit)
        n, rho = l1_fit(I, V, L, lit, n, rho)
        errs = [round(angular_errors_deg(n, gt).mean(), 3)]
        for it in range(4):
            nn = np.zeros((H*W, 3)); nn[:, 2] = 1; nn[mf] = n
            nz = np.maximum(nn[:, 2], 1e-3)
            gx = np.where(mf, -nn[:, 0] / nz, 0).reshape(H, W); gy = np.where(mf, nn[:, 1] / nz, 0).reshape(H, W)
            h = frankot_chellappa(gx, gy)
            marg = horizon_margins(h, m, L)
            # self-consistent soft visibility: binned median of I / (rho n.l) against the margin
            shade = np.clip(n @ L.T, 0, None) * rho[:, None]
            okk = (lit > 0) & (shade > 0.05 * shade.max(1, keepdims=True))
            ratio = np.where(okk, I / np.maximum(shade, 1e-9), np.nan)
            edges = np.array([-90, -10, -5, -2, 0, 2, 5, 10, 15, 20, 30, 90])
            centers, meds = [], []
            for lo, hi in zip(edges[:-1], edges[1:]):
                sel = okk & (marg >= lo) & (marg < hi)
                if sel.sum() > 50:
                    centers.append(np.median(marg[sel])); meds.append(np.nanmedian(ratio[sel]))
            meds = np.minimum(np.maximum.accumulate(np.clip(meds, 0, None)), 1.0)   # monotone, <= 1
            meds = meds / meds[-1]
            V = np.interp(marg, centers, meds)
            n, rho = l1_fit(I, np.maximum(V, 0.02), L, lit * (V > 0.05), n, rho)
            errs.append(round(angular_errors_deg(n, gt).mean(), 3))
        print(s, errs, 'median', round(float(np.median(angular_errors_deg(n, gt))), 3), round(time.time() - t0, 1), 's', np.round(meds, 2))


if __name__ == "__main__":
    main()
