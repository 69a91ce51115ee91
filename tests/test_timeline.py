"""Vehicle reboots and long link gaps: the timeline guard, the pipeline's restart, and replay of logs
holding a reboot or a gap (the live variants are in test_link_loss.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.config import load_monitor_config
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.fdi.samples import ActuatorCommand, Sample, TimelineRestart
from fdi_monitor.fdi.timeline import Timeline, TimelinePolicy
from fdi_monitor.mavlink.sensor_map import parse_sensor_map
from fdi_monitor.mavlink.telemetry import TelemetryReader
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.scenario import Scenario, parse_scenario
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.replay import replay
from sim_bridge.sim import Simulation
from tests.test_replay import write_sitl_log


@pytest.fixture(scope="module")
def config() -> MonitorConfig:
    return load_monitor_config()


def _scenario(model: VehicleModel, text: dict[str, object]) -> Scenario:
    hover = {"manoeuvre": {"climb_start_s": 0.0, "climb_rate_mps": 0.0}}
    return parse_scenario(hover | text, source="<test>", sensors=model.sensor_channels(),
                          actuators=model.actuators.names)


# ====================================================================================== Timeline


def test_on_timeline_times_pass_and_small_disorder_is_tolerated() -> None:
    tl = Timeline(TimelinePolicy(gap_s=1.0, back_s=0.5, confirm=3))
    assert [tl.check(t) for t in (0.0, 0.01, 0.005, 0.9, 1.8, 1.4)] == ["ok"] * 6
    assert tl.latest == 1.8


def test_a_stray_stamp_is_held_and_does_not_move_the_timeline() -> None:
    tl = Timeline(TimelinePolicy(gap_s=1.0, back_s=0.5, confirm=3))
    for t in (10.0, 10.01):
        assert tl.check(t) == "ok"
    assert tl.check(10.02 + 3600.0) == "held"   # an hour ahead
    assert tl.check(0.0) == "held"              # back to zero
    assert tl.check(10.03) == "ok"
    assert tl.latest == 10.03


def test_a_confirmed_restart_switches_once() -> None:
    tl = Timeline(TimelinePolicy(gap_s=1.0, back_s=0.5, confirm=3, min_span_s=0.02))
    tl.check(42.0)
    assert [tl.check(t) for t in (0.00, 0.01, 0.02, 0.03)] == ["held", "held", "switched", "ok"]
    assert tl.switched_from == 42.0 and tl.latest == 0.03


def test_a_burst_of_one_frozen_stamp_never_switches() -> None:
    tl = Timeline(TimelinePolicy(confirm=3))
    tl.check(42.0)
    assert {tl.check(0.0) for _ in range(50)} == {"held"}
    assert tl.latest == 42.0


def test_random_earlier_stamps_never_switch() -> None:
    """Stamps scattered over an earlier half second (reordered or garbage packets) do not run like a
    clock, so they never confirm a restart however many arrive in a row."""
    rng = np.random.default_rng(7)
    tl = Timeline()
    tl.check(3.0)
    assert {tl.check(float(t)) for t in rng.uniform(0.0, 0.5, 5000)} == {"held"}


def test_interleaving_a_stranger_never_switches() -> None:
    tl = Timeline(TimelinePolicy(gap_s=1.0, back_s=0.5, confirm=2))
    verdicts = []
    for k in range(200):
        verdicts.append(tl.check(5.0 + 0.01 * k))
        verdicts.append(tl.check(900.0 + 0.01 * k))
    assert "switched" not in verdicts
    assert verdicts.count("held") == 200


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(min_value=-1e7, max_value=1e7), max_size=60), st.integers(1, 6))
def test_any_sequence_gets_a_verdict_and_switches_need_confirmation(times: list[float], confirm: int) -> None:
    tl = Timeline(TimelinePolicy(confirm=confirm))
    held_run = 0
    for t in times:
        v = tl.check(t)
        assert v in ("ok", "held", "switched")
        if v == "switched":
            assert held_run >= confirm - 1
        held_run = held_run + 1 if v == "held" else 0
        assert tl.latest is not None and np.isfinite(tl.latest)


def test_policy_rejects_nonsense() -> None:
    with pytest.raises(ValueError, match="gap_s"):
        TimelinePolicy(gap_s=0.0)
    with pytest.raises(ValueError, match="confirm"):
        TimelinePolicy(confirm=0)


# ====================================================================================== decoder


def test_decoder_reports_a_reboot_once_and_counts_what_it_held(model: VehicleModel) -> None:
    decoder = TelemetryReader(model, parse_sensor_map(None, source="<defaults>", model=model),
                             timeline=TimelinePolicy(confirm=3, min_span_s=0.05))
    codec = mavlink2.MAVLink(None, 1, 1)

    def attitude(t_s: float) -> list[object]:
        m = codec.attitude_encode(round(t_s * 1e3), 0.0, 0.0, 0.7, 0.0, 0.0, 0.0)
        m.pack(codec)
        return list(decoder.decode(m))

    for k in range(5):
        assert len(attitude(30.0 + 0.04 * k)) == 1
    assert attitude(0.0) == [] and attitude(0.04) == []
    items = attitude(0.08)
    assert isinstance(items[0], TimelineRestart) and items[0].t_s == pytest.approx(0.08)
    assert items[0].previous_s == pytest.approx(30.16) and "restarted" in items[0].reason
    assert isinstance(items[1], Sample) and items[1].t_s == pytest.approx(0.08)
    assert isinstance(attitude(0.12)[0], Sample)
    assert decoder.counters["time_jump:ATTITUDE"] == 2 and decoder.counters["timeline_restart"] == 1


# ====================================================================================== pipeline


def test_restart_clears_what_was_declared_and_starts_a_fresh_filter(model: VehicleModel,
                                                                     config: MonitorConfig) -> None:
    scenario = _scenario(model, {"name": "dead-ahrs", "duration_s": 4.0, "seed": 5, "faults": [
        {"target": "sensor:ahrs", "mode": "no_signal", "start_s": 2.5}]})
    sim = Simulation(model, scenario)
    pipe = FdiPipeline(model, config)
    ahrs = model.sensor("ahrs")
    for _ in range(400):
        out = sim.tick()
        pipe.on_samples(out.samples)
        pipe.on_command(ActuatorCommand(out.t_s, out.command_rad))
    assert ("sensor:ahrs", "no_signal") in pipe.active_failures()
    n_before = len(pipe.events)
    cleared = pipe.restart()
    assert [(e.action, e.target, e.mode) for e in cleared] == [("cleared", "sensor:ahrs", "no_signal")]
    assert pipe.active_failures() == [] and pipe.restarts == 1 and not pipe.imm.learning
    assert pipe.events[n_before:] == cleared
    # the fresh pipeline takes the vehicle's new clock from zero, with its warm-up
    pipe.on_command(ActuatorCommand(0.0, np.zeros(model.n_actuators)))
    assert pipe.on_sample(Sample(0.0, "ahrs", ahrs.c0.copy())) == []
    assert pipe.t_s == 0.0


# ====================================================================================== replay


def test_replay_of_a_log_with_a_reboot_restarts_and_detects_after_it(
    tmp_path: Path, model: VehicleModel, config: MonitorConfig
) -> None:
    before = _scenario(model, {"name": "before", "duration_s": 6.0, "seed": 2})
    after = _scenario(model, {"name": "after", "duration_s": 6.0, "seed": 3, "faults": [
        {"target": "sensor:ahrs", "mode": "no_signal", "start_s": 3.0}]})
    a, b = tmp_path / "a.tlog", tmp_path / "b.tlog"
    write_sitl_log(a, model, None, before)
    write_sitl_log(b, model, None, after)
    both = tmp_path / "reboot.tlog"
    both.write_bytes(a.read_bytes() + b.read_bytes())
    result = replay(both, model, config, progress=False)
    assert len(result.restarts) == 1 and "restarted (6.00 s -> " in result.restarts[0]
    declared = [(e.target, e.mode, e.t_s) for e in result.trace.events if e.action == "declared"]
    assert [(t, m) for t, m, _ in declared] == [("sensor:ahrs", "no_signal")]
    assert 3.0 <= declared[0][2] <= 3.3
    assert result.decoder_counters["timeline_restart"] == 1


def test_replay_of_a_log_with_a_five_second_gap_declares_nothing_across_it_and_detects_after(
    tmp_path: Path, model: VehicleModel, config: MonitorConfig
) -> None:
    scenario = _scenario(model, {"name": "gap", "duration_s": 14.0, "seed": 4, "faults": [
        {"target": "sensor:ahrs", "mode": "no_signal", "start_s": 11.0}]})
    latest = [0.0]

    def keep(m: mavlink2.MAVLink_message) -> bool:
        if hasattr(m, "time_boot_ms"):
            latest[0] = m.time_boot_ms / 1e3
        elif hasattr(m, "time_usec"):
            latest[0] = m.time_usec / 1e6
        return not 4.0 <= latest[0] < 9.0

    log = write_sitl_log(tmp_path / "gap.tlog", model, None, scenario, keep=keep)
    result = replay(log.path, model, config, progress=False)
    assert len(result.restarts) == 1 and "ahead (link gap)" in result.restarts[0]
    declared = [(e.target, e.mode, e.t_s) for e in result.trace.events if e.action == "declared"]
    assert [(t, m) for t, m, _ in declared] == [("sensor:ahrs", "no_signal")]
    assert 11.0 <= declared[0][2] <= 11.3


def test_a_filter_started_far_from_trim_converges_in_its_warm_up(model: VehicleModel, config: MonitorConfig) -> None:
    """A monitor attached (or restarted) 120 s into a 2.5 m/s climb sees the vehicle 295 m above the trim
    altitude its filter starts from; without a validation gate in the warm-up the states converge, and
    nothing is declared afterwards."""
    scenario = parse_scenario({"name": "climb", "duration_s": 130.0, "seed": 6,
                               "manoeuvre": {"climb_start_s": 2.0, "climb_rate_mps": 2.5}},
                              source="<test>", sensors=model.sensor_channels(), actuators=model.actuators.names)
    sim = Simulation(model, scenario)
    pipe = FdiPipeline(model, config)
    air = model.sensor("air_data")
    h_true = h_est = 0.0
    for _ in range(round(130.0 * model.spec.base_rate_hz)):
        out = sim.tick()
        if out.t_s < 120.0:
            continue
        pipe.on_samples(out.samples)
        pipe.on_command(ActuatorCommand(out.t_s, out.command_rad))
        h_true = float(air.C[0] @ out.x_true)
        h_est = float(air.C[0] @ pipe.estimate())
    assert h_true > 280.0
    assert abs(h_est - h_true) < 2.0
    assert [e for e in pipe.events if e.action == "declared"] == []
