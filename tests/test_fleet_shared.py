"""Two fleet monitors share one vehicle network by sysid ranges and one MQTT broker (127.0.0.1): the
SITL fleet's two links fan every vehicle's traffic out to both; monitor A watches 1-2, B watches 3-4.
A is killed (SIGKILL, no goodbye): the broker says A's vehicles are offline (their Wills), B keeps its
own vehicles online and declares their failure on time."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import ROOT, free_udp_port
from tests.mqtt_broker import MosquittoBroker, make_broker
from tests.procs import AHRS_FAULT_AT_S, AHRS_FAULT_SCENARIO, Output, kill_leftovers, stop_process
from tests.test_mqtt import subscribed, wait_until

pytestmark = pytest.mark.network


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[MosquittoBroker]:
    b = make_broker(tmp_path / "broker")
    b.start()
    yield b
    b.stop()


def _monitor(port: int, sysids: str, broker_port: int) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "fdi_monitor.cli", "run", "--link", f"udpin:127.0.0.1:{port}", "--sysid", sysids,
         "--mqtt", f"127.0.0.1:{broker_port}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})


async def test_two_monitors_split_a_fleet_and_one_dies(tmp_path: Path, broker: MosquittoBroker) -> None:
    scenario = tmp_path / "ahrs.toml"
    scenario.write_text(AHRS_FAULT_SCENARIO)
    port_a, port_b = free_udp_port(), free_udp_port()
    a = _monitor(port_a, "1-2", broker.port)
    b = _monitor(port_b, "3,4", broker.port)
    sitl = None
    try:
        out_a, out_b = Output(a.stdout, "a"), Output(b.stdout, "b")
        err_b = Output(b.stderr, "b-err")
        Output(a.stderr, "a-err")
        for out in (out_a, out_b):
            assert out.wait_for("fleet of 2 vehicles", 60) is not None
        topics = [f"fdi/{k}/status" for k in (1, 2, 3, 4)] + ["fdi/3/events", "fdi/4/events"]
        async with subscribed(broker.port, *topics) as sub:
            await wait_until(lambda: all(sub.texts(f"fdi/{k}/status")[-1:] == ["online"] for k in (1, 2, 3, 4)),
                             20.0, "all four online")
            sitl = subprocess.Popen(
                [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--vehicles", "4",
                 "--out", f"udpout:127.0.0.1:{port_a}", "--out", f"udpout:127.0.0.1:{port_b}"],
                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            await asyncio.sleep(3.0)  # well before the AHRS fails at 4 s
            a.send_signal(signal.SIGKILL)
            a.wait(timeout=5)
            await wait_until(lambda: all(sub.texts(f"fdi/{k}/status")[-1:] == ["offline"] for k in (1, 2)),
                             20.0, "A's Wills")
            await wait_until(lambda: len(sub.json("fdi/3/events")) >= 1 and len(sub.json("fdi/4/events")) >= 1,
                             15.0, "B's events")
            assert all(sub.texts(f"fdi/{k}/status")[-1] == "online" for k in (3, 4))
            for k in (3, 4):
                first = sub.json(f"fdi/{k}/events")[0]
                assert (first["action"], first["target"], first["mode"]) == ("declared", "sensor:ahrs", "no_signal")
                assert AHRS_FAULT_AT_S < first["t_s"] < AHRS_FAULT_AT_S + 0.5, first
        _, sitl_err = sitl.communicate(timeout=30)
        assert sitl.returncode == 0, sitl_err
        stop_process(b)
        text_b = out_b.close()
    finally:
        kill_leftovers(sitl, a, b)
    assert b.returncode == 0, err_b.text()
    assert "vehicle 3: t=" in text_b and "vehicle 4: t=" in text_b and "vehicle 1:" not in text_b, text_b
    # B ignored the other monitor's vehicles on its link (counted), its own were never disturbed
    assert "'other_system'" in text_b and ", 0 inputs dropped" in text_b, text_b
