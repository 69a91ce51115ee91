"""Fuzz benchmark: a million hostile inputs against the fleet monitor, over real UDP on 127.0.0.1.

    .venv/bin/python -m benchmarks.fuzz [--inputs 1000000] [--seed 12] [--out FILE]

One ``FleetService`` watches vehicles 1, 2 and 3 on one socket (in this process, so its pipelines can
be checked afterwards). Vehicle 2 (and no vehicle at all) sends ``--inputs`` hostile datagrams: random
bytes, frames full of NaN, infinities and absurd or backwards times, frames with a broken CRC, actuator
frames with 1e9-rad outputs, frames with unknown message ids. Vehicles 1 and 3 keep sending a good
ATTITUDE stream, one sample after every 20 hostile datagrams. The sender keeps at most a few hundred
datagrams in flight (it waits for the monitor's receive counter), so the figure is the monitor's own
throughput and the kernel's socket buffer drops nothing (checked: datagrams received = sent). The
hostile datagrams are made in chunks between the timed bursts (making them is not the monitor's time).

Measured, and checked (the run fails with exit 1 if a check fails):

* throughput: datagrams per second through the monitor (socket, framing, decoding, per-vehicle
  routing, pipelines), the sender in the same process included; beside it the peer baseline, pymavlink
  merely parsing the same datagrams (``MAVLink.parse_buffer``, no socket) in the same run;
* vehicles 1 and 3: every good sample decoded, no drop, no restart, and exactly the events the good
  stream alone gives a fresh reader and pipeline (vehicle 2 changed nothing of theirs);
* vehicle 2's bad frames counted as its own drops; the link's bad-data and unknown-id counters;
* the service still running at the end, every pipeline's state finite with symmetric positive
  definite covariances.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import socket
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, load_monitor_config, load_vehicle
from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.live.fleet import FleetService
from fdi_monitor.live.service import ServiceOptions
from fdi_monitor.mavlink.sensor_map import parse_sensor_map
from fdi_monitor.mavlink.telemetry import TelemetryReader
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.demo import free_udp_port
from fdi_monitor.runs.trace import PipelineDriver

#: a good sample of vehicles 1 and 3 after every EVERY hostile datagrams
EVERY = 20
#: the most datagrams the sender lets be in flight (sent, not yet read by the monitor)
IN_FLIGHT = 400
#: hostile datagrams made (untimed) before each timed burst
CHUNK = 5000
GOOD = (1, 3)


def bad_datagrams(rng: np.random.Generator, n: int) -> Iterator[bytes]:
    """``n`` hostile datagrams of vehicle 2, five kinds in turn (see the module's docstring)."""
    codec = mavlink2.MAVLink(None, 2, 1)
    for i in range(n):
        kind = i % 5
        if kind == 0:
            yield rng.bytes(int(rng.integers(1, 400)))
        elif kind == 1:
            t = float(rng.choice([np.nan, np.inf, -1.0, 1e12, rng.uniform(0, 1e3)]))
            vals = [float(v) for v in rng.choice([np.nan, 1e30, -1e30, 0.0], 13)]
            us = max(0, min(2**63, int(t * 1e6))) if np.isfinite(t) else 0
            yield bytes(codec.highres_imu_encode(us, *vals, 0xFFFF, 0).pack(codec))
        elif kind == 2:
            frame = bytearray(codec.attitude_encode(int(rng.integers(0, 2**32)), 0, 0, 0, 0, 0, 0).pack(codec))
            frame[int(rng.integers(10, len(frame)))] ^= 0xFF  # bad CRC (or a changed field)
            yield bytes(frame)
        elif kind == 3:
            yield bytes(codec.actuator_output_status_encode(int(rng.integers(0, 2**40)), 0xFF,
                                                            [float(v) for v in rng.normal(0, 1e9, 32)]).pack(codec))
        else:
            frame = bytearray(codec.heartbeat_encode(1, 2, 3, 4, 5).pack(codec))
            frame[7:10] = int(rng.integers(50_000, 2**24)).to_bytes(3, "little")  # unknown message id
            yield bytes(frame)


def good_stream(sysid: int, n: int) -> list[bytes]:
    """A plausible ATTITUDE stream of vehicle ``sysid`` (25 Hz of vehicle time)."""
    codec = mavlink2.MAVLink(None, sysid, 1)
    return [bytes(codec.attitude_encode((1 + k) * 40, 0.01, 0.02, 0.03, 0, 0, 0).pack(codec)) for k in range(n)]


def expected_events(model: VehicleModel, config: MonitorConfig, sysid: int, stream: list[bytes]) -> list[Event]:
    """What the good stream alone gives a fresh reader and pipeline."""
    smap = parse_sensor_map(None, source="<defaults>", model=model)
    reader = TelemetryReader(model, smap, vehicle_sysid=sysid)
    driver = PipelineDriver(FdiPipeline(model, config), record=False)
    decoder = mavlink2.MAVLink(None)
    out: list[Event] = []
    for datagram in stream:
        for msg in decoder.parse_buffer(datagram) or ():
            for item in reader.decode(msg):
                out += driver.feed(item)
    return out


def pymavlink_parse_rate(datagrams: list[bytes]) -> float:
    """Datagrams per second pymavlink's parser takes (one parser, as a receiver has; errors swallowed)."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    t0 = time.perf_counter()
    for d in datagrams:
        with contextlib.suppress(Exception):  # the peer's own failures are what it does with bad input
            parser.parse_buffer(d)
    return len(datagrams) / (time.perf_counter() - t0)


@dataclass
class FuzzResult:
    sent: int
    wall_s: float
    peer_rate: float
    peer_sample: int
    checks: dict[str, bool]
    v2_drops: int
    bad_data: int
    unknown_msgid: int
    decoded_good: dict[int, int]

    @property
    def rate(self) -> float:
        return self.sent / self.wall_s


async def flood(model: VehicleModel, config: MonitorConfig, n_inputs: int, seed: int) -> FuzzResult:
    smap = parse_sensor_map(None, source="<defaults>", model=model)
    port = free_udp_port()
    fleet = FleetService(model, config, smap, ServiceOptions(link=f"udpin:127.0.0.1:{port}", queue_size=100_000),
                         (1, 2, 3))
    task = asyncio.create_task(fleet.run())
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n_good = n_inputs // EVERY
    good = {k: good_stream(k, n_good) for k in GOOD}
    rng = np.random.default_rng(seed)
    sent = 0
    sample: list[bytes] = []  # the first hostile datagrams, for the peer's parse rate

    def received() -> int:
        return int(fleet.links.link_counters().get("rx_datagrams", 0)) if fleet.links is not None else 0

    try:
        async with asyncio.timeout(20.0):
            await fleet.ready.wait()
        hostile = bad_datagrams(rng, n_inputs)
        wall_s = 0.0
        i = 0
        while i < n_inputs:
            chunk = [next(hostile) for _ in range(min(CHUNK, n_inputs - i))]  # made untimed
            if len(sample) < 50_000:
                sample += chunk[: 50_000 - len(sample)]
            t0 = time.perf_counter()
            for datagram in chunk:
                sock.sendto(datagram, ("127.0.0.1", port))
                sent += 1
                if i % EVERY == 0 and i // EVERY < n_good:
                    for k in GOOD:
                        sock.sendto(good[k][i // EVERY], ("127.0.0.1", port))
                        sent += 1
                i += 1
                if i % 50 == 0:
                    while sent - received() > IN_FLIGHT:
                        await asyncio.sleep(0)
            wall_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and (received() < sent or any(len(v.inbox) for v in fleet.vehicles.values())):
            await asyncio.sleep(0.001)
        wall_s += time.perf_counter() - t0
        still_running = not task.done()
    finally:
        sock.close()
        fleet.stop()
        async with asyncio.timeout(10.0):
            await task
    checks: dict[str, bool] = {"service ran to the end": still_running, "every datagram received": received() == sent}
    for k in GOOD:
        v = fleet.vehicles[k]
        checks[f"vehicle {k}: every good sample decoded"] = v.decoder.decoded["ahrs"] == n_good
        checks[f"vehicle {k}: no drop, no restart"] = v.total_drops() == 0 and v.counters["restarts"] == 0
        checks[f"vehicle {k}: nothing counted but other vehicles' traffic ignored"] = all(
            name.startswith("ignored") for name in v.decoder.counters)
        want = [(e.t_s, e.action, e.target, e.mode) for e in expected_events(model, config, k, good[k])]
        checks[f"vehicle {k}: the events of its good stream alone"] = [
            (e.t_s, e.action, e.target, e.mode) for e in v.events] == want
    for k, v in fleet.vehicles.items():
        imm = v.pipeline.imm
        ok = bool(np.all(np.isfinite(imm.x)) and np.all(np.isfinite(imm.P))
                  and np.array_equal(imm.P, np.transpose(imm.P, (0, 2, 1))) and np.all(np.linalg.eigvalsh(imm.P) > 0))
        checks[f"vehicle {k}: state finite, covariances symmetric positive definite"] = ok
    link = fleet.links.link_counters() if fleet.links is not None else {}
    v2 = fleet.vehicles[2]
    checks["vehicle 2's bad frames are its own drops"] = v2.total_drops() > 0
    return FuzzResult(sent, wall_s, pymavlink_parse_rate(sample), len(sample), checks, v2.total_drops(),
                      link.get("bad_data", 0), link.get("unknown_msgid", 0),
                      {k: fleet.vehicles[k].decoder.decoded["ahrs"] for k in GOOD})


def report(r: FuzzResult, n_inputs: int, seed: int) -> str:
    lines = [
        f"`python -m benchmarks.fuzz --inputs {n_inputs} --seed {seed}`", "",
        "| what | datagrams | wall (s) | datagrams / s |", "|---|---:|---:|---:|",
        f"| fleet monitor over UDP (3 vehicles; {n_inputs} hostile + {r.sent - n_inputs} good) "
        f"| {r.sent} | {r.wall_s:.1f} | {r.rate:,.0f} |",
        f"| peer: pymavlink `parse_buffer` alone, the first {r.peer_sample} hostile datagrams "
        f"| | | {r.peer_rate:,.0f} |",
        "",
        f"Link: {r.bad_data} bad-data and {r.unknown_msgid} unknown-id datagrams counted; vehicle 2: {r.v2_drops} "
        f"inputs dropped (its own); good samples decoded: {r.decoded_good}.", "",
        "| check | result |", "|---|---|",
        *(f"| {name} | {'pass' if ok else '**FAIL**'} |" for name, ok in r.checks.items()),
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--inputs", type=int, default=1_000_000, help="hostile datagrams (default 10^6)")
    p.add_argument("--seed", type=int, default=12)
    p.add_argument("--out", type=Path, help="append the markdown tables to this file")
    args = p.parse_args(argv)
    if args.inputs < EVERY:
        p.error(f"--inputs: at least {EVERY}")
    model = load_vehicle(DEFAULT_VEHICLE)
    config = load_monitor_config(DEFAULT_MONITOR, n_states=model.n_states)
    result = asyncio.run(flood(model, config, args.inputs, args.seed))
    text = report(result, args.inputs, args.seed)
    print(text)
    if args.out is not None:
        with args.out.open("a") as f:
            f.write(text + "\n")
    return 0 if all(result.checks.values()) and math.isfinite(result.rate) else 1


if __name__ == "__main__":
    sys.exit(main())
