"""Largest AD-versus-finite-difference discrepancy per parameter kind (the numbers the
pytest gradient checks bound), for the shader in float64 and Mitsuba in float32.

    .venv/bin/python experiments/gradient_report.py
"""

from dataclasses import replace

import numpy as np


def main():
    import bumpfit as bf
    bf.init()
    import drjit as dr
    import mitsuba as mi
    from bumpfit._render.mitsuba_plugin import scene_dict
    T = bf.array_namespace(double=True)
    rng = np.random.default_rng(0)

    def scene_for(T, ks=0.4):
        D = bf.orange_peel(8, 16, seed=2, pit_radius=0.3)
        return bf.Scene(surface=bf.Sphere(), height=bf.HeightField(D, scale=0.05, T=T),
                        material=bf.Material(albedo=(0.7, 0.5, 0.3), ks=ks, shininess=20),
                        lights=[bf.rotating_light(30, elevation_deg=25), bf.rotating_light(-60, elevation_deg=10)],
                        camera=bf.Camera(width=12, height=12))

    n = 144
    W = [T.Array3(*(T.Float(w[:, c]) for c in range(3))) for w in rng.uniform(0.5, 1.5, (2, n, 3))]

    def functional(scene, **kw):
        return sum(dr.sum(dr.sum(img * w)) for img, w in zip(bf.render(scene, T=T, **kw), W))

    worst = {}

    def note(kind, ad, fd):
        rel = abs(ad - fd) / max(abs(fd), 1e-12)
        worst[kind] = max(worst.get(kind, 0.0), rel)

    base = scene_for(T)
    x0 = base.height.numpy().ravel()
    eps = np.finfo(np.float64).eps ** (1 / 3)
    for model in ("exact", "tangent", "lecture"):
        for scheme in ("backward", "central", "bilinear", "bicubic"):
            f = lambda x: float(functional(replace(base, height=bf.HeightField.from_values(T.Float(x), (8, 16), 0.05, True, T=T)),
                                           normal_model=model, scheme=scheme)[0])
            v = T.Float(x0)
            dr.enable_grad(v)
            y = functional(replace(base, height=bf.HeightField.from_values(v, (8, 16), 0.05, True, T=T)),
                           normal_model=model, scheme=scheme)
            dr.backward(y)
            g = np.array(dr.grad(v))
            for t in list(rng.normal(size=(3, x0.size))) + [np.eye(x0.size)[int(np.argmax(np.abs(g)))]]:
                t = t / np.linalg.norm(t)
                note("height texels (shader, float64)", g @ t, (f(x0 + eps * t) - f(x0 - eps * t)) / (2 * eps))
    for kind, vals, build in (
            ("albedo (shader, float64)", [0.7, 0.5, 0.3],
             lambda v: replace(base, material=replace(base.material, albedo=T.Array3(*v)))),
            ("specular ks (shader, float64)", [0.4], lambda v: replace(base, material=replace(base.material, ks=v[0]))),
            ("light position (shader, float64)", list(bf.rotating_light(30, elevation_deg=25).position),
             lambda v: replace(base, lights=[bf.PointLight(position=T.Array3(*v), intensity=(20.0,) * 3), base.lights[1]]))):
        v = [T.Float(float(c)) for c in vals]
        for c in v:
            dr.enable_grad(c)
        dr.backward(functional(build(v), normal_model="exact"))
        g = [float(dr.grad(c)[0]) for c in v]
        for i in range(len(vals)):
            h = eps * max(1.0, abs(vals[i]))
            plus = [T.Float(float(c) + (h if k == i else 0)) for k, c in enumerate(vals)]
            minus = [T.Float(float(c) - (h if k == i else 0)) for k, c in enumerate(vals)]
            fd = (float(functional(build(plus), normal_model="exact")[0]) - float(functional(build(minus), normal_model="exact")[0])) / (2 * h)
            note(kind, g[i], fd)
    # Mitsuba, float32, same seed on both sides (seed_grad)
    T32 = bf.array_namespace()
    ms_scene = replace(scene_for(T32, ks=0.0), camera=bf.Camera(width=24, height=24))
    ms_scene = replace(ms_scene, lights=ms_scene.lights[:1])
    w = rng.uniform(0.5, 1.5, (24, 24, 3)).astype(np.float32)
    for model in ("tangent", "exact"):
        ms = mi.load_dict(scene_dict(ms_scene, model, "bilinear", "direct"))
        params = mi.traverse(ms)
        key = "surface.bsdf.height"
        x0 = np.array(params[key])

        def f(x, grad=False):
            val = mi.Float(np.asarray(x, np.float32))
            if grad:
                dr.enable_grad(val)
            params[key] = val
            params.update()
            img = mi.render(ms, params, spp=16, seed=4 if grad else 3, seed_grad=3 if grad else 0)
            if grad:
                dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
                return np.array(dr.grad(val), dtype=np.float64)
            return float(np.sum(np.array(img, np.float64) * w))
        g = f(x0, True)
        for t in rng.normal(size=(3, x0.size)):
            t /= np.linalg.norm(t)
            note("height texels (Mitsuba, float32, eps 1e-2)", g @ t, (f(x0 + 1e-2 * t) - f(x0 - 1e-2 * t)) / 2e-2)
    for k, v in worst.items():
        print(f"{k:45s} largest relative |AD - FD| = {v:.2e}")


if __name__ == "__main__":
    main()
