"""``fdi-monitor simulate``: plant + FDI in-process, deterministic, faster than real time.

The SITL's plant (:mod:`sim_bridge.sim`) produces exactly the samples and commands the live link would
carry; they go through the same :class:`~fdi_monitor.fdi.pipeline.FdiPipeline` as live and replay.
Until the fault tolerant controller exists the SITL's built-in FCS flies.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.control.ftc import MultipleModelController, design_gains
from fdi_monitor.control.probe import DEFAULT_PROBE, check_probe_mode, make_probe
from fdi_monitor.errors import ConfigError
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.fdi.samples import ActuatorCommand
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.scenario import FaultSpec, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.trace import PipelineDriver, RunTrace

FloatArray = NDArray[np.float64]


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
    probe: str = DEFAULT_PROBE,
) -> RunTrace:
    """Fly ``scenario`` with the SITL plant, run the FDI pipeline on its samples and close the loop
    with ``controller``: ``mm-ftc`` (the posterior-blended LQR bank on the FDI estimate), ``nominal``
    (the no-failure LQR on the same estimate), ``oracle`` (switches to the true failure's LQR at onset;
    an upper bound) or ``fcs`` (the SITL's built-in FCS on the true state; no reconfiguration).
    ``probe`` (``off``, ``auto``, ``always``; :mod:`fdi_monitor.control.probe`) adds the designed probe to
    the three LQR controllers' command (gated by the FDI's actuator posteriors for ``auto``); ``fcs``
    flies without one."""
    from sim_bridge.plants import make_simulation

    if controller not in CONTROLLERS:
        raise ConfigError(f"--controller: expected one of {', '.join(CONTROLLERS)}, got {controller!r}")
    check_probe_mode(probe)
    sim = make_simulation(model, scenario, seed=seed)
    pipe = FdiPipeline(model, config)
    ftc = None
    if controller != "fcs":
        gains = design_gains(model, model.spec.controller)
        ftc = MultipleModelController(model, gains, blend_rate_per_s=config.ftc.blend_rate_per_s,
                                      probe=make_probe(model, gains[0], config.probe, probe))
    nominal_w = np.zeros(model.n_actuators + 1)
    nominal_w[0] = 1.0
    n_ticks = round(scenario.duration_s * model.spec.base_rate_hz) + 1
    n = model.n_states
    t = np.empty(n_ticks)
    x_true = np.empty((n_ticks, n))
    cmd = np.empty(n_ticks)
    commands = np.empty((n_ticks, model.n_actuators))
    weights = np.empty((n_ticks, model.n_actuators + 1))
    driver = PipelineDriver(pipe)
    for i in range(n_ticks):
        tick_samples = sim.sense()
        for sample in tick_samples:
            driver.feed(sample)
        estimate = pipe.estimate()
        if ftc is None:
            out = sim.actuate(None, tick_samples)
            weights[i] = nominal_w
        else:
            fdi_weights = pipe.imm.controller_weights()
            if controller == "mm-ftc":
                target = fdi_weights
            elif controller == "oracle":
                target = _oracle_weights(model, sim.faults(), sim.t_s)
            else:
                target = nominal_w
            u = ftc.step(estimate, sim.climb_rate_cmd_mps(), target, t_s=sim.t_s, failure_mass=fdi_weights[1:])
            weights[i] = ftc.state.weights
            out = sim.actuate(u, tick_samples)
        driver.feed(ActuatorCommand(out.t_s, out.command_rad))
        driver.recorder.record()  # this tick's row, next to its truth: every tick has its gyro sample
        if len(driver.recorder) != i + 1:
            raise RuntimeError(f"simulation tick {i} at t={out.t_s} s: the pipeline did not advance (no sample)")
        t[i] = out.t_s
        x_true[i] = out.x_true
        cmd[i] = out.climb_rate_cmd_mps
        commands[i] = out.command_rad
    trace = driver.trace(sim.faults(), x_true=x_true, climb_rate_cmd_mps=cmd, controller=controller,
                         commands=commands, blend_weights=weights, probe="off" if ftc is None else probe)
    trace.t_s = t  # the plant's clock (the pipeline's tick times are the same grid)
    return trace
