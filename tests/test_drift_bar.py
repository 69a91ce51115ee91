"""``decision.drift_bar_unsettled_s``: a sensor's drift modes are not declared for the first moments after the
actuator bank stops being confidently nominal. At a floating collective's onset in a climb, the thrust step
reaches the accelerometer one sample before the actuator bank's own evidence, and its ``bias:az`` explained it
(2 of 12 Monte-Carlo runs, benchmarks/results/fdi_montecarlo.md)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from fdi_monitor.config import load_monitor_config
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from tests.flights import declarations

#: the Monte-Carlo's floating-coll_R run of seed 34001: its onset, drawn by the campaign
_ONSET_S = 3.9388174533316738


def _declared(model: VehicleModel, bar_s: float) -> list[tuple[str, str]]:
    scenario = Scenario(
        name="coll_R-floating", duration_s=5.0, seed=34001,
        manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=2.5),
        plant=PlantOptions(derivative_scatter=0.05),
        faults=(FaultSpec("actuator:coll_R", "floating", _ONSET_S),),
    )
    config = load_monitor_config(n_states=model.n_states)
    config = replace(config, decision=replace(config.decision, drift_bar_unsettled_s=bar_s))
    ticks = round((_ONSET_S + 0.5) * model.spec.base_rate_hz)
    return [(e.target, e.mode) for e in declarations(model, config, scenario, ticks)]


def test_the_bundled_bar_is_two_tenths_of_a_second(model: VehicleModel) -> None:
    assert load_monitor_config(n_states=model.n_states).decision.drift_bar_unsettled_s == 0.2


@pytest.mark.parametrize("bar_s", [0.0, 0.2, 1000.0])
def test_a_collectives_onset_is_not_blamed_on_the_accelerometer(model: VehicleModel, bar_s: float) -> None:
    declared = _declared(model, bar_s)
    assert ("actuator:coll_R", "loss") in declared or ("actuator:coll_R", "floating") in declared, declared
    blamed = ("sensor:accel", "bias:az") in declared
    assert blamed is (bar_s == 0.0), declared
    assert all(target.startswith("actuator:") for target, _ in declared) is (bar_s > 0.0), declared
