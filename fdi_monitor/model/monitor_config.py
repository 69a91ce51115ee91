"""The monitor's tuning (``config/monitor.toml``): IMM hypotheses, decision logic, staleness."""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.errors import ConfigError
from fdi_monitor.model.schema import Problems, is_number
from fdi_monitor.model.vehicle import SENSOR_NAMES


def _per_channel(scale: float | tuple[float, ...], key: str, sensor: str, channels: int) -> NDArray[np.float64]:
    """``fdi.<key>.<sensor>`` (one number, or one per channel) as one factor per channel; a list of another
    length raises :class:`ConfigError` (the file was checked against another vehicle)."""
    if isinstance(scale, tuple) and len(scale) != channels:
        raise ConfigError(f"fdi.{key}.{sensor}: expected one number or {channels} "
                          f"(one per channel of the vehicle's {sensor}), got {len(scale)}")
    return np.broadcast_to(np.asarray(scale, dtype=float), (channels,)).copy()


@dataclass(frozen=True)
class FdiConfig:
    sensor_failure_rate_per_h: float = 36.0
    sensor_recovery_rate_per_h: float = 360.0
    actuator_failure_rate_per_h: float = 36.0
    actuator_recovery_rate_per_h: float = 360.0
    noisy_variance_factor: float = 100.0
    #: what ``noisy_variance_factor`` multiplies: ``"sensor"``, the sensor's own noise (the hypothesis's
    #: variance is ``R + (factor - 1) sigma^2``: the reading's noise grown, the model-error allowance kept
    #: as it is), or ``"filter"``, the filter's R (``factor x R``, as before); the two differ only where
    #: ``measurement_variance_scale`` widens R (:data:`SIGMA_BASES`)
    noisy_variance_of: str = "sensor"
    failed_variance_factor: float = 1.0
    process_noise_scale: float = 2.0
    probability_floor: float = 1e-9
    initial_sigma: tuple[float, ...] = (1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 2.0)
    #: no state's sigma grows beyond this many of its ``initial_sigma``, nor its estimate beyond as many
    #: (a state its silent sensors stopped observing grows with the unstable open-loop dynamics until
    #: the covariance overflows: 1e124 after 800 s of attitude-only data)
    max_sigma_factor: float = 1e4
    #: sensor name -> factor on its R in the filter (model-error allowance; the SITL's noise is unchanged):
    #: one factor for every channel, or one per channel (a tuple as long as the sensor's channels)
    measurement_variance_scale: tuple[tuple[str, float | tuple[float, ...]], ...] = ()
    #: seconds after the first sample during which mode probabilities are not updated and nothing is
    #: declared: the state estimates converge first (a wide initial covariance favours "dead sensor"
    #: hypotheses while the prediction is still vague)
    warmup_s: float = 2.0
    #: innovations beyond this many sigma do not update a model's state (gross-outlier gate)
    innovation_gate_sigma: float = 30.0
    #: a frozen channel's prediction ``z_{k-1}`` has this variance factor on ``r`` (sigma x 1e-3)
    frozen_variance_factor: float = 1e-6
    #: a bias hypothesis's prior on a new bias: zero mean, this many of the channel's sigma (the sigma
    #: ``bias_sigma_of`` names)
    bias_prior_sigma_factor: float = 30.0
    #: the sigma that ``bias_prior_sigma_factor`` and ``decision.bias_min_sigma`` count in: ``"sensor"``,
    #: the sensor's own noise sigma, or ``"filter"``, the filter's (``measurement_variance_scale`` widens
    #: it: the accelerometer's is 4x the sensor's, so a 10-sigma bias was 2.5 of the filter's, below the
    #: minimum, and a fresh bias's prior 120 sensor sigma wide lost to ``noisy``) (:data:`SIGMA_BASES`)
    bias_sigma_of: str = "sensor"
    #: sensor name -> resolution of its readings on the link (same unit): a frozen hypothesis's variance
    #: is at least resolution^2 / (2 pi), the probability of a healthy quantised reading repeating
    frozen_resolution: tuple[tuple[str, float], ...] = ()
    #: the loss-of-effectiveness hypotheses: remaining effectiveness of each grid point, in (0, 1)
    loss_effectiveness_grid: tuple[float, ...] = (0.25, 0.5, 0.75)
    #: actuator name -> its failure modes' recovery rate (per hour), in place of
    #: ``actuator_recovery_rate_per_h`` (the prior on how long that actuator's failures last)
    actuator_recovery_rates_per_h: tuple[tuple[str, float], ...] = ()
    #: every sensor bank's mode probabilities also take the likelihoods of the other sensors' samples
    #: (as the actuator bank's do): a gyro channel bias shows in the AHRS's innovations, not the gyro's
    #: (the pipeline suspends them while the actuator bank is not confidently nominal)
    cross_likelihoods: bool = True
    #: sensor name -> the factor (one number, or one per channel) on the sensor's sigma^2 in a dead
    #: channel's noise, ``failed_variance_factor x sigma^2 x this``, in place of its
    #: ``measurement_variance_scale`` (the default: as wide as the filter's R): a dead channel's reading
    #: does not involve the model, so the model-error allowance need not widen it
    failed_variance_scale: tuple[tuple[str, float | tuple[float, ...]], ...] = ()

    def variance_scale(self, sensor: str) -> float | tuple[float, ...]:
        """The factor on ``sensor``'s R: one number, or one per channel."""
        return dict(self.measurement_variance_scale).get(sensor, 1.0)

    def channel_variance_scale(self, sensor: str, channels: int) -> NDArray[np.float64]:
        """The factor on each of ``sensor``'s ``channels`` R entries. Raises :class:`ConfigError` when a
        per-channel list has another length (the file was checked against another vehicle)."""
        return _per_channel(self.variance_scale(sensor), "measurement_variance_scale", sensor, channels)

    def failed_channel_scale(self, sensor: str, channels: int) -> NDArray[np.float64]:
        """The factor on each of ``sensor``'s ``channels`` sigma^2 in a dead channel's noise
        (``failed_variance_scale``, else its :meth:`channel_variance_scale`)."""
        scale = dict(self.failed_variance_scale).get(sensor)
        if scale is None:
            return self.channel_variance_scale(sensor, channels)
        return _per_channel(scale, "failed_variance_scale", sensor, channels)

    def resolution(self, sensor: str) -> float:
        """The resolution of ``sensor``'s readings (0: unquantised)."""
        return dict(self.frozen_resolution).get(sensor, 0.0)

    def actuator_recovery_rate(self, actuator: str) -> float:
        """The recovery rate (per hour) of ``actuator``'s failure modes."""
        return dict(self.actuator_recovery_rates_per_h).get(actuator, self.actuator_recovery_rate_per_h)


#: :attr:`DecisionConfig.drift_explained_by`'s values
DRIFT_EXPLANATIONS = ("any-failure", "sensor-drift", "coupled")
#: :attr:`DecisionConfig.held_events`'s values
HELD_EVENTS = ("sensor", "failure", "any", "off")
#: :attr:`FdiConfig.noisy_variance_of`'s and :attr:`FdiConfig.bias_sigma_of`'s values
SIGMA_BASES = ("sensor", "filter")


@dataclass(frozen=True)
class DecisionConfig:
    declare_probability: float = 0.9
    declare_confirm_s: float = 0.04
    clear_probability: float = 0.5
    clear_confirm_s: float = 0.5
    #: a target is named with its leading mode once that mode holds this share of the target's mass ...
    mode_share: float = 0.8
    #: ... or once the target has been confirmed this long without a settled mode (ties the data cannot
    #: break, e.g. a dead accelerometer whose y channel reads about zero anyway)
    mode_wait_s: float = 0.5
    #: a declared target's mode changes only when another mode holds this share of its mass ...
    mode_switch_share: float = 0.99
    #: ... for this long, and at most ``max_mode_changes`` times per declaration
    mode_switch_confirm_s: float = 1.0
    max_mode_changes: float = 1.0
    #: the bias hypotheses stay on the floor for this long after an actuator failure is cleared (the
    #: sensor banks' states, predicted with the actuator failed, catch up meanwhile)
    bias_recovery_grace_s: float = 1.0
    #: a bias hypothesis is a failure only while its estimated bias is at least this many of the
    #: channel's sigma (``fdi.bias_sigma_of``'s); below, its mass counts as the nominal's for the decisions
    bias_min_sigma: float = 5.0
    #: the sensor banks' bias hypotheses learn only while the actuator bank's nominal holds at least this
    #: probability, no actuator failure is declared and none was cleared within ``bias_recovery_grace_s``
    bias_nominal_probability: float = 0.99
    #: a loss hypothesis is a failure only if its remaining effectiveness is at most this; above, it is
    #: within the model's error (the plant's control derivatives scatter) and counts as nominal
    loss_max_effectiveness: float = 0.6
    #: a stuck actuator held within this fraction of its half-travel of trim counts as floating
    stuck_near_trim_fraction: float = 0.05
    #: a frozen sensor mode (``stuck``, ``stuck:<c>``) is confirmed after this many of the sensor's
    #: sample periods when that is shorter than ``declare_confirm_s``: a frozen reading repeats its
    #: predecessor exactly, which a healthy noisy sensor never does, so its evidence is decisive at once
    #: (a 100 Hz gyro was declared at its 5th frozen sample with 0.04 s alone)
    frozen_confirm_samples: float = 1.0
    #: a target whose mass has held ``declare_probability`` for ``declare_confirm_s`` is declared if its
    #: mass is at this, else once it has held ``declare_probability`` for ``declare_weak_confirm_s``
    #: (strong evidence decides fast, a brief excursion does not)
    declare_strong_probability: float = 0.99
    declare_weak_confirm_s: float = 0.2
    #: which other declared failures (and for ``bias_recovery_grace_s`` after they clear) keep a sensor's
    #: drift modes (bias, dead channel, noisy) from being declared: ``"any-failure"`` (any other sensor's or
    #: actuator's) or ``"sensor-drift"`` (only another sensor's drift failure, as before this key existed).
    #: Another sensor's drift failure folds them into the nominal; any other failure bars them
    #: (:meth:`fdi_monitor.fdi.pipeline.FdiPipeline._explanation`)
    drift_explained_by: str = "any-failure"
    #: a sensor's drift modes are not declared either for this long after the actuator bank stops being
    #: confidently nominal (``bias_nominal_probability``, the rule under which the bias hypotheses do not
    #: learn), while it is not: at a floating collective's onset the accelerometer's bias:az explained the
    #: thrust step one sample before the actuator bank did. 0: no such bar (the rule before this key)
    drift_bar_unsettled_s: float = 0.2
    #: which sensor failures that ``drift_explained_by`` keeps from being declared are reported as a
    #: ``held`` event (:class:`fdi_monitor.fdi.decision.HeldWatch`): ``"sensor"`` those another sensor's
    #: (frozen, silent) failure bars, ``"failure"`` also those an actuator's failure bars, ``"any"`` also those
    #: another sensor's drift failure folds into the nominal, ``"off"`` none
    held_events: str = "sensor"


@dataclass(frozen=True)
class StaleConfig:
    periods: float = 5.0
    min_s: float = 0.0

    def limit_s(self, period_s: float) -> float:
        """Silence after which a sensor is stale: ``periods`` of its own periods, at least ``min_s``."""
        return max(self.periods * period_s, self.min_s)


@dataclass(frozen=True)
class FtcConfig:
    blend_rate_per_s: float = 4.0   # largest change of a blend weight per second (bumpless switching)


@dataclass(frozen=True)
class ProbeConfig:
    """The MM-FTC's probe (``fdi_monitor/control/probe.py``); whether it runs is ``--probe``."""

    #: actuators whose natural excitation information under the nominal LQR in hover is below this
    #: (per second) are probed
    starved_information_per_s: float = 10.0
    #: the probe tops each probed actuator's information up to this (per second): its amplitude
    information_per_s: float = 80.0
    #: the first probed actuator's sine frequency, and the step to the next one's
    frequency_hz: float = 3.0
    frequency_step_hz: float = 1.5
    #: the whole probe's peak stays within this fraction of every actuator's half-travel
    max_travel_fraction: float = 0.8
    #: ``--probe auto`` (a built-in test): every probed actuator for ``auto_burst_s`` of every
    #: ``auto_period_s`` (0: no bursts) ...
    auto_period_s: float = 2.0
    auto_burst_s: float = 1.0
    #: ... and besides while the FDI's failure mass on it is at least ``auto_on_mass`` and for
    #: ``auto_hold_s`` after
    auto_on_mass: float = 0.01
    auto_hold_s: float = 1.0


@dataclass(frozen=True)
class MonitorConfig:
    fdi: FdiConfig = FdiConfig()
    decision: DecisionConfig = DecisionConfig()
    stale: StaleConfig = StaleConfig()
    ftc: FtcConfig = FtcConfig()
    probe: ProbeConfig = ProbeConfig()
    source: str = "<defaults>"


# key -> (lower bound, upper bound, bounds inclusive?) for every number
_FDI_RULES: dict[str, tuple[float, float, bool]] = {
    # a rate of 0 is a valid choice (a failure that never happens a priori, or one that never heals on its
    # own); the probability floor still lets evidence move the posteriors either way
    "sensor_failure_rate_per_h": (0.0, math.inf, True),
    "sensor_recovery_rate_per_h": (0.0, math.inf, True),
    "actuator_failure_rate_per_h": (0.0, math.inf, True),
    "actuator_recovery_rate_per_h": (0.0, math.inf, True),
    "noisy_variance_factor": (1.0, math.inf, False),
    "failed_variance_factor": (0.0, math.inf, False),
    "process_noise_scale": (0.0, math.inf, False),
    "max_sigma_factor": (1.0, 1e12, True),
    "probability_floor": (0.0, 0.01, False),
    "warmup_s": (0.0, 600.0, True),
    "innovation_gate_sigma": (1.0, math.inf, False),
    "frozen_variance_factor": (0.0, 1.0, False),
    "bias_prior_sigma_factor": (0.0, math.inf, False),
}
_DECISION_RULES: dict[str, tuple[float, float, bool]] = {
    "declare_probability": (0.0, 1.0, True),
    "declare_confirm_s": (0.0, math.inf, True),
    "clear_probability": (0.0, 1.0, True),
    "clear_confirm_s": (0.0, math.inf, True),
    "mode_share": (0.0, 1.0, True),
    "mode_wait_s": (0.0, math.inf, True),
    "mode_switch_share": (0.0, 1.0, True),
    "mode_switch_confirm_s": (0.0, math.inf, True),
    "max_mode_changes": (0.0, 1000.0, True),
    "bias_recovery_grace_s": (0.0, 600.0, True),
    "bias_min_sigma": (0.0, math.inf, True),
    "bias_nominal_probability": (0.0, 1.0, True),
    "loss_max_effectiveness": (0.0, 1.0, True),
    "stuck_near_trim_fraction": (0.0, 1.0, True),
    "frozen_confirm_samples": (0.0, 1000.0, True),
    "declare_strong_probability": (0.0, 1.0, True),
    "declare_weak_confirm_s": (0.0, math.inf, True),
    "drift_bar_unsettled_s": (0.0, math.inf, True),
}
_STALE_RULES: dict[str, tuple[float, float, bool]] = {
    "periods": (1.0, math.inf, True),
    "min_s": (0.0, 600.0, True),
}
_FTC_RULES: dict[str, tuple[float, float, bool]] = {"blend_rate_per_s": (0.0, math.inf, False)}
_PROBE_RULES: dict[str, tuple[float, float, bool]] = {
    "starved_information_per_s": (0.0, math.inf, True),
    "information_per_s": (0.0, math.inf, True),
    "frequency_hz": (0.0, math.inf, False),
    "frequency_step_hz": (0.0, math.inf, True),
    "max_travel_fraction": (0.0, 1.0, False),
    "auto_period_s": (0.0, 3600.0, True),
    "auto_burst_s": (0.0, 3600.0, True),
    "auto_on_mass": (0.0, 1.0, True),
    "auto_hold_s": (0.0, 600.0, True),
}
#: Keys whose value is a probability (the message says so).
_PROBABILITIES = frozenset({"probability_floor", "declare_probability", "clear_probability", "mode_share",
                            "mode_switch_share", "bias_nominal_probability", "auto_on_mass",
                            "declare_strong_probability"})
#: Sections the file may hold that no code reads yet: they must be empty, lest a setting be silently ignored.
_RESERVED_SECTIONS: dict[str, str] = {
    "service": "the link and MAVLink options are command-line options (--link, --out, --sysid, --tlog)",
    "mqtt": "the broker is the command-line option --mqtt HOST[:PORT]",
}


#: Keys of a section that are not plain numbers: parse_monitor_config reads each on its own.
_NON_NUMERIC: dict[str, frozenset[str]] = {
    "fdi": frozenset({"initial_sigma", "measurement_variance_scale", "loss_effectiveness_grid", "frozen_resolution",
                      "actuator_recovery_rates_per_h", "cross_likelihoods", "failed_variance_scale",
                      "noisy_variance_of", "bias_sigma_of"}),
    "decision": frozenset({"drift_explained_by", "held_events"}),
}


def _choice(table: object, section: str, key: str, choices: tuple[str, ...], default: str, source: str,
            problems: Problems) -> str:
    """``section.key`` of the file, one of ``choices`` (``default`` when absent; a problem when neither)."""
    if not isinstance(table, Mapping) or key not in table:
        return default
    value = table[key]
    if value in choices:
        return str(value)
    problems.lines.append(f"{source}: {section}.{key}: expected one of {', '.join(repr(v) for v in choices)}, "
                          f"got {value!r}")
    return default


def _bounds(lo: float, hi: float, inclusive: bool) -> str:
    """``in [0, 1]``, ``>= 0``, ``> 1``: how a rule reads to a user."""
    if math.isinf(hi):
        return f"{'>=' if inclusive else '>'} {lo:g}"
    return f"in [{lo:g}, {hi:g}]" if inclusive else f"in ({lo:g}, {hi:g})"


def _numbers(
    table: object, section: str, rules: Mapping[str, tuple[float, float, bool]], source: str, problems: Problems
) -> dict[str, float]:
    out: dict[str, float] = {}
    if table is None:
        return out
    if not isinstance(table, Mapping):
        problems.lines.append(f"{source}: {section}: expected a table, got {type(table).__name__}")
        return out
    for key, value in table.items():
        path = f"{source}: {section}.{key}"
        if key in _NON_NUMERIC.get(section, ()):
            continue  # parsed on its own
        if key not in rules:
            problems.lines.append(f"{path}: unknown key; expected one of {', '.join(rules)}")
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            problems.lines.append(f"{path}: expected a finite number, got {value!r}")
            continue
        lo, hi, inclusive = rules[key]
        ok = lo <= value <= hi if inclusive else lo < value < hi
        if not ok:
            what = "a probability" if key in _PROBABILITIES else "a number"
            problems.lines.append(f"{path}: expected {what} {_bounds(lo, hi, inclusive)}, got {value!r}")
            continue
        out[key] = float(value)
    return out


def _channel_scales(
    raw: object, source: str, sensors: Sequence[str] | Mapping[str, Sequence[str]], problems: Problems,
    key: str = "measurement_variance_scale",
) -> tuple[tuple[str, float | tuple[float, ...]], ...]:
    """``fdi.measurement_variance_scale`` (or ``fdi.<key>``): ``<sensor> = number > 0`` or a list of them,
    one per channel (its length checked when ``sensors`` maps each sensor to its channels)."""
    path = f"{source}: fdi.{key}"
    if not isinstance(raw, Mapping):
        problems.lines.append(f"{path}: expected a table of sensor = positive number, got {raw!r}")
        return ()
    lists = {k: v for k, v in raw.items() if isinstance(v, list)}
    out: list[tuple[str, float | tuple[float, ...]]] = list(_variance_scales(
        {k: v for k, v in raw.items() if k not in lists}, source, tuple(sensors), problems, key))
    for name, value in lists.items():
        channels = sensors.get(name) if isinstance(sensors, Mapping) else None
        n = len(channels) if channels is not None else len(value)
        each = f"one per channel: {', '.join(channels)}" if channels is not None else "one per channel"
        if name not in sensors:
            _variance_scales({name: 1.0}, source, tuple(sensors), problems, key)   # the unknown-sensor message
        elif not (len(value) == n and value and all(
                is_number(v) and not isinstance(v, bool) and float(v) > 0 for v in value)):
            problems.lines.append(f"{path}.{name}: expected a number > 0 or a list of {n} numbers > 0 ({each}), "
                                  f"got {value!r}")
        else:
            out.append((str(name), tuple(float(v) for v in value)))
    return tuple(out)


def _variance_scales(
    raw: object, source: str, sensors: Sequence[str], problems: Problems, key: str = "measurement_variance_scale",
    what: str = "factor on the sensor's R",
) -> tuple[tuple[str, float], ...]:
    """``fdi.<key>``: a table of ``<sensor> = number > 0``, sensors of the vehicle."""
    path = f"{source}: fdi.{key}"
    if not isinstance(raw, Mapping):
        problems.lines.append(f"{path}: expected a table of sensor = positive number, got {raw!r}")
        return ()
    out: list[tuple[str, float]] = []
    for key, value in raw.items():
        name = str(key)
        if name not in sensors:
            hint = difflib.get_close_matches(name, list(sensors), n=1)
            suggestion = f" (did you mean {hint[0]!r}?)" if hint else ""
            problems.lines.append(
                f"{path}.{name}: unknown sensor {name!r}{suggestion}; the vehicle has {', '.join(sensors)}"
            )
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            problems.lines.append(f"{path}.{name}: expected a number > 0 ({what}), got {value!r}")
            continue
        out.append((name, float(value)))
    return tuple(out)


def _actuator_rates(
    raw: object, source: str, actuators: Sequence[str] | None, problems: Problems,
) -> tuple[tuple[str, float], ...]:
    """``fdi.actuator_recovery_rates_per_h``: a table of ``<actuator> = number >= 0`` (actuators of the
    vehicle, when known here; otherwise checked when the banks are built)."""
    path = f"{source}: fdi.actuator_recovery_rates_per_h"
    if not isinstance(raw, Mapping):
        problems.lines.append(f"{path}: expected a table of actuator = rate per hour >= 0, got {raw!r}")
        return ()
    out: list[tuple[str, float]] = []
    for key, value in raw.items():
        name = str(key)
        if actuators is not None and name not in actuators:
            hint = difflib.get_close_matches(name, list(actuators), n=1)
            suggestion = f" (did you mean {hint[0]!r}?)" if hint else ""
            problems.lines.append(
                f"{path}.{name}: unknown actuator {name!r}{suggestion}; the vehicle has {', '.join(actuators)}"
            )
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            problems.lines.append(f"{path}.{name}: expected a rate per hour >= 0, got {value!r}")
            continue
        out.append((name, float(value)))
    return tuple(out)


def _number_list(
    raw: object, key: str, problems: Problems, ok_length: Callable[[int], bool], ok_value: Callable[[float], bool],
    expected: str, *, distinct: bool = False,
) -> tuple[float, ...] | None:
    """A list of finite numbers of an accepted length, each accepted; None (and a problem) otherwise."""
    if (
        isinstance(raw, list)
        and ok_length(len(raw))
        and all(is_number(v) and ok_value(float(v)) for v in raw)
        and (not distinct or len(set(raw)) == len(raw))
    ):
        return tuple(float(v) for v in raw)
    problems.expected(key, expected, raw)
    return None


def parse_monitor_config(
    data: Mapping[str, object], *, source: str, n_states: int = 10,
    sensors: Sequence[str] | Mapping[str, Sequence[str]] = SENSOR_NAMES, actuators: Sequence[str] | None = None,
) -> MonitorConfig:
    """Validate a ``monitor.toml`` mapping; unknown keys, wrong types and out-of-range values are
    reported together, each naming the file and key. Missing keys keep their defaults. ``sensors`` are
    the names per-sensor keys are checked against (a mapping to each sensor's channels also checks the
    length of a per-channel ``measurement_variance_scale`` list) (``[sensor_map]`` is checked by
    :func:`fdi_monitor.mavlink.sensor_map.parse_sensor_map`, which needs the whole vehicle model)."""
    problems = Problems(source)
    for key in data:
        if key not in ("fdi", "decision", "stale", "ftc", "probe", "service", "mqtt", "sensor_map"):
            problems.lines.append(
                f"{source}: {key}: unknown section; expected fdi, decision, stale, ftc, probe, service, mqtt, "
                "sensor_map"
            )
    for section, why in _RESERVED_SECTIONS.items():
        table = data.get(section)
        if table is None:
            continue
        if not isinstance(table, Mapping):
            problems.lines.append(f"{source}: {section}: expected a table, got {type(table).__name__}")
            continue
        for key in table:
            problems.lines.append(f"{source}: {section}.{key}: unknown key; [{section}] takes no keys yet ({why})")
    fdi = _numbers(data.get("fdi"), "fdi", _FDI_RULES, source, problems)
    sigma: tuple[float, ...] = FdiConfig.initial_sigma
    raw_fdi = data.get("fdi")
    if isinstance(raw_fdi, Mapping) and "initial_sigma" in raw_fdi:
        sigma = _number_list(
            raw_fdi["initial_sigma"], "fdi.initial_sigma", problems,
            lambda n: n == n_states, lambda v: v > 0, f"a list of {n_states} positive numbers (one per state)",
        ) or sigma
    resolution: tuple[tuple[str, float], ...] = ()
    if isinstance(raw_fdi, Mapping) and "frozen_resolution" in raw_fdi:
        resolution = _variance_scales(raw_fdi["frozen_resolution"], source, tuple(sensors), problems,
                                      "frozen_resolution", "the reading's resolution in its unit")
    grid: tuple[float, ...] = FdiConfig.loss_effectiveness_grid
    if isinstance(raw_fdi, Mapping) and "loss_effectiveness_grid" in raw_fdi:
        grid = _number_list(
            raw_fdi["loss_effectiveness_grid"], "fdi.loss_effectiveness_grid", problems,
            lambda n: 1 <= n <= 8, lambda v: 0.0 < v < 1.0,
            "a list of 1 to 8 distinct numbers in (0, 1) (remaining effectiveness)", distinct=True,
        ) or grid
    rates: tuple[tuple[str, float], ...] = ()
    if isinstance(raw_fdi, Mapping) and "actuator_recovery_rates_per_h" in raw_fdi:
        rates = _actuator_rates(raw_fdi["actuator_recovery_rates_per_h"], source, actuators, problems)
    cross = FdiConfig.cross_likelihoods
    if isinstance(raw_fdi, Mapping) and "cross_likelihoods" in raw_fdi:
        value = raw_fdi["cross_likelihoods"]
        if isinstance(value, bool):
            cross = value
        else:
            problems.lines.append(f"{source}: fdi.cross_likelihoods: expected true or false, got {value!r}")
    failed: tuple[tuple[str, float | tuple[float, ...]], ...] = ()
    if isinstance(raw_fdi, Mapping) and "failed_variance_scale" in raw_fdi:
        failed = _channel_scales(raw_fdi["failed_variance_scale"], source, sensors, problems,
                                 "failed_variance_scale")
    scales: tuple[tuple[str, float | tuple[float, ...]], ...] = ()
    if isinstance(raw_fdi, Mapping) and "measurement_variance_scale" in raw_fdi:
        scales = _channel_scales(raw_fdi["measurement_variance_scale"], source, sensors, problems)
    decision = _numbers(data.get("decision"), "decision", _DECISION_RULES, source, problems)
    explained_by = _choice(data.get("decision"), "decision", "drift_explained_by", DRIFT_EXPLANATIONS,
                           DecisionConfig.drift_explained_by, source, problems)
    held = _choice(data.get("decision"), "decision", "held_events", HELD_EVENTS, DecisionConfig.held_events,
                   source, problems)
    noisy_of = _choice(raw_fdi, "fdi", "noisy_variance_of", SIGMA_BASES, FdiConfig.noisy_variance_of,
                       source, problems)
    bias_of = _choice(raw_fdi, "fdi", "bias_sigma_of", SIGMA_BASES, FdiConfig.bias_sigma_of, source, problems)
    stale = _numbers(data.get("stale"), "stale", _STALE_RULES, source, problems)
    ftc = _numbers(data.get("ftc"), "ftc", _FTC_RULES, source, problems)
    probe = _numbers(data.get("probe"), "probe", _PROBE_RULES, source, problems)
    merged = {**DecisionConfig().__dict__, **decision}
    if merged["clear_probability"] > merged["declare_probability"]:
        problems.lines.append(
            f"{source}: decision.clear_probability: expected a value <= declare_probability "
            f"({merged['declare_probability']:g}) for hysteresis, got {merged['clear_probability']:g}"
        )
    if merged["declare_strong_probability"] < merged["declare_probability"]:
        problems.lines.append(
            f"{source}: decision.declare_strong_probability: expected a value >= declare_probability "
            f"({merged['declare_probability']:g}), got {merged['declare_strong_probability']:g}"
        )
    problems.raise_if_any()
    return MonitorConfig(
        fdi=FdiConfig(**fdi, initial_sigma=sigma, measurement_variance_scale=scales, loss_effectiveness_grid=grid,
                      frozen_resolution=resolution, actuator_recovery_rates_per_h=rates, cross_likelihoods=cross,
                      failed_variance_scale=failed, noisy_variance_of=noisy_of,
                      bias_sigma_of=bias_of),
        decision=DecisionConfig(**decision, drift_explained_by=explained_by, held_events=held),
        stale=StaleConfig(**stale),
        ftc=FtcConfig(**ftc),
        probe=ProbeConfig(**probe),
        source=source,
    )
