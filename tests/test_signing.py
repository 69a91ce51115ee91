"""MAVLink 2 signing end to end (real UDP on 127.0.0.1, the SITL and the monitor as separate processes):
a signed SITL rejects unsigned and wrongly signed commands and control, and accepts signed ones; a
monitor with ``--signing-key`` signs what it sends, works with a vehicle holding the same key, and
ignores (and counts) unsigned and wrongly signed input."""

from __future__ import annotations

import ast
import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from fdi_monitor.mavlink.link import Link
from tests.conftest import ROOT, free_udp_port
from tests.procs import AHRS_FAULT_AT_S, AHRS_FAULT_SCENARIO, Output, kill_leftovers
from tests.procs import MONITOR_EVENT as EVENT
from tests.procs import MONITOR_FINAL_STATUS as FINAL_STATUS
from tests.procs import MONITOR_STOPPED as STOPPED

pytestmark = pytest.mark.network

SCENARIO = """
name = "signing"
duration_s = 8.0
seed = 2
[manoeuvre]
climb_start_s = 2.0
climb_rate_mps = 1.0
"""


def _client(port: int, key: bytes | None, sysid: int, compid: int = 190) -> mavutil.mavfile:
    c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=compid)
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
    # all three are ground stations (system 255, which config/sitl.toml lets command), told apart by
    # their component ids: only the signature decides here
    signed = _client(port, key, 255, 190)
    unsigned = _client(port, None, 255, 191)
    wrong = _client(port, os.urandom(32), 255, 192)
    acks: dict[int, list[object]] = {190: [], 191: [], 192: []}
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
            for compid, c in ((190, signed), (191, unsigned), (192, wrong)):
                while (m := c.recv_match(blocking=False)) is not None:
                    if m.get_type() == "COMMAND_ACK":
                        acks[compid].append(m)
                    if m.get_type() == "STATUSTEXT" and "external controller" in m.text:
                        external_seen_unsigned = True
            time.sleep(0.05)
        out, err = sitl.communicate(timeout=15)
    finally:
        kill_leftovers(sitl)
        for c in (signed, unsigned, wrong):
            c.close()
    assert sitl.returncode == 0, err
    # the signed command was accepted (the ACK goes to every live peer; it answers 255:190)
    answered = [m for m in acks[190] if (m.target_system, m.target_component) == (255, 190)]
    assert [(m.command, m.result) for m in answered] == [(420, mavutil.mavlink.MAV_RESULT_ACCEPTED)]
    # nothing answered the unsigned or wrongly signed senders, and no external control took over
    for ms in acks.values():
        assert not [m for m in ms if m.target_component in (191, 192)]
    assert not external_seen_unsigned
    assert "injected sensor:ahrs" not in err
    # and the SITL counted the rejections: 20 commands + 20 controls + heartbeats from each bad sender
    counts = out.strip().splitlines()[-1]
    assert "'injections': 1" in counts
    rejected = ast.literal_eval(counts.split("rejected input ")[1])  # the dict the SITL prints
    assert rejected.get("unsigned_rejected", 0) >= 40 and rejected.get("bad_signature", 0) >= 40


# ---- the monitor: `fdi-monitor run --signing-key` -------------------------------------------------

SIGNING_EPOCH_S = 1420070400  # MAVLink signing timestamps: 10 us units since 2015-01-01


def _signing_time_s(packet: bytes) -> float:
    """Wall-clock time (Unix seconds) of a signed MAVLink 2 packet's signature timestamp."""
    return int.from_bytes(packet[-12:-6], "little") * 1e-5 + SIGNING_EPOCH_S


def _start_monitor(tmp_path: Path, port: int, key_file: Path, listen_port: int) -> tuple[subprocess.Popen[str],
                                                                                          Output, Output]:
    monitor = subprocess.Popen(
        [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", f"udpin:127.0.0.1:{port}", "--signing-key",
         str(key_file), "--out", f"udpout:127.0.0.1:{listen_port}", "--tlog", str(tmp_path / "monitor.tlog"), "-v"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    out, err = Output(monitor.stdout, "monitor-stdout"), Output(monitor.stderr, "monitor-stderr")
    if out.wait_for("watching", 30.0) is None:
        monitor.kill()
        monitor.wait()
        raise AssertionError(f"the monitor did not start: {out.close()} {err.close()}")
    time.sleep(0.3)  # the socket is bound just after the line is printed
    return monitor, out, err


def _start_sitl(tmp_path: Path, port: int, key_file: Path | None) -> subprocess.Popen[str]:
    (tmp_path / "m.toml").write_text(AHRS_FAULT_SCENARIO)
    args = [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(tmp_path / "m.toml"), "--speedup", "2",
            "--out", f"udpout:127.0.0.1:{port}", "--tlog", str(tmp_path / "sitl.tlog")]
    if key_file is not None:
        args += ["--signing-key", str(key_file)]
    return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _drain(conn: mavutil.mavfile, into: list[tuple[float, Any]]) -> None:
    while (m := conn.recv_match(blocking=False)) is not None:
        into.append((time.time(), m))


def _stop_monitor(monitor: subprocess.Popen[str], out: Output, err: Output) -> tuple[str, str]:
    if monitor.poll() is None:
        monitor.send_signal(signal.SIGINT)
    try:
        monitor.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        monitor.kill()
        monitor.wait()
    return out.close(), err.close()


def _tlog(path: Path) -> list[tuple[float, Any]]:
    log = mavutil.mavlink_connection(str(path))
    records = []
    while (m := log.recv_match()) is not None:
        records.append((m._timestamp, m))
    log.close()
    return records


def test_signed_monitor_detects_a_signed_sitl_fault_and_ignores_impersonators(tmp_path: Path) -> None:
    """SITL and monitor share a key: the fault is declared and the monitor's STATUSTEXT reaches a
    listener signed with that key. Meanwhile an impersonator (the vehicle's sysid/compid) sends sensor
    messages unsigned and signed with another key, the latter with a timestamp an hour ahead: every
    one is rejected and counted by reason, and none of them blinds the monitor to the real vehicle."""
    key, wrong = os.urandom(32), os.urandom(32)
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(key)
    p_mon, p_listen = free_udp_port(), free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_listen}", source_system=254)
    listener.setup_signing(key, sign_outgoing=False)
    fake_unsigned = _client(p_mon, None, 1)
    fake_wrong = _client(p_mon, wrong, 1)
    for fake in (fake_unsigned, fake_wrong):
        fake.mav.srcComponent = 1
    # the vehicle's own stream (link id 0, sysid 1, compid 1), an hour ahead: if a packet that fails
    # its signature check could still move that stream's replay window, the vehicle's next packets would
    # all look replayed and the monitor would go blind
    fake_wrong.mav.signing.link_id = 0
    fake_wrong.mav.signing.timestamp += 3600 * 100_000
    monitor, mon_out, mon_err = _start_monitor(tmp_path, p_mon, key_file, p_listen)
    sitl = _start_sitl(tmp_path, p_mon, key_file)
    heard: list[tuple[float, Any]] = []
    n_unsigned = n_wrong = 0
    try:
        deadline = time.monotonic() + 30.0
        spoofed = False
        while time.monotonic() < deadline and sitl.poll() is None:
            _drain(listener, heard)
            got_data = any(m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "ahrs_fail" for _, m in heard)
            if not spoofed and got_data:  # the monitor is processing the real vehicle: now the impersonators
                for i in range(25):
                    for fake in (fake_unsigned, fake_wrong):
                        fake.mav.attitude_send(int(1e3 + i), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                        fake.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_VTOL_TILTROTOR,
                                                mavutil.mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 0)
                    n_unsigned += 2
                    n_wrong += 2
                spoofed = True
            time.sleep(0.02)
        sitl_out, sitl_err = sitl.communicate(timeout=15)
        time.sleep(0.3)
        _drain(listener, heard)
        out, err = _stop_monitor(monitor, mon_out, mon_err)
        _drain(listener, heard)
    finally:
        kill_leftovers(sitl, monitor)
        for c in (listener, fake_unsigned, fake_wrong):
            c.close()
    assert spoofed and sitl.returncode == 0, sitl_err
    assert monitor.returncode == 0, err
    # the real vehicle's fault, declared on time, and nothing else
    events = [(float(m[1]), m[2], m[3], m[4]) for m in EVENT.finditer(out)]
    declared = [e for e in events if e[1] == "declared" and e[3] != "stale"]
    assert [e[2:] for e in declared] == [("sensor:ahrs", "no_signal")], (out, err)
    assert AHRS_FAULT_AT_S <= declared[0][0] <= AHRS_FAULT_AT_S + 0.3
    # sensors are reported stale only once the SITL has stopped sending (at the end of its scenario)
    assert all(e[0] >= 7.0 - 0.05 for e in events if e[3] == "stale"), events
    # the impersonators: rejected, each counted by its reason
    final = FINAL_STATUS.search(err)
    assert final is not None, err
    drops, bad_data, unsigned, bad_signature = (int(final[i]) for i in range(1, 5))
    assert (unsigned, bad_signature, bad_data) == (n_unsigned, n_wrong, 0), final[0]
    stopped = STOPPED.search(out)
    assert stopped is not None and int(stopped[3]) == drops >= n_unsigned + n_wrong, out
    drop_values = [m.value for _, m in heard if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "fdi_drops"]
    assert drop_values and drop_values[-1] >= n_unsigned + n_wrong
    # what the monitor sends is signed with the key (the listener verified it), timestamped on the wall clock
    from_monitor = [(t, m) for t, m in heard if m.get_srcComponent() == 191]
    assert from_monitor and all(m.get_signed() for _, m in from_monitor)
    assert listener.mav.signing.badsig_count == 0
    text = [m for _, m in from_monitor
            if m.get_type() == "STATUSTEXT" and m.text.startswith("FDI sensor:ahrs no_signal")]
    assert text and text[0].severity == mavutil.mavlink.MAV_SEVERITY_CRITICAL
    lag_s = max(abs(t - _signing_time_s(m.get_msgbuf())) for t, m in from_monitor)
    print(f"monitor signing timestamps: at most {lag_s:.3f} s off the wall clock")
    assert lag_s < 1.0, f"monitor signing timestamps are {lag_s:.1f} s off the wall clock"
    # the SITL accepted the monitor's signed heartbeats and rejected nothing; its own stamps track the clock too
    assert "rejected input {}" in sitl_out, sitl_out
    records = _tlog(tmp_path / "sitl.tlog")
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191 for _, m in records)
    sent = [(t, m) for t, m in records if m.get_srcComponent() == 1]
    sitl_lag_s = max(abs(t - _signing_time_s(m.get_msgbuf())) for t, m in sent[-200:])
    assert sitl_lag_s < 1.0, f"SITL signing timestamps are {sitl_lag_s:.1f} s off the wall clock"


@pytest.mark.parametrize("vehicle_key", ["none", "another key"])
def test_signed_monitor_ignores_an_unsigned_or_wrongly_signed_vehicle(tmp_path: Path, vehicle_key: str) -> None:
    """A monitor with a key fed by a SITL without it (unsigned, or signed with another key) processes
    no sample, declares nothing although the SITL flies a fault, does not talk to that vehicle, and
    counts every rejected message (final status line, stop line, and the fdi_drops indicator)."""
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(os.urandom(32))
    sitl_key = None
    if vehicle_key == "another key":
        sitl_key = tmp_path / "other.bin"
        sitl_key.write_bytes(os.urandom(32))
    p_mon, p_listen = free_udp_port(), free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_listen}", source_system=254)
    monitor, mon_out, mon_err = _start_monitor(tmp_path, p_mon, key_file, p_listen)
    sitl = _start_sitl(tmp_path, p_mon, sitl_key)
    heard: list[tuple[float, Any]] = []
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and sitl.poll() is None:
            _drain(listener, heard)
            time.sleep(0.02)
        _, sitl_err = sitl.communicate(timeout=15)
        time.sleep(0.5)  # at least two indicator periods after the last packet
        _drain(listener, heard)
        out, err = _stop_monitor(monitor, mon_out, mon_err)
    finally:
        kill_leftovers(sitl, monitor)
        listener.close()
    assert sitl.returncode == 0, sitl_err
    assert monitor.returncode == 0, err
    assert not EVENT.search(out), out
    stopped = STOPPED.search(out)
    assert stopped is not None, out
    assert (float(stopped[1]), int(stopped[2])) == (0.0, 0)  # no sample processed, no event
    sent = [m for _, m in _tlog(tmp_path / "sitl.tlog") if m.get_srcComponent() == 1]
    final = FINAL_STATUS.search(err)
    assert final is not None, err
    drops, bad_data, unsigned, bad_signature = (int(final[i]) for i in range(1, 5))
    rejected = unsigned if sitl_key is None else bad_signature
    assert (unsigned if sitl_key is not None else bad_signature, bad_data) == (0, 0), final[0]
    assert drops == rejected == int(stopped[3])
    assert 0.98 * len(sent) <= rejected <= len(sent), (rejected, len(sent))
    drop_values = [m.value for _, m in heard if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "fdi_drops"]
    assert drop_values and drop_values[-1] == rejected
    assert drop_values == sorted(drop_values)
    names = {m.name for _, m in heard if m.get_type() == "NAMED_VALUE_FLOAT"}
    assert names == {"fdi_drops"}  # no posterior goes out before a sample has been processed
    assert [m for _, m in heard if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191]  # alive
    # and it never answered the vehicle it could not authenticate
    assert not [m for _, m in _tlog(tmp_path / "sitl.tlog") if m.get_srcComponent() == 191]


# ---- the link's signing rules, in-process ---------------------------------------------------------

def _signed_codec(key: bytes, *, timestamp_s: float | None = None) -> Any:
    """A bare pymavlink codec signing as the vehicle (sysid 1, compid 1, link id 0)."""
    from pymavlink.dialects.v20 import common as mavlink2

    codec = mavlink2.MAVLink(None, 1, 1)
    codec.signing.secret_key = key
    codec.signing.sign_outgoing = True
    codec.signing.link_id = 0
    codec.signing.timestamp = int(((time.time() if timestamp_s is None else timestamp_s) - SIGNING_EPOCH_S) * 1e5)
    return codec


async def test_a_wrongly_signed_packet_does_not_move_the_vehicles_replay_window() -> None:
    """A packet that fails its signature check, carrying the vehicle's stream ids and a timestamp an hour
    ahead, is rejected and leaves the stream alone: the vehicle's next genuine packet still gets through
    (pymavlink alone records the timestamp before it checks the signature, and then rejects every
    genuine packet after it as a replay)."""
    key = os.urandom(32)
    inbox: list[Any] = []
    server = await Link.open("udpin:127.0.0.1:0", src_system=1, src_component=191,
                                on_message=lambda m, _p: inbox.append(m))
    try:
        server.setup_signing(key, sign_outgoing=True)
        port = server.local_address[1] if server.local_address else 0
        vehicle = _signed_codec(key)
        attacker = _signed_codec(os.urandom(32), timestamp_s=time.time() + 3600)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for custom_mode, codec in ((1, vehicle), (2, attacker), (3, vehicle), (4, vehicle)):
                packet = codec.heartbeat_encode(0, 0, 0, custom_mode, 0).pack(codec)
                sock.sendto(packet, ("127.0.0.1", port))
                await asyncio.sleep(0.05)
        assert [m.custom_mode for m in inbox] == [1, 3, 4]
        assert server.counters["bad_signature"] == 1
    finally:
        await server.close()


async def test_outgoing_signing_timestamps_follow_the_wall_clock() -> None:
    """pymavlink only adds 10 us per signed packet; the link keeps its stamps on the wall clock, so a
    receiver that starts later (its replay window starts at its own clock) still accepts it."""
    link = await Link.open("udpin:127.0.0.1:0", src_system=1, src_component=191, on_message=lambda m, _p: None)
    try:
        link.setup_signing(os.urandom(32), sign_outgoing=True)
        hb = link.codec.heartbeat_encode(0, 0, 0, 0, 0)
        first = _signing_time_s(link.send(hb))
        await asyncio.sleep(1.0)
        batch = link.send_batch([link.codec.heartbeat_encode(0, 0, 0, 0, 0) for _ in range(3)])
        second = _signing_time_s(link.send(hb))
    finally:
        await link.close()
    assert abs(first - time.time()) < 1.5 and abs(second - time.time()) < 0.2
    assert 0.9 < _signing_time_s(batch[0]) - first < 1.2
    stamps = [int.from_bytes(p[-12:-6], "little") for p in batch]
    assert stamps == sorted(set(stamps))  # strictly increasing within a batch
