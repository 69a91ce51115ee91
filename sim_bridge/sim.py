"""The Eagle-Eye SITL's plant: seeded stepping, actuator faults, sensors, and the built-in FCS.

One :meth:`Simulation.tick` advances vehicle time by one base period (10 ms):

1. emit the samples due in ``(t_{k-1}, t_k]`` (state interpolated between ``x_{k-1}`` and ``x_k``,
   actuators as applied over that interval);
2. take the actuator command for ``[t_k, t_{k+1})``: the external controller's if one is given,
   otherwise the built-in FCS's (an LQR on the no-failure model using the **true** state: it stands
   in for the vehicle's own autopilot);
3. apply actuator faults (floating: no effect, i.e. the column of B is zero, or with the vehicle file's
   ``[actuators] floating_rad`` the actuator at that position; stuck: held at its value
   at onset; loss: the command scaled by the remaining effectiveness ``scale``) and step
   ``x_{k+1} = Ad x_k + Bd u_eff + w_k`` with turbulence ``w_k ~ N(0, Qd)``.

The plant may run a scattered copy of the model (``plant.derivative_scatter``) while the monitor keeps
the nominal one. Random streams are independent per purpose (scatter, turbulence, each sensor), derived
from the seed, so e.g. adding a fault does not change the turbulence a run sees.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from fdi_monitor.control.lqr import design_lqr, lqr_control
from fdi_monitor.control.reference import manoeuvre_climb_rate
from fdi_monitor.errors import ConfigError
from fdi_monitor.fdi.samples import Sample
from fdi_monitor.model.scenario import FaultSpec, Scenario
from fdi_monitor.model.vehicle import FloatArray, VehicleModel, assemble
from sim_bridge.sensors import SensorSuite


@dataclass(frozen=True)
class TickOutput:
    """What one base tick produced."""

    k: int
    t_s: float
    samples: tuple[Sample, ...]
    x_true: FloatArray              # state at t_k
    command_rad: FloatArray         # commanded actuator perturbation for [t_k, t_{k+1})
    effective_rad: FloatArray       # what the plant actually applied (after actuator faults)
    climb_rate_cmd_mps: float
    external: bool                  # the command came from an external controller
    active_faults: tuple[FaultSpec, ...]


class Simulation:
    """Plant + sensors + faults + built-in FCS for one scenario, deterministic under a seed."""

    def __init__(self, model: VehicleModel, scenario: Scenario, *, seed: int | None = None) -> None:
        self.model = model
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        streams = np.random.SeedSequence(self.seed).spawn(2 + len(model.sensors))
        scatter_rng = np.random.default_rng(streams[0])
        self._turbulence_rng = np.random.default_rng(streams[1])
        self.plant = assemble(model.spec.scattered(scatter_rng, scenario.plant.derivative_scatter))
        self._noise_sqrt = _psd_sqrt(self.plant.Qd)
        self._sensors = SensorSuite(
            self.plant.sensors,
            model.spec.base_rate_hz,
            [np.random.default_rng(s) for s in streams[2:]],
        )
        self._gain = design_lqr(model, model.spec.controller)
        self._ctrl = model.spec.controller
        self._faults: list[FaultSpec] = list(scenario.faults)
        self.k = 0
        n, m = model.n_states, model.n_actuators
        self._x = np.zeros(n)
        self._x_prev = np.zeros(n)
        self._u_prev = np.zeros(m)
        self._xi = 0.0
        self._stuck_actuators: dict[str, float] = {}

    # ---------------------------------------------------------------- time and faults
    @property
    def t_s(self) -> float:
        return self.k / self.model.spec.base_rate_hz

    @property
    def x_true(self) -> FloatArray:
        return self._x.copy()

    @property
    def finished(self) -> bool:
        return self.t_s > self.scenario.duration_s + 1e-9

    def active_faults(self, t_s: float | None = None) -> tuple[FaultSpec, ...]:
        t = self.t_s if t_s is None else t_s
        return tuple(f for f in self._faults if f.active_at(t))

    def faults(self) -> tuple[FaultSpec, ...]:
        """Every fault window so far (scheduled and injected at run time)."""
        return tuple(self._faults)

    def inject(self, fault: FaultSpec) -> None:
        """Start a fault now (run-time injection); any active fault on the same target ends first."""
        self.recover(fault.target)
        self._faults.append(replace(fault, start_s=self.t_s))

    def recover(self, target: str) -> bool:
        """End every active fault on ``target`` now (one that started this very tick never took effect
        and is dropped). Returns whether one was active."""
        now = self.t_s
        found = False
        kept = []
        for f in self._faults:
            if f.target == target and f.active_at(now):
                found = True
                if f.start_s >= now:
                    continue
                f = replace(f, end_s=now)
            kept.append(f)
        self._faults = kept
        return found

    # ---------------------------------------------------------------- stepping
    def tick(self, external_command_rad: FloatArray | None = None) -> TickOutput:
        """Advance one base period; see the module docstring for the order of events."""
        samples = self.sense()
        return self.actuate(external_command_rad, samples)

    def sense(self) -> tuple[Sample, ...]:
        """First half of a tick: the samples due in ``(t_{k-1}, t_k]``. A controller that uses them
        (the monitor's MM-FTC) then passes its command to :meth:`actuate`."""
        k, t = self.k, self.t_s
        rate = self.model.spec.base_rate_hz
        samples = []
        for index, t_sample, _ in self._sensors.due(k):
            if abs(t_sample - t) < 1e-9 or k == 0:
                x_s = self._x
            else:
                alpha = (t_sample - (k - 1) / rate) * rate
                x_s = self._x_prev + alpha * (self._x - self._x_prev)
            samples.append(self._sensors.sample(index, t_sample, x_s, self._u_prev, self.active_faults(t_sample)))
        return tuple(samples)

    def climb_rate_cmd_mps(self, t_s: float | None = None) -> float:
        """The hover-to-climb command at ``t_s`` (default: now)."""
        m = self.scenario.manoeuvre
        return manoeuvre_climb_rate(m, self.t_s if t_s is None else t_s, self._ctrl.climb_ramp_s)

    def actuate(
        self, external_command_rad: FloatArray | None = None, samples: tuple[Sample, ...] = ()
    ) -> TickOutput:
        """Second half of a tick: take the command for ``[t_k, t_{k+1})`` (external, or the built-in
        FCS's), apply actuator faults and step the plant."""
        k, t = self.k, self.t_s
        cmd_rate = self.climb_rate_cmd_mps(t)
        ranges = self.model.actuators
        fcs = lqr_control(self._gain, self._x, self._xi, cmd_rate, ranges.low, ranges.high)
        self._xi = fcs.xi_next
        external = external_command_rad is not None
        command = ranges.clip(np.asarray(external_command_rad, dtype=float)) if external else fcs.delta_rad

        active = self.active_faults(t)
        effective = self._apply_actuator_faults(command, active)
        w = self._noise_sqrt @ self._turbulence_rng.standard_normal(self.model.n_states)
        x_next = self.plant.Ad @ self._x + self.plant.Bd @ effective + w
        out = TickOutput(
            k=k,
            t_s=t,
            samples=samples,
            x_true=self._x.copy(),
            command_rad=command.copy(),
            effective_rad=effective.copy(),
            climb_rate_cmd_mps=cmd_rate,
            external=external,
            active_faults=active,
        )
        self._x_prev, self._x = self._x, x_next
        self._u_prev = effective
        self.k += 1
        return out

    def _apply_actuator_faults(self, command: FloatArray, active: Sequence[FaultSpec]) -> FloatArray:
        # a floating actuator sits at its floating position: trim (no perturbation) unless the vehicle
        # file gives floating_rad
        effective, self._stuck_actuators = apply_actuator_faults(
            command, active, self.model.actuators.names, self.model.actuators.floating_delta, self._u_prev,
            self._stuck_actuators, self.scenario.source)
        return effective


def apply_actuator_faults(
    command: FloatArray, active: Sequence[FaultSpec], names: Sequence[str], floating: FloatArray,
    previous: FloatArray, stuck: dict[str, float], source: str,
) -> tuple[FloatArray, dict[str, float]]:
    """The actuators' actual positions under the active faults (both plants, in their own units): a
    floating actuator at ``floating``, a stuck one held where it was (``previous``) when it stuck (kept
    in ``stuck``, by target), a ``loss`` at ``scale`` of its command. Returns the positions and the
    stuck actuators' held positions for the next tick; a mode neither plant simulates is a ConfigError
    naming ``source``."""
    effective = command.copy()
    stuck_now: dict[str, float] = {}
    for f in active:
        if f.kind != "actuator":
            continue
        j = names.index(f.name)
        if f.mode == "floating":
            effective[j] = floating[j]
        elif f.mode == "stuck":
            held = stuck.get(f.target, float(previous[j]))
            stuck_now[f.target] = held
            effective[j] = held
        elif f.mode == "loss" and f.scale is not None:
            effective[j] = f.scale * command[j]  # the surface (engine) gives that fraction of its effect
        else:
            raise ConfigError(f"{source}: {f.target}: actuator mode {f.mode!r} is not simulated")
    return effective, stuck_now


def _psd_sqrt(Q: FloatArray) -> FloatArray:
    """A matrix square root of a symmetric positive semi-definite ``Q`` (eigen-decomposition, so a
    singular Q is fine)."""
    vals, vecs = np.linalg.eigh(0.5 * (Q + Q.T))
    out: FloatArray = vecs * np.sqrt(np.clip(vals, 0.0, None))
    return out
