"""Driving a Dr.Jit objective from optimistix.

``dr.wrap`` converts Dr.Jit -> JAX only, so the bridge is a ``jax.custom_vjp`` around a host
callback: the forward pass asks Dr.Jit for (loss, gradient) in one evaluation, the backward pass
scales the stored gradient by the cotangent. Works eagerly and under ``jax.jit``.
"""

from __future__ import annotations

import numpy as np


def make_jax_objective(value_and_grad, size: int):
    """A JAX function x (float32[size]) -> loss whose VJP is Dr.Jit's gradient.

    value_and_grad(np.ndarray) -> (float, np.ndarray).
    """
    import jax
    import jax.numpy as jnp

    scalar = jax.ShapeDtypeStruct((), jnp.float32)
    vector = jax.ShapeDtypeStruct((size,), jnp.float32)

    def host_value(x):
        return np.float32(value_and_grad(np.asarray(x))[0])

    def host_value_and_grad(x):
        loss, g = value_and_grad(np.asarray(x))
        return np.float32(loss), np.asarray(g, np.float32)

    @jax.custom_vjp
    def objective(x):
        return jax.pure_callback(host_value, scalar, x, vmap_method="sequential")

    def fwd(x):
        loss, g = jax.pure_callback(host_value_and_grad, (scalar, vector), x, vmap_method="sequential")
        return loss, g

    def bwd(g, cotangent):
        return (cotangent * g,)

    objective.defvjp(fwd, bwd)
    return objective


def minimise(value_and_grad, x0: np.ndarray, solver: str, max_steps: int):
    """Run an optimistix minimiser ('lbfgs' or 'ncg') from x0; returns (x, result message)."""
    import jax.numpy as jnp
    import optimistix as optx
    # Quasi-Newton methods take a unit first step along -g; image losses are ~1e-5 with
    # gradients to match, so without rescaling that step moves nothing. Divide by the loss at x0.
    loss0 = max(value_and_grad(x0)[0], 1e-30)
    scaled = lambda x: tuple(t / loss0 for t in value_and_grad(x))
    objective = make_jax_objective(scaled, x0.size)
    # tolerances far below what the image loss can reach: the step budget ends the run
    if solver == "lbfgs":
        s = optx.LBFGS(rtol=1e-12, atol=1e-14)
    elif solver == "ncg":
        s = optx.NonlinearCG(rtol=1e-12, atol=1e-14)
    else:
        raise ValueError(solver)
    sol = optx.minimise(lambda y, args: objective(y), s, jnp.asarray(x0, jnp.float32), max_steps=max_steps,
                        throw=False)
    ok = bool(sol.result == optx.RESULTS.successful)
    steps = int(sol.stats["num_steps"])
    return np.asarray(sol.value, np.float64), ("converged" if ok else "stopped at the step budget") + f" ({steps} steps)"
