"""Two fleet monitors share one vehicle network by sysid ranges and one MQTT broker (127.0.0.1): every
vehicle's traffic fans out to both, either from the SITL fleet's two links or through a real MAVProxy
with two outputs (the SITL's one link is MAVProxy's master); monitor A watches 1-2, B watches 3-4.
A is killed (SIGKILL, no goodbye): the broker says A's vehicles are offline (their Wills), B keeps its
own vehicles online and declares their failure on time."""

from __future__ import annotations

import asyncio
import os
import shutil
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


def _mavproxy() -> str | None:
    found = shutil.which("mavproxy.py")
    local = Path(sys.executable).parent / "mavproxy.py"
    return found or (str(local) if local.exists() else None)


def _router(tmp_path: Path, master: int, outs: tuple[int, ...]) -> subprocess.Popen[str]:
    """A real MAVProxy: master link udpin on ``master``, one udpout per monitor."""
    state = tmp_path / "mavproxy"
    state.mkdir()
    mavproxy = _mavproxy()
    assert mavproxy is not None
    return subprocess.Popen(
        [sys.executable, mavproxy, f"--master=udpin:127.0.0.1:{master}",
         *(f"--out=udpout:127.0.0.1:{p}" for p in outs), "--daemon", "--nowait", "--default-modules=link",
         f"--state-basedir={state}", f"--logfile={state / 'mav.tlog'}"],
        cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, text=True)


@pytest.mark.parametrize("fanout", [
    "sitl",
    pytest.param("mavproxy", marks=pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy is not installed")),
])
async def test_two_monitors_split_a_fleet_and_one_dies(tmp_path: Path, broker: MosquittoBroker, fanout: str) -> None:
    scenario = tmp_path / "ahrs.toml"
    scenario.write_text(AHRS_FAULT_SCENARIO)
    port_a, port_b = free_udp_port(), free_udp_port()
    a = _monitor(port_a, "1-2", broker.port)
    b = _monitor(port_b, "3,4", broker.port)
    sitl = router = None
    if fanout == "mavproxy":
        master = free_udp_port()
        router = _router(tmp_path, master, (port_a, port_b))
        sitl_links = ["--out", f"udpout:127.0.0.1:{master}"]
    else:
        sitl_links = ["--out", f"udpout:127.0.0.1:{port_a}", "--out", f"udpout:127.0.0.1:{port_b}"]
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
                [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--vehicles", "4", *sitl_links],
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
        if router is not None:
            stop_process(router, sig=signal.SIGTERM)
    finally:
        kill_leftovers(sitl, a, b, router)
    assert b.returncode == 0, err_b.text()
    assert "vehicle 3: t=" in text_b and "vehicle 4: t=" in text_b and "vehicle 1:" not in text_b, text_b
    # B ignored the other monitor's vehicles on its link (counted), its own were never disturbed
    assert "'other_system'" in text_b and ", 0 inputs dropped" in text_b, text_b
