"""Report figures (matplotlib, headless)."""

from __future__ import annotations

import numpy as np

from .._base.files import atomic_path, tonemap


def _figure():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path, dpi=90):
    plt = _figure()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)


def fit_report(path, targets, renders, angles, truth, fit, observed, normal_err_deg, log, metrics, title):
    """targets/fits/|error| for up to three lights; true, recovered and difference heights (in
    units of 1e-3 of the radius); the normal-error map; loss and height error against time."""
    plt = _figure()
    # show the three best-lit targets (a light behind the object gives a black, empty panel)
    energy = [float(np.mean(t)) for t in targets]
    picks = sorted(np.argsort(energy)[::-1][:min(3, len(targets))].tolist())
    fig = plt.figure(figsize=(16, 11), constrained_layout=True)
    grid = fig.add_gridspec(3, 4)
    peak = max(float(np.percentile(t, 99.5)) for t in targets) or 1.0
    exposure = 0.9 / peak
    # row 1: images
    sub = grid[0, :].subgridspec(1, 3 * len(picks))
    for n, k in enumerate(picks):
        err = np.abs(renders[k] - targets[k]).mean(-1)
        for m, (img, name) in enumerate(((targets[k], "target"), (renders[k], "fit"))):
            ax = fig.add_subplot(sub[0, 3 * n + m])
            ax.imshow(tonemap(img, exposure))
            ax.set_title(f"{name}, light at {angles[k]:.0f} deg", fontsize=9)
            ax.axis("off")
        ax = fig.add_subplot(sub[0, 3 * n + 2])
        h = ax.imshow(err / peak * 100, cmap="magma", vmin=0, vmax=max(float(err.max() / peak * 100), 1e-6))
        ax.set_title("|fit - target| (% of peak)", fontsize=9)
        ax.axis("off")
        fig.colorbar(h, ax=ax, fraction=0.046)
    # row 2: heights (gauge-aligned over observed texels)
    diff = fit - truth
    if observed.any():
        diff = diff - diff[observed].mean()
        fit = fit - (fit - truth)[observed].mean()
    lo, hi = float(min(truth.min(), fit.min())), float(max(truth.max(), fit.max()))
    panels = [(truth, "true height d(u, v)", "viridis", (lo, hi)), (fit, "recovered height", "viridis", (lo, hi))]
    lim = float(np.abs(diff[observed]).max()) if observed.any() else 1.0
    panels.append((np.where(observed, diff, np.nan), "recovered - true (observed texels)", "coolwarm", (-lim, lim)))
    panels.append((observed.astype(float), f"observed texels ({100 * observed.mean():.0f}%)", "gray", (0, 1)))
    for c, (img, name, cmap, (vmin, vmax)) in enumerate(panels):
        ax = fig.add_subplot(grid[1, c])
        h = ax.imshow(img * (1e3 if c < 3 else 1), cmap=cmap, vmin=vmin * (1e3 if c < 3 else 1),
                      vmax=vmax * (1e3 if c < 3 else 1), aspect="auto")
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("u (texels)")
        ax.set_ylabel("v (texels)")
        cb = fig.colorbar(h, ax=ax)
        if c < 3:
            cb.set_label("height (1e-3 x radius)")
    # row 3: normal error, loss and error against time, metrics
    ax = fig.add_subplot(grid[2, 0])
    h = ax.imshow(np.where(observed, normal_err_deg, np.nan), cmap="magma", aspect="auto", vmin=0)
    ax.set_title("normal error (degrees, observed)", fontsize=10)
    fig.colorbar(h, ax=ax).set_label("degrees")
    ax = fig.add_subplot(grid[2, 1:3])
    t = [r["seconds"] for r in log]
    ax.semilogy(t, [r["loss"] for r in log], label="image loss")
    ax.set_xlabel("seconds")
    ax.set_ylabel("loss")
    rows = [r for r in log if r.get("height_rel_rmse") is not None]
    if rows:
        ax2 = ax.twinx()
        ax2.semilogy([r["seconds"] for r in rows], [r["height_rel_rmse"] for r in rows], "C1.-",
                     label="height rel. RMSE")
        ax2.set_ylabel("height RMSE / true spread", color="C1")
    ax.set_title("loss and height error against time", fontsize=10)
    ax = fig.add_subplot(grid[2, 3])
    ax.axis("off")
    lines = [f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}" for k, v in sorted(metrics.items())]
    ax.text(0, 1, "\n".join(lines), va="top", family="monospace", fontsize=9)
    fig.suptitle(title, fontsize=13)
    _save(fig, path)
