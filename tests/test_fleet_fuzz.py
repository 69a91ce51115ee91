"""Fuzz and flood against the fleet monitor, in-process on 127.0.0.1 (``benchmarks/fuzz.py``, 20,000
inputs; the benchmark's own run is 10^6): vehicle 2's bad packets (random bytes, bad CRCs, frames with
NaN, absurd and backwards times, unknown ids) and a flood of them never reach vehicles 1 and 3, whose
pipelines keep their samples and give exactly the events of their good streams alone; the service
keeps serving."""

from __future__ import annotations

import asyncio

from benchmarks.fuzz import EVERY, flood, report
from fdi_monitor.config import DEFAULT_MONITOR, load_monitor_config
from fdi_monitor.model.vehicle import VehicleModel

N_FUZZ = 20_000


def test_vehicle_2_garbage_never_reaches_vehicles_1_and_3(model: VehicleModel) -> None:
    config = load_monitor_config(DEFAULT_MONITOR, n_states=model.n_states)
    r = asyncio.run(flood(model, config, N_FUZZ, seed=12))
    assert r.sent == N_FUZZ + 2 * (N_FUZZ // EVERY)
    # every check of the benchmark: the service ran to the end, every datagram was received, vehicles 1
    # and 3 decoded every good sample, dropped and restarted nothing, counted only other vehicles'
    # traffic and gave the events of their good streams alone; every state finite, every P SPD
    assert len(r.checks) == 14 and all(r.checks.values()), r.checks
    assert r.decoded_good == {1: N_FUZZ // EVERY, 3: N_FUZZ // EVERY}
    assert r.v2_drops > 1000  # vehicle 2's bad frames are its own drops
    assert r.bad_data + r.unknown_msgid > N_FUZZ // 5
    assert r.wall_s < 60.0 and r.rate > 0 and r.peer_rate > 0
    text = report(r, N_FUZZ, 12)
    assert "**FAIL**" not in text and text.count("| pass |") == len(r.checks)
