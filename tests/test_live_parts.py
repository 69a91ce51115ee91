"""The live service's parts on their own: the inbox's drop policy, the wall-clock watchdog, the outputs'
texts, and the service's lifecycle (startup, ready, serve, bounded shutdown, signal handlers restored)."""

from __future__ import annotations

import asyncio
import signal
import time
from collections import Counter
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.config import DEFAULT_MONITOR, load_monitor_config
from fdi_monitor.fdi.decision import Event
from fdi_monitor.live.inbox import Inbox
from fdi_monitor.live.outputs import MonitorOutputs
from fdi_monitor.live.service import MonitorService, ServiceOptions
from fdi_monitor.live.watchdog import SilenceWatchdog
from fdi_monitor.mavlink.sensor_map import parse_sensor_map
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.vehicle import VehicleModel
from tests.conftest import free_udp_port


@pytest.fixture(scope="module")
def config(model: VehicleModel) -> MonitorConfig:
    return load_monitor_config(DEFAULT_MONITOR, n_states=model.n_states)


class _Msg:
    def __init__(self, i: int, ids: tuple[int, int] = (1, 1)) -> None:
        self.i, self._ids = i, ids

    def get_srcSystem(self) -> int:
        return self._ids[0]

    def get_srcComponent(self) -> int:
        return self._ids[1]


def test_inbox_drops_the_oldest_and_counts_it() -> None:
    counters: Counter[str] = Counter()
    inbox = Inbox(3, counters, vehicle=(1, 1))
    for i in range(5):
        inbox.put(_Msg(i, (7, 1)), ("127.0.0.1", 1))
    taken: list[int] = []
    assert inbox.take_all(lambda m, p: taken.append(m.i)) == 3
    assert taken == [2, 3, 4] and counters["queue_dropped"] == 2
    assert inbox.vehicle_heard == 0.0  # only the vehicle's own messages say the link is alive
    inbox.put(_Msg(9), ("127.0.0.1", 1))
    assert inbox.vehicle_heard > 0.0
    inbox.put(object(), ("127.0.0.1", 1))  # no ids at all: still queued, never raises
    assert len(inbox) == 2


def test_watchdog_reports_silence_only_while_the_vehicle_is_silent_too() -> None:
    dog = SilenceWatchdog(lambda sensor: 0.5)
    dog.heard("gyro", 10.0)
    dog.heard("gps", 10.55)
    assert dog.silent(10.6, vehicle_heard=10.45, backlog=0) == []       # gyro silent, but the vehicle talks
    assert dog.silent(11.0, vehicle_heard=10.45, backlog=0) == ["gyro"]  # gyro and the vehicle silent > 0.5 s
    assert dog.silent(11.0, vehicle_heard=10.45, backlog=5) == []       # a busy inbox is not a silent link
    assert dog.silent(11.2, vehicle_heard=10.0, backlog=0) == ["gyro", "gps"]
    dog.forget()
    assert dog.silent(99.0, vehicle_heard=0.0, backlog=0) == []


def test_outputs_texts_severities_and_control_vector() -> None:
    sent: list[tuple[list[Any], bool]] = []
    out = MonitorOutputs(vehicle_sysid=3, vehicle_compid=1, send=lambda msgs, mirror: sent.append((list(msgs), mirror)))
    declared = Event(4.04, "declared", "sensor:ahrs", "no_signal", 0.996)
    cleared = Event(16.5, "cleared", "sensor:ahrs", "no_signal", 0.01)
    assert declared.text == "FDI sensor:ahrs no_signal p=1.00"
    assert cleared.text == "FDI sensor:ahrs no_signal cleared p=0.01"
    out.event(declared, [("sensor:ahrs", "no_signal")])
    out.event(cleared, [])
    (m1,), mirror1 = sent[0]
    (m2,), _ = sent[1]
    assert mirror1 and m1.severity == mavlink2.MAV_SEVERITY_CRITICAL and m2.severity == mavlink2.MAV_SEVERITY_NOTICE
    out.control(1.25, np.array([0.5, -0.5, 1.0]))
    (ctl,), mirror = sent[-1]
    assert not mirror  # control goes to the vehicle only, never to a ground station's mirror
    assert (ctl.time_usec, ctl.group_mlx, ctl.target_system, ctl.target_component) == (1_250_000, 0, 3, 1)
    assert list(ctl.controls) == [0.5, -0.5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]


@pytest.mark.network
async def test_lifecycle_ready_stop_and_bounded_shutdown(model: VehicleModel, config: MonitorConfig) -> None:
    smap = parse_sensor_map(None, source="<defaults>", model=model)
    before = signal.getsignal(signal.SIGTERM)
    service = MonitorService(model, config, smap, ServiceOptions(link=f"udpin:127.0.0.1:{free_udp_port()}",
                                                                 shutdown_timeout_s=1.0))
    task = asyncio.create_task(service.run())
    async with asyncio.timeout(5.0):
        await service.ready.wait()
    assert service.link is not None and not service.link.is_closed
    assert signal.getsignal(signal.SIGTERM) is not before  # the service holds SIGTERM while it runs
    t0 = time.monotonic()
    service.stop()
    async with asyncio.timeout(3.0):
        await task
    assert time.monotonic() - t0 < 1.5
    assert service.link.is_closed
    assert signal.getsignal(signal.SIGTERM) is before
