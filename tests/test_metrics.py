"""The height metrics: the headline error and the latitude table share one gauge offset and one
spread, so the bands' errors combine into the headline's."""

import numpy as np

from bumpfit._fit.metrics import height_metrics, latitude_table, polar_caps


def test_bands_combine_into_the_headline(rng):
    H, W = 36, 72
    truth = rng.normal(size=(H, W))
    truth[:3] -= 8.0                               # a deep dimple in the north cap widens the spread there
    fit = truth + 0.1 * rng.normal(size=(H, W)) + np.linspace(0, 0.3, H)[:, None]
    seen = np.ones((H, W), bool)
    scored = seen & ~polar_caps((H, W), 20.0)
    headline = height_metrics(fit, truth, scored)["height_rel_rmse"]
    normals = np.zeros((H, W, 3))
    normals[..., 2] = 1.0
    bands = ((70, 45), (45, 15), (15, -15), (-15, -45), (-45, -70))
    rows = latitude_table(fit, truth, seen, normals, normals, bands=bands, reference=scored)
    combined = np.sqrt(sum(r["texels"] * r["height_rel_rmse"] ** 2 for r in rows) / sum(r["texels"] for r in rows))
    assert abs(combined - headline) < 1e-9 * headline
    # without the shared reference the cap's dimple sets the spread and every band reads smaller
    loose = latitude_table(fit, truth, seen, normals, normals, bands=bands)
    assert all(a["height_rel_rmse"] < b["height_rel_rmse"] for a, b in zip(loose, rows))


def test_error_by_scale_puts_a_slow_tilt_long_and_texel_noise_short(rng):
    """A fit off by a slow wave errs in the long wavelengths, one off by texel-level noise in
    the rest; the unobserved texels' error (huge here) must not leak into either."""
    from bumpfit._fit.metrics import height_error_by_scale
    H, W = 48, 96
    truth = rng.normal(size=(H, W))
    seen = np.zeros((H, W), bool)
    seen[8:40] = True
    far = np.where(seen, 0.0, 100.0)
    # a wave once round the longitude (96 texels, wrapping): a Gaussian of 4 texels passes
    # exp(-2 pi^2 4^2 / 96^2) = 97% of it, so ~3.5% of it is left to the rest
    lon = 2 * np.pi * np.arange(W)[None, :] / W * np.ones((H, 1))
    bulge = height_error_by_scale(truth + 0.3 * np.cos(lon) + far, truth, seen)
    assert bulge["rest"] < 0.06 * bulge["lowpass"]
    noisy = height_error_by_scale(truth + 0.3 * rng.normal(size=(H, W)) + far, truth, seen)
    assert noisy["lowpass"] < 0.2 * noisy["rest"]
    total = height_metrics(truth + 0.3 * rng.normal(size=(H, W)), truth, seen)["height_rel_rmse"]
    assert abs(noisy["rest"] - total) < 0.1 * total
    assert height_error_by_scale(truth, truth, np.zeros((H, W), bool)) is None
