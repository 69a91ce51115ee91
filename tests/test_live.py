"""The live monitor against the SITL over real UDP on 127.0.0.1: plain, and through a real MAVProxy.

Every process here is started by the test and stopped by its PID; every loop is bounded in time.
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from fdi_monitor.cli import main as fdi_main
from tests.conftest import ROOT, free_udp_port
from tests.procs import (
    MavlinkRecorder,
    Output,
    children_of,
    cmdline,
    kill_leftovers,
    monitor_events,
    stop_process,
    wait_for_line,
)

pytestmark = pytest.mark.network

SCENARIO = """
name = "live-test"
duration_s = 12.0
seed = 5
[manoeuvre]
climb_start_s = 2.0
climb_rate_mps = 2.5
"""
INJECT_AT_S = 5.0


def _sitl(tmp_path: Path, *outs: str, speedup: float = 2.0) -> subprocess.Popen[str]:
    scenario = tmp_path / "live.toml"
    scenario.write_text(SCENARIO)
    args = [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--speedup", str(speedup),
            "--tlog", str(tmp_path / "sitl.tlog")]
    for o in outs:
        args += ["--out", o]
    return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _monitor(tmp_path: Path, link: str, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", link, "--tlog", str(tmp_path / "monitor.tlog"),
         *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _wait_ready(proc: subprocess.Popen[str], timeout_s: float = 30.0) -> None:
    """Wait for the monitor's "watching" line: its kernels are warm and its link opens right after."""
    wait_for_line(proc, "watching", timeout_s, what="the monitor did not start")


def _stop(proc: subprocess.Popen[str], *, sig: int = signal.SIGINT, within_s: float = 5.0) -> tuple[str, str, float]:
    """Signal a process we started, by its PID; return its output and how long it took to exit."""
    started = time.monotonic()
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=within_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return out, err, time.monotonic() - started


def _inject(conn: mavutil.mavfile, unit: int, kind: int) -> None:
    conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_INJECT_FAILURE, 0, unit, kind, 0, 0, 0, 0, 0)


def _inject_mag_off(conn: mavutil.mavfile) -> None:
    _inject(conn, mavutil.mavlink.FAILURE_UNIT_SENSOR_MAG, mavutil.mavlink.FAILURE_TYPE_OFF)


def _fly(sitl: subprocess.Popen[str], gcs: mavutil.mavfile, listener: mavutil.mavfile,
         plan: list[tuple[float, int, int]], keep: Callable[[Any], None]) -> None:
    """Until the SITL ends (40 s at most): the ground station's heartbeats, each ``(vehicle time, failure
    unit, failure type)`` of ``plan`` injected (MAV_CMD_INJECT_FAILURE) and removed from it once the
    vehicle's clock reaches it, every message the listener hears handed to ``keep``."""
    deadline, last_hb, vehicle_t = time.monotonic() + 40.0, 0.0, 0.0
    while time.monotonic() < deadline and sitl.poll() is None:
        if time.monotonic() - last_hb > 0.5:
            gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_hb = time.monotonic()
        m = gcs.recv_match(type="HIGHRES_IMU", blocking=True, timeout=0.05)
        if m is not None:
            vehicle_t = m.time_usec * 1e-6
        if plan and vehicle_t >= plan[0][0]:
            _inject(gcs, *plan.pop(0)[1:])
        while (msg := listener.recv_match(blocking=False)) is not None:
            keep(msg)


def _start_udp(tmp_path: Path) -> tuple[mavutil.mavfile, mavutil.mavfile, subprocess.Popen[str], subprocess.Popen[str]]:
    """A listener (the monitor's mirror), a ground station (the SITL's second link), the monitor (ready) and
    the SITL, on UDP ports of 127.0.0.1."""
    p_mon, p_gcs, p_listen = free_udp_port(), free_udp_port(), free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_listen}", source_system=254)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{p_gcs}", source_system=255, source_component=190)
    monitor = _monitor(tmp_path, f"udpin:127.0.0.1:{p_mon}", "--out", f"udpout:127.0.0.1:{p_listen}")
    _wait_ready(monitor)
    sitl = _sitl(tmp_path, f"udpout:127.0.0.1:{p_mon}", f"udpin:127.0.0.1:{p_gcs}")
    return listener, gcs, monitor, sitl


def test_sitl_and_monitor_over_udp(tmp_path: Path) -> None:
    """A fault injected from a ground station is detected; the monitor's STATUSTEXT, indicators and
    heartbeat reach a pymavlink listener; SIGINT stops the monitor within 2 s."""
    listener, gcs, monitor, sitl = _start_udp(tmp_path)
    heard: dict[str, list[object]] = collections.defaultdict(list)
    plan = [(INJECT_AT_S, mavutil.mavlink.FAILURE_UNIT_SENSOR_MAG, mavutil.mavlink.FAILURE_TYPE_OFF)]
    try:
        _fly(sitl, gcs, listener, plan, lambda msg: heard[msg.get_type()].append(msg))
        _, sitl_err, _ = _stop(sitl, within_s=10.0)
        time.sleep(0.3)
        while (msg := listener.recv_match(blocking=False)) is not None:
            heard[msg.get_type()].append(msg)
        mon_out, mon_err, stop_s = _stop(monitor)
    finally:
        kill_leftovers(sitl, monitor)
        listener.close()
        gcs.close()
    assert not plan, sitl_err
    assert monitor.returncode == 0, mon_err
    assert stop_s < 2.0
    events = monitor_events(mon_out)
    declared = [e for e in events if e[1:] == ("declared", "sensor:ahrs", "no_signal")]
    assert declared, mon_out
    assert INJECT_AT_S <= declared[0][0] <= INJECT_AT_S + 0.3
    # (once the SITL stops sending, its sensors are reported stale: silence is not failure)
    assert not [e for e in events if e[1] == "declared" and e[2] != "sensor:ahrs" and e[3] != "stale"], events
    texts = [m.text for m in heard["STATUSTEXT"] if m.get_srcComponent() == 191]
    assert any(t.startswith("FDI sensor:ahrs no_signal") for t in texts), texts
    crit = [m for m in heard["STATUSTEXT"] if m.text.startswith("FDI sensor:ahrs no_signal")]
    assert crit[0].severity == mavutil.mavlink.MAV_SEVERITY_CRITICAL
    names = {m.name for m in heard["NAMED_VALUE_FLOAT"]}
    assert {"ahrs_fail", "gyro_fail", "lonL_flt", "fdi_drops"} <= names
    ahrs_fail = [m.value for m in heard["NAMED_VALUE_FLOAT"] if m.name == "ahrs_fail"]
    assert ahrs_fail[-1] > 0.9 and min(ahrs_fail) < 0.1
    beats = [m for m in heard["HEARTBEAT"] if m.get_srcComponent() == 191]
    assert beats and beats[0].type == mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert beats[0].autopilot == mavutil.mavlink.MAV_AUTOPILOT_INVALID and beats[0].get_srcSystem() == 1
    assert all(m.get_msgbuf()[0] == 0xFD for m in beats)  # MAVLink 2


def test_a_second_failure_is_held_on_the_wire(tmp_path: Path) -> None:
    """A ground station freezes the AHRS (MAG STUCK), then biases the barometer (BARO WRONG) 3 s later: the
    monitor declares the AHRS and sends a held STATUSTEXT for the air data at WARNING severity (its
    drift modes are barred while the AHRS is declared, decision.held_events); nothing declares the air data."""
    listener, gcs, monitor, sitl = _start_udp(tmp_path)
    plan = [(4.0, mavutil.mavlink.FAILURE_UNIT_SENSOR_MAG, mavutil.mavlink.FAILURE_TYPE_STUCK),
            (7.0, mavutil.mavlink.FAILURE_UNIT_SENSOR_BARO, mavutil.mavlink.FAILURE_TYPE_WRONG)]
    texts: list[tuple[str, int]] = []

    def keep(msg: object) -> None:
        if msg.get_type() == "STATUSTEXT" and msg.get_srcComponent() == 191:  # type: ignore[attr-defined]
            texts.append((msg.text, msg.severity))  # type: ignore[attr-defined]

    try:
        _fly(sitl, gcs, listener, plan, keep)
        _stop(sitl, within_s=10.0)
        time.sleep(0.3)
        while (msg := listener.recv_match(blocking=False)) is not None:
            keep(msg)
        mon_out, mon_err, _ = _stop(monitor)
    finally:
        kill_leftovers(sitl, monitor)
        listener.close()
        gcs.close()
    assert not plan and monitor.returncode == 0, mon_err
    assert ("FDI sensor:ahrs stuck p=1.00", mavutil.mavlink.MAV_SEVERITY_CRITICAL) in texts, texts
    held = [(text, severity) for text, severity in texts   # (silent once the SITL stops: stale, not failed)
            if text.startswith("FDI sensor:air_data") and " stale" not in text]
    assert len(held) == 1 and " held p=" in held[0][0], texts
    assert held[0][1] == mavutil.mavlink.MAV_SEVERITY_WARNING
    assert [e[1:3] for e in monitor_events(mon_out) if e[2] == "sensor:air_data" and e[3] != "stale"] == [
        ("held", "sensor:air_data")], mon_out


@pytest.mark.skipif(shutil.which("mavproxy.py") is None and not (Path(sys.executable).parent / "mavproxy.py").exists(),
                    reason="MAVProxy (PyPI MAVProxy) is not installed")
def test_through_mavproxy_and_replay_of_its_tlog(tmp_path: Path) -> None:
    """SITL -> MAVProxy -> monitor and GCS; the fault is injected by the GCS through MAVProxy. The
    monitor's STATUSTEXT is in MAVProxy's tlog, and replaying that tlog declares the same failure at
    the same vehicle time within one base tick."""
    mavproxy = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
    p_master, p_mon, p_gcs = free_udp_port(), free_udp_port(), free_udp_port()
    state = tmp_path / "mavproxy"
    state.mkdir()
    router = subprocess.Popen(
        [sys.executable, mavproxy, f"--master=udpin:127.0.0.1:{p_master}", f"--out=udpout:127.0.0.1:{p_mon}",
         f"--out=udpout:127.0.0.1:{p_gcs}", "--daemon", "--nowait", "--default-modules=link",
         f"--state-basedir={state}", f"--logfile={state / 'mav.tlog'}"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
    )
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_gcs}", source_system=255, source_component=190)
    monitor = _monitor(tmp_path, f"udpin:127.0.0.1:{p_mon}")
    _wait_ready(monitor)
    time.sleep(1.0)  # MAVProxy binds its ports
    sitl = _sitl(tmp_path, f"udpout:127.0.0.1:{p_master}")
    injected = False
    try:
        deadline = time.monotonic() + 45.0
        while time.monotonic() < deadline and sitl.poll() is None:
            m = gcs.recv_match(type="HIGHRES_IMU", blocking=True, timeout=0.1)
            if m is not None and not injected and m.time_usec * 1e-6 >= INJECT_AT_S:
                _inject_mag_off(gcs)  # udpin replies to MAVProxy, which forwards to its master
                injected = True
        _, sitl_err, _ = _stop(sitl, within_s=10.0)
        time.sleep(0.5)
        mon_out, mon_err, _ = _stop(monitor)
        _stop(router, sig=signal.SIGTERM)
    finally:
        kill_leftovers(sitl, monitor, router)
        gcs.close()
    assert injected, sitl_err
    live = [e for e in monitor_events(mon_out) if e[1] == "declared" and e[3] != "stale"]  # stale: the SITL's end
    assert [e[2:] for e in live] == [("sensor:ahrs", "no_signal")], (mon_out, mon_err)

    log = mavutil.mavlink_connection(str(state / "mav.tlog"))
    texts, commands = [], 0
    while (m := log.recv_match()) is not None:
        if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == 191:
            texts.append(m.text)
        if m.get_type() == "COMMAND_LONG" and m.command == mavutil.mavlink.MAV_CMD_INJECT_FAILURE:
            commands += 1
    log.close()
    assert any(t.startswith("FDI sensor:ahrs no_signal") for t in texts), texts
    assert commands >= 1

    out = tmp_path / "replay"
    assert fdi_main(["replay", str(state / "mav.tlog"), "--out", str(out), "--no-plots"]) == 0
    replayed = [e for e in json.loads((out / "result.json").read_text())["events"] if e["action"] == "declared"]
    assert [(e["target"], e["mode"]) for e in replayed] == [("sensor:ahrs", "no_signal")]
    assert abs(replayed[0]["t_s"] - live[0][0]) <= 0.01 + 1e-9


def test_live_monitor_publishes_to_a_real_broker(tmp_path: Path) -> None:
    """--mqtt: retained status, one JSON object per event on fdi/1/events, the active fault set retained
    on fdi/1/faults, indicators; a clean stop leaves the retained status "offline"."""
    import paho.mqtt.client as paho

    from tests.mqtt_broker import make_broker

    received: dict[str, list[bytes]] = collections.defaultdict(list)
    with make_broker(tmp_path / "broker") as broker:
        sub = paho.Client(paho.CallbackAPIVersion.VERSION2, client_id="test-subscriber")
        sub.on_message = lambda _c, _u, m: received[m.topic].append(m.payload)
        sub.connect(broker.host, broker.port)
        sub.subscribe("fdi/1/#", qos=1)
        sub.loop_start()
        p_mon = free_udp_port()
        monitor = _monitor(tmp_path, f"udpin:127.0.0.1:{p_mon}", "--mqtt", f"{broker.host}:{broker.port}")
        _wait_ready(monitor)
        scenario = tmp_path / "mqtt.toml"
        scenario.write_text(SCENARIO.replace("duration_s = 12.0", "duration_s = 8.0")
                            + '[[faults]]\ntarget = "sensor:air_data"\nmode = "no_signal"\nstart_s = 4.0\n')
        sitl = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--speedup", "2",
             "--out", f"udpout:127.0.0.1:{p_mon}"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        try:
            sitl.communicate(timeout=30)
            time.sleep(0.5)
            _, mon_err, _ = _stop(monitor)
            time.sleep(0.5)
        finally:
            kill_leftovers(sitl, monitor)
            sub.loop_stop()
            sub.disconnect()
    assert monitor.returncode == 0, mon_err
    events = [json.loads(p) for p in received["fdi/1/events"]]
    assert [(e["action"], e["target"], e["mode"]) for e in events][:1] == [("declared", "sensor:air_data", "no_signal")]
    assert set(events[0]) == {"t_s", "action", "target", "mode", "probability"}
    assert 4.0 <= events[0]["t_s"] <= 4.8
    faults = json.loads(received["fdi/1/faults"][-1])
    assert {"target": "sensor:air_data", "mode": "no_signal"} in faults["active"]
    assert received["fdi/1/status"][0] == b"online" and received["fdi/1/status"][-1] == b"offline"
    indicators = [json.loads(p) for p in received["fdi/1/indicators"]]
    assert indicators and "air_fail" in json.dumps(indicators[-1])


@pytest.mark.parametrize("probe", ["off", "always"])
def test_vehicle_stays_upright_through_a_live_floating_cyclic_with_ftc(tmp_path: Path, probe: str) -> None:
    """The closed loop runs across the link: the monitor's MM-FTC flies the SITL (external control),
    a ground station floats lon_L with MAV_CMD_INJECT_FAILURE (SYSTEM_SERVO instance 3), the monitor
    identifies it and the vehicle stays upright and keeps climbing. With the probe (the default) lon_L is
    declared, but its mode may be a neighbour of floating (loss:0.25, stuck near trim: the naming trade-off
    of benchmarks/results/probe.md)."""
    p_mon, p_gcs = free_udp_port(), free_udp_port()
    scenario = tmp_path / "live.toml"
    scenario.write_text(SCENARIO)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{p_gcs}", source_system=255, source_component=190)
    monitor = _monitor(tmp_path, f"udpin:127.0.0.1:{p_mon}", "--ftc", "--scenario", str(scenario), "--probe", probe)
    _wait_ready(monitor)
    sitl = _sitl(tmp_path, f"udpout:127.0.0.1:{p_mon}", f"udpin:127.0.0.1:{p_gcs}")
    attitude: list[tuple[float, float, float]] = []
    climb: list[tuple[float, float]] = []
    texts: list[str] = []
    injected = False
    try:
        deadline = time.monotonic() + 40.0
        last_hb = 0.0
        while time.monotonic() < deadline and sitl.poll() is None:
            if time.monotonic() - last_hb > 0.5:
                gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                last_hb = time.monotonic()
            m = gcs.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            if m.get_type() == "ATTITUDE":
                attitude.append((m.time_boot_ms * 1e-3, m.roll, m.pitch))
                if not injected and m.time_boot_ms >= INJECT_AT_S * 1e3:
                    gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                              mavutil.mavlink.FAILURE_UNIT_SYSTEM_SERVO,
                                              mavutil.mavlink.FAILURE_TYPE_OFF, 3, 0, 0, 0, 0)
                    injected = True
            elif m.get_type() == "VFR_HUD" and attitude:
                climb.append((attitude[-1][0], m.climb))
            elif m.get_type() == "STATUSTEXT":
                texts.append(m.text)
        sitl_out, _, _ = _stop(sitl, within_s=10.0)
        mon_out, mon_err, _ = _stop(monitor)
    finally:
        kill_leftovers(sitl, monitor)
        gcs.close()
    assert injected
    # the MM-FTC flew the vehicle across the link: nearly every tick's command came from it, and it
    # never fell silent long enough for the SITL's own FCS to take over
    external = re.search(r"'external_commands': (\d+)", sitl_out)
    assert external is not None and int(external[1]) > 0.9 * 12.0 * 100, sitl_out
    assert not any("timed out" in t for t in texts), texts
    assert any("injected actuator:lon_L floating" in t for t in texts)
    declared = [e for e in monitor_events(mon_out) if e[1] == "declared"]
    assert ("sensor:ahrs", "no_signal") not in [e[2:] for e in declared]
    if probe == "off":
        assert ("actuator:lon_L", "floating") in [e[2:] for e in declared], (mon_out, mon_err)
    else:
        lon = [e[3] for e in declared if e[2] == "actuator:lon_L"]
        assert lon and lon[0] in ("floating", "loss", "stuck"), (mon_out, mon_err)
        assert {e[2] for e in declared} <= {"actuator:lon_L"}, declared  # nothing else declared
    worst = max(max(abs(r), abs(p)) for _, r, p in attitude)
    assert math.degrees(worst) < 10.0  # upright (the bar is 30 deg)
    late = [c for t, c in climb if t >= 8.0]
    assert late and abs(sum(late) / len(late) - 2.5) < 0.5  # still climbing as commanded


@pytest.mark.parametrize("to", ["process group", "demo only"])
def test_ctrl_c_during_the_demo_stops_both_processes_and_keeps_a_partial_report(tmp_path: Path, to: str) -> None:
    """SIGINT mid-flight, to the demo's whole process group (a terminal's Ctrl-C) or to the demo alone:
    the demo exits 130 within 5 s without a traceback, the SITL it started is gone, and it says it was
    interrupted and keeps what was flown as a partial report (result.json, indicators.csv, no figures)."""
    out_dir = tmp_path / "demo-report"
    demo = subprocess.Popen(
        [sys.executable, "-m", "fdi_monitor.cli", "demo", "--speedup", "2", "--out", str(out_dir)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
        start_new_session=True,
    )
    stdout, stderr = Output(demo.stdout, "demo-stdout"), Output(demo.stderr, "demo-stderr")
    sitl_pid = None
    try:
        started = stdout.wait_for(r"demo: SITL \(pid (\d+)\) flying", 30.0)
        assert started is not None, (stdout.text(), stderr.text())
        sitl_pid = int(started[1][1])
        # the live view is running once it shows the vehicle's clock moving (SITL -> monitor)
        live = stdout.wait_for(r"t=\s*(?!0\.00)[0-9.]+ s\s+declared:", 20.0)
        assert live is not None, (stdout.text(), stderr.text())
        children = children_of(demo.pid)
        assert children == [sitl_pid], children
        assert "sim_bridge.cli" in cmdline(sitl_pid)
        signalled = time.monotonic()
        if to == "process group":
            os.killpg(demo.pid, signal.SIGINT)  # the demo leads its own session: pgid == its pid
        else:
            os.kill(demo.pid, signal.SIGINT)
        returncode = demo.wait(timeout=10.0)
        exit_s = time.monotonic() - signalled
    finally:
        kill_leftovers(demo)
        if sitl_pid is not None and "sim_bridge.cli" in cmdline(sitl_pid):
            os.kill(sitl_pid, signal.SIGKILL)  # the SITL outlived the demo: the test fails below
    out, err = stdout.close(), stderr.close()
    print(f"demo ({to}): exited {returncode} {exit_s:.2f} s after SIGINT")
    assert exit_s < 5.0, (out, err)
    assert returncode == 130, (out, err)
    assert "Traceback" not in err, err
    assert not cmdline(sitl_pid) and not Path(f"/proc/{sitl_pid}").exists(), "the SITL is still there"
    sitl_log = (out_dir / "sitl.log").read_text()
    assert "Traceback" not in sitl_log and "eagle-eye-sitl: stopped at" in sitl_log, sitl_log  # its own clean stop

    said = re.search(r"demo: interrupted \(SIGINT\) at vehicle t=([0-9.]+) s of 20 s; the monitor and the SITL "
                     rf"\(pid {sitl_pid}\) are stopped; partial report \(no figures\) written to (\S+)", out)
    assert said is not None, out
    flown_s = float(said[1])
    assert Path(said[2]) == out_dir.resolve()
    assert float(live[1][0].split("t=")[1].split()[0]) <= flown_s < 20.0
    result = json.loads((out_dir / "result.json").read_text())
    assert result["duration_s"] == pytest.approx(flown_s, abs=0.006)
    assert result["metrics"]["live"]["interrupted"] is True and result["metrics"]["live"]["signal"] == "SIGINT"
    assert all(f["start_s"] <= flown_s for f in result["faults"])  # only the faults whose onset was flown
    printed = [(m[2], m[3], m[4]) for m in re.finditer(r"\[(!!|ok)\] t=\s*([0-9.]+) s\s+(\S+)\s+(\S+) (\S+) p=", out)]
    assert [(f"{e['t_s']:.2f}", e["action"], e["target"]) for e in result["events"]] == printed
    rows = (out_dir / "indicators.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,") and float(rows[-1].split(",")[0]) == pytest.approx(flown_s, abs=0.006)
    assert not list(out_dir.glob("*.png"))
    assert (out_dir / "sitl.tlog").stat().st_size > 0 and (out_dir / "monitor.tlog").stat().st_size > 0


RESTART_SCENARIO = """
name = "broker-restart"
duration_s = 12.0
seed = 6
[manoeuvre]
climb_start_s = 2.0
climb_rate_mps = 2.5
[[faults]]
target = "sensor:ahrs"
mode = "no_signal"
start_s = 5.0
end_s = 6.0
"""
BROKER_DOWN_AT_S = 4.0  # vehicle time; the fault (5-6 s) is declared and cleared while the broker is down
BROKER_DOWN_FOR_S = 10.0  # wall time: the SITL's run ends (and its sensors go stale) during the outage too


def test_live_run_through_a_broker_restart(tmp_path: Path) -> None:
    """SITL + `fdi-monitor run --mqtt` + a real broker that is stopped (by its PID) for 10 s while a
    fault is declared and cleared, then started again on the same port. The monitor's MAVLink output
    never pauses (heartbeat gaps <= 1.1 s; both STATUSTEXTs arrive during the outage, on time); it is back
    on the broker within 5 s of the restart; the two outage events reach the events topic afterwards,
    once each and in order; the retained status ends "online" while it runs and "offline" after it stops.

    The broker keeps its state across the restart (persistence on) and the subscriber has a persistent
    session (fixed client id, clean_session=False, QoS 1), so what the monitor publishes right after
    the restart is queued for the subscriber even if the monitor reconnects first (tests/test_mqtt.py)."""
    import paho.mqtt.client as paho

    from tests.mqtt_broker import make_broker

    broker = make_broker(tmp_path / "broker", persistence=True)
    if broker.name == "amqtt":
        pytest.skip("amqtt's persistent sessions lose or reorder queued QoS 1 messages across a restart, which "
                    "this test relies on the broker for: it needs mosquitto (CI installs it)")
    received: list[tuple[float, str, bytes, bool]] = []

    def on_connect(client: paho.Client, _u: object, flags: paho.ConnectFlags, _rc: object, _p: object) -> None:
        if not flags.session_present:
            client.subscribe("fdi/1/#", qos=1)

    sub = paho.Client(paho.CallbackAPIVersion.VERSION2, client_id="test-live-restart", clean_session=False)
    sub.on_connect = on_connect
    sub.on_message = lambda _c, _u, m: received.append((time.monotonic(), m.topic, m.payload, bool(m.retain)))
    sub.reconnect_delay_set(0.05, 0.1)  # the subscriber is back at once: the time measured is the monitor's
    p_mon, p_gcs, p_listen = free_udp_port(), free_udp_port(), free_udp_port()
    (tmp_path / "restart.toml").write_text(RESTART_SCENARIO)
    gcs = MavlinkRecorder(p_gcs, keep=frozenset({"HIGHRES_IMU"}))
    listener = MavlinkRecorder(p_listen, keep=frozenset({"HEARTBEAT", "STATUSTEXT"}))
    monitor = sitl = None
    broker.start()
    try:
        sub.connect(broker.host, broker.port)
        sub.loop_start()
        monitor = subprocess.Popen(
            [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", f"udpin:127.0.0.1:{p_mon}", "--mqtt",
             f"{broker.host}:{broker.port}", "--out", f"udpout:127.0.0.1:{p_listen}", "-v"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        mon_out, mon_err = Output(monitor.stdout, "monitor-stdout"), Output(monitor.stderr, "monitor-stderr")
        assert mon_out.wait_for("watching", 30.0) is not None, mon_err.text()
        time.sleep(0.3)  # the socket is bound just after the line is printed
        sitl = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(tmp_path / "restart.toml"), "--speedup", "2",
             "--out", f"udpout:127.0.0.1:{p_mon}", "--out", f"udpout:127.0.0.1:{p_gcs}"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )

        def vehicle_t() -> float:
            imu = gcs.of("HIGHRES_IMU")
            return imu[-1][1].time_usec * 1e-6 if imu else 0.0

        deadline = time.monotonic() + 30.0
        while vehicle_t() < BROKER_DOWN_AT_S and time.monotonic() < deadline and sitl.poll() is None:
            time.sleep(0.01)
        assert vehicle_t() >= BROKER_DOWN_AT_S, "the SITL did not fly"
        broker_pid = broker.pid
        down_at = time.monotonic()
        broker.stop()  # SIGTERM to the PID we started, bounded wait
        assert broker_pid is not None and not Path(f"/proc/{broker_pid}").exists()
        time.sleep(max(0.0, down_at + BROKER_DOWN_FOR_S - time.monotonic()))
        up_at = time.monotonic()
        broker.start()
        _, sitl_err = sitl.communicate(timeout=20.0)
        # wait (bounded) until the subscriber has every event the monitor printed (the two of the outage,
        # and the sensors reported stale once the SITL stopped sending), then stop the monitor
        # and until a heartbeat sent after the broker's return has arrived (the outage must be bracketed by
        # heartbeats; with a quick reconnect the rest can be over in less than their 1 s period)
        deadline = time.monotonic() + 8.0
        while time.monotonic() < deadline and (
                len(monitor_events(mon_out.text())) < 2
                or sum(t == "fdi/1/events" for _, t, _, _ in received) < len(monitor_events(mon_out.text()))
                or not any(at > up_at for at, m in listener.of("HEARTBEAT") if m.get_srcComponent() == 191)):
            time.sleep(0.05)
        time.sleep(0.5)  # let anything duplicated arrive too
        stop_at = time.monotonic()
        status_before_stop = [p for at, t, p, _ in received if t == "fdi/1/status" and at < stop_at]
        stop_s = stop_process(monitor)
        out, err = mon_out.close(), mon_err.close()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not any(
                t == "fdi/1/status" and p == b"offline" and at > stop_at for at, t, p, _ in received):
            time.sleep(0.05)
        retained = _retained(broker.host, broker.port)
    finally:
        kill_leftovers(sitl, monitor)
        sub.loop_stop()
        with contextlib.suppress(Exception):
            sub.disconnect()
        gcs.close()
        listener.close()
        broker.stop()
    assert sitl.returncode == 0, sitl_err
    assert monitor.returncode == 0 and stop_s < 2.0, err
    assert "Traceback" not in err, err

    # MAVLink never paused: heartbeats all along, STATUSTEXTs during the outage, on time
    beats = [at for at, m in listener.of("HEARTBEAT") if m.get_srcComponent() == 191]
    assert beats[0] < down_at and beats[-1] > up_at  # heartbeats all through the outage
    gaps = [b - a for a, b in itertools.pairwise(beats)]
    onset_wall = next(at for at, m in gcs.of("HIGHRES_IMU") if m.time_usec >= 5.0e6)
    texts = [(at, m.text) for at, m in listener.of("STATUSTEXT") if m.get_srcComponent() == 191]
    declared_at = next(at for at, text in texts if text.startswith("FDI sensor:ahrs no_signal p="))
    cleared_at = next(at for at, text in texts if text.startswith("FDI sensor:ahrs no_signal cleared"))
    print(f"broker restart: heartbeat max gap {max(gaps):.3f} s; STATUSTEXT {declared_at - onset_wall:.3f} s "
          f"after the onset")
    assert max(gaps) <= 1.1, gaps
    assert down_at < onset_wall < declared_at < cleared_at < up_at
    assert declared_at - onset_wall < 0.5

    # back on the broker within 5 s of the restart: the first message of its new session ("online", the
    # first thing it publishes on every connect). A retained replay, or the "offline" Will the broker
    # itself sends when it shuts down (and queues for the persistent subscriber), does not count.
    after = [(at, t, p) for at, t, p, was_retained in received
             if at > up_at and not was_retained and (t, p) != ("fdi/1/status", b"offline")]
    assert after and after[0][1:] == ("fdi/1/status", b"online"), after[:3]
    reconnect_s = after[0][0] - up_at
    print(f"broker restart: the monitor's first message {reconnect_s:.2f} s after the broker came back")
    assert reconnect_s <= 5.0  # the publisher's backoff is at most 3 s (jittered 0.5..3 s, README)
    assert "MQTT: connection to" in err and "lost" in err

    # every event, the two of the outage first: on the events topic after the restart, exactly once, in
    # order, as the monitor printed them (the rest: sensors stale once the SITL stopped, at its end)
    printed = [(f"{t:.2f}", action, target, mode) for t, action, target, mode in monitor_events(out)]
    assert [e[1:] for e in printed[:2]] == [("declared", "sensor:ahrs", "no_signal"),
                                            ("cleared", "sensor:ahrs", "no_signal")], printed
    assert all(mode == "stale" and float(t) >= 12.0 - 0.05 for t, _, _, mode in printed[2:]), printed
    events = [(at, json.loads(p)) for at, t, p, _ in received if t == "fdi/1/events"]
    assert [(f"{e['t_s']:.2f}", e["action"], e["target"], e["mode"]) for _, e in events] == printed
    assert all(at > up_at for at, _ in events)
    assert 5.0 <= events[0][1]["t_s"] <= 5.3
    # the retained fault set is republished on reconnect as it is then (the outage's fault: cleared)
    faults = [(at, json.loads(p)) for at, t, p, _ in received if t == "fdi/1/faults" and at > up_at]
    cleared_t = events[1][1]["t_s"]
    assert faults and faults[0][1]["t_s"] is not None and faults[0][1]["t_s"] >= cleared_t, faults
    if faults[0][1]["t_s"] == cleared_t:
        assert faults[0][1]["active"] == []
    active: set[tuple[str, str]] = set()
    for _, action, target, mode in printed:
        (active.add if action == "declared" else active.discard)((target, mode))
    assert {(f["target"], f["mode"]) for f in faults[-1][1]["active"]} == active, (faults[-1], printed)
    assert status_before_stop[-1] == b"online"
    statuses = [p for at, t, p, _ in received if t == "fdi/1/status"]
    assert statuses[-1] == b"offline"
    assert retained.get("fdi/1/status") == b"offline"


def _retained(host: str, port: int, wait_s: float = 1.0) -> dict[str, bytes]:
    """The retained messages under fdi/1/ as a new subscriber sees them."""
    import paho.mqtt.client as paho

    got: dict[str, bytes] = {}
    c = paho.Client(paho.CallbackAPIVersion.VERSION2, client_id="test-live-retained")
    c.on_message = lambda _c, _u, m: got.__setitem__(m.topic, m.payload) if m.retain else None
    c.connect(host, port)
    c.subscribe("fdi/1/#", qos=1)
    c.loop_start()
    try:
        time.sleep(wait_s)
    finally:
        c.loop_stop()
        c.disconnect()
    return got
