"""Probing: a designed auxiliary signal on the actuators the controller never moves (active FDI).

In hover the LQR barely moves the flaperons and the elevator, and the cyclics only a little, so the
actuator bank's "floating" hypothesis of such an actuator predicts almost the same measurements as the
nominal one and cannot be told from it. The MM-FTC adds a small signal to those actuators; every model
of the actuator bank predicts with the commanded input, probe included (the pipeline gets the command
as sent), so a model in which the actuator does nothing predicts the probe's effect missing and the
data decide. Where the vehicle has redundant effectors the probe is cancelled through them: each probed
actuator's direction is chosen in (or near) the null space of the healthy ``B``, so the healthy aircraft
barely feels it, while a failed actuator leaves its share uncancelled (Boskovic, Redding and Mehra 2007;
Campbell and Nikoukhah 2004).

Everything comes from the vehicle model (:func:`design_probe`):

- **Which actuators** (``targets``): those whose *natural excitation information* is below
  ``starved_information_per_s``. In the process-noise-limited regime a known extra acceleration ``b u_j``
  in turbulence of power spectral density ``Qc`` carries ``u_j^2 b' Qc^-1 b`` of Fisher information
  per second; under the nominal LQR closed loop in hover ``E[u_j^2]`` is ``K P K'`` with
  ``P`` the closed loop's stationary covariance (discrete Lyapunov equation). On the bundled Eagle-Eye:
  collectives 34 /s, cyclics 4.3 /s, elevator 0.002 /s, flaperons 0.0002 /s, which is the order of the
  measured detection delays (0.1 s, 1.1-1.6 s, never, never).
- **How much** (``amplitudes_rad``): a sine of amplitude ``a`` adds ``a^2 b' Qc^-1 b / 2`` per second,
  so each target gets the amplitude that tops its information up to ``information_per_s``. The
  expected delay of a sequential test falls as ``1 / information`` (``ln(1/alpha) / D``).
- **Cancellation** (``directions``): for target ``j``, ``v = argmin |Qc^-1/2 B v|^2 + lambda |H^-1 v|^2``
  with ``v_j = 1`` (``H`` the actuators' half-travels; ``lambda`` small, so an exact null-space
  direction is taken where the travel allows one and a least-effect compromise otherwise).
- **Distinguishable**: target ``k`` is a sine at its own frequency ``frequency_hz + k
  frequency_step_hz``, so the floating hypotheses of two actuators sharing a direction still predict
  different signals.
- The whole probe is scaled down, if need be, so that its peak stays within ``max_travel_fraction`` of
  every actuator's half-travel; and at run time it yields to the controller: a target is scaled down
  while the controller's own command leaves less room to the travel limits than the probe's peak (a
  reconfigured controller that needs a flaperon's whole travel, after a collective floated, gets it).

Gating (:class:`ProbeGenerator`): ``off`` (no probe), ``always``, or ``auto``, a built-in test: every
target is probed for ``auto_burst_s`` out of every ``auto_period_s`` of vehicle time, and besides while
the FDI's failure mass on it (the MM-FTC's blend target for that actuator's controller) is at least
``auto_on_mass`` and for ``auto_hold_s`` after, so a burst that finds a failure goes on until the FDI
has decided. (The failure mass alone cannot start the probe: without excitation there is no evidence,
and the posterior of an unexcited actuator's failure sits at the prior, about 5e-4 here.) The probe
fades in and out over ``_RAMP_S``. The core takes the FDI's output as numbers (``failure_mass``) and
never imports the FDI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.control.lqr import LqrGain, augmented_system
from fdi_monitor.errors import ConfigError
from fdi_monitor.model.monitor_config import ProbeConfig
from fdi_monitor.model.vehicle import VehicleModel

__all__ = ["DEFAULT_PROBE", "PROBE_MODES", "ProbeDesign", "ProbeGenerator", "ProbeMode", "check_probe_mode",
           "design_probe", "effective_inputs", "make_probe", "natural_information"]

FloatArray = NDArray[np.float64]
ProbeMode = Literal["off", "auto", "always"]
PROBE_MODES: tuple[ProbeMode, ...] = ("off", "auto", "always")
#: ``--probe``'s default (benchmarks/results/probe.md says why)
DEFAULT_PROBE: ProbeMode = "always"
#: the probe fades in and out over this time (a switched-on sine would step the actuators)
_RAMP_S = 0.05
#: an actuator cancels a probed one only if its authority (weighted effect at full travel) is at least this
#: many times the probed one's: a comparable effector would spend its own travel (its own probe's) on it
_CANCEL_AUTHORITY = 2.0
#: cancellation regularisation, relative to the target's own weighted effect at full travel: the price of
#: moving a cancelling effector through its travel. Small enough that the flaperons' effect is cancelled
#: almost exactly (through the collectives and cyclics: 4 % of it is left), large enough that the cyclics
#: and the elevator, whose cancellation runs through the flaperons' small authority, are cancelled only
#: in part (half of their effect is left) rather than at several times their own travel
_LAMBDA = 1e-2


def check_probe_mode(mode: str, what: str = "--probe") -> ProbeMode:
    """``mode`` if it is one of :data:`PROBE_MODES`; else :class:`ConfigError` naming ``what``."""
    for m in PROBE_MODES:
        if mode == m:
            return m
    raise ConfigError(f"{what}: expected one of {', '.join(PROBE_MODES)}, got {mode!r}")


def _noise_weight(model: VehicleModel) -> FloatArray:
    """``Qc^-1`` on the states turbulence drives (zero elsewhere: a state without process noise is one
    the filter predicts exactly, and the model's B has no entry there for the bundled vehicle)."""
    q = np.diag(model.Qc).copy()
    w = np.zeros_like(q)
    w[q > 0] = 1.0 / q[q > 0]
    return w


def effective_inputs(model: VehicleModel) -> FloatArray:
    """``B`` as the states turbulence drives see it: a pure actuator-lag state (one that only its own
    command drives, ``x_i' = (u_j - x_i) / tau``: row ``i`` of ``A`` zero but for ``A_ii < 0``, row ``i`` of
    ``B`` zero but for ``B_ij``) is replaced by its static effect (a lag passes its command at the low
    frequencies that matter here): column ``j`` gains ``A[:, i] (-B_ij / A_ii)`` and loses row ``i``. A
    model without such states (the Eagle-Eye) keeps its ``B``; a generated JSBSim model, whose commands
    reach the airframe only through lags, gets the airframe's own control derivatives (without this
    every throttle and rudder information measure is zero: their lags have no process noise)."""
    A = np.asarray(model.A, dtype=np.float64)
    out: FloatArray = np.array(model.B, dtype=np.float64)
    for i in range(A.shape[0]):
        drivers = np.flatnonzero(model.B[i])
        if len(drivers) == 1 and A[i, i] < 0.0 and np.count_nonzero(A[i]) == 1:
            j = int(drivers[0])
            out[:, j] += A[:, i] * (-float(model.B[i, j]) / float(A[i, i]))
            out[i, j] = 0.0
    return out


def natural_information(model: VehicleModel, nominal: LqrGain) -> FloatArray:
    """Per actuator, the Fisher information per second its own motion under the nominal LQR closed loop
    in hover gives about its effectiveness: ``E[u_j^2] b_j' Qc^-1 b_j`` (module docstring)."""
    import scipy.linalg  # here: the command line imports this module for its option names

    spec = model.spec.controller
    phi, gamma = augmented_system(model, spec, model.Bd)
    idx = list(nominal.state_index)
    n = len(idx)
    qz = np.zeros((n + 1, n + 1))
    qz[:n, :n] = model.Qd[np.ix_(idx, idx)]
    closed = phi - gamma @ nominal.K
    P = scipy.linalg.solve_discrete_lyapunov(closed, qz)
    var_u = np.diag(nominal.K @ P @ nominal.K.T)
    w = _noise_weight(model)
    out: FloatArray = var_u * ((effective_inputs(model) ** 2) * w[:, None]).sum(axis=0)
    return out


@dataclass(frozen=True)
class ProbeDesign:
    """The designed probe: ``u_probe(t) = sum_k directions[:, k] sin(2 pi frequencies_hz[k] t)``."""

    targets: tuple[int, ...]          # probed actuators (indices), in the order of their frequencies
    natural_information_per_s: FloatArray   # per actuator (all of them)
    amplitudes_rad: FloatArray        # per target: its own deflection amplitude
    directions: FloatArray            # (actuators, targets): deflection per unit sine, rad (amplitude in)
    frequencies_hz: FloatArray        # per target
    scales: FloatArray                # per target: the travel limit's reduction (1: none)
    low: FloatArray                   # the actuators' travel (perturbation from trim, rad)
    high: FloatArray

    def residual(self, model: VehicleModel) -> FloatArray:
        """The probe's effect through the healthy model: ``B @ directions`` (states x targets, state
        derivative per unit sine)."""
        out: FloatArray = effective_inputs(model) @ self.directions
        return out


def design_probe(model: VehicleModel, nominal: LqrGain, settings: ProbeConfig) -> ProbeDesign:
    """Design the probe from the vehicle model (module docstring). A vehicle with no starved actuator
    gets an empty design (no targets: the probe is zero)."""
    natural = natural_information(model, nominal)
    m = model.n_actuators
    w = _noise_weight(model)
    B = effective_inputs(model)
    half = 0.5 * (np.asarray(model.actuators.high) - np.asarray(model.actuators.low))
    G = B.T @ (w[:, None] * B)                 # b_i' Qc^-1 b_k
    # an actuator acting only on states the model drives with no turbulence has no such information
    # measure (G_jj = 0); it is not probed
    targets = [int(j) for j in np.flatnonzero((natural < settings.starved_information_per_s) & (np.diag(G) > 0))]
    authority = np.diag(G) * half ** 2       # weighted effect at full travel
    directions = np.zeros((m, len(targets)))
    amplitudes = np.zeros(len(targets))
    for k, j in enumerate(targets):
        own = float(G[j, j])
        deficit = max(settings.information_per_s - float(natural[j]), 0.0)
        amplitudes[k] = math.sqrt(2.0 * deficit / own)
        # v = e_j + E z over the cancelling actuators, in travel fractions: minimise the weighted effect
        # plus lambda |z / half|^2 (normal equations of a small symmetric positive-definite system)
        others = [i for i in range(m) if i != j and authority[i] >= _CANCEL_AUTHORITY * authority[j]]
        lam = _LAMBDA * own * half[j] ** 2
        v = np.zeros(m)
        v[j] = 1.0
        if others:
            lhs = G[np.ix_(others, others)] + lam * np.diag(1.0 / half[others] ** 2)
            v[others] = -np.linalg.solve(lhs, G[others, j])
        directions[:, k] = amplitudes[k] * v
    # the travel limit: while an actuator's peak (every target's share at once) exceeds it, scale down
    # the targets that use it (the others keep their amplitude)
    limit = settings.max_travel_fraction * half
    scales = np.ones(len(targets))
    for _ in range(4 * m):
        peak = np.abs(directions * scales).sum(axis=1)
        over = peak / limit
        worst = int(np.argmax(over))
        if not len(targets) or over[worst] <= 1.0 + 1e-12:
            break
        users = np.abs(directions[worst]) > 0.0
        scales[users] /= over[worst]
    # distinct frequencies; the highest to the targets whose effect is cancelled least (the effect on the
    # attitude of an acceleration falls with the square of the frequency)
    residual = np.linalg.norm(np.sqrt(w)[:, None] * (B @ directions), axis=0)
    order = np.argsort(residual, kind="stable")        # least residual first: lowest frequency
    freqs: FloatArray = np.empty(len(targets))
    freqs[order] = settings.frequency_hz + settings.frequency_step_hz * np.arange(len(targets), dtype=np.float64)
    if len(targets) and float(freqs.max()) >= 0.5 / model.dt_s:
        raise ConfigError(
            f"probe: the highest probe frequency {float(freqs.max()):g} Hz is not below the control rate's "
            f"Nyquist frequency {0.5 / model.dt_s:g} Hz (frequency_hz, frequency_step_hz)"
        )
    low = np.asarray(model.actuators.low, dtype=np.float64)
    high = np.asarray(model.actuators.high, dtype=np.float64)
    return ProbeDesign(tuple(targets), natural, amplitudes * scales, directions * scales, freqs, scales, low, high)


class ProbeGenerator:
    """The probe signal, gated. :meth:`signal` once per control period."""

    def __init__(self, design: ProbeDesign, mode: ProbeMode, settings: ProbeConfig) -> None:
        self.design = design
        self.mode = check_probe_mode(mode)
        self.settings = settings
        n = len(design.targets)
        self._targets = np.array(design.targets, dtype=np.int64)
        self._envelope = np.zeros(n)
        self._last_uncertain_s = np.full(n, -math.inf)
        self._last_t: float | None = None
        self._uses = np.abs(design.directions) > 0.0            # (actuators, targets)
        self._peak = np.abs(design.directions).sum(axis=1)      # the whole probe's peak per actuator
        #: per target, the amplitude factor of the latest period (envelope x yield to the controller)
        self.headroom_scale = np.zeros(n)

    @property
    def active(self) -> NDArray[np.bool_]:
        """Per target: is it being probed (envelope above zero)?"""
        out: NDArray[np.bool_] = self._envelope > 0.0
        return out

    def signal(self, t_s: float, failure_mass: FloatArray, base: FloatArray | None = None) -> FloatArray:
        """The probe (rad, per actuator) for the period starting at ``t_s``. ``failure_mass[j]``: the
        FDI's failure mass on actuator ``j`` (used by ``auto``). ``base``: the controller's own command
        for the period; the probe yields to it: each target is scaled down (whole, so its cancellation
        holds) as far as needed for the probe's peak to fit between ``base`` and the travel limits of the
        actuators its direction moves (a reconfigured controller that needs a flaperon's whole travel,
        after a collective floated, gets it: the probe there would cost it authority)."""
        d = self.design
        out = np.zeros(d.directions.shape[0])
        if self.mode == "off" or not len(d.targets):
            return out
        dt = 0.0 if self._last_t is None else max(t_s - self._last_t, 0.0)
        self._last_t = t_s
        if self.mode == "always":
            want = np.ones(len(d.targets))
        else:
            st = self.settings
            mass = np.asarray(failure_mass, dtype=float)[self._targets]
            self._last_uncertain_s[mass >= st.auto_on_mass] = t_s
            burst = st.auto_period_s > 0 and math.fmod(t_s, st.auto_period_s) < st.auto_burst_s
            want = ((t_s - self._last_uncertain_s <= st.auto_hold_s) | burst).astype(float)
        step = dt / _RAMP_S if dt > 0 else 1.0
        self._envelope += np.clip(want - self._envelope, -step, step)
        amplitude = self._envelope.copy()
        if base is not None:
            b = np.asarray(base, dtype=np.float64)
            room = np.clip(np.minimum(d.high - b, b - d.low), 0.0, None)
            ratio = np.divide(room, self._peak, out=np.full_like(room, np.inf), where=self._peak > 0.0)
            fit = np.where(self._uses, ratio[:, None], np.inf).min(axis=0)
            amplitude *= np.minimum(fit, 1.0)
        self.headroom_scale = amplitude
        phase = np.sin(2.0 * np.pi * d.frequencies_hz * t_s)
        out = d.directions @ (amplitude * phase)
        return out


def make_probe(model: VehicleModel, nominal: LqrGain, settings: ProbeConfig, mode: str) -> ProbeGenerator | None:
    """The probe for ``--probe mode``: None for ``off`` (the MM-FTC as without probing), else a
    :class:`ProbeGenerator` on :func:`design_probe`'s design. A bad mode is a :class:`ConfigError`."""
    checked = check_probe_mode(mode)
    if checked == "off":
        return None
    return ProbeGenerator(design_probe(model, nominal, settings), checked, settings)
