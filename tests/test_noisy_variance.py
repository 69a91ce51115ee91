"""``fdi.noisy_variance_of``: the noisy hypothesis grows the sensor's own noise (``R + (factor - 1) sigma^2``)
or the filter's R (``factor x R``, as before). They differ only where ``measurement_variance_scale`` widens R."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fdi_monitor.config import load_monitor_config
from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.hypotheses import build_banks
from fdi_monitor.model.scenario import FaultSpec
from fdi_monitor.model.vehicle import VehicleModel
from tests.flights import climb_declarations


def test_the_noisy_row_grows_the_sensor_noise_not_the_model_error_allowance(model: VehicleModel) -> None:
    config = load_monitor_config(n_states=model.n_states)
    fdi = config.fdi
    assert fdi.noisy_variance_of == "sensor" and dict(fdi.measurement_variance_scale)["accel"] == 16.0
    banks = build_banks(model, fdi)
    old = build_banks(model, replace(fdi, noisy_variance_of="filter"))
    for sensor in model.sensors:
        bank, before = banks[sensor.index], old[sensor.index]
        assert bank.channel_variance is not None and before.channel_variance is not None
        labels = [h.label for h in bank.hypotheses]
        noisy = labels.index("noisy")
        scale = fdi.channel_variance_scale(sensor.name, sensor.size)
        # the kernels scale R = sigma^2 x scale: (R + 99 sigma^2) / R = 1 + 99 / scale
        np.testing.assert_allclose(bank.channel_variance[noisy], 1.0 + (fdi.noisy_variance_factor - 1.0) / scale,
                                   rtol=1e-15)
        np.testing.assert_array_equal(before.channel_variance[noisy], np.full(sensor.size, fdi.noisy_variance_factor))
        # every other row, and every row of an unscaled sensor, is exactly as before
        others = [i for i in range(bank.size) if i != noisy or np.all(scale == 1.0)]
        np.testing.assert_array_equal(bank.channel_variance[others], before.channel_variance[others])
    accel = model.sensor("accel")
    assert banks[accel.index].channel_variance is not None
    np.testing.assert_allclose(banks[accel.index].channel_variance[[h.label for h in banks[accel.index].hypotheses]
                                                                   .index("noisy")], 1.0 + 99.0 / 16.0)


def _first_accel_event(model: VehicleModel, seed: int, noisy_variance_of: str = "sensor") -> Event:
    """A 10-sigma accelerometer noise from 4 s in a slow climb with the bundled FCS and 5 % derivative scatter."""
    config = load_monitor_config(n_states=model.n_states)
    config = replace(config, fdi=replace(config.fdi, noisy_variance_of=noisy_variance_of))
    declared = climb_declarations(model, config, FaultSpec("sensor:accel", "noisy", 4.0, scale=10.0), seed)
    assert declared, "nothing declared"
    return declared[0]


def test_a_ten_sigma_accelerometer_noise_is_named_noisy(model: VehicleModel) -> None:
    seeds = (3, 8, 11)  # of seeds 1-12, those that "filter" names channel:ay (dead ay: 0 +- 0.28 m/s^2 against a
    #                     noisy model 2 m/s^2 wide, when the reading's noise is 0.5 m/s^2)
    assert [_first_accel_event(model, s, "filter").mode for s in seeds] == ["channel:ay"] * 3
    for seed in seeds:
        event = _first_accel_event(model, seed)
        assert (event.target, event.mode) == ("sensor:accel", "noisy"), (seed, event)
        assert event.t_s < 4.5, (seed, event)
