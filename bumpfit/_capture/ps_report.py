"""The fit-ps report figure: input, fit and residual under three lights; recovered and true
normals, the angular-error map, height, albedo, the lights, convergence and the metrics."""

from __future__ import annotations

import numpy as np

from .._base.files import tonemap


def ps_report(path, data, result):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .._base.files import atomic_path
    K = len(data.radiance)
    mask = data.mask
    fig, axes = plt.subplots(3, 6, figsize=(19, 9.5), constrained_layout=True)
    offset = result["metrics"].get("shading_offset", 0.0)
    input_fit_panels(fig, axes, data, result["renders"], result["normals"], result["error_map"],
                     fit_title=f"fit (offset {offset:.3g}, no cast shadows)",
                     normals_title="recovered normals ((n + 1) / 2)", error_floor=0.1)
    h = axes[1, 3].imshow(np.where(mask, result["height"], np.nan), cmap="viridis")
    axes[1, 3].set_title("height (integrated over the mask, pixel units)", fontsize=9)
    fig.colorbar(h, ax=axes[1, 3], fraction=0.046)
    albedo_top = max(float(np.percentile(result["albedo"][mask], 99)), 1e-12)
    axes[1, 4].imshow(np.where(mask[..., None], np.clip(result["albedo"] / albedo_top, 0, 1), 1.0))
    axes[1, 4].set_title("albedo (RGB / its 99th percentile)", fontsize=9)
    for ax in (*axes[0, 3:], *axes[1, 3:5]):
        ax.axis("off")
    ax = axes[1, 5]
    ax.add_patch(plt.Circle((0, 0), 1, fill=False, color="grey"))
    ax.scatter(data.lights[:, 0], data.lights[:, 1], s=12)
    ax.set_aspect("equal")
    ax.set_xlim(-1.05, 1.05)
    ax.set_ylim(-1.05, 1.05)
    ax.set_title(f"light directions (x, y), {K} lights", fontsize=9)
    ax = axes[2, 3]
    log = result["log"]
    for stage in ("offset", "normals"):
        pts = [(i, e["l1_residual"]) for i, e in enumerate(log) if e["stage"] == stage]
        if pts:
            ax.plot(*zip(*pts), label=f"{stage} stage")
    if all(e["l1_residual"] > 0 for e in log):
        ax.set_yscale("log")
    ax.set_xlabel("IRLS round")
    ax.set_ylabel("mean |residual| (radiance)")
    ax.legend(fontsize=8)
    ax.set_title("convergence", fontsize=9)
    for ax in axes[2, 4:]:
        ax.axis("off")
    axes[2, 4].text(0, 1, "\n".join(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}"
                                     for k, v in sorted(result["metrics"].items()) if k != "options"),
                    va="top", family="monospace", fontsize=8)
    fig.suptitle(f"bumpfit fit-ps: {data.folder.name} ({K} lights)", fontsize=12)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def input_fit_panels(fig, axes, data, renders, normals, error_map, fit_title, normals_title, error_floor):
    """The panels a capture's reports share (a 3 x 6 grid): input, fit and |residual| under the
    first, middle and last lights (columns 0-2); the fitted and ground-truth normals and the
    angular-error map (row 0, columns 3-5; ``error_map`` NaN off the mask)."""
    mask = data.mask
    K = len(data.radiance)
    picks = sorted(set(np.linspace(0, K - 1, min(3, K)).round().astype(int).tolist()))
    # exposure from the fit, so that highlights saturate instead of darkening all
    peak = float(np.percentile(np.stack([renders[k] for k in picks])[:, mask], 99.5)) or 1.0
    for c in range(3):
        if c >= len(picks):
            for r in range(3):
                axes[r, c].axis("off")
            continue
        k = picks[c]
        residual = np.abs(renders[k] - data.radiance[k]).mean(-1) / peak * 100
        axes[0, c].imshow(tonemap(data.radiance[k], 0.9 / peak))
        axes[0, c].set_title(f"input {data.names[k]}", fontsize=9)
        axes[1, c].imshow(tonemap(renders[k], 0.9 / peak))
        axes[1, c].set_title(fit_title, fontsize=9)
        h = axes[2, c].imshow(np.where(mask, residual, np.nan), cmap="magma", vmin=0,
                              vmax=max(1.0, float(np.percentile(residual[mask], 95))))
        axes[2, c].set_title("|fit - input|, % of peak (95th pct. cap)", fontsize=9)
        fig.colorbar(h, ax=axes[2, c], fraction=0.046)
        for r in range(3):
            axes[r, c].axis("off")

    def encode(nn):
        return np.where(mask[..., None], np.clip((nn + 1) / 2, 0, 1), 1.0)
    axes[0, 3].imshow(encode(normals))
    axes[0, 3].set_title(normals_title, fontsize=9)
    if data.normal_gt is not None:
        axes[0, 4].imshow(encode(data.normal_gt))
        axes[0, 4].set_title("ground-truth normals", fontsize=9)
        h = axes[0, 5].imshow(np.where(mask, error_map, np.nan), cmap="magma", vmin=0,
                              vmax=max(error_floor, float(np.percentile(error_map[mask], 99))))
        axes[0, 5].set_title(f"angular error (deg), mean {error_map[mask].mean():.3g}", fontsize=9)
        fig.colorbar(h, ax=axes[0, 5], fraction=0.046).set_label("degrees (99th percentile cap)")
