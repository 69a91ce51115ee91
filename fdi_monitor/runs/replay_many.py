"""``fdi-monitor replay A.tlog B.tlog ... --out DIR``: many logs, one task each, on a campaign's workers.

Each log is replayed exactly as ``fdi-monitor replay LOG --out DIR/<name>`` would (``<name>``: the
file name without ``.tlog``), on whichever worker the :class:`~fdi_monitor.runs.campaign.Campaign`
gives it (``--scheduler ADDRESS``, or a local Dask cluster of ``--jobs`` processes, or serial with
``--jobs 1``). ``DIR/summary.json`` lists every log in the order given: its report directory, records,
vehicle time, events and restarts, or the error that stopped it (a log that is not a tlog, lacks a
sensor, ...), and ``DIR/summary.md`` the same as a table. Everything a run can be refused for before it
starts (missing or empty files, two logs with the same name, an unwritable DIR) is checked first,
before any worker starts or anything is written.
"""

from __future__ import annotations

import functools
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fdi_monitor.errors import ConfigError, FdiError

__all__ = ["ReplayTask", "replay_task", "run_replay_many_cli"]


@dataclass(frozen=True)
class ReplayTask:
    """One log to replay (plain strings and numbers: it travels to a worker)."""

    tlog: str
    out: str
    vehicle: str
    config: str
    sysid: int = 1
    compid: int = 1
    plots: bool = False


@functools.lru_cache(maxsize=4)
def _configuration(vehicle: str, config: str) -> tuple[Any, Any, Any]:
    from fdi_monitor.config import load_monitor_config, load_toml, load_vehicle
    from fdi_monitor.mavlink.sensor_map import parse_sensor_map

    model = load_vehicle(vehicle, check_controllers=False)
    cfg = load_monitor_config(config, n_states=model.n_states)
    smap = parse_sensor_map(load_toml(config).get("sensor_map"), source=config, model=model)
    return model, cfg, smap


def replay_task(task: ReplayTask) -> dict[str, Any]:
    """Replay one log and write its report; the row of the summary (never raises for a bad log)."""
    from fdi_monitor.runs.replay import replay, write_report

    row: dict[str, Any] = {"log": task.tlog, "report": task.out}
    started = time.perf_counter()
    try:
        model, config, smap = _configuration(task.vehicle, task.config)
        result = replay(task.tlog, model, config, progress=False, sensor_map=smap, vehicle_sysid=task.sysid,
                        vehicle_compid=task.compid)
        write_report(Path(task.out), model, result, plots=task.plots)
    except FdiError as exc:
        row["error"] = str(exc)
        return row
    row.update({
        "records": result.stats.records,
        "vehicle_s": round(result.duration_s, 6),
        "ticks": result.ticks,
        "restarts": list(result.restarts),
        "events": [e.as_dict() for e in result.trace.events],
        "replay_wall_s": round(result.wall_time_s, 3),
        "task_wall_s": round(time.perf_counter() - started, 3),
        "worker_pid": os.getpid(),
    })
    return row


def _check(tlogs: list[Path], out: Path) -> list[str]:
    problems = []
    names: dict[str, Path] = {}
    for p in tlogs:
        if not p.is_file():
            problems.append(f"{p}: file not found" if not p.exists() else f"{p}: expected a .tlog file")
        elif p.stat().st_size == 0:
            problems.append(f"{p}: empty file, nothing to replay")
        name = p.name.removesuffix(".tlog")
        if name in names:
            problems.append(f"{p}: same report name {name!r} as {names[name]} (rename one)")
        names[name] = p
    if out.exists() and not out.is_dir():
        problems.append(f"{out}: exists and is not a directory")
    return problems


def run_replay_many_cli(args: Any) -> int:
    """The command line's multi-log replay (``args.tlog``: the list of logs)."""
    from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE
    from fdi_monitor.runs.campaign import Campaign

    tlogs = [Path(t) for t in args.tlog]
    out = Path(args.out)
    vehicle = str(getattr(args, "vehicle", None) or DEFAULT_VEHICLE)
    config = str(getattr(args, "config", None) or DEFAULT_MONITOR)
    problems = _check(tlogs, out)
    if problems:
        raise ConfigError("\n".join(problems))
    _configuration(vehicle, config)  # a bad configuration fails here, before any worker starts
    tasks = [ReplayTask(str(p), str(out / p.name.removesuffix(".tlog")), vehicle, config,
                        int(getattr(args, "sysid", None) or 1), int(getattr(args, "compid", None) or 1),
                        not args.no_plots) for p in tlogs]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create the report directory ({exc.strerror or exc})") from exc
    jobs = args.jobs if args.jobs is not None else min(len(tasks), os.cpu_count() or 1)
    started = time.perf_counter()
    with Campaign(scheduler=args.scheduler, jobs=jobs) as campaign:
        print(f"replay: {len(tasks)} logs on {campaign.description}", flush=True)
        rows = campaign.map(replay_task, tasks)
    wall = time.perf_counter() - started
    summary = {"logs": rows, "wall_time_s": round(wall, 3), "runner": campaign.description}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = ["| log | report | vehicle time (s) | events | restarts | replay wall (s) | result |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {Path(r['log']).name} | | | | | | error: {r['error']} |")
        else:
            lines.append(f"| {Path(r['log']).name} | {Path(r['report']).name}/ | {r['vehicle_s']:.2f} "
                         f"| {len(r['events'])} | {len(r['restarts'])} | {r['replay_wall_s']:.2f} | ok |")
    table = "\n".join(lines)
    (out / "summary.md").write_text(f"{table}\n\n{len(rows)} logs in {wall:.2f} s on {campaign.description}\n")
    print(table)
    print(f"replay: {len(rows)} logs in {wall:.2f} s; summary: {out}/summary.json, {out}/summary.md")
    failed = [r for r in rows if "error" in r]
    for r in failed:
        print(f"fdi-monitor: {r['error']}", file=sys.stderr)
    return 2 if failed else 0
