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
    for key in ("forward", "normal_models", "fit_curves", "fit_summary", "ratios", "scaling", "scaling_exponents", "work_exponents",
                "ceiling", "throughput", "machine", "date"):
        assert key in res, key
    assert {r["method"] for r in res["forward"]} == {"shader", "mitsuba plugin (tangent)", "mitsuba bumpmap"}
    for r in res["forward"] + res["scaling"]:
        assert r["first_call_s"] >= 0 and r["median_s"] > 0 and math.isfinite(r["median_s"])
    assert any(name.startswith("peer: Mitsuba recipe") for name in res["fit_summary"])
    assert any(name.startswith("peer: photometric stereo") for name in res["fit_summary"])
    assert set(res["scaling_exponents"]) == set(res["work_exponents"]) == {"pixels", "lights", "texels"}
    assert 0 < res["throughput"]["fraction_of_fma_peak_forward"] < 1
    # the ceiling is the best of its independent-chain readings (one chain reads the fma's latency)
    ceiling = res["ceiling"]
    assert ceiling["fma_gflops"] == max(ceiling["by_chains"].values())
    assert str(ceiling["chains"]) in ceiling["by_chains"] and "1" in ceiling["by_chains"]
    assert "height error ratio" in (out / "bench.md").read_text()


def test_scaling_exponent_is_fitted_over_the_asked_range():
    """An iteration of fixed cost c plus b per light: the exponent over 4-32 lights must come from
    those sizes alone (the fixed cost weighs most at 1-2 lights and would pull it down)."""
    from bumpfit._study.bench import scaling_exponent
    xs = [1, 2, 4, 8, 16, 32]
    assert scaling_exponent(xs, [3.0 * x ** 0.9 for x in xs], 4) == pytest.approx(0.9, abs=1e-9)
    ts = [0.12 + 0.024 * x for x in xs]
    over_4_32 = math.log(ts[-1] / ts[2]) / math.log(8)
    e = scaling_exponent(xs, ts, 4)
    assert e > scaling_exponent(xs, ts, 1)
    assert e == pytest.approx(over_4_32, abs=0.03)
    assert scaling_exponent(xs, ts, 32) is None


def test_flops_are_counted_in_the_kernels_ir(T):
    """The ceiling's fraction rests on flops counted in Dr.Jit's own IR: a kernel of k dependent
    fmas and one multiply must count 2 k + 1 per lane, times its lanes."""
    import drjit as dr
    import numpy as np
    from bumpfit._study.bench import kernel_flops
    n, k = 4096, 7
    x = T.Float(np.linspace(0, 0.5, n).astype(np.float32))
    c = T.Float(np.full(n, 0.1, np.float32))
    dr.make_opaque(x, c)

    def run():
        y = T.Float(x)
        for _ in range(k):
            y = dr.fma(y, y, c)
        dr.eval(y * c)
    flops, seconds, launches = kernel_flops(run)
    assert launches == 1 and seconds >= 0
    assert flops == (2 * k + 1) * n


def test_iteration_work_is_affine_in_lanes_and_lights(T):
    """The work exponents rest on flops counted per kernel times its lanes: an iteration's flops
    must be affine in the loss's lanes (pixels) and in the lights, and the lights' intercept (the
    height's interpolation, the normal and their backward pass, done once a pixel and shared by
    every light) must outweigh one light's share: why the lights' work exponent stays below 1."""
    import numpy as np
    from bumpfit._study.bench import _iteration_problem, iteration_flops
    texels = (16, 32)
    lanes = [_iteration_problem(T, image, 2, texels)[0].views[0].samples.surface_pixels for image in (24, 32, 48)]
    by_pixels = [iteration_flops(T, image, 2, texels) for image in (24, 32, 48)]
    slope, intercept = np.polyfit(lanes, by_pixels, 1)
    assert slope > 0
    assert np.allclose(np.polyval([slope, intercept], lanes), by_pixels, rtol=1e-9)
    lights = (2, 3, 4)      # (one light has no shared residual to split off: another loss)
    by_lights = [iteration_flops(T, 32, k, texels) for k in lights]
    per_light, shared = np.polyfit(lights, by_lights, 1)
    assert np.allclose(np.polyval([per_light, shared], lights), by_lights, rtol=1e-9)
    assert shared > per_light > 0


def test_scaling_sizes_are_timed_in_turn():
    """The scaling exponents are ratios between sizes, so the sizes are timed interleaved (each
    round takes every size in turn), not one after another: a drifting machine then reads the
    same drift into every size. One median per size comes back."""
    from bumpfit._study.bench import interleaved_medians
    calls = []
    steps = [lambda k=k: calls.append(k) for k in range(3)]
    meds = interleaved_medians(steps, rounds=4, per_round=2)
    assert len(meds) == 3 and all(m >= 0 for m in meds)
    assert calls == [0, 0, 1, 1, 2, 2] * 4
