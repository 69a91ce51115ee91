"""The sensor map and the telemetry reader: defaults = docs/mavlink.md, the SITL's encoding decodes back to its
samples, foreign traffic and bad readings are ignored and counted, bad maps fail with clear errors."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.config import load_scenario, load_vehicle
from fdi_monitor.errors import ConfigError
from fdi_monitor.fdi.samples import ActuatorCommand, Sample
from fdi_monitor.mavlink.sensor_map import SensorMap, parse_sensor_map
from fdi_monitor.mavlink.telemetry import TelemetryReader
from fdi_monitor.model.vehicle import VehicleModel
from sim_bridge.messages import HIGHRES_GYRO, HIGHRES_XACC, HIGHRES_YACC, HIGHRES_ZACC, MessageEncoder
from sim_bridge.plants import make_simulation
from sim_bridge.sim import Simulation
from tests.conftest import SCENARIOS

#: The section proposed for config/monitor.toml; it must say exactly what the built-in defaults say.
PROPOSED_TOML = """
[sensor_map.messages]
# vehicle time of each message: time_field = time_per_s * t_s; time_field = "" means the message has
# none and takes the latest vehicle time seen from the vehicle
HIGHRES_IMU = { time_field = "time_usec", time_per_s = 1e6 }
ATTITUDE = { time_field = "time_boot_ms", time_per_s = 1e3 }
GLOBAL_POSITION_INT = { time_field = "time_boot_ms", time_per_s = 1e3 }
VFR_HUD = { time_field = "" }
ACTUATOR_OUTPUT_STATUS = { time_field = "time_usec", time_per_s = 1e6 }

# one table per sensor; channel = "field" or { field, scale, offset, wrap }:
# value_in_message = scale * channel_value + offset
[sensor_map.sensors.gyro]
message = "HIGHRES_IMU"
fresh_field = "fields_updated"       # a sample only when every listed bit is set
fresh_bits = [3, 4, 5]
channels = { p = "xgyro", q = "ygyro", r = "zgyro" }

[sensor_map.sensors.accel]
message = "HIGHRES_IMU"
fresh_field = "fields_updated"
fresh_bits = [1, 2]
channels = { ay = "yacc", az = "zacc" }

[sensor_map.sensors.ahrs]
message = "ATTITUDE"
# yaw arrives wrapped to [-pi, pi]: unwrap to the 2 pi branch nearest the trim heading
channels = { phi = "roll", theta = "pitch", psi = { field = "yaw", wrap = true } }

[sensor_map.sensors.gps]
message = "GLOBAL_POSITION_INT"
channels = { vn = { field = "vx", scale = 100.0 }, ve = { field = "vy", scale = 100.0 } }   # cm/s

[sensor_map.sensors.air_data]
message = "VFR_HUD"
channels = { h = "alt", hdot = "climb", tas = "airspeed" }

[sensor_map.actuators]
# commanded actuators, normalised to [-1, 1], in the contract order (docs/mavlink.md)
message = "ACTUATOR_OUTPUT_STATUS"
field = "actuator"
first_index = 0
active_field = "active"              # bits first_index.. must be set
"""


@pytest.fixture(scope="module")
def smap(model: VehicleModel) -> SensorMap:
    return parse_sensor_map(None, source="<defaults>", model=model)


def vehicle_codec(sysid: int = 1, compid: int = 1) -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, sysid, compid)


def wire(codec: mavlink2.MAVLink, *messages: Any) -> list[Any]:
    """Pack with ``codec`` and parse back from the bytes, as a receiver sees them."""
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    data = b"".join(m.pack(codec) for m in messages)
    return list(rx.parse_buffer(data) or [])


def imu(codec: mavlink2.MAVLink, t_us: int, gyro: tuple[float, float, float] = (0.01, -0.02, 0.03),
        acc: tuple[float, float] = (0.1, -9.8), bits: int = HIGHRES_GYRO | HIGHRES_YACC | HIGHRES_ZACC) -> Any:
    return codec.highres_imu_encode(t_us, 0.0, acc[0], acc[1], *gyro, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, bits)


def decode_all(decoder: TelemetryReader, messages: list[Any]) -> list[Sample | ActuatorCommand]:
    return [item for m in messages for item in decoder.decode(m)]


# ============================================================================================ the map


def test_defaults_are_the_design_table(smap: SensorMap) -> None:
    expected = {
        "gyro": ("HIGHRES_IMU", ("xgyro", "ygyro", "zgyro"), 0b111000),
        "accel": ("HIGHRES_IMU", ("yacc", "zacc"), 0b110),
        "ahrs": ("ATTITUDE", ("roll", "pitch", "yaw"), 0),
        "gps": ("GLOBAL_POSITION_INT", ("vx", "vy"), 0),
        "air_data": ("VFR_HUD", ("alt", "climb", "airspeed"), 0),
    }
    for name, (message, fields, bits) in expected.items():
        b = smap.binding(name)
        assert (b.message, tuple(c.field for c in b.channels), b.fresh_bits) == (message, fields, bits)
    assert [c.scale for c in smap.binding("gps").channels] == [100.0, 100.0]
    assert [c.wrap for c in smap.binding("ahrs").channels] == [False, False, True]
    assert (smap.times["HIGHRES_IMU"].field, smap.times["HIGHRES_IMU"].per_s) == ("time_usec", 1e6)
    assert (smap.times["ATTITUDE"].field, smap.times["ATTITUDE"].per_s) == ("time_boot_ms", 1e3)
    assert (smap.times["GLOBAL_POSITION_INT"].field, smap.times["GLOBAL_POSITION_INT"].per_s) == ("time_boot_ms", 1e3)
    assert smap.times["VFR_HUD"].field is None
    assert (smap.actuators.message, smap.actuators.array_field, smap.actuators.first_index) == (
        "ACTUATOR_OUTPUT_STATUS", "actuator", 0)


def test_proposed_toml_section_equals_the_defaults(model: VehicleModel, smap: SensorMap) -> None:
    section = tomllib.loads(PROPOSED_TOML)["sensor_map"]
    assert parse_sensor_map(section, source="<defaults>", model=model) == smap
    assert parse_sensor_map({}, source="<defaults>", model=model) == smap


@pytest.mark.parametrize(
    ("section", "expected"),
    [
        ({"sensors": {"gyr": {}}}, ["sensor_map.sensors.gyr: unknown sensor 'gyr' (did you mean 'gyro'?)"]),
        (
            {"sensors": {"gps": {"message": "GLOBAL_POSITION_INT", "channels": {"vn": "vxx", "vz": "vz"}}}},
            [
                "sensor_map.sensors.gps.channels.vz: unknown channel of gps",
                "sensor_map.sensors.gps.channels.ve: channel 've' of gps is not mapped",
                "sensor_map.sensors.gps.channels.vn.field: GLOBAL_POSITION_INT has no field 'vxx' (did you mean 'vx'?)",
            ],
        ),
        (
            {"sensors": {"air_data": {"message": "VFR_HUDD", "channels": {"h": "alt", "hdot": "climb", "tas": "x"}}}},
            ["sensor_map.sensors.air_data.message: unknown MAVLink message 'VFR_HUDD'", "did you mean 'VFR_HUD'"],
        ),
        (
            {"sensors": {"gps": {"message": "GLOBAL_POSITION_INT",
                                 "channels": {"vn": {"field": "vx", "scale": 0.0}, "ve": {"field": "vy", "wrap": 1}}}}},
            ["sensor_map.sensors.gps.channels.vn.scale: expected a non-zero number",
             "sensor_map.sensors.gps.channels.ve.wrap: expected true or false"],
        ),
        (
            {"sensors": {"ahrs": {"message": "SCALED_IMU", "channels": {"phi": "xgyro", "theta": "ygyro",
                                                                        "psi": "zgyro"}}}},
            ["sensor_map.sensors.ahrs.message: SCALED_IMU has no time entry; add [sensor_map.messages.SCALED_IMU]"],
        ),
        (
            {"sensors": {"gyro": {"message": "HIGHRES_IMU", "fresh_field": "xgyro", "fresh_bits": [3, 99],
                                  "channels": {"p": "xgyro", "q": "ygyro", "r": "zgyro"}}}},
            ["sensor_map.sensors.gyro.fresh_field: HIGHRES_IMU.xgyro is float, expected an integer field"],
        ),
        (
            {"sensors": {"gyro": {"message": "STATUSTEXT", "channels": {"p": "text", "q": "severity", "r": "id"}}},
             "messages": {"STATUSTEXT": {"time_field": "id"}}},
            ["sensor_map.messages.STATUSTEXT.time_per_s: expected a number (units of id per second), it is missing",
             "sensor_map.sensors.gyro.channels.p.field: STATUSTEXT.text is a char[50] field, expected a numeric "
             "scalar"],
        ),
        (
            {"actuators": {"message": "ACTUATOR_OUTPUT_STATUS", "field": "actuator", "first_index": 30}},
            ["sensor_map.actuators.first_index: ACTUATOR_OUTPUT_STATUS.actuator has 32 entries; 7 actuators from "
             "index 30 do not fit"],
        ),
        (
            {"actuators": {"message": "SERVO_OUTPUT_RAW", "fields": ["servo1_raw"]}},
            ["sensor_map.actuators.fields: expected a list of 7 field names"],
        ),
        (
            {"actuators": {"message": "ATTITUDE", "field": "roll"},
             "messages": {"ATTITUDE": {"time_field": ""}}},
            ["sensor_map.actuators.field: ATTITUDE.roll is a float scalar, expected a numeric array field",
             "sensor_map.messages.ATTITUDE.time_field: the actuator message needs a time field"],
        ),
        ({"sensor": {}}, ["sensor_map.sensor: unknown key; expected one of messages, sensors, actuators"]),
        ({"messages": {"VFR_HUD": {"time_field": "", "unit": 1}}}, ["sensor_map.messages.VFR_HUD.unit: unknown key"]),
    ],
)
def test_bad_maps_fail_naming_file_and_key(model: VehicleModel, section: dict[str, Any], expected: list[str]) -> None:
    with pytest.raises(ConfigError) as err:
        parse_sensor_map(section, source="monitor.toml", model=model)
    lines = str(err.value).splitlines()
    assert all(line.startswith("monitor.toml: sensor_map") for line in lines), lines
    for text in expected:
        assert any(text in line for line in lines), f"{text!r} not in {lines}"


def test_another_vehicles_messages_map_without_code_changes(model: VehicleModel) -> None:
    """Gyro from SCALED_IMU in mrad/s, actuators as SERVO_OUTPUT_RAW PWM (1000..2000 us)."""
    section = {
        "messages": {"SCALED_IMU": {"time_field": "time_boot_ms"}, "SERVO_OUTPUT_RAW": {"time_field": "time_usec"}},
        "sensors": {"gyro": {"message": "SCALED_IMU", "channels": {
            "p": {"field": "xgyro", "scale": 1000.0}, "q": {"field": "ygyro", "scale": 1000.0},
            "r": {"field": "zgyro", "scale": 1000.0}}}},
        "actuators": {"message": "SERVO_OUTPUT_RAW", "fields": [f"servo{i}_raw" for i in range(1, 8)],
                      "scale": 500.0, "offset": 1500.0},
    }
    smap = parse_sensor_map(section, source="other.toml", model=model)
    assert smap.times["SCALED_IMU"].per_s == 1e3 and smap.times["SERVO_OUTPUT_RAW"].per_s == 1e6
    codec = vehicle_codec()
    pwm = [1500, 1750, 1250, 2000, 1000, 1500, 1600]
    msgs = wire(
        codec,
        codec.scaled_imu_encode(1230, 0, 0, 0, 12, -5, 3, 0, 0, 0),
        codec.servo_output_raw_encode(1_230_000, 0, *pwm, 0),
    )
    items = decode_all(TelemetryReader(model, smap), msgs)
    gyro, command = items
    assert isinstance(gyro, Sample) and gyro.sensor == "gyro" and gyro.t_s == 1.23
    np.testing.assert_allclose(gyro.z, [0.012, -0.005, 0.003], rtol=0, atol=1e-15)
    assert isinstance(command, ActuatorCommand) and command.t_s == 1.23
    expected = model.actuators.denormalise((np.array(pwm) - 1500.0) / 500.0)
    np.testing.assert_allclose(command.delta_rad, expected, rtol=0, atol=1e-15)


# ======================================================================================== round trip


def test_sitl_encoding_decodes_back_to_its_samples(model: VehicleModel, smap: SensorMap) -> None:
    """Every sensor, every sample of 4.5 s of the double-failure scenario (the AHRS and air data die at
    3.5 s): values within float32 / int16 quantisation, times exact except VFR_HUD, which takes the
    time of the tick that carries it (at most one base period after the sample), and yaw unwrapped to
    the trim branch whether it reads about 40 deg (healthy) or about 0 (dead)."""
    scenario = load_scenario(SCENARIOS / "paper-double-sensor.toml", model.sensor_channels(), model.actuators.names)
    sim = Simulation(model, replace(scenario, duration_s=4.5))
    codec = vehicle_codec()
    encoder = MessageEncoder(model, codec)
    decoder = TelemetryReader(model, smap)
    atol = {"gyro": 1e-7, "accel": 2e-6, "ahrs": 1e-6, "gps": 0.005 + 1e-9, "air_data": 2e-5}
    psi = model.sensor("ahrs").c0[2]
    yaw_seen = {"healthy": 0, "dead": 0}
    count = dict.fromkeys(atol, 0)
    for _ in range(451):
        out = sim.tick()
        encoder.advance_position(out.x_true, model.dt_s)
        msgs = [*encoder.sensor_messages(out.samples, out.x_true), encoder.actuator_status(out.t_s, out.command_rad)]
        items = decode_all(decoder, wire(codec, *msgs))
        decoded = [i for i in items if isinstance(i, Sample)]
        commands = [i for i in items if isinstance(i, ActuatorCommand)]
        assert sorted(s.sensor for s in decoded) == sorted(s.sensor for s in out.samples)
        for original in out.samples:
            (got,) = [s for s in decoded if s.sensor == original.sensor]
            np.testing.assert_allclose(got.z, original.z, rtol=0, atol=atol[original.sensor])
            if original.sensor == "air_data":
                assert got.t_s == out.t_s and 0.0 <= got.t_s - original.t_s < model.dt_s
            else:
                assert got.t_s == original.t_s
            if original.sensor == "ahrs":
                yaw_seen["healthy" if abs(got.z[2] - psi) < 0.1 else "dead"] += 1
                assert abs(got.z[2] - psi) < 0.1 or abs(got.z[2]) < 0.1
            count[original.sensor] += 1
        (command,) = commands
        assert command.t_s == out.t_s
        np.testing.assert_allclose(command.delta_rad, out.command_rad, rtol=0, atol=1e-7)
    assert count == {"gyro": 451, "accel": 226, "ahrs": 113, "gps": 57, "air_data": 14}
    assert yaw_seen["healthy"] > 80 and yaw_seen["dead"] > 20
    assert not decoder.counters, decoder.counters


@pytest.mark.parametrize("offset_rad", [-3.0, -1.0, 0.0, 1.0, 3.0])
def test_yaw_unwraps_to_the_branch_nearest_the_trim_heading(model: VehicleModel, smap: SensorMap,
                                                            offset_rad: float) -> None:
    c0 = model.sensor("ahrs").c0[2]
    codec = vehicle_codec()
    decoder = TelemetryReader(model, smap)
    true_psi = c0 + offset_rad                 # up to 3 rad from trim: beyond +-pi for the wire format
    wrapped = math.remainder(true_psi, 2 * math.pi)
    (msg,) = wire(codec, codec.attitude_encode(40, 0.01, -0.02, wrapped, 0.0, 0.0, 0.0))
    (sample,) = decoder.decode(msg)
    assert isinstance(sample, Sample)
    assert sample.z[2] == pytest.approx(true_psi, abs=1e-6)
    (dead,) = wire(codec, codec.attitude_encode(80, 0.0, 0.0, -0.004, 0.0, 0.0, 0.0))
    (sample,) = decoder.decode(dead)
    assert isinstance(sample, Sample) and sample.z[2] == pytest.approx(-0.004, abs=1e-7)


# ====================================================================== sources, freshness, bad data


def test_only_the_vehicles_own_messages_are_used(model: VehicleModel, smap: SensorMap) -> None:
    decoder = TelemetryReader(model, smap)
    monitor, gcs, other = vehicle_codec(1, 191), vehicle_codec(255, 190), vehicle_codec(2, 1)
    msgs = [
        *wire(monitor, imu(monitor, 10_000), monitor.heartbeat_encode(18, 8, 0, 0, 4),
              monitor.statustext_encode(2, b"FDI sensor:ahrs no_signal p=0.99")),
        *wire(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4), imu(gcs, 20_000)),
        *wire(other, imu(other, 30_000), other.vfr_hud_encode(0.0, 0.0, 40, 0, 100.0, 0.0)),
    ]
    assert decode_all(decoder, msgs) == []
    assert decoder.counters == {"ignored_other_component": 3, "ignored_other_system": 4}
    assert decoder.foreign == {(1, 191, "HIGHRES_IMU"): 1, (255, 190, "HIGHRES_IMU"): 1,
                               (2, 1, "HIGHRES_IMU"): 1, (2, 1, "VFR_HUD"): 1}
    assert decoder.vehicle_time_s is None  # foreign time stamps do not stamp the vehicle's VFR_HUD
    own = vehicle_codec()
    items = decode_all(decoder, wire(own, imu(own, 40_000), own.heartbeat_encode(21, 0, 0, 0, 4)))
    assert [s.sensor for s in items if isinstance(s, Sample)] == ["gyro", "accel"]
    assert decoder.counters["ignored_unmapped"] == 1
    custom = TelemetryReader(model, smap, vehicle_sysid=2, vehicle_compid=1)
    assert [s.sensor for s in decode_all(custom, msgs) if isinstance(s, Sample)] == ["gyro", "accel", "air_data"]


def test_highres_imu_carries_a_sensor_only_when_its_bits_are_set(model: VehicleModel, smap: SensorMap) -> None:
    codec = vehicle_codec()
    decoder = TelemetryReader(model, smap)
    cases = [
        (HIGHRES_GYRO, ["gyro"]),
        (HIGHRES_YACC | HIGHRES_ZACC, ["accel"]),
        (HIGHRES_GYRO | HIGHRES_YACC | HIGHRES_ZACC, ["gyro", "accel"]),
        (0, []),
        ((1 << 3) | (1 << 4) | HIGHRES_YACC, []),   # partial: neither sensor whole
    ]
    for k, (bits, sensors) in enumerate(cases):
        (msg,) = wire(codec, imu(codec, 10_000 * (k + 1), bits=bits))
        assert [s.sensor for s in decoder.decode(msg) if isinstance(s, Sample)] == sensors, bits
    assert decoder.counters == {"partial_update:gyro": 1, "partial_update:accel": 1}


def test_vfr_hud_takes_the_latest_vehicle_time(model: VehicleModel, smap: SensorMap) -> None:
    codec = vehicle_codec()
    decoder = TelemetryReader(model, smap)
    hud = codec.vfr_hud_encode(0.3, 0.2, 40, 0, 100.5, 0.1)
    assert decode_all(decoder, wire(codec, hud)) == []          # nothing timed from the vehicle yet
    assert decoder.counters == {"no_vehicle_time:air_data": 1}
    items = decode_all(decoder, wire(codec, imu(codec, 340_000), codec.attitude_encode(330, 0, 0, 0.7, 0, 0, 0), hud))
    (air,) = [s for s in items if isinstance(s, Sample) and s.sensor == "air_data"]
    assert air.t_s == 0.34                                        # the latest, not the last, time stamp
    np.testing.assert_allclose(air.z, [100.5, 0.1, 0.3], rtol=1e-7)
    assert decode_all(decoder, wire(codec, hud)) == []            # the same packet again: a duplicate
    assert decoder.counters["duplicate:VFR_HUD"] == 1
    codec.seq = 7                                                 # a new packet, but no newer vehicle time
    assert decode_all(decoder, wire(codec, hud)) == []
    assert decoder.counters["repeated_time:air_data"] == 1
    # an untimed sample more often than twice its rate is refused (a spoofed or repeated reading)
    codec.seq = 8
    items = decode_all(decoder, wire(codec, imu(codec, 440_000), hud))
    assert [s.sensor for s in items if isinstance(s, Sample)] == ["gyro", "accel"]
    assert decoder.counters["too_soon:air_data"] == 1
    codec.seq = 9
    items = decode_all(decoder, wire(codec, imu(codec, 520_000), hud))
    assert [s.sensor for s in items if isinstance(s, Sample)] == ["gyro", "accel", "air_data"]


def test_non_finite_values_are_dropped_and_counted(model: VehicleModel, smap: SensorMap) -> None:
    codec = vehicle_codec()
    decoder = TelemetryReader(model, smap)
    nan = math.nan
    msgs = wire(
        codec,
        imu(codec, 10_000, gyro=(nan, 0.0, 0.0)),
        codec.attitude_encode(10, 0.0, 0.0, math.inf, 0.0, 0.0, 0.0),
        codec.vfr_hud_encode(nan, 0.0, 40, 0, 100.0, 0.0),
        codec.actuator_output_status_encode(10_000, 127, [0.0, nan, *[0.0] * 30]),
    )
    items = decode_all(decoder, msgs)
    assert [s.sensor for s in items if isinstance(s, Sample)] == ["accel"]
    assert not [i for i in items if isinstance(i, ActuatorCommand)]
    assert decoder.counters == {"non_finite:gyro": 1, "non_finite:ahrs": 1, "non_finite:air_data": 1,
                                "non_finite:actuators": 1}


def test_time_going_backwards_is_dropped_per_sensor(model: VehicleModel, smap: SensorMap) -> None:
    codec = vehicle_codec()
    decoder = TelemetryReader(model, smap)
    msgs = wire(
        codec,
        imu(codec, 20_000), imu(codec, 10_000), imu(codec, 20_000), imu(codec, 30_000, bits=HIGHRES_GYRO),
        codec.attitude_encode(20, 0, 0, 0.7, 0, 0, 0),     # ahrs has no earlier sample: fine
        codec.actuator_output_status_encode(30_000, 127, [0.0] * 32),
        codec.actuator_output_status_encode(30_000, 127, [0.1] * 32),   # same time: the later one wins
        codec.actuator_output_status_encode(20_000, 127, [0.0] * 32),
    )
    items = decode_all(decoder, msgs)
    samples = [(s.sensor, s.t_s) for s in items if isinstance(s, Sample)]
    assert samples == [("gyro", 0.02), ("accel", 0.02), ("gyro", 0.03), ("ahrs", 0.02)]
    assert [c.t_s for c in items if isinstance(c, ActuatorCommand)] == [0.03, 0.03]
    assert decoder.counters == {"time_backwards:gyro": 1, "time_backwards:accel": 1, "repeated_time:gyro": 1,
                                "repeated_time:accel": 1, "time_backwards:actuators": 1}


def test_actuator_outputs_wrong_length_or_inactive_are_dropped(model: VehicleModel, smap: SensorMap) -> None:
    decoder = TelemetryReader(model, smap)
    short = mavlink2.MAVLink_actuator_output_status_message(10_000, 127, [0.0] * 5)
    short._header = mavlink2.MAVLink_header(short.id, srcSystem=1, srcComponent=1)
    codec = vehicle_codec()
    inactive = wire(codec, codec.actuator_output_status_encode(20_000, 0b0111111, [0.0] * 32))
    assert decode_all(decoder, [short, *inactive]) == []
    assert decoder.counters == {"wrong_length:actuators": 1, "inactive_outputs:actuators": 1}
    (command,) = decode_all(decoder, wire(codec, codec.actuator_output_status_encode(30_000, 127, [0.0] * 32)))
    assert isinstance(command, ActuatorCommand)
    np.testing.assert_allclose(model.actuators.normalise(command.delta_rad), 0.0, atol=1e-12)


def test_garbage_and_malformed_objects_never_raise(model: VehicleModel, smap: SensorMap) -> None:
    decoder = TelemetryReader(model, smap)
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    junk = rx.parse_buffer(bytes(np.random.default_rng(3).integers(0, 256, 2000, dtype=np.uint8))) or []
    assert decode_all(decoder, junk) == []

    class Broken:
        def get_type(self) -> str:
            return "HIGHRES_IMU"

        def get_srcSystem(self) -> int:
            return 1

        def get_srcComponent(self) -> int:
            return 1

    assert decoder.decode(Broken()) == []
    assert decoder.counters["malformed"] == 1
    assert decoder.counters["bad_data"] == sum(1 for m in junk if m.get_type() == "BAD_DATA")


def test_implausible_readings_and_actuators_out_of_range_are_refused(model: VehicleModel, smap: SensorMap) -> None:
    codec = vehicle_codec()
    decoder = TelemetryReader(model, smap)
    items = decode_all(decoder, wire(
        codec,
        imu(codec, 10_000, gyro=(1.0e5, 0.0, 0.0)),                            # beyond 1e6 sigma
        codec.attitude_encode(10, 3.0e38, 0.0, 0.7, 0.0, 0.0, 0.0),           # finite, absurd, and would wrap
        codec.actuator_output_status_encode(10_000, 127, [1.2, *[0.0] * 31]),
    ))
    assert [s.sensor for s in items if isinstance(s, Sample)] == ["accel"]
    assert not [i for i in items if isinstance(i, ActuatorCommand)]
    assert decoder.counters == {"implausible:gyro": 1, "implausible:ahrs": 1, "out_of_range:actuators": 1}
    # within the tolerance a command is clipped to the actuator's range
    (cmd,) = decode_all(decoder, wire(codec, codec.actuator_output_status_encode(20_000, 127, [1.03, *[0.0] * 31])))
    assert isinstance(cmd, ActuatorCommand)
    np.testing.assert_allclose(cmd.delta_rad[0], model.actuators.denormalise(np.ones(7))[0])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.0499999523162842, 1.0499999523162842, width=32), min_size=7, max_size=7))
def test_decoded_commands_equal_the_array_denormalisation_bit_for_bit(
    model: VehicleModel, smap: SensorMap, command: list[float]
) -> None:
    """The decoder computes per actuator in Python floats; it must give exactly the numbers that
    ``ActuatorRanges.denormalise`` gives on the clipped array."""
    codec = vehicle_codec()
    decoder = TelemetryReader(model, smap)
    (cmd,) = decode_all(decoder, wire(codec, codec.actuator_output_status_encode(10_000, 127, [*command, *[0.0] * 25])))
    assert isinstance(cmd, ActuatorCommand)
    expected = model.actuators.denormalise(np.clip(np.array(command, dtype=np.float64), -1.0, 1.0))
    assert cmd.delta_rad.dtype == np.float64 and cmd.delta_rad.shape == (7,)
    assert np.array_equal(cmd.delta_rad, expected)


# =========================================================== the optional accelerometer x channel (ax)

C172X = Path(__file__).resolve().parent.parent / "config" / "vehicles" / "c172x.toml"


def test_eagle_eye_leaves_xacc_zero_and_bit_0_clear(model: VehicleModel) -> None:
    codec = vehicle_codec()
    accel = Sample(0.02, "accel", np.array([0.25, -9.7]))
    (msg,) = wire(codec, *MessageEncoder(model, codec).sensor_messages([accel], np.zeros(model.n_states)))
    assert (msg.xacc, msg.yacc, msg.zacc) == (0.0, pytest.approx(0.25), pytest.approx(-9.7))
    assert msg.fields_updated & HIGHRES_XACC == 0
    assert msg.fields_updated & (HIGHRES_YACC | HIGHRES_ZACC) == HIGHRES_YACC | HIGHRES_ZACC


def test_ax_goes_sitl_to_mavlink_to_the_sensor_map() -> None:
    """A vehicle whose accelerometer declares [ax, ay, az] (the generated c172x): the JSBSim SITL's
    accelerometer samples go out with xacc and fields_updated bit 0, the default map reads all three
    channels, and the decoded samples equal the SITL's; without bit 0 the message carries no sample."""
    c172x = load_vehicle(C172X)
    assert c172x.sensor("accel").channels == ("ax", "ay", "az")
    smap = parse_sensor_map(None, source="<defaults>", model=c172x)
    b = smap.binding("accel")
    assert [c.field for c in b.channels] == ["xacc", "yacc", "zacc"] and b.fresh_bits == 0b111
    scenario = load_scenario(Path(C172X).parent.parent / "scenarios" / "c172x-cruise.toml", c172x.sensor_channels(),
                             c172x.actuators.names)
    sim = make_simulation(c172x, replace(scenario, duration_s=1.0), seed=3)
    codec = vehicle_codec()
    encoder = MessageEncoder(c172x, codec)
    decoder = TelemetryReader(c172x, smap)
    ax = []
    while not sim.finished:
        out = sim.tick()
        items = decode_all(decoder, wire(codec, *encoder.sensor_messages(out.samples, out.x_true)))
        for original in (s for s in out.samples if s.sensor == "accel"):
            (got,) = [s for s in items if isinstance(s, Sample) and s.sensor == "accel"]
            assert got.z.shape == (3,) and got.t_s == original.t_s
            np.testing.assert_allclose(got.z, original.z, rtol=0, atol=2e-6)
            ax.append(got.z[0])
    assert len(ax) == 51 and not decoder.counters, decoder.counters
    # ax reads about g sin(theta) in level cruise (+0.14 m/s^2; noise 0.05 a sample), not xacc's former 0
    assert abs(np.mean(ax) - c172x.sensor("accel").c0[0]) < 0.06 and np.mean(ax) > 0.07
    no_x = codec.highres_imu_encode(1_020_000, 0.1, 0.0, -9.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                    HIGHRES_GYRO | HIGHRES_YACC | HIGHRES_ZACC)
    assert [s.sensor for s in decode_all(decoder, wire(codec, no_x)) if isinstance(s, Sample)] == ["gyro"]
