"""Where does bump mapping itself stop being a good model? The bump-mapped sphere (bumpfit's
BSDF, exact normals) against a true displaced mesh (the geometry moved by d n), both path traced
by Mitsuba with the same seed, split into the silhouette band, cast shadows and the interior;
separately from the normal-formula error (validate-normals).

    .venv/bin/python experiments/displaced_mesh.py --out out/displaced
"""

import argparse
import json
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np


def displaced_obj(path, height_fn, res_v=384, res_u=768):
    """The unit sphere (poles on +-y, Mitsuba's uv) displaced by d(u, v) along n, as OBJ."""
    import bumpfit as bf
    T = bf.array_namespace()
    v, u = np.meshgrid(np.linspace(0, 1, res_v + 1), np.linspace(0, 1, res_u + 1), indexing="ij")
    uv = T.Array2(T.Float(u.ravel()), T.Float(np.clip(v.ravel(), 1e-6, 1 - 1e-6)))
    sp = bf.Sphere().point(uv, T)
    d = np.array(height_fn(uv), dtype=np.float64)
    p = np.stack([np.array(c) for c in sp.p], -1) + d[:, None] * np.stack([np.array(c) for c in sp.n], -1)
    idx = np.arange((res_v + 1) * (res_u + 1)).reshape(res_v + 1, res_u + 1)
    a, b, c, e = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, e], -1).reshape(-1, 3)]) + 1
    with open(path, "w") as f:
        f.write("".join(f"v {x:.7f} {y:.7f} {z:.7f}\n" for x, y, z in p))
        f.write("".join(f"f {i} {j} {k}\n" for i, j, k in faces))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/displaced")
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--res", type=int, default=192)
    args = ap.parse_args()
    import bumpfit as bf
    bf.init()
    import mitsuba as mi
    from scipy import ndimage
    from bumpfit._render.mitsuba_plugin import scene_dict
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    T = bf.array_namespace()
    D = bf.orange_peel(128, 256, seed=0)
    light = bf.rotating_light(50, elevation_deg=20)
    results, panels = [], []
    for amp in (0.003, 0.01, 0.03, 0.1):
        scene = bf.Scene(surface=bf.Sphere(), height=bf.HeightField(D, scale=amp, T=T),
                         material=bf.Material(albedo=(0.8, 0.8, 0.8)), lights=[light],
                         camera=bf.Camera(width=args.res, height=args.res))
        bump = np.array(mi.render(mi.load_dict(scene_dict(scene, "exact", "bicubic", "path")), spp=args.spp, seed=1))[..., :3]
        with tempfile.TemporaryDirectory() as tmp:
            obj = Path(tmp) / "displaced.obj"
            displaced_obj(obj, lambda uv: scene.height.eval(uv, "bicubic")[0])
            d = scene_dict(replace(scene, height=None), "tangent", "bilinear", "path")
            d["surface"] = {"type": "obj", "filename": str(obj), "face_normals": False,
                            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.8, 0.8, 0.8]}}}
            mesh = np.array(mi.render(mi.load_dict(d), spp=args.spp, seed=1))[..., :3]
        g_b, g_m = bump.mean(-1), mesh.mean(-1)
        from bumpfit._render.shader import trace
        hit = np.array(trace(replace(scene, height=None), T).hit, dtype=bool).reshape(args.res, args.res)
        band = ndimage.binary_dilation(hit, iterations=3) & ~ndimage.binary_erosion(hit, iterations=3)
        interior = hit & ~band
        shadow = interior & (g_m < 0.5 * g_b) & (g_b > 0.02 * g_b.max())
        other = interior & ~shadow
        diff = np.abs(mesh - bump).mean(-1)
        mean = float(g_b[hit].mean())
        row = {"amplitude": amp, "mean_pixel": mean,
               "silhouette_band_mae_rel": float(diff[band].mean() / mean),
               "cast_shadow_pixels_fraction": float(shadow.sum() / interior.sum()),
               "cast_shadow_mae_rel": float(diff[shadow].mean() / mean) if shadow.any() else 0.0,
               "interior_unshadowed_mae_rel": float(diff[other].mean() / mean),
               "share_of_total_error": {"silhouette": float(diff[band].sum() / diff.sum()),
                                        "cast_shadows": float(diff[shadow].sum() / diff.sum()),
                                        "interior": float(diff[other].sum() / diff.sum())}}
        results.append(row)
        panels.append((amp, bump, mesh, diff))
        print(json.dumps(row))
    (out / "displaced.json").write_text(json.dumps(results, indent=2))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from bumpfit._base.files import tonemap
    fig, axes = plt.subplots(3, len(panels), figsize=(4 * len(panels), 11), constrained_layout=True)
    for c, (amp, b, m, d) in enumerate(panels):
        axes[0, c].imshow(tonemap(b, 1.5))
        axes[0, c].set_title(f"bump map (exact normals), d = {amp:g} r", fontsize=9)
        axes[1, c].imshow(tonemap(m, 1.5))
        axes[1, c].set_title("displaced mesh", fontsize=9)
        h = axes[2, c].imshow(d, cmap="magma")
        axes[2, c].set_title("|mesh - bump| (radiance)", fontsize=9)
        fig.colorbar(h, ax=axes[2, c], fraction=0.046)
        for r in range(3):
            axes[r, c].axis("off")
    fig.suptitle("Where bump mapping stops being a good model: silhouettes and self-shadowing", fontsize=12)
    fig.savefig(out / "displaced.png", dpi=80)
    print(f"wrote {out}/displaced.json and displaced.png")


if __name__ == "__main__":
    main()
