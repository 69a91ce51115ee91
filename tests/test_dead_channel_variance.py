"""``fdi.failed_variance_scale``: a dead channel's noise as a factor on the sensor's own sigma^2, in place of
the filter's R (its model-error allowance included). Absent, the banks are exactly as before."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fdi_monitor.config import load_monitor_config, load_vehicle
from fdi_monitor.errors import ConfigError
from fdi_monitor.fdi.hypotheses import build_banks

ROOT = Path(__file__).resolve().parent.parent
C172X = ROOT / "config" / "vehicles" / "c172x.toml"
C172X_MONITOR = ROOT / "config" / "vehicles" / "c172x-monitor.toml"


def _config(path: Path):  # type: ignore[no-untyped-def]
    model = load_vehicle(C172X)
    return model, load_monitor_config(path, n_states=model.n_states, sensors=model.sensor_channels(),
                                      actuators=model.actuators.names)


def _without_key(tmp_path: Path) -> Path:
    lines = [t for t in C172X_MONITOR.read_text().splitlines() if not t.startswith("failed_variance_scale")]
    out = tmp_path / "without.toml"
    out.write_text("\n".join(lines) + "\n")
    return out


def test_a_dead_channel_takes_the_sensor_noise_where_the_key_names_it(tmp_path: Path) -> None:
    model, config = _config(C172X_MONITOR)
    scale = dict(config.fdi.failed_variance_scale)["accel"]
    assert isinstance(scale, tuple) and len(scale) == 3
    accel = model.sensor("accel")
    bank = build_banks(model, config.fdi)[accel.index]
    labels = [h.label for h in bank.hypotheses]
    assert bank.channel_variance is not None
    r = np.square(accel.sigma) * config.fdi.channel_variance_scale("accel", 3)
    # the kernels scale R: a dead channel's factor on R is failed x sigma^2 x scale / R
    expected = config.fdi.failed_variance_factor * np.square(accel.sigma) * np.array(scale) / r
    np.testing.assert_allclose(bank.channel_variance[labels.index("no_signal")], expected)
    az = accel.channels.index("az")
    dead_az = bank.channel_variance[labels.index("channel:az")]
    assert dead_az[az] == pytest.approx(expected[az]) and dead_az[az] < 0.01   # sigma^2, not sigma^2 x 1000
    assert np.all(np.delete(dead_az, az) == 1.0)                               # the other channels healthy
    # without the key: failed_variance_factor of R, as before (and every other sensor is unchanged anyway)
    _, plain = _config(_without_key(tmp_path))
    before = build_banks(model, plain.fdi)
    after = build_banks(model, config.fdi)
    assert before[accel.index].channel_variance is not None
    np.testing.assert_array_equal(before[accel.index].channel_variance[labels.index("no_signal")],
                                  np.full(3, plain.fdi.failed_variance_factor))
    named = dict(config.fdi.failed_variance_scale)
    for b0, b1 in zip(before, after, strict=True):
        if b0.sensor_index is not None and model.sensors[b0.sensor_index].name not in named:
            np.testing.assert_array_equal(b0.channel_variance, b1.channel_variance)


@pytest.mark.parametrize(("value", "message"), [
    ("{ accel = [1.0, 1.0] }", "fdi.failed_variance_scale.accel: expected a number > 0 or a list of 3 numbers"),
    ("{ accel = -1.0 }", "fdi.failed_variance_scale.accel: expected a number > 0"),
    ("{ lidar = 1.0 }", "fdi.failed_variance_scale"),
])
def test_a_bad_failed_variance_scale_is_named(tmp_path: Path, value: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(_without_key(tmp_path).read_text().replace(
        "[fdi]\n", f"[fdi]\nfailed_variance_scale = {value}\n", 1))
    with pytest.raises(ConfigError) as info:
        _config(path)
    assert message in str(info.value) and str(path) in str(info.value)
