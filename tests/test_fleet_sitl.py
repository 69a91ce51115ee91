"""``eagle-eye-sitl --vehicles N`` as a real process on 127.0.0.1: every vehicle speaks as its own sysid,
an injection addressed to system k acts on vehicle k only, and the seeds are seed + k - 1."""

from __future__ import annotations

import collections
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from fdi_monitor.mavlink.statustext import reassemble
from sim_bridge.endpoint import AllowPolicy, parse_sitl_config
from tests.conftest import ROOT, free_udp_port

pytestmark = pytest.mark.network

SCENARIO = """
name = "fleet-test"
duration_s = 6.0
seed = 11
[manoeuvre]
climb_start_s = 2.0
climb_rate_mps = 1.0
"""


def test_fleet_streams_per_sysid_and_injection_hits_one_vehicle(tmp_path: Path) -> None:
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    scenario = tmp_path / "fleet.toml"
    scenario.write_text(SCENARIO)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--vehicles", "3", "--speedup", "2",
         "--out", f"udpout:127.0.0.1:{port}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        seen: collections.Counter[tuple[int, int, str]] = collections.Counter()
        texts: dict[int, list[str]] = collections.defaultdict(list)
        acks: list[tuple[int, int]] = []
        chunks: dict[int, list[object]] = collections.defaultdict(list)
        injected = False
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and proc.poll() is None:
            msg = gcs.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            key = (msg.get_srcSystem(), msg.get_srcComponent(), msg.get_type())
            seen[key] += 1
            if msg.get_type() == "STATUSTEXT":
                chunks[msg.get_srcSystem()].append(msg)
            if msg.get_type() == "COMMAND_ACK":
                acks.append((msg.get_srcSystem(), msg.result))
            if not injected and seen[(3, 1, "HEARTBEAT")] >= 1:
                gcs.mav.command_long_send(2, 1, 420, 0, 1, 1, 0, 0, 0, 0, 0)  # system 2: accel OFF
                injected = True
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        gcs.close()
    assert proc.returncode == 0, err
    assert "fleet of 3 vehicles" in out and "seeds 11..13" in out, out
    for k in (1, 2, 3):
        assert seen[(k, 1, "HIGHRES_IMU")] > 200, (k, seen)
        assert seen[(k, 1, "HEARTBEAT")] >= 2, (k, seen)
    assert not any(s not in (1, 2, 3) for s, _, _ in seen), seen
    assert acks == [(2, 0)], acks  # one ACCEPTED, from vehicle 2 only
    for k, msgs in chunks.items():
        texts[k] = list(reassemble(msgs))  # type: ignore[arg-type]
    assert any("injected sensor:accel no_signal" in t for t in texts[2]), texts
    assert not any("injected" in t for k in (1, 3) for t in texts.get(k, [])), texts


def test_self_entry_means_each_vehicles_own_sysid() -> None:
    default = AllowPolicy()
    assert default.control.permits(1, 191, 1) and default.control.permits(7, 191, 7)
    assert not default.control.permits(1, 191, 7) and not default.control.permits(7, 1, 7)
    literal = parse_sitl_config({"allow": {"control": ["1:191", "self:*"]}}, source="x.toml")
    assert literal.control.permits(1, 191, 7) and literal.control.permits(7, 5, 7)
    assert not literal.control.permits(2, 191, 7)
