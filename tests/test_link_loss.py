"""Link loss and vehicle reboot, live: real SITL and monitor processes on 127.0.0.1, with a UDP relay
between them that can cut the link.

* The link drops for 5 s of vehicle time mid-flight: every sensor is reported stale (not failed),
  nothing is declared failed, the monitor says it restarts its filter when the data returns, and an
  AHRS failure 2 s after the return is declared.
* The vehicle reboots (a new SITL process: its clock starts from zero again): the monitor says so,
  re-initialises, and detects a failure after the reboot.
"""

from __future__ import annotations

import select
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from fdi_monitor.mavlink.statustext import reassemble
from tests.conftest import ROOT, free_udp_port
from tests.procs import MavlinkRecorder, Output, monitor_events, stop_process

pytestmark = pytest.mark.network

SENSORS = ("gyro", "accel", "ahrs", "gps", "air_data")


class Relay:
    """SITL <-> monitor datagram relay on loopback; ``cut`` drops everything both ways while set."""

    def __init__(self, listen_port: int, monitor_port: int) -> None:
        self.cut = threading.Event()
        self.first_packet_at: float | None = None
        self.dropped = 0
        self._sitl_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sitl_side.bind(("127.0.0.1", listen_port))
        self._monitor_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._monitor_side.bind(("127.0.0.1", 0))
        self._monitor = ("127.0.0.1", monitor_port)
        self._sitl: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="relay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        socks = [self._sitl_side, self._monitor_side]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            for s in ready:
                data, addr = s.recvfrom(65536)
                if s is self._sitl_side:
                    self._sitl = addr
                    if self.first_packet_at is None:
                        self.first_packet_at = time.monotonic()
                if self.cut.is_set():
                    self.dropped += 1
                elif s is self._sitl_side:
                    self._monitor_side.sendto(data, self._monitor)
                elif self._sitl is not None:
                    self._sitl_side.sendto(data, self._sitl)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sitl_side.close()
        self._monitor_side.close()


def _scenario(path: Path, duration_s: float, ahrs_fault_s: float | None, seed: int) -> Path:
    text = (f'name = "link"\nduration_s = {duration_s}\nseed = {seed}\n'
            '[manoeuvre]\nclimb_start_s = 0.0\nclimb_rate_mps = 0.0\n')
    if ahrs_fault_s is not None:
        text += f'[[faults]]\ntarget = "sensor:ahrs"\nmode = "no_signal"\nstart_s = {ahrs_fault_s}\n'
    path.write_text(text)
    return path


def _sitl(scenario: Path, port: int, speedup: float) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--speedup", str(speedup),
         "--out", f"udpout:127.0.0.1:{port}"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True,
    )


class Monitor:
    """``fdi-monitor run`` on udpin, mirroring its output to a recorder; events parsed from stdout."""

    def __init__(self, port: int) -> None:
        self.listener = MavlinkRecorder(free_udp_port(), keep=frozenset({"STATUSTEXT"}))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", f"udpin:127.0.0.1:{port}",
             "--out", f"udpout:127.0.0.1:{self.listener.port}"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self.out = Output(self.proc.stdout, "monitor-stdout")
        self.err = Output(self.proc.stderr, "monitor-stderr")
        if self.out.wait_for("watching", 60.0) is None:
            raise AssertionError(f"the monitor did not start: {self.err.text()}")
        time.sleep(0.3)  # its socket is bound just after the line

    def texts(self) -> list[str]:
        return list(reassemble(m for _, m in self.listener.of("STATUSTEXT")))

    def events(self) -> list[tuple[float, str, str, str]]:
        return monitor_events(self.out.text())

    def close(self) -> None:
        stop_process(self.proc, within_s=10.0)
        self.out.close()
        self.err.close()
        self.listener.close()


@pytest.mark.timeout(120)
def test_a_five_second_link_loss_reports_stale_not_failed_and_a_later_fault_is_declared(tmp_path: Path) -> None:
    speedup = 2.0
    cut_from_s, cut_to_s, fault_s = 6.0, 11.0, 13.0  # vehicle time (= speedup x wall time since start)
    monitor_port, relay_port = free_udp_port(), free_udp_port()
    monitor = Monitor(monitor_port)
    relay = Relay(relay_port, monitor_port)
    sitl = _sitl(_scenario(tmp_path / "gap.toml", 17.0, fault_s, seed=21), relay_port, speedup)
    try:
        deadline = time.monotonic() + 60.0
        while relay.first_packet_at is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert relay.first_packet_at is not None, "no traffic from the SITL"
        start = relay.first_packet_at
        time.sleep(max(0.0, start + cut_from_s / speedup - time.monotonic()))
        relay.cut.set()
        time.sleep(max(0.0, start + cut_to_s / speedup - time.monotonic()))
        relay.cut.clear()
        sitl.wait(timeout=60.0)
        time.sleep(1.0)
    finally:
        stop_process(sitl, within_s=10.0)
        relay.close()
        monitor.close()
    assert relay.dropped > 100
    events = monitor.events()
    stale = {target for _, action, target, mode in events if action == "declared" and mode == "stale"}
    assert stale == {f"sensor:{s}" for s in SENSORS}, events
    failures = [(t, target, mode) for t, action, target, mode in events if action == "declared" and mode != "stale"]
    assert {target for _, target, _ in failures} == {"sensor:ahrs"}, events  # (its mode may change: see below)
    assert failures[0][2] == "no_signal" and fault_s <= failures[0][0] <= fault_s + 0.5
    texts = monitor.texts()
    restarts = [t for t in texts if t.startswith("FDI restart:")]
    assert len(restarts) == 1 and "ahead (link gap)" in restarts[0], texts
    assert any(t.startswith("FDI sensor:gps stale") for t in texts)
    assert "FDI sensor:ahrs no_signal p=" in " ".join(texts)


@pytest.mark.timeout(120)
def test_a_vehicle_reboot_reinitialises_the_monitor_which_says_so(tmp_path: Path) -> None:
    monitor_port = free_udp_port()
    monitor = Monitor(monitor_port)
    first = _sitl(_scenario(tmp_path / "before.toml", 6.0, None, seed=22), monitor_port, 2.0)
    try:
        assert first.wait(timeout=60.0) == 0
        second = _sitl(_scenario(tmp_path / "after.toml", 8.0, 4.0, seed=23), monitor_port, 2.0)
        try:
            assert second.wait(timeout=60.0) == 0
        finally:
            stop_process(second, within_s=10.0)
        time.sleep(1.0)
    finally:
        stop_process(first, within_s=10.0)
        monitor.close()
    texts = monitor.texts()
    restarts = [t for t in texts if t.startswith("FDI restart:")]
    assert len(restarts) == 1 and "vehicle time restarted (6.0" in restarts[0], texts
    events = monitor.events()
    failures = [(t, target, mode) for t, action, target, mode in events if action == "declared" and mode != "stale"]
    # in a still hover a dead AHRS and a dead heading channel explain the data almost equally, so the
    # declared mode may change within the target; the target is what matters here
    assert {target for _, target, _ in failures} == {"sensor:ahrs"}, (events, texts)
    assert failures[0][2] == "no_signal" and 4.0 <= failures[0][0] <= 4.5
    after_restart = events[[e[3] for e in events].index("stale") + 2 * len(SENSORS):]
    assert not [e for e in after_restart if e[3] == "stale" and e[0] < 7.5], events  # no stale burst after it
    assert "restarted" in monitor.err.text()
