"""The compiled control step of the MM-FTC (numba).

Once per command period :class:`fdi_monitor.control.ftc.MultipleModelController` moves its blend
weights, blends the LQR bank's outputs and steps its integrator: a dozen numpy calls on vectors of 7 to
11 numbers cost more than the arithmetic, so it is written out here, checked against the numpy
reference (``rate_limited``, ``MultipleModelController.outputs``) in ``tests/test_ftc.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["mm_ftc_step"]

F = TypeVar("F", bound=Callable[..., Any])
A = NDArray[np.float64]


def _jit(f: F) -> F:
    return cast(F, numba.njit(cache=True, nogil=True)(f))



@_jit
def mm_ftc_step(
    K: A, state_index: NDArray[np.int64], w_position: int, weights: A, target: A, max_step: float,
    x_est: A, climb_rate_cmd: float, xi: float, low: A, high: A, dt: float, command: A,
) -> float:
    """One MM-FTC period (see :meth:`fdi_monitor.control.ftc.MultipleModelController.step`): move
    ``weights`` toward ``target`` (:func:`fdi_monitor.control.ftc.rate_limited`, in place), write the
    saturated blend ``sum_j w_j (-K_j [x_c - x_ref; xi])`` to ``command`` and return the next
    integrator value (held when integrating would push a saturated actuator further out)."""
    n_hyp, n_act, n_z = K.shape
    largest = 0.0
    for j in range(n_hyp):
        largest = max(largest, abs(target[j] - weights[j]))
    alpha = 1.0 if largest <= max_step else max_step / largest
    for j in range(n_hyp):
        weights[j] = weights[j] + alpha * (target[j] - weights[j])
    z = np.empty(n_z)
    for i in range(n_z - 1):
        z[i] = x_est[state_index[i]]
    z[w_position] += climb_rate_cmd  # w - w_ref with w_ref = -hdot_cmd
    z[n_z - 1] = xi
    xi_next = xi - dt * (x_est[state_index[w_position]] + climb_rate_cmd)
    hold = False
    for a in range(n_act):
        raw = 0.0
        k_xi = 0.0
        for j in range(n_hyp):
            out = 0.0
            for i in range(n_z):
                out += K[j, a, i] * z[i]
            raw += weights[j] * -out
            k_xi += weights[j] * K[j, a, n_z - 1]
        command[a] = min(max(raw, low[a]), high[a])
        # d(raw)/d(xi) = -(w @ K[:, a, -1]): does the integrator step push a saturated channel further out?
        push = -k_xi * (xi_next - xi)
        if (raw > high[a] and push > 0.0) or (raw < low[a] and push < 0.0):
            hold = True
    return xi if hold else xi_next
