"""The numba decorators and array types of the compiled IMM kernels (:mod:`fdi_monitor.fdi.kernels`,
:mod:`fdi_monitor.fdi.mixing`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
from numpy.typing import NDArray

F = TypeVar("F", bound=Callable[..., Any])
LOG_2PI = math.log(2.0 * math.pi)
A = NDArray[np.float64]
I = NDArray[np.int64]


def jit(f: F) -> F:
    return cast(F, numba.njit(cache=True, nogil=True)(f))


def jit_fast(f: F) -> F:
    """Reassociation and contraction allowed (vectorised sums); no assumptions about NaN or inf."""
    return cast(F, numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})(f))


def jit_contract(f: F) -> F:
    """Multiply-adds fused (``fma``), nothing reordered: ``P - (a b) k`` stays exactly symmetric."""
    return cast(F, numba.njit(cache=True, nogil=True, fastmath={"contract"})(f))


def jit_ieee(f: F) -> F:
    """No exception checks on division (``error_model="numpy"``: a division by zero gives inf or nan
    rather than raising), so a loop of divisions vectorises; for kernels whose divisors are positive."""
    return cast(F, numba.njit(cache=True, nogil=True, error_model="numpy")(f))
