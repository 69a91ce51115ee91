"""The fleet monitor in real time: ``eagle-eye-sitl --vehicles N`` and ``fdi-monitor run --sysid 1-N``
as two processes on 127.0.0.1, for N = 1, 10, 50, 100, 200 (or ``--fleets``).

    .venv/bin/python -m benchmarks.fleet [--fleets 1,10,50] [--duration-s 20] [--source sitl|recorded] [--out FILE]

Each vehicle flies a hover-to-climb in which the AHRS and then the GPS lose their signal and recover
(four events per vehicle). The SITL also sends everything to a recorder in this process (a second
``--out``), and the monitor mirrors its messages there (``--out``), so both streams arrive at one
socket on one clock. Measured per fleet size:

* monitor CPU: user + system time of the monitor process over wall time, from the SITL's first
  message until its end (start-up excluded), in cores (1.0 = one core busy);
* SITL CPU likewise, and its ``late_ticks`` (base ticks started more than one period late: the SITL
  itself could not keep real time);
* sample-to-STATUSTEXT latency: for each event the monitor printed (vehicle k, vehicle time t), the
  arrival at the recorder of the monitor's STATUSTEXT minus the arrival of vehicle k's last message
  stamped t (the sample that completed the decision), p50 / p99 / max over every event (not the
  ``stale`` declarations of the wall-clock watchdog once the SITL has ended: no sample causes them);
* drops: the monitor socket's kernel drop counter (``/proc/net/udp``), the monitor's own counted drops
  (queue overflow and the rest: its stop lines), and messages the monitor read against what the
  recorder counted from the SITL;
* pipeline cost per vehicle-tick: in this process, one vehicle's 10 s of items fed through the one
  drive step (``PipelineDriver``), the total divided by the base ticks (every bank, every sample:
  what each vehicle costs the monitor per base tick, excluding MAVLink decoding).

``--source recorded`` takes the SITL out of the measurement (at 50 vehicles it cannot keep real time on
this machine, and its CPU is the monitor's competitor): every vehicle's flight is first flown offline
by the SITL's own simulation and message encoder (vehicle k: system id k, seed k, the same scenario),
each base tick's messages of one vehicle packed into datagrams as the SITL sends them; then a player
thread in this process sends tick k's datagrams of every vehicle at 10 ms x k of wall time to the
monitor and the recorder. Its columns: "source CPU" is this process's (player and recorder), "late
ticks" the ticks it sent more than one period late.
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchmarks.live import process_cpu_s
from fdi_monitor.mavlink.framing import frame_length
from fdi_monitor.runs.demo import free_udp_port

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = """
name = "fleet-bench"
duration_s = {duration}
seed = 1
[manoeuvre]
climb_start_s = 2.0
climb_rate_mps = 1.0
[[faults]]
target = "sensor:ahrs"
mode = "no_signal"
start_s = {ahrs_start}
end_s = {ahrs_end}
[[faults]]
target = "sensor:gps"
mode = "no_signal"
start_s = {gps_start}
end_s = {gps_end}
"""
EVENT = re.compile(r"^(?:vehicle (\d+): )?t=\s*([0-9.]+) s\s+(declared|cleared|held)\s+\S+ (\S+)", re.M)
STOP = re.compile(r"fdi-monitor: vehicle (\d+) stopped .*?; \d+ events, (\d+) inputs dropped, \d+ restarts, "
                  r"(\d+) messages read")
# MAVLink 2 message ids and where their vehicle time is (offset, format, units per second)
_TIMED = {105: (0, "<Q", 1e6), 30: (0, "<I", 1e3), 33: (0, "<I", 1e3), 375: (0, "<Q", 1e6)}
_STATUSTEXT = 253
_MAPPED = frozenset((105, 30, 33, 74, 375))  # what the monitor's sensor map reads (its "messages read")


def _udp_drops(port: int) -> int:
    """The kernel's drop counter of the UDP socket bound to 127.0.0.1:``port`` (0 if not found)."""
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        parts = line.split()
        if parts[1].endswith(f":{port:04X}"):
            return int(parts[-1])
    return 0


@dataclass
class Recorder:
    """Counts the SITL's messages per vehicle, remembers when each (vehicle, time) last arrived, and
    time-stamps the monitor's FDI STATUSTEXTs; frames are walked by their headers (a full pymavlink
    parse of 50,000 messages a second would not keep up), only STATUSTEXT payloads are read."""

    port: int
    arrivals: dict[tuple[int, int], float] = field(default_factory=dict)
    sent: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    texts: dict[int, list[float]] = field(default_factory=lambda: defaultdict(list))
    first_at: float = 0.0

    def __post_init__(self) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16 * 1024 * 1024)
        self._sock.bind(("127.0.0.1", self.port))
        self._sock.settimeout(0.1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.monotonic()
            pos = 0
            while pos + 12 <= len(data) and data[pos] == 0xFD:  # MAVLink 2 frames, header read in place
                length = data[pos + 1]
                sysid, compid = data[pos + 5], data[pos + 6]
                msgid = data[pos + 7] | data[pos + 8] << 8 | data[pos + 9] << 16
                payload = data[pos + 10:pos + 10 + length]
                pos += frame_length(data, pos) or len(data)
                if compid == 1:
                    if not self.first_at:
                        self.first_at = now
                    if msgid in _MAPPED:
                        self.sent[sysid] += 1
                    timed = _TIMED.get(msgid)
                    if timed is not None:
                        off, fmt, per_s = timed
                        raw = (payload + bytes(8))[off:off + struct.calcsize(fmt)]
                        t_ms = round(struct.unpack(fmt, raw)[0] * 1e3 / per_s)
                        self.arrivals[(sysid, t_ms)] = now
                elif compid == 191 and msgid == _STATUSTEXT and payload[1:5] == b"FDI " \
                        and not payload[1:].startswith(b"FDI restart") and b" stale" not in payload:
                    self.texts[sysid].append(now)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()


def pipeline_cost_us_per_tick(work: Path, clock: Callable[[], float] = time.perf_counter) -> float:
    """One vehicle's 10 s of items through a fresh pipeline (the one drive step), per base tick (µs), on
    ``clock`` (wall time by default)."""
    from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, load_monitor_config, load_scenario, load_vehicle
    from fdi_monitor.fdi.pipeline import FdiPipeline, warm_up
    from fdi_monitor.fdi.samples import ActuatorCommand
    from fdi_monitor.runs.trace import PipelineDriver
    from sim_bridge.sim import Simulation

    model = load_vehicle(DEFAULT_VEHICLE)
    config = load_monitor_config(DEFAULT_MONITOR, n_states=model.n_states, sensors=[s.name for s in model.sensors])
    warm_up(model, config)
    path = work / "cost.toml"
    path.write_text(SCENARIO.format(duration=10.0, ahrs_start=2.5, ahrs_end=4.5, gps_start=5.5, gps_end=8.0))
    sim = Simulation(model, load_scenario(path, model.sensor_channels(), model.actuators.names))
    items: list[Any] = []
    ticks = 0
    while not sim.finished:
        out = sim.tick(None)
        items.extend(out.samples)
        items.append(ActuatorCommand(out.t_s, out.command_rad))
        ticks += 1
    best = float("inf")
    for _ in range(3):
        driver = PipelineDriver(FdiPipeline(model, config), record=False)
        started = clock()
        for item in items:
            driver.feed(item)
        best = min(best, clock() - started)
    return best / ticks * 1e6


def record_fleet(n: int, scenario: Path) -> list[list[bytes]]:
    """Every vehicle's flight of ``scenario`` flown offline by the SITL's own simulation and encoder: per
    base tick, the datagrams of every vehicle (vehicle k: system id k, seed k; each vehicle's messages
    of the tick packed as the SITL's links pack them)."""
    from pymavlink.dialects.v20 import common as mavlink2

    from fdi_monitor.config import DEFAULT_VEHICLE, load_scenario, load_vehicle
    from fdi_monitor.mavlink.framing import pack_datagrams
    from sim_bridge.messages import MessageEncoder
    from sim_bridge.sim import Simulation

    model = load_vehicle(DEFAULT_VEHICLE)
    spec = load_scenario(scenario, model.sensor_channels(), model.actuators.names)
    rate = round(model.spec.base_rate_hz)
    ticks: list[list[bytes]] = []
    for k in range(1, n + 1):
        sim = Simulation(model, spec, seed=spec.seed + k - 1)
        codec = mavlink2.MAVLink(None, k, 1)
        encoder = MessageEncoder(model, codec)
        i = 0
        while not sim.finished:
            messages = encoder.tick_messages(sim.tick(), heartbeat=i % rate == 0)
            if i == len(ticks):
                ticks.append([])
            ticks[i].extend(pack_datagrams([bytes(m.pack(codec)) for m in messages], 1200))
            i += 1
    return ticks


class Player:
    """Sends recorded ticks at real time (tick k at ``t0 + k dt``) to ``ports`` on 127.0.0.1, in a thread;
    counts the ticks it sent more than one period late."""

    def __init__(self, ticks: list[list[bytes]], ports: tuple[int, ...], dt_s: float = 0.01) -> None:
        self.ticks, self.ports, self.dt_s = ticks, ports, dt_s
        self.late_ticks = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def running(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        t0 = time.monotonic()
        for k, datagrams in enumerate(self.ticks):
            due = t0 + k * self.dt_s
            now = time.monotonic()
            if now < due:
                time.sleep(due - now)
            elif now > due + self.dt_s:
                self.late_ticks += 1
            for d in datagrams:
                for port in self.ports:
                    self._sock.sendto(d, ("127.0.0.1", port))
        self._sock.close()


def _percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))] if s else float("nan")


def measure(n: int, duration_s: float, work: Path, source: str = "sitl") -> dict[str, Any]:
    scenario = work / f"fleet-{n}.toml"
    d = duration_s
    scenario.write_text(SCENARIO.format(duration=d, ahrs_start=0.25 * d, ahrs_end=0.45 * d, gps_start=0.55 * d,
                                        gps_end=0.8 * d))
    link_port, rec_port = free_udp_port(), free_udp_port()
    recorded = record_fleet(n, scenario) if source == "recorded" else None
    recorder = Recorder(rec_port)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    monitor = subprocess.Popen(
        [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", f"udpin:127.0.0.1:{link_port}",
         "--sysid", f"1-{n}" if n > 1 else "1", "--out", f"udpout:127.0.0.1:{rec_port}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    sitl = None
    player = None
    lines: list[str] = []
    reader = None
    try:
        assert monitor.stdout is not None
        first = monitor.stdout.readline()
        if "watching" not in first:
            raise RuntimeError(f"monitor did not start: {first}")
        # read its output all along: a full pipe would stop the monitor (and its CPU figure with it)
        reader = threading.Thread(target=lambda: lines.extend(monitor.stdout), daemon=True)  # type: ignore[arg-type]
        reader.start()
        time.sleep(1.0 + n / 50)  # its event loop starts once every vehicle's pipeline is built
        if recorded is not None:
            player = Player(recorded, (link_port, rec_port))
            player.start()
            while not recorder.first_at and player.running():
                time.sleep(0.01)
            t0, m0, s0 = time.monotonic(), process_cpu_s(monitor.pid), time.process_time()
            while player.running():
                time.sleep(0.05)
            s1 = time.process_time()
            wall = time.monotonic() - t0
            m1 = process_cpu_s(monitor.pid)
            sitl_out = f"'late_ticks': {player.late_ticks}"
        else:
            sitl = subprocess.Popen(
                [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--vehicles", str(n),
                 "--out", f"udpout:127.0.0.1:{link_port}", "--out", f"udpout:127.0.0.1:{rec_port}"],
                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
            while not recorder.first_at and sitl.poll() is None:
                time.sleep(0.01)
            t0, m0, s0 = time.monotonic(), process_cpu_s(monitor.pid), process_cpu_s(sitl.pid)
            s1 = s0
            while sitl.poll() is None:
                try:
                    s1 = process_cpu_s(sitl.pid)
                except OSError:  # it just ended
                    break
                time.sleep(0.05)
            wall = time.monotonic() - t0
            m1 = process_cpu_s(monitor.pid)
            sitl_out = sitl.communicate()[0]
        time.sleep(0.5)
        socket_drops = _udp_drops(link_port)
        monitor.send_signal(2)
        monitor.wait(timeout=60)
        reader.join(10)
        monitor.stdout.close()
        text = first + "".join(lines)
    finally:
        recorder.close()
        for proc in (sitl, monitor):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    events: dict[int, list[float]] = defaultdict(list)
    for m in EVENT.finditer(text):
        if m[4] != "stale":  # staleness found by the wall-clock watchdog (after the SITL's end): no sample
            events[int(m[1] or 1)].append(float(m[2]))
    latencies: list[float] = []
    unmatched = 0
    for k, times in events.items():
        arrived = recorder.texts.get(k, [])
        for t_s, at in zip(times, arrived, strict=False):
            sample_at = recorder.arrivals.get((k, round(t_s * 1e3)))
            if sample_at is None:
                unmatched += 1
            else:
                latencies.append((at - sample_at) * 1e3)
        unmatched += abs(len(times) - len(arrived))
    stops = {int(m[1]): (int(m[2]), int(m[3])) for m in STOP.finditer(text)}
    if n == 1:
        one = re.search(r"; \d+ events, (\d+) inputs dropped", text)
        stops = {1: (int(one[1]) if one else -1, -1)}
    late = re.search(r"'late_ticks': (\d+)", sitl_out)
    sent = sum(recorder.sent.values())
    read = sum(r for _, r in stops.values()) if n > 1 else -1
    return {
        "vehicles": n, "wall_s": wall, "monitor_cores": (m1 - m0) / wall, "sitl_cores": (s1 - s0) / wall,
        "sitl_late_ticks": int(late[1]) if late else 0, "events": sum(len(v) for v in events.values()),
        "latency_p50_ms": _percentile(latencies, 0.5), "latency_p99_ms": _percentile(latencies, 0.99),
        "latency_max_ms": max(latencies) if latencies else float("nan"), "unmatched": unmatched,
        "socket_drops": socket_drops, "monitor_drops": sum(dd for dd, _ in stops.values()),
        "sent": sent, "read": read, "loadavg_1min": float(Path("/proc/loadavg").read_text().split()[0]),
        "source": source,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fleets", default="1,10,50,100,200")
    p.add_argument("--duration-s", type=float, default=20.0)
    p.add_argument("--out", type=Path, help="append the markdown table to this file")
    p.add_argument("--no-cost", action="store_true", help="skip the in-process pipeline cost")
    p.add_argument("--source", choices=("sitl", "recorded"), default="sitl",
                   help="the vehicles: the SITL as a process (default), or their flights recorded offline and "
                        "played at real time by this process")
    args = p.parse_args(argv)
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cost = None if args.no_cost else pipeline_cost_us_per_tick(Path(tmp))
        for n in (int(x) for x in args.fleets.split(",")):
            r = measure(n, args.duration_s, Path(tmp), args.source)
            rows.append(r)
            print(r, flush=True)
    src = "SITL" if args.source == "sitl" else "player"
    lines = [f"| vehicles | monitor CPU (cores) | {src} CPU (cores) | {src} late ticks | events | latency p50 / p99 / "
             "max (ms) | socket drops | monitor drops | messages sent / read | load avg |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        read = "" if r["read"] < 0 else f" / {r['read']}"
        lines.append(f"| {r['vehicles']} | {r['monitor_cores']:.2f} | {r['sitl_cores']:.2f} | {r['sitl_late_ticks']} | "
                     f"{r['events']} ({r['unmatched']} unmatched) | {r['latency_p50_ms']:.1f} / "
                     f"{r['latency_p99_ms']:.1f} / {r['latency_max_ms']:.1f} | {r['socket_drops']} | "
                     f"{r['monitor_drops']} | {r['sent']}{read} | {r['loadavg_1min']:.1f} |")
    table = "\n".join(lines)
    if cost is not None:
        table += f"\n\npipeline cost per vehicle-tick (one vehicle, every bank, in-process): {cost:.1f} µs\n"
    print(table)
    if args.out is not None:
        with args.out.open("a") as f:
            f.write(f"\n`python -m benchmarks.fleet --fleets {args.fleets} --duration-s {args.duration_s:g} "
                    f"--source {args.source}`"
                    f" ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})\n\n{table}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
