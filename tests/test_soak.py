"""The two-minute soak: SITL (separate process) and monitor (in-process) on loopback, three faults
injected and recovered; every one declared on the right target, nothing else declared, every model
covariance symmetric positive definite, resident memory flat after warm-up.

The full hour is ``python -m benchmarks.soak`` (not in CI; figures in ``benchmarks/results/soak.md``).
Timing is generous (3x speed-up, so the monitor has headroom on a loaded 2-core machine; vehicle time,
not wall time, drives the filter), correctness strict: the filter's output is deterministic under the
seed as long as no input is lost, which is asserted too.
"""

from __future__ import annotations

import itertools
import tomllib

import pytest

from benchmarks.soak import (
    RSS_GROWTH_TARGET_MB,
    Ev,
    SoakOptions,
    fault_kinds,
    plan_faults,
    report,
    run_soak,
    scenario_toml,
    score,
)
from fdi_monitor.model.scenario import parse_scenario
from fdi_monitor.model.vehicle import VehicleModel

pytestmark = [pytest.mark.network, pytest.mark.slow]

#: 150 s of vehicle time at 3x (about 50 s of wall time), a fault every 45 s lasting 10-12 s. Seed 8
#: draws a floating lon_R, a dead gyro and a dead gps vn channel.
OPTIONS = SoakOptions(
    vehicle_s=150.0, speedup=3.0, seed=8, fault_every_s=45.0, first_fault_s=15.0, onset_jitter_s=3.0,
    fault_min_s=10.0, fault_max_s=12.0, warmup_s=30.0,
)


def test_plan_is_seeded_spaced_and_drawn_from_the_detectable_faults() -> None:
    faults = plan_faults(OPTIONS)
    assert [f.kind.name for f in faults] == [f.kind.name for f in plan_faults(OPTIONS)]
    assert len(faults) == 3
    for a, b in itertools.pairwise(faults):
        assert b.start_s - a.end_s >= OPTIONS.min_gap_s
    assert faults[-1].end_s <= OPTIONS.vehicle_s - OPTIONS.tail_s
    for f in faults:
        assert OPTIONS.fault_min_s <= f.end_s - f.start_s <= OPTIONS.fault_max_s + 0.01
        assert f.kind.label not in ("channel:ay", "channel:tas")
        assert f.kind.target not in ("actuator:flap_L", "actuator:flap_R", "actuator:elev")


def test_partial_kinds_are_valid_scenario_faults_with_the_event_modes_they_should_give(model: VehicleModel) -> None:
    """``--kinds partial``: every frozen sensor and channel, biases of 10 sigma, stuck and 0.5-effective
    collectives; the generated scenario parses against the vehicle, each fault with its value or scale."""
    kinds = fault_kinds("partial", model)
    labels = {(k.target, k.label) for k in kinds}
    assert ("sensor:gyro", "stuck:q") in labels and ("sensor:ahrs", "bias:theta") in labels
    assert ("sensor:gps", "bias") in labels and ("actuator:coll_R", "loss") in labels
    assert ("sensor:accel", "bias") not in labels  # not identified in the Monte-Carlo
    ahrs_theta = next(k for k in kinds if k.label == "bias:theta")
    assert ahrs_theta.value == pytest.approx(10.0 * model.sensor("ahrs").sigma[1])
    assert len(fault_kinds("all", model)) == len(fault_kinds("total", model)) + len(kinds)
    opts = SoakOptions(vehicle_s=len(kinds) * 60.0 + 40.0, kinds="partial")
    faults = plan_faults(opts, kinds)
    assert {f.kind for f in faults} == set(kinds)  # one round draws every kind once
    scenario = parse_scenario(tomllib.loads(scenario_toml(opts, faults)), source="<soak>",
                              sensors=model.sensor_channels(), actuators=model.actuators.names)
    by_start = {round(f.start_s, 6): f.kind for f in faults}
    for spec in scenario.faults:
        kind = by_start[round(spec.start_s, 6)]
        assert (spec.target, spec.mode, spec.channel) == (kind.target, kind.mode, kind.channel)
        assert spec.value == kind.value and (kind.scale is None or spec.scale == kind.scale)


def test_scoring_counts_declarations_off_their_fault_as_false() -> None:
    faults = plan_faults(OPTIONS)
    f = faults[0]
    events = [
        Ev(f.start_s + 0.5, "declared", f.kind.target, f.kind.label, 0.99),
        Ev(f.end_s + 0.6, "cleared", f.kind.target, f.kind.label, 0.1),
        Ev(f.start_s + 1.0, "declared", "sensor:air_data", "noisy", 0.95),      # another target, during
        Ev(f.end_s + 20.0, "declared", f.kind.target, f.kind.label, 0.95),      # between faults
    ]
    s = score(faults, events, OPTIONS)
    assert s.outcomes[0].declared and s.outcomes[0].delay_s == pytest.approx(0.5)
    assert s.outcomes[0].clear_s == pytest.approx(0.6)
    assert not s.outcomes[1].declared
    assert [e.target for e in s.false_other_target] == ["sensor:air_data"]
    assert len(s.false_between) == 1


@pytest.mark.timeout(110)
def test_two_minute_soak() -> None:
    res = run_soak(OPTIONS)
    text = report(res, "tests/test_soak.py")
    raw, sc = res.raw, res.score
    assert raw.sitl_rc == 0, raw.sitl_out
    assert res.samples_lost == 0 and raw.probe.kernel_drops == 0 and raw.drops == 0, text
    assert raw.restarts == 0, text
    assert len(sc.outcomes) == 3
    assert res.all_declared, text
    assert all(o.mode_as_documented for o in sc.outcomes), text
    assert all(o.cleared_t_s is not None for o in sc.outcomes), text
    assert sc.false_declarations == [], text
    assert raw.active_at_end == [], text
    assert res.covariances_spd, text
    assert raw.probe.worst_asym <= 1e-12, text
    assert raw.probe.checks >= 50, text
    assert res.rss_growth_mb < RSS_GROWTH_TARGET_MB, text
