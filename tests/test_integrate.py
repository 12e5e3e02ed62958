"""Height from normals over a mask (fit-ps's height.exr): exact on smooth surfaces, and a
near-grazing seam does not drag the rest of the surface."""

import numpy as np

from bumpfit._capture.integrate import height_normals, integrate_normals, interior
from bumpfit._scene.normals import angular_errors_deg


def test_smooth_surface_is_recovered_up_to_a_constant():
    y, x = np.mgrid[0:48, 0:64].astype(float)
    h = 0.02 * (x - 30) ** 2 / 4 - 0.015 * (y - 20) ** 2 / 4 + 0.3 * x
    mask = (x - 32) ** 2 / 30 ** 2 + (y - 24) ** 2 / 22 ** 2 < 1
    rec = integrate_normals(height_normals(h), mask)
    truth = np.where(mask, h - h[mask].mean(), 0)
    assert np.abs(rec - truth)[mask].max() < 0.05 * np.ptp(h[mask])
    assert np.all(rec[~mask] == 0) and abs(rec[mask].mean()) < 1e-9
    # the quadratic's central differences are exact: so must the recovered surface's slopes be
    err = angular_errors_deg(height_normals(rec), height_normals(h))
    inner = interior(mask)
    assert np.median(err[inner]) < 0.05 and err[inner].max() < 1.0


def test_grazing_seam_lets_the_height_jump():
    # two flat terraces joined by a near-vertical wall one pixel wide: the wall's slopes are huge
    # and unreliable; Frankot-Chellappa would spread them, the weighted solve keeps both flat
    H, W = 32, 40
    n = np.zeros((H, W, 3))
    n[..., 2] = 1.0
    n[:, 20] = (-np.sin(np.radians(89.5)), 0, np.cos(np.radians(89.5)))      # wall rising to the right
    n[:, 20] *= 1 + 0.2 * np.random.default_rng(0).standard_normal((H, 1))   # and noisy
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rec = integrate_normals(n, np.ones((H, W), bool))
    left, right = rec[:, :19], rec[:, 22:]
    assert np.ptp(left) < 1e-3 * (right.mean() - left.mean()) and np.ptp(right) < 1e-3 * (right.mean() - left.mean())
    assert right.mean() - left.mean() > 10
    assert np.isfinite(rec).all()
