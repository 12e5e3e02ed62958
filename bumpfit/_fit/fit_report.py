"""The fit report figure (report.png): target, fit and |residual| for up to three images; the
recovered height over the lat-long map, the truth and the gauge-aligned error when known; the
coverage map with the observed outline; the error by latitude band; loss (and height error)
against time."""

from __future__ import annotations

import numpy as np

from .._base.files import tonemap


def _figure():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _rgb(img) -> np.ndarray:
    """An (h, w, 3) float64 array of finite values, whatever the channel count."""
    x = np.nan_to_num(np.asarray(img, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    if x.ndim == 2:
        x = x[..., None]
    if x.shape[-1] == 1:
        x = np.repeat(x, 3, -1)
    return x[..., :3]


def _fmt(v, spec="{:.3g}"):
    return "-" if v is None else spec.format(v)


def report_image_picks(n):
    """The images the report shows (target / fit / residual): the first, middle and last of n."""
    return sorted(set(np.linspace(0, n - 1, min(3, n)).round().astype(int).tolist())) if n else []


def _image_panels(fig, spec, renders, targets):
    """Row of target / fit / |residual| triples for the first, middle and last image."""
    n = min(len(renders), len(targets))
    sub = spec.subgridspec(1, 9)
    if n == 0:
        ax = fig.add_subplot(sub[0, :])
        ax.axis("off")
        ax.text(0.5, 0.5, "no images", ha="center", va="center")
        return
    picks = report_image_picks(n)
    for slot, k in enumerate(picks):
        t, f = _rgb(targets[k]), _rgb(renders[k])
        h, w = min(t.shape[0], f.shape[0]), min(t.shape[1], f.shape[1])   # guard: same camera expected
        t, f = t[:h, :w], f[:h, :w]
        peak = float(np.percentile(np.concatenate([t.ravel(), f.ravel()]), 99.5)) if t.size else 0.0
        peak = peak if peak > 0 else 1.0
        residual = np.abs(f - t).mean(-1) / peak * 100
        for m, (img, name) in enumerate(((t, f"target {k}"), (f, f"fit {k}"))):
            ax = fig.add_subplot(sub[0, 3 * slot + m])
            ax.imshow(tonemap(img, 1.0 / peak), interpolation="nearest")
            ax.set_title(name, fontsize=9)
            ax.axis("off")
        ax = fig.add_subplot(sub[0, 3 * slot + 2])
        vmax = float(np.percentile(residual, 99)) if residual.size else 1.0
        hnd = ax.imshow(residual, cmap="magma", vmin=0, vmax=max(vmax, 1e-6), interpolation="nearest")
        ax.set_title(f"|fit - target| {k}\n(% of peak, 99th pct. cap)", fontsize=9)
        ax.axis("off")
        fig.colorbar(hnd, ax=ax, fraction=0.046, pad=0.02).ax.tick_params(labelsize=7)
    for slot in range(len(picks), 3):
        for m in range(3):
            fig.add_subplot(sub[0, 3 * slot + m]).axis("off")


def _map_axes(ax, title):
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("u", fontsize=8)
    ax.set_ylabel("v (0 = latitude +90)", fontsize=8)
    ax.tick_params(labelsize=7)


def _outline(ax, observed):
    """The observed mask's boundary, drawn only where there is one (contour warns otherwise)."""
    if observed.any() and not observed.all():
        H, W = observed.shape
        u, v = (np.arange(W) + 0.5) / W, (np.arange(H) + 0.5) / H
        ax.contour(u, v, observed.astype(float), levels=[0.5], colors="white", linewidths=0.6)


def _height_panels(fig, cells, height, observed, true_height, wrap_u):
    H, W = height.shape
    extent, aspect = (0, 1, 1, 0), H / W          # square texels, row 0 at the top
    fit = np.nan_to_num(np.asarray(height, np.float64))
    truth = None
    if true_height is not None:
        truth = np.asarray(true_height, np.float64)
        if truth.shape != (H, W):                 # as the metrics resample it
            from .._base.backend import array_namespace
            from .params import resample
            truth = resample(truth, (H, W), wrap_u, array_namespace())
        truth = np.nan_to_num(truth)
    title = "recovered height (world units)"
    if truth is not None and observed.any():
        fit = fit - (fit - truth)[observed].mean()        # the gauge: align on observed texels
        title = "recovered height (aligned to the truth)"
    ranges = [fit[observed] if observed.any() else fit.ravel()] + ([truth.ravel()] if truth is not None else [])
    lo, hi = float(min(r.min() for r in ranges)), float(max(r.max() for r in ranges))
    if not hi > lo:
        lo, hi = lo - 1e-12, hi + 1e-12
    ax = fig.add_subplot(cells[0])
    hnd = ax.imshow(fit, cmap="viridis", vmin=lo, vmax=hi, extent=extent, aspect=aspect, interpolation="nearest")
    _outline(ax, observed)
    _map_axes(ax, title + "\nwhite: observed outline")
    fig.colorbar(hnd, ax=ax, fraction=0.046, pad=0.02, shrink=0.8).ax.tick_params(labelsize=7)
    ax_t, ax_e = fig.add_subplot(cells[1]), fig.add_subplot(cells[2])
    if truth is None:
        for a in (ax_t, ax_e):
            a.axis("off")
        ax_t.text(0.5, 0.5, "no true height in the targets:\nno error maps", ha="center", va="center", fontsize=10)
        return
    hnd = ax_t.imshow(truth, cmap="viridis", vmin=lo, vmax=hi, extent=extent, aspect=aspect, interpolation="nearest")
    _map_axes(ax_t, "true height (world units)")
    fig.colorbar(hnd, ax=ax_t, fraction=0.046, pad=0.02, shrink=0.8).ax.tick_params(labelsize=7)
    if not observed.any():
        ax_e.axis("off")
        ax_e.text(0.5, 0.5, "no observed texel:\nno height error", ha="center", va="center", fontsize=10)
        return
    diff = fit - truth                                    # already gauge-aligned (zero mean observed)
    lim = float(np.abs(diff[observed]).max()) or 1e-12
    rmse = float(np.sqrt(np.mean(diff[observed] ** 2)))
    hnd = ax_e.imshow(np.ma.masked_where(~observed, diff), cmap="coolwarm", vmin=-lim, vmax=lim, extent=extent,
                      aspect=aspect, interpolation="nearest")
    ax_e.set_facecolor("0.85")
    _map_axes(ax_e, f"fit - truth - mean (observed texels)\nRMSE {rmse:.3g}, grey: unobserved")
    fig.colorbar(hnd, ax=ax_e, fraction=0.046, pad=0.02, shrink=0.8).ax.tick_params(labelsize=7)


def _noise_panel(fig, spec, noise_std, observed, draws):
    """The bootstrap's spread per texel: where the targets' noise alone moves the height."""
    ax = fig.add_subplot(spec)
    H, W = noise_std.shape
    std = np.nan_to_num(np.asarray(noise_std, np.float64))
    top = float(std[observed].max()) if observed.any() else float(std.max())
    hnd = ax.imshow(np.ma.masked_where(~observed, std), cmap="magma", vmin=0, vmax=top or 1e-12,
                    extent=(0, 1, 1, 0), aspect=H / W, interpolation="nearest")
    ax.set_facecolor("0.85")
    rms = float(np.sqrt(np.mean(std[observed] ** 2))) if observed.any() else float("nan")
    _map_axes(ax, f"noise alone ({draws} bootstrap refits)\nspread, rms {rms:.3g}")
    fig.colorbar(hnd, ax=ax, fraction=0.046, pad=0.02, shrink=0.8).ax.tick_params(labelsize=7)


def _coverage_panel(fig, spec, coverage, observed):
    ax = fig.add_subplot(spec)
    cov = None if coverage is None else np.nan_to_num(np.asarray(coverage, np.float64))
    if cov is None or cov.ndim != 2 or cov.size == 0:
        ax.axis("off")
        ax.text(0.5, 0.5, "no coverage map", ha="center", va="center", fontsize=10)
        return
    hnd = ax.imshow(cov, cmap="cividis", vmin=0, vmax=max(int(cov.max()), 1), extent=(0, 1, 1, 0),
                    aspect=cov.shape[0] / cov.shape[1], interpolation="nearest")
    if cov.shape == observed.shape:
        _outline(ax, observed)
    _map_axes(ax, f"coverage: images seeing + lighting a texel\nmax {int(cov.max())}; "
                  f"{100 * observed.mean():.0f}% observed (white outline)")
    cb = fig.colorbar(hnd, ax=ax, fraction=0.046, pad=0.02, shrink=0.8)
    cb.set_label("images", fontsize=8)
    cb.ax.tick_params(labelsize=7)


def _latitude_panel(fig, spec, metrics):
    ax = fig.add_subplot(spec)
    ax.axis("off")
    bands = metrics.get("latitude_bands")
    summary = [f"{k}: {_fmt(metrics[k]) if isinstance(metrics[k], float) else metrics[k]}"
               for k in ("height_rel_rmse", "normal_mae_deg", "observed_fraction", "final_loss", "iterations",
                         "seconds", "resolution") if metrics.get(k) is not None]
    if bands:
        rows = [[str(b.get("band_deg", "?")), _fmt(b.get("observed_fraction"), "{:.0%}"),
                 _fmt(b.get("height_rel_rmse")), _fmt(b.get("normal_mae_deg"), "{:.2f}"), str(b.get("texels", "-"))]
                for b in bands]
        table = ax.table(cellText=rows, colLabels=["latitude (deg)", "observed", "height rel. RMSE",
                                                   "normal MAE (deg)", "texels"],
                         colWidths=[0.2, 0.16, 0.24, 0.24, 0.16], loc="upper center", cellLoc="center",
                         bbox=[0.0, 0.32, 1.0, 0.62])
        table.auto_set_font_size(False)
        table.set_fontsize(9)
        for (r, _), cell in table.get_celld().items():
            if r == 0:
                cell.set_facecolor("0.9")
                cell.set_text_props(weight="bold")
        caps = metrics.get("polar_caps") or {}
        cap_deg = caps.get("cap_deg", 20.0)
        cap_line = (f"polar caps (within {cap_deg:g} deg of a pole, scored apart): "
                    f"{_fmt(caps.get('seen_fraction'), '{:.0%}')} seen")
        for b in caps.get("bands", []):
            cap_line += (f"\n   {b.get('band_deg')}: height {_fmt(b.get('height_rel_rmse'), '{:.3g}')}, "
                         f"normals {_fmt(b.get('normal_mae_deg'), '{:.2f}')} deg")
        ax.set_title("error by latitude band (observed texels of each band)", fontsize=10)
    else:
        cap_line = "no latitude table (needs a true height on a lat-long map)"
        ax.set_title("metrics", fontsize=10)
    ax.text(0.0, 0.30, cap_line, fontsize=8.5, va="top", transform=ax.transAxes)
    ax.text(0.0, 0.10, "   ".join(summary[:4]) + "\n" + "   ".join(summary[4:]), fontsize=8.5, va="top",
            family="monospace", transform=ax.transAxes)


def _convergence_panel(fig, spec, log):
    ax = fig.add_subplot(spec)
    pts = [(r["seconds"], r["loss"]) for r in log
           if r.get("seconds") is not None and r.get("loss") is not None
           and np.isfinite(r["seconds"]) and np.isfinite(r["loss"])]
    ax.set_title("loss and height error against time", fontsize=10)
    if not pts:
        ax.axis("off")
        ax.text(0.5, 0.5, "no iterations logged", ha="center", va="center", fontsize=10)
        return
    t, loss = map(np.asarray, zip(*pts))
    ax.plot(t, loss, "C0-", label="image loss")
    if (loss > 0).all():
        ax.set_yscale("log")
    ax.set_xlabel("seconds", fontsize=9)
    ax.set_ylabel("image loss", color="C0", fontsize=9)
    ax.tick_params(labelsize=8)
    stages = [r["seconds"] for prev, r in zip(log, log[1:]) if r.get("stage") != prev.get("stage")]
    for s in stages:
        ax.axvline(s, color="0.7", lw=0.8, ls="--")
    rows = [(r["seconds"], r["height_rel_rmse"]) for r in log
            if r.get("height_rel_rmse") is not None and r.get("seconds") is not None
            and np.isfinite(r["height_rel_rmse"]) and np.isfinite(r["seconds"])]
    if rows:
        ax2 = ax.twinx()
        t2, e2 = map(np.asarray, zip(*rows))
        ax2.plot(t2, e2, "C1.-", label="height rel. RMSE")
        if (e2 > 0).all() and e2.max() > 10 * e2.min():       # log only where it spans a decade
            ax2.set_yscale("log")
        ax2.set_ylabel("height RMSE / true spread", color="C1", fontsize=9)
        ax2.tick_params(labelsize=8)


def fit_report(path, result, targets_images, true_height=None, wrap_u=True, caption=None, noise_std=None):
    """Write the report figure of a fit (``result``: a FitResult) to ``path`` (PNG, atomically).
    ``targets_images``: the target images, in the order of ``result.renders``; ``true_height``:
    the world-unit truth at any resolution (resampled wrapping in u when ``wrap_u``), or None;
    ``noise_std``: the bootstrap's spread per texel (``--bootstrap``), or None."""
    from .._base.files import atomic_path
    plt = _figure()
    height = np.asarray(result.height, np.float64)
    observed = np.asarray(result.observed, bool)
    if observed.shape != height.shape:
        observed = np.zeros(height.shape, bool)
    metrics = result.metrics or {}
    fig = plt.figure(figsize=(16, 10.5), constrained_layout=True)
    grid = fig.add_gridspec(3, 4, height_ratios=[0.75, 0.8, 1.1])
    _image_panels(fig, grid[0, :], list(result.renders or []), list(targets_images or []))
    noisy = noise_std is not None and np.shape(noise_std) == height.shape
    maps = grid[1, :].subgridspec(1, 5 if noisy else 4)
    _height_panels(fig, [maps[0, c] for c in range(3)], height, observed, true_height, wrap_u)
    if noisy:
        _noise_panel(fig, maps[0, 3], noise_std, observed, (metrics.get("bootstrap") or {}).get("draws", "?"))
    _coverage_panel(fig, maps[0, 4 if noisy else 3], result.coverage, observed)
    _latitude_panel(fig, grid[2, :2], metrics)
    _convergence_panel(fig, grid[2, 2:], list(result.log or []))
    n = len(targets_images or [])
    title = f"bumpfit fit: {n} image{'s' if n != 1 else ''}, height {height.shape[0]}x{height.shape[1]}"
    if metrics.get("optimizer"):
        title += f", {metrics['optimizer']} / {metrics.get('backend', '?')}"
    if metrics.get("height_rel_rmse") is not None:
        title += f", height rel. RMSE {metrics['height_rel_rmse']:.3g}"
    fig.suptitle(title + (f"\n{caption}" if caption else ""), fontsize=13 if not caption else 12)
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=100, format="png")
    finally:
        plt.close(fig)
