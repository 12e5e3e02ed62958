"""The demo's photo-versus-bump comparison: an animated GIF and a contact sheet."""

from __future__ import annotations

import numpy as np

from .._base.files import atomic_path, tonemap


def _panel(plt, photo, bump, angle, bake_angle, exposure):
    fig, axes = plt.subplots(1, 2, figsize=(7.2, 3.9), constrained_layout=True)
    axes[0].imshow(tonemap(photo, exposure))
    axes[0].set_title(f"texture-mapped photo\n(shading baked at {bake_angle:.0f} deg)", fontsize=10)
    axes[1].imshow(tonemap(bump, exposure))
    axes[1].set_title(f"bump map (recovered height)\nlight at {angle:.0f} deg", fontsize=10)
    for ax in axes:
        ax.axis("off")
    fig.suptitle("The light moves; only the bump map's shading follows it", fontsize=11)
    return fig


def photo_vs_bump(out, photo, frames, bake_angle):
    import imageio.v3 as iio
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    peak = max(float(np.percentile(photo, 99.5)), 1e-6)
    exposure = 0.9 / peak
    images = []
    for angle, bump in frames:
        fig = _panel(plt, photo, bump, angle, bake_angle, exposure)
        fig.canvas.draw()
        images.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
        plt.close(fig)
    with atomic_path(out / "orange.gif", suffix=".gif") as tmp:
        iio.imwrite(tmp, np.stack(images), extension=".gif", duration=600, loop=0)
    picks = images[:: max(1, len(images) // 4)][:4]
    with atomic_path(out / "photo_vs_bump.png", suffix=".png") as tmp:
        iio.imwrite(tmp, np.concatenate(picks, axis=0), extension=".png")
    return ["orange.gif", "photo_vs_bump.png"]
