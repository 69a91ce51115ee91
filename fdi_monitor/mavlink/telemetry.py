"""The vehicle's telemetry read into samples and actuator commands, by the sensor map.

:class:`TelemetryReader` takes the vehicle's MAVLink messages one at a time (pymavlink's, or
:class:`~fdi_monitor.mavlink.fastframe.FastMessage`) and yields
:class:`~fdi_monitor.fdi.samples.Sample`, :class:`~fdi_monitor.fdi.samples.ActuatorCommand` and, when the
vehicle's clock restarted or jumped, :class:`~fdi_monitor.fdi.samples.TimelineRestart`: the items of
the one drive step (:mod:`fdi_monitor.runs.trace`). What it refuses, and why, is docs/mavlink.md's
"What the decoder refuses".
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from fdi_monitor.fdi.samples import ActuatorCommand, Sample, TimelineRestart
from fdi_monitor.fdi.timeline import Timeline, TimelinePolicy
from fdi_monitor.mavlink.sensor_map import ActuatorBinding, SensorMap
from fdi_monitor.model.vehicle import VehicleModel

__all__ = ["PLAUSIBLE_SIGMAS", "TelemetryReader"]

_TWO_PI: Final = 2.0 * math.pi
_TIME_EPS_S: Final = 1e-9
#: commanded actuators arrive normalised to [-1, 1]; beyond this they are refused as garbage (within it
#: they are clipped to the range: rounding in a vehicle's own scaling)
_ACTUATOR_RANGE_TOLERANCE: Final = 1.05
#: a reading further than this many noise sigmas from the sensor's trim value is not a measurement of
#: any aircraft (3,000 rad/s for the gyro, 300 km of altitude): refused and counted, it never reaches
#: the filter (whose own 30-sigma gate handles outliers that are merely wrong). Not tighter: altitude
#: and speeds legitimately go far from the hover trim.
PLAUSIBLE_SIGMAS: Final = 1e6


@dataclass(frozen=True)
class _SensorRoute:
    name: str
    fields: tuple[str, ...]
    scale: tuple[float, ...]
    offset: tuple[float, ...]
    wrap_c0: tuple[float | None, ...]   # c0 of each wrapped channel, None if not wrapped
    c0: tuple[float, ...]
    limit: tuple[float, ...]            # largest plausible |z - c0| per channel
    min_interval_s: float               # untimed messages: samples closer than this (vehicle time) are refused
    fresh_field: str | None
    fresh_bits: int
    #: per channel (field, offset, scale, wrap_c0, c0, limit): what the per-sample loop reads
    channels: tuple[tuple[str, float, float, float | None, float, float], ...] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", tuple(zip(self.fields, self.offset, self.scale, self.wrap_c0, self.c0,
                                                       self.limit, strict=True)))


@dataclass
class _Route:
    time_field: str | None
    time_per_s: float
    sensors: list[_SensorRoute]
    actuators: ActuatorBinding | None = None


class TelemetryReader:
    """MAVLink messages of one vehicle -> samples and actuator commands, per the sensor map.

    Only messages from ``vehicle_sysid`` / ``vehicle_compid`` are used. Nothing raises: messages that
    are ignored (other sources, unmapped types) and readings that are dropped (non-finite values, wrong
    lengths, partly updated fields, time going backwards or repeating for that sensor, no vehicle time
    yet) are counted in :attr:`counters` by reason (``"non_finite:gyro"``, ``"ignored_other_system"``).
    :attr:`decoded` counts what came out per sensor (and ``"actuators"``), :attr:`seen` the mapped
    message types that arrived from the vehicle, :attr:`foreign` mapped types from other sources.
    """

    def __init__(
        self,
        model: VehicleModel,
        sensor_map: SensorMap,
        *,
        vehicle_sysid: int = 1,
        vehicle_compid: int = 1,
        timeline: TimelinePolicy | None = None,
    ) -> None:
        self.model = model
        self.sensor_map = sensor_map
        self.vehicle_sysid = vehicle_sysid
        self.vehicle_compid = vehicle_compid
        self.counters: Counter[str] = Counter()
        self.decoded: Counter[str] = Counter()
        self.seen: Counter[str] = Counter()
        self.foreign: Counter[tuple[int, int, str]] = Counter()
        #: the latest vehicle time seen from the vehicle (s); stamps messages without a time field
        self.vehicle_time_s: float | None = None
        self.timeline = Timeline(timeline)
        self._last_t: dict[str, float] = {}
        self._last_untimed: dict[str, tuple[object, ...]] = {}
        self._routes: dict[str, _Route] = {}
        for b in sensor_map.sensors:
            sensor = model.sensor(b.sensor)
            route = self._route(b.message)
            route.sensors.append(
                _SensorRoute(
                    b.sensor,
                    tuple(c.field for c in b.channels),
                    tuple(c.scale for c in b.channels),
                    tuple(c.offset for c in b.channels),
                    tuple(float(sensor.c0[i]) if c.wrap else None for i, c in enumerate(b.channels)),
                    tuple(float(sensor.c0[i]) for i in range(len(b.channels))),
                    tuple(PLAUSIBLE_SIGMAS * float(sensor.sigma[i]) for i in range(len(b.channels))),
                    0.5 * sensor.period_s if sensor_map.times[b.message].field is None else 0.0,
                    b.fresh_field,
                    b.fresh_bits,
                )
            )
        self._route(sensor_map.actuators.message).actuators = sensor_map.actuators
        ranges = model.actuators
        self._act_min = [float(v) for v in ranges.min_rad]
        self._act_span = [float(v) for v in ranges.max_rad - ranges.min_rad]
        self._act_trim = [float(v) for v in ranges.trim_rad]
        self._act_ranges = tuple(zip(self._act_min, self._act_span, self._act_trim, strict=True))

    def _route(self, message: str) -> _Route:
        if message not in self._routes:
            t = self.sensor_map.times[message]
            self._routes[message] = _Route(t.field, t.per_s, [])
        return self._routes[message]

    def decode(self, msg: Any) -> list[Sample | ActuatorCommand | TimelineRestart]:
        """The samples and command ``msg`` carries (often none). Never raises."""
        try:
            return self._decode(msg)
        except (AttributeError, TypeError, ValueError, OverflowError):  # a malformed message object
            self.counters["malformed"] += 1
            return []

    def _decode(self, msg: Any) -> list[Sample | ActuatorCommand | TimelineRestart]:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.counters["bad_data"] += 1
            return []
        route = self._routes.get(mtype)
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if sysid != self.vehicle_sysid or compid != self.vehicle_compid:
            self.counters["ignored_other_system" if sysid != self.vehicle_sysid else "ignored_other_component"] += 1
            if route is not None:
                self.foreign[(sysid, compid, mtype)] += 1
            return []
        if route is None:
            self.counters["ignored_unmapped"] += 1
            return []
        self.seen[mtype] += 1
        restart: TimelineRestart | None = None
        if route.time_field is not None:
            raw_t = getattr(msg, route.time_field)
            t_s = float(raw_t) / route.time_per_s
            if not math.isfinite(t_s):
                self.counters[f"bad_time:{mtype}"] += 1
                return []
            verdict = self.timeline.check(t_s)
            if verdict == "held":
                self.counters[f"time_jump:{mtype}"] += 1
                return []
            if verdict == "switched":
                self.counters["timeline_restart"] += 1
                previous = self.timeline.switched_from
                self._last_t.clear()
                self.vehicle_time_s = None
                restart = TimelineRestart(previous if previous is not None else t_s, t_s)
            if self.vehicle_time_s is None or t_s > self.vehicle_time_s:
                self.vehicle_time_s = t_s
        elif self.vehicle_time_s is None:
            for s in route.sensors:
                self.counters[f"no_vehicle_time:{s.name}"] += 1
            return []
        else:
            # no time field, so a repeated packet would pass as a new sample: the same sequence number
            # and the same readings as the last one is a duplicate (either alone is not: senders that
            # never advance seq exist, and a stuck sensor repeats its readings)
            key = (msg.get_seq(), *(getattr(msg, f) for s in route.sensors for f in s.fields))
            if self._last_untimed.get(mtype) == key:
                self.counters[f"duplicate:{mtype}"] += 1
                return []
            self._last_untimed[mtype] = key
            t_s = self.vehicle_time_s
        out: list[Sample | ActuatorCommand | TimelineRestart] = [] if restart is None else [restart]
        for s in route.sensors:
            sample = self._sample(msg, s, t_s)
            if sample is not None:
                out.append(sample)
        if route.actuators is not None:
            command = self._command(msg, route.actuators, t_s)
            if command is not None:
                out.append(command)
        return out

    def _accept_time(self, key: str, t_s: float, *, allow_equal: bool, min_interval_s: float = 0.0) -> bool:
        last = self._last_t.get(key)
        if last is not None:
            if t_s < last - _TIME_EPS_S:
                self.counters[f"time_backwards:{key}"] += 1
                return False
            if not allow_equal and t_s <= last + _TIME_EPS_S:
                self.counters[f"repeated_time:{key}"] += 1
                return False
            if t_s < last + min_interval_s - _TIME_EPS_S:
                self.counters[f"too_soon:{key}"] += 1  # an untimed sample at twice its rate or more
                return False
        self._last_t[key] = t_s
        return True

    def _sample(self, msg: Any, s: _SensorRoute, t_s: float) -> Sample | None:
        if s.fresh_bits:
            bits = int(getattr(msg, s.fresh_field))  # type: ignore[arg-type]
            if bits & s.fresh_bits != s.fresh_bits:
                if bits & s.fresh_bits:  # some channels fresh, some not: no whole sample
                    self.counters[f"partial_update:{s.name}"] += 1
                return None  # no bits: this message simply carries no sample of the sensor
        values = []
        for f, offset, scale, wrap_c0, c0, limit in s.channels:
            v = getattr(msg, f)
            if not isinstance(v, (int, float)):
                self.counters[f"non_finite:{s.name}"] += 1
                return None
            value = (float(v) - offset) / scale
            if not math.isfinite(value):  # a non-finite reading, or a huge float32 over a tiny scale
                self.counters[f"non_finite:{s.name}"] += 1
                return None
            if abs(value - c0) > limit:
                self.counters[f"implausible:{s.name}"] += 1
                return None
            values.append(value if wrap_c0 is None else wrap_c0 + math.remainder(value - wrap_c0, _TWO_PI))
        if not self._accept_time(s.name, t_s, allow_equal=False, min_interval_s=s.min_interval_s):
            return None
        if not math.isfinite(t_s):
            self.counters[f"invalid:{s.name}"] += 1
            return None
        self.decoded[s.name] += 1
        # every value and the time checked finite above: what Sample's own checks would do
        return Sample.prechecked(t_s, s.name, np.array(values))

    def _command(self, msg: Any, a: ActuatorBinding, t_s: float) -> ActuatorCommand | None:
        n = self.model.n_actuators
        if a.array_field is not None:
            values = getattr(msg, a.array_field)
            if isinstance(values, (str, bytes)) or not hasattr(values, "__len__") or len(values) < a.first_index + n:
                self.counters["wrong_length:actuators"] += 1
                return None
            raw = list(values[a.first_index : a.first_index + n])
            if a.active_field is not None:
                need = ((1 << n) - 1) << a.first_index
                if int(getattr(msg, a.active_field)) & need != need:
                    self.counters["inactive_outputs:actuators"] += 1
                    return None
        else:
            raw = [getattr(msg, f) for f in a.fields]
        # per actuator, in Python floats (the same IEEE operations, in the same order, as
        # ActuatorRanges.denormalise on arrays, without numpy's cost on seven numbers)
        offset, scale = a.offset, a.scale
        delta = []
        for v, (lo, span, trim) in zip(raw, self._act_ranges, strict=True):
            if not isinstance(v, (int, float)):
                break
            c = (float(v) - offset) / scale
            if not abs(c) <= _ACTUATOR_RANGE_TOLERANCE:  # also for NaN
                break
            clipped = -1.0 if c < -1.0 else 1.0 if c > 1.0 else c  # min(max(c, -1), 1), without the calls
            delta.append((lo + (clipped + 1.0) * 0.5 * span) - trim)
        else:
            if not self._accept_time("actuators", t_s, allow_equal=True):
                return None
            if not math.isfinite(t_s):
                self.counters["non_finite:actuators"] += 1
                return None
            self.decoded["actuators"] += 1
            return ActuatorCommand.prechecked(t_s, np.array(delta))
        # refused: name the first of these that fails for the whole vector
        if not all(isinstance(v, (int, float)) for v in raw) or not all(
            math.isfinite((float(v) - offset) / scale) for v in raw
        ):
            self.counters["non_finite:actuators"] += 1
        else:
            self.counters["out_of_range:actuators"] += 1
        return None
