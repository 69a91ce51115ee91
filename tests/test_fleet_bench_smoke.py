"""A few seconds of ``benchmarks/fleet.py`` with two vehicles, and of ``benchmarks/fuzz.py``: the
measurements work end to end."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from benchmarks.fleet import measure
from benchmarks.fuzz import flood, report
from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, load_monitor_config, load_vehicle

pytestmark = pytest.mark.network


def test_fleet_benchmark_measures_two_vehicles(tmp_path: Path) -> None:
    r = measure(2, 10.0, tmp_path)  # the AHRS fault after the 2 s warm-up; both faults cleared before the end
    # two faults that fail and recover: at least four events per vehicle, each matched to its STATUSTEXT
    assert r["events"] >= 8 and r["unmatched"] == 0, r
    assert 0 < r["latency_p50_ms"] <= r["latency_p99_ms"] < 250, r  # loose: a busy 2-core machine
    assert r["monitor_drops"] == 0 and r["socket_drops"] == 0, r
    assert r["sent"] == r["read"] > 2 * 5 * 200, r  # every mapped message the SITL sent was read
    assert 0 < r["monitor_cores"] < 2 and 0 < r["sitl_cores"] < 2, r


def test_fuzz_benchmark_runs_and_every_check_passes() -> None:
    """``benchmarks/fuzz.py`` on 2,000 hostile datagrams (the benchmark's own run is 10^6)."""
    model = load_vehicle(DEFAULT_VEHICLE)
    config = load_monitor_config(DEFAULT_MONITOR, n_states=model.n_states)
    r = asyncio.run(flood(model, config, 2000, seed=3))
    assert r.sent == 2000 + 2 * 100
    assert r.checks and all(r.checks.values()), r.checks
    assert r.decoded_good == {1: 100, 3: 100}
    assert r.bad_data > 0 and r.unknown_msgid > 0 and r.v2_drops > 0
    assert r.rate > 0 and r.peer_rate > 0
    text = report(r, 2000, 3)
    assert "**FAIL**" not in text and text.count("| pass |") == len(r.checks)
