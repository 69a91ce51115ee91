"""Fuzz and flood against the fleet monitor, in-process on 127.0.0.1: vehicle 2's bad packets (random
bytes, bad CRCs, frames with NaN, absurd and backwards times, unknown ids) and a flood of them never
reach vehicles 1 and 3, whose pipelines keep their samples; the service keeps serving."""

from __future__ import annotations

import asyncio
import socket
import time

import numpy as np

from benchmarks.fuzz import bad_datagrams, expected_events, good_stream
from fdi_monitor.config import DEFAULT_MONITOR, load_monitor_config
from fdi_monitor.live.fleet import FleetService
from fdi_monitor.live.service import ServiceOptions
from fdi_monitor.mavlink.sensor_map import parse_sensor_map
from fdi_monitor.model.vehicle import VehicleModel
from tests.conftest import free_udp_port

N_FUZZ = 20_000
EVERY = 20  # a good sample of vehicles 1 and 3 after every EVERY bad datagrams of vehicle 2


async def test_vehicle_2_garbage_never_reaches_vehicles_1_and_3(model: VehicleModel) -> None:
    config = load_monitor_config(DEFAULT_MONITOR, n_states=model.n_states)
    smap = parse_sensor_map(None, source="<defaults>", model=model)
    port = free_udp_port()
    fleet = FleetService(model, config, smap, ServiceOptions(link=f"udpin:127.0.0.1:{port}", queue_size=100_000),
                         (1, 2, 3))
    task = asyncio.create_task(fleet.run())
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        async with asyncio.timeout(10.0):
            await fleet.ready.wait()
        rng = np.random.default_rng(12)
        good = {k: good_stream(k, N_FUZZ // EVERY) for k in (1, 3)}
        bad = list(bad_datagrams(rng, N_FUZZ))
        t0 = time.monotonic()
        for i, datagram in enumerate(bad):
            sock.sendto(datagram, ("127.0.0.1", port))
            if i % EVERY == 0:
                for k in (1, 3):
                    sock.sendto(good[k][i // EVERY], ("127.0.0.1", port))
                # asyncio reads one datagram per loop iteration: let the service take them (a flood of
                # the service, not of the kernel's socket buffer, which would drop good and bad alike)
                await asyncio.sleep(0.001)
        flood_s = time.monotonic() - t0
        deadline = time.monotonic() + 10.0
        n_good = N_FUZZ // EVERY
        while time.monotonic() < deadline and (any(fleet.vehicles[k].decoder.decoded["ahrs"] < n_good for k in (1, 3))
                                               or any(len(v.inbox) for v in fleet.vehicles.values())):
            await asyncio.sleep(0.05)
        assert not task.done()
    finally:
        sock.close()
        fleet.stop()
        async with asyncio.timeout(5.0):
            await task
    for k in (1, 3):
        v = fleet.vehicles[k]
        assert v.decoder.decoded["ahrs"] == N_FUZZ // EVERY, (k, v.decoder.decoded)  # every good sample, no other
        assert v.total_drops() == 0, (k, v.counters, v.decoder.counters)
        assert all(name.startswith("ignored") for name in v.decoder.counters), v.decoder.counters
        assert v.counters["restarts"] == 0
        # the same events as the good stream alone gives a fresh reader and pipeline (the sensors it
        # never sends go stale by vehicle time): vehicle 2 changed nothing
        expected = expected_events(model, config, k, good[k])
        assert [(e.t_s, e.action, e.target, e.mode) for e in v.events] == [
            (e.t_s, e.action, e.target, e.mode) for e in expected], k
    v2 = fleet.vehicles[2]
    assert v2.total_drops() > 1000, v2.decoder.counters  # vehicle 2's bad frames are its own drops
    link = fleet.links.link_counters() if fleet.links is not None else {}
    assert link.get("bad_data", 0) + link.get("unknown_msgid", 0) > N_FUZZ // 5, link
    assert flood_s < 30.0
