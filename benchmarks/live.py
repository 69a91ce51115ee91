"""Live-monitor measurements on loopback: detection latency over the link, monitor CPU, replay speed.

    .venv/bin/python -m benchmarks.live [--duration-s S]

One run: the SITL (separate process, real time) flies a hover-to-climb with the AHRS failing
(no_signal) at 4 s, sending to the monitor (separate process, ``fdi-monitor run --ftc``, so the full
bank and the MM-FTC run and the closed loop crosses the link), whose events are mirrored to a
pymavlink listener in this process. Measured:

* latency: from the SITL sending the first failed sample (its tlog stamp of the first ATTITUDE at or
  after the onset) to the monitor's STATUSTEXT arriving at the listener, minus the detection delay in
  vehicle time (real time: 1 s of vehicle time is 1 s of wall time). Target: <= 20 ms.
* CPU: the monitor process's user + system time over wall time (from /proc), in the steady window
  from 1 s after the first sample reaches it (its first sensor indicator) until the SITL ends, so
  its start-up (imports, gain design, kernel loading: a few CPU seconds once) is not spread over a
  20 s run; the start-up and the whole run are reported too. Target: <= 10 % of one core.
* replay: ``fdi-monitor replay`` of the SITL's tlog, as vehicle seconds per wall second, decoding
  included (the range of three runs). Target: >= 50x.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink import mavutil

from fdi_monitor.runs.demo import free_udp_port

ROOT = Path(__file__).resolve().parent.parent
ONSET_S = 4.0
REPLAYS = 3


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime + stime


def reference_loop_s() -> float:
    """The machine's speed right now: the best of 3 runs of a fixed pure-Python loop (this 2-core VM's
    speed varies by 2x over a day; the figures scale with it)."""
    best = float("inf")
    for _ in range(3):
        started = time.perf_counter()
        total = 0
        for i in range(2_000_000):
            total += i
        best = min(best, time.perf_counter() - started)
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration-s", type=float, default=20.0)
    args = p.parse_args(argv)
    ref_before = reference_loop_s()
    with tempfile.TemporaryDirectory(prefix="fdi-live-") as tmp:
        rows, ref_after = _measure(Path(tmp), args.duration_s)
    print(f"Live measurements on 127.0.0.1 ({args.duration_s:g} s at real time; AHRS no_signal at {ONSET_S:g} s; "
          f"reference loop {ref_before:.3f} s before, {ref_after:.3f} s after)\n")
    print("| quantity | measured | target |\n|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} |")
    return 0


def _wait_ready(monitor: subprocess.Popen[str], timeout_s: float) -> None:
    """Until the monitor prints its ``watching`` line (configuration loaded, kernels warm)."""
    assert monitor.stdout is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = monitor.stdout.readline()
        if not line:
            raise RuntimeError(f"the monitor exited before it was ready (exit code {monitor.wait()})")
        if line.startswith("fdi-monitor: watching"):
            return
    raise RuntimeError(f"the monitor was not ready within {timeout_s:g} s")


def _measure(work: Path, duration_s: float) -> tuple[list[tuple[str, str, str]], float]:
    scenario = work / "live.toml"
    scenario.write_text(
        f'name = "live-bench"\nduration_s = {duration_s}\nseed = 4\n[manoeuvre]\nclimb_start_s = 2.0\n'
        f'climb_rate_mps = 2.5\n[[faults]]\ntarget = "sensor:ahrs"\nmode = "no_signal"\nstart_s = {ONSET_S}\n'
    )
    p_mon, p_listen = free_udp_port(), free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_listen}", source_system=254)
    monitor = subprocess.Popen(
        [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", f"udpin:127.0.0.1:{p_mon}", "--ftc",
         "--scenario", str(scenario), "--out", f"udpout:127.0.0.1:{p_listen}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    started_wall = time.monotonic()
    _wait_ready(monitor, 60.0)
    time.sleep(0.3)  # the link opens inside asyncio.run, just after the line
    ready_cpu, ready_wall = process_cpu_s(monitor.pid), time.monotonic() - started_wall
    sitl_tlog = work / "sitl.tlog"
    sitl = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--out", f"udpout:127.0.0.1:{p_mon}",
         "--tlog", str(sitl_tlog)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    arrival = None
    flowing_at = None                    # the first sensor indicator: samples are being processed
    cpu_trace: list[tuple[float, float]] = []  # (monotonic, monitor CPU s), every 0.25 s
    deadline = time.monotonic() + duration_s + 20.0
    while time.monotonic() < deadline and sitl.poll() is None:
        m = listener.recv_match(type=["STATUSTEXT", "NAMED_VALUE_FLOAT"], blocking=True, timeout=0.2)
        now = time.monotonic()
        if not cpu_trace or now - cpu_trace[-1][0] >= 0.25:
            cpu_trace.append((now, process_cpu_s(monitor.pid)))
        if m is None:
            continue
        if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "gyro_fail" and flowing_at is None:
            flowing_at = now
        if m.get_type() == "STATUSTEXT" and arrival is None and m.text.startswith("FDI sensor:ahrs no_signal"):
            arrival = time.time()
    cpu_trace.append((time.monotonic(), process_cpu_s(monitor.pid)))
    monitor.send_signal(signal.SIGINT)
    mon_out, _ = monitor.communicate(timeout=10)
    sitl.communicate(timeout=10)
    listener.close()

    events = re.findall(r"t=\s*([0-9.]+) s\s+declared\s+sensor:ahrs no_signal", mon_out)
    log = mavutil.mavlink_connection(str(sitl_tlog))
    sent = None
    while (m := log.recv_match(type="ATTITUDE")) is not None:
        if m.time_boot_ms >= ONSET_S * 1e3:
            sent = m._timestamp
            break
    log.close()
    rows = []
    if events and arrival is not None and sent is not None:
        delay = float(events[0]) - ONSET_S
        over = (arrival - sent) - delay
        rows.append(("latency: STATUSTEXT arrival - first failed sample sent", f"{(arrival - sent) * 1e3:.1f} ms", ""))
        rows.append(("  of which detection delay (vehicle time)", f"{delay * 1e3:.1f} ms", ""))
        rows.append(("  link + processing beyond the detection delay", f"{over * 1e3:.1f} ms", "<= 20 ms"))
    else:
        rows.append(("latency", "not measured: no declaration seen", "<= 20 ms"))
    steady = [c for c in cpu_trace if flowing_at is not None and c[0] >= flowing_at + 1.0]
    if len(steady) >= 2 and steady[-1][0] - steady[0][0] >= 5.0:
        (w0, c0), (w1, c1) = steady[0], steady[-1]
        rows.append(("monitor CPU with full bank + MM-FTC at real time (steady window)",
                     f"{(c1 - c0) / (w1 - w0) * 100:.1f} % of one core over {w1 - w0:.1f} s", "<= 10 %"))
    else:
        rows.append(("monitor CPU at real time", "not measured: no steady window of 5 s", "<= 10 %"))
    life_wall, life_cpu = cpu_trace[-1][0] - started_wall, cpu_trace[-1][1]
    rows.append(("  the monitor's whole life, start-up included",
                 f"{life_cpu / life_wall * 100:.1f} % over {life_wall:.1f} s", ""))
    rows.append(("  monitor start-up before it listens (imports, gains, kernels), once",
                 f"{ready_cpu:.2f} s CPU, {ready_wall:.2f} s wall", ""))
    inner, whole = [], []
    for k in range(REPLAYS):
        started = time.monotonic()
        out = work / f"replay{k}"
        subprocess.run([sys.executable, "-m", "fdi_monitor.cli", "replay", str(sitl_tlog), "--out", str(out),
                        "--no-plots"], cwd=ROOT, check=True, capture_output=True)
        whole.append(time.monotonic() - started)
        inner.append(json.loads((out / "result.json").read_text())["metrics"]["replay"]["wall_time_s"])
    rows.append((f"replay of the 100 Hz SITL tlog: reading, decoding, FDI ({REPLAYS} runs)",
                 f"{duration_s / max(inner):.1f}-{duration_s / min(inner):.1f}x real time "
                 f"({min(inner):.2f}-{max(inner):.2f} s for {duration_s:g} s)", ">= 50x"))
    rows.append(("  the whole `fdi-monitor replay` command, interpreter start and imports included",
                 f"{duration_s / max(whole):.1f}-{duration_s / min(whole):.1f}x ({min(whole):.2f}-{max(whole):.2f} s)",
                 ""))
    return rows, reference_loop_s()


if __name__ == "__main__":
    raise SystemExit(main())
