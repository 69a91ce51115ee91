"""``fdi-monitor demo``: the SITL as a separate process, the monitor with MM-FTC live against it.

The SITL (``eagle-eye-sitl``) flies the paper's combined scenario on loopback UDP (it sends to the
monitor's ``udpin`` port); the monitor detects and identifies the failures, flies the vehicle through
them with the MM-FTC across the link, shows a live console view, and when the SITL's scenario ends
writes a report directory (paper-style figures, result.json, indicators.csv) and prints its path.

Ctrl-C (SIGINT, to the demo alone or to its whole process group as a terminal sends it) or SIGTERM
stops both processes within a few seconds: the monitor at once, the SITL by its PID (SIGTERM, then
SIGKILL after 2 s). What was flown so far is kept as a partial report (result.json with
``metrics.live.interrupted = true`` and indicators.csv, no figures, so the stop stays quick), a line
says so, and the command exits 130, as an interrupted command does in a shell. The SITL's own output
goes to ``sitl.log`` in the report directory.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fdi_monitor.control.reference import manoeuvre_climb_rate
from fdi_monitor.errors import ConfigError, LinkError
from fdi_monitor.fdi.decision import Event
from fdi_monitor.live.service import MonitorService, ServiceOptions
from fdi_monitor.mavlink.sensor_map import SensorMap
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.scenario import Scenario
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.trace import RunTrace


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ConsoleView:
    """Indicator bars per sensor and actuator, and events as they happen."""

    def __init__(self, service: MonitorService, *, tty: bool) -> None:
        self.service = service
        self.tty = tty
        self._lines = 0
        self._last = 0.0
        self._last_t = -1.0

    def event(self, e: Event) -> None:
        self._clear()
        # silence is not failure; a held failure is one the monitor sees but does not declare
        mark = "--" if e.mode == "stale" else {"declared": "!!", "held": "??"}.get(e.action, "ok")
        print(f"[{mark}] t={e.t_s:6.2f} s  {e.action:8s} {e.target} {e.mode} p={e.probability:.2f}", flush=True)
        self._lines = 0

    def _clear(self) -> None:
        if self.tty and self._lines:
            sys.stdout.write(f"\x1b[{self._lines}F\x1b[J")

    def refresh(self) -> None:
        now = time.monotonic()
        if now - self._last < (0.2 if self.tty else 2.0):
            return
        self._last = now
        values = self.service.indicator_values()
        rows = [f"vehicle t={self.service.pipeline.t_s:6.2f} s   failure indicators (posterior probability)"]
        for name, v in values.items():
            if name == "fdi_drops":
                continue
            bar = "#" * round(v * 30)
            rows.append(f"  {name:10s} |{bar:<30s}| {v:4.2f}")
        if self.tty:
            self._clear()
            print("\n".join(rows), flush=True)
            self._lines = len(rows)
        elif self.service.pipeline.t_s > self._last_t:  # only once the vehicle's clock has moved
            self._last_t = self.service.pipeline.t_s
            active = ", ".join(f"{t} {m}" for t, m in self.service.pipeline.active_failures()) or "none"
            print(f"  t={self.service.pipeline.t_s:6.2f} s  declared: {active}", flush=True)


SITL_STOP_S = 2.0  # after SIGTERM, time the SITL gets to exit before SIGKILL
SITL_GRACE_S = 0.5  # after a Ctrl-C, time the SITL gets to exit by itself (a terminal signals it too)


async def _watch(proc: subprocess.Popen[bytes], service: MonitorService, view: ConsoleView) -> None:
    """Refresh the view until the SITL ends (then stop the monitor) or the monitor is stopped (Ctrl-C)."""
    while proc.poll() is None and not service.stopping:
        view.refresh()
        await asyncio.sleep(0.05)
    if not service.stopping:
        await asyncio.sleep(0.3)  # let the last datagrams in
        service.stop()


def _stop_sitl(proc: subprocess.Popen[bytes], *, grace_s: float = 0.0) -> None:
    """Stop the SITL we started, by its PID: SIGTERM, then SIGKILL after :data:`SITL_STOP_S`.

    ``grace_s`` first lets it end by itself: after a terminal's Ctrl-C it is already stopping, and a
    SIGTERM landing after it has put its own handlers away would kill it mid-exit.
    """
    if grace_s > 0:
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=grace_s)
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(timeout=SITL_STOP_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


async def run_demo_async(
    model: VehicleModel, config: MonitorConfig, sensor_map: SensorMap, scenario_path: Path, scenario: Scenario,
    *, speedup: float, out: Path, tlog: Path | None, vehicle_path: Path | None = None,
) -> tuple[RunTrace, dict[str, object]]:
    port = free_udp_port()
    sitl_cmd = [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario_path), "--speedup", str(speedup),
                "--out", f"udpout:127.0.0.1:{port}", "--tlog", str(out / "sitl.tlog")]
    if vehicle_path is not None:
        sitl_cmd += ["--vehicle", str(vehicle_path)]
    service = MonitorService(model, config, sensor_map, ServiceOptions(
        link=f"udpin:127.0.0.1:{port}", ftc=True, manoeuvre=scenario.manoeuvre, tlog=tlog, record_trace=True))
    view = ConsoleView(service, tty=sys.stdout.isatty())
    service.on_event = view.event
    # The SITL's stdout and stderr go to a file: a pipe nobody reads would block it once full, and its
    # messages (a traceback, its counters at exit) are worth keeping with the report.
    with open(out / "sitl.log", "wb") as sitl_log:
        proc = subprocess.Popen(sitl_cmd, stdin=subprocess.DEVNULL, stdout=sitl_log, stderr=subprocess.STDOUT)
    print(f"demo: SITL (pid {proc.pid}) flying {scenario.name!r} at {speedup:g}x real time -> monitor on "
          f"udpin:127.0.0.1:{port} with MM-FTC", flush=True)
    try:
        await asyncio.gather(service.run(), _watch(proc, service, view))
    finally:
        _stop_sitl(proc, grace_s=SITL_GRACE_S if service.stop_signal is not None else 0.0)
    service.driver.finish()
    ramp = model.spec.controller.climb_ramp_s
    m = scenario.manoeuvre
    trace = service.driver.trace(scenario.faults, controller="mm-ftc (live)")
    trace.events = list(service.events)
    trace.climb_rate_cmd_mps = np.array([manoeuvre_climb_rate(m, x, ramp) for x in trace.t_s])
    info: dict[str, object] = {
        "sitl_pid": proc.pid, "sitl_returncode": proc.returncode, "monitor_counters": dict(service.counters),
        "decoder_counters": dict(service.decoder.counters), "control_sent": service.counters["control_sent"],
        "interrupted": service.stop_signal is not None,
    }
    if service.stop_signal is not None:
        info["signal"] = service.stop_signal.name
    return trace, info


#: What a demo report directory holds; only a directory holding nothing else is replaced by a new run.
REPORT_FILES = frozenset({"result.json", "indicators.csv", "monitor.tlog", "sitl.tlog", "sitl.log"})


def _replace_report_dir(out: Path) -> None:
    """Empty ``out`` for a new report (created if missing). Only a previous demo report (the files of
    :data:`REPORT_FILES` and figures) is removed: any other content, or a file at ``out``, is refused
    (:class:`~fdi_monitor.errors.ConfigError`) with nothing touched, so ``--out`` pointed at the
    wrong directory deletes nothing."""
    if out.is_symlink():
        raise ConfigError(f"{out}: is a symbolic link; give the report directory itself")
    if out.exists():
        if not out.is_dir():
            raise ConfigError(f"{out}: exists and is not a directory (the report is a directory)")
        foreign = sorted(p.name for p in out.iterdir()
                         if not (p.is_file() and (p.name in REPORT_FILES or p.suffix == ".png")))
        if foreign:
            shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
            raise ConfigError(f"{out}: not a demo report (it holds {shown}); choose another --out or empty it")
        shutil.rmtree(out)
    try:
        out.mkdir(parents=True)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create the report directory ({exc.strerror or exc})") from exc


def run_demo(model: VehicleModel, config: MonitorConfig, sensor_map: SensorMap, scenario_path: Path,
             scenario: Scenario, *, speedup: float, out: Path, plots: bool = True,
             vehicle_path: Path | None = None) -> Path:
    from fdi_monitor.runs import report
    from fdi_monitor.runs.metrics import metrics

    _replace_report_dir(out)
    try:
        trace, info = asyncio.run(run_demo_async(model, config, sensor_map, scenario_path, scenario,
                                                 speedup=speedup, out=out, tlog=out / "monitor.tlog",
                                                 vehicle_path=vehicle_path))
    except KeyboardInterrupt:
        # Ctrl-C before the monitor took over the signals (start-up) or after it let them go
        print("demo: interrupted; the monitor and the SITL are stopped", flush=True)
        raise
    interrupted = bool(info["interrupted"])
    if len(trace.t_s) == 0:
        if interrupted:
            print(f"demo: interrupted ({info['signal']}) before any data arrived; the monitor and the SITL "
                  f"(pid {info['sitl_pid']}) are stopped; no report", flush=True)
            raise KeyboardInterrupt
        raise LinkError(f"demo: the monitor received no data from the SITL (exit code {info['sitl_returncode']}; "
                        f"see {out / 'sitl.log'})")
    duration_s = scenario.duration_s
    if interrupted:
        # a partial report: the flight so far, and only the faults whose onset was flown
        duration_s = round(float(trace.t_s[-1]), 6)
        trace = dataclasses.replace(trace, faults=tuple(f for f in trace.faults if f.start_s <= duration_s))
    m = metrics(model, trace)
    m["live"] = info
    report.write_result(out, scenario=scenario.name, seed=scenario.seed, duration_s=duration_s,
                        trace=trace, metrics=m)
    report.write_indicators(out, trace)
    if plots and not interrupted:
        report.write_figures(out, model, trace, f"{scenario.name} (live demo, MM-FTC)")
    with contextlib.suppress(Exception):
        for row in m["faults"]:  # type: ignore[attr-defined]
            delay = f"declared after {row['delay_s']:.2f} s" if row.get("detected") else "NOT declared"
            clear = f", cleared {row['clear_delay_s']:+.2f} s after recovery" if "clear_delay_s" in row else ""
            print(f"demo: {row['target']} {row['mode']}: {delay}{clear}")
        print(f"demo: false declarations: {len(m['false_declarations'])}; "  # type: ignore[arg-type]
              f"sensors reported stale (silent link): {len(m['stale_reports'])}; "  # type: ignore[arg-type]
              f"MM-FTC commands sent: {info['control_sent']}")
    if interrupted:
        print(f"demo: interrupted ({info['signal']}) at vehicle t={duration_s:.2f} s of {scenario.duration_s:g} s; "
              f"the monitor and the SITL (pid {info['sitl_pid']}) are stopped; partial report (no figures) "
              f"written to {out.resolve()}", flush=True)
        raise KeyboardInterrupt  # the CLI's exit code for an interrupted command: 130
    print(f"demo: report written to {out.resolve()}")
    return out
