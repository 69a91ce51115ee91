"""Can the vehicle be flown? Stabilisability of the assembled model, also with any one actuator lost.

The PBH test on the discrete matrices: an unstable mode that no actuator can reach makes the model
unflyable (and the LQR bank undesignable), so a bad vehicle file fails at load time, naming the mode.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

import numpy as np

from fdi_monitor.model.schema import Problems
from fdi_monitor.model.vehicle import STATES, FloatArray, VehicleModel

__all__ = ["check_stabilisable", "uncontrollable_unstable_modes"]

#: A mode counts as "needs stabilising" when its real part is at least this (marginal modes, such as the
#: heading and altitude integrators at 0, included).
_MARGINAL_REAL: Final = -1e-9
#: Relative tolerance of the PBH rank test (smallest singular value over the largest).
_PBH_RTOL: Final = 1e-9


def uncontrollable_unstable_modes(A: FloatArray, B: FloatArray) -> list[complex]:
    """The eigenvalues of ``A`` with real part >= 0 that ``B`` cannot move (PBH test).

    ``(A, B)`` is stabilisable exactly when this is empty: every mode that does not decay by itself has
    ``rank [A - lambda I, B] = n``.
    """
    n = A.shape[0]
    bad: list[complex] = []
    for lam in np.linalg.eigvals(A):
        if lam.real < _MARGINAL_REAL:
            continue
        s = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
        if s[-1] <= _PBH_RTOL * max(1.0, float(s[0])):
            bad.append(complex(lam))
    return bad


def _describe_modes(
    A: FloatArray, B: FloatArray, modes: Sequence[complex], names: Sequence[str] = STATES
) -> str:
    """``+0.090 +- 0.535j 1/s (uncontrollable direction mostly p, phi)`` per distinct mode (a conjugate
    pair or a repeated eigenvalue once). The direction is the left null space of ``[A - lambda I, B]``:
    the combination of state equations no actuator acts on, which says where derivatives are missing."""
    n = A.shape[0]
    seen: list[complex] = []
    parts: list[str] = []
    for lam in modes:
        if any(abs(lam - m) < 1e-6 or abs(lam - m.conjugate()) < 1e-6 for m in seen):
            continue
        seen.append(lam)
        u, sv, _ = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]))
        null = u[:, sv <= _PBH_RTOL * max(1.0, float(sv[0]))]
        weight = np.sqrt(np.sum(np.abs(null) ** 2, axis=1)) if null.size else np.ones(n)
        states = [names[i] for i in np.argsort(-weight) if weight[i] >= 0.3 * weight.max()]
        value = f"{lam.real:+.3f} +- {abs(lam.imag):.3f}j" if abs(lam.imag) > 1e-9 else f"{lam.real:+.3f}"
        parts.append(f"{value} 1/s (uncontrollable direction mostly {', '.join(states)})")
    return "; ".join(parts)


def check_stabilisable(model: VehicleModel) -> None:
    """Raise :class:`ConfigError` unless the continuous ``(A, B)`` is stabilisable, and stays so with any
    one actuator floating (its column of ``B`` zeroed: the MM-FTC needs a stabilising controller for
    each of those hypotheses, docs/files.md "Vehicle file").

    The message names the file, the item (``control_derivatives``), the hypothesis and each mode no
    actuator reaches; a nominal model that fails is reported once, not once per actuator.
    """
    problems = Problems(model.source)
    item = "model.B" if model.spec.matrices is not None else "control_derivatives"
    nominal = uncontrollable_unstable_modes(model.A, model.B)
    if nominal:
        problems.add(
            item,
            "(A, B) is not stabilisable: no actuator reaches the unstable or marginal mode(s) "
            f"{_describe_modes(model.A, model.B, nominal, model.states)}",
        )
    else:
        for j, name in enumerate(model.actuators.names):
            B = model.B.copy()
            B[:, j] = 0.0
            modes = uncontrollable_unstable_modes(model.A, B)
            if modes:
                problems.add(
                    item,
                    f"(A, B) with actuator {name!r} floating (its column of B zeroed) is not stabilisable: "
                    f"the other actuators do not reach the unstable or marginal mode(s) "
                    f"{_describe_modes(model.A, B, modes, model.states)}; the MM-FTC needs a stabilising "
                    "controller for every single floating actuator",
                )
    problems.raise_if_any()
