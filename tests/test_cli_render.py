"""`bumpfit render` on every shipped scene with both backends, and its refusals."""

from pathlib import Path

import numpy as np
import pytest

from bumpfit._base.files import read_exr, read_image
from bumpfit.cli import main

SCENES = sorted(str(p) for p in Path("scenes").glob("*.xml"))


def test_scenes_are_shipped():
    assert {Path(s).stem for s in SCENES} >= {"orange", "polygon", "sphere_env"}


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("backend", ["shader", "mitsuba"])
def test_render_every_scene(tmp_path, scene, backend, capsys):
    out = tmp_path / "img.exr"
    rc = main(["render", scene, "--out", str(out), "--backend", backend, "--res", "40", "32", "--spp", "4",
               "--light-angle", "-20"] if "sphere_env" not in scene else
              ["render", scene, "--out", str(out), "--backend", backend, "--res", "40", "32", "--spp", "4"])
    assert rc == 0, capsys.readouterr().err
    img = read_exr(out)
    assert img.shape == (32, 40, 3) and np.all(np.isfinite(img)) and img.max() > 0
    png = read_image(out.with_suffix(".png"))
    assert png.shape == (32, 40, 3)
    assert "wrote" in capsys.readouterr().out


def test_lecture_model_and_cube_map_normalization_render(tmp_path):
    out = tmp_path / "a.exr"
    assert main(["render", "scenes/orange.xml", "--out", str(out), "--res", "32", "32",
                 "--normal-model", "lecture", "--normalization", "cubemap:64"]) == 0
    assert np.all(np.isfinite(read_exr(out)))


def _err(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0]
    return err[0]


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "img.exr"
    out.write_bytes(b"precious")
    assert main(["render", "scenes/polygon.xml", "--out", str(out), "--res", "8", "8"]) == 2
    assert "--force" in _err(capsys) and out.read_bytes() == b"precious"
    assert main(["render", "scenes/polygon.xml", "--out", str(out), "--res", "8", "8", "--force"]) == 0


@pytest.mark.parametrize("args,message", [
    (["render", "nope.xml", "--out", "{tmp}/a.exr"], "no such scene"),
    (["render", "scenes/orange.xml", "--out", "{tmp}/a.png"], ".exr"),
    (["render", "scenes/orange.xml", "--out", "{tmp}/missing/a.exr"], "does not exist"),
    (["render", "scenes/orange.xml", "--out", "{tmp}/a.exr", "--normalization", "cubemap:x"], "normalization"),
    (["render", "scenes/orange.xml", "--out", "{tmp}/a.exr", "--normal-model", "mitsuba"], "mitsuba"),
    (["render", "scenes/sphere_env.xml", "--out", "{tmp}/a.exr", "--light-angle", "10"], "no light"),
])
def test_bad_input_is_one_line_and_status_2(tmp_path, capsys, args, message):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    assert main(args) == 2
    assert message in _err(capsys)


def test_malformed_scene_xml(tmp_path, capsys):
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene><shape type='sphere'>")
    assert main(["render", str(bad), "--out", str(tmp_path / "a.exr")]) == 2
    assert "not valid XML" in _err(capsys)


@pytest.mark.parametrize("argv", [["render"], ["render", "scenes/orange.xml", "--out", "a.exr", "--spp", "0"],
                                  ["render", "scenes/orange.xml", "--out", "a.exr", "--backend", "vulkan"],
                                  ["render", "scenes/orange.xml", "--out", "a.exr", "--light-angle", "nan"]])
def test_argument_errors_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert "Traceback" not in capsys.readouterr().err


def test_default_environment_file_matches_the_code():
    """scenes/default_env.exr is a cache of default_environment(): it must not drift."""
    from bumpfit._scene.environment import default_environment
    assert np.allclose(read_exr("scenes/default_env.exr"), default_environment(64, 128), atol=1e-6)


def test_mitsuba_stratified_sampler_renders_with_less_noise(tmp_path):
    """--sampler reaches Mitsuba: two seeds of a stratified (multijitter) render of the sky-lit
    sphere differ less than two seeds of independent sampling at the same spp."""
    spread = {}
    for sampler in ("independent", "multijitter"):
        imgs = []
        for seed in (1, 2):
            out = tmp_path / f"{sampler}{seed}.exr"
            assert main(["render", "scenes/sphere_env.xml", "--out", str(out), "--backend", "mitsuba", "--res", "32", "32",
                         "--spp", "64", "--seed", str(seed), "--sampler", sampler]) == 0
            imgs.append(read_exr(out))
        assert np.all(np.isfinite(imgs[0]))
        spread[sampler] = np.abs(imgs[0] - imgs[1]).mean() / imgs[0].mean()
    assert spread["multijitter"] < 0.7 * spread["independent"]


def test_stratified_sample_counts_are_mitsubas_own(tmp_path, capfd):
    """A stratified sampler rounds spp up to its grid; the manifest records the count it took,
    and Mitsuba's warning about it does not reach the user."""
    import json
    out = tmp_path / "t"
    assert main(["render", "scenes/orange.xml", "--out", str(out), "--lights", "1", "--backend", "mitsuba", "--res", "24",
                 "24", "--spp", "128", "--sampler", "multijitter", "--no-progress"]) == 0
    assert json.loads((out / "manifest.json").read_text())["renderer"]["spp"] == 132      # 11 x 12
    captured = capfd.readouterr()
    assert "rounded" not in captured.out + captured.err
