"""The vehicle file: its TOML checked and read into a :class:`~fdi_monitor.model.vehicle.VehicleSpec`.

Two forms (docs/files.md, "Vehicle file"): named stability and control derivatives, trims and sensor
quantities for a hover model written by hand (``config/eagle_eye.toml``), or explicit matrices (a
``[model]`` table with ``A`` and ``B``, ``c0``, ``C``, ``D`` per sensor, the file's own actuator names
and an ``[origin]``) for a generated one (``fdi-monitor model jsbsim``). :func:`parse_vehicle` reads
either; every problem is reported at once through :class:`~fdi_monitor.model.schema.Problems`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Final

from fdi_monitor.model.schema import Problems, is_number
from fdi_monitor.model.vehicle import (
    _DYNAMIC_COLUMNS,
    _ROW_OF_PREFIX,
    ACTUATORS,
    QUANTITIES,
    SENSOR_NAMES,
    STATES,
    ControllerSpec,
    MatrixModel,
    SensorSpec,
    VehicleSpec,
)

__all__ = ["parse_vehicle"]


def _unknown_keys(table: Mapping[str, object], prefix: str, allowed: Sequence[str], problems: Problems) -> None:
    problems.unknown_keys(table, prefix, allowed)

def _table(data: Mapping[str, object], key: str, problems: Problems) -> Mapping[str, object]:
    value = data.get(key)
    if value is None:
        problems.add(key, "expected a table, it is missing")
        return {}
    if not isinstance(value, Mapping):
        problems.add(key, f"expected a table, got {type(value).__name__}")
        return {}
    return value


def _number(
    table: Mapping[str, object],
    prefix: str,
    key: str,
    problems: Problems,
    *,
    positive: bool = False,
    nonnegative: bool = False,
) -> float:
    path = f"{prefix}.{key}"
    if key not in table:
        problems.add(path, "expected a number, it is missing")
        return math.nan
    value = table[key]
    if not is_number(value):
        problems.add(path, f"expected a finite number, got {value!r}")
        return math.nan
    number = float(value)  # type: ignore[arg-type]
    if positive and number <= 0.0:
        problems.add(path, f"expected a number > 0, got {number}")
    if nonnegative and number < 0.0:
        problems.add(path, f"expected a number >= 0, got {number}")
    return number


def _attitude_psd(noise: Mapping[str, object], problems: Problems) -> tuple[float, ...]:
    """``process_noise.attitude_psd``: optional (absent: no process noise on the Euler angles)."""
    if "attitude_psd" not in noise:
        return (0.0, 0.0, 0.0)
    return _vector(noise, "process_noise", "attitude_psd", 3, "phi', theta', psi'", problems, nonnegative=True)


def _vector(
    table: Mapping[str, object],
    prefix: str,
    key: str,
    length: int,
    what: str,
    problems: Problems,
    *,
    positive: bool = False,
    nonnegative: bool = False,
) -> tuple[float, ...]:
    path = f"{prefix}.{key}"
    expected = f"expected a list of {length} numbers ({what})"
    value = table.get(key)
    if value is None:
        problems.add(path, f"{expected}, it is missing")
        return (math.nan,) * length
    if not isinstance(value, list):
        problems.add(path, f"{expected}, got {type(value).__name__}")
        return (math.nan,) * length
    if len(value) != length:
        problems.add(path, f"{expected}, got {len(value)}")
        return (math.nan,) * length
    if not all(is_number(v) for v in value):
        problems.add(path, f"{expected}, got non-numeric or non-finite entries {value!r}")
        return (math.nan,) * length
    numbers = tuple(float(v) for v in value)
    if positive and numbers and min(numbers) <= 0.0:
        problems.add(path, f"expected every entry > 0, got {list(numbers)}")
    if nonnegative and numbers and min(numbers) < 0.0:
        problems.add(path, f"expected every entry >= 0, got {list(numbers)}")
    return numbers


def _names(
    table: Mapping[str, object], prefix: str, key: str, problems: Problems, *, expected: Sequence[str] | None = None
) -> tuple[str, ...]:
    path = f"{prefix}.{key}"
    value = table.get(key)
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        problems.add(path, f"expected a list of names, got {value!r}")
        return ()
    names = tuple(str(v) for v in value)
    if not names:
        problems.add(path, "expected a list of at least one name, got []")
        return ()
    if len(set(names)) != len(names):
        problems.add(path, f"expected distinct names, got {list(names)}")
    if expected is not None and names != tuple(expected):
        problems.add(path, f"expected exactly {list(expected)} in this order, got {list(names)}")
    return names


def _derivatives(
    table: Mapping[str, object], prefix: str, columns: Sequence[str], problems: Problems
) -> dict[str, float]:
    out: dict[str, float] = {}
    for key, value in table.items():
        path = f"{prefix}.{key}"
        head, _, column = key.partition("_")
        if head not in _ROW_OF_PREFIX or column not in columns:
            problems.add(
                path,
                f"expected a name <X|Y|Z|L|M|N>_<{'|'.join(columns)}>, got {key!r}",
            )
            continue
        if not is_number(value):
            problems.add(path, f"expected a finite number, got {value!r}")
            continue
        out[key] = float(value)  # type: ignore[arg-type]
    return out


_TOP_KEYS: Final = (
    "airframe",
    "constants",
    "timing",
    "trim",
    "derivatives",
    "control_derivatives",
    "actuators",
    "mixing",
    "process_noise",
    "sensors",
    "controller",
)


def _constants_timing_trim(data: Mapping[str, object], p: Problems) -> tuple[float, float, float, float, float]:
    """``[constants] g_mps2``, ``[timing] base_rate_hz`` and ``[trim]``: the same in both forms."""
    constants = _table(data, "constants", p)
    g = _number(constants, "constants", "g_mps2", p, positive=True)
    timing = _table(data, "timing", p)
    base_rate = _number(timing, "timing", "base_rate_hz", p, positive=True)
    trim = _table(data, "trim", p)
    _unknown_keys(trim, "trim", ("altitude_m", "heading_rad", "airspeed_mps"), p)
    alt = _number(trim, "trim", "altitude_m", p)
    heading = _number(trim, "trim", "heading_rad", p)
    airspeed = _number(trim, "trim", "airspeed_mps", p, nonnegative=True)
    return g, base_rate, alt, heading, airspeed


Floats = tuple[float, ...]


def _actuators(data: Mapping[str, object], p: Problems, *, expected: Sequence[str] | None = None,
               ) -> tuple[tuple[str, ...], Floats, Floats, Floats, Floats | None, Floats | None]:
    """``[actuators]``: names (``expected`` ones in order, or the file's own), trim and travel per actuator,
    each trim strictly inside its travel, and the optional ``floating_rad`` (the absolute position a
    floating actuator takes, within its travel; absent: its trim) and ``floating_effect`` (>= 0, needs
    ``floating_rad``; absent: 1 each): the same in both forms."""
    act = _table(data, "actuators", p)
    _unknown_keys(act, "actuators", ("names", "trim_rad", "min_rad", "max_rad", "floating_rad", "floating_effect"), p)
    names = _names(act, "actuators", "names", p, expected=expected)
    if expected is not None:
        names = tuple(expected)
    n_act = len(names)
    trim_rad = _vector(act, "actuators", "trim_rad", n_act, "one per actuator", p)
    min_rad = _vector(act, "actuators", "min_rad", n_act, "one per actuator", p)
    max_rad = _vector(act, "actuators", "max_rad", n_act, "one per actuator", p)
    for i, name in enumerate(names):
        lo, mid, hi = min_rad[i], trim_rad[i], max_rad[i]
        if all(math.isfinite(v) for v in (lo, mid, hi)) and not lo < mid < hi:
            p.add(f"actuators.{name}", f"expected min_rad < trim_rad < max_rad, got {lo} / {mid} / {hi}")
    floating_rad: Floats | None = None
    if "floating_rad" in act:
        floating_rad = _vector(act, "actuators", "floating_rad", n_act,
                               "one per actuator: its absolute position when floating", p)
        for i, name in enumerate(names):
            lo, off, hi = min_rad[i], floating_rad[i], max_rad[i]
            if all(math.isfinite(v) for v in (lo, off, hi)) and not lo <= off <= hi:
                p.add("actuators.floating_rad", f"expected {name}'s floating position within its travel "
                      f"[min_rad, max_rad] = [{lo}, {hi}], got {off}")
    floating_effect: Floats | None = None
    if "floating_effect" in act:
        floating_effect = _vector(act, "actuators", "floating_effect", n_act,
                                  "one per actuator: the floating position's effect over the linear model's",
                                  p, nonnegative=True)
        if floating_rad is None:
            p.add("actuators.floating_effect", "expected floating_rad beside it (the position it scales)")
    return names, trim_rad, min_rad, max_rad, floating_rad, floating_effect


def parse_vehicle(data: Mapping[str, object], *, source: str) -> VehicleSpec:
    """Validate a vehicle mapping (the parsed TOML) into a :class:`VehicleSpec`.

    Raises :class:`ConfigError` listing every problem, each naming ``source``, the key and what was
    expected (shape, sign, name).
    """
    if "model" in data:
        return _parse_matrix_form(data, source=source)
    p = Problems(source)
    p.unknown_keys(data, "", _TOP_KEYS)
    g, base_rate, alt, heading, airspeed = _constants_timing_trim(data, p)

    derivatives = _derivatives(_table(data, "derivatives", p), "derivatives", _DYNAMIC_COLUMNS, p)
    control = _derivatives(_table(data, "control_derivatives", p), "control_derivatives", ACTUATORS, p)

    _, trim_rad, min_rad, max_rad, floating_rad, floating_effect = _actuators(data, p, expected=ACTUATORS)

    mix = _table(data, "mixing", p)
    _unknown_keys(mix, "mixing", ("primary", "matrix"), p)
    primary = _names(mix, "mixing", "primary", p)
    mixing = _parse_mixing(mix.get("matrix"), primary, p)

    noise = _table(data, "process_noise", p)
    _unknown_keys(noise, "process_noise", ("velocity_psd", "rate_psd", "attitude_psd"), p)
    vel = _vector(noise, "process_noise", "velocity_psd", 3, "u', v', w'", p, nonnegative=True)
    rate = _vector(noise, "process_noise", "rate_psd", 3, "p', q', r'", p, nonnegative=True)
    att = _attitude_psd(noise, p)

    sensors = _parse_sensors(_table(data, "sensors", p), base_rate, p)
    controller = _parse_controller(_table(data, "controller", p), p)
    p.raise_if_any()
    return VehicleSpec(
        source=source,
        g_mps2=g,
        base_rate_hz=base_rate,
        trim_altitude_m=alt,
        trim_heading_rad=heading,
        trim_airspeed_mps=airspeed,
        derivatives=derivatives,
        control_derivatives=control,
        actuator_trim_rad=trim_rad,
        actuator_min_rad=min_rad,
        actuator_max_rad=max_rad,
        actuator_floating_rad=floating_rad,
        actuator_floating_effect=floating_effect,
        primary=primary,
        mixing=mixing,
        velocity_psd=(vel[0], vel[1], vel[2]),
        rate_psd=(rate[0], rate[1], rate[2]),
        attitude_psd=(att[0], att[1], att[2]),
        sensors=sensors,
        controller=controller,
    )


def _parse_mixing(
    rows: object, primary: tuple[str, ...], p: Problems
) -> tuple[tuple[float, ...], ...]:
    """The mixing matrix: one row per actuator (contract order), one column per primary control."""
    n_act, n_pri = len(ACTUATORS), len(primary)
    expected = f"expected {n_act} rows (one per actuator) of {n_pri} numbers (one per primary)"
    if not isinstance(rows, list):
        p.add("mixing.matrix", f"{expected}, got {'nothing' if rows is None else type(rows).__name__}")
        return ()
    if len(rows) != n_act:
        p.add("mixing.matrix", f"{expected}, got {len(rows)} row{'' if len(rows) == 1 else 's'}")
        return ()
    ok = True
    for i, (row, actuator) in enumerate(zip(rows, ACTUATORS, strict=True)):
        if not isinstance(row, list) or len(row) != n_pri or not all(is_number(v) for v in row):
            got = f"{len(row)} entries {row!r}" if isinstance(row, list) else repr(row)
            p.add(
                f"mixing.matrix[{i}]",
                f"expected {n_pri} finite numbers (row of actuator {actuator!r}, one per primary control "
                f"{', '.join(primary)}), got {got}",
            )
            ok = False
    if not ok or not primary:
        return ()
    mixing = tuple(tuple(float(v) for v in r) for r in rows)
    for j, name in enumerate(primary):
        if all(r[j] == 0.0 for r in mixing):
            p.add(f"mixing.matrix[*][{j}]", f"primary control {name!r} reaches no actuator")
    return mixing


#: The accelerometer's channel sets a vehicle file may declare (HIGHRES_IMU carries them as xacc, yacc,
#: zacc): the Eagle-Eye's two, or with the optional specific force along body x.
ACCEL_CHANNEL_SETS: Final = (("ay", "az"), ("ax", "ay", "az"))


def _check_accel_channels(sensor: str, channels: tuple[str, ...], prefix: str, p: Problems) -> None:
    if sensor == "accel" and channels and channels not in ACCEL_CHANNEL_SETS:
        p.add(f"{prefix}.channels", "expected " + " or ".join(str(list(c)) for c in ACCEL_CHANNEL_SETS)
              + f" (HIGHRES_IMU xacc, yacc, zacc), got {list(channels)}")


def _parse_sensors(table: Mapping[str, object], base_rate_hz: float, p: Problems) -> tuple[SensorSpec, ...]:
    p.unknown_keys(table, "sensors", SENSOR_NAMES)
    out: list[SensorSpec] = []
    for name in SENSOR_NAMES:
        prefix = f"sensors.{name}"
        entry = table.get(name)
        if not isinstance(entry, Mapping):
            p.add(prefix, "expected a table for this sensor, it is missing")
            continue
        _unknown_keys(entry, prefix, ("rate_hz", "channels", "quantities", "sigma"), p)
        rate = _number(entry, prefix, "rate_hz", p, positive=True)
        if math.isfinite(rate) and math.isfinite(base_rate_hz) and rate > base_rate_hz:
            # The multirate rule: samples are taken at the exact times n / rate_hz (a rate need not divide
            # the base rate: 3 Hz air data on a 100 Hz base is fine), but the filter and the SITL handle at
            # most one sample of a sensor per base tick.
            p.add(
                f"{prefix}.rate_hz",
                f"expected a rate <= the base rate {base_rate_hz:g} Hz (timing.base_rate_hz; at most one "
                f"sample per base tick), got {rate:g}",
            )
        channels = _names(entry, prefix, "channels", p)
        _check_accel_channels(name, channels, prefix, p)
        quantities = _names(entry, prefix, "quantities", p)
        if len(quantities) != len(channels):
            p.add(f"{prefix}.quantities", f"expected {len(channels)} entries (one per channel), got {len(quantities)}")
        for q in quantities:
            if q not in QUANTITIES:
                p.add(f"{prefix}.quantities", f"unknown quantity {q!r}; expected one of {', '.join(QUANTITIES)}")
        sigma = _vector(entry, prefix, "sigma", len(channels), "noise sigma per channel", p, positive=True)
        out.append(SensorSpec(name, rate, channels, quantities, sigma))
    return tuple(out)


_MATRIX_TOP_KEYS: Final = (
    "airframe",
    "origin",
    "constants",
    "timing",
    "trim",
    "model",
    "actuators",
    "process_noise",
    "sensors",
    "controller",
)


def _matrix(
    table: Mapping[str, object], prefix: str, key: str, rows: int, columns: int, what: str, p: Problems
) -> tuple[tuple[float, ...], ...]:
    """A list of ``rows`` lists of ``columns`` finite numbers."""
    path = f"{prefix}.{key}"
    expected = f"expected {rows} rows of {columns} finite numbers ({what})"
    value = table.get(key)
    if not isinstance(value, list) or len(value) != rows:
        got = "nothing" if value is None else (f"{len(value)} rows" if isinstance(value, list) else repr(value))
        p.add(path, f"{expected}, got {got}")
        return ()
    out = []
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != columns or not all(is_number(v) for v in row):
            p.add(f"{path}[{i}]", f"{expected}, got {row!r}")
            return ()
        out.append(tuple(float(v) for v in row))
    return tuple(out)


def _parse_matrix_form(data: Mapping[str, object], *, source: str) -> VehicleSpec:
    """The matrix form of a vehicle file (a ``[model]`` table): explicit ``A``, ``B`` and per-sensor
    ``c0``, ``C``, ``D``, the file's own actuator names, and an optional ``[origin]`` record."""
    p = Problems(source)
    p.unknown_keys(data, "", _MATRIX_TOP_KEYS)
    g, base_rate, alt, heading, airspeed = _constants_timing_trim(data, p)

    origin: dict[str, str | float] = {}
    raw_origin = data.get("origin", {})
    if not isinstance(raw_origin, Mapping):
        p.add("origin", f"expected a table, got {type(raw_origin).__name__}")
    else:
        for key, value in raw_origin.items():
            if isinstance(value, str) or is_number(value):
                origin[str(key)] = value if isinstance(value, str) else float(value)
            else:
                p.add(f"origin.{key}", f"expected a string or a finite number, got {value!r}")

    names, trim_rad, min_rad, max_rad, floating_rad, floating_effect = _actuators(data, p)
    n_act = len(names)

    model = _table(data, "model", p)
    _unknown_keys(model, "model", ("states", "A", "B"), p)
    states = _names(model, "model", "states", p)
    if states[: len(STATES)] != STATES:
        p.add("model.states", f"expected {list(STATES)} first, then any disturbance states, got {list(states)}")
        states = STATES
    extra = len(states) - len(STATES)
    n = len(states)
    A = _matrix(model, "model", "A", n, n, "d(state)/d(state), one row per state", p)
    B = _matrix(model, "model", "B", n, n_act, "d(state)/d(actuator), one row per state", p)

    noise = _table(data, "process_noise", p)
    _unknown_keys(noise, "process_noise", ("velocity_psd", "rate_psd", "attitude_psd", "disturbance_psd"), p)
    vel = _vector(noise, "process_noise", "velocity_psd", 3, "u', v', w'", p, nonnegative=True)
    rate = _vector(noise, "process_noise", "rate_psd", 3, "p', q', r'", p, nonnegative=True)
    att = _attitude_psd(noise, p)
    disturbance: tuple[float, ...] = ()
    if extra:
        disturbance = _vector(noise, "process_noise", "disturbance_psd", extra,
                              f"one per disturbance state {', '.join(states[len(STATES):])}", p, nonnegative=True)

    sensors = _parse_matrix_sensors(_table(data, "sensors", p), base_rate, n_act, n, p)
    controller = _parse_controller(_table(data, "controller", p), p, names, states)
    p.raise_if_any()
    return VehicleSpec(
        source=source,
        g_mps2=g,
        base_rate_hz=base_rate,
        trim_altitude_m=alt,
        trim_heading_rad=heading,
        trim_airspeed_mps=airspeed,
        derivatives={},
        control_derivatives={},
        actuator_trim_rad=trim_rad,
        actuator_min_rad=min_rad,
        actuator_max_rad=max_rad,
        actuator_floating_rad=floating_rad,
        actuator_floating_effect=floating_effect,
        primary=names,
        mixing=tuple(tuple(1.0 if i == j else 0.0 for j in range(n_act)) for i in range(n_act)),
        velocity_psd=(vel[0], vel[1], vel[2]),
        rate_psd=(rate[0], rate[1], rate[2]),
        attitude_psd=(att[0], att[1], att[2]),
        sensors=sensors,
        controller=controller,
        actuator_names=names,
        matrices=MatrixModel(A, B),
        origin=origin,
        state_names=states,
        disturbance_psd=disturbance,
    )


def _parse_matrix_sensors(
    table: Mapping[str, object], base_rate_hz: float, n_act: int, n: int, p: Problems
) -> tuple[SensorSpec, ...]:
    p.unknown_keys(table, "sensors", SENSOR_NAMES)
    out: list[SensorSpec] = []
    for name in SENSOR_NAMES:
        prefix = f"sensors.{name}"
        entry = table.get(name)
        if not isinstance(entry, Mapping):
            p.add(prefix, "expected a table for this sensor, it is missing")
            continue
        _unknown_keys(entry, prefix, ("rate_hz", "channels", "sigma", "c0", "C", "D"), p)
        rate = _number(entry, prefix, "rate_hz", p, positive=True)
        if math.isfinite(rate) and math.isfinite(base_rate_hz) and rate > base_rate_hz:
            p.add(f"{prefix}.rate_hz", f"expected a rate <= the base rate {base_rate_hz:g} Hz, got {rate:g}")
        channels = _names(entry, prefix, "channels", p)
        _check_accel_channels(name, channels, prefix, p)
        k = len(channels)
        sigma = _vector(entry, prefix, "sigma", k, "noise sigma per channel", p, positive=True)
        c0 = _vector(entry, prefix, "c0", k, "trim reading per channel", p)
        C = _matrix(entry, prefix, "C", k, n, "one row per channel, one column per state", p)
        D = _matrix(entry, prefix, "D", k, n_act, "one row per channel, one column per actuator", p)
        out.append(SensorSpec(name, rate, channels, (), sigma, rows=(c0, C, D)))
    return tuple(out)


def _parse_controller(
    table: Mapping[str, object], p: Problems, actuators: Sequence[str] = ACTUATORS, known: Sequence[str] = STATES
) -> ControllerSpec:
    prefix = "controller"
    _unknown_keys(
        table, prefix, ("states", "state_weights", "integral_weight", "actuator_weights", "climb_ramp_s"), p
    )
    states = _names(table, prefix, "states", p)
    for s in states:
        if s not in known:
            p.add(f"{prefix}.states", f"unknown state {s!r}; expected names from {', '.join(known)}")
    if "h" in states:
        p.add(f"{prefix}.states", "h must not be a controller state: the climb-rate integrator stands in for it")
    if states and "w" not in states:
        p.add(f"{prefix}.states", f"expected 'w' among the controller states (climb-rate control), got {list(states)}")
    q = _vector(table, prefix, "state_weights", len(states), "one per controller state", p, positive=True)
    qi = _number(table, prefix, "integral_weight", p, positive=True)
    r = _vector(table, prefix, "actuator_weights", len(actuators), "one per actuator", p, positive=True)
    ramp = _number(table, prefix, "climb_ramp_s", p, nonnegative=True)
    return ControllerSpec(states, q, qi, r, ramp)

