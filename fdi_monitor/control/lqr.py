"""Discrete LQR with integral action on the climb-rate error, and the hover-to-climb command.

The controller state is a subset of the vehicle states (``controller.states`` in the vehicle file;
``h`` is excluded because it is observable only through the air-data sensor) augmented with the
integral of the climb-rate error, ``xi_{k+1} = xi_k + dt (hdot_k - hdot_cmd_k)``. With ``hdot = -w``
this is ``xi_{k+1} = xi_k - dt (w_k - w_ref_k)``, ``w_ref = -hdot_cmd``. The gain comes from
python-control's ``dlqr`` on the augmented discrete system.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.errors import ConfigError
from fdi_monitor.model.vehicle import ControllerSpec, VehicleModel

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LqrGain:
    """A state-feedback gain ``delta = -K [x_c - x_ref; xi]`` for one actuator hypothesis."""

    label: str
    K: FloatArray
    state_index: tuple[int, ...]
    w_position: int
    closed_loop_eigenvalues: NDArray[np.complex128]
    dt_s: float


def augmented_system(model: VehicleModel, spec: ControllerSpec, Bd: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The controller's discrete ``(Phi, Gamma)``: selected states plus the climb-rate integrator."""
    idx = [model.state_index(s) for s in spec.states]
    dropped = [i for i in range(model.n_states) if i not in idx]
    if dropped and np.any(model.Ad[np.ix_(idx, dropped)] != 0.0):
        names = ", ".join(model.states[i] for i in dropped)
        raise ConfigError(
            f"{model.source}: controller.states: the states left out ({names}) feed back into the dynamics; "
            "only pure integrator states (no column in A) can be left out"
        )
    n = len(idx)
    w_pos = spec.states.index("w")
    phi = np.zeros((n + 1, n + 1))
    phi[:n, :n] = model.Ad[np.ix_(idx, idx)]
    phi[n, w_pos] = -model.dt_s
    phi[n, n] = 1.0
    gamma = np.zeros((n + 1, model.n_actuators))
    gamma[:n] = Bd[idx]
    return phi, gamma


def design_lqr(
    model: VehicleModel, spec: ControllerSpec, *, Bd: FloatArray | None = None, label: str = "nominal"
) -> LqrGain:
    """Design the LQR for the model's discrete ``(Ad, Bd)``, or for a hypothesis's ``Bd``.

    Raises :class:`ConfigError` naming ``label`` when no stabilising gain exists (for example when a
    hypothesis's B leaves an unstable mode uncontrollable).
    """
    if "w" not in spec.states:
        raise ConfigError(f"{model.source}: controller.states: 'w' is required for climb-rate control")
    B = model.Bd if Bd is None else Bd
    phi, gamma = augmented_system(model, spec, B)
    Q = np.diag([*spec.state_weights, spec.integral_weight])
    R = np.diag(spec.actuator_weights)
    # imported here: python-control brings scipy.signal and matplotlib (about a second of start-up),
    # which replay (it designs no controller) never needs
    import control

    try:
        K, _, _ = control.dlqr(phi, gamma, Q, R)
    except (ValueError, np.linalg.LinAlgError, control.ControlArgument) as exc:
        raise ConfigError(
            f"{model.source}: controller for hypothesis {label!r}: no stabilising LQR gain ({exc})"
        ) from exc
    K = np.asarray(K, dtype=float)
    eig = np.linalg.eigvals(phi - gamma @ K).astype(np.complex128)
    if not np.all(np.abs(eig) < 1.0):
        raise ConfigError(
            f"{model.source}: controller for hypothesis {label!r}: closed loop not stable "
            f"(max |eigenvalue| {np.max(np.abs(eig)):.4f})"
        )
    idx = tuple(model.state_index(s) for s in spec.states)
    return LqrGain(label, K, idx, spec.states.index("w"), eig, model.dt_s)


@dataclass(frozen=True)
class ControlOutput:
    delta_rad: FloatArray
    xi_next: float
    saturated: bool


def lqr_control(
    gain: LqrGain,
    x: FloatArray,
    xi: float,
    climb_rate_cmd_mps: float,
    low: FloatArray,
    high: FloatArray,
) -> ControlOutput:
    """One control step: saturated ``-K [x_c - x_ref; xi]`` and the next integrator value.

    Anti-windup by conditional integration: while an actuator sits at a limit the integrator is held
    if integrating would push further into the limit.
    """
    e = x[list(gain.state_index)].copy()
    e[gain.w_position] += climb_rate_cmd_mps  # w - w_ref with w_ref = -hdot_cmd
    z = np.append(e, xi)
    raw = -gain.K @ z
    delta = np.clip(raw, low, high)
    saturated = bool(np.any(delta != raw))
    # hdot - hdot_cmd = -(w - w_ref)
    xi_next = xi - gain.dt_s * e[gain.w_position]
    if saturated:
        # d(raw)/d(xi) = -K[:, -1]: would the step drive a saturated channel further out?
        push = -gain.K[:, -1] * (xi_next - xi)
        outward = ((raw > high) & (push > 0)) | ((raw < low) & (push < 0))
        if np.any(outward):
            xi_next = xi
    return ControlOutput(delta, xi_next, saturated)
