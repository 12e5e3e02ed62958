"""``bumpfit validate-normals``: how small must d be? Every normal model, derivative scheme and
normalisation measured against the exact cross product, and the measurements against the law
derived in :mod:`bumpfit._scene.normal_law`."""

from __future__ import annotations

import math
import time
from pathlib import Path

import drjit as dr
import numpy as np

from .._scene.normals import angular_errors_deg
from .._scene.normal_law import choose_normal_model, lecture_error_rad, tangent_error_rad

BANDS = {"equator": (0.4, 0.6), "mid-latitude": (0.15, 0.35), "near-pole": (0.01, 0.06)}


def _np3(v):
    return np.stack([np.array(c, dtype=np.float64) for c in v], -1)


def _stats(err):
    return {"mean_deg": float(np.mean(err)), "p99_deg": float(np.percentile(err, 99)), "max_deg": float(np.max(err))}


def _opaque(T, *values):
    """The sweep's numbers as opaque Dr.Jit scalars: as literals they are folded into the
    kernels, and every amplitude and frequency compiled its own (966 kernels, 42 s of builds
    for `--quick` on an AVX2 machine)."""
    return [dr.opaque(T.Float, float(v)) for v in values]


def _uv(T, band, n=4096, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = BANDS.get(band, (0.0, 1.0)) if band else (0.0, 1.0)
    u, v = rng.uniform(0, 1, n), rng.uniform(lo, hi, n)
    return T.Array2(T.Float(u), T.Float(v)), u, v


def sweep_models(T, T64, amplitudes, frequencies, precisions=("float64", "float32")):
    """tangent and lecture against exact, analytic bump d = a sin(2 pi k u) cos(pi k v / 2),
    per surface, latitude band, amplitude, frequency and precision. Also the law's prediction."""
    from .._scene.geometry import Quad, Sphere
    from .._scene.height import SineBump
    from .._scene.normals import perturbed_normal
    rows = []
    for precision in precisions:
        A = T64 if precision == "float64" else T
        for surface_name, surface in (("sphere", Sphere()), ("polygon", Quad())):
            bands = BANDS if surface_name == "sphere" else {"all": None}
            for band in bands:
                uv, u, v = _uv(A, band if surface_name == "sphere" else None)
                sp = surface.point(uv, A)
                for a in amplitudes:
                    for k in frequencies:
                        bump = SineBump(*_opaque(A, a, k, k / 2))
                        d, d_u, d_v = bump.eval(uv)
                        normals = {m: _np3(perturbed_normal(m, sp, d, d_u, d_v, surface.orientation)[0])
                                   for m in ("exact", "tangent", "lecture")}
                        pu, pv = np.linalg.norm(_np3(sp.p_u), axis=-1), np.linalg.norm(_np3(sp.p_v), axis=-1)
                        su, sv = np.array(d_u) / pu, np.array(d_v) / pv
                        slope = np.hypot(su, sv)
                        d_np = np.array(d, dtype=np.float64)
                        r = surface.radius if surface_name == "sphere" else math.inf
                        law_t = np.degrees(tangent_error_rad(d_np / r, slope)) if surface_name == "sphere" else 0 * slope
                        law_l = np.degrees(lecture_error_rad(su, sv, d_np / r if surface_name == "sphere" else 0.0))
                        flip = np.degrees(lecture_error_rad(su, sv))      # the sign flip alone
                        for model, law in (("tangent", law_t), ("lecture", law_l)):
                            err = angular_errors_deg(normals[model], normals["exact"])
                            rows.append({"surface": surface_name, "band": band, "precision": precision,
                                         "amplitude": a, "frequency": k, "model": model,
                                         "max_slope": float(slope.max()), **_stats(err),
                                         "law_mean_deg": float(np.mean(law)), "law_max_deg": float(np.max(law)),
                                         "sign_flip_mean_deg": float(np.mean(flip)) if model == "lecture" else None})
                        choice, _ = choose_normal_model(a, float(slope.max()), None if surface_name == "polygon" else 1.0)
                        auto_err = angular_errors_deg(normals[choice], normals["exact"])
                        rows.append({"surface": surface_name, "band": band, "precision": precision, "amplitude": a,
                                     "frequency": k, "model": f"auto->{choice}", "max_slope": float(slope.max()),
                                     **_stats(auto_err), "law_mean_deg": None, "law_max_deg": None})
    return rows


def sweep_mitsuba_bumpmap(T, amplitudes, k=8, grid=(64, 128), n=4000):
    """Mitsuba's built-in bumpmap against exact (and tangent), same sampled height, bilinear.

    Mitsuba exposes no shading normal directly; for a diffuse nested BSDF of reflectance 1,
    eval(wo) = max(n' . wo, 0) / pi in the local frame, so three directions 30 degrees apart
    recover n' (valid while the tilt stays under 60 degrees). The recovery is float32, and
    costs ~1e-4 rad of precision (differences divided by sin 30)."""
    import mitsuba as mi
    from .._scene.geometry import Sphere
    from .._scene.height import HeightField
    from .._render.mitsuba_plugin import _bitmap
    from .._scene.normals import perturbed_normal
    H, W = grid
    u = (np.arange(W) + 0.5) / W
    v = (np.arange(H) + 0.5) / H
    data = np.sin(2 * np.pi * k * u)[None, :] * np.cos(np.pi * (k / 2) * v)[:, None]
    sphere = Sphere()
    rng = np.random.default_rng(4)
    uu, vv = rng.uniform(0, 1, n), rng.uniform(0.15, 0.85, n)
    uv = T.Array2(T.Float(uu), T.Float(vv))
    sp = sphere.point(uv, T)
    t = math.radians(30)
    rows = []
    for a in amplitudes:
        ms = mi.load_dict({"type": "scene", "s": dict(sphere.mitsuba_dict(), bsdf={
            "type": "bumpmap", "scale": a,
            "texture": {"type": "bitmap", "bitmap": _bitmap(data), "raw": True, "filter_type": "bilinear"},
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 1.0}}})})
        si = ms.ray_intersect(mi.Ray3f(sp.p + 0.5 * sp.n, -sp.n))
        bsdf, ctx = si.bsdf(), mi.BSDFContext()
        e = [np.array(bsdf.eval(ctx, si, mi.Vector3f(*w)))[0] * math.pi
             for w in ((0, 0, 1), (math.sin(t), 0, math.cos(t)), (0, math.sin(t), math.cos(t)))]
        local = mi.Vector3f(mi.Float((e[1] - e[0] * math.cos(t)) / math.sin(t)),
                            mi.Float((e[2] - e[0] * math.cos(t)) / math.sin(t)), mi.Float(e[0]))
        got = _np3(si.to_world(local))
        hf = HeightField(data, scale=a, T=T)
        want = {ref: _np3(perturbed_normal(ref, sp, *hf.eval(uv, "bilinear"), sphere.orientation)[0])
                for ref in ("exact", "tangent")}
        for name, x, y in (("mitsuba-bumpmap-vs-exact", got, want["exact"]),
                           ("mitsuba-bumpmap-vs-tangent", got, want["tangent"]),
                           ("tangent-vs-exact-same-texture", want["tangent"], want["exact"])):
            rows.append({"surface": "sphere", "band": "latitude 27-153 deg", "precision": "float32", "amplitude": a,
                         "frequency": k, "model": name, **_stats(angular_errors_deg(x, y))})
    return rows


def sweep_schemes(T64, amplitude, grid=(64, 128), frequencies=(1, 2, 4, 8, 16, 32, 48, 64)):
    """Each derivative scheme's normal against the analytic derivative's (exact model, float64),
    for a sampled sine of k waves around the sphere on a grid of W columns (Nyquist: W / 2)."""
    from .._scene.geometry import Sphere
    from .._scene.height import HeightField, SineBump
    from .._scene.normals import perturbed_normal
    H, W = grid
    sphere = Sphere()
    uv, u, v = _uv(T64, "equator", n=8192, seed=1)
    sp = sphere.point(uv, T64)
    rows = []
    for k in frequencies:
        bump = SineBump(*_opaque(T64, amplitude, k, 0.0))
        ref = _np3(perturbed_normal("exact", sp, *bump.eval(uv), sphere.orientation)[0])
        cu = (np.arange(W) + 0.5) / W
        samples = np.tile(np.sin(2 * np.pi * k * cu), (H, 1))
        hf = HeightField(samples, scale=amplitude, wrap_u=True, T=T64)
        for scheme in ("backward", "central", "bilinear", "bicubic"):
            n = _np3(perturbed_normal("exact", sp, *hf.eval(uv, scheme), sphere.orientation)[0])
            rows.append({"scheme": scheme, "frequency": k, "nyquist_fraction": k / (W / 2), "amplitude": amplitude,
                         **_stats(angular_errors_deg(n, ref))})
    return rows


def sweep_cubemap(T, resolutions=(8, 16, 32, 64, 128, 256, 512, 1024), n=200_000):
    from .._scene.cubemap import NormalizationCubeMap
    v = np.random.default_rng(2).normal(size=(n, 3))
    w = T.Array3(*(T.Float(v[:, c]) for c in range(3)))
    rows = []
    for res in resolutions:
        for bilinear in (False, True):
            got = _np3(NormalizationCubeMap(res, bilinear=bilinear, T=T).lookup(w))
            rows.append({"resolution": res, "filter": "bilinear" if bilinear else "nearest", **_stats(angular_errors_deg(got, v)),
                         "max_length_error": float(np.abs(np.linalg.norm(got, axis=-1) - 1).max()),
                         "predicted_max_deg": math.degrees(math.sqrt(2) / res) if not bilinear else None})
    return rows


def _time(fn, repeats=7):
    """(compile/first-call seconds, median steady-state seconds); both after dr.sync_thread()."""
    t0 = time.perf_counter()
    dr.eval(fn())
    dr.sync_thread()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        dr.eval(fn())
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times))


def time_models(T, n=2_000_000):
    """Cost per normal of each model and of normalize versus the cube-map lookup, one run."""
    from .._scene.cubemap import NormalizationCubeMap
    from .._scene.geometry import Sphere
    from .._scene.height import SineBump
    from .._scene.normals import perturbed_normal, unnormalized_normal
    rng = np.random.default_rng(3)
    # fresh inputs each call so that nothing is cached between repeats
    uv = T.Array2(T.Float(rng.uniform(0, 1, n)), T.Float(rng.uniform(0.05, 0.95, n)))
    dr.make_opaque(uv)
    sphere, bump = Sphere(), SineBump(0.01, k_u=8, k_v=4)
    sp = sphere.point(uv, T)
    d, d_u, d_v = bump.eval(uv)
    dr.eval(sp.p, sp.p_u, sp.p_v, sp.n, sp.n_u, sp.n_v, d, d_u, d_v)
    rows = []
    for model in ("exact", "tangent", "lecture"):
        first, med = _time(lambda: perturbed_normal(model, sp, d, d_u, d_v, sphere.orientation)[0])
        rows.append({"what": f"normal model {model} (normalize)", "n": n, "first_call_s": first, "median_s": med,
                     "ns_per_normal": med / n * 1e9})
    from .._scene.height import HeightField
    hf = HeightField(np.random.default_rng(4).normal(size=(64, 128)), scale=0.01, T=T)
    for scheme in ("backward", "central", "bilinear", "bicubic"):
        first, med = _time(lambda: hf.eval(uv, scheme))
        rows.append({"what": f"height derivatives, {scheme}", "n": n, "first_call_s": first, "median_s": med,
                     "ns_per_normal": med / n * 1e9})
    raw = unnormalized_normal("tangent", sp, d, d_u, d_v, sphere.orientation)
    dr.eval(raw)
    first, med = _time(lambda: raw * dr.rsqrt(dr.squared_norm(raw)))
    rows.append({"what": "normalize (rsqrt) alone", "n": n, "first_call_s": first, "median_s": med, "ns_per_normal": med / n * 1e9})
    for res in (16, 128, 1024):
        cube = NormalizationCubeMap(res, T=T)
        first, med = _time(lambda: cube.lookup(raw))
        rows.append({"what": f"cube-map lookup {res}^2 x 6 (nearest)", "n": n, "first_call_s": first, "median_s": med,
                     "ns_per_normal": med / n * 1e9})
    return rows


def fit_exponent(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (y > 0) & np.isfinite(y)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def first_exceeding(x, y, level):
    """Where y first crosses ``level``, interpolated log-log between the bracketing samples."""
    for i, (xi, yi) in enumerate(zip(x, y)):
        if yi > level:
            if i == 0 or y[i - 1] <= 0:
                return float(xi)
            t = (math.log(level) - math.log(y[i - 1])) / (math.log(yi) - math.log(y[i - 1]))
            return float(math.exp(math.log(x[i - 1]) + t * (math.log(xi) - math.log(x[i - 1]))))
    return None


def validate_normals(out, quick=False, progress=True):
    """Run every sweep; write normal_error.csv, schemes.csv, cubemap.csv, timing.csv,
    normal_error.png and summary.json into ``out``. Returns the summary."""
    from .._base.backend import array_namespace
    from .._base.files import write_csv, write_json
    T, T64 = array_namespace(False), array_namespace(True)
    amplitudes = np.logspace(-4, 0, 9 if quick else 17).tolist()
    frequencies = [1, 4, 16] if quick else [1, 2, 4, 8, 16, 32, 64]
    t0 = time.perf_counter()
    model_rows = sweep_models(T, T64, amplitudes, frequencies)
    model_rows += sweep_mitsuba_bumpmap(T, [a for a in amplitudes if a <= 0.3][:: 2 if quick else 1])
    scheme_rows = sweep_schemes(T64, 0.01, frequencies=(1, 8, 32, 64) if quick else (1, 2, 4, 8, 16, 32, 48, 64))
    cube_rows = sweep_cubemap(T, resolutions=(8, 64, 512) if quick else (8, 16, 32, 64, 128, 256, 512, 1024),
                              n=20_000 if quick else 200_000)
    timing_rows = time_models(T, n=200_000 if quick else 2_000_000)
    write_csv(Path(out) / "normal_error.csv", model_rows)
    write_csv(Path(out) / "schemes.csv", scheme_rows)
    write_csv(Path(out) / "cubemap.csv", cube_rows)
    write_csv(Path(out) / "timing.csv", timing_rows)
    summary = summarise(model_rows, scheme_rows, cube_rows, timing_rows, amplitudes)
    summary["seconds"] = time.perf_counter() - t0
    write_json(Path(out) / "summary.json", summary)
    plot(Path(out) / "normal_error.png", model_rows, scheme_rows, cube_rows)
    return summary


def _select(rows, **kw):
    return [r for r in rows if all(r.get(k) == v for k, v in kw.items())]


def summarise(model_rows, scheme_rows, cube_rows, timing_rows, amplitudes):
    s = {"models": {}, "law_check": {}, "auto": {}, "cubemap": {}, "timing": timing_rows}
    # the default sphere: mid-latitude band, k = 4, float64 (free of float32 noise)
    for model in ("tangent", "lecture"):
        rows = sorted(_select(model_rows, surface="sphere", band="mid-latitude", precision="float64", frequency=4,
                              model=model), key=lambda r: r["amplitude"])
        a = [r["amplitude"] for r in rows]
        mean = [r["mean_deg"] for r in rows]
        small = [i for i, x in enumerate(a) if x <= 1e-2]
        s["models"][model] = {
            "fitted_amplitude_exponent": fit_exponent([a[i] for i in small], [mean[i] for i in small]),
            "amplitude_mean_error_exceeds_0.1deg": first_exceeding(a, mean, 0.1),
            "amplitude_mean_error_exceeds_1deg": first_exceeding(a, mean, 1.0),
            "law_amplitude_exceeds_0.1deg": first_exceeding(a, [r["law_mean_deg"] for r in rows], 0.1),
            "law_amplitude_exceeds_1deg": first_exceeding(a, [r["law_mean_deg"] for r in rows], 1.0),
            "by_amplitude": [{"amplitude": r["amplitude"], "mean_deg": r["mean_deg"], "law_mean_deg": r["law_mean_deg"]}
                             for r in rows]}
    # law check over everything where the error is above float32 noise (1e-4 deg)
    worst = 0.0
    checked = 0
    for r in _select(model_rows, surface="sphere", precision="float32", model="tangent"):
        if r["mean_deg"] > 1e-4:
            checked += 1
            worst = max(worst, abs(r["mean_deg"] / r["law_mean_deg"] - 1))
    s["law_check"]["tangent_worst_relative_deviation_float32"] = worst
    s["law_check"]["configurations_checked"] = checked
    lec = [abs(r["mean_deg"] / r["law_mean_deg"] - 1) for r in _select(model_rows, precision="float64", model="lecture")
           if r["law_mean_deg"]]
    s["law_check"]["lecture_worst_relative_deviation_from_prediction"] = max(lec) if lec else None
    flip = [abs(r["mean_deg"] / r["sign_flip_mean_deg"] - 1) for r in _select(model_rows, precision="float64",
                                                                               model="lecture", band="mid-latitude")
            if r["sign_flip_mean_deg"] and r["amplitude"] <= 1e-2]
    s["law_check"]["lecture_vs_sign_flip_alone_mid_latitude_small_amplitude"] = max(flip) if flip else None
    poly = _select(model_rows, surface="polygon", model="tangent")
    s["law_check"]["polygon_tangent_vs_exact_max_deg"] = {p: max(r["max_deg"] for r in poly if r["precision"] == p)
                                                          for p in ("float32", "float64")}
    autos = [r for r in model_rows if r["model"].startswith("auto")]
    s["auto"] = {"configurations": len(autos), "max_error_deg": max(r["max_deg"] for r in autos),
                 "tolerance_deg": 0.1, "picked": sorted({r["model"] for r in autos})}
    for r in cube_rows:
        s["cubemap"][f"{r['filter']}_{r['resolution']}"] = {k: r[k] for k in ("mean_deg", "max_deg", "predicted_max_deg")}
    s["schemes"] = {f"{r['scheme']}_k{r['frequency']}": r["mean_deg"] for r in scheme_rows}
    for ref in ("mitsuba-bumpmap-vs-exact", "mitsuba-bumpmap-vs-tangent", "tangent-vs-exact-same-texture"):
        rows = sorted(_select(model_rows, model=ref), key=lambda r: r["amplitude"])
        s["models"][ref.replace("-", "_")] = {
            "fitted_amplitude_exponent": fit_exponent([r["amplitude"] for r in rows if r["mean_deg"] > 1e-2],
                                                      [r["mean_deg"] for r in rows if r["mean_deg"] > 1e-2]),
            "by_amplitude": [{"amplitude": r["amplitude"], "mean_deg": r["mean_deg"], "max_deg": r["max_deg"]} for r in rows]}
    return s


def plot(path, model_rows, scheme_rows, cube_rows):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .._base.files import atomic_path
    fig, axes = plt.subplots(1, 4, figsize=(20, 4.6), constrained_layout=True)
    ax = axes[0]
    for model, colour in (("tangent", "C0"), ("lecture", "C3")):
        for k, style in ((1, ":"), (4, "-"), (16, "--")):
            rows = sorted(_select(model_rows, surface="sphere", band="mid-latitude", precision="float64", frequency=k,
                                  model=model), key=lambda r: r["amplitude"])
            if rows:
                ax.loglog([r["amplitude"] for r in rows], [r["mean_deg"] for r in rows], style, color=colour,
                          label=f"{model}, k={k}")
                ax.loglog([r["amplitude"] for r in rows], [r["law_mean_deg"] for r in rows], "o", color=colour,
                          ms=3, alpha=0.5)
    rows = sorted(_select(model_rows, surface="sphere", band="mid-latitude", precision="float32", frequency=4,
                          model="tangent"), key=lambda r: r["amplitude"])
    ax.loglog([r["amplitude"] for r in rows], [max(r["mean_deg"], 1e-9) for r in rows], "-", color="grey",
              label="tangent, k=4, float32")
    ax.axhline(0.1, color="k", lw=0.5)
    ax.set_xlabel("bump amplitude / sphere radius")
    ax.set_ylabel("mean angular error vs exact (deg)")
    ax.set_title("normal models on the sphere (dots: derived law)")
    ax.legend(fontsize=7)
    ax = axes[1]
    for model, colour in (("tangent", "C0"), ("lecture", "C3")):
        for a, style in ((1e-3, "-"), (1e-2, "--")):
            rows = sorted([r for r in _select(model_rows, surface="sphere", band="mid-latitude", precision="float64",
                                              model=model) if abs(r["amplitude"] - a) / a < 1e-6],
                          key=lambda r: r["frequency"])
            if rows:
                ax.loglog([r["frequency"] for r in rows], [r["mean_deg"] for r in rows], style, color=colour,
                          label=f"{model}, a={a:g}")
    ax.set_xlabel("bump frequency k (waves per 2 pi)")
    ax.set_ylabel("mean angular error (deg)")
    ax.set_title("against frequency")
    ax.legend(fontsize=7)
    ax = axes[2]
    for scheme in ("backward", "central", "bilinear", "bicubic"):
        rows = sorted(_select(scheme_rows, scheme=scheme), key=lambda r: r["frequency"])
        ax.loglog([r["nyquist_fraction"] for r in rows], [r["mean_deg"] for r in rows], "-o", ms=3, label=scheme)
    ax.set_xlabel("frequency / Nyquist of the 64 x 128 grid")
    ax.set_ylabel("mean angular error vs analytic derivative (deg)")
    ax.set_title("derivative schemes (amplitude 0.01)")
    ax.legend(fontsize=7)
    ax = axes[3]
    for filt in ("nearest", "bilinear"):
        rows = sorted(_select(cube_rows, filter=filt), key=lambda r: r["resolution"])
        ax.loglog([r["resolution"] for r in rows], [r["mean_deg"] for r in rows], "-o", ms=3, label=f"{filt}, mean")
        ax.loglog([r["resolution"] for r in rows], [r["max_deg"] for r in rows], "--", label=f"{filt}, max")
    rows = sorted(_select(cube_rows, filter="nearest"), key=lambda r: r["resolution"])
    ax.loglog([r["resolution"] for r in rows], [r["predicted_max_deg"] for r in rows], "k:", label="sqrt(2)/res")
    ax.set_xlabel("cube-map face resolution")
    ax.set_ylabel("angular error vs normalize (deg)")
    ax.set_title("normalization cube map")
    ax.legend(fontsize=7)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
