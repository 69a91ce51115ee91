"""Fly a scenario offline (no link), faster than real time: a record of the run, a summary, a plot."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fdi_monitor.control.reference import manoeuvre_altitude
from fdi_monitor.fdi.samples import Sample
from fdi_monitor.model.scenario import FaultSpec
from fdi_monitor.model.vehicle import FloatArray
from sim_bridge.sim import Simulation


@dataclass
class RunRecord:
    """Everything an offline run produced, as arrays over base ticks plus the samples."""

    t_s: FloatArray
    x_true: FloatArray
    command_rad: FloatArray
    climb_rate_cmd_mps: FloatArray
    samples: list[Sample] = field(default_factory=list)
    faults: tuple[FaultSpec, ...] = ()

    def samples_of(self, sensor: str) -> tuple[FloatArray, FloatArray]:
        """``(times, readings)`` of one sensor."""
        chosen = [s for s in self.samples if s.sensor == sensor]
        return np.array([s.t_s for s in chosen]), np.array([s.z for s in chosen])


def fly(sim: Simulation) -> RunRecord:
    """Run the simulation to the end of its scenario with the built-in FCS."""
    n_ticks = round(sim.scenario.duration_s * sim.model.spec.base_rate_hz) + 1
    n, m = sim.model.n_states, sim.model.n_actuators
    t = np.empty(n_ticks)
    x = np.empty((n_ticks, n))
    u = np.empty((n_ticks, m))
    cmd = np.empty(n_ticks)
    samples: list[Sample] = []
    for i in range(n_ticks):
        out = sim.tick()
        t[i], x[i], u[i], cmd[i] = out.t_s, out.x_true, out.command_rad, out.climb_rate_cmd_mps
        samples.extend(out.samples)
    return RunRecord(t, x, u, cmd, samples, sim.faults())


def summary(sim: Simulation, rec: RunRecord) -> str:
    """A short human-readable account of the run."""
    model = sim.model
    ix = model.state_index
    att = np.degrees(np.abs(rec.x_true[:, [ix("phi"), ix("theta")]])).max()
    speed = np.abs(rec.x_true[:, [ix("u"), ix("v"), ix("w")]]).max()
    m = sim.scenario.manoeuvre
    ramp = model.spec.controller.climb_ramp_s
    h_ref = np.array([manoeuvre_altitude(m, t, ramp) for t in rec.t_s])
    h_err = np.abs(rec.x_true[:, ix("h")] - h_ref).max()
    climb = -rec.x_true[:, ix("w")]
    tail = rec.t_s >= rec.t_s[-1] - 2.0
    counts = {s.name: sum(1 for x in rec.samples if x.sensor == s.name) for s in model.sensors}
    sat = np.mean(np.any((rec.command_rad <= model.actuators.low + 1e-12)
                         | (rec.command_rad >= model.actuators.high - 1e-12), axis=1))
    lines = [
        f"scenario {sim.scenario.name!r} seed {sim.seed}: {rec.t_s[-1]:.2f} s flown, "
        f"plant derivative scatter {sim.scenario.plant.derivative_scatter:.0%}",
        "faults: " + (", ".join(
            f"{f.target} {f.label} {f.start_s:g}-{'end' if f.end_s is None else f'{f.end_s:g}'} s" for f in rec.faults
        ) or "none"),
        f"climb rate: commanded {m.climb_rate_mps:+.2f} m/s from {m.climb_start_s:g} s, "
        f"flown {climb[tail].mean():+.2f} m/s over the last 2 s",
        f"altitude: gained {rec.x_true[-1, ix('h')]:.1f} m (profile {h_ref[-1]:.1f} m), "
        f"max error against the profile {h_err:.2f} m",
        f"max |roll|,|pitch| {att:.2f} deg, max body speed {speed:.2f} m/s, "
        f"actuator saturation on {sat:.1%} of ticks",
        "samples: " + ", ".join(f"{k} {v}" for k, v in counts.items()),
    ]
    return "\n".join(lines)


def plot(sim: Simulation, rec: RunRecord, path: Path) -> Path:
    """Paper-style stacked panels: climb command and rate, altitude, attitude, actuators; true (solid)
    and measured (dashed) with fault windows shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = sim.model
    ix = model.state_index
    fig, axes = plt.subplots(5, 1, figsize=(9, 12), sharex=True)
    t = rec.t_s
    ta, za = rec.samples_of("air_data")
    th, zh = rec.samples_of("ahrs")
    tg, zg = rec.samples_of("gps")
    c0_h = model.sensor("air_data").c0[0]
    c0_psi = model.sensor("ahrs").c0[2]

    ax = axes[0]
    ax.plot(t, rec.climb_rate_cmd_mps, "k:", label="command")
    ax.plot(t, -rec.x_true[:, ix("w")], "b-", label="true")
    if len(ta):
        ax.plot(ta, za[:, 1], "r--", lw=0.8, label="measured (air data)")
    ax.set_ylabel("vertical rate\n[m/s]")
    ax = axes[1]
    ax.plot(t, rec.x_true[:, ix("h")] + c0_h, "b-", label="true")
    if len(ta):
        ax.plot(ta, za[:, 0], "r--", lw=0.8, label="measured (air data)")
    ax.set_ylabel("altitude [m]")
    ax = axes[2]
    for name, colour, col in (("phi", "b", 0), ("theta", "g", 1)):
        ax.plot(t, np.degrees(rec.x_true[:, ix(name)]), f"{colour}-", label=f"{name} true")
        if len(th):
            ax.plot(th, np.degrees(zh[:, col]), f"{colour}--", lw=0.6, label=f"{name} measured")
    ax.set_ylabel("roll, pitch\n[deg]")
    ax = axes[3]
    ax.plot(t, np.degrees(rec.x_true[:, ix("psi")] + c0_psi), "b-", label="psi true")
    if len(th):
        ax.plot(th, np.degrees(zh[:, 2]), "b--", lw=0.6, label="psi measured")
    if len(tg):
        ax2 = ax.twinx()
        ax2.plot(tg, zg[:, 0], "m--", lw=0.6, label="vn measured")
        ax2.plot(tg, zg[:, 1], "c--", lw=0.6, label="ve measured")
        ax2.set_ylabel("ground speed [m/s]")
        ax2.legend(loc="lower right", fontsize=7)
    ax.set_ylabel("heading [deg]")
    ax = axes[4]
    for j, name in enumerate(model.actuators.names):
        ax.plot(t, np.degrees(rec.command_rad[:, j]), lw=0.8, label=name)
    ax.set_ylabel("actuator command\n[deg from trim]")
    ax.set_xlabel("time [s]")
    for ax in axes:
        for f in rec.faults:
            end = t[-1] if f.end_s is None else f.end_s
            ax.axvspan(f.start_s, end, color="orange" if f.kind == "sensor" else "red", alpha=0.08)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, ncol=3)
    title = ", ".join(f"{f.target} {f.label}" for f in rec.faults) or "no faults"
    fig.suptitle(f"Eagle-Eye SITL, scenario {sim.scenario.name} (seed {sim.seed}): {title}\n"
                 "solid: true, dashed: measured; shaded: fault windows (orange sensor, red actuator)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
