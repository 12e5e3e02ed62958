"""A fit killed with SIGKILL at a random iteration, then resumed, ends where an uninterrupted
run ends; no partially written file is ever left under its final name."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from bumpfit._base.files import read_exr
from bumpfit.cli import main

# One thread: Dr.Jit's reverse-mode scatter-adds then sum in a fixed order and the fit is
# bit-for-bit deterministic (with two threads, two identical runs differ by ~3.6e-8 here).
FIT = ["--iterations", "60", "--checkpoint-every", "5", "--levels", "2", "--threads", "1"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("faults")
    targets = root / "targets"
    assert main(["render", "scenes/orange.xml", "--lights", "4", "--out", str(targets), "--res", "32", "32",
                 "--spp", "1"]) == 0
    ref = root / "uninterrupted"
    assert main(["fit", "--targets", str(targets), "--out", str(ref), *FIT]) == 0
    return targets, read_exr(ref / "height.exr")


def _checkpoint_iteration(path):
    try:
        with np.load(path) as z:
            return int(z["it"]) + 60 * int(z["stage"])
    except (OSError, ValueError, KeyError, EOFError):
        return -1


@pytest.mark.slow
@pytest.mark.parametrize("kill_after", [5, 15, 25, 35, 50])
def test_sigkill_then_resume_matches_the_uninterrupted_fit(setup, tmp_path, kill_after):
    targets, reference = setup
    out = tmp_path / "fit"
    cmd = [sys.executable, "-m", "bumpfit.cli", "fit", "--targets", str(targets), "--out", str(out), *FIT]
    proc = subprocess.Popen(cmd + ["--force"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = out / "checkpoint.npz"
    deadline = time.time() + 120
    rng = np.random.default_rng(kill_after)
    while time.time() < deadline and proc.poll() is None:
        if _checkpoint_iteration(ckpt) >= kill_after:
            time.sleep(rng.uniform(0, 0.05))       # somewhere between two checkpoints
            break
        time.sleep(0.005)
    if proc.poll() is not None:
        pytest.fail("the fit finished before it could be killed; make it longer")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    # whatever the kill interrupted, every file under its final name is complete
    from bumpfit._base.files import read_image, read_json
    for p in out.iterdir():
        if p.name.startswith("."):
            continue                          # a temporary: never a final name
        {".exr": read_exr, ".png": read_image, ".json": read_json, ".csv": lambda q: q.read_text(),
         ".npz": lambda q: np.load(q).close()}[p.suffix](p)
    assert _checkpoint_iteration(ckpt) >= kill_after
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert not [n for n in os.listdir(out) if n.startswith(".")], "a temporary file was left behind"
    resumed = read_exr(out / "height.exr")
    assert np.array_equal(resumed, reference), np.abs(resumed - reference).max()
