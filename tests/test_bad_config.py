"""Bad configuration (issue 6, item 6): every broken vehicle, monitor or scenario file is a ConfigError
naming the file and the item, and every entry point exits 2 with that message on stderr, no traceback,
and nothing started (no output directory, no tlog, no plot).

Each case is a broken copy of a real bundled file (text replacement, checked to apply), written to
``tmp_path``. Loader-level cases are cheap and many; the subprocess cases (about 2 s each for the
imports) are a handful, one or two per entry point.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from fdi_monitor.cli import build_parser
from fdi_monitor.cli import main as fdi_main
from fdi_monitor.config import load_monitor_config, load_scenario, load_sensor_map, load_vehicle
from fdi_monitor.errors import ConfigError
from fdi_monitor.model.vehicle import VehicleModel
from tests.conftest import ROOT, SCENARIOS, VEHICLE_FILE

MONITOR_FILE = ROOT / "config" / "monitor.toml"
COMBINED = SCENARIOS / "paper-combined.toml"
CLI_TIMEOUT_S = 60.0


def _edit(text: str, old: str, new: str, *, regex: bool = False) -> str:
    """``text`` with ``old`` replaced by ``new``; fails if ``old`` is not in the real file (any more)."""
    if regex:
        edited, count = re.subn(old, new, text, flags=re.MULTILINE)
    else:
        count = text.count(old)
        edited = text.replace(old, new)
    assert count >= 1, f"{old!r} not found: the bundled file changed, update this case"
    return edited


def _broken(tmp_path: Path, original: Path, edits: list[tuple[str, str]], *, regex: bool = False) -> Path:
    text = original.read_text()
    for old, new in edits:
        text = _edit(text, old, new, regex=regex)
    path = tmp_path / f"bad-{original.name}"
    path.write_text(text)
    return path


def _assert_names(exc: ConfigError, path: Path, *items: str) -> None:
    message = str(exc)
    assert str(path) in message, message
    for item in items:
        assert item in message, f"{item!r} not in {message!r}"


# ------------------------------------------------------------------------------------------ vehicle file

# A model without any rolling moment from collective or flaperons: the lateral hover oscillation is
# unstable and nothing reaches it.
NO_ROLL = [(r"^L_(coll|flap)_[LR] = .*$", "")]
# Roll only from the left collective: fine nominally, not with coll_L floating.
ROLL_ONLY_FROM_COLL_L = [(r"^L_(coll_R|flap_L|flap_R) = .*$", "")]

VEHICLE_CASES = [
    pytest.param(
        [("[0.0,  0.0, 1.0,  0.0],   # elev", "[0.0, 1.0],   # elev")],
        ["mixing.matrix[6]", "expected 4 finite numbers", "'elev'"],
        id="mixing-row-too-short",
    ),
    pytest.param(
        [("matrix = [\n  [1.0,  1.0, 0.0,  0.0],   # coll_L\n", "matrix = [\n")],
        ["mixing.matrix", "expected 7 rows (one per actuator)", "got 6 rows"],
        id="mixing-row-missing",
    ),
    pytest.param(
        [("trim_rad = [0.17, 0.17, 0.0, 0.0, 1.05, 1.05, 0.0]", "trim_rad = [0.17, 0.17, 0.0, 0.0, 1.05, 1.05]")],
        ["actuators.trim_rad", "expected a list of 7 numbers (one per actuator), got 6"],
        id="actuator-trim-shape",
    ),
    pytest.param(
        [("sigma = [0.003, 0.003, 0.003]", "sigma = [0.003, 0.003]")],
        ["sensors.gyro.sigma", "expected a list of 3 numbers"],
        id="sensor-sigma-shape",
    ),
    pytest.param(
        [('quantities = ["phi", "theta", "psi"]', 'quantities = ["phi", "theta"]')],
        ["sensors.ahrs.quantities", "expected 3 entries (one per channel), got 2"],
        id="sensor-rows-shape",
    ),
    pytest.param(
        [('channels = ["vn", "ve"]', "channels = []"), ('quantities = ["velocity_north", "velocity_east"]',
                                                        "quantities = []"), ("sigma = [0.05, 0.05]            #",
                                                                             "sigma = []            #")],
        ["sensors.gps.channels", "at least one name"],
        id="sensor-without-channels",
    ),
    pytest.param(
        [("velocity_psd = [0.04, 0.04, 0.04]", "velocity_psd = [0.04, 0.04]")],
        ["process_noise.velocity_psd", "expected a list of 3 numbers"],
        id="noise-vector-shape",
    ),
    pytest.param(
        [("rate_psd = [0.0025, 0.0025, 0.001]", "rate_psd = [0.0025, -0.0025, 0.001]")],
        ["process_noise.rate_psd", "expected every entry >= 0"],
        id="noise-negative",
    ),
    pytest.param(
        [("state_weights = [1.0, 1.0, 11.0, 25.0, 25.0, 25.0, 400.0, 400.0, 100.0]",
          "state_weights = [1.0, 1.0, 11.0, 25.0, 25.0, 25.0, 400.0, 400.0]")],
        ["controller.state_weights", "expected a list of 9 numbers (one per controller state), got 8"],
        id="controller-weights-shape",
    ),
    pytest.param(
        [("actuator_weights = [400.0, 400.0, 100.0, 100.0, 400.0, 400.0, 400.0]",
          "actuator_weights = [400.0, 400.0, 100.0, 100.0, 400.0, 400.0, 0.0]")],
        ["controller.actuator_weights", "expected every entry > 0"],
        id="controller-weight-zero",
    ),
    pytest.param(
        [('states = ["u", "v", "w", "p", "q", "r", "phi", "theta", "psi"]',
          'states = ["u", "v", "p", "q", "r", "phi", "theta", "psi"]'),
         ("state_weights = [1.0, 1.0, 11.0, ", "state_weights = [1.0, 1.0, ")],
        ["controller.states", "expected 'w' among the controller states"],
        id="controller-without-w",
    ),
    pytest.param(
        [('states = ["u", "v", "w", "p", "q", "r", "phi", "theta", "psi"]',
          'states = ["u", "v", "w", "p", "q", "r", "theta", "psi"]'),
         ("400.0, 400.0, 100.0]", "400.0, 100.0]")],
        ["controller.states", "the states left out (phi, h) feed back into the dynamics"],
        id="controller-drops-a-dynamic-state",
    ),
    pytest.param(
        [("M_elev = -1.5", "M_rudder = -1.5")],
        ["control_derivatives.M_rudder", "expected a name <X|Y|Z|L|M|N>_<coll_L|"],
        id="unknown-actuator-derivative",
    ),
    pytest.param(
        [('names = ["coll_L", "coll_R", "lon_L", "lon_R", "flap_L", "flap_R", "elev"]',
          'names = ["coll_L", "coll_R", "lon_L", "lon_R", "flap_L", "flap_R", "rudder"]')],
        ["actuators.names", "expected exactly ['coll_L'"],
        id="unknown-actuator-name",
    ),
    pytest.param(
        [("[sensors.gps]", "[sensors.gnss]")],
        ["sensors.gnss: unknown key", "sensors.gps: expected a table for this sensor, it is missing"],
        id="unknown-sensor-name",
    ),
    pytest.param(
        [('quantities = ["velocity_north", "velocity_east"]', 'quantities = ["velocity_north", "warp"]')],
        ["sensors.gps.quantities", "unknown quantity 'warp'"],
        id="unknown-quantity",
    ),
    pytest.param(
        [("rate_hz = 50.0", "rate_hz = 150.0")],
        ["sensors.accel.rate_hz", "expected a rate <= the base rate 100 Hz", "got 150"],
        id="rate-above-base-rate",
    ),
    pytest.param(
        [("base_rate_hz = 100.0", "base_rate_hz = 0.0")],
        ["timing.base_rate_hz", "expected a number > 0"],
        id="base-rate-zero",
    ),
    pytest.param(
        [("rate_hz = 3.0", "rate_hz = -3.0")],
        ["sensors.air_data.rate_hz", "expected a number > 0"],
        id="rate-negative",
    ),
]


@pytest.mark.parametrize(("edits", "items"), VEHICLE_CASES)
def test_bad_vehicle_file_names_file_and_item(tmp_path: Path, edits: list[tuple[str, str]], items: list[str]) -> None:
    path = _broken(tmp_path, VEHICLE_FILE, edits)
    with pytest.raises(ConfigError) as info:
        load_vehicle(path)
    _assert_names(info.value, path, *items)
    # every line of a multi-problem message names the file
    assert all(line.startswith(f"{path}: ") for line in str(info.value).splitlines())


def test_model_that_is_not_stabilisable(tmp_path: Path) -> None:
    path = _broken(tmp_path, VEHICLE_FILE, NO_ROLL, regex=True)
    with pytest.raises(ConfigError) as info:
        load_vehicle(path)
    _assert_names(info.value, path, "control_derivatives", "(A, B) is not stabilisable", "+0.090 +- 0.535j",
                  "mostly phi, p")
    # reported once for the model, not once more per floating actuator
    assert len(str(info.value).splitlines()) == 1


def test_model_not_stabilisable_with_one_actuator_floating(tmp_path: Path) -> None:
    path = _broken(tmp_path, VEHICLE_FILE, ROLL_ONLY_FROM_COLL_L, regex=True)
    with pytest.raises(ConfigError) as info:
        load_vehicle(path)
    message = str(info.value)
    _assert_names(info.value, path, "control_derivatives", "with actuator 'coll_L' floating", "not stabilisable")
    assert "'coll_R' floating" not in message and len(message.splitlines()) == 1


def test_every_problem_of_a_vehicle_file_at_once(tmp_path: Path) -> None:
    path = _broken(tmp_path, VEHICLE_FILE, [("rate_hz = 50.0", "rate_hz = 150.0"),
                                            ("sigma = [0.003, 0.003, 0.003]", "sigma = [0.003]"),
                                            ("M_elev = -1.5", "M_rudder = -1.5")])
    with pytest.raises(ConfigError) as info:
        load_vehicle(path)
    lines = str(info.value).splitlines()
    assert len(lines) == 3
    assert [any(item in line for line in lines) for item in
            ("sensors.accel.rate_hz", "sensors.gyro.sigma", "control_derivatives.M_rudder")] == [True] * 3


@pytest.mark.parametrize("rate", ["7.0", "100.0", "0.5"])
def test_rates_need_not_divide_the_base_rate(tmp_path: Path, rate: str) -> None:
    """The multirate rule is ``0 < rate <= base rate`` (samples at exact n / rate): 3 Hz on 100 Hz is the
    bundled case, 7 Hz and 0.5 Hz are as legitimate."""
    path = _broken(tmp_path, VEHICLE_FILE, [("rate_hz = 3.0", f"rate_hz = {rate}")])
    assert load_vehicle(path).sensor("air_data").rate_hz == float(rate)


def test_bundled_model_passes_the_checks(model: VehicleModel) -> None:
    assert model.source == str(VEHICLE_FILE)
    assert [s.name for s in model.sensors] == ["gyro", "accel", "ahrs", "gps", "air_data"]


# ------------------------------------------------------------------------------------------ monitor file

MONITOR_CASES = [
    pytest.param([("declare_probability = 0.9 ", "declare_probability = 1.5 ")],
                 ["decision.declare_probability", "expected a probability in [0, 1], got 1.5"],
                 id="declare-probability-above-1"),
    pytest.param([("clear_probability = 0.5 ", "clear_probability = -0.1 ")],
                 ["decision.clear_probability", "expected a probability in [0, 1], got -0.1"],
                 id="clear-probability-negative"),
    pytest.param([("clear_probability = 0.5 ", "clear_probability = 0.95 ")],
                 ["decision.clear_probability", "<= declare_probability (0.9) for hysteresis"],
                 id="clear-above-declare"),
    pytest.param([("declare_strong_probability = 0.99", "declare_strong_probability = 0.8")],
                 ["decision.declare_strong_probability", "expected a value >= declare_probability (0.9), got 0.8"],
                 id="strong-below-declare"),
    pytest.param([("probability_floor = 1e-9", "probability_floor = 0.0")],
                 ["fdi.probability_floor", "expected a probability in (0, 0.01), got 0.0"],
                 id="probability-floor-zero"),
    pytest.param([("probability_floor = 1e-9", "probability_floor = 1.5")],
                 ["fdi.probability_floor", "expected a probability in (0, 0.01), got 1.5"],
                 id="probability-floor-above-1"),
    pytest.param([("sensor_failure_rate_per_h = 3.6", "sensor_failure_rate_per_h = -3.6")],
                 ["fdi.sensor_failure_rate_per_h", "expected a number >= 0, got -3.6"],
                 id="failure-rate-negative"),
    pytest.param([("actuator_recovery_rate_per_h = 1800.0", "actuator_recovery_rate_per_h = -1.0")],
                 ["fdi.actuator_recovery_rate_per_h", "expected a number >= 0"],
                 id="recovery-rate-negative"),
    pytest.param([("noisy_variance_factor = 100.0", "noisy_variance_factor = 0.5")],
                 ["fdi.noisy_variance_factor", "expected a number > 1, got 0.5"],
                 id="noisy-factor-below-1"),
    pytest.param([("failed_variance_factor = 2.0", "failed_variance_factor = 0.0")],
                 ["fdi.failed_variance_factor", "expected a number > 0"],
                 id="failed-factor-zero"),
    pytest.param([("process_noise_scale = 1.0", 'process_noise_scale = "high"')],
                 ["fdi.process_noise_scale", "expected a finite number, got 'high'"],
                 id="process-noise-not-a-number"),
    pytest.param([("measurement_variance_scale = { accel = 16.0 }", "measurement_variance_scale = { accell = 16.0 }")],
                 ["fdi.measurement_variance_scale.accell", "unknown sensor 'accell' (did you mean 'accel'?)"],
                 id="variance-scale-unknown-sensor"),
    pytest.param([("measurement_variance_scale = { accel = 16.0 }", "measurement_variance_scale = { accel = -16.0 }")],
                 ["fdi.measurement_variance_scale.accel", "expected a number > 0"],
                 id="variance-scale-negative"),
    pytest.param([("initial_sigma = [1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 2.0]",
                   "initial_sigma = [1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]")],
                 ["fdi.initial_sigma", "expected a list of 10 positive numbers (one per state)"],
                 id="initial-sigma-shape"),
    pytest.param([("cross_likelihoods = true", 'cross_likelihoods = "yes"')],
                 ["fdi.cross_likelihoods", "expected true or false, got 'yes'"],
                 id="cross-likelihoods-not-a-bool"),
    pytest.param([('noisy_variance_of = "sensor"', 'noisy_variance_of = "R"')],
                 ["fdi.noisy_variance_of", "expected one of 'sensor', 'filter', got 'R'"],
                 id="unknown-noisy-variance-base"),
    pytest.param([('bias_sigma_of = "sensor"', 'bias_sigma_of = 4')],
                 ["fdi.bias_sigma_of", "expected one of 'sensor', 'filter', got 4"],
                 id="bias-sigma-of-not-a-name"),
    pytest.param([('drift_explained_by = "any-failure"', 'drift_explained_by = "all"')],
                 ["decision.drift_explained_by", "expected one of 'any-failure', 'sensor-drift', 'coupled', got 'all'"],
                 id="drift-explained-by-unknown"),
    pytest.param([("drift_bar_unsettled_s = 0.2", "drift_bar_unsettled_s = -0.2")],
                 ["decision.drift_bar_unsettled_s", "expected a number >= 0, got -0.2"],
                 id="drift-bar-negative"),
    pytest.param([('held_events = "sensor"', 'held_events = true')],
                 ["decision.held_events", "expected one of 'sensor', 'failure', 'any', 'off', got True"],
                 id="held-events-not-a-name"),
    pytest.param([("periods = 5 ", "periods = 0.5 ")],
                 ["stale.periods", "expected a number >= 1, got 0.5"],
                 id="stale-periods-below-1"),
    pytest.param([("blend_rate_per_s = 4.0", "blend_rate_per_s = 0.0")],
                 ["ftc.blend_rate_per_s", "expected a number > 0"],
                 id="blend-rate-zero"),
    pytest.param([("[ftc]", "[mqtt]\nhost = \"broker\"\n\n[ftc]")],
                 ["mqtt.host", "unknown key; [mqtt] takes no keys yet"],
                 id="reserved-section-with-keys"),
    pytest.param([("[ftc]", "[ftcc]")],
                 ["ftcc: unknown section"],
                 id="unknown-section"),
]


@pytest.mark.parametrize(("edits", "items"), MONITOR_CASES)
def test_bad_monitor_file_names_file_and_item(tmp_path: Path, edits: list[tuple[str, str]], items: list[str]) -> None:
    path = _broken(tmp_path, MONITOR_FILE, edits)
    with pytest.raises(ConfigError) as info:
        load_monitor_config(path)
    _assert_names(info.value, path, *items)


def test_variance_scale_checks_the_vehicles_sensor_names(tmp_path: Path) -> None:
    path = _broken(tmp_path, MONITOR_FILE, [("{ accel = 16.0 }", "{ accel = 16.0, gps = 2.0 }")])
    assert load_monitor_config(path).fdi.variance_scale("gps") == 2.0
    with pytest.raises(ConfigError) as info:
        load_monitor_config(path, sensors=["gyro", "accel"])
    _assert_names(info.value, path, "fdi.measurement_variance_scale.gps", "unknown sensor 'gps'")


def test_variance_scale_per_channel_lists(tmp_path: Path) -> None:
    """``accel = [..]``: one factor per channel, checked against the vehicle's channels when known, and again
    where the filter is built (a file checked against names only)."""
    import numpy as np


    path = _broken(tmp_path, MONITOR_FILE, [("{ accel = 16.0 }", "{ accel = [25.0, 1000.0, 1000.0], gps = 2.0 }")])
    three = {"gyro": ("p", "q", "r"), "accel": ("ax", "ay", "az"), "ahrs": ("phi", "theta", "psi"),
             "gps": ("vn", "ve"), "air_data": ("h", "hdot", "tas")}
    fdi = load_monitor_config(path, sensors=three).fdi
    assert fdi.variance_scale("accel") == (25.0, 1000.0, 1000.0)
    np.testing.assert_array_equal(fdi.channel_variance_scale("accel", 3), [25.0, 1000.0, 1000.0])
    np.testing.assert_array_equal(fdi.channel_variance_scale("gps", 2), [2.0, 2.0])
    with pytest.raises(ConfigError) as info:
        load_monitor_config(path, sensors={**three, "accel": ("ay", "az")})
    _assert_names(info.value, path, "fdi.measurement_variance_scale.accel",
                  "expected a number > 0 or a list of 2 numbers > 0 (one per channel: ay, az)")
    with pytest.raises(ConfigError, match=r"fdi\.measurement_variance_scale\.accel: expected one number or 2"):
        fdi.channel_variance_scale("accel", 2)
    # the Eagle-Eye (ay, az) with the names-only check: refused where its filter is built
    from fdi_monitor.fdi.pipeline import FdiPipeline
    model: VehicleModel = load_vehicle(VEHICLE_FILE)
    with pytest.raises(ConfigError, match=r"measurement_variance_scale\.accel"):
        FdiPipeline(model, load_monitor_config(path))
    bad = _broken(tmp_path, MONITOR_FILE, [("{ accel = 16.0 }", "{ accel = [25.0, -1.0] }")])
    with pytest.raises(ConfigError) as info:
        load_monitor_config(bad, sensors=three)
    _assert_names(info.value, bad, "fdi.measurement_variance_scale.accel", "a list of 3 numbers > 0")


def test_zero_rates_are_valid(tmp_path: Path) -> None:
    path = _broken(tmp_path, MONITOR_FILE, [("sensor_failure_rate_per_h = 3.6", "sensor_failure_rate_per_h = 0"),
                                            ("sensor_recovery_rate_per_h = 360.0", "sensor_recovery_rate_per_h = 0")])
    config = load_monitor_config(path)
    assert config.fdi.sensor_failure_rate_per_h == 0.0 and config.fdi.sensor_recovery_rate_per_h == 0.0


def test_every_problem_of_a_monitor_file_at_once(tmp_path: Path) -> None:
    path = _broken(tmp_path, MONITOR_FILE, [("declare_probability = 0.9 ", "declare_probability = 1.5 "),
                                            ("{ accel = 16.0 }", "{ accell = 16.0 }"),
                                            ("blend_rate_per_s = 4.0", "blend_rate_per_s = -1.0")])
    with pytest.raises(ConfigError) as info:
        load_monitor_config(path)
    lines = str(info.value).splitlines()
    assert len(lines) == 3 and all(line.startswith(f"{path}: ") for line in lines)


SENSOR_MAP_CASES = [
    pytest.param('[sensor_map.sensors.gnss]\nmessage = "GPS_RAW_INT"\nchannels = { vn = "vel" }\n',
                 ["sensor_map.sensors.gnss", "unknown sensor 'gnss'"], id="unknown-sensor"),
    pytest.param('[sensor_map.sensors.gps]\nmessage = "GLOBAL_POSITION_INT"\nchannels = { vn = "vx", vd = "vz" }\n',
                 ["sensor_map.sensors.gps.channels.vd", "unknown channel of gps"], id="unknown-channel"),
    pytest.param('[sensor_map.sensors.gps]\nmessage = "GLOBAL_POSITION_INTT"\nchannels = { vn = "vx", ve = "vy" }\n',
                 ["sensor_map.sensors.gps.message", "GLOBAL_POSITION_INTT"], id="unknown-message"),
]


@pytest.mark.parametrize(("section", "items"), SENSOR_MAP_CASES)
def test_bad_sensor_map_names_file_and_item(
    tmp_path: Path, model: VehicleModel, section: str, items: list[str]
) -> None:
    path = tmp_path / "monitor.toml"
    path.write_text(MONITOR_FILE.read_text() + "\n" + section)
    load_monitor_config(path)  # the tuning itself is fine
    with pytest.raises(ConfigError) as info:
        load_sensor_map(path, model)
    _assert_names(info.value, path, *items)


# ----------------------------------------------------------------------------------------- scenario file

SCENARIO_CASES = [
    pytest.param([('target = "actuator:lon_L"', 'target = "actuator:lon_X"')],
                 ["faults[0].target", "expected a known actuator", "'actuator:lon_X'"], id="unknown-actuator"),
    pytest.param([('target = "sensor:gps"', 'target = "sensor:gnss"')],
                 ["faults[1].target", "expected a known sensor", "'sensor:gnss'"], id="unknown-sensor"),
    pytest.param([('target = "sensor:gps"\nmode = "no_signal"',
                   'target = "sensor:gps"\nmode = "channel"\nchannel = "vd"')],
                 ["faults[1].channel", "one of 'vn', 've' (channels of 'gps')"], id="unknown-channel"),
    pytest.param([("derivative_scatter = 0.0", "derivative_scatter = 1.5")],
                 ["plant.derivative_scatter", "a number in [0, 0.5]"], id="scatter-out-of-range"),
]


@pytest.mark.parametrize(("edits", "items"), SCENARIO_CASES)
def test_bad_scenario_names_file_and_item(
    tmp_path: Path, model: VehicleModel, edits: list[tuple[str, str]], items: list[str]
) -> None:
    path = _broken(tmp_path, COMBINED, edits)
    with pytest.raises(ConfigError) as info:
        load_scenario(path, model.sensor_channels(), model.actuators.names)
    _assert_names(info.value, path, *items)


# ------------------------------------------------------------------------------------ the entry points


@pytest.fixture
def root() -> Path:
    """The project root: the subprocesses run from there (``-m fdi_monitor.cli`` / ``-m sim_bridge.cli``)."""
    return ROOT


def _cli(root: Path, module: str, *args: str | Path) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run(
            [sys.executable, "-m", module, *map(str, args)],
            cwd=root, capture_output=True, text=True, timeout=CLI_TIMEOUT_S, check=False,
        )
    except subprocess.TimeoutExpired as exc:  # it started running instead of refusing the file
        pytest.fail(f"{module} {args} did not exit within {CLI_TIMEOUT_S} s: {exc}")


def _assert_refused(done: subprocess.CompletedProcess[str], path: Path, *items: str) -> None:
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr, done.stderr
    assert str(path) in done.stderr, done.stderr
    for item in items:
        assert item in done.stderr, done.stderr


def test_simulate_refuses_a_bad_monitor_config(tmp_path: Path, root: Path) -> None:
    bad = _broken(tmp_path, MONITOR_FILE, [("declare_probability = 0.9 ", "declare_probability = 1.5 ")])
    out = tmp_path / "out"
    done = _cli(root, "fdi_monitor.cli", "simulate", "--scenario", COMBINED, "--out", out, "--config", bad,
                "--no-plots")
    _assert_refused(done, bad, "decision.declare_probability", "expected a probability in [0, 1]")
    assert done.stderr.startswith("fdi-monitor: ")
    assert not out.exists()


def test_simulate_refuses_a_model_that_is_not_stabilisable(tmp_path: Path, root: Path) -> None:
    bad = _broken(tmp_path, VEHICLE_FILE, NO_ROLL, regex=True)
    out = tmp_path / "out"
    done = _cli(root, "fdi_monitor.cli", "simulate", "--scenario", COMBINED, "--out", out, "--vehicle", bad)
    _assert_refused(done, bad, "control_derivatives", "not stabilisable")
    assert not out.exists()


def test_run_refuses_a_bad_sensor_name_before_opening_anything(tmp_path: Path, root: Path) -> None:
    bad = _broken(tmp_path, MONITOR_FILE, [("{ accel = 16.0 }", "{ accell = 16.0 }")])
    tlog = tmp_path / "monitor.tlog"
    # udpin on port 0 would just listen forever: only the refusal makes this return
    done = _cli(root, "fdi_monitor.cli", "run", "--link", "udpin:127.0.0.1:0", "--config", bad, "--tlog", tlog,
                "--ftc")
    _assert_refused(done, bad, "fdi.measurement_variance_scale.accell", "unknown sensor")
    assert not tlog.exists()
    assert "watching" not in done.stdout


def test_replay_refuses_a_rate_above_the_base_rate(tmp_path: Path, root: Path) -> None:
    bad = _broken(tmp_path, VEHICLE_FILE, [("rate_hz = 50.0", "rate_hz = 150.0")])
    log = tmp_path / "empty.tlog"
    log.write_bytes(b"")
    out = tmp_path / "out"
    done = _cli(root, "fdi_monitor.cli", "replay", log, "--out", out, "--vehicle", bad)
    _assert_refused(done, bad, "sensors.accel.rate_hz", "base rate")
    assert not out.exists()


def test_demo_refuses_a_bad_scenario_before_starting_the_sitl(tmp_path: Path, root: Path) -> None:
    bad = _broken(tmp_path, COMBINED, [('target = "actuator:lon_L"', 'target = "actuator:lon_X"')])
    out = tmp_path / "demo-report"
    done = _cli(root, "fdi_monitor.cli", "demo", "--scenario", bad, "--out", out, "--speedup", "10")
    _assert_refused(done, bad, "faults[0].target", "'actuator:lon_X'")
    assert not out.exists()  # run_demo (which creates it and then starts the SITL) was never reached
    assert "SITL flying" not in done.stdout


def test_sitl_refuses_a_bad_vehicle_and_a_bad_scenario(tmp_path: Path, root: Path) -> None:
    vehicle = _broken(tmp_path, VEHICLE_FILE, ROLL_ONLY_FROM_COLL_L, regex=True)
    tlog = tmp_path / "sitl.tlog"
    done = _cli(root, "sim_bridge.cli", "--vehicle", vehicle, "--tlog", tlog, "--out", "udpout:127.0.0.1:9")
    _assert_refused(done, vehicle, "with actuator 'coll_L' floating", "not stabilisable")
    assert done.stderr.startswith("eagle-eye-sitl: ")
    assert not tlog.exists()

    scenario = _broken(tmp_path, COMBINED, [('target = "sensor:gps"', 'target = "sensor:gnss"')])
    plot = tmp_path / "plots" / "sitl.png"
    done = _cli(root, "sim_bridge.cli", "--scenario", scenario, "--offline", "--plot", plot)
    _assert_refused(done, scenario, "faults[1].target", "'sensor:gnss'")
    assert not plot.parent.exists()


def test_bad_connection_string_is_refused_before_the_tlog_is_created(tmp_path: Path) -> None:
    tlog = tmp_path / "monitor.tlog"
    assert fdi_main(["run", "--link", "udpin:127.0.0.1:0", "--out", "gcs-without-port", "--tlog", str(tlog)]) == 2
    assert not tlog.exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["demo", "--speedup", "0"],
        ["demo", "--speedup", "nan"],
        ["simulate", "--scenario", str(COMBINED), "--out", "x", "--seed", "-1"],
        ["run", "--link", "udpin:127.0.0.1:0", "--mqtt", "broker:port"],
        ["run", "--link", "udpin:127.0.0.1:0", "--mqtt", "broker:70000"],
    ],
)
def test_bad_arguments_are_usage_errors(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        build_parser().parse_args(argv)
    assert info.value.code == 2
    assert "error: argument" in capsys.readouterr().err


# ------------------------------------------------------------------------------ report directories


@pytest.mark.parametrize("command", [
    ["simulate", "--scenario", str(COMBINED), "--no-plots"],
    ["replay", "some.tlog"],
    ["demo"],
])
def test_a_file_where_the_report_directory_goes_is_refused_up_front(
    tmp_path: Path, command: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    taken = tmp_path / "report"
    taken.write_text("not a directory")
    with pytest.raises(SystemExit) as exit_info:
        fdi_main([*command, "--out", str(taken)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"{taken} exists and is not a directory" in err and "Traceback" not in err
    assert taken.read_text() == "not a directory"


def test_demo_replaces_only_its_own_previous_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``demo --out`` empties a directory only if it holds a previous demo report: pointed at any other
    directory it refuses, before the SITL starts, and deletes nothing."""
    from fdi_monitor.runs.demo import _replace_report_dir

    precious = tmp_path / "thesis"
    precious.mkdir()
    (precious / "chapter1.tex").write_text("years of work")
    (precious / "result.json").write_text("{}")
    assert fdi_main(["demo", "--out", str(precious), "--speedup", "10"]) == 2
    err = capsys.readouterr().err
    assert f"{precious}: not a demo report (it holds chapter1.tex)" in err
    assert sorted(p.name for p in precious.iterdir()) == ["chapter1.tex", "result.json"]
    with_subdir = tmp_path / "with-subdir"
    (with_subdir / "figures").mkdir(parents=True)
    with pytest.raises(ConfigError, match="it holds figures"):
        _replace_report_dir(with_subdir)
    assert (with_subdir / "figures").is_dir()
    previous = tmp_path / "demo-report"
    previous.mkdir()
    for name in ("result.json", "indicators.csv", "sitl.tlog", "monitor.tlog", "sitl.log", "euler.png"):
        (previous / name).write_text("old")
    _replace_report_dir(previous)
    assert previous.is_dir() and not any(previous.iterdir())
    fresh = tmp_path / "new" / "demo-report"
    _replace_report_dir(fresh)
    assert fresh.is_dir()
    link = tmp_path / "link"
    link.symlink_to(previous)
    with pytest.raises(ConfigError, match="symbolic link"):
        _replace_report_dir(link)
    assert previous.is_dir()
