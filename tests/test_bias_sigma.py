"""``fdi.bias_sigma_of``: a bias hypothesis's prior width (``bias_prior_sigma_factor``) and the size below which
its bias is model error (``decision.bias_min_sigma``) count in the sensor's own noise sigma, or in the filter's
(as before). They differ only where ``measurement_variance_scale`` widens R: the Eagle-Eye's accelerometer, whose
filter sigma is 4x its noise, so that a 10-sigma bias was 2.5 of the filter's sigmas (below the minimum of 5)
and a fresh bias's prior 120 of its noise sigmas wide."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fdi_monitor.config import load_monitor_config
from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.imm import CoupledImm
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.scenario import FaultSpec
from fdi_monitor.model.vehicle import VehicleModel
from tests.flights import climb_declarations


def _config(model: VehicleModel, bias_sigma_of: str) -> MonitorConfig:
    config = load_monitor_config(n_states=model.n_states)
    return replace(config, fdi=replace(config.fdi, bias_sigma_of=bias_sigma_of))


@pytest.mark.parametrize("bias_sigma_of", ["sensor", "filter"])
def test_the_bias_prior_is_counted_in_the_chosen_sigma(model: VehicleModel, bias_sigma_of: str) -> None:
    config = _config(model, bias_sigma_of)
    imm = CoupledImm(model, config.fdi)
    factor = config.fdi.bias_prior_sigma_factor
    for sensor in model.sensors:
        scale = config.fdi.channel_variance_scale(sensor.name, sensor.size) if bias_sigma_of == "filter" else 1.0
        np.testing.assert_allclose(imm._update_args[sensor.index].prior_var,
                                   factor**2 * np.square(sensor.sigma) * scale, rtol=1e-15)


def test_a_bias_is_model_error_below_the_minimum_in_the_chosen_sigma(model: VehicleModel) -> None:
    accel = model.sensor("accel")
    bundled = load_monitor_config(n_states=model.n_states)
    assert np.all(bundled.fdi.channel_variance_scale("accel", 2) == 16.0)
    minimum = bundled.decision.bias_min_sigma
    imms = {of: CoupledImm(model, _config(model, of).fdi) for of in ("sensor", "filter")}
    row = [h.label for h in imms["sensor"].sensor_banks[accel.index].hypotheses].index("bias:ay")
    sigma = accel.sigma[0]
    for size_in_sigma, small_by_sensor, small_by_filter in (
        (0.9 * minimum, True, True),          # below the minimum in either count
        (2.0 * minimum, False, True),         # 10 of the noise's sigma: 2.5 of the filter's (4x wider)
        (4.1 * minimum, False, False),        # beyond it in either
    ):
        for of, imm in imms.items():
            imm.bias[accel.index][row, 0] = size_in_sigma * sigma
            small = imm.small_biases(accel.index, minimum)
            assert bool(small[row]) is (small_by_sensor if of == "sensor" else small_by_filter), (of, size_in_sigma)


def _accel_events(model: VehicleModel, seed: int, bias_sigma_of: str, channel: str | None) -> list[Event]:
    """A 10-sigma accelerometer bias (0.5 m/s^2) from 4 s in a slow climb, the bundled FCS, 5 % derivative
    scatter: the declarations."""
    fault = FaultSpec("sensor:accel", "bias", 4.0, channel=channel, value=0.5)
    return climb_declarations(model, _config(model, bias_sigma_of), fault, seed)


@pytest.mark.parametrize(("channel", "mode"), [("ay", "bias:ay"), (None, "bias")])
def test_a_ten_sigma_accelerometer_bias_is_named_bias(model: VehicleModel, channel: str | None, mode: str) -> None:
    for seed in (1, 2, 3):
        named = [(e.target, e.mode) for e in _accel_events(model, seed, "filter", channel)]
        assert ("sensor:accel", mode) not in named, (seed, named)  # 2.5 filter sigma: model error, as before
        declared = _accel_events(model, seed, "sensor", channel)
        assert declared, (seed, "nothing declared")
        first = declared[0]
        assert (first.target, first.mode) == ("sensor:accel", mode), (seed, declared)
        assert first.t_s < 4.5, (seed, first)
