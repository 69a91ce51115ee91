"""Replay speed: ``fdi-monitor replay`` of a 10-minute SITL tlog against pymavlink merely parsing it.

    .venv/bin/python -m benchmarks.replay_speed [--minutes 10] [--repeats 3] [--out FILE]

The log is written offline, as fast as possible, by the SITL's own pieces (plant, sensors, message
encoder: what ``eagle-eye-sitl --tlog`` records of the vehicle's streams, stamped 10 ms apart) while it
flies the hover-to-climb with two sensor failures that fail and recover. Then, side by side in one run,
each ``--repeats`` times (best and median reported):

* ``pymavlink parse``: ``mavutil.mavlink_connection(LOG)`` and ``recv_msg()`` until the end (decoding
  every message, nothing else), in this process;
* ``fdi-monitor replay LOG --out DIR --no-plots``: the whole command as a user runs it (a new Python
  process: imports, configuration, loading the compiled kernels, reading, decoding, the IMM, the report);
* the same replay in-process (``fdi_monitor.runs.replay.replay``), split into reading + decoding
  (the log through ``read_tlog`` and ``TelemetryReader`` only) and the rest (the pipeline: the IMM).

Target: the whole command at >= 200x real time (10 minutes in <= 3 s) and no slower than the parse.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = """
name = "replay-speed"
duration_s = {duration}
seed = 3
[manoeuvre]
climb_start_s = 2.0
climb_rate_mps = 0.5
[[faults]]
target = "sensor:ahrs"
mode = "no_signal"
start_s = {a0}
end_s = {a1}
[[faults]]
target = "sensor:gps"
mode = "no_signal"
start_s = {g0}
end_s = {g1}
"""
T0_USEC = 1_765_000_000_000_000


def write_log(path: Path, duration_s: float) -> int:
    """Fly the scenario offline and write the vehicle's messages as the SITL sends them; returns records."""
    from pymavlink.dialects.v20 import common as mavlink2

    from fdi_monitor.config import DEFAULT_VEHICLE, load_scenario, load_vehicle
    from fdi_monitor.mavlink.tlog import TlogWriter
    from sim_bridge.messages import MessageEncoder
    from sim_bridge.sim import Simulation

    model = load_vehicle(DEFAULT_VEHICLE)
    spath = path.with_suffix(".toml")
    d = duration_s
    spath.write_text(SCENARIO.format(duration=d, a0=0.1 * d, a1=0.15 * d, g0=0.5 * d, g1=0.55 * d))
    sim = Simulation(model, load_scenario(spath, model.sensor_channels(), model.actuators.names))
    codec = mavlink2.MAVLink(None, 1, 1)
    encoder = MessageEncoder(model, codec)
    records = 0
    rate = round(model.spec.base_rate_hz)
    with TlogWriter(path) as writer:
        k = 0
        while not sim.finished:
            for m in encoder.tick_messages(sim.tick(), heartbeat=k % rate == 0):
                writer.write(m.pack(codec), T0_USEC + k * 10_000)
                records += 1
            k += 1
    return records


def parse_only_s(path: Path) -> tuple[float, int]:
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    started = time.perf_counter()
    conn = mavutil.mavlink_connection(str(path))
    n = 0
    while conn.recv_msg() is not None:
        n += 1
    conn.close()
    return time.perf_counter() - started, n


def command_s(path: Path, out: Path) -> float:
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "fdi_monitor.cli", "replay", str(path), "--out", str(out),
                           "--no-plots"], cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise RuntimeError(done.stderr)
    return wall


def in_process_s(path: Path) -> tuple[float, float]:
    """(whole replay(), reading + decoding only) in this process."""
    from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, load_monitor_config, load_vehicle
    from fdi_monitor.mavlink.fastframe import FrameDecoder
    from fdi_monitor.mavlink.sensor_map import parse_sensor_map
    from fdi_monitor.mavlink.telemetry import TelemetryReader
    from fdi_monitor.mavlink.tlog import read_tlog
    from fdi_monitor.runs.replay import replay

    model = load_vehicle(DEFAULT_VEHICLE, check_controllers=False)
    config = load_monitor_config(DEFAULT_MONITOR, n_states=model.n_states)
    smap = parse_sensor_map(None, source="<defaults>", model=model)
    started = time.perf_counter()
    replay(path, model, config, progress=False, sensor_map=smap)
    whole = time.perf_counter() - started
    started = time.perf_counter()
    decoder = TelemetryReader(model, smap)
    for _, msg in read_tlog(path, fast=FrameDecoder(smap.messages, headers_only_for_others=True)):
        decoder.decode(msg)
    return whole, time.perf_counter() - started


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--log", type=Path, help="use this log instead of writing one")
    p.add_argument("--out", type=Path, help="append the markdown results to this file")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        log = args.log
        duration = args.minutes * 60.0
        if log is None:
            log = Path(tmp) / "flight.tlog"
            started = time.perf_counter()
            records = write_log(log, duration)
            print(f"wrote {log.name}: {records} records, {log.stat().st_size} bytes, {duration:g} s of flight, "
                  f"in {time.perf_counter() - started:.1f} s", flush=True)
        parse, cmd, whole, decode = [], [], [], []
        for i in range(args.repeats):
            t, n = parse_only_s(log)
            parse.append(t)
            cmd.append(command_s(log, Path(tmp) / f"report{i}"))
            w, d = in_process_s(log)
            whole.append(w)
            decode.append(d)
            print(f"round {i + 1}: parse {t:.2f} s ({n} messages), command {cmd[-1]:.2f} s, in-process replay "
                  f"{w:.2f} s of which reading + decoding {d:.2f} s", flush=True)
    rows = [("pymavlink parse (recv_msg loop)", parse), ("`fdi-monitor replay` command (new process)", cmd),
            ("replay() in-process", whole), ("  of which read_tlog + TelemetryReader", decode)]
    lines = ["| what | best (s) | median (s) | real-time factor (best) |", "|---|---|---|---|"]
    for name, values in rows:
        best = min(values)
        lines.append(f"| {name} | {best:.2f} | {statistics.median(values):.2f} | {duration / best:.0f}x |")
    pipeline = [w - d for w, d in zip(whole, decode, strict=True)]
    lines.append(f"| replay() minus reading + decoding (the IMM pipeline) | {min(pipeline):.2f} | "
                 f"{statistics.median(pipeline):.2f} | {duration / min(pipeline):.0f}x |")
    table = "\n".join(lines)
    load = Path("/proc/loadavg").read_text().split()[0]
    print(table)
    if args.out is not None:
        with args.out.open("a") as f:
            f.write(f"\n`python -m benchmarks.replay_speed --minutes {args.minutes:g} --repeats {args.repeats}` "
                    f"({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average {load})\n\n{table}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
