"""Choosing Dr.Jit's backend before it loads.

Dr.Jit's CPU backend JIT-compiles through the system libLLVM. LLVM 15 and 16 *abort the whole
process* on the first kernel that uses min/max (they cannot select ``llvm.maximum`` on x86), LLVM
<= 14 is refused by Dr.Jit itself, and 19 and newer work. Dr.Jit reads ``DRJIT_LIBLLVM_PATH``
lazily, when the first LLVM array is made, so :func:`init` can still choose the library after
``import drjit`` as long as no array exists yet.
"""

from __future__ import annotations

import glob
import os
import re
from pathlib import Path

from .errors import BumpfitError

MIN_LLVM_MAJOR = 19
LLVM_PACKAGE = "libllvm19"
DEFAULT_LLVM_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib",
                     "/usr/local/lib")
_VERSION_RE = re.compile(r"^libLLVM(?:-(\d+)|\.so\.(\d+))")

_state: dict = {}


def llvm_major_version(path: str | os.PathLike) -> int | None:
    """Major version encoded in a libLLVM file name (following symlinks), or None."""
    for candidate in (Path(path).name, Path(os.path.realpath(path)).name):
        match = _VERSION_RE.match(candidate)
        if match:
            return int(match.group(1) or match.group(2))
    return None


def find_libllvm(dirs=None) -> list[tuple[int, str]]:
    """Every libLLVM shared library in ``dirs`` as (major version, path), newest first."""
    if dirs is None:
        env = os.environ.get("BUMPFIT_LLVM_DIRS")
        dirs = env.split(os.pathsep) if env else DEFAULT_LLVM_DIRS
    found = {}
    for d in dirs:
        for path in sorted(glob.glob(os.path.join(d, "libLLVM*.so*"))):
            major = llvm_major_version(path)
            if major is not None and os.path.exists(path):
                found.setdefault(major, path)
    return sorted(found.items(), reverse=True)


def choose_libllvm(candidates: list[tuple[int, str]]) -> str:
    """The newest usable libLLVM, or a BumpfitError that names the package to install."""
    usable = [(v, p) for v, p in candidates if v >= MIN_LLVM_MAJOR]
    if usable:
        return max(usable)[1]
    have = ", ".join(f"LLVM {v}" for v, _ in candidates) or "none"
    raise BumpfitError(
        f"Dr.Jit's CPU backend needs libLLVM >= {MIN_LLVM_MAJOR} (found: {have}); "
        f"install it with 'apt-get install {LLVM_PACKAGE}'")


def _select_llvm() -> str:
    preset = os.environ.get("DRJIT_LIBLLVM_PATH")
    if preset:
        major = llvm_major_version(preset)
        if major is not None and major < MIN_LLVM_MAJOR:
            raise BumpfitError(
                f"DRJIT_LIBLLVM_PATH points at LLVM {major}, which crashes Dr.Jit; unset it or "
                f"point it at libLLVM >= {MIN_LLVM_MAJOR} ('apt-get install {LLVM_PACKAGE}')")
        return preset
    path = choose_libllvm(find_libllvm())
    os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path


def _cuda_available() -> bool:
    import drjit as dr
    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # no driver, or a driver Dr.Jit cannot use
        return False


def init(device: str = "cpu", threads: int | None = None) -> str:
    """Set the Mitsuba variant once per process and return its name.

    device: 'cpu' (llvm_ad_rgb), 'gpu' (cuda_ad_rgb; an error if no GPU) or 'auto' (GPU when
    present). threads: CPU worker threads (Dr.Jit ignores DRJIT_NUM_THREADS).
    """
    if device not in ("cpu", "gpu", "auto"):
        raise BumpfitError(f"unknown device {device!r}; choose cpu, gpu or auto")
    if "variant" not in _state:
        import mitsuba as mi
        use_gpu = device == "gpu" or (device == "auto" and _cuda_available())
        if device == "gpu" and not _cuda_available():
            raise BumpfitError("--device gpu was asked for but no CUDA GPU is usable here")
        if use_gpu:
            variant = "cuda_ad_rgb"
        else:
            _state["libllvm"] = _select_llvm()
            variant = "llvm_ad_rgb"
        mi.set_variant(variant)
        _state["variant"] = variant
    if threads is not None:
        import drjit as dr
        if threads < 1:
            raise BumpfitError("--threads must be at least 1")
        dr.set_thread_count(threads)
    return _state["variant"]


def variant() -> str:
    """The variant chosen by :func:`init` (calling it with defaults if nobody has)."""
    return _state.get("variant") or init()


def array_namespace(double: bool = False):
    """Dr.Jit AD array types for the chosen backend, in float32 or float64."""
    import drjit as dr
    from types import SimpleNamespace
    mod = dr.cuda.ad if variant().startswith("cuda") else dr.llvm.ad
    s = "f64" if double else "f"
    Array3 = getattr(mod, "Array3" + s)
    return SimpleNamespace(
        vec3=lambda v: Array3(*(float(c) for c in v)),   # constant from any 3-sequence
        Float=getattr(mod, "Float64" if double else "Float"),
        Array2=getattr(mod, "Array2" + s), Array3=getattr(mod, "Array3" + s),
        Matrix3=getattr(mod, "Matrix3" + s), Tensor=getattr(mod, "TensorXf64" if double else "TensorXf"),
        UInt=mod.UInt, Int=mod.Int, Bool=mod.Bool, double=double)


def opaque3(value, T):
    """An opaque Dr.Jit Array3 from a 3-sequence or a scalar (broadcast): a kernel input, not a
    literal folded into the kernel's code, so that a new value reuses the compiled kernel."""
    import drjit as dr
    import numpy as np
    v = T.Array3(*(float(c) for c in np.broadcast_to(np.asarray(value, float), 3)))
    dr.make_opaque(v)
    return v


def lerp(a, b, t):
    """a + t (b - a) for Dr.Jit values, in place of ``dr.lerp``. Dr.Jit's lerp is
    fma(b, t, fma(a, -t, a)), whose inner fma reads ``a`` twice: two edges join the same pair of
    variables, Dr.Jit's backward pass (which sorts edges by their variables' creation) leaves
    them in no fixed order, and the same expression compiled to different kernels (a product and
    a sum fused into an fma in one, not in the other): the 12 views of the demo's turntable built
    12 backward kernels instead of 2 (README). Here ``a`` reaches the result through two
    different variables, which the sort orders."""
    import drjit as dr
    return dr.fma(t, b - a, a)


def aligned_float(T, values):
    """A Dr.Jit Float over a 64-byte aligned float32 copy of ``values`` (numpy). Dr.Jit maps
    numpy memory without copying, and the CPU backend compiles a kernel for the alignment of
    each array it reads: an input numpy happened to place off a 64-byte boundary changes the
    kernel's code, so a frozen fit's loss (one kernel of ~130k operations for 48 images, ~20 s to
    build) missed the kernel cache from run to run and was built again when its weights were
    replaced (measured: README). Kept alive by the array that maps it."""
    import numpy as np
    flat = np.ascontiguousarray(values, dtype=np.float32).ravel()
    buf = np.empty(flat.size + 16, np.float32)
    start = (-buf.ctypes.data % 64) // 4
    out = buf[start:start + flat.size]
    out[...] = flat
    return T.Float(out)
