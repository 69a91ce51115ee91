"""The coupled, batched, multirate IMM of the FDI (Rago et al. 1998, sections 2-3).

All models of all banks (five sensor banks, one actuator bank: 36 models for the Eagle-Eye) live in
stacked arrays ``x (N, n)`` and ``P (N, n, n)`` and advance together; there is no Python loop over
models on the hot path.

Cycle, on vehicle time:

* :meth:`CoupledImm.predict` (every base tick, command ``u`` held over the tick): the actuator bank
  mixes (IMM interaction, Bar-Shalom, Li and Kirubarajan 2001, section 11.6.6); every sensor-bank
  model takes the actuator bank's posterior-expected ``B`` (per-actuator health ``a_bar``) while each
  actuator model keeps its own; then ``x <- Ad x + Bd diag(a) u`` and ``P <- Ad P Ad' + Q``.
* :meth:`CoupledImm.update` (one sensor sample): the bank that hypothesises about that sensor mixes
  (with the transition matrix of the time since its own last sample: a sensor without a sample gives
  no likelihood and moves no probability), updates each of its models with that model's measurement
  model and updates its mode probabilities; then every other model is updated with the bank's
  *posterior*-expected measurement model (docs/architecture.md, "Numerical rules": the ordering rule),
  and the actuator bank's mode probabilities take the likelihoods of their models.

Measurement noise is diagonal, so a vector measurement is processed channel by channel as scalar
updates: each is an exact Kalman update, the product of the scalar likelihoods is the exact joint
likelihood, and the scalar innovation variance is the 1 x 1 Cholesky factor, so no matrix is ever
inverted. Covariance updates use the symmetric form ``P - (P c)(P c)' / s`` (computed as an outer
product, exactly symmetric); predicted covariances are symmetrised. Mode probabilities are kept as
logarithms (log-sum-exp normalisation) with a floor so no hypothesis dies forever.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.fdi import kernels
from fdi_monitor.fdi.hypotheses import Bank, build_banks
from fdi_monitor.model.monitor_config import FdiConfig
from fdi_monitor.model.vehicle import VehicleModel

FloatArray = NDArray[np.float64]
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class ExpectedSensor:
    """A sensor bank's posterior-expected measurement model: per-channel health and variance factor."""

    health: FloatArray
    variance: FloatArray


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
        self._log_floor = math.log(config.probability_floor)
        self._gate = config.innovation_gate_sigma
        self.x = np.zeros((self.n_models, n))
        self.P = np.tile(np.diag(np.square(config.initial_sigma)), (self.n_models, 1, 1))
        # every bank's log-probabilities, in bank order; ``log_mu[b]`` is bank b's view of them
        self._log_mu_all = np.empty(self.n_models)
        self.log_mu: list[FloatArray] = []
        for bank in self.banks:
            mu = np.full(bank.size, 1e-6)
            mu[0] = 1.0 - 1e-6 * (bank.size - 1)
            view = self._log_mu_all[bank.first : bank.stop]
            view[:] = np.log(mu)
            self.log_mu.append(view)
        # per-model actuator health: actuator models fixed, sensor-bank models follow a_bar
        ab = self.actuator_bank
        own_health = ab.actuator_health
        if own_health is None:  # built by build_banks; a Bank without it is a programming error
            raise RuntimeError("actuator bank without actuator health")
        self._act_health_own = own_health
        self.actuator_health = np.ones((self.n_models, model.n_actuators))
        self.actuator_health[ab.first : ab.stop] = own_health
        # measurement rows per sensor: c0, C, and D taken from the *continuous* B rows (accelerometer)
        self._c0 = [s.c0 for s in model.sensors]
        self._C = [s.C for s in model.sensors]
        self._D = [s.D for s in model.sensors]
        self._r = [np.square(s.sigma) * config.variance_scale(s.name) for s in model.sensors]
        # False: mode probabilities frozen (warm-up) and no validation gate, so the states converge to the
        # measurements however far from trim the vehicle is when the filter (re)starts
        self.learning = True
        self._last_sample_t: list[float | None] = [None] * len(self.sensor_banks)
        self._transition_cache: dict[tuple[int, int], FloatArray] = {}
        # each sensor's expected model, written in place by every update of its bank: the kernel
        # takes the (1, channels) arrays, ``expected`` holds 1-D views of them
        self._expected_rows = [(np.ones((1, s.size)), np.ones((1, s.size))) for s in model.sensors]
        self.expected = [ExpectedSensor(h[0], f[0]) for h, f in self._expected_rows]
        self._loglik = np.zeros(self.n_models)
        self._no_mix = np.eye(1)
        # what update_step takes for each sensor that never changes (looked up once per sample)
        self._update_args: list[tuple[int, int, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
                                      FloatArray, FloatArray, FloatArray, FloatArray]] = []
        for i, bank in enumerate(self.sensor_banks):
            if bank.channel_health is None or bank.channel_variance is None:
                raise RuntimeError(f"sensor bank {bank.name} without channel health")  # build_banks sets them
            self._update_args.append((bank.first, bank.stop, self._C[i], self._c0[i], self._D[i], self._r[i],
                                      bank.channel_health, bank.channel_variance, self.log_mu[i],
                                      *self._expected_rows[i]))

    # ------------------------------------------------------------------ probabilities

    def sizes(self) -> dict[str, int]:
        """Lengths of the filter's growable containers (for leak checks of long runs)."""
        return {"CoupledImm.transition_cache": len(self._transition_cache)}
    def probabilities(self, bank_index: int) -> FloatArray:
        out: FloatArray = np.exp(self.log_mu[bank_index])
        return out

    def all_probabilities(self) -> FloatArray:
        """Every hypothesis's posterior, in bank order (the indicators.csv columns)."""
        out: FloatArray = np.exp(self._log_mu_all)
        return out

    def expected_actuator_health(self) -> FloatArray:
        """``a_bar``: the actuator bank's posterior-weighted actuator health (1 = working)."""
        out: FloatArray = self.probabilities(len(self.banks) - 1) @ self._act_health_own
        return out

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        """The combined estimate and covariance: the actuator bank's posterior mixture (it sees every
        sensor through the sensor banks' expected models and every actuator hypothesis)."""
        n = self.model.n_states
        xm, Pm = np.empty(n), np.empty((n, n))
        kernels.mixture(self.x, self.P, self.actuator_bank.first, self.log_mu[-1], xm, Pm)
        return xm, Pm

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
        ab = self.actuator_bank
        kernels.predict_step(
            self.x, self.P, self._Ad, self._Bd, self._Q, self.actuator_health, np.asarray(u, dtype=np.float64),
            ab.first, self.log_mu[-1], self._transition(len(self.banks) - 1, self.model.dt_s), self._act_health_own,
            self._log_floor,
        )

    # ------------------------------------------------------------------ update
    def update(self, sensor: int, t_s: float, z: FloatArray, u: FloatArray) -> None:
        """Process one sample ``z`` of sensor ``sensor`` taken at ``t_s``, with ``u`` the actuator
        command applied when it was taken."""
        first, stop, C, c0, D, r, health, variance, log_mu, exp_health, exp_variance = self._update_args[sensor]
        last = self._last_sample_t[sensor]
        dt = self.model.dt_s if last is None else max(t_s - last, 0.0)
        self._last_sample_t[sensor] = t_s
        kernels.update_step(
            self.x, self.P, first, stop, self.actuator_bank.first, C, c0, D, r,
            np.asarray(z, dtype=np.float64), np.asarray(u, dtype=np.float64), self.actuator_health,
            health, variance, log_mu, self.log_mu[-1],
            self._transition(sensor, dt) if dt > 0.0 else self._no_mix, dt > 0.0, self.learning,
            self._log_floor, self._gate if self.learning else math.inf, exp_health, exp_variance, self._loglik,
        )
