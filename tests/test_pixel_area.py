"""The pixel-area correction: centre samples turned into a pixel's area mean to second order."""

from dataclasses import replace

import numpy as np

from bumpfit._fit.config import FitConfig
from bumpfit._fit.shader_problem import ShaderProblem, area_corrected, lane_neighbours
from bumpfit._render.shader import render, to_numpy
from bumpfit._scene.height import HeightField
from test_fit import tiny_problem


def test_the_correction_is_exact_for_a_quadratic_and_leaves_missing_neighbours_out(T):
    W, H = 7, 6
    mask = np.zeros((H, W), bool)
    mask[1:5, 1:6] = True
    pixels = np.flatnonzero(mask)
    x, y = pixels % W + 0.5, pixels // W + 0.5
    f = 0.3 * x * x + 0.2 * y * y + x * y           # area mean over a unit pixel: f + (0.3 + 0.2) / 12
    out = np.array(area_corrected(T.Float(f), lane_neighbours(pixels, W, H, T), 1.0 / 24.0))
    rows, cols = pixels // W, pixels % W
    interior = (rows > 1) & (rows < 4) & (cols > 1) & (cols < 5)
    assert np.allclose(out[interior], f[interior] + 0.5 / 12.0, rtol=1e-5)
    # a lane on the mask's edge lacks a neighbour, which then adds nothing to the Laplacian
    value = dict(zip(pixels.tolist(), f))
    expected = [v + sum(value[q] - v for q in (p - 1, p + 1, p - W, p + W) if q in value) / 24.0
                for p, v in zip(pixels.tolist(), f)]
    assert np.allclose(out, expected, rtol=1e-5)


def test_corrected_centres_explain_area_averaged_targets_better(T):
    scene, lights, _, truth = tiny_problem(T, texels=(16, 32), image=48, lights=4, ks=0.3)
    true_scene = replace(scene, height=HeightField(truth / 0.01, scale=0.01, wrap_u=True, T=T))
    # the targets average each pixel's area (8 x 8 samples), as a camera's pixels do
    targets = [to_numpy(i, scene.camera) for i in render(true_scene, lights=lights, T=T, supersample=8)]
    losses = {}
    for mode in ("centre", "corrected"):
        cfg = FitConfig(schedule=((16, 32),), smoothness=0.0, pixel_area=mode)
        problem = ShaderProblem(scene, lights, targets, 0.01, cfg, T)
        losses[mode] = problem.value_and_grad((truth / 0.01).ravel(), (16, 32))[0]
    # (texels of 3-4 pixels: their bilinear slopes jump at texel edges, beyond a Taylor series)
    assert losses["corrected"] < 0.9 * losses["centre"], losses


def test_the_fits_sub_sample_lanes_average_as_the_renderer_does(T):
    """The loss's lanes hold a pixel's sub-samples side by side and average them by block sums:
    the result must be the renderer's own supersampled pixel, sub-sample for sub-sample."""
    scene, lights, _, truth = tiny_problem(T, texels=(16, 32), image=32, lights=2, ks=0.3)
    true_scene = replace(scene, height=HeightField(truth / 0.01, scale=0.01, wrap_u=True, T=T))
    rendered = [to_numpy(i, scene.camera) for i in render(true_scene, lights=lights, T=T, supersample=3)]
    cfg = FitConfig(schedule=((16, 32),), supersample=3)
    problem = ShaderProblem(scene, lights, rendered, 0.01, cfg, T)
    view = problem.views[0]
    lanes = problem.pixel_radiance(view, replace(view.scene, height=true_scene.height))
    for img, lane in zip(rendered, lanes):
        ours = np.stack([np.array(c) for c in lane], -1)
        assert ours.shape == (view.samples.surface_pixels, 3)
        assert np.allclose(ours, img.reshape(-1, 3)[view.samples.pixels], rtol=1e-5, atol=1e-7)
