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
