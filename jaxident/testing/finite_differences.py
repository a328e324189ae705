"""Central differences, the reference of the gradient checks.

``value`` is a compiled loss called on the host, once per perturbed point:
the tests pass the function they already compiled (the loss of
`jax.value_and_grad`, or a tuning problem's evaluation), so the reference
costs no compilation of its own, only 2n evaluations of the loss.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def central_differences(value: Callable[[np.ndarray], float], x0, step: float) -> np.ndarray:
    """(value(x0 + h e_i) − value(x0 − h e_i)) / 2h for every coordinate i of x0 (1-D)."""
    x0 = np.asarray(x0)
    out = np.empty(x0.size)
    for i in range(x0.size):
        e = np.zeros_like(x0)
        e[i] = step
        out[i] = (float(value(x0 + e)) - float(value(x0 - e))) / (2 * step)
    return out
