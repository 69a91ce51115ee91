"""Peer baseline of the FDI benchmark: one nominal Kalman filter with chi-square innovation gating.

This is the fault-handling approach of the open autopilots' estimators (PX4 EKF2, ArduPilot EKF3):
a *single* filter on the no-failure model, and before each measurement is fused a consistency check
of its innovation against the filter's own prediction. The check is the normalised innovation squared
(NIS, the "test ratio" of EKF2/EKF3 up to the gate scaling)

.. math::  \\epsilon = \\nu^\\top S^{-1} \\nu, \\qquad \\nu = z - (c_0 + C \\hat x + D u), \\qquad
           S = C P C^\\top + R,

compared with the chi-square quantile :math:`\\chi^2_{m}(p)` for the sensor's dimension ``m``
(Bar-Shalom, Li and Kirubarajan 2001, section 5.4.2: a consistent filter's NIS is
:math:`\\chi^2_m`-distributed). A sample whose NIS exceeds the gate is **rejected**: it is not fused.

Declaration. A sensor is *declared failed* once at least ``ceil(declare_fraction * W)`` of its last
``W`` samples were rejected, with ``W = max(min_window_samples, ceil(window_s * rate))`` (a sliding
window counted in the sensor's own samples, so it spans about ``window_s`` of vehicle time at every
rate but never fewer than ``min_window_samples`` samples: 3 for the 3 Hz air data). It is *cleared*
once the window is full and at most ``floor(clear_fraction * W)`` of its samples were rejected. The
defaults (99.9 % gate, 0.3 s window, 60 % to declare, 20 % to clear) keep a healthy, consistent filter's
false declarations negligible (per-sample rejection probability 1e-3) and confirm a gross failure in
about 0.2 s at 25-100 Hz, 0.7 s at 3 Hz. Everything is in :class:`GateConfig`.

What it cannot do, by construction: it only knows "this sensor's samples disagree with the filter". It
does not identify *how* a sensor failed (no signal, one channel, noisy: its events carry the mode
:data:`BASELINE_MODE`), and an actuator failure can only show up as model mismatch, i.e. as declared
sensor failures. It does not reset its state to a sensor after long rejection (EKF2/EKF3 do, after
several seconds); in the benchmark's windows that would only matter after a false declaration.

The filter runs on the same model as the IMM (``Ad``, ``Bd``, ``Q = process_noise_scale * Qd``, the
affine sensor models ``c0, C, D, R``, the same initial covariance) and follows the same time and
command convention as :class:`fdi_monitor.fdi.pipeline.FdiPipeline`: it predicts on the base-rate
grid ``t_k = t0 + k dt`` with the command held over each period and applies a sample taken at ``t`` at
the first grid time ``>= t``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from fdi_monitor.errors import InputError
from fdi_monitor.fdi import kernels
from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.samples import ActuatorCommand, Sample
from fdi_monitor.model.monitor_config import FdiConfig
from fdi_monitor.model.vehicle import VehicleModel

FloatArray = NDArray[np.float64]

#: The mode label of the baseline's events: it detects, it does not identify.
BASELINE_MODE: Final = "innovation_gate"
_TICK_EPS: Final = 1e-6


@numba.njit(cache=True, nogil=True)
def _gate_update(
    x: FloatArray, P: FloatArray, c0: FloatArray, C: FloatArray, D: FloatArray, r: FloatArray,
    z: FloatArray, u: FloatArray, threshold: float, xt: FloatArray, Pt: FloatArray,
) -> float:  # pragma: no cover - compiled
    """Gate one sample and fuse it when it passes; returns its NIS.

    Channel-by-channel Kalman update of a copy (``xt``, ``Pt``) of the state. With diagonal ``R`` the
    sequential scalar innovations ``e_i`` (each against the state updated with the channels before it)
    and their variances ``s_i`` whiten the vector innovation (they are its Cholesky factorisation), so
    ``sum e_i^2 / s_i = nu' S^-1 nu`` exactly: the gate is decided without forming or inverting ``S``.
    The covariance update ``P - (P c)(P c)' / s`` is written to both triangles, so exactly symmetric.
    The copy is written back to ``x``, ``P`` only when the NIS is within ``threshold``.
    """
    n = x.shape[0]
    xt[:] = x
    Pt[:, :] = P
    pc = np.empty(n)
    nis = 0.0
    for ch in range(C.shape[0]):
        pred = c0[ch]
        for k in range(n):
            pred += C[ch, k] * xt[k]
        for j in range(u.shape[0]):
            pred += D[ch, j] * u[j]
        e = z[ch] - pred
        for i in range(n):
            acc = 0.0
            for k in range(n):
                acc += Pt[i, k] * C[ch, k]
            pc[i] = acc
        s = r[ch]
        for i in range(n):
            s += C[ch, i] * pc[i]
        nis += e * e / s
        g = e / s
        for i in range(n):
            xt[i] += pc[i] * g
        for i in range(n):
            pi_s = pc[i] / s
            for j in range(i, n):
                v = Pt[i, j] - pi_s * pc[j]
                Pt[i, j] = v
                Pt[j, i] = v
    if nis <= threshold:
        x[:] = xt
        P[:, :] = Pt
    return nis


@dataclass(frozen=True)
class GateConfig:
    """Innovation gate and declaration logic of :class:`ChiSquareGatedKf`.

    Parameters
    ----------
    gate_probability
        Chi-square quantile of the gate, in (0, 1): a sample is rejected when its NIS exceeds
        ``chi2.ppf(gate_probability, m)``, ``m`` the sensor's number of channels.
    window_s
        Length of the sliding declaration window, in seconds of the sensor's own samples.
    min_window_samples
        Fewest samples in a window (slow sensors).
    declare_fraction
        Declare failed when at least this fraction of the window's samples was rejected, in (0, 1].
    clear_fraction
        Clear a declared failure when the window is full and at most this fraction was rejected; must
        be below ``declare_fraction`` (hysteresis).
    """

    gate_probability: float = 0.999
    window_s: float = 0.3
    min_window_samples: int = 3
    declare_fraction: float = 0.6
    clear_fraction: float = 0.2

    def __post_init__(self) -> None:
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"GateConfig.gate_probability: expected a number in (0, 1), got {self.gate_probability!r}")
        if not (math.isfinite(self.window_s) and self.window_s > 0.0):
            raise ValueError(f"GateConfig.window_s: expected a number > 0, got {self.window_s!r}")
        if self.min_window_samples < 1:
            raise ValueError(
                f"GateConfig.min_window_samples: expected an integer >= 1, got {self.min_window_samples!r}"
            )
        if not 0.0 < self.declare_fraction <= 1.0:
            raise ValueError(f"GateConfig.declare_fraction: expected a number in (0, 1], got {self.declare_fraction!r}")
        if not 0.0 <= self.clear_fraction < self.declare_fraction:
            raise ValueError(
                f"GateConfig.clear_fraction: expected a number in [0, declare_fraction ({self.declare_fraction})), "
                f"got {self.clear_fraction!r}"
            )


@dataclass(frozen=True)
class GateVerdict:
    """The gate's verdict on one sample: NIS, its threshold, and whether the sample was fused."""

    t_s: float
    nis: float
    threshold: float

    @property
    def test_ratio(self) -> float:
        """NIS over the gate (EKF2's test ratio): > 1 means rejected."""
        return self.nis / self.threshold

    @property
    def accepted(self) -> bool:
        return self.nis <= self.threshold


class _SensorGate:
    """Rows, gate threshold and declaration window of one sensor."""

    def __init__(self, model: VehicleModel, index: int, gate: GateConfig) -> None:
        s = model.sensors[index]
        self.name = s.name
        self.target = f"sensor:{s.name}"
        self.size = s.size
        self.c0 = np.ascontiguousarray(s.c0, dtype=float)
        self.C = np.ascontiguousarray(s.C, dtype=float)
        self.D = np.ascontiguousarray(s.D, dtype=float)
        self.r = np.square(np.asarray(s.sigma, dtype=float))
        self.threshold = float(chi2.ppf(gate.gate_probability, s.size))
        self.window = max(gate.min_window_samples, math.ceil(gate.window_s * s.rate_hz - 1e-9))
        self.declare_count = max(1, math.ceil(gate.declare_fraction * self.window - 1e-9))
        self.clear_count = math.floor(gate.clear_fraction * self.window + 1e-9)
        self._ring = [False] * self.window
        self._pos = 0
        self._seen = 0
        self.rejected_in_window = 0
        self.declared = False
        self.last_t: float | None = None

    def record(self, rejected: bool) -> bool | None:
        """Push one verdict; returns True when the sensor becomes declared, False when cleared."""
        old = self._ring[self._pos]
        self._ring[self._pos] = rejected
        self._pos = (self._pos + 1) % self.window
        self._seen += 1
        self.rejected_in_window += int(rejected) - int(old)
        if not self.declared and self.rejected_in_window >= self.declare_count:
            self.declared = True
            return True
        if self.declared and self._seen >= self.window and self.rejected_in_window <= self.clear_count:
            self.declared = False
            return False
        return None


class ChiSquareGatedKf:
    """One nominal Kalman filter with per-sensor chi-square gating and declaration (module docstring).

    The interface mirrors :class:`~fdi_monitor.fdi.pipeline.FdiPipeline` so one loop can drive both:
    :meth:`on_command`, :meth:`on_sample` / :meth:`on_samples` (returning the events they caused),
    :attr:`events`, :meth:`estimate`.

    Parameters
    ----------
    model
        The vehicle model (the monitor's, not the scattered plant).
    fdi
        The monitor's FDI configuration: ``process_noise_scale`` and ``initial_sigma`` are used so the
        baseline filter is tuned exactly like the IMM's no-failure models.
    gate
        Gate and declaration settings.
    """

    def __init__(self, model: VehicleModel, fdi: FdiConfig, gate: GateConfig | None = None) -> None:
        self.model = model
        self.gate = GateConfig() if gate is None else gate
        n = model.n_states
        self._Ad = np.ascontiguousarray(model.Ad, dtype=float)
        self._Bd = np.ascontiguousarray(model.Bd, dtype=float)
        self._Q = fdi.process_noise_scale * np.asarray(model.Qd, dtype=float)
        sigma0 = np.asarray(fdi.initial_sigma, dtype=float)
        if sigma0.shape != (n,):
            raise ValueError(f"FdiConfig.initial_sigma: expected {n} values, got {sigma0.size}")
        # stacked as one "model" so the IMM's compiled predict kernel serves the baseline too
        # the kernel's layout, the model axis last: (n, 1) and (n, n, 1); ``_x[0]``/``_P[0]`` view them
        self._xs = np.zeros((n, 1))
        self._Ps = np.diag(np.square(sigma0))[:, :, None].copy()
        self._x = self._xs.T
        self._P = self._Ps.transpose(2, 0, 1)
        self._u_eff = np.zeros((model.n_actuators, 1))  # the one model's effective input: the command
        self._var_max = np.square(fdi.max_sigma_factor * sigma0)  # the IMM's ceiling (kernels.predict)
        self._xt = np.empty(n)
        self._Pt = np.empty((n, n))
        self._gates = {s.name: _SensorGate(model, s.index, self.gate) for s in model.sensors}
        self._dt = model.dt_s
        self._t0: float | None = None
        self.k = 0
        self._u = np.zeros(model.n_actuators)
        self._u_next = np.zeros(model.n_actuators)
        self.events: list[Event] = []
        self.verdicts: dict[str, GateVerdict] = {}
        self.rejected_samples: dict[str, int] = dict.fromkeys(self._gates, 0)
        self.fused_samples: dict[str, int] = dict.fromkeys(self._gates, 0)

    # ------------------------------------------------------------------ time
    @property
    def t_s(self) -> float:
        """Vehicle time of the filter's state."""
        return (self._t0 or 0.0) + self.k * self._dt

    def _start(self, t_s: float) -> None:
        if self._t0 is None:
            self._t0 = t_s

    def advance_to(self, t_s: float) -> None:
        """Predict tick by tick up to the first grid time ``>= t_s``: ``x <- Ad x + Bd u``,
        ``P <- Ad P Ad' + Q`` (symmetrised)."""
        self._start(t_s)
        t0 = self._t0 if self._t0 is not None else t_s
        target_k = math.ceil((t_s - t0) / self._dt - _TICK_EPS)
        while self.k < target_k:
            self._u = self._u_next
            self._u_eff[:, 0] = self._u
            kernels.predict(self._xs, self._Ps, self._Ad, self._Bd, self._Q, self._u_eff, self._var_max)
            self.k += 1

    # ------------------------------------------------------------------ input
    def on_command(self, command: ActuatorCommand) -> None:
        """A commanded actuator perturbation (rad), applying from ``command.t_s`` on."""
        if command.delta_rad.shape != (self.model.n_actuators,):
            raise InputError(
                f"actuator command at t={command.t_s}: expected {self.model.n_actuators} values, "
                f"got {command.delta_rad.shape[0]}"
            )
        self._start(command.t_s)
        self._u_next = command.delta_rad

    def on_sample(self, sample: Sample) -> list[Event]:
        """Gate one sample; fuse it when it passes; returns the declare/clear event it caused, if any."""
        g = self._gates.get(sample.sensor)
        if g is None:
            raise InputError(f"sample at t={sample.t_s}: unknown sensor {sample.sensor!r}")
        if sample.z.shape != (g.size,):
            raise InputError(f"sample of {sample.sensor!r} at t={sample.t_s}: expected {g.size} values")
        if g.last_t is not None and sample.t_s <= g.last_t:
            raise InputError(f"sample of {sample.sensor!r} at t={sample.t_s}: not after its previous sample")
        g.last_t = sample.t_s
        self.advance_to(sample.t_s)
        nis = _gate_update(
            self._x[0], self._P[0], g.c0, g.C, g.D, g.r, sample.z, self._u, g.threshold, self._xt, self._Pt
        )
        verdict = GateVerdict(self.t_s, float(nis), g.threshold)
        self.verdicts[g.name] = verdict
        rejected = not verdict.accepted
        if rejected:
            self.rejected_samples[g.name] += 1
        else:
            self.fused_samples[g.name] += 1
        change = g.record(rejected)
        if change is None:
            return []
        event = Event(self.t_s, "declared" if change else "cleared", g.target, BASELINE_MODE, verdict.test_ratio)
        self.events.append(event)
        return [event]

    def on_samples(self, samples: Sequence[Sample]) -> list[Event]:
        out: list[Event] = []
        for s in samples:
            out.extend(self.on_sample(s))
        return out

    # ------------------------------------------------------------------ outputs
    def estimate(self) -> FloatArray:
        """The filter's state estimate (perturbation from trim) at :attr:`t_s`."""
        out: FloatArray = self._x[0].copy()
        return out

    def covariance(self) -> FloatArray:
        """The filter's state covariance at :attr:`t_s`."""
        out: FloatArray = self._P[0].copy()
        return out

    def declared(self) -> tuple[str, ...]:
        """Targets (``sensor:<name>``) currently declared failed."""
        return tuple(g.target for g in self._gates.values() if g.declared)

    def window_sizes(self) -> dict[str, tuple[int, int, int]]:
        """Per sensor: window length, rejections to declare, most rejections to clear (in samples)."""
        return {name: (g.window, g.declare_count, g.clear_count) for name, g in self._gates.items()}
