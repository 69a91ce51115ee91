"""Report files of a run (the contract of docs/files.md): result.json, indicators.csv and paper-style figures.

Figures (in the style of Rago et al. 1998):

* ``vertical.png`` (figs. 4 and 7): vertical-rate command, vertical rate and altitude; true (solid),
  measured (dashed) and IMM-FDI estimate (dash-dotted).
* ``sensor_indicators.png`` (figs. 5 and 9): one panel per sensor, the posterior of each failure
  hypothesis, 0 to 1.
* ``actuator_indicators.png`` (fig. 8): the posterior of each actuator's floating hypothesis.
* ``euler.png`` (fig. 6): roll, pitch and yaw, true / measured / estimated.

Fault windows are shaded; declared events are marked with a vertical tick on the indicator panels.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from fdi_monitor.model.scenario import FaultSpec
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.trace import RunTrace


def fault_dicts(faults: tuple[FaultSpec, ...]) -> list[dict[str, object]]:
    return [{"target": f.target, "mode": f.label, "start_s": f.start_s, "end_s": f.end_s} for f in faults]


def write_result(
    out_dir: Path, *, scenario: str, seed: int, duration_s: float, trace: RunTrace, metrics: dict[str, object]
) -> Path:
    path = out_dir / "result.json"
    doc = {
        "scenario": scenario,
        "seed": seed,
        "duration_s": duration_s,
        "faults": fault_dicts(trace.faults),
        "events": [e.as_dict() for e in trace.events],
        "metrics": metrics,
    }
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def write_indicators(out_dir: Path, trace: RunTrace) -> Path:
    path = out_dir / "indicators.csv"
    # one %-format per row (what csv.writer wrote value by value, the same text: numbers need no quoting)
    row_format = ",".join(["%.3f", *(["%.6g"] * len(trace.columns))]) + "\r\n"
    with path.open("w", newline="") as f:
        csv.writer(f).writerow(["t_s", *trace.columns])
        for t, row in zip(trace.t_s, trace.probabilities, strict=True):
            f.write(row_format % (t, *row.tolist()))
    return path


def _shade(ax, faults: tuple[FaultSpec, ...], t_end: float, kinds: tuple[str, ...] = ("sensor", "actuator")) -> None:  # type: ignore[no-untyped-def]
    for f in faults:
        if f.kind in kinds:
            end = t_end if f.end_s is None else f.end_s
            ax.axvspan(f.start_s, end, color="orange" if f.kind == "sensor" else "red", alpha=0.10, lw=0)


def _save(fig: Any, path: Path) -> Path:
    """Lay out, write (110 dpi) and close one figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(out_dir: Path, model: VehicleModel, trace: RunTrace, title: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: list[Path] = []
    t = trace.t_s
    t_end = float(t[-1])
    air = model.sensor("air_data")
    ahrs = model.sensor("ahrs")
    ta, za = trace.samples_of("air_data")
    th, zh = trace.samples_of("ahrs")

    # --- figs. 4 / 7: vertical command, vertical rate, altitude
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    if trace.climb_rate_cmd_mps is not None:
        axes[0].plot(t, trace.climb_rate_cmd_mps, "k-")
    axes[0].set_ylabel("vertical command\n[m/s]")
    for ax, row, label in ((axes[1], 1, "vertical rate\n[m/s]"), (axes[2], 0, "altitude [m]")):
        est = air.c0[row] + trace.x_est @ air.C[row]
        if trace.x_true is not None:
            ax.plot(t, air.c0[row] + trace.x_true @ air.C[row], "b-", lw=1.2, label="true")
        if len(ta):
            ax.plot(ta, za[:, row], "g--", lw=0.9, label="measured")
        ax.plot(t, est, "r-.", lw=1.2, label="IMM-FDI estimate")
        ax.set_ylabel(label)
        ax.legend(loc="upper left", fontsize=8)
    for ax in axes:
        _shade(ax, trace.faults, t_end)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{title}: vertical command, vertical rate and altitude", fontsize=10)
    paths.append(_save(fig, out_dir / "vertical.png"))

    # --- figs. 5 / 9: sensor failure indicators, one panel per sensor
    fig, axes = plt.subplots(len(model.sensors), 1, figsize=(8, 2.0 * len(model.sensors)), sharex=True)
    for ax, s in zip(axes, model.sensors, strict=True):
        prefix = f"sensor:{s.name}:"
        for j, col in enumerate(trace.columns):
            if col.startswith(prefix) and not col.endswith(":nominal"):
                ax.plot(t, trace.probabilities[:, j], lw=1.1, label=col[len(prefix):])
        for e in trace.events:
            if e.target == f"sensor:{s.name}" and e.action in ("declared", "held"):
                ax.axvline(e.t_s, color="k" if e.action == "declared" else "tab:orange", ls=":", lw=0.8)
        _shade(ax, trace.faults, t_end, ("sensor",))
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(s.name)
        ax.grid(alpha=0.3)
        ax.legend(loc="center right", fontsize=7, ncol=2)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{title}: sensor failure indicators (posteriors; dotted: declared, orange: held)", fontsize=10)
    paths.append(_save(fig, out_dir / "sensor_indicators.png"))

    # --- fig. 8: actuator failure indicators
    fig, ax = plt.subplots(1, 1, figsize=(8, 3.2))
    for j, col in enumerate(trace.columns):
        if col.startswith("actuator:") and col.endswith(":floating"):
            ax.plot(t, trace.probabilities[:, j], lw=1.1, label=col.split(":")[1])
    for e in trace.events:
        if e.target.startswith("actuator:") and e.action == "declared":
            ax.axvline(e.t_s, color="k", ls=":", lw=0.8)
    _shade(ax, trace.faults, t_end, ("actuator",))
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("P(floating)")
    ax.set_xlabel("time [s]")
    ax.grid(alpha=0.3)
    ax.legend(loc="center right", fontsize=7, ncol=4)
    fig.suptitle(f"{title}: actuator failure indicators", fontsize=10)
    paths.append(_save(fig, out_dir / "actuator_indicators.png"))

    # --- fig. 6: Euler angles
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for row, (ax, name) in enumerate(zip(axes, ("roll", "pitch", "yaw"), strict=True)):
        est = ahrs.c0[row] + trace.x_est @ ahrs.C[row]
        if trace.x_true is not None:
            ax.plot(t, np.degrees(ahrs.c0[row] + trace.x_true @ ahrs.C[row]), "b-", lw=1.2, label="true")
        if len(th):
            meas = zh[:, row]
            if row == 2:
                meas = np.where(meas < ahrs.c0[2] - math.pi, meas + 2 * math.pi, meas)
            ax.plot(th, np.degrees(meas), "g--", lw=0.7, label="measured")
        ax.plot(t, np.degrees(est), "r-.", lw=1.2, label="IMM-FDI estimate")
        ax.set_ylabel(f"{name} [deg]")
        _shade(ax, trace.faults, t_end)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{title}: Euler angles", fontsize=10)
    paths.append(_save(fig, out_dir / "euler.png"))
    return paths
