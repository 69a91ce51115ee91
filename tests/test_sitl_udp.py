"""The SITL as a separate process on real UDP sockets, with a pymavlink ground station (127.0.0.1 only)."""

from __future__ import annotations

import collections
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from fdi_monitor.mavlink.statustext import reassemble
from tests.conftest import ROOT, free_udp_port

pytestmark = pytest.mark.network

SCENARIO = """
name = "udp-test"
duration_s = 10.0
seed = 3
[manoeuvre]
climb_start_s = 2.0
climb_rate_mps = 2.5
"""


def _start_sitl(tmp_path: Path, port: int, *extra: str) -> subprocess.Popen[str]:
    scenario = tmp_path / "udp.toml"
    scenario.write_text(SCENARIO)
    return subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--speedup", "4",
         "--out", f"udpout:127.0.0.1:{port}", "--tlog", str(tmp_path / "run.tlog"), *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _stop(proc: subprocess.Popen[str]) -> tuple[str, str]:
    try:
        out, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return out, err


def vehicle_time_s(msg: object) -> float | None:
    t = getattr(msg, "time_usec", None)
    if t is not None:
        return float(t) * 1e-6
    t = getattr(msg, "time_boot_ms", None)
    return None if t is None else float(t) * 1e-3


def test_udp_round_trip_streams_faults_and_refusals(tmp_path: Path) -> None:
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    proc = _start_sitl(tmp_path, port)
    try:
        by_type: dict[str, list[tuple[float | None, object]]] = collections.defaultdict(list)
        order: list[tuple[str, float | None]] = []
        v2 = True
        injected = refused = garbage_sent = False
        now_s = 0.0
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and proc.poll() is None:
            msg = gcs.recv_match(blocking=True, timeout=0.5)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            v2 &= msg.get_msgbuf()[0] == 0xFD
            t = vehicle_time_s(msg)
            if msg.get_type() == "HIGHRES_IMU":
                now_s = t or now_s
            by_type[msg.get_type()].append((t, msg))
            order.append((msg.get_type(), now_s))
            if not garbage_sent and now_s >= 3.0:
                # a hostile datagram and a truncated frame straight at the SITL's socket
                raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                raw.sendto(b"\xfd\x09\x00\x00" + bytes(range(40)), next(iter(gcs.clients)))
                raw.sendto(b"\xfe\xff" * 300, next(iter(gcs.clients)))
                raw.close()
                garbage_sent = True
            if not injected and now_s >= 4.0:
                gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                          mavutil.mavlink.FAILURE_UNIT_SENSOR_MAG,
                                          mavutil.mavlink.FAILURE_TYPE_OFF, 0, 0, 0, 0, 0)
                injected = True
            if not refused and now_s >= 6.0:
                gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                          999, 1, 0, 0, 0, 0, 0)  # unknown unit
                gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                          float("nan"), 1, 0, 0, 0, 0, 0)  # malformed
                gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                          1, 0, 0, 0, 0, 0, 0)  # not simulated
                refused = True
        _, err = _stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        gcs.close()
    assert proc.returncode == 0, err
    assert v2, "every message must be MAVLink 2"

    def count(kind: str, lo: float, hi: float) -> int:
        return sum(1 for t, _ in by_type[kind] if t is not None and lo <= t < hi)

    # rates, counted on vehicle time over [1, 3) s
    assert count("HIGHRES_IMU", 1, 3) == 200
    assert count("ACTUATOR_OUTPUT_STATUS", 1, 3) == 200
    assert count("ATTITUDE", 1, 3) == 50
    assert count("GLOBAL_POSITION_INT", 1, 3) == 25
    assert sum(1 for kind, t in order if kind == "VFR_HUD" and 1.0 <= t < 3.0) == 6
    accel_fresh = [m for t, m in by_type["HIGHRES_IMU"] if t is not None and 1 <= t < 3 and m.fields_updated & 0b110]
    assert len(accel_fresh) == 100
    heartbeats = [m for _, m in by_type["HEARTBEAT"]]
    assert len(heartbeats) >= 9 and all(m.type == mavutil.mavlink.MAV_TYPE_VTOL_TILTROTOR for m in heartbeats)
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in heartbeats)

    # the injected AHRS failure changed the stream: heading about 40 deg before, noise about 0 after
    yaw_before = [m.yaw for t, m in by_type["ATTITUDE"] if t is not None and 2.0 <= t < 4.0]
    yaw_after = [m.yaw for t, m in by_type["ATTITUDE"] if t is not None and 5.0 <= t < 9.0]
    assert abs(sum(yaw_before) / len(yaw_before) - math.radians(40)) < 0.05
    assert abs(sum(yaw_after) / len(yaw_after)) < 0.01

    acks = [m for _, m in by_type["COMMAND_ACK"]]
    results = [(m.command, m.result) for m in acks]
    assert (420, mavutil.mavlink.MAV_RESULT_ACCEPTED) in results
    assert (420, mavutil.mavlink.MAV_RESULT_UNSUPPORTED) in results
    assert (420, mavutil.mavlink.MAV_RESULT_DENIED) in results
    assert (mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavutil.mavlink.MAV_RESULT_UNSUPPORTED) in results
    texts = list(reassemble(m for _, m in by_type["STATUSTEXT"]))
    assert any("injected sensor:ahrs no_signal" in t for t in texts)
    assert any("unit 999 is not simulated" in t for t in texts)
    # and the SITL kept running to the end of its scenario
    assert max(t for t, _ in by_type["HIGHRES_IMU"] if t is not None) >= 9.9

    # the tlog holds what was sent and what was received, readable by pymavlink
    log = mavutil.mavlink_connection(str(tmp_path / "run.tlog"))
    logged = collections.Counter()
    stamps = []
    while (m := log.recv_match()) is not None:
        logged[m.get_type()] += 1
        stamps.append(m._timestamp)
    log.close()
    assert logged["HIGHRES_IMU"] == 1001 and logged["VFR_HUD"] == 31
    assert logged["COMMAND_LONG"] == 4
    assert stamps == sorted(stamps) and stamps[-1] - stamps[0] < 10.0  # wall-clock stamps, 4x speedup
