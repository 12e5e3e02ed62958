"""`bumpfit fit --bootstrap N`: the wild bootstrap's resampling, and that its spread follows
the targets' noise."""

import json

import numpy as np
import pytest

from bumpfit._base.files import read_exr
from bumpfit._fit.bootstrap import own_residuals, resampled_targets, view_groups
from bumpfit.cli import main


def test_own_residuals_keep_what_a_view_does_not_share(rng):
    shape = (4, 5, 3)
    shared = rng.normal(size=shape)
    own = [rng.normal(size=shape) for _ in range(3)]
    mean = sum(own) / 3
    own = [e - mean for e in own]                       # what the view's images do not share
    renders = [np.zeros(shape)] * 4
    targets = [shared + e for e in own] + [rng.normal(size=shape)]
    out = own_residuals(targets, renders, [[0, 1, 2], [3]])
    for got, e in zip(out[:3], own):
        np.testing.assert_allclose(got, e * np.sqrt(3 / 2), atol=1e-12)
    assert not out[3].any()                             # a lone image has nothing to tell noise by


def test_resampled_targets_flip_each_pixels_residual_as_a_whole(rng):
    renders = [rng.normal(size=(16, 16, 3))]
    residuals = [rng.normal(size=(16, 16, 3))]
    drawn = resampled_targets(renders, residuals, np.random.default_rng(1))[0]
    flip = (drawn - renders[0]) / residuals[0]
    np.testing.assert_allclose(np.abs(flip), 1.0, atol=1e-4)
    assert np.all(np.abs(flip - flip[..., :1]) < 1e-4)   # one sign for a pixel's three channels
    assert 0.3 < (flip[..., 0] > 0).mean() < 0.7


def test_views_are_told_apart_by_index_or_camera():
    from bumpfit._scene.scene import Camera
    a, b = Camera(origin=(0, 0, 4)), Camera(origin=(4, 0, 0))
    assert view_groups([0, 0, 1], None, 3) == [[0, 1], [2]]
    assert view_groups(None, [a, b, a], 3) == [[0, 2], [1]]
    assert view_groups(None, None, 3) == [[0, 1, 2]]


def _tiny_targets(T, noise, rng):
    from bumpfit._fit.targets import Targets
    from tests.test_fit import tiny_problem
    scene, lights, images, truth = tiny_problem(T)
    images = [(img + rng.normal(size=img.shape) * noise * img.mean()).astype(np.float32) for img in images]
    return Targets(scene=scene, lights=lights, images=images, angles=[0.0] * len(images), height_shape=truth.shape,
                   height_scale=0.01, normal_model="tangent", scheme="bilinear", true_height=truth, folder=None)


def test_bootstrap_spread_follows_the_targets_noise(T, rng):
    """Noise-free targets of the fit's own model leave (almost) nothing to resample; 5% noise
    a spread of its size, which the fit's own error against the truth confirms."""
    from bumpfit._fit.bootstrap import bootstrap
    from bumpfit._fit.config import FitConfig
    from bumpfit._fit.driver import fit
    cfg = FitConfig(iterations=300, schedule=((16, 32),), levels=3)
    out = {}
    for noise in (0.0, 0.05):
        t = _tiny_targets(T, noise, rng)
        result = fit(t.scene, t.lights, t.images, t.height_scale, cfg, truth=t.true_height, T=T, progress=False)
        b = bootstrap(t, cfg, result, 2, progress=False, T=T).summary()
        assert b["draws"] == 2
        assert all(np.isfinite(d["height_rel_rmse"]) and np.isfinite(d["normal_mae_deg"]) for d in b["per_draw"])
        out[noise] = (b, result.metrics)
    (clean, _), (noisy, m_noisy) = out[0.0], out[0.05]
    assert noisy["height_rel_rmse"] > 5 * clean["height_rel_rmse"], (clean, noisy)
    assert noisy["normal_mae_deg"] > 5 * clean["normal_mae_deg"], (clean, noisy)
    # the spread is the size of what the noise did to the fit (within a factor of 3 either way)
    assert m_noisy["normal_mae_deg"] / 3 < noisy["normal_mae_deg"] < 3 * m_noisy["normal_mae_deg"], (m_noisy, noisy)


@pytest.fixture(scope="module")
def targets_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("boot") / "targets"
    assert main(["render", "scenes/orange.xml", "--lights", "3", "--out", str(out), "--res", "32", "32",
                 "--spp", "1", "--no-progress"]) == 0
    return out


def test_fit_cli_bootstrap_writes_its_spread(targets_folder, tmp_path, capsys):
    out = tmp_path / "fit"
    assert main(["fit", "--targets", str(targets_folder), "--out", str(out), "--iterations", "20", "--schedule",
                 "16x32", "--no-progress", "--bootstrap", "1"]) == 0
    b = json.loads((out / "metrics.json").read_text())["bootstrap"]
    assert b["draws"] == 1 and len(b["per_draw"]) == 1
    std = read_exr(out / "height_noise_std.exr")
    assert std.shape == (16, 32) and np.all(np.isfinite(std))
    assert "the noise alone" in capsys.readouterr().out
    from bumpfit._base.files import read_image
    assert read_image(out / "report.png").shape[-1] in (3, 4)     # redrawn with the spread's panel


def test_bootstrap_of_one_image_a_view_is_a_one_line_error(tmp_path, capsys):
    one = tmp_path / "one"
    assert main(["render", "scenes/orange.xml", "--lights", "1", "--out", str(one), "--res", "16", "16",
                 "--spp", "1", "--no-progress"]) == 0
    out = tmp_path / "fit"
    assert main(["fit", "--targets", str(one), "--out", str(out), "--iterations", "5", "--bootstrap", "2"]) == 2
    from tests.helpers import one_line_error
    assert "at least two images" in one_line_error(capsys)
    assert not out.exists()                  # refused before anything was written
