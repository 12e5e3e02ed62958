"""Helpers shared by the tests: one finite-difference routine, array conversion."""

import numpy as np


def to_np(v):
    """Dr.Jit Array3 (or Float) -> numpy (N, 3) (or (N,))."""
    try:
        return np.stack([np.array(c) for c in v], -1)
    except TypeError:
        return np.array(v)


def central_difference(f, x0: np.ndarray, direction: np.ndarray, eps: float) -> float:
    """(f(x0 + eps t) - f(x0 - eps t)) / 2 eps for a scalar function of a numpy vector."""
    return (f(x0 + eps * direction) - f(x0 - eps * direction)) / (2 * eps)


def fd_step(scale: float, dtype=np.float64) -> float:
    """Central differences balance truncation (eps^2) against rounding (u / eps): eps ~ u^(1/3)
    times the variable's scale is optimal."""
    return float(np.finfo(dtype).eps ** (1 / 3) * max(scale, 1e-300))


def one_line_error(capsys) -> str:
    """The command's stderr: exactly one line, bumpfit's own error, no traceback (returned)."""
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0] and err[0].startswith("bumpfit: error:"), err
    return err[0]
