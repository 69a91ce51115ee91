"""A few seconds of ``benchmarks/fleet.py`` with two vehicles: the measurement works end to end."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.fleet import measure

pytestmark = pytest.mark.network


def test_fleet_benchmark_measures_two_vehicles(tmp_path: Path) -> None:
    r = measure(2, 10.0, tmp_path)  # the AHRS fault after the 2 s warm-up; both faults cleared before the end
    # two faults that fail and recover: at least four events per vehicle, each matched to its STATUSTEXT
    assert r["events"] >= 8 and r["unmatched"] == 0, r
    assert 0 < r["latency_p50_ms"] <= r["latency_p99_ms"] < 250, r  # loose: a busy 2-core machine
    assert r["monitor_drops"] == 0 and r["socket_drops"] == 0, r
    assert r["sent"] == r["read"] > 2 * 5 * 200, r  # every mapped message the SITL sent was read
    assert 0 < r["monitor_cores"] < 2 and 0 < r["sitl_cores"] < 2, r


def test_fleet_benchmark_with_recorded_vehicles(tmp_path: Path) -> None:
    """``--source recorded``: the flights flown offline, played at real time by the benchmark itself."""
    r = measure(2, 10.0, tmp_path, source="recorded")
    assert r["events"] >= 8 and r["unmatched"] == 0, r
    assert 0 < r["latency_p50_ms"] <= r["latency_p99_ms"] < 250, r
    assert r["monitor_drops"] == 0 and r["socket_drops"] == 0, r
    assert r["sent"] == r["read"] > 2 * 5 * 200, r
    assert 0 < r["monitor_cores"] < 2 and r["sitl_late_ticks"] < 100, r
