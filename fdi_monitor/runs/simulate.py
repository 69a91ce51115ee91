"""``fdi-monitor simulate``: plant + FDI in-process, deterministic, faster than real time.

The SITL's plant (:mod:`sim_bridge.sim`) produces exactly the samples and commands the live link would
carry; they go through the same :class:`~fdi_monitor.fdi.pipeline.FdiPipeline` as live and replay.
Until the fault tolerant controller exists the SITL's built-in FCS flies.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.control.ftc import MultipleModelController, design_gains
from fdi_monitor.control.reference import climb_altitude_profile
from fdi_monitor.errors import ConfigError
from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.fdi.samples import ActuatorCommand, Sample
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, Scenario
from fdi_monitor.model.vehicle import VehicleModel

FloatArray = NDArray[np.float64]


@dataclass
class RunTrace:
    """Per-tick record of a run (true state absent for replays)."""

    t_s: FloatArray
    x_est: FloatArray
    probabilities: FloatArray
    columns: tuple[str, ...]
    events: list[Event]
    faults: tuple[FaultSpec, ...]
    samples: list[Sample] = field(default_factory=list)
    x_true: FloatArray | None = None
    climb_rate_cmd_mps: FloatArray | None = None
    controller: str = "none"
    commands: FloatArray | None = None
    blend_weights: FloatArray | None = None

    def samples_of(self, sensor: str) -> tuple[FloatArray, FloatArray]:
        chosen = [s for s in self.samples if s.sensor == sensor]
        if not chosen:
            return np.empty(0), np.empty((0, 0))
        return np.array([s.t_s for s in chosen]), np.array([s.z for s in chosen])


Controller = Literal["mm-ftc", "nominal", "oracle", "fcs"]
CONTROLLERS: tuple[Controller, ...] = ("mm-ftc", "nominal", "oracle", "fcs")


def _oracle_weights(model: VehicleModel, faults: tuple[FaultSpec, ...], t_s: float) -> FloatArray:
    """One-hot on the true actuator failure's hypothesis (floating; a stuck actuator maps to its
    floating model, the nearest one the bank has), nominal otherwise."""
    w = np.zeros(model.n_actuators + 1)
    active = [f for f in faults if f.kind == "actuator" and f.active_at(t_s)]
    w[1 + model.actuators.names.index(active[0].name) if active else 0] = 1.0
    return w


def run_simulation(
    model: VehicleModel,
    config: MonitorConfig,
    scenario: Scenario,
    *,
    seed: int | None = None,
    controller: Controller = "mm-ftc",
) -> RunTrace:
    """Fly ``scenario`` with the SITL plant, run the FDI pipeline on its samples and close the loop
    with ``controller``: ``mm-ftc`` (the posterior-blended LQR bank on the FDI estimate), ``nominal``
    (the no-failure LQR on the same estimate), ``oracle`` (switches to the true failure's LQR at onset;
    an upper bound) or ``fcs`` (the SITL's built-in FCS on the true state; no reconfiguration)."""
    from sim_bridge.sim import Simulation

    if controller not in CONTROLLERS:
        raise ConfigError(f"--controller: expected one of {', '.join(CONTROLLERS)}, got {controller!r}")
    sim = Simulation(model, scenario, seed=seed)
    pipe = FdiPipeline(model, config)
    ftc = None
    if controller != "fcs":
        ftc = MultipleModelController(model, design_gains(model, model.spec.controller),
                                      blend_rate_per_s=config.ftc.blend_rate_per_s)
    nominal_w = np.zeros(model.n_actuators + 1)
    nominal_w[0] = 1.0
    n_ticks = round(scenario.duration_s * model.spec.base_rate_hz) + 1
    n = model.n_states
    t = np.empty(n_ticks)
    x_true = np.empty((n_ticks, n))
    x_est = np.empty((n_ticks, n))
    cmd = np.empty(n_ticks)
    commands = np.empty((n_ticks, model.n_actuators))
    weights = np.empty((n_ticks, model.n_actuators + 1))
    probs = np.empty((n_ticks, len(pipe.columns)))
    samples: list[Sample] = []
    for i in range(n_ticks):
        tick_samples = sim.sense()
        pipe.on_samples(tick_samples)
        estimate = pipe.estimate()
        if ftc is None:
            out = sim.actuate(None, tick_samples)
            weights[i] = nominal_w
        else:
            if controller == "mm-ftc":
                target = pipe.imm.controller_weights()
            elif controller == "oracle":
                target = _oracle_weights(model, sim.faults(), sim.t_s)
            else:
                target = nominal_w
            u = ftc.step(estimate, sim.climb_rate_cmd_mps(), target)
            weights[i] = ftc.state.weights
            out = sim.actuate(u, tick_samples)
        pipe.on_command(ActuatorCommand(out.t_s, out.command_rad))
        t[i] = out.t_s
        x_true[i] = out.x_true
        x_est[i] = estimate
        probs[i] = pipe.probabilities()
        cmd[i] = out.climb_rate_cmd_mps
        commands[i] = out.command_rad
        samples.extend(tick_samples)
    return RunTrace(t, x_est, probs, pipe.columns, list(pipe.events), sim.faults(), samples, x_true, cmd,
                    controller=controller, commands=commands, blend_weights=weights)


def control_metrics(model: VehicleModel, trace: RunTrace, manoeuvre: Manoeuvre) -> dict[str, object]:
    """Issue-4 control metrics: climb-rate RMS error from the first fault onset to the end, attitude
    and altitude excursions, and stability (attitude < 30 deg and body speeds < 20 m/s throughout)."""
    if trace.x_true is None or trace.climb_rate_cmd_mps is None:
        return {}
    ix = model.state_index
    climb = -trace.x_true[:, ix("w")]
    onset = min((f.start_s for f in trace.faults), default=0.0)
    after = trace.t_s >= onset
    ramp = model.spec.controller.climb_ramp_s
    profile = np.array([
        climb_altitude_profile(t, manoeuvre.climb_start_s, manoeuvre.climb_rate_mps, ramp) for t in trace.t_s
    ])
    attitude = float(np.degrees(np.max(np.abs(trace.x_true[:, [ix("phi"), ix("theta")]]))))
    speed = float(np.max(np.abs(trace.x_true[:, [ix("u"), ix("v"), ix("w")]])))
    return {
        "controller": trace.controller,
        "climb_rate_rms_error_mps": float(np.sqrt(np.mean((climb[after] - trace.climb_rate_cmd_mps[after]) ** 2))),
        "max_attitude_deg": attitude,
        "max_altitude_error_m": float(np.max(np.abs(trace.x_true[:, ix("h")] - profile))),
        "max_body_speed_mps": speed,
        "stable": bool(attitude < 30.0 and speed < 20.0),
    }


def _rms(values: FloatArray) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if values.size else None


def metrics(model: VehicleModel, trace: RunTrace, *, clear_within_s: float = 1.5) -> dict[str, object]:
    """Estimation errors inside and outside failure windows, and per-fault detection results."""
    out: dict[str, object] = {}
    if trace.x_true is not None:
        err = trace.x_est - trace.x_true
        inside = np.zeros(len(trace.t_s), dtype=bool)
        for f in trace.faults:
            end = np.inf if f.end_s is None else f.end_s
            inside |= (trace.t_s >= f.start_s) & (trace.t_s < end)
        ix = model.state_index
        for where, mask in (("in_failure", inside), ("outside_failure", ~inside)):
            block: dict[str, float | None] = {"h_m": _rms(err[mask, ix("h")])}
            for s in ("phi", "theta", "psi"):
                rms = _rms(err[mask, ix(s)])
                block[f"{s}_deg"] = None if rms is None else float(np.degrees(rms))
            out[f"rms_error_{where}"] = block
        out["max_abs_altitude_error_m"] = float(np.max(np.abs(err[:, ix("h")])))
    detections = []
    explained: set[int] = set()
    for f in trace.faults:
        declared = next(
            (i for i, e in enumerate(trace.events)
             if e.action == "declared" and e.target == f.target and e.mode == f.label and e.t_s >= f.start_s
             and (f.end_s is None or e.t_s < f.end_s + 1e-9)),
            None,
        )
        row: dict[str, object] = {"target": f.target, "mode": f.label, "start_s": f.start_s, "end_s": f.end_s}
        if declared is None:
            row.update(detected=False)
        else:
            explained.add(declared)
            d = trace.events[declared]
            row.update(detected=True, declared_s=d.t_s, delay_s=round(d.t_s - f.start_s, 6))
            cleared = next(
                (i for i, e in enumerate(trace.events)
                 if i > declared and e.action == "cleared" and e.target == f.target and e.mode == f.label),
                None,
            )
            if cleared is not None:
                explained.add(cleared)
                row["cleared_s"] = trace.events[cleared].t_s
                if f.end_s is not None:
                    row["clear_delay_s"] = round(trace.events[cleared].t_s - f.end_s, 6)
        detections.append(row)
    out["faults"] = detections
    # a sensor reported stale fell silent (the link, or the end of a live run): silence is not a failure,
    # so it is listed on its own, not as a false declaration
    false = [e.as_dict() for i, e in enumerate(trace.events)
             if e.action == "declared" and i not in explained and e.mode != "stale"]
    out["false_declarations"] = false
    out["stale_reports"] = [e.as_dict() for e in trace.events if e.action == "declared" and e.mode == "stale"]
    out["all_faults_identified"] = all(bool(d["detected"]) for d in detections)
    out["clear_within_s"] = clear_within_s
    return out
