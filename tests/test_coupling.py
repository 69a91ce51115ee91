"""fdi/coupling.py: which sensor's loss widens the filter's predictions of another sensor's readings."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fdi_monitor.config import load_monitor_config, load_vehicle
from fdi_monitor.fdi.coupling import COUPLING_SIGMA_FACTOR, prediction_sigma_ratios, sensor_coupling
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.model.vehicle import VehicleModel
from tests.conftest import ROOT


def _couplings(model: VehicleModel, monitor: str | None = None) -> set[tuple[str, str]]:
    config = (load_monitor_config(n_states=model.n_states) if monitor is None
              else load_monitor_config(monitor, n_states=model.n_states))
    coupled = sensor_coupling(model, config.fdi)
    names = [s.name for s in model.sensors]
    return {(names[a], names[b]) for a, b in zip(*np.nonzero(coupled), strict=True)}


def test_losing_a_sensor_never_narrows_another_sensors_predictions(model: VehicleModel) -> None:
    """Fewer samples, never more certainty: every ratio is at least 1 (to rounding), the own one is 1."""
    ratios = prediction_sigma_ratios(model, load_monitor_config(n_states=model.n_states).fdi)
    for a, row in enumerate(ratios):
        for b, r in enumerate(row):
            assert r.shape == (model.sensors[b].size,)
            assert np.all(np.isfinite(r)) and np.all(r >= 1.0 - 1e-9), (a, b, r)
            if a == b:
                assert np.all(r == 1.0)


def test_the_eagle_eyes_couplings(model: VehicleModel) -> None:
    """The gyro's rates carry the attitude between AHRS samples (the cascades: a frozen or dead gyro made the
    AHRS's dead roll channel a rival); the GPS's velocities the accelerometer's ay and the air data's tas (all
    three see the body velocity u). Nothing else is within the factor."""
    assert _couplings(model) == {("gyro", "ahrs"), ("gps", "accel"), ("gps", "air_data")}


def test_the_c172xs_couplings() -> None:
    c172x = load_vehicle(ROOT / "config/vehicles/c172x.toml")
    monitor = str(ROOT / "config/vehicles/c172x-monitor.toml")
    assert _couplings(c172x, monitor) == {("gyro", "ahrs"), ("accel", "air_data")}


def test_a_fleets_pipelines_share_one_computation(model: VehicleModel) -> None:
    """The same model and configuration give the same (read-only) array; another configuration object its own."""
    config = load_monitor_config(n_states=model.n_states)
    first = sensor_coupling(model, config.fdi)
    assert sensor_coupling(model, config.fdi) is first and not first.flags.writeable
    other = replace(config.fdi, process_noise_scale=config.fdi.process_noise_scale)
    again = sensor_coupling(model, other)
    assert again is not first and np.array_equal(again, first)


def test_the_factor_is_what_decides(model: VehicleModel) -> None:
    config = load_monitor_config(n_states=model.n_states)
    ratios = prediction_sigma_ratios(model, config.fdi)
    coupled = sensor_coupling(model, config.fdi)
    for a in range(len(model.sensors)):
        for b in range(len(model.sensors)):
            assert coupled[a, b] == (a != b and float(ratios[a][b].max()) >= COUPLING_SIGMA_FACTOR)


@pytest.mark.parametrize("rule", ["any-failure", "sensor-drift", "coupled"])
def test_who_explains_whom(model: VehicleModel, rule: str) -> None:
    """With the GPS declared silent: under "coupled" only the accelerometer and the air data (coupled to the
    GPS) have their drifts explained, under "any-failure" every other sensor, under "sensor-drift" none (a
    silent GPS is no drift)."""
    config = load_monitor_config(n_states=model.n_states)
    config = replace(config, decision=replace(config.decision, drift_explained_by=rule))
    pipe = FdiPipeline(model, config)
    gps = model.sensor("gps").index
    decision = pipe.decisions[gps]
    labels = [h.label for h in pipe.imm.sensor_banks[gps].hypotheses]
    decision.declared, decision.mode = labels.index("no_signal"), "no_signal"
    pipe._refresh_explanations()
    explained = {s.name for s in model.sensors if s.index != gps and pipe._explained(s.index, 6.0)}
    expected = {"coupled": {"accel", "air_data"}, "any-failure": {"gyro", "accel", "ahrs", "air_data"},
                "sensor-drift": set()}[rule]
    assert explained == expected
