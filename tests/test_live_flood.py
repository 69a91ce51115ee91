"""A hostile sender floods the live monitor's UDP port while it watches (and, with --ftc, flies) a real
SITL: its replies keep going to the vehicle, it declares nothing during the flood, counts what it
drops, and detects a failure injected after the flood. Real processes and sockets on 127.0.0.1."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from tests.conftest import ROOT, free_udp_port
from tests.procs import MavlinkRecorder, Output, monitor_events, stop_process

pytestmark = pytest.mark.network

FLOOD_RATE_HZ = 4000.0
FLOOD_FROM_S, FLOOD_TO_S, FAULT_S, DURATION_S = 2.0, 8.0, 10.0, 12.0   # vehicle time = wall time (1x)


class Flooder:
    """Sends garbage and vehicle-impersonating frames at ``rate_hz`` to ``port``; records what comes back."""

    def __init__(self, port: int, rate_hz: float) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.0)
        self.target = ("127.0.0.1", port)
        self.rate_hz = rate_hz
        self.attempted = 0
        self.sent = 0
        self.received = 0
        self._go = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="flooder", daemon=True)
        self._thread.start()

    def _datagrams(self, rng: np.random.Generator) -> list[bytes]:
        codec = mavlink2.MAVLink(None, 1, 1)   # the vehicle's ids
        out = []
        for k in range(512):
            kind = k % 4
            if kind == 0:
                out.append(rng.bytes(int(rng.integers(1, 280))))
            elif kind == 1:   # absurd readings with an hours-ahead stamp
                m = codec.attitude_encode(int(rng.integers(10**7, 4 * 10**9)), 3e38, float("nan"), 1e20, 0, 0, 0)
                out.append(bytes(m.pack(codec)))
            elif kind == 2:   # commands out of range
                m = codec.actuator_output_status_encode(int(rng.integers(10**10, 10**12)), 0x7F, [50.0] * 32)
                out.append(bytes(m.pack(codec)))
            else:             # a bit-flipped IMU frame
                b = bytearray(codec.highres_imu_encode(1, *[0.1] * 13, 0x3F, 0).pack(codec))
                b[int(rng.integers(10, len(b)))] ^= 0x10
                out.append(bytes(b))
        return out

    def _run(self) -> None:
        data = self._datagrams(np.random.default_rng(99))
        self._go.wait()
        t0 = time.monotonic()
        while not self._stop.is_set():
            due = int((time.monotonic() - t0) * self.rate_hz)
            while self.attempted < due:
                try:
                    self.sock.sendto(data[self.attempted % len(data)], self.target)
                    self.sent += 1
                except BlockingIOError:  # our own socket buffer is full: not sent, not counted
                    pass
                self.attempted += 1
            try:
                while True:
                    self.sock.recv(65536)
                    self.received += 1
            except (BlockingIOError, OSError):
                pass
            time.sleep(0.001)

    def start(self) -> None:
        self._go.set()

    def stop(self) -> None:
        self._stop.set()
        self._go.set()
        self._thread.join(2.0)

    def close(self) -> None:
        self.stop()
        self.sock.close()


@pytest.mark.timeout(120)
def test_a_udp_flood_changes_nothing_and_a_later_fault_is_declared(tmp_path: Path) -> None:
    scenario = tmp_path / "flood.toml"
    scenario.write_text(
        f'name = "flood"\nduration_s = {DURATION_S}\nseed = 31\n[manoeuvre]\nclimb_start_s = 1.0\n'
        f'climb_rate_mps = 1.0\n[[faults]]\ntarget = "sensor:ahrs"\nmode = "no_signal"\nstart_s = {FAULT_S}\n'
    )
    p_mon = free_udp_port()
    listener = MavlinkRecorder(free_udp_port(), keep=frozenset({"STATUSTEXT", "NAMED_VALUE_FLOAT"}))
    monitor = subprocess.Popen(
        [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", f"udpin:127.0.0.1:{p_mon}", "--ftc",
         "--scenario", str(scenario), "--out", f"udpout:127.0.0.1:{listener.port}", "-v"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    mon_out, mon_err = Output(monitor.stdout, "monitor-stdout"), Output(monitor.stderr, "monitor-stderr")
    flooder = Flooder(p_mon, FLOOD_RATE_HZ)
    sitl = None
    try:
        assert mon_out.wait_for("watching", 60.0) is not None, mon_err.text()
        time.sleep(0.3)
        sitl = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--out",
             f"udpout:127.0.0.1:{p_mon}"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        sitl_out = Output(sitl.stdout, "sitl-stdout")
        Output(sitl.stderr, "sitl-stderr")
        # the vehicle clock, from the monitor's indicators (their time_boot_ms is its vehicle time)
        def ticking() -> list[tuple[float, mavlink2.MAVLink_message]]:
            return [(at, m) for at, m in listener.of("NAMED_VALUE_FLOAT") if m.time_boot_ms > 0]

        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not ticking():
            time.sleep(0.02)
        assert ticking(), "the monitor never saw the vehicle"
        at, m0 = ticking()[0]
        started = at - m0.time_boot_ms / 1e3
        time.sleep(max(0.0, started + FLOOD_FROM_S - time.monotonic()))
        flooder.start()
        time.sleep(max(0.0, started + FLOOD_TO_S - time.monotonic()))
        flooder.stop()
        sitl.wait(timeout=60.0)
        time.sleep(0.5)
    finally:
        if sitl is not None:
            stop_process(sitl, within_s=10.0)
        flooder.close()
        stop_process(monitor, within_s=10.0)
        listener.close()
    out, err = mon_out.close(), mon_err.close()
    sitl_text = sitl_out.close()
    flood_s = FLOOD_TO_S - FLOOD_FROM_S
    assert flooder.sent >= 0.8 * FLOOD_RATE_HZ * flood_s, flooder.sent
    assert flooder.received == 0, "the monitor replied to the flooder"
    # the closed loop kept running across the link through the flood: the SITL flew on external control
    m = re.search(r"'external_commands': (\d+)", sitl_text)
    assert m is not None, sitl_text
    assert int(m[1]) >= 0.98 * DURATION_S * 100, sitl_text  # one command per 10 ms tick, flood or not
    events = monitor_events(out)
    failures = [(t, target, mode) for t, action, target, mode in events
                if action == "declared" and mode != "stale"]
    assert failures and failures[0][1] == "sensor:ahrs" and FAULT_S <= failures[0][0] <= FAULT_S + 0.4, events
    assert {target for _, target, _ in failures} == {"sensor:ahrs"}, events
    drops = re.search(r"(\d+) inputs dropped", out)
    assert drops is not None and int(drops[1]) > 0.5 * flooder.sent, (out, flooder.sent)
    assert "Traceback" not in err
    print(f"flood: {flooder.sent} datagrams in {flood_s:g} s, monitor dropped and counted {drops[1]}, "
          f"SITL external commands {m[1]}, first declaration {failures[0]}")
