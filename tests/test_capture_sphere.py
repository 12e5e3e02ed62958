"""`bumpfit fit --capture DIR --surface sphere` on small captures made here (Mitsuba's own BSDFs
through bumpfit._study.capture_synth; nothing read from ../shared): the circle fit, the view
axis on the map's equator, recovery of a smooth and a bumpy ball, the outputs, resume after
Ctrl-C, and bad input (a mask that is not a disc or is empty, fewer than 3 lights, a sphere
that leaves the image) as one-line errors with exit status 2 and nothing written."""

import json

import numpy as np
import pytest

from bumpfit._base.errors import BumpfitError
from bumpfit._base.files import read_exr, read_image, write_png16
from bumpfit.cli import main


def disc(shape, cx, cy, r):
    y, x = np.mgrid[0:shape[0], 0:shape[1]]
    return (x + 0.5 - cx) ** 2 + (y + 0.5 - cy) ** 2 < r ** 2


def make_ball(folder, ball="smooth", size=64, radius=26.0, centre=(32.3, 31.6), lights=12, spp=4):
    from bumpfit._study.capture_synth import BALLS, Framing, grid_lights, write_capture
    spec = BALLS[ball] if isinstance(ball, str) else ball
    L, E = grid_lights(lights)
    framing = Framing(width=size, height=size, centre=centre, radius=radius, spp=spp)
    write_capture(folder, spec, framing, L, E)
    return folder


@pytest.fixture(scope="module")
def smooth_capture(tmp_path_factory):
    return make_ball(tmp_path_factory.mktemp("smooth") / "cap")


def fit_capture(cap, out, *extra):
    return main(["fit", "--capture", str(cap), "--out", str(out), "--no-progress", *extra])


# --- geometry ---------------------------------------------------------------------------------

def test_view_axis_sits_on_the_equator_of_the_default_sphere():
    from bumpfit._fit.capture_sphere import view_axis_uv
    from bumpfit._scene.geometry import Sphere
    (u, v), from_pole = view_axis_uv(Sphere())
    assert (u, v) == pytest.approx((0.5, 0.5)) and from_pole == pytest.approx(90.0)
    (_, _), from_pole = view_axis_uv(Sphere(pole=(0.0, 0.0, 1.0), seam=(1.0, 0.0, 0.0)))
    assert from_pole == pytest.approx(0.0)          # the check would catch a pole on the view axis


# the set of circles that digitise to a small disc is larger: measured worst errors 0.10 px at
# r = 12 and 0.011 px at r = 40 over 20 random centres
@pytest.mark.parametrize("radius,tol", [(12.0, 0.15), (40.0, 0.02)])
def test_circle_fit_finds_digitised_discs(radius, tol):
    from bumpfit._capture.circle import circle_through, edge_points, fit_circle
    rng = np.random.default_rng(int(radius))
    for _ in range(5):
        cx, cy = rng.uniform(45, 46, 2)
        mask = disc((100, 110), cx, cy, radius)
        c = fit_circle(mask)
        assert c.method == "digital-disc"
        assert abs(c.cx - cx) < tol and abs(c.cy - cy) < tol and abs(c.r - radius) < tol, c
        ls = circle_through(edge_points(mask))       # the least-squares fit: within 0.1 px, RMS about 0.23 px
        assert abs(ls.cx - cx) < 0.1 and abs(ls.r - radius) < 0.1 and 0.1 < ls.rms_px < 0.35, ls
    # a one-pixel notch in the edge: no disc digitises to it, so least squares is kept
    last = mask.shape[1] - 1 - np.argmax(mask[:, ::-1], axis=1)
    i = next(i for i in range(1, len(last) - 1) if mask[i].any() and last[i - 1] >= last[i] <= last[i + 1])
    mask[i, last[i]] = False
    assert fit_circle(mask).method == "least-squares"


def test_circle_fit_keeps_a_disc_cut_by_nothing_and_refuses_shapes():
    from bumpfit._capture.circle import fit_circle
    with pytest.raises(BumpfitError, match="not a disc"):
        fit_circle(np.pad(np.ones((40, 40), bool), 20))                      # a square
    y, x = np.mgrid[0:100, 0:100]
    with pytest.raises(BumpfitError, match="not a disc"):
        fit_circle(((x - 50) / 40) ** 2 + ((y - 50) / 25) ** 2 < 1)         # an ellipse
    with pytest.raises(BumpfitError, match="leaves the image"):
        fit_circle(disc((100, 100), 20.0, 50.0, 30.0))                       # cut by the left border
    with pytest.raises(BumpfitError, match="selects no pixel"):
        fit_circle(np.zeros((10, 10), bool))


def test_camera_pixels_land_on_the_circle(T):
    """The fit's orthographic camera on a crop: pixel centres hit the unit sphere exactly where
    the circle says (the mapping the synthetic captures and the fit share)."""
    from bumpfit._capture.circle import Circle
    from bumpfit._fit.capture_sphere import crop_around, sphere_camera
    from bumpfit._render.shader import trace
    from bumpfit._scene.geometry import Sphere
    from bumpfit._scene.scene import Scene
    circle = Circle(cx=40.7, cy=33.2, r=21.5)
    crop = crop_around(circle, (70, 90))
    hits = trace(Scene(surface=Sphere(), height=None, camera=sphere_camera(circle, crop)), T)
    hit = np.array(hits.hit, bool).reshape(crop.height, crop.width)
    expected = crop.take(disc((70, 90), circle.cx, circle.cy, circle.r))
    assert (hit != expected).sum() <= 2          # float32 ties on the rim at most


# --- recovery and outputs ----------------------------------------------------------------------

def test_smooth_ball_recovered_with_outputs(smooth_capture, tmp_path, capsys):
    out = tmp_path / "fit"
    # a 26 px ball wants small height steps (measured at 150 iterations: 0.25 deg with
    # --height-scale 0.002, 1.09 with the default 0.02; docs/captures.md)
    assert fit_capture(smooth_capture, out, "--iterations", "150", "--height-scale", "0.002") == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["normal_mae_deg"] < 0.35, m                    # Mitsuba's diffuse ball, 12 lights, 64 x 64
    assert m["circle_method"] == "digital-disc" and abs(m["circle_r"] - 26.0) < 0.02
    assert m["lights"] == 12 and m["view_axis_uv"] == [0.5, 0.5]
    assert np.allclose(m["fitted_albedo_mean_observed"], (0.75, 0.55, 0.35), rtol=0.02), m
    normals = read_exr(out / "normals.exr")
    mask = read_image(smooth_capture / "mask.png") > 0.5
    assert normals.shape == (64, 64, 3) and np.all(np.isfinite(normals))
    assert np.allclose(np.linalg.norm(normals[mask], axis=-1), 1, atol=1e-4)
    assert np.all(normals[~mask] == 0)
    for name in ("height.exr", "normals.png", "albedo.exr", "report.png", "log.csv", "observed.png", "fit_001.exr"):
        assert (out / name).is_file(), name
    assert "normal_mae_deg" in capsys.readouterr().out
    assert fit_capture(smooth_capture, out, "--iterations", "5") == 2        # no overwrite without --force
    assert "exists" in capsys.readouterr().err


def test_a_wrong_circle_costs_accuracy(smooth_capture):
    """The circle matters: the same fit on a circle 1 px too large errs several times more."""
    from bumpfit._base.backend import array_namespace
    from bumpfit._capture.circle import fit_circle
    from bumpfit._capture.diligent import load_diligent
    from bumpfit._fit.capture_sphere import fit_sphere_capture
    from bumpfit._fit.config import FitConfig
    from dataclasses import replace
    data = load_diligent(smooth_capture, progress=False)
    cfg = FitConfig(schedule=((32, 64),), iterations=150, fit_albedo="texel", checkpoint_every=0)
    good = fit_circle(data.mask)
    errs = [fit_sphere_capture(data, cfg, 0.002, circle=c, progress=False, T=array_namespace()).metrics["normal_mae_deg"]
            for c in (good, replace(good, r=good.r + 1.0))]
    assert errs[1] > 3 * errs[0], errs


@pytest.mark.slow
def test_bumpy_ball_height_recovered(tmp_path):
    from bumpfit._study.capture_synth import Ball
    ball = Ball("bumpy", bump_depth=0.01, texels=(32, 64), pit_radius=0.2)
    cap = make_ball(tmp_path / "cap", ball, size=96, radius=40.0, centre=(48.4, 47.7), lights=20)
    out = tmp_path / "fit"
    assert fit_capture(cap, out, "--iterations", "600", "--texels", "32x64") == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["height_rel_rmse"] < 0.2 and m["normal_mae_deg"] < 1.0, m


def test_ctrl_c_then_resume(smooth_capture, tmp_path, capsys, monkeypatch):
    import drjit.opt
    real_step = drjit.opt.Adam.step
    calls = {"n": 0}

    def interrupted(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 25:
            raise KeyboardInterrupt
        return real_step(self, *a, **k)
    out = tmp_path / "fit"
    args = ("--iterations", "40", "--checkpoint-every", "10", "--height-scale", "0.002")
    monkeypatch.setattr(drjit.opt.Adam, "step", interrupted)
    assert fit_capture(smooth_capture, out, *args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--resume" in err[0], err
    assert (out / "checkpoint.npz").is_file() and not (out / "metrics.json").exists()
    monkeypatch.setattr(drjit.opt.Adam, "step", real_step)
    assert fit_capture(smooth_capture, out, *args, "--resume") == 0
    log = (out / "log.csv").read_text().splitlines()
    assert len(log) == 41 and not (out / "checkpoint.npz").exists()      # header + 40 iterations, once each


# --- bad input ----------------------------------------------------------------------------------

def with_mask(mask):
    def f(folder):
        write_png16(folder / "mask.png", mask.astype(float))
    return f


def keep_lights(n):
    def f(folder):
        names = (folder / "filenames.txt").read_text().split()[:n]
        (folder / "filenames.txt").write_text("\n".join(names) + "\n")
        for table in ("light_directions.txt", "light_intensities.txt"):
            rows = (folder / table).read_text().splitlines()[:n]
            (folder / table).write_text("\n".join(rows) + "\n")
    return f


@pytest.mark.parametrize("breaker,message", [
    (with_mask(np.pad(np.ones((30, 30), bool), 17)), "not a disc"),
    (with_mask(np.zeros((64, 64), bool)), "selects no pixel"),
    (keep_lights(2), "at least 3"),
    (with_mask(disc((64, 64), 10.0, 32.0, 24.0)), "leaves the image"),
])
def test_bad_captures_are_one_line_errors(smooth_capture, tmp_path, capsys, breaker, message):
    import shutil
    cap = tmp_path / "cap"
    shutil.copytree(smooth_capture, cap)
    breaker(cap)
    out = tmp_path / "out"
    assert fit_capture(cap, out, "--iterations", "5") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and err[0].startswith("bumpfit: error:"), err
    assert not out.exists()                               # nothing written


def test_a_sphere_leaving_the_image_in_the_pixels_too(tmp_path, capsys):
    """A ball rendered half off the frame (its mask cut by the border) is refused."""
    cap = make_ball(tmp_path / "cap", centre=(12.0, 32.0), lights=4)
    out = tmp_path / "out"
    assert fit_capture(cap, out) == 2
    assert "leaves the image" in capsys.readouterr().err
    assert not out.exists()
