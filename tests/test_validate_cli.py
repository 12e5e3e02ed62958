"""`bumpfit validate-normals --quick`: the report's structure (not its timings)."""

import csv
import json

from bumpfit.cli import main


def test_validate_normals_quick(tmp_path, capsys):
    out = tmp_path / "v"
    assert main(["validate-normals", "--quick", "--out", str(out)]) == 0
    for name in ("normal_error.csv", "schemes.csv", "cubemap.csv", "timing.csv", "normal_error.png", "summary.json"):
        assert (out / name).is_file(), name
    s = json.loads((out / "summary.json").read_text())
    t = s["models"]["tangent"]
    assert abs(t["fitted_amplitude_exponent"] - 2) < 0.05           # second order, as derived
    assert abs(s["models"]["lecture"]["fitted_amplitude_exponent"] - 1) < 0.05
    assert s["law_check"]["tangent_worst_relative_deviation_float32"] < 0.1       # the 10%
    assert s["law_check"]["polygon_tangent_vs_exact_max_deg"]["float64"] < 1e-9
    assert s["auto"]["max_error_deg"] <= s["auto"]["tolerance_deg"]
    with open(out / "normal_error.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["model"] for r in rows} >= {"tangent", "lecture", "auto->tangent", "auto->exact"}
    assert "exponent" in capsys.readouterr().out
