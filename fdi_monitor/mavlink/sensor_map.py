"""The sensor map: which MAVLink message fields carry which measurement channels.

The map is data (the ``[sensor_map]`` section of ``config/monitor.toml``), so another vehicle's
messages can be mapped without code changes. Its built-in defaults are the docs/mavlink.md sensor
table, i.e. what the Eagle-Eye SITL sends (:mod:`sim_bridge.messages`):

=========  ===================  ==========================================  ===========================
sensor     message              fields (``value_in_message = scale * z``)   freshness
=========  ===================  ==========================================  ===========================
gyro       HIGHRES_IMU          p, q, r = xgyro, ygyro, zgyro               fields_updated bits 3, 4, 5
accel      HIGHRES_IMU          [ax,] ay, az = [xacc,] yacc, zacc           fields_updated bits [0,] 1, 2
ahrs       ATTITUDE             phi, theta, psi = roll, pitch, yaw (wrap)
gps        GLOBAL_POSITION_INT  vn, ve = vx, vy (cm/s: scale 100)
air_data   VFR_HUD              h, hdot, tas = alt, climb, airspeed
=========  ===================  ==========================================  ===========================

The accelerometer's ``ax`` (specific force along body x) is optional: a vehicle file whose accelerometer
declares channels ``[ax, ay, az]`` is read from ``xacc, yacc, zacc`` with bits 0, 1, 2; the Eagle-Eye's
``[ay, az]`` from ``yacc, zacc`` with bits 1, 2 as before.

Time comes from a per-message field (``time_field = time_per_s * t_s``): HIGHRES_IMU ``time_usec``
(1e6 per s), ATTITUDE and GLOBAL_POSITION_INT ``time_boot_ms`` (1e3 per s). VFR_HUD has no time field:
its samples take the latest vehicle time seen from the vehicle, which is right for the SITL because it
sends VFR_HUD in the same tick, after the HIGHRES_IMU that closes the base period holding the sample.
Commanded actuators come from ACTUATOR_OUTPUT_STATUS ``actuator[0:7]`` (normalised to [-1, 1] over
the vehicle file's ranges, docs/mavlink.md).

A channel marked ``wrap`` is an angle sent wrapped to [-pi, pi] (ATTITUDE yaw); it is unwrapped to the
2 pi branch nearest the sensor's trim value ``c0``: ``z = c0 + remainder(value - c0, 2 pi)``, so a
healthy heading near the 40 deg trim stays continuous and a dead AHRS reading about zero stays about
zero (the "no signal" model expects exactly that).

:func:`parse_sensor_map` validates a mapping (field names against pymavlink's message classes) and
merges it over the defaults: a ``sensors.<name>`` table replaces that sensor's default binding, a
``messages.<NAME>`` table sets or replaces that message's time field, an ``actuators`` table replaces
the actuator binding. :class:`~fdi_monitor.mavlink.telemetry.TelemetryReader` turns messages into
:class:`~fdi_monitor.fdi.samples.Sample` and :class:`~fdi_monitor.fdi.samples.ActuatorCommand` by it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.errors import ConfigError
from fdi_monitor.model.schema import Problems, is_number, suggest
from fdi_monitor.model.vehicle import VehicleModel

__all__ = [
    "ActuatorBinding",
    "ChannelBinding",
    "MessageTime",
    "SensorBinding",
    "SensorMap",
    "default_sensor_map_table",
    "parse_sensor_map",
]



#: HIGHRES_IMU accelerometer fields and their ``fields_updated`` bits, by channel (the optional ``ax``).
_ACCEL_FIELDS = {"ax": ("xacc", 0), "ay": ("yacc", 1), "az": ("zacc", 2)}


def default_sensor_map_table(accel_channels: tuple[str, ...] = ("ay", "az")) -> dict[str, Any]:
    """The built-in ``[sensor_map]`` section (the docs/mavlink.md sensor table), as the TOML would decode;
    a fresh copy. ``accel_channels``: the vehicle's accelerometer channels, ``(ay, az)`` (the Eagle-Eye's)
    or ``(ax, ay, az)``: with ``ax`` the default also reads ``xacc`` and requires ``fields_updated`` bit 0.
    Channels other than these three are left to the default's "not mapped" error."""
    accel = [c for c in accel_channels if c in _ACCEL_FIELDS] or ["ay", "az"]
    return {
        "messages": {
            "HIGHRES_IMU": {"time_field": "time_usec", "time_per_s": 1e6},
            "ATTITUDE": {"time_field": "time_boot_ms", "time_per_s": 1e3},
            "GLOBAL_POSITION_INT": {"time_field": "time_boot_ms", "time_per_s": 1e3},
            "VFR_HUD": {"time_field": ""},
            "ACTUATOR_OUTPUT_STATUS": {"time_field": "time_usec", "time_per_s": 1e6},
        },
        "sensors": {
            "gyro": {
                "message": "HIGHRES_IMU",
                "fresh_field": "fields_updated",
                "fresh_bits": [3, 4, 5],
                "channels": {"p": "xgyro", "q": "ygyro", "r": "zgyro"},
            },
            "accel": {
                "message": "HIGHRES_IMU",
                "fresh_field": "fields_updated",
                "fresh_bits": [_ACCEL_FIELDS[c][1] for c in accel],
                "channels": {c: _ACCEL_FIELDS[c][0] for c in accel},
            },
            "ahrs": {
                "message": "ATTITUDE",
                "channels": {"phi": "roll", "theta": "pitch", "psi": {"field": "yaw", "wrap": True}},
            },
            "gps": {
                "message": "GLOBAL_POSITION_INT",
                "channels": {"vn": {"field": "vx", "scale": 100.0}, "ve": {"field": "vy", "scale": 100.0}},
            },
            "air_data": {
                "message": "VFR_HUD",
                "channels": {"h": "alt", "hdot": "climb", "tas": "airspeed"},
            },
        },
        "actuators": {
            "message": "ACTUATOR_OUTPUT_STATUS",
            "field": "actuator",
            "first_index": 0,
            "active_field": "active",
        },
    }


# --------------------------------------------------------------------------------------------------
# The validated map


@dataclass(frozen=True)
class ChannelBinding:
    """One channel: ``getattr(msg, field) = scale * z + offset``; ``wrap``: a 2 pi-periodic angle."""

    channel: str
    field: str
    scale: float = 1.0
    offset: float = 0.0
    wrap: bool = False


@dataclass(frozen=True)
class SensorBinding:
    """Where one sensor's channels are (all in one message, so one sample has one time).

    ``fresh_bits`` (a mask over the integer ``fresh_field``): the message carries a new sample of this
    sensor only when every bit is set; ``fresh_bits == 0`` means every message carries one.
    """

    sensor: str
    message: str
    channels: tuple[ChannelBinding, ...]
    fresh_field: str | None = None
    fresh_bits: int = 0


@dataclass(frozen=True)
class MessageTime:
    """A message's vehicle-time field: ``getattr(msg, field) = per_s * t_s``; ``field`` None: the
    message has none and takes the latest vehicle time seen."""

    message: str
    field: str | None
    per_s: float = 1.0


@dataclass(frozen=True)
class ActuatorBinding:
    """Commanded actuators (normalised, contract order): ``value = scale * command + offset``.

    Either ``fields`` lists one scalar field per actuator, or ``array_field[first_index:]`` holds them
    (with an optional ``active_field`` bitmask whose bits ``first_index..`` must all be set).
    """

    message: str
    array_field: str | None = None
    first_index: int = 0
    fields: tuple[str, ...] = ()
    active_field: str | None = None
    scale: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class SensorMap:
    """The validated map for one vehicle model."""

    sensors: tuple[SensorBinding, ...]
    times: Mapping[str, MessageTime]
    actuators: ActuatorBinding
    source: str = "<defaults>"

    def binding(self, sensor: str) -> SensorBinding:
        for b in self.sensors:
            if b.sensor == sensor:
                return b
        raise KeyError(sensor)

    @property
    def messages(self) -> tuple[str, ...]:
        """Every message type the map reads (sensors and actuators), each once."""
        return tuple(dict.fromkeys([*(b.message for b in self.sensors), self.actuators.message]))

    def message_of(self, sensor: str) -> str:
        """The message type carrying ``sensor`` (for error messages: "no VFR_HUD (air_data)")."""
        return self.binding(sensor).message


# --------------------------------------------------------------------------------------------------
# Parsing


@dataclass(frozen=True)
class _Field:
    type: str          # pymavlink's C type: "float", "uint64_t", "char", ...
    array_length: int  # 0 for a scalar


def _message_classes() -> dict[str, Any]:
    return {cls.msgname: cls for cls in mavlink2.mavlink_map.values()}


def _fields_of(cls: Any) -> dict[str, _Field]:
    # fieldtypes follow fieldnames (XML order); array_lengths follow ordered_fieldnames (wire order)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return {
        name: _Field(ftype, int(lengths.get(name, 0)))
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True)
    }


def _is_int_type(ftype: str) -> bool:
    return ftype.startswith(("int", "uint"))


def _int_bits(ftype: str) -> int:
    digits = "".join(c for c in ftype if c.isdigit())
    return int(digits) if digits else 0


class _Parser(Problems):
    """The file's problems, and the MAVLink message definitions field names are checked against."""

    def __init__(self, source: str) -> None:
        super().__init__(source)
        self.classes = _message_classes()
        self._field_cache: dict[str, dict[str, _Field]] = {}

    def message(self, value: object, key: str) -> str | None:
        if not isinstance(value, str) or not value:
            self.add(key, f"expected a MAVLink message name such as HIGHRES_IMU, got {value!r}")
            return None
        if value not in self.classes:
            hint = suggest(value, list(self.classes))
            self.add(key, f"unknown MAVLink message {value!r} in the common dialect{hint}")
            return None
        return value

    def fields(self, message: str) -> dict[str, _Field]:
        if message not in self._field_cache:
            self._field_cache[message] = _fields_of(self.classes[message])
        return self._field_cache[message]

    def field(self, value: object, key: str, message: str, *, kind: str) -> str | None:
        """A field of ``message``; ``kind``: "number" (numeric scalar), "int" (integer scalar), "array"."""
        if not isinstance(value, str) or not value:
            self.add(key, f"expected a field name of {message}, got {value!r}")
            return None
        fields = self.fields(message)
        if value not in fields:
            self.add(
                key,
                f"{message} has no field {value!r}{suggest(value, list(fields))}; its fields are {', '.join(fields)}",
            )
            return None
        f = fields[value]
        if kind == "array":
            if f.array_length == 0 or f.type == "char":
                self.add(key, f"{message}.{value} is a {f.type} scalar, expected a numeric array field")
                return None
        elif f.array_length or f.type == "char":
            self.add(key, f"{message}.{value} is a {f.type}[{f.array_length}] field, expected a numeric scalar")
            return None
        elif kind == "int" and not _is_int_type(f.type):
            self.add(key, f"{message}.{value} is {f.type}, expected an integer field")
            return None
        return value

    def table_number(self, table: Mapping[str, object], key: str, name: str, default: float, *, nonzero: bool = False,
               positive: bool = False) -> float:
        value = table.get(name, default)
        if not is_number(value):
            self.add(f"{key}.{name}", f"expected a finite number, got {value!r}")
            return default
        number = float(value)  # type: ignore[arg-type]
        if nonzero and number == 0.0:
            self.add(f"{key}.{name}", "expected a non-zero number (value_in_message = scale * value)")
            return default
        if positive and number <= 0.0:
            self.add(f"{key}.{name}", f"expected a number > 0, got {number:g}")
            return default
        return number



def _parse_time(p: _Parser, name: str, value: object) -> MessageTime | None:
    key = f"sensor_map.messages.{name}"
    message = p.message(name, key)
    table = p.table(value, key)
    if message is None or table is None:
        return None
    p.unknown_keys(table, key, ("time_field", "time_per_s"))
    raw = table.get("time_field")
    if raw == "":
        return MessageTime(message, None)
    time_field = p.field(raw, f"{key}.time_field", message, kind="number")
    if time_field is None:
        return None
    default = 1e6 if time_field.endswith(("_usec", "_us")) else 1e3 if time_field.endswith("_ms") else math.nan
    if "time_per_s" not in table and math.isnan(default):
        p.add(f"{key}.time_per_s", f"expected a number (units of {time_field} per second), it is missing")
        return None
    per_s = p.table_number(table, key, "time_per_s", default, positive=True)
    return MessageTime(message, time_field, per_s)


def _parse_channel(p: _Parser, key: str, channel: str, value: object, message: str) -> ChannelBinding | None:
    if isinstance(value, str):
        value = {"field": value}
    table = p.table(value, key)
    if table is None:
        return None
    p.unknown_keys(table, key, ("field", "scale", "offset", "wrap"))
    field = p.field(table.get("field"), f"{key}.field", message, kind="number")
    scale = p.table_number(table, key, "scale", 1.0, nonzero=True)
    offset = p.table_number(table, key, "offset", 0.0)
    wrap = table.get("wrap", False)
    if not isinstance(wrap, bool):
        p.add(f"{key}.wrap", f"expected true or false, got {wrap!r}")
        wrap = False
    if field is None:
        return None
    return ChannelBinding(channel, field, scale, offset, wrap)


def _parse_sensor(p: _Parser, name: str, value: object, model: VehicleModel, *, default: bool) -> SensorBinding | None:
    key = f"sensor_map.sensors.{name}"
    table = p.table(value, key)
    if table is None:
        return None
    p.unknown_keys(table, key, ("message", "channels", "fresh_field", "fresh_bits"))
    known = {s.name: s for s in model.sensors}
    if name not in known:
        p.add(key, f"unknown sensor {name!r}{suggest(name, list(known))}; the model has {', '.join(known)}")
        return None
    sensor = known[name]
    message = p.message(table.get("message"), f"{key}.message")
    channels_raw = p.table(table.get("channels"), f"{key}.channels")
    if message is None or channels_raw is None:
        return None
    missing = [c for c in sensor.channels if c not in channels_raw]
    unknown = [c for c in channels_raw if c not in sensor.channels]
    origin = "the built-in default" if default else "this table"
    for c in unknown:
        p.add(f"{key}.channels.{c}",
              f"unknown channel of {name} in {origin}; the model's {name} has {', '.join(sensor.channels)}")
    for c in missing:
        p.add(f"{key}.channels.{c}", f"channel {c!r} of {name} is not mapped in {origin}; map every channel")
    channels = [
        _parse_channel(p, f"{key}.channels.{c}", c, channels_raw[c], message)
        for c in sensor.channels
        if c in channels_raw
    ]
    fresh_field: str | None = None
    mask = 0
    if "fresh_bits" in table or "fresh_field" in table:
        fresh_field = p.field(table.get("fresh_field"), f"{key}.fresh_field", message, kind="int")
        bits = table.get("fresh_bits")
        width = _int_bits(p.fields(message)[fresh_field].type) if fresh_field else 64
        if not (isinstance(bits, list) and bits
                and all(isinstance(b, int) and not isinstance(b, bool) and 0 <= b < width for b in bits)):
            p.add(f"{key}.fresh_bits", f"expected a non-empty list of bit numbers 0..{width - 1}, got {bits!r}")
        else:
            for b in bits:
                mask |= 1 << b
    if missing or unknown or any(c is None for c in channels) or ("fresh_bits" in table and fresh_field is None):
        return None
    return SensorBinding(name, message, tuple(c for c in channels if c is not None), fresh_field, mask)


def _parse_actuators(p: _Parser, value: object, model: VehicleModel) -> ActuatorBinding | None:
    key = "sensor_map.actuators"
    table = p.table(value, key)
    if table is None:
        return None
    p.unknown_keys(table, key, ("message", "field", "first_index", "fields", "active_field", "scale", "offset"))
    message = p.message(table.get("message"), f"{key}.message")
    if message is None:
        return None
    n = model.n_actuators
    scale = p.table_number(table, key, "scale", 1.0, nonzero=True)
    offset = p.table_number(table, key, "offset", 0.0)
    if ("field" in table) == ("fields" in table):
        p.add(key, f"expected either field (an array) or fields (a list of {n} scalar fields), not "
                   f"{'both' if 'field' in table else 'neither'}")
        return None
    if "fields" in table:
        for extra in ("first_index", "active_field"):
            if extra in table:
                p.add(f"{key}.{extra}", "only applies with field (an array field)")
        raw = table["fields"]
        if not isinstance(raw, list) or len(raw) != n:
            p.add(f"{key}.fields", f"expected a list of {n} field names (one per actuator, "
                                   f"{', '.join(model.actuators.names)}), got {raw!r}")
            return None
        fields = [p.field(f, f"{key}.fields[{i}]", message, kind="number") for i, f in enumerate(raw)]
        if any(f is None for f in fields):
            return None
        return ActuatorBinding(message, fields=tuple(f for f in fields if f is not None), scale=scale, offset=offset)
    array = p.field(table["field"], f"{key}.field", message, kind="array")
    first = table.get("first_index", 0)
    if not isinstance(first, int) or isinstance(first, bool) or first < 0:
        p.add(f"{key}.first_index", f"expected an integer >= 0, got {first!r}")
        return None
    if array is not None:
        length = p.fields(message)[array].array_length
        if first + n > length:
            p.add(f"{key}.first_index", f"{message}.{array} has {length} entries; {n} actuators from index "
                                        f"{first} do not fit")
            return None
    active = None
    if "active_field" in table and table["active_field"] != "":
        active = p.field(table["active_field"], f"{key}.active_field", message, kind="int")
        if active is None:
            return None
    if array is None:
        return None
    return ActuatorBinding(message, array_field=array, first_index=first, active_field=active, scale=scale,
                           offset=offset)


def parse_sensor_map(mapping: Mapping[str, object] | None, *, source: str, model: VehicleModel) -> SensorMap:
    """Validate a ``[sensor_map]`` mapping and merge it over the built-in defaults.

    Parameters
    ----------
    mapping
        The decoded ``sensor_map`` section (``None`` or empty: the defaults, docs/mavlink.md). Keys:
        ``messages.<NAME> = {time_field, time_per_s}``, ``sensors.<sensor> = {message, channels,
        fresh_field, fresh_bits}`` with ``channels.<channel> = "field"`` or ``{field, scale, offset,
        wrap}``, and ``actuators = {message, field, first_index, active_field | fields, scale, offset}``.
    source
        Named in every error (the config file's path).
    model
        The vehicle: every sensor must be mapped, each with exactly its channels.

    Raises
    ------
    ConfigError
        Listing every problem, each naming ``source`` and the dotted key: unknown sensor, channel,
        message or field (checked against pymavlink's message classes), a non-numeric field, a zero
        scale, a message without a time entry, an actuator array too short.
    """
    p = _Parser(source)
    channels = model.sensor_channels()
    defaults = default_sensor_map_table(tuple(channels.get("accel", ("ay", "az"))))
    user: Mapping[str, object] = {}
    if mapping is not None:
        checked = p.table(mapping, "sensor_map")
        if checked is not None:
            user = checked
            p.unknown_keys(user, "sensor_map", ("messages", "sensors", "actuators"))

    raw_times: dict[str, object] = dict(defaults["messages"])
    raw_sensors: dict[str, tuple[object, bool]] = {k: (v, True) for k, v in defaults["sensors"].items()}
    raw_actuators: object = defaults["actuators"]
    for section in ("messages", "sensors"):
        if section in user:
            table = p.table(user[section], f"sensor_map.{section}")
            if table is None:
                continue
            for name, value in table.items():
                if section == "messages":
                    raw_times[name] = value
                else:
                    raw_sensors[name] = (value, False)
    if "actuators" in user:
        raw_actuators = user["actuators"]

    times: dict[str, MessageTime] = {}
    for name, value in raw_times.items():
        t = _parse_time(p, name, value)
        if t is not None:
            times[name] = t
    bindings: dict[str, SensorBinding] = {}
    for name, (value, is_default) in raw_sensors.items():
        if is_default and name not in model.sensor_channels():
            continue  # a default for a sensor this model does not have
        b = _parse_sensor(p, name, value, model, default=is_default)
        if b is not None:
            bindings[name] = b
    actuators = _parse_actuators(p, raw_actuators, model)

    for s in model.sensors:
        if s.name not in raw_sensors:
            p.add(f"sensor_map.sensors.{s.name}", f"sensor {s.name!r} of the model has no binding and no "
                                                  "built-in default; add a table for it")
    used = [(f"sensor_map.sensors.{b.sensor}.message", b.message) for b in bindings.values()]
    act_message = raw_actuators.get("message") if isinstance(raw_actuators, Mapping) else None
    if isinstance(act_message, str) and act_message in p.classes:
        used.append(("sensor_map.actuators.message", act_message))
        if act_message in times and times[act_message].field is None:
            p.add(f"sensor_map.messages.{act_message}.time_field",
                  "the actuator message needs a time field (a command applies from its own time stamp)")
    for key, message in used:
        if message not in raw_times:
            p.add(key, f"{message} has no time entry; add [sensor_map.messages.{message}] with time_field "
                       "(and time_per_s), or time_field = \"\" if it has none")
    p.raise_if_any()
    if actuators is None:  # unreachable: a missing binding was reported above
        raise ConfigError(f"{source}: sensor_map.actuators: no valid actuator binding")
    return SensorMap(tuple(bindings[s.name] for s in model.sensors), times, actuators, source)
