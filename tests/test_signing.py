"""MAVLink 2 signing end to end: a signed SITL rejects unsigned and wrongly signed commands and
control, and accepts signed ones (real UDP on 127.0.0.1, the SITL as a separate process)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from tests.conftest import ROOT, free_udp_port

pytestmark = pytest.mark.network

SCENARIO = """
name = "signing"
duration_s = 8.0
seed = 2
[manoeuvre]
climb_start_s = 2.0
climb_rate_mps = 1.0
"""


def _client(port: int, key: bytes | None, sysid: int) -> mavutil.mavfile:
    c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=190)
    if key is not None:
        c.setup_signing(key, sign_outgoing=True)
    return c


def _inject(c: mavutil.mavfile, unit: int) -> None:
    c.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_INJECT_FAILURE, 0, unit,
                            mavutil.mavlink.FAILURE_TYPE_OFF, 0, 0, 0, 0, 0)


def test_signed_sitl_rejects_unsigned_and_accepts_signed(tmp_path: Path) -> None:
    key = os.urandom(32)
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(key)
    (tmp_path / "s.toml").write_text(SCENARIO)
    port = free_udp_port()
    sitl = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(tmp_path / "s.toml"), "--speedup", "2",
         "--out", f"udpin:127.0.0.1:{port}", "--signing-key", str(key_file)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    signed = _client(port, key, 250)
    unsigned = _client(port, None, 251)
    wrong = _client(port, os.urandom(32), 252)
    acks: dict[int, list[object]] = {250: [], 251: [], 252: []}
    external_seen_unsigned = False
    try:
        deadline = time.monotonic() + 25.0
        phase = 0
        started = time.monotonic()
        heard_sitl = False
        while time.monotonic() < deadline and sitl.poll() is None:
            for c in (signed, unsigned, wrong):
                c.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            if not heard_sitl:
                # the SITL is up (and has accepted the signed client as a peer) once it talks to it
                heard_sitl = signed.recv_match(type="HIGHRES_IMU", blocking=True, timeout=0.1) is not None
                started = time.monotonic()
                continue
            elapsed = time.monotonic() - started
            if phase == 0 and elapsed > 0.2:
                for _ in range(20):  # unsigned and wrongly signed: fault injection and external control
                    _inject(unsigned, mavutil.mavlink.FAILURE_UNIT_SENSOR_GPS)
                    _inject(wrong, mavutil.mavlink.FAILURE_UNIT_SENSOR_GPS)
                    for c in (unsigned, wrong):
                        c.mav.set_actuator_control_target_send(0, 0, 1, 1, [1.0] * 8)
                phase = 1
            if phase == 1 and elapsed > 0.8:
                _inject(signed, mavutil.mavlink.FAILURE_UNIT_SENSOR_MAG)
                phase = 2
            for sysid, c in ((250, signed), (251, unsigned), (252, wrong)):
                while (m := c.recv_match(blocking=False)) is not None:
                    if m.get_type() == "COMMAND_ACK":
                        acks[sysid].append(m)
                    if m.get_type() == "STATUSTEXT" and "external controller" in m.text:
                        external_seen_unsigned = True
            time.sleep(0.05)
        out, err = sitl.communicate(timeout=15)
    finally:
        if sitl.poll() is None:
            sitl.kill()
            sitl.wait()
        for c in (signed, unsigned, wrong):
            c.close()
    assert sitl.returncode == 0, err
    # the signed command was accepted (the ACK goes to every live peer; it answers system 250)
    answered = [m for m in acks[250] if m.target_system == 250]
    assert [(m.command, m.result) for m in answered] == [(420, mavutil.mavlink.MAV_RESULT_ACCEPTED)]
    # nothing answered the unsigned or wrongly signed senders, and no external control took over
    for ms in acks.values():
        assert not [m for m in ms if m.target_system in (251, 252)]
    assert not external_seen_unsigned
    assert "injected sensor:ahrs" not in err
    # and the SITL counted the rejections: 20 commands + 20 controls + heartbeats from each bad sender
    counts = out.strip().splitlines()[-1]
    assert "'injections': 1" in counts
    rejected = ast.literal_eval(counts.split("rejected input ")[1])  # the dict the SITL prints
    assert rejected.get("unsigned_rejected", 0) >= 40 and rejected.get("bad_signature", 0) >= 40
