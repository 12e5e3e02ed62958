"""The report of a sphere fit to a capture: input, fit and residual under three lights; the
recovered and true normals, the angular-error map; the height over the visible hemisphere and
the observed texels; the albedo; convergence; the metrics."""

from __future__ import annotations

import numpy as np


def capture_report(path, data, sphere_fit, title):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .._base.files import atomic_path
    from .._capture.ps_report import input_fit_panels
    mask = data.mask
    renders = sphere_fit.renders
    fig, axes = plt.subplots(3, 6, figsize=(19, 9.5), constrained_layout=True)
    input_fit_panels(fig, axes, data, renders, sphere_fit.normals, sphere_fit.error_map,
                     fit_title="fit: sphere + height field", normals_title="normals of the fitted sphere + height",
                     error_floor=0.05)
    result = sphere_fit.result
    W = result.height.shape[1]
    visible = slice(W // 4, 3 * W // 4)             # u in [0.25, 0.75]: the view axis is at u = 0.5
    height = np.where(result.observed, result.height, np.nan)[:, visible] * sphere_fit.circle.r
    if np.isfinite(height).any():
        h = axes[1, 3].imshow(height - np.nanmean(height), cmap="viridis")
        fig.colorbar(h, ax=axes[1, 3], fraction=0.046).set_label("pixels")
    axes[1, 3].set_title("height d(u, v), observed texels, u in [0.25, 0.75]", fontsize=9)
    axes[1, 4].imshow(result.observed[:, visible], cmap="gray", vmin=0, vmax=1)
    axes[1, 4].set_title(f"observed texels ({100 * result.observed.mean():.0f}% of the map)", fontsize=9)
    albedo = sphere_fit.albedo
    top = max(float(np.percentile(albedo[mask], 99)), 1e-12)
    axes[1, 5].imshow(np.where(mask[..., None], np.clip(albedo / top, 0, 1), 1.0))
    axes[1, 5].set_title("albedo (RGB / its 99th percentile)", fontsize=9)
    for ax in (*axes[0, 3:], *axes[1, 3:]):
        ax.axis("off")
    ax = axes[2, 3]
    log = result.log
    if log:
        ax.plot([row["iteration"] for row in log], [row["loss"] for row in log], label="loss")
        if all(row["loss"] > 0 for row in log):
            ax.set_yscale("log")
        rows = [row for row in log if row.get("height_rel_rmse") is not None]
        if rows:
            twin = ax.twinx()
            twin.plot([row["iteration"] for row in rows], [row["height_rel_rmse"] for row in rows], color="C1",
                      label="height RMSE / spread")
            twin.set_ylabel("height RMSE / spread", fontsize=8)
    ax.set_xlabel("iteration")
    ax.set_title("convergence", fontsize=9)
    for ax in axes[2, 4:]:
        ax.axis("off")
    shown = ("normal_mae_deg", "normal_median_deg", "height_rel_rmse", "observed_fraction", "circle_cx", "circle_cy",
             "circle_r", "circle_rms_px", "circle_method", "lights", "loss", "fit_specular", "fitted_ks",
             "fitted_shininess", "fresnel_ior", "iterations", "seconds", "resolution")
    lines = [f"{k}: {sphere_fit.metrics[k]:.4g}" if isinstance(sphere_fit.metrics[k], float) else
             f"{k}: {sphere_fit.metrics[k]}" for k in shown if sphere_fit.metrics.get(k) is not None]
    axes[2, 4].text(0, 1, "\n".join(lines), va="top", family="monospace", fontsize=8)
    fig.suptitle(title, fontsize=12)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)
