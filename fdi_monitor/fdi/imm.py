"""The coupled, batched, multirate IMM of the FDI (Rago et al. 1998, sections 2-3).

All models of all banks (five sensor banks, one actuator bank: 100 models for the Eagle-Eye, 82 with a
state of their own) live in stacked arrays ``x (N, n)`` and ``P (N, n, n)`` and advance together;
there is no Python loop over models on the hot path.

Cycle, on vehicle time:

* :meth:`CoupledImm.predict` (every base tick, command ``u`` held over the tick): the actuator bank
  mixes (IMM interaction, Bar-Shalom, Li and Kirubarajan 2001, section 11.6.6); every sensor-bank
  model takes the actuator bank's posterior-expected input (``sum_i mu_i (a_i u + s_i u_held_i + o_i)``)
  while each actuator model keeps its own; then ``x <- Ad x + Bd u_eff`` and ``P <- Ad P Ad' + Q``.
* :meth:`CoupledImm.update` (one sensor sample): the bank that hypothesises about that sensor mixes
  (with the transition matrix of the time since its own last sample: a sensor without a sample gives
  no likelihood and moves no probability), updates each of its models with that model's measurement
  model and updates its mode probabilities; then every other model is updated with the bank's
  *posterior*-expected measurement model (docs/architecture.md, "Numerical rules": the ordering rule),
  and the actuator bank's mode probabilities take the likelihoods of their models (with
  ``fdi.cross_likelihoods`` every other sensor bank's too: the data that tell a gyro channel's bias from
  an AHRS fault are the AHRS's).

Measurement noise is diagonal, so a vector measurement is processed channel by channel as scalar
updates: each is an exact Kalman update, the product of the scalar likelihoods is the exact joint
likelihood, and the scalar innovation variance is the 1 x 1 Cholesky factor, so no matrix is ever
inverted. Covariance updates use the symmetric form ``P - (P c)(P c)' / s`` (computed as an outer
product, exactly symmetric); predicted covariances are symmetrised. Mode probabilities are kept as
logarithms (log-sum-exp normalisation) with a floor so no hypothesis dies forever.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.fdi import kernels, mixing
from fdi_monitor.fdi.hypotheses import Bank, build_banks
from fdi_monitor.model.monitor_config import FdiConfig
from fdi_monitor.model.vehicle import VehicleModel

FloatArray = NDArray[np.float64]
_LOG_2PI = math.log(2.0 * math.pi)
# the two fused steps, called with their arguments unpacked from the tuples CoupledImm builds once
_predict_step: Callable[..., None] = kernels.predict_step
_update_step: Callable[..., None] = kernels.update_step


@dataclass(frozen=True)
class ExpectedSensor:
    """A sensor bank's posterior-expected measurement model, per channel: health (gain on the model's
    reading), variance factor, offset (frozen readings and bias estimates) and extra variance (of the
    bias estimates)."""

    health: FloatArray
    variance: FloatArray
    offset: FloatArray
    extra: FloatArray


class _SensorArgs(NamedTuple):
    """What update_step takes for one sensor that never changes (looked up once per sample)."""

    first: int
    stop: int
    C: FloatArray
    c0: FloatArray
    D: FloatArray
    r: FloatArray
    health: FloatArray
    variance: FloatArray
    held: FloatArray
    prior_var: FloatArray
    z_prev: FloatArray
    offset: FloatArray
    extra: FloatArray
    log_mu: FloatArray
    w_self: FloatArray


def _aliases(banks: tuple[Bank, ...], n_models: int) -> NDArray[np.int64]:
    """Each model's state slot: its own, or its twin's for ``stuck`` (-> ``no_signal``) and
    ``stuck:<c>`` (-> ``channel:<c>``; a one-channel sensor's ``stuck`` -> ``no_signal``)."""
    alias = np.arange(n_models, dtype=np.int64)
    for bank in banks:
        if bank.sensor_index is None:  # the actuator bank: every model has dynamics of its own
            continue
        labels = [h.label for h in bank.hypotheses]
        for k, label in enumerate(labels):
            if label == "stuck":
                alias[bank.first + k] = bank.first + labels.index("no_signal")
            elif label.startswith("stuck:"):
                alias[bank.first + k] = bank.first + labels.index("channel:" + label.partition(":")[2])
    return alias


class CoupledImm:
    """Stacked IMM banks with the paper's coupling. Mutates its arrays in place (the hot path)."""

    def __init__(self, model: VehicleModel, config: FdiConfig) -> None:
        self.model = model
        self.config = config
        self.banks: tuple[Bank, ...] = build_banks(model, config)
        self.sensor_banks = self.banks[:-1]
        self.actuator_bank = self.banks[-1]
        n = model.n_states
        self.n_models = self.banks[-1].stop
        self._Ad = np.ascontiguousarray(model.Ad)
        self._Bd = np.ascontiguousarray(model.Bd)
        self._Q = config.process_noise_scale * model.Qd
        #: the predict's ceiling on each state's variance (:func:`kernels.predict`)
        self._var_max = np.square(config.max_sigma_factor * np.asarray(config.initial_sigma, dtype=float))
        self._log_floor = math.log(config.probability_floor)
        self._gate = config.innovation_gate_sigma
        # the compiled kernels keep the model axis last (``(n, N)``, ``(n, n, N)``: every product a
        # contiguous sweep over the models); ``x`` and ``P`` are the same memory seen model by model
        self._xs = np.zeros((n, self.n_models))
        self._Ps = np.ascontiguousarray(np.broadcast_to(np.diag(np.square(config.initial_sigma))[:, :, None],
                                                        (n, n, self.n_models)))
        #: every model's state estimate, ``x[m]`` (a view of the kernels' arrays: writes go through)
        self.x: FloatArray = self._xs.T
        self._P_view: FloatArray = self._Ps.transpose(2, 0, 1)
        # every bank's log-probabilities, in bank order; ``log_mu[b]`` is bank b's view of them
        self._log_mu_all = np.empty(self.n_models)
        self.log_mu: list[FloatArray] = []
        for bank in self.banks:
            mu = np.full(bank.size, 1e-6)
            mu[0] = 1.0 - 1e-6 * (bank.size - 1)
            view = self._log_mu_all[bank.first : bank.stop]
            view[:] = np.log(mu)
            self.log_mu.append(view)
        ab = self.actuator_bank
        # build_banks sets them
        if ab.actuator_health is None or ab.actuator_held is None or ab.actuator_offset is None:
            raise RuntimeError("actuator bank without actuator health")
        self._act_health_own = ab.actuator_health
        self._act_held_own = ab.actuator_held
        #: each floating model's fixed input (its actuator's floating position less trim; zero without one)
        self._act_offset_own = np.ascontiguousarray(ab.actuator_offset)
        #: each stuck model's held actuator positions (rad; only its stuck actuator's entry is used)
        self.u_held = np.zeros((ab.size, model.n_actuators))
        self._held_var = np.zeros((ab.size, model.n_actuators))
        self._u_last = np.zeros(model.n_actuators)
        self._u_predicted: object = None  # the command object of the last predict (updates reuse its inputs)
        #: each model's effective actuator input over the current tick (:func:`kernels.effective_inputs`)
        self._u_eff_s = np.zeros((model.n_actuators, self.n_models))
        self.u_eff: FloatArray = self._u_eff_s.T
        self._w_self = np.zeros(max(b.size for b in self.banks))
        # measurement rows per sensor: c0, C, and D taken from the *continuous* B rows (accelerometer)
        self._c0 = [s.c0 for s in model.sensors]
        self._C = [s.C for s in model.sensors]
        self._D = [s.D for s in model.sensors]
        self._r = [np.square(s.sigma) * config.channel_variance_scale(s.name, s.size) for s in model.sensors]
        # the variance whose sigma a bias is counted in (its prior's width, and the size below which it is
        # model error: :meth:`small_biases`): the sensor's own noise, or the filter's R
        self._bias_unit = [np.square(s.sigma) if config.bias_sigma_of == "sensor" else r
                           for s, r in zip(model.sensors, self._r, strict=True)]
        # False: mode probabilities frozen (warm-up) and no validation gate, so the states converge to the
        # measurements however far from trim the vehicle is when the filter (re)starts
        self.learning = True
        #: False: the bias hypotheses are held at the floor (the pipeline's choice while the actuator bank
        #: is not confidently nominal: the sensor banks' predictions then lag the vehicle, and a bias
        #: hypothesis would explain the lag and keep it)
        self.bias_allowed = True
        self._bank_first = np.array([b.first for b in self.banks], dtype=np.int64)
        #: per sensor bank: 1 while it takes the other sensors' likelihoods (``fdi.cross_likelihoods``);
        #: the pipeline sets 0 while the sensor is stale: a silent sensor's bank stays as it was
        self.listening = np.ones(len(self.sensor_banks))
        self._deaf = np.zeros(len(self.sensor_banks))
        #: False: no sensor bank takes the other sensors' likelihoods (the pipeline's choice while the
        #: actuator bank is not confidently nominal)
        self.cross_allowed = True
        self._last_sample_t: list[float | None] = [None] * len(self.sensor_banks)
        self._transition_cache: dict[tuple[int, int], FloatArray] = {}
        # each sensor's expected model, written in place by every update of its bank: the kernel
        # takes the (1, channels) arrays, ``expected`` holds 1-D views of them
        self._expected_rows = [(np.ones((1, s.size)), np.ones((1, s.size)), np.zeros((1, s.size)),
                                np.zeros((1, s.size))) for s in model.sensors]
        self.expected = [ExpectedSensor(h[0], f[0], o[0], e[0]) for h, f, o, e in self._expected_rows]
        # the bias models' augmented states (kernels.scalar_updates), model axis last: each model's bias
        # estimates on its own sensor's channels, their covariance and their cross-covariance with the
        # state; bias_mask[k, m] = 1 where model m estimates a bias on channel k
        nb = max(s.size for s in model.sensors)
        self._bias_s = np.zeros((nb, self.n_models))
        self._bias_cov_s = np.zeros((nb, nb, self.n_models))
        self._cross_s = np.zeros((n, nb, self.n_models))
        self._bias_mask_s = np.zeros((nb, self.n_models))
        #: per sensor: each bias model's bias estimates (bank size, channels; a view: writes go through)
        self.bias: list[FloatArray] = []
        #: per sensor: its previous sample (what a frozen channel repeats); the trim reading at first
        self.z_prev = [s.c0.astype(float).copy() for s in model.sensors]
        self._loglik = np.zeros(self.n_models)
        #: ``alias[m]``: the model whose state model ``m`` uses (itself, or for a frozen sensor's model the
        #: dead sensor's, for a frozen channel's the dead channel's: they read the same channels and
        #: their own sensor tells them nothing about the state, so they need no state of their own)
        self.alias = _aliases(self.banks, self.n_models)
        self._no_mix = np.eye(1)
        # what update_step takes for each sensor that never changes (looked up once per sample)
        self._update_args: list[_SensorArgs] = []
        for i, bank in enumerate(self.sensor_banks):
            if (bank.channel_health is None or bank.channel_variance is None or bank.channel_held is None
                    or bank.channel_biased is None):
                raise RuntimeError(f"sensor bank {bank.name} without channel health")  # build_banks sets them
            m = model.sensors[i].size
            prior_var = np.square(config.bias_prior_sigma_factor) * self._bias_unit[i]
            self._bias_mask_s[:m, bank.first : bank.stop] = bank.channel_biased.T
            self.bias.append(self._bias_s[:m, bank.first : bank.stop].T)
            self._update_args.append(_SensorArgs(
                bank.first, bank.stop, self._C[i], self._c0[i], self._D[i], self._r[i],
                bank.channel_health, bank.channel_variance, bank.channel_held, prior_var, self.z_prev[i],
                np.zeros((bank.size, m)), np.zeros((bank.size, m)), self.log_mu[i], self._w_self[: bank.size],
            ))
        #: the models with bias states
        self._carriers = np.flatnonzero(self._bias_mask_s.any(axis=0)).astype(np.int64)
        self._fresh_biases()
        # the kernels' arguments that never change (the same arrays every call: built once, not per call)
        self._act_pi = ab.transition(model.dt_s)
        self._predict_head = (self._xs, self._Ps, self._Ad, self._Bd, self._Q, self._var_max, self._u_eff_s)
        self._predict_tail = (self._act_health_own, self._act_held_own, self.u_held, self._held_var,
                              self._u_last, self._log_floor, self._w_self[: ab.size], self.alias,
                              self._act_offset_own, self._cross_s, self._carriers)
        self._update_head = [(self._xs, self._Ps, a.first, a.stop, ab.first, a.C, a.c0, a.D, a.r)
                             for a in self._update_args]
        self._update_mid = [(self._u_eff_s, a.health, a.variance, a.held, self._bias_s, self._bias_cov_s,
                             self._cross_s, self._bias_mask_s, self._carriers, a.prior_var, a.z_prev, a.offset,
                             a.extra, a.log_mu, self.log_mu[-1]) for a in self._update_args]
        self._update_tail = [(*self._expected_rows[i], self._loglik, a.w_self)
                             for i, a in enumerate(self._update_args)]
        self._update_end = (self.alias, self._log_mu_all, self._bank_first)

    @property
    def P(self) -> FloatArray:
        """Every model's covariance, ``P[m]`` (a view of the kernels' array, as ``x``: writes go through).
        The updates keep only its upper triangle (every kernel reads that one); reading it mirrors it."""
        mixing.mirror_upper(self._Ps)
        return self._P_view

    # ------------------------------------------------------------------ probabilities

    def sizes(self) -> dict[str, int]:
        """Lengths of the filter's growable containers (for leak checks of long runs)."""
        return {"CoupledImm.transition_cache": len(self._transition_cache)}
    def probabilities(self, bank_index: int) -> FloatArray:
        out: FloatArray = np.exp(self.log_mu[bank_index])
        return out

    def own_log_likelihoods(self, sensor: int) -> FloatArray:
        """A copy of the log-likelihoods that sensor ``sensor``'s bank models gave its last sample, in
        bank order (valid only until the next :meth:`update` of any sensor, which reuses the buffer; a
        bias model barred from learning reads -1e300). For diagnostics: ``benchmarks/dead_channel_evidence.py``."""
        bank = self.sensor_banks[sensor]
        out: FloatArray = self._loglik[bank.first : bank.stop].copy()
        return out

    def all_probabilities(self) -> FloatArray:
        """Every hypothesis's posterior, in bank order (the indicators.csv columns)."""
        out: FloatArray = np.exp(self._log_mu_all)
        return out

    def expected_actuator_health(self) -> FloatArray:
        """``a_bar``: the actuator bank's posterior-weighted actuator effectiveness (1 = working, 0 =
        floating or stuck; a loss hypothesis contributes its grid value)."""
        out: FloatArray = self.probabilities(len(self.banks) - 1) @ self._act_health_own
        return out

    def controller_weights(self) -> FloatArray:
        """The actuator bank's posteriors folded onto the MM-FTC's controllers (nominal, then one per
        actuator designed without it): a floating or stuck actuator's mass goes to its controller, a
        loss hypothesis of effectiveness ``e`` gives ``e`` of its mass to nominal and ``1 - e`` to
        that actuator's controller. Sums to one."""
        mu = self.probabilities(len(self.banks) - 1)
        loss = 1.0 - self._act_health_own  # (hypotheses, actuators): 1 on a floating/stuck actuator
        w = np.empty(self.model.n_actuators + 1)
        w[1:] = mu @ loss
        w[0] = 1.0 - w[1:].sum()
        return w

    def small_biases(self, sensor: int, min_sigma: float) -> NDArray[np.bool_]:
        """Which of the sensor's bank hypotheses are bias hypotheses whose every estimated bias is below
        ``min_sigma`` of its channel's sigma (``fdi.bias_sigma_of``'s): an offset too small to call a failure."""
        bank = self.sensor_banks[sensor]
        biased = bank.channel_biased
        if biased is None:  # build_banks sets it
            raise RuntimeError(f"sensor bank {bank.name} without channel bias flags")
        size = np.abs(self.bias[sensor]) / np.sqrt(self._bias_unit[sensor])[None, :]
        out: NDArray[np.bool_] = np.asarray(biased.any(axis=1) & ~((size >= min_sigma) & (biased > 0)).any(axis=1))
        return out

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        """The combined estimate and covariance: the actuator bank's posterior mixture (it sees every
        sensor through the sensor banks' expected models and every actuator hypothesis)."""
        n = self.model.n_states
        xm, Pm = np.empty(n), np.empty((n, n))
        mixing.mixture(self._xs, self._Ps, self.actuator_bank.first, self.log_mu[-1], xm, Pm)
        return xm, Pm

    def mean_estimate(self) -> FloatArray:
        """:meth:`estimate`'s combined estimate alone (the same numbers), without its covariance."""
        xm = np.empty(self.model.n_states)
        mixing.mixture_mean(self._xs, self.actuator_bank.first, self.log_mu[-1], xm)
        return xm

    @property
    def bias_var(self) -> list[FloatArray]:
        """Per sensor: the variances of each bias model's bias estimates (bank size, channels; copies)."""
        out = []
        for i, bank in enumerate(self.sensor_banks):
            m = self.model.sensors[i].size
            cov = self._bias_cov_s[:m, :m, bank.first : bank.stop]
            out.append(np.ascontiguousarray(np.einsum("kkj->jk", cov)))
        return out

    def augmented_covariance(self, m: int) -> FloatArray:
        """Model ``m``'s covariance of ``(x, b)`` over the channels it estimates a bias on (just ``P`` for
        a model without bias states)."""
        k = np.flatnonzero(self._bias_mask_s[:, m])
        K = self._cross_s[:, k, m]
        out: FloatArray = np.block([[self.P[m], K], [K.T, self._bias_cov_s[:, :, m][np.ix_(k, k)]]])
        return out

    def _fresh_biases(self) -> None:
        for m in self._carriers:
            kernels.fresh_bias(self._bias_s, self._bias_cov_s, self._cross_s, self._bias_mask_s, int(m),
                               self._prior_var_of(int(m)))

    def _prior_var_of(self, m: int) -> FloatArray:
        for i, bank in enumerate(self.sensor_banks):
            if bank.first <= m < bank.stop:
                return self._update_args[i].prior_var
        raise IndexError(f"model {m} is in no sensor bank")

    def restart_partial_estimates(self) -> None:
        """Every bias hypothesis back to the bank's nominal estimate with a new bias from its prior (zero
        mean, the prior variance, uncorrelated with the state), every stuck actuator's held position to
        the last command: what the warm-up's transient taught them is not a failure (the pipeline calls
        this as learning starts)."""
        self._fresh_biases()
        for bank in self.sensor_banks:
            rows = [m for m in self._carriers if bank.first <= m < bank.stop]
            self.x[rows] = self.x[bank.first]
            self.P[rows] = self.P[bank.first]
        self.u_held[:] = self._u_last[None, :]

    def forget_sample_time(self, sensor: int) -> None:
        """After a silence (stale sensor) the next sample mixes over one base period, not the gap."""
        self._last_sample_t[sensor] = None

    # ------------------------------------------------------------------ mixing
    def _transition(self, bank_index: int, dt_s: float) -> FloatArray:
        key = (bank_index, round(dt_s * 1e6))
        pi = self._transition_cache.get(key)
        if pi is None:
            pi = self.banks[bank_index].transition(dt_s)
            if len(self._transition_cache) > 256:
                self._transition_cache.clear()
            self._transition_cache[key] = pi
        return pi

    # ------------------------------------------------------------------ predict
    def predict(self, u: FloatArray) -> None:
        """Advance every model one base tick with the actuator command ``u`` (perturbation, rad)."""
        self._u_predicted = u
        _predict_step(*self._predict_head, np.asarray(u, dtype=np.float64), self.actuator_bank.first,
                      self.log_mu[-1], self._act_pi, *self._predict_tail)

    # ------------------------------------------------------------------ update
    def update(self, sensor: int, t_s: float, z: FloatArray, u: FloatArray) -> None:
        """Process one sample ``z`` of sensor ``sensor`` taken at ``t_s``, with ``u`` the actuator
        command applied when it was taken (the pipeline's: the command of the last :meth:`predict`,
        whose effective inputs are reused; another ``u`` has them recomputed)."""
        if u is not self._u_predicted and not np.array_equal(u, self._u_last):  # not the last predict's command
            ab = self.actuator_bank
            kernels.effective_inputs(np.asarray(u, dtype=np.float64), ab.first, self.log_mu[-1],
                                     self._act_health_own, self._act_held_own, self.u_held, self._u_eff_s,
                                     self._act_offset_own)
        last = self._last_sample_t[sensor]
        dt = self.model.dt_s if last is None else max(t_s - last, 0.0)
        self._last_sample_t[sensor] = t_s
        learning = self.learning
        _update_step(
            *self._update_head[sensor], np.asarray(z, dtype=np.float64), *self._update_mid[sensor],
            self._transition(sensor, dt) if dt > 0.0 else self._no_mix, dt > 0.0, learning,
            self._log_floor, self._gate if learning else math.inf, *self._update_tail[sensor],
            self.bias_allowed, *self._update_end,
            self.listening if self.config.cross_likelihoods and self.cross_allowed else self._deaf,
        )
