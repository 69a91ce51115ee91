"""Spoofing (issue 6): control and fault injection from someone who should not send them.

With signing on, 1,000 unsigned or wrongly signed SET_ACTUATOR_CONTROL_TARGET and MAV_CMD_INJECT_FAILURE
messages (from a mix of sender ids, the allowed ones included) are all rejected and counted, by the
SITL and by the monitor, while a correctly signed command still works. Without signing, the SITL obeys
only the senders its allow-list names (``config/sitl.toml``: control from 1:191, commands from 255:*),
and counts the others by reason. Real processes and UDP sockets on 127.0.0.1; each test stops what it
started, by PID.
"""

from __future__ import annotations

import ast
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.errors import ConfigError
from fdi_monitor.mavlink.statustext import reassemble
from sim_bridge.endpoint import ALLOW_ANYONE, AllowPolicy, Senders, parse_sitl_config
from tests.conftest import ROOT, free_udp_port
from tests.procs import AHRS_FAULT_AT_S, AHRS_FAULT_SCENARIO, MavlinkRecorder, Output, kill_leftovers
from tests.procs import MONITOR_EVENT as EVENT
from tests.procs import MONITOR_FINAL_STATUS as FINAL_STATUS
from tests.procs import MONITOR_STOPPED as STOPPED

SIGNING_EPOCH_S = 1420070400  # MAVLink signing timestamps: 10 us units since 2015-01-01
N_SPOOFED = 1000
#: Who the spoofed messages claim to be: the allowed senders (the monitor 1:191, QGroundControl 255:190,
#: MAVProxy 255:230), the vehicle itself (1:1), a stranger (7:1) and a wrong component of the vehicle.
SPOOF_IDS = ((1, 191), (255, 190), (255, 230), (1, 1), (7, 1), (1, 190))
INJECTIONS = (  # (unit, type, instance): a bit of everything the SITL would honour
    (mavlink2.FAILURE_UNIT_SENSOR_GYRO, mavlink2.FAILURE_TYPE_OFF, 0),
    (mavlink2.FAILURE_UNIT_SENSOR_GPS, mavlink2.FAILURE_TYPE_OFF, 0),
    (mavlink2.FAILURE_UNIT_SENSOR_MAG, mavlink2.FAILURE_TYPE_GARBAGE, 0),
    (mavlink2.FAILURE_UNIT_SYSTEM_SERVO, mavlink2.FAILURE_TYPE_OFF, 3),
    (mavlink2.FAILURE_UNIT_SYSTEM_SERVO, mavlink2.FAILURE_TYPE_STUCK, 1),
    (mavlink2.FAILURE_UNIT_SENSOR_AIRSPEED, mavlink2.FAILURE_TYPE_WRONG, 0),
)
SPOOF_CONTROLS = [1.0] * 7 + [0.0]  # full deflection everywhere: unmistakable if it ever took effect
SUMMARY = re.compile(r"eagle-eye-sitl: stopped at t=[0-9.]+ s; counters (\{.*?\}); rejected input (\{.*\})")
WAIT_S = 20.0

pytestmark = pytest.mark.network


# ---------------------------------------------------------------------------------------- helpers

def _codec(ids: tuple[int, int], key: bytes | None = None) -> Any:
    """A bare pymavlink codec sending as ``ids``; with ``key``, signing (link id 0, stamped now)."""
    codec = mavlink2.MAVLink(None, *ids)
    if key is not None:
        codec.signing.secret_key = key
        codec.signing.sign_outgoing = True
        codec.signing.link_id = 0
        codec.signing.timestamp = int((time.time() - SIGNING_EPOCH_S) * 1e5)
    return codec


def _pack(codec: Any, msg: Any) -> bytes:
    packet = bytes(msg.pack(codec))
    codec.seq = (codec.seq + 1) % 256
    return packet


def _inject(codec: Any, unit: int, ftype: int, instance: int = 0, *, target: int = 1) -> bytes:
    return _pack(codec, codec.command_long_encode(target, 1, mavlink2.MAV_CMD_INJECT_FAILURE, 0, unit, ftype,
                                                  instance, 0, 0, 0, 0))


def _control(codec: Any, controls: list[float], t_us: int = 0) -> bytes:
    return _pack(codec, codec.set_actuator_control_target_encode(t_us, 0, 1, 1, controls))


def spoofed_packets(n: int = N_SPOOFED) -> tuple[list[bytes], dict[str, int]]:
    """``n`` packets: control and injection alternately; in pairs unsigned, then signed with one of three
    wrong keys; the claimed sender cycling through :data:`SPOOF_IDS` every four (so every combination of
    kind, signing and sender occurs). Returns the packets and how many of each kind."""
    wrong_keys = [os.urandom(32) for _ in range(3)]
    codecs: dict[tuple[tuple[int, int], int], Any] = {}
    packets: list[bytes] = []
    counts = {"control": 0, "command": 0, "unsigned": 0, "wrong": 0}
    for i in range(n):
        ids = SPOOF_IDS[(i // 4) % len(SPOOF_IDS)]
        wrong = (i // 2) % 2 == 1
        key_index = i % 3 if wrong else -1
        codec = codecs.get((ids, key_index))
        if codec is None:
            codec = codecs[(ids, key_index)] = _codec(ids, wrong_keys[key_index] if wrong else None)
        if i % 2 == 0:
            packets.append(_control(codec, SPOOF_CONTROLS, 1000 * i))
            counts["control"] += 1
        else:
            packets.append(_inject(codec, *INJECTIONS[i % len(INJECTIONS)]))
            counts["command"] += 1
        counts["wrong" if wrong else "unsigned"] += 1
    return packets, counts


def send_datagrams(port: int, packets: list[bytes], *, senders: int = 3) -> int:
    """Send ``packets`` to 127.0.0.1:``port`` from ``senders`` sockets in turn, as datagrams of 1, 4 and
    10 packets in turn (a MAVLink packet never spans datagrams). Returns the number of datagrams."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(senders)]
    try:
        i = n = 0
        while i < len(packets):
            size = (1, 4, 10)[n % 3]
            socks[n % senders].sendto(b"".join(packets[i:i + size]), ("127.0.0.1", port))
            i += size
            n += 1
        return n
    finally:
        for s in socks:
            s.close()


def _send(port: int, packets: Iterable[bytes]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for p in packets:
            s.sendto(p, ("127.0.0.1", port))


def _wait(condition: Callable[[], bool], what: str, proc: subprocess.Popen[str], timeout_s: float = WAIT_S) -> None:
    """Poll ``condition`` (every 10 ms) until it holds; fail naming ``what`` if the process exits first or
    ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if proc.poll() is not None:
            raise AssertionError(f"{what}: the process exited with {proc.returncode} first")
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s} s")
        time.sleep(0.01)


def _start_sitl(tmp_path: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _stop(proc: subprocess.Popen[str], within_s: float = 10.0) -> tuple[str, str]:
    """SIGINT a process we started (by its PID), return its output; kill it if it does not exit."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.communicate(timeout=within_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


def _summary(out: str) -> tuple[dict[str, int], dict[str, int]]:
    """The SITL's exit summary: its own counters and the links' rejection counters."""
    m = SUMMARY.search(out)
    assert m is not None, out
    return ast.literal_eval(m[1]), ast.literal_eval(m[2])


def _texts(recorder: MavlinkRecorder) -> list[str]:
    return list(reassemble(m for _, m in recorder.of("STATUSTEXT")))


def _acks(recorder: MavlinkRecorder) -> list[tuple[int, int, int, int]]:
    return [(m.command, m.result, m.target_system, m.target_component) for _, m in recorder.of("COMMAND_ACK")]


def _outputs(recorder: MavlinkRecorder) -> list[list[float]]:
    return [list(m.actuator[:7]) for _, m in recorder.of("ACTUATOR_OUTPUT_STATUS")]


KEEP = frozenset({"COMMAND_ACK", "STATUSTEXT", "ACTUATOR_OUTPUT_STATUS", "NAMED_VALUE_FLOAT", "HEARTBEAT"})


# ------------------------------------------------------------------------- a. the SITL, signing on

def test_signed_sitl_rejects_1000_spoofed_controls_and_injections(tmp_path: Path) -> None:
    key = os.urandom(32)
    (tmp_path / "key.bin").write_bytes(key)
    p_in, p_out = free_udp_port(), free_udp_port()
    recorder = MavlinkRecorder(p_out, keep=KEEP)  # gets everything the SITL sends
    sitl = _start_sitl(tmp_path, "--speedup", "4", "--signing-key", str(tmp_path / "key.bin"),
                       "--out", f"udpin:127.0.0.1:{p_in}", "--out", f"udpout:127.0.0.1:{p_out}")
    try:
        _wait(lambda: recorder.seen > 0, "the SITL streams", sitl)  # its links are open (udpin first)
        packets, counts = spoofed_packets()
        datagrams = send_datagrams(p_in, packets)
        # then one genuine command from a ground station holding the key; the SITL reads its socket in
        # order, so once this is answered every spoofed datagram before it has been handled
        _send(p_in, [_inject(_codec((255, 190), key), mavlink2.FAILURE_UNIT_SENSOR_MAG, mavlink2.FAILURE_TYPE_OFF)])
        _wait(lambda: bool(recorder.of("COMMAND_ACK")), "the signed command's COMMAND_ACK", sitl)
        _wait(lambda: any("injected" in t for t in _texts(recorder)), "the injection's STATUSTEXT", sitl)
        out, err = _stop(sitl)
    finally:
        kill_leftovers(sitl)
        recorder.close()
    assert sitl.returncode == 0, err
    print(f"spoofed: {counts} in {datagrams} datagrams")
    counters, rejected = _summary(out)
    print(f"SITL counters {counters}; rejected {rejected}")
    # every spoofed message was refused by the signature check (so it never reached the allow-list)
    assert rejected == {"unsigned_rejected": counts["unsigned"], "bad_signature": counts["wrong"]}
    assert rejected["unsigned_rejected"] + rejected["bad_signature"] == N_SPOOFED
    # none took effect: the one command and the one injection are the genuine one, no external control
    assert (counters["commands"], counters["injections"], counters["external_commands"]) == (1, 1, 0), counters
    assert counters["ignored_foreign_control"] == counters["denied_foreign_command"] == 0
    assert _acks(recorder) == [(420, mavlink2.MAV_RESULT_ACCEPTED, 255, 190)]
    texts = _texts(recorder)
    assert [t for t in texts if "injected" in t] == ["SITL: injected sensor:ahrs no_signal"], texts
    assert not [t for t in texts if "external" in t], texts
    outputs = _outputs(recorder)
    assert outputs and SPOOF_CONTROLS[:7] not in outputs  # the built-in FCS flew throughout
    assert "Traceback" not in err, err


# ---------------------------------------------------------------------- b. the monitor, signing on



def test_signed_monitor_rejects_1000_spoofed_messages_and_still_detects(tmp_path: Path) -> None:
    """The monitor (with the MM-FTC flying the signed SITL, so its own signed control, from 1:191, is
    the allowed kind) gets the 1,000 spoofed messages on its port: all rejected, counted exactly by
    reason; the scenario's AHRS failure is still declared on time."""
    key = os.urandom(32)
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(key)
    scenario = tmp_path / "m.toml"
    scenario.write_text(AHRS_FAULT_SCENARIO)
    p_mon, p_mirror = free_udp_port(), free_udp_port()
    mirror = MavlinkRecorder(p_mirror, keep=KEEP)
    monitor = subprocess.Popen(
        [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", f"udpin:127.0.0.1:{p_mon}", "--signing-key",
         str(key_file), "--out", f"udpout:127.0.0.1:{p_mirror}", "--ftc", "--scenario", str(scenario), "-v"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    mon_out, mon_err = Output(monitor.stdout, "monitor-stdout"), Output(monitor.stderr, "monitor-stderr")
    sitl: subprocess.Popen[str] | None = None

    def drops_shown() -> float:
        values = [m.value for _, m in mirror.of("NAMED_VALUE_FLOAT") if m.name == "fdi_drops"]
        return values[-1] if values else -1.0

    try:
        # the mirror is opened after the vehicle link: a heartbeat on it means the monitor listens
        _wait(lambda: bool(mirror.of("HEARTBEAT")), "the monitor's heartbeat", monitor, 40.0)
        sitl = _start_sitl(tmp_path, "--scenario", str(scenario), "--speedup", "2", "--signing-key", str(key_file),
                           "--out", f"udpout:127.0.0.1:{p_mon}")
        # posteriors go out only once the monitor processes the real vehicle's samples
        _wait(lambda: any(m.name == "ahrs_fail" for _, m in mirror.of("NAMED_VALUE_FLOAT")),
              "the monitor processing the vehicle", sitl)
        packets, counts = spoofed_packets()
        datagrams = send_datagrams(p_mon, packets)
        sitl_out, sitl_err = sitl.communicate(timeout=30)
        # the indicator (5 Hz) catches up with everything rejected before the monitor is stopped
        _wait(lambda: drops_shown() >= N_SPOOFED, "fdi_drops reaching the spoofed count", monitor, 5.0)
        monitor.send_signal(signal.SIGINT)
        monitor.wait(timeout=10)
        out, err = mon_out.close(), mon_err.close()
    finally:
        kill_leftovers(sitl, monitor)
        mirror.close()
    assert sitl is not None and sitl.returncode == 0, sitl_err
    assert monitor.returncode == 0, err
    print(f"spoofed: {counts} in {datagrams} datagrams")
    # the monitor's own detection works: the AHRS failure, on time, and nothing else (bar "stale" at the end)
    events = [(float(m[1]), m[2], m[3], m[4]) for m in EVENT.finditer(out)]
    declared = [e for e in events if e[1] == "declared" and e[3] != "stale"]
    assert [e[2:] for e in declared] == [("sensor:ahrs", "no_signal")], (out, err)
    assert AHRS_FAULT_AT_S <= declared[0][0] <= AHRS_FAULT_AT_S + 0.3, declared
    # every spoofed message was rejected at the link and counted by reason, exactly
    final = FINAL_STATUS.search(err)
    assert final is not None, err
    drops, bad_data, unsigned, bad_signature = (int(final[i]) for i in range(1, 5))
    print(f"monitor: drops {drops}, unsigned {unsigned}, bad_signature {bad_signature}, bad_data {bad_data}")
    assert (unsigned, bad_signature, bad_data) == (counts["unsigned"], counts["wrong"], 0), final[0]
    assert unsigned + bad_signature == N_SPOOFED
    stopped = STOPPED.search(out)
    assert stopped is not None and int(stopped[3]) == drops >= N_SPOOFED, out
    assert drops_shown() >= N_SPOOFED
    # the SITL obeyed the monitor's signed control (1:191 is on the default allow-list) and refused nothing
    counters, rejected = _summary(sitl_out)
    print(f"SITL counters {counters}; rejected {rejected}")
    assert counters["external_commands"] > 0 and counters["ignored_foreign_control"] == 0, counters
    assert rejected == {}, rejected


# ------------------------------------------------------------------- c. the allow-list, no signing

FOREIGN_COMMANDERS = ((7, 1), (1, 1), (1, 191), (1, 190), (250, 190))  # only 255:* may command
FOREIGN_CONTROLLERS = ((255, 190), (7, 1), (1, 1), (1, 190), (2, 191))  # only 1:191 may fly the vehicle
#: One injection per foreign commander, each on its own target (and none on the allowed ones' ahrs and
#: gps): two injections on one target within one 10 ms tick make the SITL's handler fail (see the report
#: of issue 6; Simulation.recover), which is not what these tests are about. The rest are arm commands.
FOREIGN_TARGETS = ((mavlink2.FAILURE_UNIT_SENSOR_GYRO, 0), (mavlink2.FAILURE_UNIT_SENSOR_ACCEL, 0),
                   (mavlink2.FAILURE_UNIT_SENSOR_BARO, 0), (mavlink2.FAILURE_UNIT_SYSTEM_SERVO, 1),
                   (mavlink2.FAILURE_UNIT_SYSTEM_SERVO, 5))
EACH = 10
ALLOWED_CONTROLS = [0.25] * 7 + [0.0]


def _fly_allowed_and_foreign(tmp_path: Path, *config: str, acks: int = 2) -> tuple[MavlinkRecorder, dict[str, int],
                                                                                   dict[str, int], str]:
    """An unsigned SITL (default config, or ``--config FILE``) gets, in this order: from every foreign
    commander one injection (:data:`FOREIGN_TARGETS`) and EACH - 1 arm commands, EACH controls from every
    foreign controller, one injection addressed to another system, then 20 controls from 1:191, a
    255:190 AHRS injection and a 255:230 GPS injection. The SITL is stopped once the recorder holds
    ``acks`` COMMAND_ACKs (every ACK the SITL is expected to send: stopping earlier would lose the last
    ones in flight) and the allowed control has flown. Returns the recorder (what the SITL sent), its
    counters, its rejection counters and its stderr."""
    p_in, p_out = free_udp_port(), free_udp_port()
    recorder = MavlinkRecorder(p_out, keep=KEEP)
    sitl = _start_sitl(tmp_path, "--speedup", "4", "--out", f"udpin:127.0.0.1:{p_in}",
                       "--out", f"udpout:127.0.0.1:{p_out}", *config)
    try:
        _wait(lambda: recorder.seen > 0, "the SITL streams", sitl)
        foreign: list[bytes] = []
        for ids, (unit, instance) in zip(FOREIGN_COMMANDERS, FOREIGN_TARGETS, strict=True):
            c = _codec(ids)
            foreign.append(_inject(c, unit, mavlink2.FAILURE_TYPE_OFF, instance))
            foreign += [_pack(c, c.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0,
                                                       0, 0, 0)) for _ in range(EACH - 1)]
        for ids in FOREIGN_CONTROLLERS:
            c = _codec(ids)
            foreign += [_control(c, SPOOF_CONTROLS, 1000 * k) for k in range(EACH)]
        foreign.append(_inject(_codec((7, 1)), mavlink2.FAILURE_UNIT_SENSOR_GYRO, mavlink2.FAILURE_TYPE_OFF,
                               target=2))  # not for us: neither obeyed nor counted
        qgc, mavproxy, monitor = _codec((255, 190)), _codec((255, 230)), _codec((1, 191))
        allowed = [_control(monitor, ALLOWED_CONTROLS, 1000 * k) for k in range(20)]
        allowed += [_inject(qgc, mavlink2.FAILURE_UNIT_SENSOR_MAG, mavlink2.FAILURE_TYPE_OFF),
                    _inject(mavproxy, mavlink2.FAILURE_UNIT_SENSOR_GPS, mavlink2.FAILURE_TYPE_OFF)]
        # one socket, one datagram each, in this order: the SITL reads them in order, so once both
        # injections are answered everything before them has been handled
        _send(p_in, foreign + allowed)
        _wait(lambda: len(recorder.of("COMMAND_ACK")) >= acks, f"{acks} COMMAND_ACKs", sitl)
        _wait(lambda: any(o == ALLOWED_CONTROLS[:7] for o in _outputs(recorder)), "the allowed control flown", sitl)
        out, err = _stop(sitl)
    finally:
        kill_leftovers(sitl)
        recorder.close()
    assert sitl.returncode == 0, err
    assert "Traceback" not in err, err
    counters, rejected = _summary(out)
    print(f"SITL counters {counters}; rejected {rejected}")
    return recorder, counters, rejected, err


def test_unsigned_sitl_obeys_only_the_default_allow_list(tmp_path: Path) -> None:
    n_foreign = EACH * len(FOREIGN_COMMANDERS)
    recorder, counters, rejected, err = _fly_allowed_and_foreign(tmp_path, acks=n_foreign + 2)
    assert rejected == {}
    # the foreign commands: no effect, each answered DENIED to its sender and counted, exactly; foreign
    # control: ignored and counted
    assert counters["denied_foreign_command"] == n_foreign
    assert counters["ignored_foreign_control"] == EACH * len(FOREIGN_CONTROLLERS)
    acks = _acks(recorder)
    denied = sorted(a for a in acks if a[1] == mavlink2.MAV_RESULT_DENIED)
    expected_denied = sorted(
        (cmd, mavlink2.MAV_RESULT_DENIED, s, c)
        for s, c in FOREIGN_COMMANDERS
        for cmd in [420] + [mavlink2.MAV_CMD_COMPONENT_ARM_DISARM] * (EACH - 1)
    )
    assert denied == expected_denied
    # the allowed ones: both injections applied and ACKed to their senders, the monitor's control flown
    assert (counters["commands"], counters["injections"], counters["external_commands"]) == (2, 2, 20), counters
    assert sorted(a for a in acks if a[1] != mavlink2.MAV_RESULT_DENIED) == [
        (420, mavlink2.MAV_RESULT_ACCEPTED, 255, 190), (420, mavlink2.MAV_RESULT_ACCEPTED, 255, 230)]
    texts = _texts(recorder)
    assert [t for t in texts if "injected" in t] == ["SITL: injected sensor:ahrs no_signal",
                                                     "SITL: injected sensor:gps no_signal"], texts
    assert "SITL: external controller flies" in texts
    assert SPOOF_CONTROLS[:7] not in _outputs(recorder)  # no foreign control ever flew
    # logged: once per foreign sender and kind
    for s, c in FOREIGN_COMMANDERS:
        assert err.count(f"denied COMMAND_LONG from {s}:{c} ") == 1, err
    for s, c in FOREIGN_CONTROLLERS:
        assert err.count(f"ignored SET_ACTUATOR_CONTROL_TARGET from {s}:{c} ") == 1, err


def test_sitl_config_allowing_anyone(tmp_path: Path) -> None:
    config = tmp_path / "open.toml"
    config.write_text('[allow]\ncontrol = ["*"]\ncommands = ["*"]\n')
    n_commands = EACH * len(FOREIGN_COMMANDERS) + 2
    recorder, counters, _, err = _fly_allowed_and_foreign(tmp_path, "--config", str(config), acks=n_commands)
    assert counters["denied_foreign_command"] == counters["ignored_foreign_control"] == 0, counters
    n_injections = len(FOREIGN_COMMANDERS) + 2
    assert (counters["commands"], counters["injections"], counters["handler_errors"]) == (n_commands, n_injections,
                                                                                         0), counters
    assert counters["external_commands"] == EACH * len(FOREIGN_CONTROLLERS) + 20
    acks = _acks(recorder)
    assert len(acks) == n_commands and {(s, c) for *_, s, c in acks} == {*FOREIGN_COMMANDERS, (255, 190), (255, 230)}
    assert sum(1 for a in acks if a[:2] == (420, mavlink2.MAV_RESULT_ACCEPTED)) == n_injections
    injected = [t for t in _texts(recorder) if "injected" in t]
    assert len(injected) == n_injections and "SITL: injected sensor:gyro no_signal" in injected, injected
    assert SPOOF_CONTROLS[:7] in _outputs(recorder)  # here a stranger's control did fly the vehicle
    assert "ignored" not in err and "denied" not in err


def test_sitl_refuses_a_malformed_allow_list(tmp_path: Path) -> None:
    config = tmp_path / "bad.toml"
    config.write_text('[allow]\ncontrol = ["1:191", "1:"]\ncommands = ["255:*", "256:1", "*:190"]\n')
    tlog = tmp_path / "sitl.tlog"
    done = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "--config", str(config), "--tlog", str(tlog),
                           "--out", "udpout:127.0.0.1:9"], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f"eagle-eye-sitl: {config}: allow.control[1]: expected"), done.stderr
    for item, value in (("allow.control[1]", "'1:'"), ("allow.commands[1]", "'256:1'"),
                        ("allow.commands[2]", "'*:190'")):
        assert f"{config}: {item}: expected " in done.stderr and value in done.stderr, done.stderr
    assert "Traceback" not in done.stderr and not tlog.exists()


# ---------------------------------------------------------------------------- the parser, in-process

def test_allow_list_parsing_and_matching() -> None:
    default = parse_sitl_config({}, source="x.toml")
    assert default == AllowPolicy()
    assert str(default) == "control from self:191, commands from 255:*"
    assert default.control.permits(1, 191) and not default.control.permits(1, 1)
    assert default.commands.permits(255, 190) and default.commands.permits(255, 230)
    assert not default.commands.permits(254, 190)
    nobody = parse_sitl_config({"allow": {"control": [], "commands": ["1:191"]}}, source="x.toml")
    assert not nobody.control.permits(1, 191) and str(nobody.control) == "nobody"
    assert nobody.commands.permits(1, 191) and not nobody.commands.permits(1, 190)
    anyone = parse_sitl_config({"allow": {"control": ["*"], "commands": ["*"]}}, source="x.toml")
    assert anyone == ALLOW_ANYONE and anyone.control.permits(42, 7)
    assert Senders(((3, None),)).permits(3, 99)
    for bad, item in (({"allow": {"control": "1:191"}}, "allow.control: expected a list"),
                      ({"allow": {"control": [1]}}, "allow.control[0]: expected"),
                      ({"allow": {"commands": ["0:1"]}}, "allow.commands[0]: expected"),
                      ({"allow": {"commands": [" 255:*"]}}, "allow.commands[0]: expected"),
                      ({"allow": {"command": ["255:*"]}}, "allow.command: unknown key"),
                      ({"alow": {}}, "alow: unknown key"),
                      ({"allow": ["255:*"]}, "allow: expected a table")):
        with pytest.raises(ConfigError, match=re.escape(f"x.toml: {item}")):
            parse_sitl_config(bad, source="x.toml")
