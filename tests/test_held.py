"""``held`` events (``decision.held_events``): a sensor failure that another declared failure keeps from being
declared is reported, once, as what its bank sees; the declarations themselves do not change."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from benchmarks.fdi_montecarlo import failure_cases
from fdi_monitor.config import load_monitor_config, load_scenario
from fdi_monitor.fdi.decision import BankDecision, Event, HeldWatch
from fdi_monitor.fdi.hypotheses import Bank, build_banks
from fdi_monitor.fdi.pipeline import _drifts
from fdi_monitor.live.outputs import MonitorOutputs
from fdi_monitor.model.monitor_config import DecisionConfig, FdiConfig, MonitorConfig
from fdi_monitor.model.scenario import Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.simulate import run_simulation
from tests.flights import events

CONFIG = DecisionConfig(declare_probability=0.9, declare_confirm_s=0.04, clear_probability=0.5, clear_confirm_s=0.5,
                        declare_strong_probability=0.99, declare_weak_confirm_s=0.3)
DT = 0.01


@pytest.fixture(scope="module")
def ahrs(model: VehicleModel) -> Bank:
    return next(b for b in build_banks(model, FdiConfig()) if b.name == "sensor:ahrs")


def _mu(bank: Bank, label: str, p: float) -> NDArray[np.float64]:
    mu = np.zeros(bank.size)
    mu[[h.label for h in bank.hypotheses].index(label)] = p
    mu[0] = 1.0 - p
    return mu


def _watch(bank: Bank) -> HeldWatch:
    return HeldWatch(BankDecision(bank, CONFIG), np.array([_drifts(h.label) for h in bank.hypotheses]))


def _feed(watch: HeldWatch, start_s: float, mus: list[NDArray[np.float64]]) -> list[Event]:
    out: list[Event] = []
    for i, mu in enumerate(mus):
        out.extend(watch.watch(round(start_s + i * DT, 9), mu))
    return out


def test_one_held_event_per_episode_after_the_confirmation(ahrs: Bank) -> None:
    watch = _watch(ahrs)
    strong = _mu(ahrs, "channel:theta", 0.995)
    first = _feed(watch, 1.0, [strong] * 50)
    assert [(e.t_s, e.action, e.target, e.mode) for e in first] == [(1.04, "held", "sensor:ahrs", "channel:theta")]
    assert first[0].probability == pytest.approx(0.995)
    # between the thresholds the episode goes on; below clear_probability for clear_confirm_s it ends
    assert _feed(watch, 1.5, [_mu(ahrs, "channel:theta", 0.6)] * 100) == []
    assert _feed(watch, 2.5, [_mu(ahrs, "channel:theta", 0.1)] * 50) == []
    assert watch.held
    assert _feed(watch, 3.0, [_mu(ahrs, "channel:theta", 0.1)]) == [] and not watch.held
    again = _feed(watch, 4.0, [strong] * 10)
    assert [e.t_s for e in again] == [4.04]


def test_weak_evidence_waits_the_weak_confirmation(ahrs: Bank) -> None:
    out = _feed(_watch(ahrs), 0.0, [_mu(ahrs, "bias:phi", 0.95)] * 40)
    assert [e.t_s for e in out] == [0.3]
    # an excursion shorter than that is not held
    watch = _watch(ahrs)
    assert _feed(watch, 0.0, [_mu(ahrs, "bias:phi", 0.95)] * 20 + [_mu(ahrs, "bias:phi", 0.2)]) == []
    assert not watch.busy


def test_a_frozen_or_silent_sensor_is_not_held(ahrs: Bank) -> None:
    """Those modes are declared whatever explains the drifts: the watch leaves them to the decision."""
    for label in ("no_signal", "stuck"):
        assert _feed(_watch(ahrs), 0.0, [_mu(ahrs, label, 0.999)] * 30) == []


def test_the_text_and_the_severity() -> None:
    e = Event(7.5, "held", "sensor:air_data", "bias:h", 0.973)
    assert e.text == "FDI sensor:air_data bias:h held p=0.97"
    assert e.as_dict()["action"] == "held"
    sent: list[list[object]] = []
    MonitorOutputs(vehicle_sysid=1, vehicle_compid=1, send=lambda msgs, mirror: sent.append(list(msgs))).event(e, [])
    from pymavlink.dialects.v20 import common as mavlink2

    assert sent[0][0].severity == mavlink2.MAV_SEVERITY_WARNING  # type: ignore[attr-defined]


# the second-failure benchmark's first pair: a frozen AHRS, then 3 s later an air-data bias:h
_ONSET_S = 4.0


def _pair(model: VehicleModel, config: MonitorConfig, held: str, first: str = "sensor:ahrs stuck") -> list[Event]:
    cases = {c.name: c for c in failure_cases(model)}
    scenario = Scenario(
        name=f"{first} + air_data bias:h", duration_s=12.0, seed=70_000,
        manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=2.5), plant=PlantOptions(derivative_scatter=0.05),
        faults=(cases[first].fault(_ONSET_S), cases["sensor:air_data bias:h"].fault(_ONSET_S + 3.0)),
    )
    config = replace(config, decision=replace(config.decision, held_events=held))
    return events(model, config, scenario, 1100)


def test_a_second_failure_is_held_and_nothing_else_changes(model: VehicleModel) -> None:
    config = load_monitor_config(n_states=model.n_states)
    assert config.decision.held_events == "sensor"  # the bundled choice
    with_held = _pair(model, config, "sensor")
    without = _pair(model, config, "off")
    declared = [(e.t_s, e.action, e.target, e.mode) for e in with_held if e.action != "held"]
    assert declared == [(e.t_s, e.action, e.target, e.mode) for e in without]
    assert ("sensor:ahrs", "stuck") in [(e.target, e.mode) for e in without if e.action == "declared"]
    assert all(e.target != "sensor:air_data" for e in without)   # the second failure is never declared ...
    held = [e for e in with_held if e.action == "held"]
    assert [e.target for e in held] == ["sensor:air_data"], held   # ... but it is held: as noisy, since the
    assert held[0].mode == "noisy"   # bias hypotheses do not learn while another failure explains the drifts
    assert _ONSET_S + 3.0 <= held[0].t_s <= _ONSET_S + 4.0
    assert all(e.action != "held" for e in without)


@pytest.mark.parametrize("held", ["sensor", "failure"])
def test_after_an_actuator_failure_only_failure_holds(model: VehicleModel, held: str) -> None:
    """A floating collective first: its declaration bars the air data's bias too, but an actuator's failure
    is held against only with "failure" (on a nonlinear plant its model error held the air data in most
    runs: benchmarks/results/jsbsim.md)."""
    out = _pair(model, load_monitor_config(n_states=model.n_states), held, first="actuator:coll_L floating")
    assert ("declared", "actuator:coll_L") in [(e.action, e.target) for e in out]
    assert all(e.target != "sensor:air_data" or e.action == "held" for e in out), out
    assert [e.target for e in out if e.action == "held"] == (["sensor:air_data"] if held == "failure" else [])


def test_the_bundled_second_failure_scenario(model: VehicleModel) -> None:
    """config/scenarios/second-failure.toml, as its header tells it: the frozen AHRS declared, the air data's
    bias held while it is, declared once the AHRS has recovered (and the grace after it)."""
    root = Path(__file__).resolve().parents[1]
    scenario = load_scenario(root / "config" / "scenarios" / "second-failure.toml", model.sensor_channels(),
                             model.actuators.names)
    trace = run_simulation(model, load_monitor_config(n_states=model.n_states), scenario)
    seen = [(e.action, e.target) for e in trace.events]
    assert seen[:3] == [("declared", "sensor:ahrs"), ("held", "sensor:air_data"), ("cleared", "sensor:ahrs")], seen
    ahrs_cleared = trace.events[2].t_s
    assert 4.0 <= trace.events[0].t_s <= 4.2 and 7.0 <= trace.events[1].t_s <= 8.0 and ahrs_cleared >= 14.0
    later = [(e.t_s, e.target, e.mode) for e in trace.events[3:] if e.action == "declared"]
    assert later and all(t > ahrs_cleared and target == "sensor:air_data" for t, target, _ in later), later
    assert later[-1][2] == "bias:h"
