"""`bumpfit bench --quick`: the report's structure (every section present, finite numbers, the
plots written); timings themselves are benchmarks, never asserted."""

import json
import math

import pytest

from bumpfit.cli import main


@pytest.mark.slow
def test_bench_quick_structure(tmp_path, capsys):
    out = tmp_path / "b"
    assert main(["bench", "--quick", "--out", str(out), "--no-progress"]) == 0
    for name in ("bench.json", "bench.md", "forward.csv", "normal_models.csv", "scaling.csv", "fit.csv",
                 "forward_pareto.png", "pareto.png", "scaling.png"):
        assert (out / name).is_file(), name
    res = json.loads((out / "bench.json").read_text())
    for key in ("forward", "normal_models", "fit_curves", "fit_summary", "ratios", "scaling", "scaling_exponents",
                "ceiling", "throughput", "machine", "date"):
        assert key in res, key
    assert {r["method"] for r in res["forward"]} == {"shader", "mitsuba plugin (tangent)", "mitsuba bumpmap"}
    for r in res["forward"] + res["scaling"]:
        assert r["first_call_s"] >= 0 and r["median_s"] > 0 and math.isfinite(r["median_s"])
    assert any(name.startswith("peer: Mitsuba recipe") for name in res["fit_summary"])
    assert any(name.startswith("peer: photometric stereo") for name in res["fit_summary"])
    assert set(res["scaling_exponents"]) == {"pixels", "lights", "texels"}
    assert 0 < res["throughput"]["fraction_of_fma_peak_forward"] < 1
    assert "height error ratio" in (out / "bench.md").read_text()
