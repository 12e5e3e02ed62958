"""`bumpfit render --lights`, `bumpfit fit` and `bumpfit demo --quick` end to end."""

import json

import numpy as np
import pytest

from bumpfit._base.files import read_exr, read_image
from bumpfit.cli import main


@pytest.fixture(scope="module")
def targets(tmp_path_factory):
    out = tmp_path_factory.mktemp("t") / "targets"
    assert main(["render", "scenes/orange.xml", "--lights", "6", "--out", str(out), "--res", "48", "48",
                 "--spp", "1"]) == 0
    return out


def test_render_lights_writes_a_targets_folder(targets):
    m = json.loads((targets / "manifest.json").read_text())
    assert len(m["images"]) == 6 and m["true_height"] == "height_true.exr"
    assert [e["angle_deg"] for e in m["images"]] == [0, 60, 120, 180, 240, 300]
    for e in m["images"]:
        assert read_exr(targets / e["file"]).shape == (48, 48, 3)


def test_fit_cli_writes_every_output(targets, tmp_path, capsys):
    out = tmp_path / "fit"
    assert main(["fit", "--targets", str(targets), "--out", str(out), "--iterations", "40"]) == 0
    names = {p.name for p in out.iterdir()}
    for n in ("height.exr", "normals.exr", "observed.png", "log.csv", "metrics.json", "fit_000.exr", "fit_005.png"):
        assert n in names
    assert "checkpoint.npz" not in names            # finished runs leave no checkpoint
    m = json.loads((out / "metrics.json").read_text())
    for k in ("height_rel_rmse", "normal_mae_deg", "observed_fraction", "final_loss", "iterations", "seconds",
              "optimizer", "backend"):
        assert k in m
    assert read_exr(out / "height.exr").shape == (128, 256)
    assert read_exr(out / "normals.exr").shape == (128, 256, 3)
    assert "height_rel_rmse" in capsys.readouterr().out
    # a second run into the same folder is refused, and nothing there changes
    before = (out / "metrics.json").read_bytes()
    assert main(["fit", "--targets", str(targets), "--out", str(out), "--iterations", "5"]) == 2
    assert (out / "metrics.json").read_bytes() == before


def test_fit_polish_runs_lbfgs_after_adam(targets, tmp_path):
    """--polish N: the last N of the iterations are L-BFGS steps on the height; every one is
    logged and the loss keeps falling past the switch."""
    out = tmp_path / "fit"
    assert main(["fit", "--targets", str(targets), "--out", str(out), "--iterations", "30", "--polish", "12",
                 "--schedule", "32x64", "--no-progress"]) == 0
    import csv
    with (out / "log.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    loss = np.array([float(r["loss"]) for r in rows])
    assert len(rows) == 30 and np.all(np.isfinite(loss))
    assert loss[-1] < loss[17]            # the polish improved on Adam's last step
    assert main(["fit", "--targets", str(targets), "--out", str(tmp_path / "bad"), "--iterations", "10",
                 "--polish", "10"]) == 2


def test_fit_polish_material_moves_the_lobe_with_the_height(targets, tmp_path):
    """--polish-material: the L-BFGS polish moves the specular lobe too; without it the lobe
    stays where Adam left it, so the two fits, alike up to the polish, part there."""
    runs = {}
    for name, extra in (("held", []), ("joint", ["--polish-material", "joint"])):
        out = tmp_path / name
        assert main(["fit", "--targets", str(targets), "--out", str(out), "--iterations", "30", "--polish", "12",
                     "--schedule", "32x64", "--fit-specular", "--no-progress", *extra]) == 0
        runs[name] = json.loads((out / "metrics.json").read_text())
    assert all(np.isfinite(m["final_loss"]) for m in runs.values())
    assert runs["joint"]["fitted_ks"] != runs["held"]["fitted_ks"]
    assert runs["joint"]["polish"] == {"iterations": 12, "material": "joint"}
    assert runs["held"]["polish"] == {"iterations": 12, "material": "held"}     # stated material: held
    assert runs["joint"]["final_loss"] <= 1.05 * runs["held"]["final_loss"]


def test_fit_scene_override(targets, tmp_path):
    out = tmp_path / "fit"
    assert main(["fit", "--targets", str(targets), "--out", str(out), "--iterations", "5",
                 "--scene", "scenes/orange.xml"]) == 0
    assert (out / "metrics.json").is_file()


def test_demo_with_an_envmap_file(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out), "--no-progress", "--envmap", "scenes/default_env.exr",
                 "--spp", "32", "--shared-weight", "0"]) == 0
    assert (out / "report.png").is_file()
    metrics = json.loads((out / "metrics.json").read_text())
    # the count Mitsuba's multijitter took: 32 rounds up to its 5 x 7 grid
    assert metrics["targets_renderer"]["spp"] == 35 and metrics["targets_renderer"]["sampler"] == "multijitter"
    assert metrics["shared_weight"] == 0.0


def test_demo_quick(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out), "--no-progress", "--seed", "3"]) == 0
    for n in ("report.png", "orange.gif", "orange.png", "height_true.exr", "height.exr", "normals.exr",
              "metrics.json", "log.csv"):
        assert (out / n).is_file(), n
    m = json.loads((out / "metrics.json").read_text())
    assert m["seed"] == 3 and m["height_rel_rmse"] is not None and np.isfinite(m["height_rel_rmse"])
    # the photographs are Mitsuba's, its own BSDF; the fit was not told the material
    assert "Mitsuba" in m["targets_renderer"]["renderer"] and "roughplastic" in m["targets_renderer"]["bsdf"]
    assert m["true_material"]["type"] == "roughplastic" and "albedo" in m["recovered_material"]
    assert len(m["recovered_material"]["falloff"]) > 2 and 0 < m["fitted_ggx_alpha"] < 1
    assert read_image(out / "report.png").shape[2] in (3, 4)
    gif = read_image(out / "orange.png")
    assert gif.shape[0] >= 384 and gif.shape[1] >= 3 * 384      # three 384^2 panels
    text = capsys.readouterr().out
    assert "wrote to" in text and "report.png" in text


def test_demo_picks_the_photographs_samples_from_the_rooms_noise(T, monkeypatch):
    """With no --spp the demo measures the room's noise on one shot and takes the fewest samples
    whose noise, falling as 1 / sqrt(spp), is under its target; the measurement itself is a
    relative noise that falls with the samples."""
    from dataclasses import replace
    from bumpfit._study import demo
    cfg = replace(demo.DemoConfig.quick(), spp=None)
    env, emitter, _, scene, shots = demo.demo_plan(cfg, 0, None, T)
    n16, n64 = (demo.room_noise(scene, shots[0], emitter, spp, cfg.sampler, T) for spp in (16, 64))
    assert 0 < n64 < n16 < 1
    for measured, expected in ((0.04, 64), (0.06, 256), (0.1, 256), (0.15, 1024), (0.5, 1024)):
        monkeypatch.setattr(demo, "room_noise", lambda *a, m=measured: m)
        spp, noise, why = demo.choose_spp(replace(cfg, noise_target=0.055), scene, shots, emitter, T)
        assert (spp, noise) == (expected, measured) and "noise" in why
        assert ("above" in why) == (measured == 0.5)        # 0.5 / sqrt(16) is still over the target
