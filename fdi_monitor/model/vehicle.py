"""The vehicle model: named derivatives in, state-space matrices out.

``config/eagle_eye.toml`` holds the model as data (stability and control derivatives, trims, sensor
definitions, noise); :func:`parse_vehicle` validates that mapping into a :class:`VehicleSpec` and
:func:`assemble` turns a spec into a :class:`VehicleModel`: the continuous ``A, B``, their zero-order-hold
discretisation at the base rate, the discrete process noise (Van Loan), and for every sensor the affine
measurement model ``z = c0 + C x + D u + v``.

The state is fixed by the physics the code adds (kinematics and gravity of a hover trim with zero
attitude): ``u v w p q r phi theta psi h``. Everything the aircraft contributes comes from the file.

A second form of the file carries the model as explicit matrices (a ``[model]`` table with ``A`` and
``B``, and ``c0``, ``C``, ``D`` per sensor instead of ``quantities``), for a model that was generated
rather than written by hand (``fdi-monitor model jsbsim``: a cruise trim, whose kinematics are not the
hover's). Its actuators are the file's own (``[actuators] names``); its states are the same ten names.
Both forms are read by :func:`parse_vehicle` and assembled by :func:`assemble`; the derivative form's
code path is unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Final

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from fdi_monitor.errors import ConfigError

FloatArray = NDArray[np.float64]

STATES: Final = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "h")
ACTUATORS: Final = ("coll_L", "coll_R", "lon_L", "lon_R", "flap_L", "flap_R", "elev")
SENSOR_NAMES: Final = ("gyro", "accel", "ahrs", "gps", "air_data")
_IX: Final = {s: i for i, s in enumerate(STATES)}
# Derivative prefix -> the state whose derivative it is (X, Y, Z forces; L, M, N moments).
_ROW_OF_PREFIX: Final = {"X": "u", "Y": "v", "Z": "w", "L": "p", "M": "q", "N": "r"}
_DYNAMIC_COLUMNS: Final = ("u", "v", "w", "p", "q", "r")
QUANTITIES: Final = (
    *STATES,
    "specific_force_y",
    "specific_force_z",
    "velocity_north",
    "velocity_east",
    "climb_rate",
    "airspeed",
)


# --------------------------------------------------------------------------------------------------
# Validated file contents


@dataclass(frozen=True)
class SensorSpec:
    """One sensor as the file defines it."""

    name: str
    rate_hz: float
    channels: tuple[str, ...]
    quantities: tuple[str, ...]
    sigma: tuple[float, ...]
    #: explicit affine model ``(c0, C, D)`` (matrix form of the file); ``None``: built from ``quantities``
    rows: tuple[tuple[float, ...], tuple[tuple[float, ...], ...], tuple[tuple[float, ...], ...]] | None = None


@dataclass(frozen=True)
class MatrixModel:
    """The ``[model]`` table of the matrix form: continuous ``A`` (n x n) and ``B`` (n x m), as given."""

    A: tuple[tuple[float, ...], ...]
    B: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class ControllerSpec:
    """Weights of the built-in LQR (Bryson's rule), with integral action on climb-rate error."""

    states: tuple[str, ...]
    state_weights: tuple[float, ...]
    integral_weight: float
    actuator_weights: tuple[float, ...]
    climb_ramp_s: float


@dataclass(frozen=True)
class VehicleSpec:
    """The validated content of a vehicle file; :func:`assemble` makes the matrices."""

    source: str
    g_mps2: float
    base_rate_hz: float
    trim_altitude_m: float
    trim_heading_rad: float
    trim_airspeed_mps: float
    derivatives: Mapping[str, float]
    control_derivatives: Mapping[str, float]
    actuator_trim_rad: tuple[float, ...]
    actuator_min_rad: tuple[float, ...]
    actuator_max_rad: tuple[float, ...]
    primary: tuple[str, ...]
    mixing: tuple[tuple[float, ...], ...]
    velocity_psd: tuple[float, float, float]
    rate_psd: tuple[float, float, float]
    sensors: tuple[SensorSpec, ...]
    controller: ControllerSpec
    actuator_names: tuple[str, ...] = ACTUATORS
    #: the matrix form's ``A`` and ``B`` (``None``: the derivative form)
    matrices: MatrixModel | None = None
    #: where a generated file came from (``[origin]``: generator, aircraft, trim condition, versions)
    origin: Mapping[str, str | float] = field(default_factory=dict)
    #: the model's states: :data:`STATES`, then (matrix form) any disturbance states (e.g. wind)
    state_names: tuple[str, ...] = STATES
    #: white-noise PSD driving each disturbance state (after the ten :data:`STATES`)
    disturbance_psd: tuple[float, ...] = ()

    def scattered(self, rng: np.random.Generator, relative_sigma: float) -> VehicleSpec:
        """A copy whose stability and control derivatives are each multiplied by ``1 + s N(0, 1)``.

        Used to make the simulated plant differ from the model the monitor runs (scenario
        ``plant.derivative_scatter``). Kinematics and gravity are physics and are not scattered.
        """
        if relative_sigma == 0.0:
            return self
        if self.matrices is not None:
            # the dynamic rows (u..r) of A and every entry of B; kinematics rows are physics
            dynamic = {_IX[s] for s in _DYNAMIC_COLUMNS}
            A = tuple(
                tuple(v * (1.0 + relative_sigma * float(rng.standard_normal())) if i in dynamic else v for v in row)
                for i, row in enumerate(self.matrices.A)
            )
            B = tuple(
                tuple(v * (1.0 + relative_sigma * float(rng.standard_normal())) for v in row) for row in self.matrices.B
            )
            return replace(self, matrices=MatrixModel(A, B))

        def scatter(values: Mapping[str, float]) -> dict[str, float]:
            return {k: v * (1.0 + relative_sigma * float(rng.standard_normal())) for k, v in values.items()}

        return replace(
            self,
            derivatives=scatter(self.derivatives),
            control_derivatives=scatter(self.control_derivatives),
        )


# --------------------------------------------------------------------------------------------------
# Assembled model


@dataclass(frozen=True)
class SensorModel:
    """Affine measurement model of one sensor: ``z = c0 + C x + D u + v``, ``v ~ N(0, diag(sigma^2))``."""

    name: str
    index: int
    rate_hz: float
    channels: tuple[str, ...]
    c0: FloatArray
    C: FloatArray
    D: FloatArray
    sigma: FloatArray

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def R(self) -> FloatArray:
        return np.diag(self.sigma**2)

    @property
    def size(self) -> int:
        return len(self.channels)

    def predict(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """Noise-free reading for state perturbation ``x`` and actuator perturbation ``u``."""
        out: FloatArray = self.c0 + self.C @ x + self.D @ u
        return out


@dataclass(frozen=True)
class ActuatorRanges:
    """Actuator trims and travel limits (absolute, rad) and the [-1, 1] normalisation over them."""

    names: tuple[str, ...]
    trim_rad: FloatArray
    min_rad: FloatArray
    max_rad: FloatArray

    @property
    def low(self) -> FloatArray:
        """Lowest perturbation from trim each actuator can reach."""
        out: FloatArray = self.min_rad - self.trim_rad
        return out

    @property
    def high(self) -> FloatArray:
        out: FloatArray = self.max_rad - self.trim_rad
        return out

    def clip(self, delta_rad: FloatArray) -> FloatArray:
        """Saturate a perturbation command at the travel limits."""
        out: FloatArray = np.clip(delta_rad, self.low, self.high)
        return out

    def normalise(self, delta_rad: FloatArray) -> FloatArray:
        """Perturbation from trim (rad) -> normalised command in [-1, 1] over [min, max]."""
        absolute = self.trim_rad + delta_rad
        out: FloatArray = 2.0 * (absolute - self.min_rad) / (self.max_rad - self.min_rad) - 1.0
        return out

    def denormalise(self, command: FloatArray) -> FloatArray:
        """Normalised command in [-1, 1] -> perturbation from trim (rad)."""
        absolute = self.min_rad + (np.asarray(command, dtype=float) + 1.0) * 0.5 * (self.max_rad - self.min_rad)
        out: FloatArray = absolute - self.trim_rad
        return out


@dataclass(frozen=True)
class VehicleModel:
    """The assembled linear hover model (continuous and discrete) with its sensors."""

    spec: VehicleSpec
    states: tuple[str, ...]
    actuators: ActuatorRanges
    A: FloatArray
    B: FloatArray
    dt_s: float
    Ad: FloatArray
    Bd: FloatArray
    Qc: FloatArray
    Qd: FloatArray
    sensors: tuple[SensorModel, ...]
    mixing: FloatArray
    _by_name: Mapping[str, SensorModel] = field(repr=False)

    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def n_actuators(self) -> int:
        return len(self.actuators.names)

    @property
    def source(self) -> str:
        return self.spec.source

    def sensor(self, name: str) -> SensorModel:
        try:
            return self._by_name[name]
        except KeyError:
            raise ConfigError(
                f"{self.source}: unknown sensor {name!r}; the model has {', '.join(self._by_name)}"
            ) from None

    def state_index(self, name: str) -> int:
        return self.states.index(name)

    def sensor_channels(self) -> dict[str, tuple[str, ...]]:
        """Sensor name -> its channel names (what the scenario loader validates against)."""
        return {s.name: s.channels for s in self.sensors}

    def hover_eigenvalues(self) -> NDArray[np.complex128]:
        """Open-loop eigenvalues of the continuous hover model, sorted by real part."""
        ev = np.linalg.eigvals(self.A)
        return np.asarray(ev[np.argsort(ev.real)], dtype=np.complex128)


# --------------------------------------------------------------------------------------------------
# Parsing


class _Problems:
    """Collects every problem of a file so one error reports them all and nothing is half-loaded."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.items: list[str] = []

    def add(self, key: str, message: str) -> None:
        self.items.append(f"{self.source}: {key}: {message}")

    def raise_if_any(self) -> None:
        if self.items:
            raise ConfigError("\n".join(self.items))


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _table(data: Mapping[str, object], key: str, problems: _Problems) -> Mapping[str, object]:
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
    problems: _Problems,
    *,
    positive: bool = False,
    nonnegative: bool = False,
) -> float:
    path = f"{prefix}.{key}"
    if key not in table:
        problems.add(path, "expected a number, it is missing")
        return math.nan
    value = table[key]
    if not _is_number(value):
        problems.add(path, f"expected a finite number, got {value!r}")
        return math.nan
    number = float(value)  # type: ignore[arg-type]
    if positive and number <= 0.0:
        problems.add(path, f"expected a number > 0, got {number}")
    if nonnegative and number < 0.0:
        problems.add(path, f"expected a number >= 0, got {number}")
    return number


def _vector(
    table: Mapping[str, object],
    prefix: str,
    key: str,
    length: int,
    what: str,
    problems: _Problems,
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
    if not all(_is_number(v) for v in value):
        problems.add(path, f"{expected}, got non-numeric or non-finite entries {value!r}")
        return (math.nan,) * length
    numbers = tuple(float(v) for v in value)
    if positive and numbers and min(numbers) <= 0.0:
        problems.add(path, f"expected every entry > 0, got {list(numbers)}")
    if nonnegative and numbers and min(numbers) < 0.0:
        problems.add(path, f"expected every entry >= 0, got {list(numbers)}")
    return numbers


def _names(
    table: Mapping[str, object], prefix: str, key: str, problems: _Problems, *, expected: Sequence[str] | None = None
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


def _unknown_keys(table: Mapping[str, object], prefix: str, allowed: Sequence[str], problems: _Problems) -> None:
    for key in table:
        if key not in allowed:
            where = f"{prefix}.{key}" if prefix else key
            problems.add(where, f"unknown key; expected one of {', '.join(allowed)}")


def _derivatives(
    table: Mapping[str, object], prefix: str, columns: Sequence[str], problems: _Problems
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
        if not _is_number(value):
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


def parse_vehicle(data: Mapping[str, object], *, source: str) -> VehicleSpec:
    """Validate a vehicle mapping (the parsed TOML) into a :class:`VehicleSpec`.

    Raises :class:`ConfigError` listing every problem, each naming ``source``, the key and what was
    expected (shape, sign, name).
    """
    if "model" in data:
        return _parse_matrix_form(data, source=source)
    p = _Problems(source)
    _unknown_keys(data, "", _TOP_KEYS, p)
    n_act = len(ACTUATORS)

    constants = _table(data, "constants", p)
    g = _number(constants, "constants", "g_mps2", p, positive=True)
    timing = _table(data, "timing", p)
    base_rate = _number(timing, "timing", "base_rate_hz", p, positive=True)
    trim = _table(data, "trim", p)
    _unknown_keys(trim, "trim", ("altitude_m", "heading_rad", "airspeed_mps"), p)
    alt = _number(trim, "trim", "altitude_m", p)
    heading = _number(trim, "trim", "heading_rad", p)
    airspeed = _number(trim, "trim", "airspeed_mps", p, nonnegative=True)

    derivatives = _derivatives(_table(data, "derivatives", p), "derivatives", _DYNAMIC_COLUMNS, p)
    control = _derivatives(_table(data, "control_derivatives", p), "control_derivatives", ACTUATORS, p)

    act = _table(data, "actuators", p)
    _unknown_keys(act, "actuators", ("names", "trim_rad", "min_rad", "max_rad"), p)
    _names(act, "actuators", "names", p, expected=ACTUATORS)
    trim_rad = _vector(act, "actuators", "trim_rad", n_act, "one per actuator", p)
    min_rad = _vector(act, "actuators", "min_rad", n_act, "one per actuator", p)
    max_rad = _vector(act, "actuators", "max_rad", n_act, "one per actuator", p)
    for i, name in enumerate(ACTUATORS):
        lo, mid, hi = min_rad[i], trim_rad[i], max_rad[i]
        if all(math.isfinite(v) for v in (lo, mid, hi)) and not lo < mid < hi:
            p.add(f"actuators.{name}", f"expected min_rad < trim_rad < max_rad, got {lo} / {mid} / {hi}")

    mix = _table(data, "mixing", p)
    _unknown_keys(mix, "mixing", ("primary", "matrix"), p)
    primary = _names(mix, "mixing", "primary", p)
    mixing = _parse_mixing(mix.get("matrix"), primary, p)

    noise = _table(data, "process_noise", p)
    _unknown_keys(noise, "process_noise", ("velocity_psd", "rate_psd"), p)
    vel = _vector(noise, "process_noise", "velocity_psd", 3, "u', v', w'", p, nonnegative=True)
    rate = _vector(noise, "process_noise", "rate_psd", 3, "p', q', r'", p, nonnegative=True)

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
        primary=primary,
        mixing=mixing,
        velocity_psd=(vel[0], vel[1], vel[2]),
        rate_psd=(rate[0], rate[1], rate[2]),
        sensors=sensors,
        controller=controller,
    )


def _parse_mixing(
    rows: object, primary: tuple[str, ...], p: _Problems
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
        if not isinstance(row, list) or len(row) != n_pri or not all(_is_number(v) for v in row):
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


def _parse_sensors(table: Mapping[str, object], base_rate_hz: float, p: _Problems) -> tuple[SensorSpec, ...]:
    _unknown_keys(table, "sensors", SENSOR_NAMES, p)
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
    table: Mapping[str, object], prefix: str, key: str, rows: int, columns: int, what: str, p: _Problems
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
        if not isinstance(row, list) or len(row) != columns or not all(_is_number(v) for v in row):
            p.add(f"{path}[{i}]", f"{expected}, got {row!r}")
            return ()
        out.append(tuple(float(v) for v in row))
    return tuple(out)


def _parse_matrix_form(data: Mapping[str, object], *, source: str) -> VehicleSpec:
    """The matrix form of a vehicle file (a ``[model]`` table): explicit ``A``, ``B`` and per-sensor
    ``c0``, ``C``, ``D``, the file's own actuator names, and an optional ``[origin]`` record."""
    p = _Problems(source)
    _unknown_keys(data, "", _MATRIX_TOP_KEYS, p)
    constants = _table(data, "constants", p)
    g = _number(constants, "constants", "g_mps2", p, positive=True)
    timing = _table(data, "timing", p)
    base_rate = _number(timing, "timing", "base_rate_hz", p, positive=True)
    trim = _table(data, "trim", p)
    _unknown_keys(trim, "trim", ("altitude_m", "heading_rad", "airspeed_mps"), p)
    alt = _number(trim, "trim", "altitude_m", p)
    heading = _number(trim, "trim", "heading_rad", p)
    airspeed = _number(trim, "trim", "airspeed_mps", p, nonnegative=True)

    origin: dict[str, str | float] = {}
    raw_origin = data.get("origin", {})
    if not isinstance(raw_origin, Mapping):
        p.add("origin", f"expected a table, got {type(raw_origin).__name__}")
    else:
        for key, value in raw_origin.items():
            if isinstance(value, str) or _is_number(value):
                origin[str(key)] = value if isinstance(value, str) else float(value)
            else:
                p.add(f"origin.{key}", f"expected a string or a finite number, got {value!r}")

    act = _table(data, "actuators", p)
    _unknown_keys(act, "actuators", ("names", "trim_rad", "min_rad", "max_rad"), p)
    names = _names(act, "actuators", "names", p)
    n_act = len(names)
    trim_rad = _vector(act, "actuators", "trim_rad", n_act, "one per actuator", p)
    min_rad = _vector(act, "actuators", "min_rad", n_act, "one per actuator", p)
    max_rad = _vector(act, "actuators", "max_rad", n_act, "one per actuator", p)
    for i, name in enumerate(names):
        lo, mid, hi = min_rad[i], trim_rad[i], max_rad[i]
        if all(math.isfinite(v) for v in (lo, mid, hi)) and not lo < mid < hi:
            p.add(f"actuators.{name}", f"expected min_rad < trim_rad < max_rad, got {lo} / {mid} / {hi}")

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
    _unknown_keys(noise, "process_noise", ("velocity_psd", "rate_psd", "disturbance_psd"), p)
    vel = _vector(noise, "process_noise", "velocity_psd", 3, "u', v', w'", p, nonnegative=True)
    rate = _vector(noise, "process_noise", "rate_psd", 3, "p', q', r'", p, nonnegative=True)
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
        primary=names,
        mixing=tuple(tuple(1.0 if i == j else 0.0 for j in range(n_act)) for i in range(n_act)),
        velocity_psd=(vel[0], vel[1], vel[2]),
        rate_psd=(rate[0], rate[1], rate[2]),
        sensors=sensors,
        controller=controller,
        actuator_names=names,
        matrices=MatrixModel(A, B),
        origin=origin,
        state_names=states,
        disturbance_psd=disturbance,
    )


def _parse_matrix_sensors(
    table: Mapping[str, object], base_rate_hz: float, n_act: int, n: int, p: _Problems
) -> tuple[SensorSpec, ...]:
    _unknown_keys(table, "sensors", SENSOR_NAMES, p)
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
        k = len(channels)
        sigma = _vector(entry, prefix, "sigma", k, "noise sigma per channel", p, positive=True)
        c0 = _vector(entry, prefix, "c0", k, "trim reading per channel", p)
        C = _matrix(entry, prefix, "C", k, n, "one row per channel, one column per state", p)
        D = _matrix(entry, prefix, "D", k, n_act, "one row per channel, one column per actuator", p)
        out.append(SensorSpec(name, rate, channels, (), sigma, rows=(c0, C, D)))
    return tuple(out)


def _parse_controller(
    table: Mapping[str, object], p: _Problems, actuators: Sequence[str] = ACTUATORS, known: Sequence[str] = STATES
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


# --------------------------------------------------------------------------------------------------
# Assembly


def continuous_matrices(spec: VehicleSpec) -> tuple[FloatArray, FloatArray]:
    """Continuous hover ``A`` (10 x 10) and ``B`` (10 x 7).

    Kinematics linearised about zero attitude: ``phi' = p``, ``theta' = q``, ``psi' = r``,
    ``h' = -w``; gravity: ``u' = ... - g theta``, ``v' = ... + g phi``. The aircraft's derivatives add
    the rest.
    """
    n = len(STATES)
    A = np.zeros((n, n))
    A[_IX["phi"], _IX["p"]] = 1.0
    A[_IX["theta"], _IX["q"]] = 1.0
    A[_IX["psi"], _IX["r"]] = 1.0
    A[_IX["h"], _IX["w"]] = -1.0
    A[_IX["u"], _IX["theta"]] = -spec.g_mps2
    A[_IX["v"], _IX["phi"]] = spec.g_mps2
    for key, value in spec.derivatives.items():
        head, _, column = key.partition("_")
        A[_IX[_ROW_OF_PREFIX[head]], _IX[column]] += value
    B = np.zeros((n, len(ACTUATORS)))
    for key, value in spec.control_derivatives.items():
        head, _, column = key.partition("_")
        B[_IX[_ROW_OF_PREFIX[head]], ACTUATORS.index(column)] += value
    return A, B


def _quantity_rows(
    quantity: str, spec: VehicleSpec, A: FloatArray, B: FloatArray
) -> tuple[float, FloatArray, FloatArray]:
    """Trim value, C row and D row of one measured quantity."""
    n, m = B.shape
    c = np.zeros(n)
    d = np.zeros(m)
    c0 = 0.0
    if quantity in _IX:
        c[_IX[quantity]] = 1.0
        c0 = {"psi": spec.trim_heading_rad, "h": spec.trim_altitude_m}.get(quantity, 0.0)
    elif quantity in ("specific_force_y", "specific_force_z"):
        # Specific force = body acceleration - gravity. Linearised at hover: the v', w' rows of the
        # dynamics without their gravity terms; the trim value of the z axis is -g (1 g "up").
        row = _IX["v"] if quantity.endswith("y") else _IX["w"]
        c = A[row].copy()
        if row == _IX["v"]:
            c[_IX["phi"]] -= spec.g_mps2
        d = B[row].copy()
        c0 = -spec.g_mps2 if row == _IX["w"] else 0.0
    elif quantity in ("velocity_north", "velocity_east"):
        cos_h, sin_h = math.cos(spec.trim_heading_rad), math.sin(spec.trim_heading_rad)
        if quantity == "velocity_north":
            c[_IX["u"]], c[_IX["v"]] = cos_h, -sin_h
        else:
            c[_IX["u"]], c[_IX["v"]] = sin_h, cos_h
    elif quantity == "climb_rate":
        c[_IX["w"]] = -1.0
    elif quantity == "airspeed":
        c[_IX["u"]] = 1.0
        c0 = spec.trim_airspeed_mps
    return c0, c, d


def discretise(A: FloatArray, B: FloatArray, Qc: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation of ``(A, B)`` and Van Loan's discrete process noise.

    ``Ad = e^{A dt}``, ``Bd = int_0^dt e^{A s} ds B``; ``Qd = int_0^dt e^{A s} Qc e^{A' s} ds`` from the
    block exponential of ``[[-A, Qc], [0, A']] dt`` (Van Loan 1978).
    """
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = A
    block[:n, n:] = B
    e = scipy.linalg.expm(block * dt_s)
    Ad, Bd = e[:n, :n], e[:n, n:]
    van_loan = np.zeros((2 * n, 2 * n))
    van_loan[:n, :n] = -A
    van_loan[:n, n:] = Qc
    van_loan[n:, n:] = A.T
    f = scipy.linalg.expm(van_loan * dt_s)
    Qd = Ad @ f[:n, n:]
    Qd = 0.5 * (Qd + Qd.T)
    return Ad, Bd, Qd


def assemble(spec: VehicleSpec) -> VehicleModel:
    """Build the :class:`VehicleModel` (matrices, discretisation, sensors) from a validated spec."""
    if spec.matrices is not None:
        return _assemble_matrix_form(spec, spec.matrices)
    A, B = continuous_matrices(spec)
    n = len(STATES)
    dt_s = 1.0 / spec.base_rate_hz
    Qc = np.zeros((n, n))
    for i, s in enumerate(("u", "v", "w")):
        Qc[_IX[s], _IX[s]] = spec.velocity_psd[i]
    for i, s in enumerate(("p", "q", "r")):
        Qc[_IX[s], _IX[s]] = spec.rate_psd[i]
    Ad, Bd, Qd = discretise(A, B, Qc, dt_s)
    sensors = []
    for index, sensor in enumerate(spec.sensors):
        rows = [_quantity_rows(q, spec, A, B) for q in sensor.quantities]
        sensors.append(
            SensorModel(
                name=sensor.name,
                index=index,
                rate_hz=sensor.rate_hz,
                channels=sensor.channels,
                c0=np.array([r[0] for r in rows]),
                C=np.array([r[1] for r in rows]),
                D=np.array([r[2] for r in rows]),
                sigma=np.array(sensor.sigma),
            )
        )
    actuators = ActuatorRanges(
        names=ACTUATORS,
        trim_rad=np.array(spec.actuator_trim_rad),
        min_rad=np.array(spec.actuator_min_rad),
        max_rad=np.array(spec.actuator_max_rad),
    )
    return VehicleModel(
        spec=spec,
        states=STATES,
        actuators=actuators,
        A=A,
        B=B,
        dt_s=dt_s,
        Ad=Ad,
        Bd=Bd,
        Qc=Qc,
        Qd=Qd,
        sensors=tuple(sensors),
        mixing=np.array(spec.mixing),
        _by_name={s.name: s for s in sensors},
    )


def _assemble_matrix_form(spec: VehicleSpec, matrices: MatrixModel) -> VehicleModel:
    """:func:`assemble` for the matrix form: the file's ``A``, ``B`` and sensor rows as given."""
    n = len(spec.state_names)
    A = np.array(matrices.A, dtype=float)
    B = np.array(matrices.B, dtype=float).reshape(n, len(spec.actuator_names))
    Qc = np.zeros((n, n))
    for i, s in enumerate(("u", "v", "w")):
        Qc[_IX[s], _IX[s]] = spec.velocity_psd[i]
    for i, s in enumerate(("p", "q", "r")):
        Qc[_IX[s], _IX[s]] = spec.rate_psd[i]
    for i, psd in enumerate(spec.disturbance_psd):
        Qc[len(STATES) + i, len(STATES) + i] = psd
    dt_s = 1.0 / spec.base_rate_hz
    Ad, Bd, Qd = discretise(A, B, Qc, dt_s)
    sensors = []
    for index, sensor in enumerate(spec.sensors):
        if sensor.rows is None:
            raise ConfigError(f"{spec.source}: sensors.{sensor.name}: expected c0, C and D (matrix form)")
        c0, C, D = sensor.rows
        sensors.append(
            SensorModel(
                name=sensor.name,
                index=index,
                rate_hz=sensor.rate_hz,
                channels=sensor.channels,
                c0=np.array(c0, dtype=float),
                C=np.array(C, dtype=float).reshape(len(sensor.channels), n),
                D=np.array(D, dtype=float).reshape(len(sensor.channels), len(spec.actuator_names)),
                sigma=np.array(sensor.sigma),
            )
        )
    actuators = ActuatorRanges(
        names=spec.actuator_names,
        trim_rad=np.array(spec.actuator_trim_rad),
        min_rad=np.array(spec.actuator_min_rad),
        max_rad=np.array(spec.actuator_max_rad),
    )
    return VehicleModel(
        spec=spec,
        states=spec.state_names,
        actuators=actuators,
        A=A,
        B=B,
        dt_s=dt_s,
        Ad=Ad,
        Bd=Bd,
        Qc=Qc,
        Qd=Qd,
        sensors=tuple(sensors),
        mixing=np.array(spec.mixing),
        _by_name={s.name: s for s in sensors},
    )


# --------------------------------------------------------------------------------------------------
# Model checks (on the assembled matrices)

#: A mode counts as "needs stabilising" when its real part is at least this (marginal modes, such as the
#: heading and altitude integrators at 0, included).
_MARGINAL_REAL: Final = -1e-9
#: Relative tolerance of the PBH rank test (smallest singular value over the largest).
_PBH_RTOL: Final = 1e-9


def uncontrollable_unstable_modes(A: FloatArray, B: FloatArray) -> list[complex]:
    """The eigenvalues of ``A`` with real part >= 0 that ``B`` cannot move (PBH test).

    ``(A, B)`` is stabilisable exactly when this is empty: every mode that does not decay by itself has
    ``rank [A - lambda I, B] = n``.
    """
    n = A.shape[0]
    bad: list[complex] = []
    for lam in np.linalg.eigvals(A):
        if lam.real < _MARGINAL_REAL:
            continue
        s = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
        if s[-1] <= _PBH_RTOL * max(1.0, float(s[0])):
            bad.append(complex(lam))
    return bad


def _describe_modes(
    A: FloatArray, B: FloatArray, modes: Sequence[complex], names: Sequence[str] = STATES
) -> str:
    """``+0.090 +- 0.535j 1/s (uncontrollable direction mostly p, phi)`` per distinct mode (a conjugate
    pair or a repeated eigenvalue once). The direction is the left null space of ``[A - lambda I, B]``:
    the combination of state equations no actuator acts on, which says where derivatives are missing."""
    n = A.shape[0]
    seen: list[complex] = []
    parts: list[str] = []
    for lam in modes:
        if any(abs(lam - m) < 1e-6 or abs(lam - m.conjugate()) < 1e-6 for m in seen):
            continue
        seen.append(lam)
        u, sv, _ = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]))
        null = u[:, sv <= _PBH_RTOL * max(1.0, float(sv[0]))]
        weight = np.sqrt(np.sum(np.abs(null) ** 2, axis=1)) if null.size else np.ones(n)
        states = [names[i] for i in np.argsort(-weight) if weight[i] >= 0.3 * weight.max()]
        value = f"{lam.real:+.3f} +- {abs(lam.imag):.3f}j" if abs(lam.imag) > 1e-9 else f"{lam.real:+.3f}"
        parts.append(f"{value} 1/s (uncontrollable direction mostly {', '.join(states)})")
    return "; ".join(parts)


def check_stabilisable(model: VehicleModel) -> None:
    """Raise :class:`ConfigError` unless the continuous ``(A, B)`` is stabilisable, and stays so with any
    one actuator floating (its column of ``B`` zeroed: the MM-FTC needs a stabilising controller for
    each of those hypotheses, docs/files.md "Vehicle file").

    The message names the file, the item (``control_derivatives``), the hypothesis and each mode no
    actuator reaches; a nominal model that fails is reported once, not once per actuator.
    """
    problems = _Problems(model.source)
    item = "model.B" if model.spec.matrices is not None else "control_derivatives"
    nominal = uncontrollable_unstable_modes(model.A, model.B)
    if nominal:
        problems.add(
            item,
            "(A, B) is not stabilisable: no actuator reaches the unstable or marginal mode(s) "
            f"{_describe_modes(model.A, model.B, nominal, model.states)}",
        )
    else:
        for j, name in enumerate(model.actuators.names):
            B = model.B.copy()
            B[:, j] = 0.0
            modes = uncontrollable_unstable_modes(model.A, B)
            if modes:
                problems.add(
                    item,
                    f"(A, B) with actuator {name!r} floating (its column of B zeroed) is not stabilisable: "
                    f"the other actuators do not reach the unstable or marginal mode(s) "
                    f"{_describe_modes(model.A, B, modes, model.states)}; the MM-FTC needs a stabilising "
                    "controller for every single floating actuator",
                )
    problems.raise_if_any()
