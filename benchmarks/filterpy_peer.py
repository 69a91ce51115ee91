"""Compute peer: the paper's coupled IMM bank built from filterpy's ``KalmanFilter`` and ``IMMEstimator``.

The same model set as :class:`fdi_monitor.fdi.imm.CoupledImm` (five sensor IMMs of 5-6 models, one
8-model actuator IMM, 10 states; hypotheses from :func:`fdi_monitor.fdi.hypotheses.build_banks`), the
same ``F = Ad``, ``B``, ``H``, ``R``, ``Q`` per hypothesis, and the same coupling, written the way a
filterpy user would: one ``KalmanFilter`` object per hypothesis, one ``IMMEstimator`` per bank.

Per 100 Hz tick (samples of the tick known in advance, as the benchmark replays recorded data):

* the actuator IMM's ``predict(u)`` (mixing, then each filter's predict with its own ``B``);
* each sensor bank's filters predict with the actuator bank's expected ``B``; a bank whose sensor has
  a sample this tick predicts through its ``IMMEstimator.predict`` instead (mixing at that sensor's
  rate, transition matrix for its sample period);
* per sample, in time order: the sensor's own IMM ``update(z)`` (each filter with its own ``H``, ``R``),
  then every filter of the other sensor banks ``update``\\ s with the bank's posterior-expected ``H``, ``R``,
  then the actuator IMM ``update(z)`` with that expected model (its likelihoods move its probabilities).

The affine part of the measurement model (``c0 + D u``) is subtracted from ``z`` per filter (filterpy's
model is ``z = H x``). filterpy's likelihoods are linear-domain and floored at the smallest float
(docs/dependencies.md, "filterpy"): this class is a *speed* reference on healthy data, not an FDI to trust.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from filterpy.kalman import IMMEstimator, KalmanFilter
from numpy.typing import NDArray

from fdi_monitor.fdi.hypotheses import build_banks
from fdi_monitor.fdi.samples import Sample
from fdi_monitor.model.monitor_config import FdiConfig
from fdi_monitor.model.vehicle import VehicleModel

FloatArray = NDArray[np.float64]


class _AffineKalmanFilter(KalmanFilter):  # type: ignore[misc]
    """A filterpy ``KalmanFilter`` whose measurement model is ``z = offset + H x``."""

    offset: FloatArray

    def update(self, z: Any, R: Any = None, H: Any = None) -> None:
        super().update(z - self.offset, R, H)


def _initial_mu(size: int) -> FloatArray:
    mu = np.full(size, 1e-6)
    mu[0] = 1.0 - 1e-6 * (size - 1)
    return mu


class FilterpyCoupledImm:
    """The coupled IMM bank on filterpy objects (module docstring). Feed it :meth:`tick` per base tick."""

    def __init__(self, model: VehicleModel, config: FdiConfig) -> None:
        self.model = model
        banks = build_banks(model, config)
        self._sensor_banks = banks[:-1]
        act = banks[-1]
        if act.actuator_health is None:
            raise RuntimeError("actuator bank without actuator health")
        self._act_health = act.actuator_health
        n, m = model.n_states, model.n_actuators
        Q = config.process_noise_scale * model.Qd
        P0 = np.diag(np.square(np.asarray(config.initial_sigma, dtype=float)))
        self._Bd = model.Bd

        def make(dim_z: int, B: FloatArray) -> _AffineKalmanFilter:
            f = _AffineKalmanFilter(dim_x=n, dim_z=dim_z, dim_u=m)
            f.x = np.zeros(n)
            f.P = P0.copy()
            f.F = model.Ad.copy()
            f.B = B.copy()
            f.Q = Q.copy()
            f.offset = np.zeros(dim_z)
            return f

        self.sensor_imms: list[IMMEstimator] = []
        for bank, sensor in zip(self._sensor_banks, model.sensors, strict=True):
            filters = [make(sensor.size, model.Bd) for _ in bank.hypotheses]
            self.sensor_imms.append(IMMEstimator(filters, _initial_mu(bank.size), bank.transition(sensor.period_s)))
        act_filters = [make(1, model.Bd * a[None, :]) for a in self._act_health]
        self.actuator_imm = IMMEstimator(act_filters, _initial_mu(act.size), act.transition(model.dt_s))
        self._index = {s.name: s.index for s in model.sensors}
        self._u = np.zeros(m)
        self._started = False

    def tick(self, samples: Sequence[Sample], command_rad: FloatArray) -> None:
        """One base tick: predict to this tick (not on the first), process ``samples``, then take the
        command for the next period (the pipeline's time convention)."""
        if self._started:
            self._predict({self._index[s.sensor] for s in samples})
        self._started = True
        for s in samples:
            self._update(self._index[s.sensor], s.z)
        self._u = np.asarray(command_rad, dtype=float)

    def _predict(self, sampled: set[int]) -> None:
        u = self._u
        a_bar = self.actuator_imm.mu @ self._act_health
        B_bar = self._Bd * a_bar[None, :]
        self.actuator_imm.predict(u)
        for i, imm in enumerate(self.sensor_imms):
            for f in imm.filters:
                f.B = B_bar
            if i in sampled:
                imm.predict(u)
            else:
                for f in imm.filters:
                    f.predict(u)

    def _update(self, sensor_index: int, z: FloatArray) -> None:
        s = self.model.sensors[sensor_index]
        bank = self._sensor_banks[sensor_index]
        if bank.channel_health is None or bank.channel_variance is None:
            raise RuntimeError(f"sensor bank {bank.name} without channel health")
        r = np.square(s.sigma)
        a_bar = self.actuator_imm.mu @ self._act_health
        affine = s.c0 + s.D @ (a_bar * self._u)
        own = self.sensor_imms[sensor_index]
        for f, h, v in zip(own.filters, bank.channel_health, bank.channel_variance, strict=True):
            f.dim_z = s.size
            f.H = h[:, None] * s.C
            f.R = np.diag(v * r)
            f.offset = h * affine
        own.update(z)
        h_bar = own.mu @ bank.channel_health
        H = h_bar[:, None] * s.C
        R = np.diag((own.mu @ bank.channel_variance) * r)
        offset = h_bar * affine
        for i, imm in enumerate(self.sensor_imms):
            if i == sensor_index:
                continue
            for f in imm.filters:
                f.offset = offset
                f.update(z, R, H)
        for f, a in zip(self.actuator_imm.filters, self._act_health, strict=True):
            f.dim_z = s.size
            f.H = H
            f.R = R
            f.offset = h_bar * (s.c0 + s.D @ (a * self._u))
        self.actuator_imm.update(z)

    def estimate(self) -> FloatArray:
        """The actuator IMM's combined estimate (as :meth:`FdiPipeline.estimate`)."""
        out: FloatArray = np.array(self.actuator_imm.x, dtype=float)
        return out

    def probabilities(self) -> FloatArray:
        """Every bank's mode probabilities, in the pipeline's column order."""
        return np.concatenate([imm.mu for imm in self.sensor_imms] + [self.actuator_imm.mu])
