"""What every fit problem shares: the residual loss and the Objective interface (a loss as a
Dr.Jit scalar, and its value and gradient at numpy values for the JAX bridge). Both the shader
problem and the Mitsuba problem build on this module, so neither imports the other."""

from __future__ import annotations

import gc

import drjit as dr
import numpy as np


def _residual_loss(r, kind, delta):
    if kind == "l2":
        return r * r
    if kind == "l1":
        return dr.sqrt(r * r + 1e-12)
    a = dr.abs(r)
    # (one division by the knee, not one a lane: it may be an opaque input of the kernel)
    return dr.select(a < delta, r * r * (0.5 / delta), a - 0.5 * delta)


class Objective:
    """What the optimisers need from a problem: ``loss(values, shape, material)`` as a Dr.Jit
    scalar. ``freezable`` says whether an evaluation may be recorded once and replayed
    (``dr.freeze``): true for pure Dr.Jit problems, false where a renderer outside the trace
    (Mitsuba's) takes part."""

    freezable = False

    def moving_light_snr(self, values, shape, material=None, env_scale=None):
        """The moving light's signal-to-noise at the fit (see ShaderProblem); None where the
        problem cannot say."""
        return None

    def value_and_grad(self, values_np, shape):
        """(loss, gradient) as a float and a numpy array at numpy height values (for the JAX
        bridge and tests): one unfrozen evaluation."""
        values = self.T.Float(np.asarray(values_np, np.float32).ravel())
        loss, grads = gradient_function(lambda v, problem: problem.loss(v["x"], shape), freeze=False)({"x": values}, self)
        return float(loss[0]), np.array(grads["x"], dtype=np.float64)


def gradient_function(objective, freeze: bool):
    """f(variables, context) -> (loss, dict name -> gradient) for ``objective(variables,
    context)``; variables is a dict name -> Float, everything a Dr.Jit array.

    Frozen, the first call traces the loss and its backward pass and records the kernels; later
    calls replay the recording on new values, with none of Python's tracing cost (which grows
    with the unrolled sub-samples and lights). Every array the loss reads must reach it through
    ``context``, a tree of dataclasses, lists, dicts and classes that declare ``DRJIT_STRUCT``
    (problems, parametrisations, environments): arrays hidden elsewhere are refused by
    ``dr.freeze``. A new structure (names, sizes) records anew."""
    def value_and_grads(variables, context):
        for v in variables.values():
            dr.enable_grad(v)
        loss = objective(variables, context)
        dr.backward(loss)
        return dr.detach(loss), {k: dr.grad(v) for k, v in variables.items()}
    if not freeze:
        return value_and_grads
    frozen = dr.freeze(value_and_grads)
    gc.collect()            # free what earlier recordings and problems left behind, now

    def without_gc(variables, context):
        # Python's collector freeing Dr.Jit variables while a recording is being made aborted the
        # process (seen in the test suite, once in a few runs): keep it out of the frozen call
        enabled = gc.isenabled()
        gc.disable()
        try:
            return frozen(variables, context)
        finally:
            if enabled:
                gc.enable()
    return without_gc
