"""The SITL's nonlinear plant: a JSBSim aircraft behind the same interface as :class:`sim_bridge.sim.Simulation`.

The vehicle file (``fdi-monitor model jsbsim``) names the aircraft and the trim condition in its
``[origin]``; the plant trims the aircraft there and flies it with JSBSim at twice the base rate (two
integration steps per base tick). One :meth:`JsbsimSimulation.tick`, as the linear plant's:

1. emit the samples due in ``(t_{k-1}, t_k]``: each sensor's noise-free reading is computed from
   JSBSim's true state (:func:`fdi_monitor.jsbsim.aircraft.readings`: body rates, specific force at the
   centre of gravity (``ax`` when the vehicle file has it), Euler angles, NED ground velocity, altitude,
   climb rate, true airspeed) and
   interpolated linearly between the two ticks around a sample time; noise (the vehicle file's sigma)
   and sensor faults come from :class:`sim_bridge.sensors.SensorSuite`, as on the linear plant;
2. take the actuator command (an external controller's, or the built-in FCS's: the LQR of the vehicle
   file on the linear model, fed the true state, as the linear SITL's, except the turbulence states: an
   autopilot does not know the gust it is in, it reacts to what the gust does to the aircraft. Fed the
   true gusts, the LQR's feedforward cancels them with the surfaces before they move the aircraft, and a
   floating surface plus a calmer gust then explains the flight as well as a working surface does);
3. apply actuator faults and run JSBSim: a floating surface goes to zero deflection (command 0), a
   floating throttle is an engine out (throttle 0 and the engine stopped), stuck holds the command at
   its value at onset. Turbulence is JSBSim's own (MIL-F-8785C, ``atmosphere/turb-type`` 3) at the
   scenario's severity, seeded from the run's seed.

The state the FCS and the scores see is the vehicle model's state computed from JSBSim's
(:func:`fdi_monitor.jsbsim.aircraft.state_of`), so everything downstream is the same as on the linear plant.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from fdi_monitor.control.lqr import design_lqr, lqr_control
from fdi_monitor.errors import ConfigError
from fdi_monitor.fdi.samples import Sample
from fdi_monitor.jsbsim.aircraft import (
    ACTUATOR_NAMES,
    COMMANDS,
    TURBULENCE_SEVERITY,
    WIND_STATES,
    TrimError,
    TrimPoint,
    readings,
    state_of,
    trimmed_fdm,
)
from fdi_monitor.model.scenario import FaultSpec, Scenario
from fdi_monitor.model.vehicle import FloatArray, VehicleModel
from sim_bridge.sensors import SensorSuite
from sim_bridge.sim import Simulation, TickOutput, apply_actuator_faults

#: JSBSim integration steps per base tick.
SUBSTEPS = 2


def jsbsim_aircraft(model: VehicleModel) -> str | None:
    """The JSBSim aircraft a vehicle file was generated from (``[origin] jsbsim_aircraft``), if any."""
    name = model.spec.origin.get("jsbsim_aircraft")
    return name if isinstance(name, str) and name else None


class JsbsimSimulation(Simulation):
    """JSBSim aircraft + sensors + faults + built-in FCS for one scenario: a :class:`sim_bridge.sim.Simulation`
    whose plant, sensor truth and FCS input are JSBSim's (time, fault bookkeeping and run-time injection
    are inherited)."""

    def __init__(self, model: VehicleModel, scenario: Scenario, *, seed: int | None = None) -> None:
        aircraft = jsbsim_aircraft(model)
        if aircraft is None:
            raise ConfigError(f"{model.source}: origin.jsbsim_aircraft: expected the JSBSim aircraft the file "
                              "was generated from (scenario plant.kind = \"jsbsim\")")
        if model.actuators.names != ACTUATOR_NAMES:
            raise ConfigError(f"{model.source}: actuators.names: expected {list(ACTUATOR_NAMES)} for a JSBSim "
                              f"plant, got {list(model.actuators.names)}")
        self.model = model
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        streams = np.random.SeedSequence(self.seed).spawn(2 + len(model.sensors))
        speed_kt = float(model.spec.origin.get("speed_kt", 0.0))
        altitude_ft = float(model.spec.origin.get("altitude_ft", 0.0))
        try:
            self._fdm: Any = trimmed_fdm(aircraft, speed_kt, altitude_ft)
        except TrimError as exc:
            raise ConfigError(f"{model.source}: {aircraft} at {speed_kt:g} kt, {altitude_ft:g} ft: {exc}") from exc
        self._fdm.set_dt(model.dt_s / SUBSTEPS)
        self.trim = TrimPoint.of(self._fdm)
        self._trim_u = np.array(self.trim.commands)
        severity = TURBULENCE_SEVERITY[scenario.plant.turbulence]
        # JSBSim's turbulence draws from its own generator: seed it from this run's turbulence stream
        self._fdm["simulation/randomseed"] = int(np.random.default_rng(streams[1]).integers(1, 2**31 - 1))
        if severity:
            self._fdm["atmosphere/turb-type"] = 3
            self._fdm["atmosphere/turbulence/milspec/severity"] = severity
        else:
            self._fdm["atmosphere/turb-type"] = 0
        self._sensors = SensorSuite(
            model.sensors, model.spec.base_rate_hz, [np.random.default_rng(s) for s in streams[2:]]
        )
        self._gain = design_lqr(model, model.spec.controller)
        self._ctrl = model.spec.controller
        self._faults: list[FaultSpec] = list(scenario.faults)
        self.k = 0
        # the actuator-lag states are the model's (first-order lags of the applied commands), kept here
        self._act_ix = np.array([model.state_index(f"d_{a}") for a in ACTUATOR_NAMES])
        self._act_Ad = model.Ad[np.ix_(self._act_ix, self._act_ix)]
        self._act_Bd = model.Bd[self._act_ix]
        self._act = np.zeros(len(ACTUATOR_NAMES))
        self._x = state_of(self._fdm, self.trim, self._act)
        self._fcs_mask = np.array([0.0 if s in WIND_STATES else 1.0 for s in model.states])
        self._accel = model.sensor("accel").channels   # ay, az or ax, ay, az (the vehicle file's)
        self._y = readings(self._fdm, self.trim, self._accel)
        self._y_prev = self._y
        self._xi = 0.0
        self._applied = self._trim_u.copy()          # absolute commands applied over the last tick
        self._stuck: dict[str, float] = {}
        self._engine_out = False

    # time, faults, inject/recover, the climb command and tick() are the linear plant's (inherited)

    # ---------------------------------------------------------------- stepping
    def sense(self) -> tuple[Sample, ...]:
        """The samples due in ``(t_{k-1}, t_k]``, from JSBSim's truth interpolated to each sample time."""
        k, t = self.k, self.t_s
        rate = self.model.spec.base_rate_hz
        samples = []
        for index, t_sample, _ in self._sensors.due(k):
            name = self.model.sensors[index].name
            if abs(t_sample - t) < 1e-9 or k == 0:
                y = self._y[name]
            else:
                alpha = (t_sample - (k - 1) / rate) * rate
                y = self._y_prev[name] + alpha * (self._y[name] - self._y_prev[name])
            samples.append(self._sensors.sample_reading(index, t_sample, y, self.active_faults(t_sample)))
        return tuple(samples)

    def actuate(
        self, external_command_rad: FloatArray | None = None, samples: tuple[Sample, ...] = ()
    ) -> TickOutput:
        """Take the command for ``[t_k, t_{k+1})``, apply actuator faults and run JSBSim one base period."""
        k, t = self.k, self.t_s
        cmd_rate = self.climb_rate_cmd_mps(t)
        ranges = self.model.actuators
        fcs = lqr_control(self._gain, self._x * self._fcs_mask, self._xi, cmd_rate, ranges.low, ranges.high)
        self._xi = fcs.xi_next
        external = external_command_rad is not None
        command = ranges.clip(np.asarray(external_command_rad, dtype=float)) if external else fcs.delta_rad
        active = self.active_faults(t)
        absolute = self._apply_actuator_faults(self._trim_u + command, active)
        fdm = self._fdm
        for name, value in zip(COMMANDS, absolute, strict=True):
            fdm[name] = float(value)
        for _ in range(SUBSTEPS):
            fdm.run()
        out = TickOutput(
            k=k,
            t_s=t,
            samples=samples,
            x_true=self._x.copy(),
            command_rad=command.copy(),
            effective_rad=absolute - self._trim_u,
            climb_rate_cmd_mps=cmd_rate,
            external=external,
            active_faults=active,
        )
        self._applied = absolute
        self._act = self._act_Ad @ self._act + self._act_Bd @ (absolute - self._trim_u)
        self._x = state_of(fdm, self.trim, self._act)
        self._y_prev, self._y = self._y, readings(fdm, self.trim, self._accel)
        self.k += 1
        return out

    def _apply_actuator_faults(self, absolute: FloatArray, active: Sequence[FaultSpec]) -> FloatArray:
        # absolute positions: a floating actuator at zero deflection; the throttle's: engine out
        out, self._stuck = apply_actuator_faults(absolute, active, self.model.actuators.names,
                                                 np.zeros_like(absolute), self._applied, self._stuck,
                                                 self.scenario.source)
        engine_out = any(f.kind == "actuator" and f.mode == "floating" and f.name == "throttle" for f in active)
        if engine_out != self._engine_out:
            self._fdm["propulsion/engine/set-running"] = 0 if engine_out else 1
            self._engine_out = engine_out
        return out
