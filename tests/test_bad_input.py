"""Bad input through the CLI: one clear line on stderr, exit status 2, no traceback, and nothing
that existed before is changed."""

import errno
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from bumpfit._base.files import read_exr, write_exr
from bumpfit.cli import main
from helpers import one_line_error


@pytest.fixture(scope="module")
def good_targets(tmp_path_factory):
    out = tmp_path_factory.mktemp("good") / "targets"
    assert main(["render", "scenes/orange.xml", "--lights", "3", "--out", str(out), "--res", "16", "16", "--spp", "1"]) == 0
    return out


def snapshot(*folders):
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for f in folders if Path(f).exists()
            for p in sorted(Path(f).rglob("*")) if p.is_file()}


def edit_manifest(folder, fn):
    m = json.loads((folder / "manifest.json").read_text())
    fn(m)
    (folder / "manifest.json").write_text(json.dumps(m))


def corrupt(name):
    def f(folder):
        (folder / name).write_bytes(b"\x76\x2f\x31\x01" + b"garbage" * 50)
    return f


def truncate(name):
    def f(folder):
        data = (folder / name).read_bytes()
        (folder / name).write_bytes(data[: len(data) // 3])
    return f


def with_pixels(value):
    def f(folder):
        img = read_exr(folder / "target_001.exr")
        img[3, 4, 1] = value
        write_exr(folder / "target_001.exr", img)
    return f


def two_channels(folder):
    img = read_exr(folder / "target_000.exr")
    write_exr(folder / "target_000.exr", img[..., :2])


def other_size(folder):
    write_exr(folder / "target_002.exr", np.zeros((8, 12, 3), np.float32))


def light(key, value):
    return lambda folder: edit_manifest(folder, lambda m: m["images"][0]["light"].__setitem__(key, value))


def png_target(folder):
    (folder / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
    edit_manifest(folder, lambda m: m["images"][0].__setitem__("file", "bad.png"))


TARGET_CASES = {
    "manifest missing": (lambda f: (f / "manifest.json").unlink(), "has no manifest.json"),
    "manifest malformed": (lambda f: (f / "manifest.json").write_text("{not json"), "not valid JSON"),
    "manifest without images": (lambda f: edit_manifest(f, lambda m: m.__setitem__("images", [])), "non-empty 'images'"),
    "manifest names an absent image": (lambda f: edit_manifest(f, lambda m: m["images"][1].__setitem__("file", "nope.exr")), "no such image"),
    "truncated EXR": (truncate("target_000.exr"), "cannot read EXR"),
    "corrupt EXR": (corrupt("target_001.exr"), "cannot read EXR"),
    "corrupt PNG": (png_target, "cannot read image"),
    "two-channel EXR": (two_channels, "expected an RGB image"),
    "NaN pixel": (with_pixels(np.nan), "NaN or Inf"),
    "Inf pixel": (with_pixels(np.inf), "NaN or Inf"),
    "images of different sizes": (other_size, "but"),
    "negative light intensity": (light("intensity", [-1.0, 1.0, 1.0]), "must be positive"),
    "zero light intensity": (light("intensity", [0.0, 0.0, 0.0]), "must be positive"),
    "unknown light type": (light("type", "spot"), "light type"),
    "light position of the wrong length": (light("position", [1.0, 2.0]), "3 finite numbers"),
    "scene without a camera": (lambda f: edit_manifest(f, lambda m: m["scene"].pop("camera")), "incomplete or malformed"),
    "unknown surface type": (lambda f: edit_manifest(f, lambda m: m["scene"]["surface"].__setitem__("type", "torus")), "unknown surface"),
    "true height file missing": (lambda f: (f / "height_true.exr").unlink(), "no such image"),
    "bad height shape": (lambda f: edit_manifest(f, lambda m: m["height"].__setitem__("shape", [0, 4])), "height shape"),
}


@pytest.mark.parametrize("case", sorted(TARGET_CASES))
def test_bad_targets(case, good_targets, tmp_path, capsys):
    folder = tmp_path / "targets"
    shutil.copytree(good_targets, folder)
    breaker, message = TARGET_CASES[case]
    breaker(folder)
    before = snapshot(folder)
    assert main(["fit", "--targets", str(folder), "--out", str(tmp_path / "out"), "--iterations", "3"]) == 2
    assert message in one_line_error(capsys)
    assert snapshot(folder) == before


def test_missing_targets_folder(tmp_path, capsys):
    assert main(["fit", "--targets", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "no such targets folder" in one_line_error(capsys)


def test_output_folder_that_exists_is_not_overwritten(good_targets, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    before = snapshot(out)
    assert main(["fit", "--targets", str(good_targets), "--out", str(out)]) == 2
    assert "--force" in one_line_error(capsys) and snapshot(out) == before


def test_output_folder_that_cannot_be_created(good_targets, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["fit", "--targets", str(good_targets), "--out", str(blocker / "sub")]) == 2
    assert "cannot create" in one_line_error(capsys)


def test_resume_without_a_checkpoint(good_targets, tmp_path, capsys):
    (tmp_path / "o").mkdir()
    assert main(["fit", "--targets", str(good_targets), "--out", str(tmp_path / "o"), "--resume"]) == 2
    assert "checkpoint" in one_line_error(capsys)


@pytest.mark.parametrize("argv", [["fit", "--targets", "x", "--out", "y", "--normal-model", "blinn"],
                                  ["fit", "--targets", "x", "--out", "y", "--backend", "optix"],
                                  ["fit", "--targets", "x", "--out", "y", "--optimizer", "sgd"],
                                  ["fit", "--targets", "x", "--out", "y", "--iterations", "-3"],
                                  ["fit", "--targets", "x", "--out", "y", "--subset-stride", "0"],
                                  ["demo", "--quick", "--out", "y", "--spp", "0"],
                                  ["render", "scenes/orange.xml", "--out", "a.exr", "--normal-model", "phong"]])
def test_unknown_names_are_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice" in err or "must be at least" in err
    assert "Traceback" not in err


def test_bad_schedule(good_targets, tmp_path, capsys):
    assert main(["fit", "--targets", str(good_targets), "--out", str(tmp_path / "o"), "--schedule", "8xq"]) == 2
    assert "schedule" in one_line_error(capsys)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("delta", ["0", "-0.1"])
def test_bad_huber_knee(delta, good_targets, tmp_path, capsys):
    assert main(["fit", "--targets", str(good_targets), "--out", str(tmp_path / "o"), "--loss", "huber",
                 "--huber-delta", delta]) == 2
    assert "huber" in one_line_error(capsys)
    assert not (tmp_path / "o").exists()


def test_demo_with_a_shared_weight_out_of_range(tmp_path, capsys):
    assert main(["demo", "--quick", "--out", str(tmp_path / "d"), "--shared-weight", "-0.5"]) == 2
    assert "shared-weight" in one_line_error(capsys)
    assert not (tmp_path / "d").exists()


def test_demo_with_a_missing_envmap(tmp_path, capsys):
    assert main(["demo", "--quick", "--out", str(tmp_path / "d"), "--envmap", str(tmp_path / "none.exr")]) == 2
    assert "no such image" in one_line_error(capsys)


def test_a_disk_that_fills_up_mid_write(tmp_path, capsys, monkeypatch):
    """The EXR writer fails half-way with ENOSPC: the old file survives untouched and no
    partial file is left, under the final name or any other."""
    import OpenEXR
    out = tmp_path / "img.exr"
    out.write_bytes(b"the user's earlier render")

    class FullDisk:
        def __init__(self, *a, **k):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

        def write(self, path):
            Path(path).write_bytes(b"half an image")
            raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(OpenEXR, "File", FullDisk)
    assert main(["render", "scenes/polygon.xml", "--out", str(out), "--res", "8", "8", "--force"]) == 2
    assert "No space left on device" in one_line_error(capsys)
    assert out.read_bytes() == b"the user's earlier render"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["img.exr"]


def test_sixteen_bit_png_targets_are_read_at_full_depth(good_targets, tmp_path):
    from bumpfit._base.files import write_png16
    folder = tmp_path / "targets"
    shutil.copytree(good_targets, folder)
    img = np.clip(read_exr(folder / "target_000.exr"), 0, 1)
    write_png16(folder / "t0.png", img)
    edit_manifest(folder, lambda m: m["images"][0].__setitem__("file", "t0.png"))
    from bumpfit._fit.targets import load_targets
    loaded = load_targets(folder).images[0]
    assert np.abs(loaded - img).max() <= 0.5 / 65535 + 1e-7      # 16 bits kept, not 8
