"""report.png of the fit command: the figure is written (atomically, as a valid PNG) from a
FitResult, with and without truth, coverage, latitude table and log."""

import warnings

import numpy as np
import pytest

from bumpfit._fit.driver import FitResult
from bumpfit._fit.fit_report import fit_report


def _result(rng, truth=True, coverage=True, log=True, n_images=2, sizes=((8, 8),)):
    H, W = 16, 32
    v, u = np.meshgrid((np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W, indexing="ij")
    true = 1e-3 * np.sin(2 * np.pi * u) * np.sin(np.pi * v)
    height = true + 1e-4 * rng.standard_normal((H, W))
    observed = np.zeros((H, W), bool)
    observed[3:13, 4:20] = True
    rows = []
    if log:
        for i in range(20):
            row = {"stage": 0 if i < 10 else 1, "iteration": i + 1, "resolution": f"{H}x{W}",
                   "seconds": 0.1 * (i + 1), "loss": 1.0 / (i + 1)}
            if truth and (i + 1) % 5 == 0:
                row["height_rel_rmse"] = 0.5 / (i + 1)
            rows.append(row)
    metrics = {"final_loss": rows[-1]["loss"] if rows else None, "iterations": len(rows),
               "observed_fraction": float(observed.mean()), "optimizer": "adam", "backend": "shader"}
    if truth:
        metrics["height_rel_rmse"] = 0.1
        metrics["latitude_bands"] = [
            {"band_deg": "90 to 70", "texels": 64, "observed_fraction": 0.0, "height_rel_rmse": None,
             "normal_mae_deg": None},
            {"band_deg": "70 to -70", "texels": 384, "observed_fraction": 0.4, "height_rel_rmse": 0.12,
             "normal_mae_deg": 1.5},
            {"band_deg": "-70 to -90", "texels": 64, "observed_fraction": 0.0, "height_rel_rmse": None,
             "normal_mae_deg": None}]
        metrics["polar_caps"] = {"cap_deg": 20.0, "seen_fraction": 0.0, "bands": [{"band_deg": "90 to 70.0", "height_rel_rmse": None, "normal_mae_deg": None}]}
    shapes = [sizes[k % len(sizes)] for k in range(n_images)]
    targets = [rng.uniform(0, 3, (h, w, 3)).astype(np.float32) for h, w in shapes]
    renders = [(t * rng.uniform(0.9, 1.1, t.shape)).astype(np.float32) for t in targets]
    cov = rng.integers(0, 5, (H, W)) * observed if coverage else None
    result = FitResult(height=height, observed=observed, log=rows, metrics=metrics, renders=renders,
                       coverage=cov, material={})
    return result, targets, (true if truth else None)


def _check_png(path):
    from PIL import Image
    assert path.is_file()
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.format == "PNG"
        w, h = im.size
    assert 800 <= w <= 3000 and 600 <= h <= 2400, (w, h)
    assert not list(path.parent.glob(".report.png.*"))        # no temporary left behind


def test_report_with_truth_and_coverage(tmp_path, rng):
    result, targets, truth = _result(rng)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit_report(tmp_path / "report.png", result, targets, true_height=truth)
    _check_png(tmp_path / "report.png")


def test_report_without_truth_coverage_or_log(tmp_path, rng):
    result, targets, _ = _result(rng, truth=False, coverage=False, log=False, n_images=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit_report(tmp_path / "report.png", result, targets)
    _check_png(tmp_path / "report.png")


@pytest.mark.parametrize("truth", [True, False])
def test_report_with_the_bootstraps_spread(tmp_path, rng, truth):
    """--bootstrap: a fifth map, the noise's spread per texel; a NaN in it is drawn as 0."""
    result, targets, true = _result(rng, truth=truth)
    result.metrics["bootstrap"] = {"draws": 2}
    spread = np.abs(1e-4 * rng.standard_normal(result.height.shape))
    spread[0, 0] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit_report(tmp_path / "report.png", result, targets, true_height=true, noise_std=spread)
    _check_png(tmp_path / "report.png")


@pytest.mark.parametrize("n_images", [3, 7])
def test_report_images_of_different_sizes_and_truth_at_another_resolution(tmp_path, rng, n_images):
    result, targets, truth = _result(rng, n_images=n_images, sizes=((8, 8), (6, 10), (12, 5)))
    coarse = truth[::2, ::2]                                   # the truth may come at another resolution
    result.observed[:] = True                                  # no outline to draw: must not warn either
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit_report(tmp_path / "report.png", result, targets, true_height=coarse)
    _check_png(tmp_path / "report.png")


def test_write_fit_outputs_adds_the_report(tmp_path, rng):
    from bumpfit._fit.outputs import write_fit_outputs
    result, targets, truth = _result(rng)
    normals = np.zeros(result.height.shape + (3,), np.float32)
    normals[..., 2] = 1
    written = write_fit_outputs(tmp_path, result, normals)
    assert "report.png" not in written and not (tmp_path / "report.png").exists()
    written = write_fit_outputs(tmp_path, result, normals, targets=targets, true_height=truth)
    assert "report.png" in written
    _check_png(tmp_path / "report.png")
