"""The vehicle model: named derivatives in, state-space matrices out.

``config/eagle_eye.toml`` holds the model as data (stability and control derivatives, trims, sensor
definitions, noise); :func:`fdi_monitor.model.vehicle_file.parse_vehicle` validates that mapping into a
:class:`VehicleSpec` and :func:`assemble` turns a spec into a :class:`VehicleModel`: the continuous
``A, B``, their zero-order-hold
discretisation at the base rate, the discrete process noise (Van Loan), and for every sensor the affine
measurement model ``z = c0 + C x + D u + v``.

The state is fixed by the physics the code adds (kinematics and gravity of a hover trim with zero
attitude): ``u v w p q r phi theta psi h``. Everything the aircraft contributes comes from the file.

A second form of the file carries the model as explicit matrices (a ``[model]`` table with ``A`` and
``B``, and ``c0``, ``C``, ``D`` per sensor instead of ``quantities``), for a model that was generated
rather than written by hand (``fdi-monitor model jsbsim``: a cruise trim, whose kinematics are not the
hover's). Its actuators are the file's own (``[actuators] names``); its states are the same ten names.
Both forms are read by :func:`fdi_monitor.model.vehicle_file.parse_vehicle` and assembled by
:func:`assemble`; whether the result can be flown is :mod:`fdi_monitor.model.stability`'s check.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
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
    #: ``[process_noise] attitude_psd``: white noise on ``phi' theta' psi'`` (the Euler kinematics'
    #: linearisation error away from the trim attitude; zero: the kinematics are exact, as the hover's)
    attitude_psd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: ``[actuators] floating_rad``: the absolute position each actuator takes when it fails floating
    #: (a JSBSim aircraft: zero deflection, throttle 0 = engine out); ``None``: its trim (no
    #: perturbation, the paper's zero-moment model, as the Eagle-Eye's)
    actuator_floating_rad: tuple[float, ...] | None = None
    #: ``[actuators] floating_effect``: the floating position's measured effect over the linear model's
    #: (secant over tangent; ``None``: 1 each)
    actuator_floating_effect: tuple[float, ...] | None = None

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
    #: absolute position of each actuator when it fails floating (``None``: its trim)
    floating_rad: FloatArray | None = None
    #: the floating position's effect over the linear model's, per actuator (``None``: 1)
    floating_effect: FloatArray | None = None

    @property
    def floating_delta(self) -> FloatArray:
        """The perturbation from trim the linear model is fed for each actuator failed floating:
        ``floating_effect * (floating_rad - trim_rad)`` (zero without ``floating_rad``: floating = no
        perturbation = the column of B zeroed). A floating hypothesis's affine term is
        ``B_j floating_delta_j`` (:mod:`fdi_monitor.fdi.hypotheses`)."""
        if self.floating_rad is None:
            return np.zeros_like(self.trim_rad)
        effect = np.ones_like(self.trim_rad) if self.floating_effect is None else self.floating_effect
        out: FloatArray = effect * (self.floating_rad - self.trim_rad)
        return out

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
    rows = []
    for sensor in spec.sensors:
        quantity_rows = [_quantity_rows(q, spec, A, B) for q in sensor.quantities]
        rows.append((np.array([r[0] for r in quantity_rows]), np.array([r[1] for r in quantity_rows]),
                     np.array([r[2] for r in quantity_rows])))
    return _build(spec, STATES, ACTUATORS, A, B, _process_noise(spec, len(STATES)), rows)


def _assemble_matrix_form(spec: VehicleSpec, matrices: MatrixModel) -> VehicleModel:
    """:func:`assemble` for the matrix form: the file's ``A``, ``B`` and sensor rows as given."""
    n, m = len(spec.state_names), len(spec.actuator_names)
    A = np.array(matrices.A, dtype=float)
    B = np.array(matrices.B, dtype=float).reshape(n, m)
    Qc = _process_noise(spec, n)
    for i, psd in enumerate(spec.disturbance_psd):
        Qc[len(STATES) + i, len(STATES) + i] = psd
    rows = []
    for sensor in spec.sensors:
        if sensor.rows is None:
            raise ConfigError(f"{spec.source}: sensors.{sensor.name}: expected c0, C and D (matrix form)")
        c0, C, D = sensor.rows
        k = len(sensor.channels)
        rows.append((np.array(c0, dtype=float), np.array(C, dtype=float).reshape(k, n),
                     np.array(D, dtype=float).reshape(k, m)))
    return _build(spec, spec.state_names, spec.actuator_names, A, B, Qc, rows)


def _process_noise(spec: VehicleSpec, n: int) -> FloatArray:
    """The continuous process noise: the velocity, rate and attitude PSDs on their states' diagonal."""
    Qc = np.zeros((n, n))
    for i, s in enumerate(("u", "v", "w")):
        Qc[_IX[s], _IX[s]] = spec.velocity_psd[i]
    for i, s in enumerate(("p", "q", "r")):
        Qc[_IX[s], _IX[s]] = spec.rate_psd[i]
    for i, s in enumerate(("phi", "theta", "psi")):
        Qc[_IX[s], _IX[s]] = spec.attitude_psd[i]
    return Qc


def _build(spec: VehicleSpec, states: tuple[str, ...], actuator_names: tuple[str, ...], A: FloatArray,
           B: FloatArray, Qc: FloatArray, rows: list[tuple[FloatArray, FloatArray, FloatArray]]) -> VehicleModel:
    """Discretise at the base rate and put the model together (both forms of the file end here)."""
    dt_s = 1.0 / spec.base_rate_hz
    Ad, Bd, Qd = discretise(A, B, Qc, dt_s)
    sensors = [
        SensorModel(name=sensor.name, index=index, rate_hz=sensor.rate_hz, channels=sensor.channels,
                    c0=c0, C=C, D=D, sigma=np.array(sensor.sigma))
        for index, (sensor, (c0, C, D)) in enumerate(zip(spec.sensors, rows, strict=True))
    ]
    actuators = ActuatorRanges(
        names=actuator_names,
        trim_rad=np.array(spec.actuator_trim_rad),
        min_rad=np.array(spec.actuator_min_rad),
        max_rad=np.array(spec.actuator_max_rad),
        floating_rad=None if spec.actuator_floating_rad is None else np.array(spec.actuator_floating_rad),
        floating_effect=None if spec.actuator_floating_effect is None else np.array(spec.actuator_floating_effect),
    )
    return VehicleModel(spec=spec, states=states, actuators=actuators, A=A, B=B, dt_s=dt_s, Ad=Ad, Bd=Bd,
                        Qc=Qc, Qd=Qd, sensors=tuple(sensors), mixing=np.array(spec.mixing),
                        _by_name={s.name: s for s in sensors})
