"""What every fit problem shares: the residual loss and the Objective interface (a loss as a
Dr.Jit scalar, and its value and gradient at numpy values for the JAX bridge). Both the shader
problem and the Mitsuba problem build on this module, so neither imports the other."""

from __future__ import annotations

import drjit as dr
import numpy as np


def _residual_loss(r, kind, delta):
    if kind == "l2":
        return r * r
    if kind == "l1":
        return dr.sqrt(r * r + 1e-12)
    a = dr.abs(r)
    return dr.select(a < delta, 0.5 * r * r / delta, a - 0.5 * delta)


class Objective:
    """What the optimisers need from a problem: ``loss(values, shape)`` (a Dr.Jit scalar) and,
    for the JAX bridge, the value and gradient at numpy values."""

    def value_and_grad(self, values_np, shape):
        values = self.T.Float(np.asarray(values_np, np.float32).ravel())
        dr.enable_grad(values)
        loss = self.loss(values, shape)
        dr.backward(loss)
        return float(loss[0]), np.array(dr.grad(values), dtype=np.float64)
