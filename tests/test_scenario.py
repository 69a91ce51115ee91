"""Scenario files: the shipped ones load, malformed ones fail with a message that says where and why."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fdi_monitor.config import load_scenario, load_toml
from fdi_monitor.control.reference import climb_altitude_profile, climb_rate_command
from fdi_monitor.errors import ConfigError
from fdi_monitor.model.scenario import (
    ACTUATOR_MODES,
    DEFAULT_NOISE_SCALE,
    SENSOR_MODES,
    FaultSpec,
    Manoeuvre,
    PlantOptions,
    Scenario,
    parse_scenario,
)

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "config" / "scenarios"

# The bundled vehicle's names (docs/mavlink.md); the loader takes them from the vehicle model.
SENSORS: dict[str, tuple[str, ...]] = {
    "gyro": ("p", "q", "r"),
    "accel": ("ay", "az"),
    "ahrs": ("phi", "theta", "psi"),
    "gps": ("vn", "ve"),
    "air_data": ("h", "hdot", "tas"),
}
ACTUATORS: tuple[str, ...] = ("coll_L", "coll_R", "lon_L", "lon_R", "flap_L", "flap_R", "elev")
TARGETS: tuple[str, ...] = tuple(f"sensor:{s}" for s in SENSORS) + tuple(f"actuator:{a}" for a in ACTUATORS)


def load(path: Path) -> Scenario:
    return load_scenario(path, SENSORS, ACTUATORS)


def parse(data: Mapping[str, object], source: str = "test.toml") -> Scenario:
    return parse_scenario(data, source=source, sensors=SENSORS, actuators=ACTUATORS)


# --------------------------------------------------------------------------------------------------
# The shipped scenarios
# --------------------------------------------------------------------------------------------------


def test_every_shipped_scenario_is_tested() -> None:
    assert sorted(p.name for p in SCENARIO_DIR.glob("*.toml")) == [
        "all-modes.toml",
        "c172x-cruise.toml",      # the c172x-* scenarios: tests/test_jsbsim_plant.py
        "c172x-elevator.toml",
        "c172x-engine-out.toml",  # tests/test_floating_position.py
        "c172x-nominal.toml",
        "nominal.toml",
        "paper-combined.toml",
        "paper-double-sensor.toml",
        "second-failure.toml",    # tests/test_held.py
    ]


def test_paper_double_sensor() -> None:
    path = SCENARIO_DIR / "paper-double-sensor.toml"
    scenario = load(path)
    assert scenario == Scenario(
        name="paper-double-sensor",
        duration_s=20.0,
        seed=1,
        manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=2.5),
        plant=PlantOptions(derivative_scatter=0.0),
        faults=(
            FaultSpec("sensor:ahrs", "no_signal", 3.5, 16.0, None, None, None),
            FaultSpec("sensor:air_data", "no_signal", 3.5, 16.0, None, None, None),
        ),
        source=str(path),
    )
    assert [f.label for f in scenario.faults] == ["no_signal", "no_signal"]
    assert [f.name for f in scenario.active_faults(3.5)] == ["ahrs", "air_data"]
    assert scenario.active_faults(16.0) == ()  # the backups restore both at 16 s


def test_paper_combined() -> None:
    path = SCENARIO_DIR / "paper-combined.toml"
    scenario = load(path)
    assert scenario == Scenario(
        name="paper-combined",
        duration_s=20.0,
        seed=1,
        manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=2.5),
        plant=PlantOptions(derivative_scatter=0.0),
        faults=(
            FaultSpec("actuator:lon_L", "floating", 3.0, 10.0, None, None, None),
            FaultSpec("sensor:gps", "no_signal", 3.5, 16.0, None, None, None),
        ),
        source=str(path),
    )
    lon_l, gps = scenario.faults
    assert (lon_l.kind, lon_l.name, lon_l.label) == ("actuator", "lon_L", "floating")
    assert (gps.kind, gps.name, gps.label) == ("sensor", "gps", "no_signal")
    assert scenario.active_faults(3.2) == (lon_l,)
    assert scenario.active_faults(12.0) == (gps,)


def test_nominal() -> None:
    path = SCENARIO_DIR / "nominal.toml"
    scenario = load(path)
    assert scenario == Scenario(
        name="nominal",
        duration_s=60.0,
        seed=1,
        manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=2.5),
        plant=PlantOptions(),
        faults=(),
        source=str(path),
    )


def test_all_modes_exercises_every_mode_on_disjoint_windows() -> None:
    scenario = load(SCENARIO_DIR / "all-modes.toml")
    assert scenario.name == "all-modes"
    assert scenario.duration_s == 67.0
    sensor_modes = {f.mode for f in scenario.faults if f.kind == "sensor"}
    actuator_modes = {f.mode for f in scenario.faults if f.kind == "actuator"}
    assert sensor_modes == set(SENSOR_MODES)
    assert actuator_modes == set(ACTUATOR_MODES)
    assert len(scenario.faults) == len(SENSOR_MODES) + len(ACTUATOR_MODES)
    for i, a in enumerate(scenario.faults):
        assert a.end_s is not None and a.end_s <= scenario.duration_s
        for b in scenario.faults[i + 1 :]:
            assert not a.overlaps(b), (a, b)
    by_mode = {(f.kind, f.mode): f for f in scenario.faults}
    channel = by_mode["sensor", "channel"]
    assert (channel.channel, channel.label) == ("theta", "channel:theta")
    noisy = by_mode["sensor", "noisy"]
    assert noisy.scale == 10.0
    bias = by_mode["sensor", "bias"]
    assert (bias.channel, bias.value) == ("az", 0.5)
    assert by_mode["actuator", "stuck"].label == "stuck"


# --------------------------------------------------------------------------------------------------
# Malformed files
# --------------------------------------------------------------------------------------------------

HEADER = """\
name = "bad"
duration_s = 20.0
seed = 1
[manoeuvre]
climb_start_s = 2.0
climb_rate_mps = 2.5
"""


def with_fault(body: str) -> str:
    return HEADER + "[[faults]]\n" + body


# (file text, key path, expected text in that problem's message)
BAD_FILES: dict[str, tuple[str, str, str]] = {
    "unknown target kind": (
        with_fault('target = "motor:coll_L"\nmode = "floating"\nstart_s = 1.0\n'),
        "faults[0].target",
        "expected 'sensor:<name>' or 'actuator:<name>', got 'motor:coll_L'",
    ),
    "target without kind": (
        with_fault('target = "ahrs"\nmode = "no_signal"\nstart_s = 1.0\n'),
        "faults[0].target",
        "expected 'sensor:<name>' or 'actuator:<name>', got 'ahrs'",
    ),
    "unknown sensor": (
        with_fault('target = "sensor:magnetometer"\nmode = "no_signal"\nstart_s = 1.0\n'),
        "faults[0].target",
        "expected a known sensor, one of 'sensor:gyro', 'sensor:accel', 'sensor:ahrs', 'sensor:gps', "
        "'sensor:air_data', got 'sensor:magnetometer'",
    ),
    "unknown actuator": (
        with_fault('target = "actuator:rudder"\nmode = "floating"\nstart_s = 1.0\n'),
        "faults[0].target",
        "expected a known actuator, one of 'actuator:coll_L'",
    ),
    "sensor mode on an actuator": (
        with_fault('target = "actuator:lon_L"\nmode = "no_signal"\nstart_s = 1.0\n'),
        "faults[0].mode",
        "expected one of 'floating', 'stuck', 'loss' for an actuator, got 'no_signal'",
    ),
    "actuator mode on a sensor": (
        with_fault('target = "sensor:gps"\nmode = "floating"\nstart_s = 1.0\n'),
        "faults[0].mode",
        "expected one of 'no_signal', 'channel', 'noisy', 'stuck', 'bias' for a sensor, got 'floating'",
    ),
    "unknown mode": (
        with_fault('target = "sensor:gps"\nmode = "exploded"\nstart_s = 1.0\n'),
        "faults[0].mode",
        "got 'exploded'",
    ),
    "unknown channel": (
        with_fault('target = "sensor:ahrs"\nmode = "channel"\nchannel = "q"\nstart_s = 1.0\n'),
        "faults[0].channel",
        "expected one of 'phi', 'theta', 'psi' (channels of 'ahrs'), got 'q'",
    ),
    "missing channel for mode channel": (
        with_fault('target = "sensor:ahrs"\nmode = "channel"\nstart_s = 1.0\n'),
        "faults[0].channel",
        "expected a channel name for mode 'channel', got nothing (required key is missing)",
    ),
    "channel for mode no_signal": (
        with_fault('target = "sensor:ahrs"\nmode = "no_signal"\nchannel = "phi"\nstart_s = 1.0\n'),
        "faults[0].channel",
        "expected no channel for mode 'no_signal'",
    ),
    "channel on an actuator": (
        with_fault('target = "actuator:elev"\nmode = "stuck"\nchannel = "phi"\nstart_s = 1.0\n'),
        "faults[0].channel",
        "expected no channel for an actuator fault, got string 'phi'",
    ),
    "end before start": (
        with_fault('target = "sensor:gps"\nmode = "no_signal"\nstart_s = 5.0\nend_s = 4.0\n'),
        "faults[0].end_s",
        "expected a number > start_s (5) and <= duration_s (20), got 4.0",
    ),
    "end equal to start": (
        with_fault('target = "sensor:gps"\nmode = "no_signal"\nstart_s = 5.0\nend_s = 5.0\n'),
        "faults[0].end_s",
        "expected a number > start_s (5)",
    ),
    "negative start": (
        with_fault('target = "sensor:gps"\nmode = "no_signal"\nstart_s = -1.0\n'),
        "faults[0].start_s",
        "expected a number >= 0 and < duration_s (20), got -1.0",
    ),
    "start after duration": (
        with_fault('target = "sensor:gps"\nmode = "no_signal"\nstart_s = 25.0\n'),
        "faults[0].start_s",
        "expected a number >= 0 and < duration_s (20), got 25.0",
    ),
    "start at duration": (
        with_fault('target = "sensor:gps"\nmode = "no_signal"\nstart_s = 20\n'),
        "faults[0].start_s",
        "expected a number >= 0 and < duration_s (20), got 20",
    ),
    "end after duration": (
        with_fault('target = "sensor:gps"\nmode = "no_signal"\nstart_s = 1.0\nend_s = 20.5\n'),
        "faults[0].end_s",
        "and <= duration_s (20), got 20.5",
    ),
    "missing start": (
        with_fault('target = "sensor:gps"\nmode = "no_signal"\n'),
        "faults[0].start_s",
        "expected a number >= 0 and < duration_s (20), got nothing (required key is missing)",
    ),
    "missing target": (
        with_fault('mode = "no_signal"\nstart_s = 1.0\n'),
        "faults[0].target",
        "got nothing (required key is missing)",
    ),
    "missing seed": (
        HEADER.replace("seed = 1\n", ""),
        "seed",
        "expected an integer >= 0, got nothing (required key is missing)",
    ),
    "missing name": (
        HEADER.replace('name = "bad"\n', ""),
        "name",
        "expected a non-empty string, got nothing (required key is missing)",
    ),
    "missing manoeuvre": (
        'name = "bad"\nduration_s = 20.0\nseed = 1\n',
        "manoeuvre",
        "got nothing (required key is missing)",
    ),
    "missing climb rate": (
        HEADER.replace("climb_rate_mps = 2.5\n", ""),
        "manoeuvre.climb_rate_mps",
        "got nothing (required key is missing)",
    ),
    "empty name": (
        HEADER.replace('name = "bad"', 'name = "  "'),
        "name",
        "expected a non-empty string, got '  '",
    ),
    "extra top-level key": (
        'colour = "red"\n' + HEADER,
        "colour",
        "expected only the keys 'name', 'duration_s', 'seed', 'manoeuvre', 'plant', 'faults', "
        "got unknown key 'colour'",
    ),
    "misspelt top-level key": (
        HEADER.replace("duration_s", "duraton_s"),
        "duraton_s",
        "got unknown key 'duraton_s' (did you mean 'duration_s'?)",
    ),
    "extra manoeuvre key": (
        HEADER + "climb_accel_mps2 = 1.0\n",
        "manoeuvre.climb_accel_mps2",
        "expected only the keys 'climb_start_s', 'climb_rate_mps', got unknown key 'climb_accel_mps2'",
    ),
    "extra plant key": (
        HEADER + "[plant]\nmass_scatter = 0.1\n",
        "plant.mass_scatter",
        "expected only the keys 'derivative_scatter'",
    ),
    "extra fault key": (
        with_fault('target = "sensor:gps"\nmode = "no_signal"\nstart_s = 1.0\nseverity = 3\n'),
        "faults[0].severity",
        "expected only the keys 'target', 'mode', 'start_s', 'end_s', 'channel', 'scale', 'value', "
        "got unknown key 'severity'",
    ),
    "string duration": (
        HEADER.replace("duration_s = 20.0", 'duration_s = "20"'),
        "duration_s",
        "expected a number > 0, got string '20'",
    ),
    "zero duration": (
        HEADER.replace("duration_s = 20.0", "duration_s = 0"),
        "duration_s",
        "expected a number > 0, got 0",
    ),
    "infinite duration": (
        HEADER.replace("duration_s = 20.0", "duration_s = inf"),
        "duration_s",
        "expected a number > 0, got inf",
    ),
    "bool seed": (
        HEADER.replace("seed = 1", "seed = true"),
        "seed",
        "expected an integer >= 0, got boolean true",
    ),
    "float seed": (
        HEADER.replace("seed = 1", "seed = 1.0"),
        "seed",
        "expected an integer >= 0, got float 1.0",
    ),
    "negative seed": (
        HEADER.replace("seed = 1", "seed = -3"),
        "seed",
        "expected an integer >= 0, got -3",
    ),
    "bool start": (
        with_fault('target = "sensor:gps"\nmode = "no_signal"\nstart_s = true\n'),
        "faults[0].start_s",
        "got boolean true",
    ),
    "climb start after duration": (
        HEADER.replace("climb_start_s = 2.0", "climb_start_s = 20.0"),
        "manoeuvre.climb_start_s",
        "expected a number >= 0 and < duration_s (20), got 20.0",
    ),
    "climb rate too large": (
        HEADER.replace("climb_rate_mps = 2.5", "climb_rate_mps = -12.0"),
        "manoeuvre.climb_rate_mps",
        "expected a number with |value| <= 10 (m/s), got -12.0",
    ),
    "climb rate nan": (
        HEADER.replace("climb_rate_mps = 2.5", "climb_rate_mps = nan"),
        "manoeuvre.climb_rate_mps",
        "got nan",
    ),
    "scatter too large": (
        HEADER + "[plant]\nderivative_scatter = 0.6\n",
        "plant.derivative_scatter",
        "expected a number in [0, 0.5], got 0.6",
    ),
    "manoeuvre not a table": (
        'name = "bad"\nduration_s = 20.0\nseed = 1\nmanoeuvre = 2.5\n',
        "manoeuvre",
        "expected a table, got float 2.5",
    ),
    "faults as a single table": (
        HEADER + '[faults]\ntarget = "sensor:gps"\n',
        "faults",
        "expected an array of tables ([[faults]]), got a table",
    ),
    "overlapping faults on one target": (
        with_fault('target = "sensor:ahrs"\nmode = "no_signal"\nstart_s = 3.5\nend_s = 16.0\n')
        + '[[faults]]\ntarget = "sensor:gps"\nmode = "no_signal"\nstart_s = 4.0\n'
        + '[[faults]]\ntarget = "sensor:ahrs"\nmode = "noisy"\nstart_s = 10.0\nend_s = 12.0\n',
        "faults[2]",
        "expected a time window not overlapping faults[0] on the same target 'sensor:ahrs' "
        "([3.5, 16) s), got [10, 12) s",
    ),
    "open-ended fault overlapping a later one": (
        with_fault('target = "actuator:elev"\nmode = "stuck"\nstart_s = 3.0\n')
        + '[[faults]]\ntarget = "actuator:elev"\nmode = "floating"\nstart_s = 19.0\n',
        "faults[1]",
        "not overlapping faults[0] on the same target 'actuator:elev' ([3, end) s), got [19, end) s",
    ),
    "bias without value": (
        with_fault('target = "sensor:accel"\nmode = "bias"\nchannel = "az"\nstart_s = 1.0\n'),
        "faults[0].value",
        "expected a finite number (the bias) for mode 'bias', got nothing (required key is missing)",
    ),
    "bias with nan value": (
        with_fault('target = "sensor:accel"\nmode = "bias"\nvalue = nan\nstart_s = 1.0\n'),
        "faults[0].value",
        "expected a finite number (the bias), got nan",
    ),
    "value for a non-bias mode": (
        with_fault('target = "sensor:accel"\nmode = "stuck"\nvalue = 1.0\nstart_s = 1.0\n'),
        "faults[0].value",
        "expected no value for mode 'stuck' (only mode 'bias' takes one), got float 1.0",
    ),
    "scale for a non-noisy mode": (
        with_fault('target = "sensor:gps"\nmode = "stuck"\nscale = 10.0\nstart_s = 1.0\n'),
        "faults[0].scale",
        "expected no scale for mode 'stuck' (only modes 'noisy' and 'loss' take one), got float 10.0",
    ),
    "scale for an actuator": (
        with_fault('target = "actuator:coll_R"\nmode = "floating"\nscale = 10.0\nstart_s = 1.0\n'),
        "faults[0].scale",
        "expected no scale for mode 'floating'",
    ),
    "loss without scale": (
        with_fault('target = "actuator:coll_R"\nmode = "loss"\nstart_s = 1.0\n'),
        "faults[0].scale",
        "expected a number in (0, 1) (the remaining effectiveness) for mode 'loss', got nothing",
    ),
    "loss scale not below one": (
        with_fault('target = "actuator:coll_R"\nmode = "loss"\nscale = 1.0\nstart_s = 1.0\n'),
        "faults[0].scale",
        "expected a number in (0, 1) (the remaining effectiveness), got 1.0",
    ),
    "loss scale zero": (
        with_fault('target = "actuator:lon_L"\nmode = "loss"\nscale = 0\nstart_s = 1.0\n'),
        "faults[0].scale",
        "expected a number in (0, 1) (the remaining effectiveness), got 0",
    ),
    "loss on a sensor": (
        with_fault('target = "sensor:gps"\nmode = "loss"\nscale = 0.5\nstart_s = 1.0\n'),
        "faults[0].mode",
        "expected one of",
    ),
    "scale not above one": (
        with_fault('target = "sensor:gps"\nmode = "noisy"\nscale = 1.0\nstart_s = 1.0\n'),
        "faults[0].scale",
        "expected a number > 1 (sigma factor), got 1.0",
    ),
    "second fault is numbered 1": (
        with_fault('target = "sensor:gps"\nmode = "no_signal"\nstart_s = 1.0\n')
        + '[[faults]]\ntarget = "sensor:ahrs"\nmode = "stuck"\nstart_s = 1.0\nend_s = 0.5\n',
        "faults[1].end_s",
        "expected a number > start_s (1)",
    ),
}


@pytest.mark.parametrize(("text", "key", "expected"), BAD_FILES.values(), ids=BAD_FILES.keys())
def test_bad_file_names_file_key_and_expectation(tmp_path: Path, text: str, key: str, expected: str) -> None:
    path = tmp_path / "bad-scenario.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load(path)
    lines = str(info.value).splitlines()
    assert lines, "ConfigError without a message"
    assert all(line.startswith(f"{path}: ") for line in lines), lines
    matching = [line for line in lines if line.startswith(f"{path}: {key}: expected ")]
    assert matching, f"no problem reported for {key!r} in {lines}"
    assert any(expected in line for line in matching), matching


def test_all_problems_are_reported_together(tmp_path: Path) -> None:
    path = tmp_path / "many.toml"
    path.write_text(
        'name = ""\nduration_s = "long"\nseed = 1.5\n'
        "[manoeuvre]\nclimb_start_s = -1\nclimb_rate_mps = 2.5\nextra = 1\n"
        '[[faults]]\ntarget = "sensor:ahrs"\nmode = "channel"\nchannel = "x"\nstart_s = 1\n'
        '[[faults]]\ntarget = "actuator:lon_L"\nmode = "noisy"\nstart_s = 2\n',
        encoding="utf-8",
    )
    with pytest.raises(ConfigError) as info:
        load(path)
    keys = [line.removeprefix(f"{path}: ").split(": ", 1)[0] for line in str(info.value).splitlines()]
    assert keys == [
        "name",
        "duration_s",
        "seed",
        "manoeuvre.extra",
        "manoeuvre.climb_start_s",
        "faults[0].channel",
        "faults[1].mode",
    ]


def test_config_error_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="seed"):
        parse({"name": "x", "duration_s": 1.0, "manoeuvre": {"climb_start_s": 0, "climb_rate_mps": 0}})


def test_toml_syntax_error_names_file_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text(HEADER + "[[faults]]\ntarget = sensor:gps\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load(path)
    message = str(info.value)
    assert message.startswith(f"{path}: line 8, column 10: invalid TOML: ")
    assert isinstance(info.value.__cause__, Exception)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ConfigError, match=r"absent\.toml: file not found"):
        load(path)


def test_directory_is_not_a_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_toml(tmp_path)
    assert str(info.value).startswith(f"{tmp_path}: expected a file")


def test_non_utf8_file(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(ConfigError, match=r"latin1\.toml: expected UTF-8 text"):
        load_toml(path)


# --------------------------------------------------------------------------------------------------
# Accepted spellings and the objects' own behaviour
# --------------------------------------------------------------------------------------------------


def test_integers_are_accepted_for_number_fields() -> None:
    scenario = parse(
        {
            "name": "ints",
            "duration_s": 30,
            "seed": 0,
            "manoeuvre": {"climb_start_s": 0, "climb_rate_mps": -3},
            "plant": {},
            "faults": [{"target": "sensor:accel", "mode": "bias", "value": -2, "start_s": 0, "end_s": 30}],
        }
    )
    assert scenario.duration_s == 30.0 and isinstance(scenario.duration_s, float)
    assert scenario.manoeuvre == Manoeuvre(0.0, -3.0)
    assert scenario.plant == PlantOptions(0.0)
    (bias,) = scenario.faults
    assert bias.value == -2.0 and isinstance(bias.value, float)
    assert bias.channel is None  # every channel of the sensor


def test_noisy_scale_defaults_to_ten() -> None:
    scenario = parse(
        {
            "name": "noisy",
            "duration_s": 10.0,
            "seed": 3,
            "manoeuvre": {"climb_start_s": 1.0, "climb_rate_mps": 1.0},
            "faults": [{"target": "sensor:gyro", "mode": "noisy", "channel": "q", "start_s": 2.0}],
        }
    )
    assert scenario.faults[0].scale == DEFAULT_NOISE_SCALE == 10.0
    assert scenario.faults[0].label == "noisy"


def test_fault_window_is_half_open() -> None:
    fault = FaultSpec("sensor:ahrs", "channel", 3.5, 16.0, "theta", None, None)
    assert (fault.kind, fault.name, fault.label) == ("sensor", "ahrs", "channel:theta")
    assert not fault.active_at(3.4999)
    assert fault.active_at(3.5)
    assert fault.active_at(15.9999)
    assert not fault.active_at(16.0)
    forever = FaultSpec("actuator:lon_L", "floating", 3.0, None, None, None, None)
    assert forever.active_at(1e9) and not forever.active_at(2.9)


def test_adjacent_windows_on_one_target_are_allowed() -> None:
    scenario = parse(
        {
            "name": "adjacent",
            "duration_s": 20.0,
            "seed": 1,
            "manoeuvre": {"climb_start_s": 2.0, "climb_rate_mps": 2.5},
            "faults": [
                {"target": "sensor:gps", "mode": "no_signal", "start_s": 3.0, "end_s": 6.0},
                {"target": "sensor:gps", "mode": "noisy", "start_s": 6.0},
            ],
        }
    )
    assert [f.active_at(6.0) for f in scenario.faults] == [False, True]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"target": "gps", "mode": "no_signal", "start_s": 0.0}, "target"),
        ({"target": "actuator:elev", "mode": "no_signal", "start_s": 0.0}, "mode"),
        ({"target": "sensor:gps", "mode": "no_signal", "start_s": -1.0}, "start_s"),
        ({"target": "sensor:gps", "mode": "no_signal", "start_s": 2.0, "end_s": 1.0}, "end_s"),
        ({"target": "sensor:ahrs", "mode": "channel", "start_s": 0.0}, "channel"),
        ({"target": "sensor:gps", "mode": "bias", "start_s": 0.0}, "value"),
        ({"target": "sensor:gps", "mode": "stuck", "start_s": 0.0, "scale": 3.0}, "scale"),
        ({"target": "sensor:gps", "mode": "noisy", "start_s": 0.0, "scale": 0.5}, "scale"),
        ({"target": "actuator:elev", "mode": "loss", "start_s": 0.0}, "scale"),
        ({"target": "actuator:elev", "mode": "loss", "start_s": 0.0, "scale": 1.5}, "scale"),
        ({"target": "actuator:elev", "mode": "floating", "start_s": 0.0, "scale": 0.5}, "scale"),
        ({"target": "sensor:gps", "mode": "bias", "start_s": 0.0, "value": math.inf}, "value"),
    ],
)
def test_fault_spec_checks_itself(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError, match=rf"^FaultSpec\.{field}: expected "):
        FaultSpec(**kwargs)


def test_climb_reference() -> None:
    """The one climb command: hover, a linear ramp, then the climb rate; the altitude is its integral."""
    assert climb_rate_command(1.99, 2.0, 2.5, 1.0) == 0.0
    assert climb_rate_command(2.5, 2.0, 2.5, 1.0) == pytest.approx(1.25)
    assert climb_rate_command(4.0, 2.0, 2.5, 1.0) == 2.5
    assert climb_rate_command(2.0, 2.0, 2.5, 0.0) == 2.5
    # integral of the ramp (0.5 * 2.5 * 1.0) plus 1 s at 2.5 m/s
    assert climb_altitude_profile(4.0, 2.0, 2.5, 1.0) == pytest.approx(1.25 + 2.5)
    t = np.linspace(0.0, 6.0, 6001)
    rates = np.array([climb_rate_command(x, 2.0, 2.5, 1.0) for x in t])
    numeric = np.concatenate([[0.0], np.cumsum(0.5 * (rates[1:] + rates[:-1]) * np.diff(t))])
    exact = np.array([climb_altitude_profile(x, 2.0, 2.5, 1.0) for x in t])
    np.testing.assert_allclose(numeric, exact, atol=1e-6)


def test_climb_reference_with_an_end_levels_off_along_the_same_ramp() -> None:
    """A climb that ends (the JSBSim benchmark's nominal cruise with a climb): level again from the end,
    along the same ramp, and the altitude holds what the climb gained."""
    assert climb_rate_command(4.0, 2.0, 2.5, 1.0, climb_end_s=5.0) == 2.5
    assert climb_rate_command(5.5, 2.0, 2.5, 1.0, climb_end_s=5.0) == pytest.approx(1.25)
    assert climb_rate_command(7.0, 2.0, 2.5, 1.0, climb_end_s=5.0) == 0.0
    assert climb_altitude_profile(9.0, 2.0, 2.5, 1.0, climb_end_s=5.0) == pytest.approx(3.0 * 2.5)
    t = np.linspace(0.0, 9.0, 9001)
    rates = np.array([climb_rate_command(x, 2.0, 2.5, 1.0, 5.0) for x in t])
    numeric = np.concatenate([[0.0], np.cumsum(0.5 * (rates[1:] + rates[:-1]) * np.diff(t))])
    exact = np.array([climb_altitude_profile(x, 2.0, 2.5, 1.0, 5.0) for x in t])
    np.testing.assert_allclose(numeric, exact, atol=1e-6)
    with pytest.raises(ConfigError, match=r"^Manoeuvre\.climb_end_s: expected "):
        Manoeuvre(climb_start_s=10.0, climb_rate_mps=2.0, climb_end_s=10.0)


# --------------------------------------------------------------------------------------------------
# Properties
# --------------------------------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def valid_documents(draw: st.DrawFn) -> tuple[dict[str, Any], float]:
    """A valid scenario document whose faults never overlap on one target (windows live in slots)."""
    duration_s = draw(st.floats(min_value=0.5, max_value=1e4))
    targets = draw(st.lists(st.sampled_from(TARGETS), max_size=8))
    slots = max([targets.count(t) for t in targets], default=1)
    width_s = duration_s / slots
    faults: list[dict[str, Any]] = []
    used: dict[str, int] = {}
    for target in targets:
        slot = used.get(target, 0)
        used[target] = slot + 1
        kind, _, name = target.partition(":")
        fault: dict[str, Any] = {"target": target}
        if kind == "actuator":
            fault["mode"] = draw(st.sampled_from(ACTUATOR_MODES))
            if fault["mode"] == "loss":
                fault["scale"] = draw(st.floats(min_value=0.0, max_value=1.0, exclude_min=True, exclude_max=True))
        else:
            mode = draw(st.sampled_from(SENSOR_MODES))
            fault["mode"] = mode
            channel = st.sampled_from(SENSORS[name])
            if mode == "channel" or (mode in ("noisy", "stuck", "bias") and draw(st.booleans())):
                fault["channel"] = draw(channel)
            if mode == "noisy" and draw(st.booleans()):
                fault["scale"] = draw(st.floats(min_value=1.0, max_value=1e6, exclude_min=True))
            if mode == "bias":
                fault["value"] = draw(finite | st.integers(-1000, 1000))
        fault["start_s"] = (slot + draw(st.floats(0.0, 0.49))) * width_s
        last_slot_of_target = slot == targets.count(target) - 1
        if not last_slot_of_target or draw(st.booleans()):
            fault["end_s"] = min((slot + draw(st.floats(0.51, 1.0))) * width_s, duration_s)
        faults.append(fault)
    document: dict[str, Any] = {
        "name": draw(st.text(min_size=1).filter(str.strip)),
        "duration_s": duration_s,
        "seed": draw(st.integers(min_value=0, max_value=2**63)),
        "manoeuvre": {
            "climb_start_s": draw(st.floats(0.0, duration_s, exclude_max=True)),
            "climb_rate_mps": draw(st.floats(-10.0, 10.0)),
        },
    }
    if draw(st.booleans()):
        document["plant"] = {"derivative_scatter": draw(st.floats(0.0, 0.5))}
    if bool(faults) or draw(st.booleans()):
        document["faults"] = faults
    return document, duration_s


@given(valid_documents())
def test_valid_documents_round_trip(case: tuple[dict[str, Any], float]) -> None:
    document, duration_s = case
    scenario = parse(document)
    assert scenario.name == document["name"]
    assert scenario.duration_s == duration_s
    assert scenario.seed == document["seed"]
    assert scenario.manoeuvre == Manoeuvre(**document["manoeuvre"])
    assert scenario.plant == PlantOptions(**document.get("plant", {}))
    assert len(scenario.faults) == len(document.get("faults", []))
    for parsed, raw in zip(scenario.faults, document.get("faults", []), strict=True):
        assert parsed.target == raw["target"]
        assert parsed.mode == raw["mode"]
        assert parsed.start_s == raw["start_s"]
        assert parsed.end_s == raw.get("end_s")
        assert parsed.channel == raw.get("channel")
        default_scale = DEFAULT_NOISE_SCALE if raw["mode"] == "noisy" else None
        assert parsed.scale == raw.get("scale", default_scale)
        assert parsed.value == raw.get("value")
        assert parsed.kind == raw["target"].partition(":")[0]
        assert parsed.name == raw["target"].partition(":")[2]


BASE: dict[str, Any] = {
    "name": "junk",
    "duration_s": 20.0,
    "seed": 1,
    "manoeuvre": {"climb_start_s": 2.0, "climb_rate_mps": 2.5},
    "plant": {"derivative_scatter": 0.1},
    "faults": [
        {"target": "sensor:ahrs", "mode": "channel", "channel": "theta", "start_s": 3.5, "end_s": 16.0},
        {"target": "sensor:gps", "mode": "noisy", "scale": 5.0, "start_s": 1.0},
        {"target": "sensor:accel", "mode": "bias", "value": 0.5, "start_s": 1.0, "end_s": 2.0},
        {"target": "actuator:lon_L", "mode": "floating", "start_s": 3.0, "end_s": 10.0},
    ],
}
FIELD_PATHS: list[tuple[str | int, ...]] = [
    ("name",),
    ("duration_s",),
    ("seed",),
    ("manoeuvre",),
    ("manoeuvre", "climb_start_s"),
    ("manoeuvre", "climb_rate_mps"),
    ("plant",),
    ("plant", "derivative_scatter"),
    ("faults",),
    *[("faults", i) for i in range(len(BASE["faults"]))],
    *[("faults", i, key) for i, fault in enumerate(BASE["faults"]) for key in fault],
]

junk = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats()
    | st.text(max_size=12)
    | st.binary(max_size=4)
    | st.datetimes()
    | st.sampled_from([*TARGETS, *SENSOR_MODES, *ACTUATOR_MODES, "theta", "sensor:", ":", ""]),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
    max_leaves=6,
)


def _copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy(v) for v in value]
    return value


def _replace(document: Any, path: tuple[str | int, ...], value: object) -> None:
    for step in path[:-1]:
        document = document[step]
    document[path[-1]] = value


@settings(max_examples=300)
@given(path=st.sampled_from(FIELD_PATHS), value=junk)
def test_junk_in_any_field_is_a_config_error_or_accepted(path: tuple[str | int, ...], value: object) -> None:
    document = _copy(BASE)
    _replace(document, path, value)
    try:
        scenario = parse(document, source="junk.toml")
    except ConfigError as exc:
        lines = str(exc).splitlines()
        assert lines and all(line.startswith("junk.toml: ") for line in lines), lines
        return
    # The junk happened to be valid there: it must then have been taken as written.
    assert isinstance(scenario, Scenario)
    if path[-1] in ("duration_s", "climb_start_s", "climb_rate_mps", "start_s", "end_s", "value"):
        assert isinstance(value, int | float) and not isinstance(value, bool)
        assert math.isfinite(value)


@given(key=st.text(max_size=12), value=junk, where=st.sampled_from([(), ("manoeuvre",), ("faults", 0)]))
def test_extra_keys_are_always_rejected(key: str, value: object, where: tuple[str | int, ...]) -> None:
    document = _copy(BASE)
    table: Any = document
    for step in where:
        table = table[step]
    if key in table:
        return
    table[key] = value
    with pytest.raises(ConfigError) as info:
        parse(document, source="extra.toml")
    prefix = ".".join(str(s) for s in where).replace(".0", "[0]")
    shown_key = key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)
    full_key = f"{prefix}.{shown_key}" if prefix else shown_key
    assert f"extra.toml: {full_key}: expected only the keys " in str(info.value)


def test_toml_error_at_end_of_document(tmp_path: Path) -> None:
    path = tmp_path / "truncated.toml"
    path.write_text("a = [1,\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load(path)
    assert str(info.value).startswith(f"{path}: end of document: invalid TOML: ")
