"""LLVM selection: the newest libLLVM >= 19 is chosen; older ones are refused with a sentence
that names the package, so nobody ever reaches LLVM 15/16's process abort."""

import os
import subprocess
import sys

import pytest

from bumpfit._base.backend import choose_libllvm, find_libllvm, llvm_major_version
from bumpfit._base.errors import BumpfitError


@pytest.mark.parametrize("name,major", [("libLLVM-19.so", 19), ("libLLVM.so.19.1", 19),
                                        ("libLLVM-14.0.6.so.1", 14), ("libLLVM-15.so.1", 15),
                                        ("libLLVM.so.22.1", 22), ("libfoo.so", None)])
def test_version_from_file_name(name, major):
    assert llvm_major_version(name) == major


def test_newest_usable_is_chosen():
    cands = [(15, "/x/libLLVM-15.so"), (19, "/x/libLLVM-19.so"), (22, "/x/libLLVM.so.22.1")]
    assert choose_libllvm(cands) == "/x/libLLVM.so.22.1"


@pytest.mark.parametrize("versions", [[14], [15], [16], [14, 15, 16], []])
def test_old_llvm_is_refused_with_package_name(versions):
    with pytest.raises(BumpfitError, match="apt-get install libllvm19"):
        choose_libllvm([(v, f"/x/libLLVM-{v}.so") for v in versions])


def test_find_scans_a_folder(tmp_path):
    for name in ("libLLVM-15.so.1", "libLLVM-19.so", "libLLVM.so.19.1", "notllvm.so"):
        (tmp_path / name).write_bytes(b"")
    found = find_libllvm([str(tmp_path)])
    assert [v for v, _ in found] == [19, 15]


def _cli(args, env_extra):
    env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-m", "bumpfit.cli", *args], capture_output=True, text=True,
                          env=env, timeout=120)


def test_cli_refuses_when_only_llvm15_exists(tmp_path):
    (tmp_path / "libLLVM-15.so.1").write_bytes(b"")
    out = tmp_path / "o.exr"
    r = _cli(["render", "scenes/polygon.xml", "--out", str(out)], {"BUMPFIT_LLVM_DIRS": str(tmp_path)})
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "libllvm19" in lines[0] and "LLVM 15" in lines[0], r.stderr
    assert "Traceback" not in r.stderr and not out.exists()


def test_cli_refuses_a_preset_old_llvm(tmp_path):
    r = _cli(["render", "scenes/polygon.xml", "--out", str(tmp_path / "o.exr")],
             {"DRJIT_LIBLLVM_PATH": "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"})
    assert r.returncode == 2 and "LLVM 15" in r.stderr and "Traceback" not in r.stderr


def test_aligned_float_is_read_by_aligned_loads(T, capfd):
    """A numpy slice off a 64-byte boundary, through aligned_float, keeps its values and is read
    by whole-vector aligned loads (64 bytes on AVX-512, 32 on AVX2): the kernel's code (and so
    its cache entry) does not depend on where numpy placed the array (README: why the
    turntable's fits paid ~20 s twice)."""
    import re
    import drjit as dr
    import numpy as np
    from bumpfit._base.backend import aligned_float
    base = np.arange(4200, dtype=np.float32)
    off = next(k for k in range(1, 16) if base[k:].ctypes.data % 64)
    src = base[off:off + 4096]
    x = aligned_float(T, src)
    assert np.array_equal(np.array(x), src)
    capfd.readouterr()
    level = dr.log_level()
    dr.set_log_level(dr.LogLevel.Info)
    dr.set_flag(dr.JitFlag.PrintIR, True)
    try:
        dr.eval(x * 3.0 + 1.375)
    finally:
        dr.set_flag(dr.JitFlag.PrintIR, False)
        dr.set_log_level(level)
    ir = "".join(capfd.readouterr())
    # a whole vector's alignment: 64 bytes on AVX-512 (16 lanes), 32 on AVX2 (8); 4 if unaligned
    loads = re.findall(r"load <(\d+) x float>, ptr %\w+, align (\d+)", ir)
    assert loads and {int(align) for _, align in loads} == {4 * int(lanes) for lanes, _ in loads} \
        and min(int(lanes) for lanes, _ in loads) >= 8, loads
