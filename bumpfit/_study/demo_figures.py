"""The demo's animation: photographs, the recovered orange and the baked texture, turning."""

from __future__ import annotations

import numpy as np

from .._base.files import atomic_path, tonemap


def turning_orange(out, photos, fits, baked, azimuths):
    """orange.gif: per frame, the path-traced photograph, the recovered orange (bumpfit's
    shader, recovered height and material) and the baked texture, the fruit turning and the
    light circling; orange.png: the first frame, for README. One exposure for all frames."""
    import imageio.v3 as iio
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    peak = max(float(np.percentile(np.stack(photos), 99.7)), 1e-6)
    exposure = 0.95 / peak
    titles = ("photograph (Mitsuba, path traced)", "recovered (bumpfit shader)",
              "baked texture (shading frozen)")
    size = photos[0].shape[0]
    images = []
    for az, row in zip(azimuths, zip(photos, fits, baked)):
        fig, axes = plt.subplots(1, 3, figsize=(3 * size / 100 + 0.3, size / 100 + 0.55), dpi=100)
        fig.subplots_adjust(left=0.005, right=0.995, bottom=0.005, top=0.9, wspace=0.02)
        for ax, img, title in zip(axes, row, titles):
            ax.imshow(tonemap(img, exposure), interpolation="nearest")
            ax.set_title(title, fontsize=10)
            ax.axis("off")
        fig.suptitle(f"the fruit turned {az:.0f} deg, the light circling the lens", fontsize=10, y=0.995)
        fig.canvas.draw()
        images.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
        plt.close(fig)
    with atomic_path(out / "orange.gif", suffix=".gif") as tmp:
        iio.imwrite(tmp, np.stack(images), extension=".gif", duration=500, loop=0)
    with atomic_path(out / "orange.png", suffix=".png") as tmp:
        iio.imwrite(tmp, images[0], extension=".png")
    return ["orange.gif", "orange.png"]
