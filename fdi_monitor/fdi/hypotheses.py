"""Failure hypotheses generated from the vehicle model, and their Markov transition models.

Every hypothesis is a health pattern applied to the nominal model (Rago et al. 1998, section 2), here
extended to partial failures (Zhang and Li 1998, "Detection and diagnosis of sensor and actuator
failures using IMM estimator", IEEE TAES 34(4); Zhang and Jiang 2001, "Integrated active fault-tolerant
control using IMM approach", IEEE TAES 37(4)):

* a sensor bank (one per sensor, m channels) holds ``nominal``; ``no_signal`` (every channel outputs
  noise about zero: ``c0, C, D`` rows zeroed) and ``channel:<c>`` (that row zeroed, m > 1); ``noisy``
  (same ``C``, ``R`` scaled up); ``stuck`` and ``stuck:<c>``: the output repeats its previous value,
  so the hypothesis predicts ``z_k = z_{k-1}`` with a tiny variance (``frozen_variance_factor r``) and
  carries no information about the state (its model shares the state of the dead sensor's or dead
  channel's model: :func:`fdi_monitor.fdi.imm._aliases`); ``bias`` and ``bias:<c>``: an unknown
  constant offset on ``c0`` (every channel, or one), estimated per hypothesis: a bias model is an
  augmented Kalman filter of the state and its biases ``b`` (their covariance and the state-bias
  cross-covariance kept: :func:`fdi_monitor.fdi.kernels.scalar_updates`), so the other sensors'
  samples correct ``b`` through its correlation with the state. A bias hypothesis on the probability
  floor is "a bias appearing now": the nominal model's estimate and a new bias from the prior
  ``N(0, (bias_prior_sigma_factor sigma)^2)``, uncorrelated with the state; above it its estimate
  mixes with that prior by its own mixing weight (:func:`fdi_monitor.fdi.mixing.mix_fresh_bias`).
* the actuator bank holds ``nominal``, then per actuator ``floating`` (its column of ``B`` and ``D``
  zeroed: no moment about the trim; with the vehicle file's ``[actuators] floating_rad``, the actuator
  at that absolute position instead: the column fed the fixed input ``floating_rad - trim_rad``, an
  affine term ``B_j (floating_j - trim_j)``, ``-B_j u_trim_j`` for a JSBSim aircraft's zero deflection
  or engine out), ``stuck`` (held at its onset position: the column fed ``u_held`` instead of the
  command, an affine term ``B_j u_held``; ``u_held`` is the command of the tick before, mixed in by the
  model's own mixing weight, so while the hypothesis is improbable it follows the commands and once it
  is probable it freezes at the position it had at onset) and ``loss:<e>`` for each remaining
  effectiveness ``e`` of ``loss_effectiveness_grid`` (its column scaled by ``e``). The grid points of
  one actuator share the event mode ``loss``; the estimated effectiveness is the probability-weighted
  grid value (:meth:`fdi_monitor.fdi.decision.BankDecision.effectiveness`), reported in the event.

So a sensor hypothesis is a per-channel *health* ``h`` (gain on the model's reading: 1 healthy, 0 dead
or frozen), *variance factor* ``f`` (``R = f sigma^2``), *frozen* flag and *bias* flag; an actuator
hypothesis a per-actuator effectiveness ``a``, *held* flag and fixed *offset* (the floating position).
Posterior-expected models are the posterior-weighted patterns (with the frozen readings and bias
estimates as an expected offset), which is how the banks pass their belief to each other
(docs/architecture.md, "The method").

Transitions: nominal -> each failure mode at ``failure_rate / (number of failure modes)``, each failure
mode -> nominal at ``recovery_rate`` (an actuator's modes: ``fdi.actuator_recovery_rates_per_h`` of that
actuator if given); the transition matrix for an interval ``dt`` is ``expm(G dt)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from fdi_monitor.errors import ConfigError
from fdi_monitor.model.monitor_config import FdiConfig
from fdi_monitor.model.vehicle import VehicleModel

FloatArray = NDArray[np.float64]

NOMINAL = "nominal"
ACTUATOR_BANK = "actuator"


@dataclass(frozen=True)
class Hypothesis:
    """One model of one bank."""

    bank: str       # "sensor:ahrs" or "actuator"
    target: str     # what fails: "sensor:ahrs", "actuator:lon_L"; the bank's target for nominal
    label: str      # "nominal", "no_signal", "channel:theta", "noisy", "floating", "loss:0.5"
    #: a point of a grid over a failure's magnitude (``loss``: the remaining effectiveness); the
    #: hypotheses of one grid share their event mode (the label without the grid value)
    grid: float | None = None

    @property
    def mode(self) -> str:
        """The event mode: the label, without the grid value (``loss:0.5`` -> ``loss``)."""
        return self.label if self.grid is None else self.label.rpartition(":")[0]

    @property
    def column(self) -> str:
        """The indicators.csv column: ``sensor:ahrs:no_signal``, ``actuator:lon_L:floating``,
        ``sensor:ahrs:nominal``, ``actuator:nominal``."""
        return f"{self.target}:{self.label}"

    @property
    def is_nominal(self) -> bool:
        return self.label == NOMINAL


@dataclass(frozen=True)
class Bank:
    """One IMM bank: its hypotheses, their health patterns and the transition generator.

    ``first`` is the index of the bank's first model in the stacked model arrays.
    """

    name: str
    first: int
    hypotheses: tuple[Hypothesis, ...]
    generator: FloatArray                       # (n, n), rows sum to zero, per second
    sensor_index: int | None = None             # sensor banks: which sensor
    channel_health: FloatArray | None = None    # sensor banks: (n, channels) h
    channel_variance: FloatArray | None = None  # sensor banks: (n, channels) f
    channel_held: FloatArray | None = None      # sensor banks: (n, channels) 1 = frozen (predicts z_{k-1})
    channel_biased: FloatArray | None = None    # sensor banks: (n, channels) 1 = offset estimated
    actuator_health: FloatArray | None = None   # actuator bank: (n, actuators) a (effectiveness)
    actuator_held: FloatArray | None = None     # actuator bank: (n, actuators) 1 = held at u_held
    actuator_offset: FloatArray | None = None   # actuator bank: (n, actuators) fixed input (floating position)

    @property
    def size(self) -> int:
        return len(self.hypotheses)

    @property
    def stop(self) -> int:
        return self.first + self.size

    def transition(self, dt_s: float) -> FloatArray:
        """Markov transition matrix ``Pi[i, j] = P(mode j at t + dt | mode i at t)``, shared by every bank
        with the same generator, per microsecond of ``dt_s`` (callers must not write to it)."""
        key = (self.generator.tobytes(), self.generator.shape[0], round(dt_s * 1e6))
        out = _TRANSITIONS.get(key)
        if out is None:
            out = scipy.linalg.expm(self.generator * dt_s)
            if len(_TRANSITIONS) >= _MAX_TRANSITIONS:
                _TRANSITIONS.clear()
            _TRANSITIONS[key] = out
        return out


#: expm is ~1 ms a call, and every new pipeline (a replay, a restart) needs the same dozen matrices:
#: computed once per process
_TRANSITIONS: dict[tuple[bytes, int, int], FloatArray] = {}
_MAX_TRANSITIONS = 512


def _generator(n_failures: int, failure_rate_per_h: float, recovery_rate_per_h: float | FloatArray) -> FloatArray:
    """``recovery_rate_per_h``: one rate, or one per failure mode."""
    n = n_failures + 1
    G = np.zeros((n, n))
    G[0, 1:] = failure_rate_per_h / 3600.0 / n_failures
    G[1:, 0] = np.asarray(recovery_rate_per_h, dtype=float) / 3600.0
    G[np.diag_indices(n)] = -G.sum(axis=1)
    return G


def _sensor_row(
    m: int, config: FdiConfig, *, dead: FloatArray | None = None, factor: float | FloatArray = 1.0,
    frozen: FloatArray | None = None, biased: FloatArray | None = None, frozen_factor: FloatArray | None = None,
    dead_factor: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """One sensor hypothesis's per-channel health, variance factor, frozen flags and bias flags: dead
    channels (``c0, C, D`` zeroed, noise at ``failed_variance_factor``), frozen ones (health 0, predict
    the previous reading at ``frozen_variance_factor``), biased ones (health 1, offset estimated)."""
    h, f = np.ones(m), np.full(m, factor)
    if dead is not None:
        h[dead > 0] = 0.0
        f[dead > 0] = config.failed_variance_factor if dead_factor is None else dead_factor[dead > 0]
    held = np.zeros(m) if frozen is None else frozen.astype(float)
    if frozen is not None:
        h[frozen > 0] = 0.0
        ff = np.full(m, config.frozen_variance_factor) if frozen_factor is None else frozen_factor
        f[frozen > 0] = ff[frozen > 0]
    beta = np.zeros(m) if biased is None else biased.astype(float)
    return h, f, held, beta


def build_banks(model: VehicleModel, config: FdiConfig) -> tuple[Bank, ...]:
    """The sensor banks (in the model's sensor order) and the actuator bank, last.

    A sensor bank of ``m`` channels: ``nominal``, ``no_signal``, ``channel:<c>`` (``m > 1``), ``noisy``,
    ``stuck``, ``stuck:<c>`` (``m > 1``), ``bias``, ``bias:<c>`` (``m > 1``). The actuator bank:
    ``nominal``, then per actuator ``floating`` (all of them first, so index ``1 + j`` is actuator
    ``j`` floating), then ``stuck`` per actuator, then ``loss:<e>`` per actuator and grid point ``e``
    of ``config.loss_effectiveness_grid``.
    """
    banks: list[Bank] = []
    first = 0
    for sensor in model.sensors:
        target = f"sensor:{sensor.name}"
        m = sensor.size
        rows: list[tuple[str, FloatArray, FloatArray, FloatArray, FloatArray]] = []

        every = np.ones(m)
        one = [np.eye(m)[i] for i in range(m)]
        per_channel = m > 1
        sigma2 = np.square(sensor.sigma)
        r = sigma2 * config.channel_variance_scale(sensor.name, sensor.size)
        # a dead channel's noise: failed_variance_factor of R, or of sigma^2 x fdi.failed_variance_scale
        # where that names the sensor: its reading does not involve the model, so the model-error allowance
        # need not widen it (the c172x's az, R = sigma^2 x 1000: a dead az read 0 +- 0.05 m/s^2 against a
        # modelled sigma of 3.2 m/s^2, and bias:az, sigma 1.6 m/s^2 about the learnt offset, explained it
        # better once its augmented filter had the offset). As a factor on R, which the kernels scale:
        df = (config.failed_variance_factor * config.failed_channel_scale(sensor.name, m) * sigma2 / r
              if sensor.name in dict(config.failed_variance_scale) else None)
        rows.append((NOMINAL, *_sensor_row(m, config)))
        rows.append(("no_signal", *_sensor_row(m, config, dead=every, dead_factor=df)))
        if per_channel:
            rows.extend((f"channel:{c}", *_sensor_row(m, config, dead=one[i], dead_factor=df))
                        for i, c in enumerate(sensor.channels))
        # noisy: the reading's own noise grown by noisy_variance_factor, on top of the filter's model-error
        # allowance (measurement_variance_scale), not the allowance grown with it ("filter"): the Eagle-Eye's
        # accelerometer, R = 16 sigma^2, read a 10-sigma noise as a dead ay channel (soak: 8 of 20 vehicles)
        # against a noisy hypothesis 40 sigmas wide. As a factor on R, which the kernels scale:
        noisy = (1.0 + (config.noisy_variance_factor - 1.0) * sigma2 / r if config.noisy_variance_of == "sensor"
                 else config.noisy_variance_factor)
        rows.append(("noisy", *_sensor_row(m, config, factor=noisy)))
        # a frozen channel repeats its previous reading: its variance is frozen_variance_factor of the
        # sensor's own noise sigma^2, not of the filter's R (measurement_variance_scale widens R for the
        # model's error, which a repeated reading does not involve: against sigma^2 x 1000, the c172x
        # accelerometer's, a healthy channel came within the frozen sigma of its last reading by chance in
        # ~2 % of samples, and two such samples in a row declared it frozen); and a quantised reading
        # repeats by chance: at least the resolution's q^2 / (2 pi) (an exact repeat then scores
        # log(sqrt(2 pi S) / q) over nominal). As a factor on R, which the kernels scale:
        q = config.resolution(sensor.name)
        ff = np.maximum(config.frozen_variance_factor * sigma2, q * q / (2.0 * np.pi)) / r
        rows.append(("stuck", *_sensor_row(m, config, frozen=every, frozen_factor=ff)))
        if per_channel:
            rows.extend((f"stuck:{c}", *_sensor_row(m, config, frozen=one[i], frozen_factor=ff))
                        for i, c in enumerate(sensor.channels))
        rows.append(("bias", *_sensor_row(m, config, biased=every)))
        if per_channel:
            rows.extend((f"bias:{c}", *_sensor_row(m, config, biased=one[i])) for i, c in enumerate(sensor.channels))
        labels = [r[0] for r in rows]
        banks.append(
            Bank(
                name=target,
                first=first,
                hypotheses=tuple(Hypothesis(target, target, label) for label in labels),
                generator=_generator(
                    len(labels) - 1, config.sensor_failure_rate_per_h, config.sensor_recovery_rate_per_h
                ),
                sensor_index=sensor.index,
                channel_health=np.array([r[1] for r in rows]),
                channel_variance=np.array([r[2] for r in rows]),
                channel_held=np.array([r[3] for r in rows]),
                channel_biased=np.array([r[4] for r in rows]),
            )
        )
        first += len(labels)
    names = model.actuators.names
    n_act = len(names)
    floating_delta = model.actuators.floating_delta
    hyps = [Hypothesis(ACTUATOR_BANK, ACTUATOR_BANK, NOMINAL)]
    health = [np.ones(n_act)]
    held = [np.zeros(n_act)]
    offset = [np.zeros(n_act)]
    for kind in ("floating", "stuck"):
        for j, name in enumerate(names):
            hyps.append(Hypothesis(ACTUATOR_BANK, f"actuator:{name}", kind))
            a = np.ones(n_act)
            a[j] = 0.0
            health.append(a)
            s = np.zeros(n_act)
            o = np.zeros(n_act)
            if kind == "stuck":
                s[j] = 1.0
            else:
                o[j] = floating_delta[j]
            held.append(s)
            offset.append(o)
    for j, name in enumerate(names):
        for e in config.loss_effectiveness_grid:
            hyps.append(Hypothesis(ACTUATOR_BANK, f"actuator:{name}", f"loss:{e:g}", grid=e))
            a = np.ones(n_act)
            a[j] = e
            health.append(a)
            held.append(np.zeros(n_act))
            offset.append(np.zeros(n_act))
    unknown = sorted({a for a, _ in config.actuator_recovery_rates_per_h} - set(names))
    if unknown:
        raise ConfigError(f"fdi.actuator_recovery_rates_per_h: unknown actuator {unknown[0]!r}; the vehicle has "
                          f"{', '.join(names)}")
    recovery = np.array([config.actuator_recovery_rate(h.target.removeprefix("actuator:")) for h in hyps[1:]])
    banks.append(
        Bank(
            name=ACTUATOR_BANK,
            first=first,
            hypotheses=tuple(hyps),
            generator=_generator(len(hyps) - 1, config.actuator_failure_rate_per_h, recovery),
            actuator_health=np.array(health),
            actuator_held=np.array(held),
            actuator_offset=np.array(offset),
        )
    )
    return tuple(banks)
