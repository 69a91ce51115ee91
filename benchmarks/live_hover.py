"""A floating lon_L in pure hover, injected live through a real MAVProxy: how long until the monitor says so.

    .venv/bin/python -m benchmarks.live_hover [--runs 4] [--probe off,always] [--out FILE]

Each run: the SITL (``eagle-eye-sitl``, real time) hovers (no climb command) and sends to MAVProxy's
master link; MAVProxy fans out to the monitor (``fdi-monitor run --ftc --probe P``: the MM-FTC flies the
vehicle across the link) and to a ground station in this process. At 5 s of vehicle time the ground
station sends MAV_CMD_INJECT_FAILURE (SYSTEM_SERVO instance 3, OFF: lon_L floating) through MAVProxy.
Measured per run: the first declaration on ``actuator:lon_L`` (mode and delay from the injection, in
vehicle time), and every other declaration. Run k uses SITL seed k, the same seeds for every probe
setting. Target (issue 13): declared within 2 s.
"""

from __future__ import annotations

import argparse
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink import mavutil

from fdi_monitor.runs.demo import free_udp_port

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = """
name = "live-hover"
duration_s = {duration}
seed = 1
[manoeuvre]
climb_start_s = 0.0
climb_rate_mps = 0.0
"""
INJECT_AT_S = 5.0
EVENT = re.compile(r"t=\s*([0-9.]+) s\s+(declared|cleared)\s+(\S+) (\S+) p=")


@dataclass
class HoverRun:
    probe: str
    seed: int
    inject_s: float | None = None
    lon_l: tuple[float, str] | None = None          # (vehicle time, mode) of the first lon_L declaration
    others: list[tuple[float, str, str]] = field(default_factory=list)

    @property
    def delay_s(self) -> float | None:
        if self.lon_l is None or self.inject_s is None:
            return None
        return self.lon_l[0] - self.inject_s


def _mavproxy() -> str:
    found = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
    if not Path(found).exists():
        raise SystemExit("live_hover: MAVProxy (PyPI MAVProxy) is not installed")
    return found


def _stop(proc: subprocess.Popen[str], sig: int = signal.SIGINT) -> str:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out or ""


def fly(probe: str, seed: int, duration_s: float, work: Path) -> HoverRun:
    scenario = work / "hover.toml"
    scenario.write_text(SCENARIO.format(duration=duration_s))
    p_master, p_mon, p_gcs = free_udp_port(), free_udp_port(), free_udp_port()
    state = work / f"mavproxy-{probe}-{seed}"
    state.mkdir()
    run = HoverRun(probe, seed)
    router = subprocess.Popen(
        [sys.executable, _mavproxy(), f"--master=udpin:127.0.0.1:{p_master}", f"--out=udpout:127.0.0.1:{p_mon}",
         f"--out=udpout:127.0.0.1:{p_gcs}", "--daemon", "--nowait", "--default-modules=link",
         f"--state-basedir={state}"],
        cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, text=True)
    monitor = subprocess.Popen(
        [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", f"udpin:127.0.0.1:{p_mon}", "--ftc",
         "--scenario", str(scenario), "--probe", probe],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_gcs}", source_system=255, source_component=190)
    sitl = None
    try:
        assert monitor.stdout is not None
        line = monitor.stdout.readline()
        if "watching" not in line:
            raise RuntimeError(f"monitor did not start: {line}")
        time.sleep(1.0)  # MAVProxy binds its ports
        sitl = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--seed", str(seed),
             "--out", f"udpout:127.0.0.1:{p_master}"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True)
        deadline = time.monotonic() + duration_s + 20.0
        last_hb = 0.0
        while time.monotonic() < deadline and sitl.poll() is None:
            if time.monotonic() - last_hb > 0.5:
                gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                last_hb = time.monotonic()
            m = gcs.recv_match(type="ATTITUDE", blocking=True, timeout=0.05)
            if m is not None and run.inject_s is None and m.time_boot_ms >= INJECT_AT_S * 1e3:
                gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                          mavutil.mavlink.FAILURE_UNIT_SYSTEM_SERVO,
                                          mavutil.mavlink.FAILURE_TYPE_OFF, 3, 0, 0, 0, 0)
                run.inject_s = m.time_boot_ms * 1e-3
        _stop(sitl)
        out = line + _stop(monitor)
    finally:
        for proc in (sitl, monitor):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        _stop(router, signal.SIGTERM)
        gcs.close()
    for m in EVENT.finditer(out):
        t, action, target, mode = float(m[1]), m[2], m[3], m[4]
        if action != "declared" or mode == "stale":
            continue
        if target == "actuator:lon_L" and run.lon_l is None:
            run.lon_l = (t, mode)
        elif target != "actuator:lon_L":
            run.others.append((t, target, mode))
    return run


def table(runs: list[HoverRun]) -> str:
    lines = ["| probe | seed | lon_L declared (mode) | delay from injection (s) | within 2 s | other declarations |",
             "|---|---:|---|---:|---|---|"]
    for r in runs:
        delay = r.delay_s
        lines.append(f"| {r.probe} | {r.seed} | {r.lon_l[1] if r.lon_l else 'not declared'} | "
                     f"{'n/a' if delay is None else f'{delay:.2f}'} | "
                     f"{'yes' if delay is not None and delay <= 2.0 else 'no'} | "
                     f"{', '.join(f'{t:.2f} s {g} {m}' for t, g, m in r.others) or 'none'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=4, help="runs per probe setting (seeds 1..N)")
    p.add_argument("--probe", default="off,always", help="probe settings, comma-separated (off, auto, always)")
    p.add_argument("--duration-s", type=float, default=12.0)
    p.add_argument("--out", type=Path, help="append the table to this file")
    args = p.parse_args(argv)
    probes = args.probe.split(",")
    if not set(probes) <= {"off", "auto", "always"} or args.runs < 1:
        p.error("--probe: off, auto or always, comma-separated; --runs: at least 1")
    runs = []
    with tempfile.TemporaryDirectory(prefix="live-hover-") as tmp:
        for probe in probes:
            for seed in range(1, args.runs + 1):
                runs.append(fly(probe, seed, args.duration_s, Path(tmp)))
                print(runs[-1], file=sys.stderr, flush=True)
    text = (f"`python -m benchmarks.live_hover --runs {args.runs} --probe {args.probe}` "
            f"({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})\n\n" + table(runs))
    print(text)
    if args.out is not None:
        with args.out.open("a") as f:
            f.write("\n" + text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
