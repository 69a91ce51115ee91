"""The fleet monitor (``fdi-monitor run --sysid 1-3``) against ``eagle-eye-sitl --vehicles 3`` on
127.0.0.1: one pipeline per vehicle, events as (k, 191) to vehicle k, and one vehicle's garbage and
reboot leave the others' declarations unchanged and on time."""

from __future__ import annotations

import asyncio
import os
import random
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.config import load_scenario
from fdi_monitor.errors import ConfigError
from fdi_monitor.live.fleet import parse_sysids
from fdi_monitor.mavlink.tlog import read_tlog
from fdi_monitor.model.vehicle import VehicleModel
from sim_bridge.endpoint import SitlOptions, SitlServer
from sim_bridge.sim import Simulation
from tests.conftest import ROOT, free_udp_port
from tests.procs import AHRS_FAULT_AT_S, AHRS_FAULT_SCENARIO, Output, kill_leftovers, stop_process

pytestmark = pytest.mark.network


def test_sysid_lists_parse_and_bad_parts_are_named() -> None:
    assert parse_sysids("1") == (1,)
    assert parse_sysids("1-3") == (1, 2, 3)
    assert parse_sysids("1-20,31") == (*range(1, 21), 31)
    assert parse_sysids("31, 2-3") == (2, 3, 31)
    for bad, part in (("1-x", "'1-x'"), ("0-3", "'0-3'"), ("5-2", "'5-2'"), ("1,,2", "''"), ("251", "'251'"),
                      ("1-3,2", "'2'")):
        with pytest.raises(ConfigError, match=f"--sysid: {part}"):
            parse_sysids(bad)


def test_bad_sysid_exits_2_naming_the_part(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "fdi_monitor.cli", "run", "--link", "udpin:127.0.0.1:9",
                           "--sysid", "1-4,x7", "--tlog", str(tmp_path / "m.tlog")],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "--sysid: 'x7': expected" in done.stderr, done.stderr
    assert not (tmp_path / "m.tlog").exists()


def _rogue_vehicle_2(port: int, model: VehicleModel, scenario_path: Path, stop: threading.Event) -> None:
    """A second vehicle 2 that has just booted (its clock from 0, beside the first one), plus garbage
    claiming to be vehicle 2: random bytes, frames with a bad CRC and HIGHRES_IMU full of NaN."""
    scenario = load_scenario(scenario_path, model.sensor_channels(), model.actuators.names)
    server = SitlServer(Simulation(model, scenario, seed=99), SitlOptions(run_to_end=True), sysid=2)
    rng = random.Random(5)
    codec = mavlink2.MAVLink(None, 2, 1)

    async def garbage() -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            while not stop.is_set():
                sock.sendto(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))), ("127.0.0.1", port))
                frame = bytearray(codec.highres_imu_encode(0, *([float("nan")] * 13), 0, 0).pack(codec))
                sock.sendto(bytes(frame), ("127.0.0.1", port))
                frame[-1] ^= 0xFF  # bad CRC
                sock.sendto(bytes(frame), ("127.0.0.1", port))
                await asyncio.sleep(0.01)
        finally:
            sock.close()

    async def main() -> None:
        task = asyncio.create_task(garbage())
        serve = asyncio.create_task(server.serve([f"udpout:127.0.0.1:{port}"]))
        while not stop.is_set() and not serve.done():
            await asyncio.sleep(0.05)
        server.stop()
        await serve
        task.cancel()

    asyncio.run(main())


def test_fleet_monitor_isolates_vehicles(tmp_path: Path, model: VehicleModel) -> None:
    port = free_udp_port()
    scenario = tmp_path / "ahrs.toml"
    scenario.write_text(AHRS_FAULT_SCENARIO)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    monitor = subprocess.Popen(
        [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", f"udpin:127.0.0.1:{port}", "--sysid", "1-3", "-v"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    sitl = None
    stop = threading.Event()
    rogue = threading.Thread(target=_rogue_vehicle_2, args=(port, model, scenario, stop), daemon=True)
    try:
        out = Output(monitor.stdout, "monitor")
        err = Output(monitor.stderr, "monitor-err")
        assert out.wait_for(r"fleet of 3 vehicles", 60) is not None, err.text()
        time.sleep(1.0)  # compiled kernels warm
        sitl = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--vehicles", "3",
             "--out", f"udpout:127.0.0.1:{port}", "--tlog", str(tmp_path / "sitl.tlog")],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert sitl.stdout is not None and "fleet of 3" in sitl.stdout.readline()
        time.sleep(1.5)  # the monitor pinned vehicle 2's replies to the SITL's address by now
        rogue.start()  # a second vehicle 2 (its timeline from 0) and garbage from vehicle 2
        _, sitl_err = sitl.communicate(timeout=30)
        stop.set()
        rogue.join(10)
        assert sitl.returncode == 0, sitl_err
        stop_process(monitor)
        text = out.close()
        log = err.close()
    finally:
        stop.set()
        kill_leftovers(sitl, monitor)
    assert monitor.returncode == 0, log
    (tmp_path / "monitor.out").write_text(text)
    (tmp_path / "monitor.err").write_text(log)
    events: dict[int, list[tuple[float, str, str, str]]] = {1: [], 2: [], 3: []}
    for line in text.splitlines():
        if line.startswith("vehicle ") and " t=" in line:
            head, _, rest = line.partition(": t=")
            t_s, action, target, mode = rest.split()[0], rest.split()[2], rest.split()[3], rest.split()[4]
            events[int(head.split()[1])].append((float(t_s), action, target, mode))
    for k in (1, 3):  # untouched: exactly the AHRS declaration, on time, while the SITL flew
        # (after the SITL's end at 7 s, the wall-clock watchdog may find the vehicles' sensors stale)
        flown = [(a, tg, m) for t, a, tg, m in events[k] if t < 6.99]
        assert flown == [("declared", "sensor:ahrs", "no_signal")], (k, text)
        assert AHRS_FAULT_AT_S < events[k][0][0] < AHRS_FAULT_AT_S + 0.5, (k, events[k])
    stops = {int(m.split()[2]): (int(m.split(", ")[1].split()[0]), int(m.split(", ")[2].split()[0]))
             for m in text.splitlines() if m.startswith("fdi-monitor: vehicle ")}
    assert stops[1] == (0, 0) and stops[3] == (0, 0), text  # (drops, restarts)
    assert stops[2][0] > 500, text  # vehicle 2's garbage and its second timeline: counted as its own drops
    # what the monitor said went out as (k, 191) to the SITL, which recorded it
    senders = {(m.get_srcSystem(), m.get_srcComponent()) for _, m in read_tlog(tmp_path / "sitl.tlog")
               if m.get_type() in ("HEARTBEAT", "STATUSTEXT")}
    assert {(1, 191), (2, 191), (3, 191)} <= senders, senders
