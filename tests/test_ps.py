"""fit-ps on small synthetic captures made here in the DiLiGenT layout (tests never depend on
../shared/data): loading at 16 bits, recovery, robustness to sparse highlights, the shading
offset (a dark bias and ambient light), few lights, checkpoint and resume, bad folders."""

import json

import numpy as np
import pytest

from bumpfit._base.files import read_exr, write_png16
from bumpfit.cli import main


def make_capture(folder, highlights=False, k=20, size=40, seed=0, offset=0.0):
    """A sphere seen from +z under k directional lights: albedo max(max(n.l, 0) - offset, 0)
    (offset: a number, or an (size, size) array of per-pixel offsets), plus optional highlights."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    y, x = np.mgrid[0:size, 0:size]
    cx = (x - size / 2 + 0.5) / (size * 0.45)
    cy = -(y - size / 2 + 0.5) / (size * 0.45)
    r2 = cx ** 2 + cy ** 2
    mask = r2 < 0.9
    nz = np.sqrt(np.clip(1 - r2, 0, None))
    n = np.stack([cx, cy, nz], -1)
    n[~mask] = 0
    L = rng.normal(size=(k, 3))
    L[:, 2] = np.abs(L[:, 2]) + 1.0
    L /= np.linalg.norm(L, axis=1, keepdims=True)
    E = rng.uniform(0.8, 1.2, (k, 3))
    albedo = np.array([0.7, 0.5, 0.3])
    names = []
    for i in range(k):
        shade = np.clip(np.clip(n @ L[i], 0, None) - offset, 0, None)
        img = shade[..., None] * albedo * E[i]
        if highlights:          # sparse bright outliers: a tight specular lobe
            h = (L[i] + [0, 0, 1]) / np.linalg.norm(L[i] + [0, 0, 1])
            img += (np.clip(n @ h, 0, None) ** 200 * 0.8)[..., None] * E[i]
        img[~mask] = 0
        img = np.clip(img, 0, None)
        name = f"{i + 1:03d}.png"
        write_png16(folder / name, np.clip(img / 2.0, 0, 1))
        names.append(name)
    # radiance = png / intensity: fold the /2 into the intensities
    (folder / "filenames.txt").write_text("\n".join(names) + "\n")
    np.savetxt(folder / "light_directions.txt", L)
    np.savetxt(folder / "light_intensities.txt", E / 2.0)
    write_png16(folder / "mask.png", mask.astype(float))
    import scipy.io
    scipy.io.savemat(folder / "Normal_gt.mat", {"Normal_gt": n})
    return folder


@pytest.mark.parametrize("highlights,bound", [(False, 0.05), (True, 1.0)])
def test_fit_ps_recovers_normals(tmp_path, highlights, bound, capsys):
    cap = make_capture(tmp_path / "cap", highlights=highlights)
    out = tmp_path / "out"
    assert main(["fit-ps", str(cap), "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    # noise-free Lambert: only 16-bit quantisation remains; with highlights, L1 must still hold
    assert m["normal_mae_deg"] < bound, m
    if highlights:
        assert m["normal_mae_deg"] < 0.5 * m["baseline_l2_mae_deg"]      # far better than Woodham
    for name in ("normals.exr", "normals.png", "height.exr", "albedo.exr", "report.png", "metrics.json"):
        assert (out / name).is_file()
    assert read_exr(out / "normals.exr").shape == (40, 40, 3)
    assert "normal_mae_deg" in capsys.readouterr().out


def test_light_subsets(tmp_path):
    cap = make_capture(tmp_path / "cap")
    for spec, n in (("6", 6), ("1,3,5,7", 4)):
        out = tmp_path / f"o{n}"
        assert main(["fit-ps", str(cap), "--out", str(out), "--lights", spec, "--no-progress"]) == 0
        assert json.loads((out / "metrics.json").read_text())["lights"] == n


@pytest.mark.parametrize("breaker,message", [
    (lambda f: (f / "filenames.txt").unlink(), "filenames.txt"),
    (lambda f: (f / "mask.png").unlink(), "mask.png"),
    (lambda f: (f / "light_directions.txt").write_text("1 2\n"), "columns"),
    (lambda f: (f / "light_intensities.txt").write_text("0 0 0\n" * 20), "positive"),
    (lambda f: (f / "005.png").write_bytes(b"not a png"), "cannot read image"),
    (lambda f: (f / "010.png").unlink(), "no such image"),
])
def test_bad_captures(tmp_path, capsys, breaker, message):
    cap = make_capture(tmp_path / "cap")
    breaker(cap)
    assert main(["fit-ps", str(cap), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]


def test_bad_light_selection(tmp_path, capsys):
    cap = make_capture(tmp_path / "cap")
    assert main(["fit-ps", str(cap), "--out", str(tmp_path / "o"), "--lights", "0,99"]) == 2
    assert "between 1 and 20" in capsys.readouterr().err


def run_ps(cap, out, *extra):
    assert main(["fit-ps", str(cap), "--out", str(out), "--no-progress", *extra]) == 0
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.parametrize("offset", [0.1, -0.05])
def test_global_offset_is_recovered(tmp_path, offset):
    # 0.1: a dark bias like the bunny sets' (0.106); -0.05: ambient light, which also lights the
    # attached shadows (they must not be read as equations of n . l)
    cap = make_capture(tmp_path / "cap", offset=offset, k=30)
    m = run_ps(cap, tmp_path / "global")
    assert abs(m["shading_offset"] - offset) < 2e-3, m
    assert m["normal_mae_deg"] < 0.1, m
    plain = run_ps(cap, tmp_path / "none", "--offset", "none")
    assert plain["shading_offset"] == 0.0
    assert plain["normal_mae_deg"] > 10 * m["normal_mae_deg"], (plain, m)


def test_pixel_offset_follows_varying_ambient(tmp_path):
    size = 40
    ramp = np.linspace(-0.08, 0.0, size)[None, :].repeat(size, 0)        # ambient growing to the left
    cap = make_capture(tmp_path / "cap", offset=ramp, k=30, size=size)
    per_pixel = run_ps(cap, tmp_path / "pixel", "--offset", "pixel")
    one = run_ps(cap, tmp_path / "global", "--offset", "global")
    assert per_pixel["normal_mae_deg"] < 0.2, per_pixel
    assert per_pixel["normal_mae_deg"] < 0.5 * one["normal_mae_deg"], (per_pixel, one)


def test_few_lights_stay_finite(tmp_path):
    # three lights: pixels near the rim see fewer than three lit; they fall back to Woodham's
    # equations (dark observation = b . l = 0) instead of being left unconstrained
    cap = make_capture(tmp_path / "cap", offset=0.1)
    out = tmp_path / "o"
    m = run_ps(cap, out, "--lights", "3")
    assert m["lights"] == 3 and m["shadow_constrained_pixels"] > 0
    assert "warning" in m and "offset" in m["warning"]
    for name in ("normals.exr", "height.exr", "albedo.exr"):
        assert np.isfinite(read_exr(out / name)).all(), name
    assert m["normal_mae_deg"] <= m["baseline_l2_mae_deg"] * 1.5, m


def test_resume_after_interrupt_matches_the_uninterrupted_fit(tmp_path, monkeypatch):
    from bumpfit._capture import ps as _ps
    from bumpfit._capture.diligent import load_diligent
    data = load_diligent(make_capture(tmp_path / "cap", offset=0.1, highlights=True), progress=False)
    cfg = _ps.PSConfig(rounds=12, checkpoint_every=5)
    full = _ps.fit_ps(data, cfg, progress=False)
    real_round, calls = _ps._irls_round, {"n": 0}

    def interrupted(*args, **kwargs):          # Ctrl-C in the 18th round (the second stage's 6th)
        calls["n"] += 1
        if calls["n"] == 18:
            raise KeyboardInterrupt
        return real_round(*args, **kwargs)
    ckpt = tmp_path / "checkpoint.npz"
    monkeypatch.setattr(_ps, "_irls_round", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _ps.fit_ps(data, cfg, progress=False, checkpoint=ckpt)
    monkeypatch.setattr(_ps, "_irls_round", real_round)
    assert ckpt.is_file()
    resumed = _ps.fit_ps(data, cfg, progress=False, checkpoint=ckpt, resume=True)
    assert np.array_equal(resumed["normals"], full["normals"])
    assert [e["round"] for e in resumed["log"]] == [e["round"] for e in full["log"]]
    other = _ps.PSConfig(rounds=12, checkpoint_every=5, offset="pixel")
    with pytest.raises(_ps.BumpfitError, match="other images or options"):
        _ps.fit_ps(data, other, progress=False, checkpoint=ckpt, resume=True)


def test_cli_resume_needs_a_checkpoint(tmp_path, capsys):
    cap = make_capture(tmp_path / "cap")
    out = tmp_path / "o"
    run_ps(cap, out)
    assert not (out / "checkpoint.npz").exists()        # a finished run leaves no checkpoint
    assert main(["fit-ps", str(cap), "--out", str(out), "--resume", "--no-progress"]) == 2
    assert "no checkpoint.npz" in capsys.readouterr().err
    assert main(["fit-ps", str(cap), "--out", str(out), "--no-progress"]) == 2      # no overwrite
    assert "exists" in capsys.readouterr().err


def test_cli_ctrl_c_then_resume(tmp_path, capsys, monkeypatch):
    from bumpfit._capture import ps as _ps
    cap = make_capture(tmp_path / "cap")
    real_round, calls = _ps._irls_round, {"n": 0}

    def interrupted(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 25:
            raise KeyboardInterrupt
        return real_round(*args, **kwargs)
    monkeypatch.setattr(_ps, "_irls_round", interrupted)
    out = tmp_path / "o"
    assert main(["fit-ps", str(cap), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--resume" in err[0]
    assert (out / "checkpoint.npz").is_file() and not (out / "normals.exr").exists()
    monkeypatch.setattr(_ps, "_irls_round", real_round)
    m = run_ps(cap, out, "--resume")
    assert m["normal_mae_deg"] < 0.05 and not (out / "checkpoint.npz").exists()


def _all_dark(f):
    for p in sorted(f.glob("0*.png")):
        write_png16(p, np.zeros((40, 40, 3)))


def _one_direction(f):
    L = np.loadtxt(f / "light_directions.txt")
    np.savetxt(f / "light_directions.txt", np.repeat(L[:1], len(L), 0))


def _one_pixel_mask(f):
    m = np.zeros((40, 40))
    m[20, 20] = 1
    write_png16(f / "mask.png", m)


def _tiny_intensities(f):
    np.savetxt(f / "light_intensities.txt", np.loadtxt(f / "light_intensities.txt") * 1e-30)


@pytest.mark.parametrize("breaker,lights", [(_all_dark, None), (_one_direction, None), (_one_pixel_mask, None),
                                            (_tiny_intensities, None), (None, "1"), (None, "2")],
                         ids=["all dark", "one light direction", "one-pixel mask", "radiance 1e30", "one light",
                              "two lights"])
def test_degenerate_captures_give_finite_outputs(tmp_path, breaker, lights):
    cap = make_capture(tmp_path / "cap", offset=0.1)
    if breaker:
        breaker(cap)
    out = tmp_path / "o"
    m = run_ps(cap, out, *(["--lights", lights] if lights else []))
    for name in ("normals.exr", "height.exr", "albedo.exr"):
        img = read_exr(out / name)
        assert np.isfinite(img).all(), name
    n = read_exr(out / "normals.exr")
    assert np.allclose(np.linalg.norm(n, axis=-1), 1, atol=1e-5)
    assert all(np.isfinite(v) for v in m.values() if isinstance(v, float)), m
