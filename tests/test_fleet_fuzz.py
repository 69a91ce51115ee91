"""Fuzz and flood against the fleet monitor, in-process on 127.0.0.1: vehicle 2's bad packets (random
bytes, bad CRCs, frames with NaN, absurd and backwards times, unknown ids) and a flood of them never
reach vehicles 1 and 3, whose pipelines keep their samples; the service keeps serving."""

from __future__ import annotations

import asyncio
import socket
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.config import DEFAULT_MONITOR, load_monitor_config
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.live.fleet import FleetService
from fdi_monitor.live.service import ServiceOptions
from fdi_monitor.mavlink.sensor_map import parse_sensor_map
from fdi_monitor.mavlink.telemetry import TelemetryReader
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.trace import PipelineDriver
from tests.conftest import free_udp_port

N_FUZZ = 20_000
EVERY = 20  # a good sample of vehicles 1 and 3 after every EVERY bad datagrams of vehicle 2


def _bad_datagrams(rng: np.random.Generator, n: int) -> list[bytes]:
    codec = mavlink2.MAVLink(None, 2, 1)
    out: list[bytes] = []
    for i in range(n):
        kind = i % 5
        if kind == 0:
            out.append(rng.bytes(int(rng.integers(1, 400))))
        elif kind == 1:
            t = float(rng.choice([np.nan, np.inf, -1.0, 1e12, rng.uniform(0, 1e3)]))
            vals = [float(v) for v in rng.choice([np.nan, 1e30, -1e30, 0.0], 13)]
            us = max(0, min(2**63, int(t * 1e6))) if np.isfinite(t) else 0
            out.append(bytes(codec.highres_imu_encode(us, *vals, 0xFFFF, 0).pack(codec)))
        elif kind == 2:
            frame = bytearray(codec.attitude_encode(int(rng.integers(0, 2**32)), 0, 0, 0, 0, 0, 0).pack(codec))
            frame[int(rng.integers(10, len(frame)))] ^= 0xFF  # bad CRC (or a changed field)
            out.append(bytes(frame))
        elif kind == 3:
            out.append(bytes(codec.actuator_output_status_encode(int(rng.integers(0, 2**40)), 0xFF,
                                                                 [float(v) for v in rng.normal(0, 1e9, 32)])
                             .pack(codec)))
        else:
            frame = bytearray(codec.heartbeat_encode(1, 2, 3, 4, 5).pack(codec))
            frame[7:10] = int(rng.integers(50_000, 2**24)).to_bytes(3, "little")  # unknown message id
            out.append(bytes(frame))
    return out


def _good_stream(sysid: int, k0: int, n: int) -> list[bytes]:
    """A plausible ATTITUDE stream of vehicle ``sysid`` (25 Hz of vehicle time)."""
    codec = mavlink2.MAVLink(None, sysid, 1)
    return [bytes(codec.attitude_encode((k0 + k) * 40, 0.01, 0.02, 0.03, 0, 0, 0).pack(codec)) for k in range(n)]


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
        good = {k: _good_stream(k, 1, N_FUZZ // EVERY) for k in (1, 3)}
        bad = _bad_datagrams(rng, N_FUZZ)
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
        reader = TelemetryReader(model, smap, vehicle_sysid=k)
        driver = PipelineDriver(FdiPipeline(model, config), record=False)
        decoder = mavlink2.MAVLink(None)
        expected = []
        for datagram in good[k]:
            for msg in decoder.parse_buffer(datagram) or ():
                for item in reader.decode(msg):
                    expected += driver.feed(item)
        assert [(e.t_s, e.action, e.target, e.mode) for e in v.events] == [
            (e.t_s, e.action, e.target, e.mode) for e in expected], k
    v2 = fleet.vehicles[2]
    assert v2.total_drops() > 1000, v2.decoder.counters  # vehicle 2's bad frames are its own drops
    link = fleet.links.link_counters() if fleet.links is not None else {}
    assert link.get("bad_data", 0) + link.get("unknown_msgid", 0) > N_FUZZ // 5, link
    assert flood_s < 30.0
