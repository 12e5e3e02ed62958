"""Multi-view targets (a turntable plan): what the manifest records per image, that the fit
takes the union of the views, and the per-image camera's bad input as one-line errors."""

import json

import pytest

from bumpfit.cli import main
from helpers import one_line_error


@pytest.fixture(scope="module")
def turntable(tmp_path_factory):
    out = tmp_path_factory.mktemp("mv") / "targets"
    assert main(["render", "scenes/orange.xml", "--lights", "2", "--views", "3", "--rings=-20,30", "--out", str(out),
                 "--res", "32", "32"]) == 0
    return out


def test_turntable_manifest_has_a_camera_per_image(turntable):
    m = json.loads((turntable / "manifest.json").read_text())
    assert len(m["images"]) == 2 * 3 * 2
    cams = {json.dumps(e["camera"], sort_keys=True) for e in m["images"]}
    assert len(cams) == 6                                     # rings x views, each shared by its lights
    assert {e["view"] for e in m["images"]} == set(range(6))


def test_fit_over_views_observes_more_than_one_view(turntable, tmp_path):
    m = json.loads((turntable / "manifest.json").read_text())
    single = tmp_path / "single"
    single.mkdir()
    one = dict(m, images=[e for e in m["images"] if e["view"] == 0])
    for e in one["images"]:
        (single / e["file"]).write_bytes((turntable / e["file"]).read_bytes())
    (single / m["true_height"]).write_bytes((turntable / m["true_height"]).read_bytes())
    (single / "manifest.json").write_text(json.dumps(one))
    fits = {}
    for name, folder in (("all", turntable), ("one", single)):
        out = tmp_path / f"fit-{name}"
        assert main(["fit", "--targets", str(folder), "--out", str(out), "--iterations", "5", "--no-progress"]) == 0
        fits[name] = json.loads((out / "metrics.json").read_text())
        assert (out / "report.png").exists()
    assert fits["all"]["views"] == 6 and fits["one"]["views"] == 1
    assert fits["all"]["observed_fraction"] > 2 * fits["one"]["observed_fraction"]
    assert [b["band_deg"] for b in fits["all"]["latitude_bands"]][0] == "90 to 70"
    assert "polar_caps" in fits["all"]


def _broken(turntable, tmp_path, change):
    folder = tmp_path / "broken"
    folder.mkdir()
    m = json.loads((turntable / "manifest.json").read_text())
    for e in m["images"]:
        (folder / e["file"]).write_bytes((turntable / e["file"]).read_bytes())
    change(m["images"][3]["camera"])
    (folder / "manifest.json").write_text(json.dumps(m))
    return folder


@pytest.mark.parametrize("change, message", [
    (lambda c: c.update(origin=c["target"]), "degenerate"),
    (lambda c: c.update(up=[c["target"][i] - c["origin"][i] for i in range(3)]), "degenerate"),
    (lambda c: c.update(width=c["width"] * 2), "camera is 64 x 32 but"),
])
def test_bad_per_image_camera_is_a_one_line_error(turntable, tmp_path, capsys, change, message):
    folder = _broken(turntable, tmp_path, change)
    out = tmp_path / "fit"
    assert main(["fit", "--targets", str(folder), "--out", str(out), "--iterations", "2", "--no-progress"]) == 2
    assert message in one_line_error(capsys)
    assert not out.exists()
