"""The pixel-area correction: centre samples turned into a pixel's area mean to second order."""

from dataclasses import replace

import numpy as np

from bumpfit._fit.config import FitConfig
from bumpfit._fit.shader_problem import (FOOTPRINT_GRID, ShaderProblem, area_corrected, footprint_grid,
                                        lane_neighbours, pixel_footprints)
from bumpfit._render.shader import render, to_numpy, trace
from bumpfit._scene.height import FootprintMean, HeightField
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
    for mode, s in (("centre", 1), ("corrected", 1), ("slopes", 1), ("slopes", 2), ("centre", 2)):
        cfg = FitConfig(schedule=((16, 32),), smoothness=0.0, pixel_area=mode, supersample=s)
        problem = ShaderProblem(scene, lights, targets, 0.01, cfg, T)
        losses[mode if s == 1 else f"{mode} {s}"] = problem.value_and_grad((truth / 0.01).ravel(), (16, 32))[0]
    # (texels of 3-4 pixels: their bilinear slopes jump at texel edges, beyond a Taylor series)
    assert losses["corrected"] < 0.9 * losses["centre"], losses
    # the mean slope over the footprint: second order in the jumps, which are what is left here
    assert losses["slopes"] < 0.5 * losses["centre"], losses
    # shaded at 2 x 2 sub-samples, each over its quarter: the shading's own curvature across the
    # pixel is sampled too, and the slopes' mean beats the sub-samples' centres
    assert losses["slopes 2"] < 0.5 * losses["slopes"], losses
    assert losses["slopes 2"] < 0.75 * losses["centre 2"], losses


def test_a_pixels_footprint_is_the_change_of_uv_to_its_neighbours(T):
    scene, _, _, _ = tiny_problem(T, texels=(16, 32), image=48, lights=1)
    W, H = scene.camera.width, scene.camera.height
    hits = trace(scene, T)
    hit = np.array(hits.hit, bool).reshape(H, W)
    u = np.array(hits.sp.uv.x, np.float64).reshape(H, W)
    v = np.array(hits.sp.uv.y, np.float64).reshape(H, W)
    # pixels well inside the disc, away from the u seam: central differences of the centres' uv
    inner = hit & np.roll(hit, 2, 0) & np.roll(hit, -2, 0) & np.roll(hit, 2, 1) & np.roll(hit, -2, 1)
    inner &= np.abs(u - 0.5) < 0.3
    rows, cols = np.nonzero(inner)
    dx, dy = pixel_footprints(scene, rows * W + cols, T)
    across = [(c[rows, cols + 1] - c[rows, cols - 1]) / 2 for c in (u, v)]
    down = [(c[rows + 1, cols] - c[rows - 1, cols]) / 2 for c in (u, v)]
    # the centres' differences span two pixels, the sub-samples' half of one: they differ by the
    # mapping's curvature, up to ~3% of the footprint's size towards the rim
    size = max(np.abs(w).max() for w in across + down)
    for got, want in zip((dx.x, dx.y, dy.x, dy.y), across + down):
        assert np.allclose(np.array(got), want, rtol=0.0, atol=0.05 * size)
    assert np.abs(np.array(dx.x)).max() > 0.5 * size and np.abs(np.array(dy.y)).max() > 0.5 * size


def test_the_footprint_mean_of_a_linear_height_is_its_centre_value(T):
    """A bilinear height that is linear in u and v has one slope everywhere: averaged over any
    footprint, (d, d_u, d_v) are those at the centre."""
    H, W = 8, 16
    v, u = np.meshgrid((np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W, indexing="ij")
    field = HeightField(0.3 * u + 0.7 * v, scale=0.5, wrap_u=False, T=T)
    uv = T.Array2(T.Float([0.4, 0.55]), T.Float([0.45, 0.6]))
    dx = T.Array2(T.Float([0.02, 0.01]), T.Float([0.005, 0.0]))
    dy = T.Array2(T.Float([0.0, -0.01]), T.Float([0.03, 0.02]))
    for got, want in zip(FootprintMean(field, dx, dy).eval(uv, "bilinear"), field.eval(uv, "bilinear")):
        assert np.allclose(np.array(got), np.array(want), rtol=1e-5, atol=1e-7)


def test_sub_samples_share_their_pixels_footprint(T):
    """With s x s sub-samples a pixel, each lane's footprint is its pixel's over s, and the grid
    of points the pixel reads in all stays FOOTPRINT_GRID a side."""
    scene, _, _, _ = tiny_problem(T, texels=(16, 32), image=32, lights=1)
    pixels = np.flatnonzero(np.array(trace(scene, T).hit, bool))[::7]
    whole = pixel_footprints(scene, pixels, T)
    for s in (2, 3):
        shared = pixel_footprints(scene, pixels, T, supersample=s)
        for got, want in zip((shared[0].x, shared[0].y, shared[1].x, shared[1].y),
                             (whole[0].x, whole[0].y, whole[1].x, whole[1].y)):
            assert np.allclose(np.array(got).reshape(-1, s * s), np.array(want)[:, None] / s, rtol=1e-6, atol=1e-9)
    assert [footprint_grid(s) for s in (1, 2, 3, 4, 8)] == [FOOTPRINT_GRID, 2, 2, 1, 1]
    FitConfig(pixel_area="slopes", supersample=2).validate()     # no longer refused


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
