"""Multiple-model fault tolerant control (Rago et al. 1998, section 4).

One discrete LQR per actuator hypothesis of the actuator IMM (nominal, and each actuator floating:
that actuator's column of ``Bd`` zeroed), each with integral action on the climb-rate error, all
designed once at start-up (:func:`design_gains`). The control is the posterior-weighted blend

    u = sum_j w_j u_j,   u_j = -K_j [x_c - x_ref; xi]

where every controller uses the FDI's combined state estimate and the one shared integrator ``xi``.
The weights ``w`` follow the actuator IMM's posteriors through a rate limit (``blend_rate_per_s``: the
largest change of any weight per second), so a switch of belief is bumpless; the output is saturated
at the actuator ranges and the integrator is held while integrating would push a saturated actuator
further (conditional-integration anti-windup, as the built-in FCS does).

With a probe (:mod:`fdi_monitor.control.probe`) the designed auxiliary signal is added to the saturated
blend and the sum saturated again; the caller passes the command on as sent, so every model of the FDI
sees the probe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.control import kernels
from fdi_monitor.control.lqr import LqrGain, design_lqr
from fdi_monitor.control.probe import ProbeGenerator
from fdi_monitor.model.vehicle import ControllerSpec, VehicleModel

FloatArray = NDArray[np.float64]


def design_gains(model: VehicleModel, spec: ControllerSpec) -> tuple[LqrGain, ...]:
    """Gains for the actuator bank's hypotheses, in its order: nominal, then each actuator floating.

    Raises :class:`~fdi_monitor.errors.ConfigError` naming the hypothesis for which no stabilising
    gain exists.
    """
    gains = [design_lqr(model, spec, label="nominal")]
    for j, name in enumerate(model.actuators.names):
        Bd = model.Bd.copy()
        Bd[:, j] = 0.0
        gains.append(design_lqr(model, spec, Bd=Bd, label=f"actuator:{name}:floating"))
    return tuple(gains)


def rate_limited(weights: FloatArray, target: FloatArray, max_step: float) -> FloatArray:
    """Move ``weights`` toward ``target`` along the straight line between them, far enough that no
    component changes by more than ``max_step``. Both are probability vectors, so the result (a convex
    combination of the two) is one too."""
    d = np.asarray(target, dtype=float) - weights
    largest = float(np.max(np.abs(d)))
    alpha = 1.0 if largest <= max_step else max_step / largest
    out: FloatArray = weights + alpha * d
    return out


@dataclass
class BlendState:
    """What the MM-FTC carries from tick to tick."""

    weights: FloatArray
    xi: float = 0.0


class MultipleModelController:
    """The posterior-blended LQR bank. :meth:`step` takes the estimate and the blend target."""

    def __init__(self, model: VehicleModel, gains: tuple[LqrGain, ...], *, blend_rate_per_s: float = 4.0,
                 probe: ProbeGenerator | None = None) -> None:
        self.model = model
        self.gains = gains
        self.probe = probe
        #: the probe added to the latest command (rad; zero without a probe)
        self.last_probe = np.zeros(model.n_actuators)
        self.K = np.stack([g.K for g in gains])             # (hypotheses, actuators, states + 1)
        self.state_index = list(gains[0].state_index)
        self._state_index = np.array(self.state_index, dtype=np.int64)
        self.w_position = gains[0].w_position
        self.dt_s = model.dt_s
        self.max_step = blend_rate_per_s * model.dt_s
        self.low = model.actuators.low
        self.high = model.actuators.high
        first = np.zeros(len(gains))
        first[0] = 1.0
        self.state = BlendState(first)  # its weights are updated in place

    def outputs(self, x_est: FloatArray, climb_rate_cmd_mps: float, xi: float) -> FloatArray:
        """Every controller's unsaturated output ``-K_j [x_c - x_ref; xi]`` (hypotheses x actuators)."""
        e = x_est[self.state_index].copy()
        e[self.w_position] += climb_rate_cmd_mps  # w - w_ref with w_ref = -hdot_cmd
        z = np.append(e, xi)
        out: FloatArray = -(self.K @ z)
        return out

    def step(self, x_est: FloatArray, climb_rate_cmd_mps: float, target_weights: FloatArray, *, t_s: float = 0.0,
             failure_mass: FloatArray | None = None) -> FloatArray:
        """One control period: blend, saturate, update the integrator, add the probe. Returns the command (rad).

        ``t_s`` (vehicle time) is the probe's clock; ``failure_mass`` (per actuator, the FDI's failure mass:
        ``controller_weights()[1:]``) gates ``--probe auto`` and defaults to ``target_weights[1:]``.

        The weights move toward ``target_weights`` by :func:`rate_limited`; the command is the
        saturated ``weights @ outputs(x_est, climb_rate_cmd_mps, xi)``; ``xi`` integrates the
        climb-rate error unless that would push a saturated actuator further out. Computed in one
        compiled call (:func:`fdi_monitor.control.kernels.mm_ftc_step`)."""
        st = self.state
        command = np.empty(self.K.shape[1])
        st.xi = kernels.mm_ftc_step(
            self.K, self._state_index, self.w_position, st.weights, np.asarray(target_weights, dtype=np.float64),
            self.max_step, np.asarray(x_est, dtype=np.float64), float(climb_rate_cmd_mps), st.xi, self.low,
            self.high, self.dt_s, command,
        )
        if self.probe is not None:
            mass = np.asarray(target_weights, dtype=np.float64)[1:] if failure_mass is None else failure_mass
            self.last_probe = self.probe.signal(t_s, mass, command)
            command = np.clip(command + self.last_probe, self.low, self.high)
        return command
