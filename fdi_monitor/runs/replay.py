"""``fdi-monitor replay``: a recorded ``.tlog`` through the same pipeline as live, then the same report.

The log is read with :func:`~fdi_monitor.mavlink.tlog.read_tlog` (damaged stretches and a truncated
tail are skipped and counted), decoded by :class:`~fdi_monitor.mavlink.sensor_map.TelemetryReader`
(only the vehicle's own messages: a ground station's, and the monitor's own compid-191 traffic that
MAVProxy logs too, are ignored) and fed to :class:`~fdi_monitor.fdi.pipeline.FdiPipeline` in file
order, on vehicle time. Items the pipeline refuses (:class:`~fdi_monitor.errors.InputError`) are
counted and skipped. The trace holds one row per processed base tick, taken when the pipeline is
about to move past that tick, i.e. after every sample of the tick, as the offline simulation records.
There is no truth in a log, so the trace has no true state and the metrics only what needs none.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, TextIO

import numpy as np

from fdi_monitor.errors import FdiError, InputError
from fdi_monitor.fdi.pipeline import FdiPipeline, warm_up
from fdi_monitor.fdi.samples import Sample
from fdi_monitor.mavlink.fastframe import FrameDecoder
from fdi_monitor.mavlink.sensor_map import SensorMap, parse_sensor_map
from fdi_monitor.mavlink.telemetry import TelemetryReader
from fdi_monitor.mavlink.tlog import TlogStats, read_tlog
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.trace import Item, PipelineDriver, RunTrace

__all__ = ["PROGRESS_MIN_BYTES", "ReplayError", "ReplayResult", "replay", "run_replay_cli", "summary_text",
           "write_report"]

#: Logs at least this large get a progress bar (about 30 s of the SITL's streams).
PROGRESS_MIN_BYTES: Final = 1 << 20
_TICK_EPS_S: Final = 1e-6
_MAX_EXAMPLES: Final = 5
_BATCH_RECORDS: Final = 256


class ReplayError(FdiError, ValueError):
    """A log cannot be replayed: missing, empty, not a tlog, or lacking what the model needs."""


@dataclass
class ReplayResult:
    """What a replay produced: the trace (as :func:`fdi_monitor.runs.simulate.run_simulation` returns) and
    an account of everything read, dropped and refused."""

    path: Path
    trace: RunTrace
    stats: TlogStats
    decoder_counters: dict[str, int]
    samples: dict[str, int]
    commands: int
    rejected: dict[str, int]
    rejected_examples: list[str]
    wall_clock_span_s: float
    wall_time_s: float
    size_bytes: int
    restarts: tuple[str, ...] = ()   # why the pipeline started afresh (vehicle reboot, long gap), in order

    @property
    def ticks(self) -> int:
        return len(self.trace.t_s)

    @property
    def duration_s(self) -> float:
        """Vehicle time covered by the processed ticks (across restarts: the sum of the forward steps)."""
        return float(np.clip(np.diff(self.trace.t_s), 0.0, None).sum()) if self.ticks else 0.0

    def metrics_block(self) -> dict[str, object]:
        """The replay's own numbers for result.json's metrics."""
        return {
            "records": self.stats.records,
            "bytes": self.size_bytes,
            "corrupt_regions": self.stats.corrupt_regions,
            "skipped_bytes": self.stats.skipped_bytes,
            "unknown_messages": self.stats.unknown_messages,
            "truncated_tail_bytes": self.stats.truncated_tail_bytes,
            "samples": dict(self.samples),
            "commands": self.commands,
            "decoder": dict(sorted(self.decoder_counters.items())),
            "rejected": dict(sorted(self.rejected.items())),
            "ticks": self.ticks,
            "restarts": list(self.restarts),
            "vehicle_start_s": float(self.trace.t_s[0]) if self.ticks else None,
            "vehicle_end_s": float(self.trace.t_s[-1]) if self.ticks else None,
            "wall_clock_span_s": round(self.wall_clock_span_s, 6),
            "wall_time_s": round(self.wall_time_s, 3),
        }


class _Progress:
    """A progress bar on stderr by bytes read: tqdm if it is installed, else plain text."""

    def __init__(self, total_bytes: int, label: str, stream: TextIO) -> None:
        self._total = max(total_bytes, 1)
        self._label = label
        self._stream = stream
        self._done = 0
        self._shown = 0
        self._last_print = 0.0
        self._last_decile = -1
        self._tty = bool(getattr(stream, "isatty", lambda: False)())
        self._bar: Any = None
        try:
            from tqdm import tqdm
        except ImportError:
            tqdm = None
        if tqdm is not None:
            self._bar = tqdm(total=total_bytes, unit="B", unit_scale=True, desc=label, file=stream, leave=True)

    def update(self, nbytes: int, vehicle_t_s: float | None) -> None:
        self._done += nbytes
        if self._bar is not None:
            if self._done - self._shown >= 65536:
                self._bar.update(self._done - self._shown)
                self._shown = self._done
            return
        fraction = min(self._done / self._total, 1.0)
        if self._tty:
            now = time.monotonic()
            if now - self._last_print >= 0.2:
                self._last_print = now
                self._write_bar(fraction, vehicle_t_s, "\r")
        elif int(fraction * 10) > self._last_decile:
            self._last_decile = int(fraction * 10)
            self._write_bar(fraction, vehicle_t_s, "")

    def _write_bar(self, fraction: float, vehicle_t_s: float | None, prefix: str) -> None:
        width = 30
        filled = round(fraction * width)
        t = "" if vehicle_t_s is None else f"  t={vehicle_t_s:8.2f} s"
        end = "" if self._tty else "\n"
        self._stream.write(f"{prefix}{self._label}: [{'#' * filled}{'.' * (width - filled)}] {fraction:4.0%}{t}{end}")
        self._stream.flush()

    def close(self, vehicle_t_s: float | None) -> None:
        if self._bar is not None:
            self._bar.update(self._done - self._shown)
            self._bar.close()
            return
        self._done = self._total
        if self._tty:
            self._write_bar(1.0, vehicle_t_s, "\r")
            self._stream.write("\n")
        elif self._last_decile < 10:
            self._write_bar(1.0, vehicle_t_s, "")
        self._stream.flush()


def _check_file(path: Path) -> int:
    try:
        size = path.stat().st_size
    except FileNotFoundError as exc:
        raise ReplayError(f"{path}: file not found") from exc
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read file ({exc.strerror or exc})") from exc
    if path.is_dir():
        raise ReplayError(f"{path}: expected a .tlog file, got a directory")
    if size == 0:
        raise ReplayError(f"{path}: empty file, nothing to replay")
    return size


def _missing(path: Path, model: VehicleModel, sensor_map: SensorMap, decoder: TelemetryReader) -> list[str]:
    """One phrase per sensor (and the actuator stream) the log yielded nothing usable for."""
    vehicle = f"system {decoder.vehicle_sysid} component {decoder.vehicle_compid}"
    out = []
    wanted = [(s.name, sensor_map.message_of(s.name)) for s in model.sensors]
    wanted.append(("actuators", sensor_map.actuators.message))
    for name, message in wanted:
        if decoder.decoded[name]:
            continue
        if decoder.seen[message]:
            reasons = ", ".join(f"{k} {v}" for k, v in sorted(decoder.counters.items()) if k.endswith(f":{name}"))
            out.append(f"no usable {message} ({name}): {decoder.seen[message]} arrived from the vehicle"
                       + (f" but all were dropped ({reasons})" if reasons else " but none carried a sample"))
            continue
        others = sorted({(s, c) for (s, c, t) in decoder.foreign if t == message})
        hint = ""
        if others:
            hint = " (it came only from " + ", ".join(f"system {s} component {c}" for s, c in others) + ")"
        out.append(f"no {message} ({name}) from the vehicle, {vehicle}, in {path.name}{hint}")
    return out


def replay(
    path: str | os.PathLike[str],
    model: VehicleModel,
    config: MonitorConfig,
    *,
    progress: bool,
    sensor_map: SensorMap | None = None,
    vehicle_sysid: int = 1,
    vehicle_compid: int = 1,
    progress_stream: TextIO | None = None,
) -> ReplayResult:
    """Replay the tlog at ``path`` through a fresh :class:`FdiPipeline`.

    Parameters
    ----------
    path
        The ``.tlog`` file.
    model, config
        The vehicle model and monitor configuration (as for ``simulate``).
    progress
        Show a progress bar on stderr (only for logs of at least :data:`PROGRESS_MIN_BYTES`).
    sensor_map
        Which fields carry which channels (default: the docs/mavlink.md sensor table).
    vehicle_sysid, vehicle_compid
        The vehicle whose messages are used; everything else is ignored.
    progress_stream
        Where the progress bar goes (default: stderr).

    Raises
    ------
    ReplayError
        The file is missing, empty or unreadable, holds no decodable MAVLink, or lacks a sensor's or
        the actuators' messages (the message names each one and its MAVLink message).
    """
    p = Path(path)
    size = _check_file(p)
    smap = sensor_map if sensor_map is not None else parse_sensor_map(None, source="<defaults>", model=model)
    decoder = TelemetryReader(model, smap, vehicle_sysid=vehicle_sysid, vehicle_compid=vehicle_compid)
    warm_up(model, config)  # load the compiled kernels before the clock starts, as the live service does
    pipe = FdiPipeline(model, config)
    driver = PipelineDriver(pipe)
    stats = TlogStats()
    rejected: Counter[str] = Counter()
    examples: list[str] = []
    bar = _Progress(size, p.name, progress_stream or sys.stderr) if progress and size >= PROGRESS_MIN_BYTES else None
    first_stamp = last_stamp = math.nan

    def feed(items: list[Item]) -> None:
        for item in items:
            try:
                driver.feed(item)  # a reboot or a long gap in the log restarts it, as the live monitor does
            except InputError as exc:
                key = f"sample:{item.sensor}" if isinstance(item, Sample) else "command"
                rejected[key] += 1
                if len(examples) < _MAX_EXAMPLES:
                    examples.append(str(exc))

    t_start = time.perf_counter()
    try:
        # decoded a batch of records at a time, then fed in the same order: the decoder never sees the
        # pipeline, so this changes nothing but speed (one loop's code and data stay in the caches
        # instead of alternating with the other's: about 15 % of the replay here)
        batch: list[Item] = []
        for n, (stamp_s, msg) in enumerate(read_tlog(p, stats, fast=FrameDecoder(smap.messages,
                                                                                 headers_only_for_others=True))):
            if n == 0:
                first_stamp = stamp_s
            last_stamp = stamp_s
            if bar is not None:
                bar.update(len(msg.get_msgbuf()) + 8, decoder.vehicle_time_s)
            batch.extend(decoder.decode(msg))
            if n % _BATCH_RECORDS == _BATCH_RECORDS - 1:
                feed(batch)
                batch.clear()
        feed(batch)
    except OSError as exc:
        raise ReplayError(f"{p}: cannot read file ({exc.strerror or exc})") from exc
    finally:
        if bar is not None:
            bar.close(decoder.vehicle_time_s)
    driver.finish()
    wall = time.perf_counter() - t_start

    if stats.records == 0:
        raise ReplayError(
            f"{p}: not a tlog: no decodable MAVLink record in {size} bytes "
            f"({stats.skipped_bytes} bytes skipped as corrupt, {stats.truncated_tail_bytes} as a truncated tail)"
        )
    if not sum(decoder.seen.values()) and stats.skipped_bytes > size // 2:
        raise ReplayError(
            f"{p}: not a tlog: only {size - stats.skipped_bytes} of {size} bytes decode as MAVLink and none of "
            "it is vehicle telemetry"
        )
    missing = _missing(p, model, smap, decoder)
    if missing:
        raise ReplayError(f"{p}: cannot replay, the model needs every sensor and the actuator commands: "
                          + "; ".join(missing))

    trace = driver.trace()
    return ReplayResult(
        path=p,
        trace=trace,
        stats=stats,
        decoder_counters=dict(decoder.counters),
        samples={s.name: decoder.decoded[s.name] for s in model.sensors},
        commands=decoder.decoded["actuators"],
        rejected=dict(rejected),
        rejected_examples=examples,
        wall_clock_span_s=0.0 if math.isnan(first_stamp) else last_stamp - first_stamp,
        wall_time_s=wall,
        size_bytes=size,
        restarts=tuple(driver.restarts),
    )


# --------------------------------------------------------------------------------------------------
# Command line


def _replay_metrics(model: VehicleModel, result: ReplayResult) -> dict[str, object]:
    """The scorer's metrics without truth: no faults are known, so detection scoring does not apply (every
    declaration would count as "false"); what remains plus the replay's own account."""
    from fdi_monitor.runs.metrics import metrics

    m = metrics(model, result.trace)
    m.pop("false_declarations", None)
    m.pop("all_faults_identified", None)
    m["declarations"] = sum(1 for e in result.trace.events if e.action == "declared")
    m["replay"] = result.metrics_block()
    return m


def _summary(result: ReplayResult, out: Path, figures: list[Path]) -> str:
    trace = result.trace
    speed = result.duration_s / result.wall_time_s if result.wall_time_s > 0 else math.inf
    s = result.stats
    lines = [
        f"replay {result.path.name}: {s.records} records, {result.duration_s:.2f} s of vehicle time "
        f"({result.ticks} ticks) in {result.wall_time_s:.2f} s ({speed:.0f}x real time)",
    ]
    for reason in result.restarts:
        lines.append(f"  restarted the filter: {reason}")
    for e in trace.events:
        lines.append(f"  t={e.t_s:7.2f} s  {e.action:8s} {e.target} {e.mode} p={e.probability:.3f}")
    if not trace.events:
        lines.append("  no events")
    damaged = []
    if s.corrupt_regions:
        damaged.append(f"{s.corrupt_regions} corrupt region(s), {s.skipped_bytes} bytes skipped")
    if s.unknown_messages:
        damaged.append(f"{s.unknown_messages} unknown message(s)")
    if s.truncated_tail_bytes:
        damaged.append(f"truncated tail of {s.truncated_tail_bytes} bytes")
    dropped = {k: v for k, v in result.decoder_counters.items() if not k.startswith("ignored_")}
    if dropped:
        damaged.append("dropped " + ", ".join(f"{k} {v}" for k, v in sorted(dropped.items())))
    if result.rejected:
        damaged.append("refused by the pipeline " + ", ".join(f"{k} {v}" for k, v in sorted(result.rejected.items())))
    lines.append("  log: " + ("; ".join(damaged) if damaged else "clean"))
    names = ", ".join(["result.json", "indicators.csv", *(f.name for f in figures)])
    lines.append(f"report: {out}/ ({names})")
    return "\n".join(lines)


def write_report(out: Path, model: VehicleModel, result: ReplayResult, *, plots: bool) -> list[Path]:
    """result.json, indicators.csv and (with ``plots``) the figures of a replay in ``out`` (created);
    returns the figures. Raises :class:`ReplayError` if the directory cannot be written."""
    from fdi_monitor.runs import report

    tlog = result.path
    try:
        out.mkdir(parents=True, exist_ok=True)
        m = _replay_metrics(model, result)
        report.write_result(out, scenario=tlog.name, seed=0, duration_s=round(result.duration_s, 6),
                            trace=result.trace, metrics=m)
        report.write_indicators(out, result.trace)
        return report.write_figures(out, model, result.trace, f"replay of {tlog.name}") if plots else []
    except OSError as exc:
        raise ReplayError(f"{out}: cannot write the report ({exc.strerror or exc})") from exc


def summary_text(result: ReplayResult, out: Path, figures: list[Path]) -> str:
    """The printed summary of one replay."""
    return _summary(result, out, figures)


def run_replay_cli(args: Any) -> int:
    """``fdi-monitor replay FILE.tlog --out DIR [--no-plots]``.

    ``args`` carries ``tlog`` (Path), ``out`` (Path), ``no_plots`` (bool) and optionally ``vehicle``,
    ``config`` (Paths; the bundled files by default), ``sysid`` / ``compid`` (the vehicle, default
    1 / 1). The sensor map comes from the config file's ``[sensor_map]`` section (defaults: docs/mavlink.md).
    Writes result.json, indicators.csv and (unless ``no_plots``) the figures; prints a summary.
    Returns 0, or 2 after printing ``fdi-monitor: <message>`` to stderr for any :class:`FdiError`
    (bad file, bad configuration) or a report directory that cannot be written.
    """
    from fdi_monitor.config import DEFAULT_VEHICLE, load_monitor_config, load_toml, load_vehicle, monitor_config_for

    try:
        vehicle_path = getattr(args, "vehicle", None) or DEFAULT_VEHICLE
        config_path = getattr(args, "config", None) or monitor_config_for(vehicle_path)
        model = load_vehicle(vehicle_path, check_controllers=False)  # replay flies nothing
        config = load_monitor_config(config_path, n_states=model.n_states, sensors=model.sensor_channels())
        section = load_toml(config_path).get("sensor_map")
        sensor_map = parse_sensor_map(section, source=str(config_path), model=model)
        tlog = Path(args.tlog)
        result = replay(
            tlog,
            model,
            config,
            progress=True,
            sensor_map=sensor_map,
            vehicle_sysid=int(getattr(args, "sysid", None) or 1),
            vehicle_compid=int(getattr(args, "compid", None) or 1),
        )
        out = Path(args.out)
        figures = write_report(out, model, result, plots=not args.no_plots)
    except FdiError as exc:
        print(f"fdi-monitor: {exc}", file=sys.stderr)
        return 2
    print(_summary(result, out, figures))
    return 0
