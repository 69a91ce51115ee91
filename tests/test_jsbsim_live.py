"""The JSBSim c172x SITL flying live over UDP on 127.0.0.1, watched by the monitor, with a
MAV_CMD_INJECT_FAILURE (elevator off = floating) through the link.

Every process here is started by the test and stopped by its PID; every loop is bounded in time.
"""

from __future__ import annotations

import collections
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from tests.conftest import ROOT, free_udp_port
from tests.procs import kill_leftovers, monitor_events, stop_process, wait_for_line

pytestmark = pytest.mark.network

VEHICLE = ROOT / "config" / "vehicles" / "c172x.toml"
MONITOR_CONFIG = ROOT / "config" / "vehicles" / "c172x-monitor.toml"
SCENARIO = """
name = "c172x-live"
duration_s = 10.0
seed = 2
[manoeuvre]
climb_start_s = 0.0
climb_rate_mps = 0.0
[plant]
turbulence = "light"
"""
INJECT_AT_S = 5.0
ELEVATOR_INSTANCE = 3   # SYSTEM_SERVO instances are the vehicle file's actuators in order, from 1


def test_jsbsim_sitl_and_monitor_over_udp(tmp_path: Path) -> None:
    p_mon, p_gcs, p_listen = free_udp_port(), free_udp_port(), free_udp_port()
    scenario = tmp_path / "c172x-live.toml"
    scenario.write_text(SCENARIO)
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_listen}", source_system=254)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{p_gcs}", source_system=255, source_component=190)
    monitor = subprocess.Popen(
        [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", f"udpin:127.0.0.1:{p_mon}", "--vehicle",
         str(VEHICLE), "--config", str(MONITOR_CONFIG), "--out", f"udpout:127.0.0.1:{p_listen}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sitl = None
    heard: dict[str, list[object]] = collections.defaultdict(list)
    acks = []
    injected = False
    try:
        wait_for_line(monitor, "watching", 60.0)
        sitl = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge.cli", "--vehicle", str(VEHICLE), "--scenario", str(scenario),
             "--speedup", "2", "--out", f"udpout:127.0.0.1:{p_mon}", "--out", f"udpin:127.0.0.1:{p_gcs}"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 40.0
        last_hb = 0.0
        vehicle_t = 0.0
        while time.monotonic() < deadline and sitl.poll() is None:
            if time.monotonic() - last_hb > 0.5:
                gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                last_hb = time.monotonic()
            m = gcs.recv_match(blocking=True, timeout=0.05)
            if m is not None and m.get_type() == "HIGHRES_IMU":
                vehicle_t = m.time_usec * 1e-6
            if m is not None and m.get_type() == "COMMAND_ACK":
                acks.append(m)
            if m is not None and m.get_type() == "GLOBAL_POSITION_INT":
                heard["GPI"].append(m)
            if not injected and vehicle_t >= INJECT_AT_S:
                gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                          mavutil.mavlink.FAILURE_UNIT_SYSTEM_SERVO, mavutil.mavlink.FAILURE_TYPE_OFF,
                                          ELEVATOR_INSTANCE, 0, 0, 0, 0)
                injected = True
            while (msg := listener.recv_match(blocking=False)) is not None:
                heard[msg.get_type()].append(msg)
        assert sitl.poll() is not None, "the SITL did not finish its 10 s scenario in 40 s"
        _, sitl_err = sitl.communicate(timeout=10)
        time.sleep(0.3)
        while (msg := listener.recv_match(blocking=False)) is not None:
            heard[msg.get_type()].append(msg)
        stop_process(monitor)
        mon_out, mon_err = monitor.communicate(timeout=10)
    finally:
        kill_leftovers(sitl, monitor)
        listener.close()
        gcs.close()
    assert injected, sitl_err
    assert [a.result for a in acks if a.command == mavutil.mavlink.MAV_CMD_INJECT_FAILURE] == [
        mavutil.mavlink.MAV_RESULT_ACCEPTED]
    events = monitor_events(mon_out)
    declared = [e for e in events if e[1] == "declared" and e[3] != "stale"]
    assert declared, mon_out + mon_err
    assert declared[0][2:] == ("actuator:elevator", "floating"), events
    assert INJECT_AT_S <= declared[0][0] <= INJECT_AT_S + 0.6
    texts = [m.text for m in heard["STATUSTEXT"] if m.get_srcComponent() == 191]
    assert any(t.startswith("FDI actuator:elevator floating") for t in texts), texts
    names = {m.name for m in heard["NAMED_VALUE_FLOAT"]}
    assert {"elevat_flt", "thrott_flt", "ailero_flt", "rudder_flt", "ahrs_fail"} <= names, names
    # the c172x flies north at ~100 kt (51 m/s ground speed): GLOBAL_POSITION_INT vx in cm/s
    assert 4500 < heard["GPI"][0].vx < 5800


def test_replay_of_the_jsbsim_sitl_tlog_matches_the_in_process_run(tmp_path: Path) -> None:
    """The SITL's tlog of the c172x elevator scenario, replayed, declares what the in-process run does."""
    import json

    from fdi_monitor.cli import main as fdi_main

    tlog = tmp_path / "sitl.tlog"
    scenario = ROOT / "config" / "scenarios" / "c172x-elevator.toml"
    sitl = subprocess.run(
        [sys.executable, "-m", "sim_bridge.cli", "--vehicle", str(VEHICLE), "--scenario", str(scenario),
         "--speedup", "10", "--tlog", str(tlog), "--out", f"udpout:127.0.0.1:{free_udp_port()}"],
        cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert sitl.returncode == 0, sitl.stderr
    assert fdi_main(["replay", str(tlog), "--vehicle", str(VEHICLE), "--config", str(MONITOR_CONFIG),
                     "--out", str(tmp_path / "replay"), "--no-plots"]) == 0
    assert fdi_main(["simulate", "--vehicle", str(VEHICLE), "--config", str(MONITOR_CONFIG), "--scenario",
                     str(scenario), "--controller", "fcs", "--out", str(tmp_path / "sim"), "--no-plots"]) == 0
    replayed = json.loads((tmp_path / "replay" / "result.json").read_text())["events"]
    simulated = json.loads((tmp_path / "sim" / "result.json").read_text())["events"]
    assert replayed and replayed[0]["target"] == "actuator:elevator" and replayed[0]["mode"] == "floating"
    assert [(e["action"], e["target"], e["mode"]) for e in replayed] == [
        (e["action"], e["target"], e["mode"]) for e in simulated]
    assert all(abs(a["t_s"] - b["t_s"]) <= 0.011 for a, b in zip(replayed, simulated, strict=True))
