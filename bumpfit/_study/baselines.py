"""Peers that bumpfit is measured against, written here:

* ``mitsuba_recipe``: Mitsuba's own route: the built-in ``bumpmap`` BSDF on a bitmap height
  texture, the ``direct`` integrator at a few spp, Adam on the texels.
* ``photometric_stereo``: classic per-pixel least-squares normals (Woodham) from images under
  known directional lights, then a height by Frankot-Chellappa integration.
"""

from __future__ import annotations

import time
from dataclasses import replace

import drjit as dr
import numpy as np

from .._capture.woodham import frankot_chellappa
from .._scene.height import HeightField


RECIPE_KEY = "surface.bsdf.nested_texture.data"


def mitsuba_recipe(scene, lights, targets, height_shape, height_scale, iterations=200, spp=4, lr=0.05,
                   on_iteration=None, T=None):
    """Fit with Mitsuba's recipe. Returns (height in world units, log rows of (seconds, loss)).

    on_iteration(it, seconds, height_world) may compute metrics (its time is excluded)."""
    import mitsuba as mi
    from drjit.opt import Adam
    from .._render.mitsuba_plugin import scene_dict
    flat = HeightField(np.zeros(height_shape), scale=height_scale, wrap_u=scene.surface.wrap_u, T=T)
    scenes = [mi.load_dict(scene_dict(replace(scene, height=flat, lights=[l]), "mitsuba", "bilinear", "direct"))
              for l in lights]
    params = [mi.traverse(s) for s in scenes]
    tgts = [mi.TensorXf(np.ascontiguousarray(t, dtype=np.float32)) for t in targets]
    opt = Adam(lr=lr)
    opt["h"] = params[0][RECIPE_KEY]
    log, spent = [], 0.0
    for it in range(iterations):
        t0 = time.perf_counter()
        loss = 0.0
        for k, (ms, p) in enumerate(zip(scenes, params)):
            p[RECIPE_KEY] = opt["h"]
            p.update()
            img = mi.render(ms, p, spp=spp, seed=it * len(scenes) + k)
            loss += dr.mean(dr.square(img - tgts[k]))
        dr.backward(loss)
        opt.step()
        dr.eval(opt["h"])
        value = float(np.array(loss).ravel()[0]) / len(scenes)
        spent += time.perf_counter() - t0
        row = {"iteration": it + 1, "seconds": spent, "loss": value}
        if on_iteration is not None:
            row.update(on_iteration(it, spent, np.array(opt["h"])[..., 0] * height_scale) or {})
        log.append(row)
    return np.array(opt["h"])[..., 0] * height_scale, log


def photometric_stereo_sphere(scene, lights, targets, height_shape, T):
    """Classic photometric stereo on the sphere's pixels, as a peer of the fit.

    Per pixel, Woodham least squares with the per-pixel light vectors (point lights: direction
    and 1/r^2 from the known base geometry) gives albedo x normal; each texel averages the
    normals of the pixels that land on it; the tangent-plane relation n' ~ n - grad_s d gives
    d_u = grad_s d . p_u and d_v = grad_s d . p_v, integrated over (u, v) by Frankot-Chellappa.
    Returns (height in world units, per-texel normals, observed-by-PS mask)."""
    from .._render.shader import light_at, trace
    hits = trace(scene, T, 1)
    hit = np.array(hits.hit, dtype=bool)
    sp = hits.sp
    grey = np.stack([np.asarray(t, float).mean(-1).ravel() for t in targets], -1)       # P, K
    Ls = []
    for light in lights:
        l, E = light_at(light, sp.p, T)
        l = np.stack([np.array(c, dtype=np.float64) for c in l], -1)
        e = np.array(E[0], dtype=np.float64) if dr.width(E[0]) > 1 else np.full(len(l), float(np.array(E[0])[0]))
        Ls.append(l * e[:, None] / np.pi)
    L = np.stack(Ls, 1)                                                                   # P, K, 3
    lit = grey > 1e-6                      # attached shadows carry no equation: drop them
    G = np.zeros((len(grey), 3))
    ok = hit & (lit.sum(1) >= 3)
    for p in np.nonzero(ok)[0]:
        A, b = L[p][lit[p]], grey[p][lit[p]]
        G[p] = np.linalg.lstsq(A, b, rcond=None)[0]
    n_ps = G / np.maximum(np.linalg.norm(G, axis=1, keepdims=True), 1e-12)
    H, W = height_shape
    uv = np.stack([np.array(c) for c in sp.uv], -1)
    j = np.clip((uv[:, 0] * W).astype(int), 0, W - 1)
    i = np.clip((uv[:, 1] * H).astype(int), 0, H - 1)
    idx = (i * W + j)[ok]
    acc = np.zeros((H * W, 3))
    np.add.at(acc, idx, n_ps[ok])
    count = np.bincount(idx, minlength=H * W)
    seen = count > 0
    n_tex = acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-12)
    # the base frame at texel centres
    v, u = np.meshgrid((np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W, indexing="ij")
    tsp = scene.surface.point(T.Array2(T.Float(u.ravel()), T.Float(v.ravel())), T)
    n0 = np.stack([np.array(c, dtype=np.float64) for c in tsp.n], -1)
    pu = np.stack([np.array(c, dtype=np.float64) for c in tsp.p_u], -1)
    pv = np.stack([np.array(c, dtype=np.float64) for c in tsp.p_v], -1)
    cosang = np.sum(n_tex * n0, 1)
    good = seen & (cosang > 0.2)
    grad_s = np.where(good[:, None], n0 - n_tex / np.where(good, cosang, 1.0)[:, None], 0.0)
    d_u = np.sum(grad_s * pu, 1).reshape(H, W)
    d_v = np.sum(grad_s * pv, 1).reshape(H, W)
    z = frankot_chellappa(d_u / W, d_v / H)          # per texel step
    normals = np.where(good[:, None], n_tex, n0).reshape(H, W, 3)
    return z, normals, good.reshape(H, W)
