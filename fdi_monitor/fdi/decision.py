"""Declare / clear decisions from a bank's posteriors, with thresholds and confirmation times.

Per bank at most one failure is declared at a time (the hypotheses of one bank are mutually
exclusive); see :class:`BankDecision` for the rules. The two thresholds give hysteresis, the two
confirmation times (vehicle time, from the first evaluation past the threshold) debounce, and the mode
rules make the named mode one a pilot can act on: named once settled, changed at most
``max_mode_changes`` times per declaration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.fdi.hypotheses import Bank
from fdi_monitor.model.monitor_config import DecisionConfig, FdiConfig
from fdi_monitor.model.vehicle import VehicleModel

Action = Literal["declared", "cleared", "held"]
_EPS = 1e-9  # times and probabilities within this of a threshold count as reaching it


@dataclass(frozen=True)
class Event:
    """A failure event, as result.json, STATUSTEXT and MQTT carry it. ``effectiveness``: for mode
    ``loss``, the estimated remaining effectiveness of the actuator (the probability-weighted grid
    value); None otherwise (and then absent from :meth:`as_dict`)."""

    t_s: float
    action: Action
    target: str         # "sensor:ahrs", "actuator:lon_L"
    mode: str           # "no_signal", "channel:theta", "noisy", "floating", "stuck", "loss", "stale", ...
    probability: float
    effectiveness: float | None = None

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {
            "t_s": round(self.t_s, 6),
            "action": self.action,
            "target": self.target,
            "mode": self.mode,
            "probability": round(self.probability, 6),
        }
        if self.effectiveness is not None:
            out["effectiveness"] = round(self.effectiveness, 6)
        return out

    @property
    def text(self) -> str:
        """The STATUSTEXT line: ``FDI sensor:ahrs no_signal p=0.99``, ``FDI actuator:lon_L loss p=0.97
        eff=0.50``, ``FDI sensor:ahrs no_signal cleared p=0.00``, ``FDI sensor:air_data bias:h held p=0.97``."""
        verb = "" if self.action == "declared" else f" {self.action}"
        eff = "" if self.effectiveness is None else f" eff={self.effectiveness:.2f}"
        return f"FDI {self.target} {self.mode}{verb} p={self.probability:.2f}{eff}"


def offset_information(model: VehicleModel, fdi: FdiConfig) -> NDArray[np.float64]:
    """Per actuator ``j``, the Fisher information per second, per rad^2, that the data carry about a
    constant offset of its position: the offset ``delta`` adds the constant acceleration ``b_j delta``
    against the turbulence of power spectral density ``Qc`` and the constant reading ``D_j delta`` to
    every sensor's samples, so two models whose actuator sits ``delta`` apart separate at
    ``0.5 delta^2 g_j`` nats per second (the Kullback-Leibler rate of a known mean shift), with
    ``g_j = b_j' Qc^-1 b_j + sum_sensors rate D_j' R^-1 D_j`` (``Qc^-1`` on the states turbulence
    drives; ``R`` the filter's measurement variance). Process-noise limited: an upper bound on what the
    filter, which sees the states through noisy sensors, can gain."""
    q = np.diag(model.Qc)
    w = np.zeros_like(q)
    w[q > 0] = 1.0 / q[q > 0]
    g: NDArray[np.float64] = ((model.B ** 2) * w[:, None]).sum(axis=0)
    for s in model.sensors:
        r = np.square(s.sigma) * fdi.variance_scale(s.name)
        g = g + ((s.D ** 2) / r[:, None]).sum(axis=0) / s.period_s
    return g


def stuck_fold_rad(model: VehicleModel, fdi: FdiConfig, config: DecisionConfig) -> NDArray[np.float64]:
    """Per actuator, how far from its floating position a stuck actuator's held position may be and
    still be named ``floating``: the two then predict the data alike, within what the decisions could
    resolve while naming the mode. Within ``mode_wait_s`` (the longest the naming waits for a settled
    mode) a held offset ``delta`` separates the two by ``0.5 mode_wait_s delta^2 g_j`` nats
    (:func:`offset_information`); a mode is settled at ``mode_share`` of the mass, odds of
    ``L = ln(mode_share / (1 - mode_share))``; so the two count as one while
    ``delta <= sqrt(2 L / (mode_wait_s g_j))`` (Eagle-Eye: flaperons 4.4 deg, cyclics 0.7 deg,
    collectives 0.2 deg). An actuator without an information measure (its effect reaches only states
    without turbulence and no sensor directly) keeps ``stuck_near_trim_fraction`` of its half-travel."""
    half = 0.5 * (np.asarray(model.actuators.high, dtype=float) - np.asarray(model.actuators.low, dtype=float))
    out: NDArray[np.float64] = config.stuck_near_trim_fraction * half
    odds, window = settled_odds(config), config.mode_wait_s
    if window <= 0.0 or odds <= 0.0:
        return out
    g = offset_information(model, fdi)
    known = g > 0.0
    out[known] = np.sqrt(2.0 * odds / (window * g[known]))
    return out


def confirmation_s(config: DecisionConfig, mass: float, base_s: float) -> float:
    """How long a target's mass must have held ``declare_probability``: ``base_s`` when it is now at
    ``declare_strong_probability``, else at least ``declare_weak_confirm_s``."""
    if mass < config.declare_strong_probability - _EPS:
        return max(base_s, config.declare_weak_confirm_s)
    return base_s


def settled_odds(config: DecisionConfig) -> float:
    """``ln(mode_share / (1 - mode_share))``: the log-odds at which a mode is settled (0 when a mode
    never needs to lead, ``inf`` when it must hold all the mass)."""
    share = config.mode_share
    if share <= 0.5:
        return 0.0
    return math.inf if share >= 1.0 else math.log(share / (1.0 - share))


class BankDecision:
    """The declare/clear state machine of one bank.

    Hypotheses that fail the same target form a group (a sensor bank: all its failure modes; the
    actuator bank: one group per actuator); within a group, hypotheses with the same event mode (the
    points of a ``loss`` grid) form one mode.

    * **Declare**: a target is declared when its group's posterior mass reaches ``declare_probability``
      and its mode has settled (the leading mode holds ``mode_share`` of the group's mass), once
      confirmed: it has stayed at or above ``declare_probability`` for ``declare_confirm_s`` and is now at
      ``declare_strong_probability``, or it has stayed there for ``declare_weak_confirm_s``. A brief excursion
      of a weakly observed hypothesis (a cyclic's ``loss`` while the controller counters a gust: 0.96
      for 0.1 s) is not a failure; strong evidence still decides in ``declare_confirm_s``. At the onset
      of a total AHRS failure ``channel:psi`` leads for about 0.2 s (the heading jumps, roll and pitch
      read about zero either way) before ``no_signal`` takes over; it is not named meanwhile. Modes the
      data cannot tell apart (a dead accelerometer: ``no_signal`` and ``channel:az``) never settle:
      after ``mode_wait_s`` of confirmed mass the leading mode is named.
    * **Mode change**: the declared mode changes only when another mode holds ``mode_switch_share``
      of the group's mass for ``mode_switch_confirm_s``, at most ``max_mode_changes`` times per
      declaration (a cleared and a declared event at the same instant).
    * **Clear**: when the group's mass stays below ``clear_probability`` for ``clear_confirm_s``.
    * **Frozen sensors**: a sensor bank (``period_s`` given) confirms a frozen mode (``stuck``,
      ``stuck:<c>``) after ``frozen_confirm_samples`` sample periods where that is shorter than
      ``declare_confirm_s``: an exact repeat of the previous reading is decisive evidence at once.

    Event probabilities are the group mass (declared, cleared) or the mode's mass (mode changes).
    """

    def __init__(self, bank: Bank, config: DecisionConfig, period_s: float | None = None) -> None:
        self.bank = bank
        self.config = config
        hyps = bank.hypotheses
        #: the confirmation of a frozen sensor mode (:attr:`DecisionConfig.frozen_confirm_samples`)
        self._frozen_confirm_s = (config.declare_confirm_s if period_s is None
                                  else min(config.declare_confirm_s, config.frozen_confirm_samples * period_s))
        targets = [h.target for h in hyps]
        self._group = [
            np.array([j for j in range(1, len(targets)) if targets[j] == targets[i]]) for i in range(len(targets))
        ]
        # the modes of each hypothesis's group: (mode name, member indices), in bank order
        self._modes: list[list[tuple[str, NDArray[np.intp]]]] = []
        for i in range(len(hyps)):
            names: list[str] = []
            for j in self._group[i]:
                if hyps[j].mode not in names:
                    names.append(hyps[j].mode)
            self._modes.append([(m, np.array([j for j in self._group[i] if hyps[j].mode == m], dtype=np.intp))
                                for m in names])
        self._grid = np.array([math.nan if h.grid is None else h.grid for h in hyps])
        self.declared: int | None = None       # a hypothesis of the declared target and mode
        self.mode: str | None = None           # the declared mode
        self.mode_changes = 0
        self._candidate: int | None = None      # group representative (a mode index) being confirmed
        self._candidate_since = 0.0
        self._switch: str | None = None         # a mode of the declared target being confirmed
        self._switch_since = 0.0
        self._clear_since: float | None = None
        #: vehicle time of this bank's latest "cleared" event of a whole failure (not a mode change)
        self.last_cleared_s = -math.inf
        # evaluate's common case ("no target can reach the threshold"), as a bound on log mu[0]; the
        # margin (far above exp's rounding) makes it imply evaluate's own test, so the result is the same
        self._log_quiet = math.log(1.0 - (config.declare_probability - _EPS)) + 1e-12

    @property
    def quiet(self) -> float:
        """A bound on ``log mu[0]`` above which (and with nothing declared) no evaluation can declare."""
        return self._log_quiet

    def group_mass(self, mu: NDArray[np.float64], index: int) -> float:
        """The posterior mass of every failure mode of hypothesis ``index``'s target."""
        return float(mu[self._group[index]].sum())

    def leading_mode(self, mu: NDArray[np.float64], index: int) -> tuple[str, float, int]:
        """The most probable mode of ``index``'s target: its name, mass and most probable member."""
        best_name, best_mass, best_member = "", -1.0, index
        for name, members in self._modes[index]:
            mass = float(mu[members].sum())
            if mass > best_mass:
                best_name, best_mass = name, mass
                best_member = int(members[int(np.argmax(mu[members]))])
        return best_name, best_mass, best_member

    def effectiveness(self, mu: NDArray[np.float64], index: int) -> float | None:
        """For a grid mode (``loss``): the probability-weighted grid value of ``index``'s mode."""
        if math.isnan(self._grid[index]):
            return None
        mode = self.bank.hypotheses[index].mode
        members = next(m for name, m in self._modes[index] if name == mode)
        w = mu[members]
        total = float(w.sum())
        return float(self._grid[members].mean()) if total <= 0.0 else float(w @ self._grid[members] / total)

    @property
    def recovering(self) -> bool:
        """A declared target whose mass is below the clear threshold, waiting out the clear
        confirmation: the bank already believes the failure has ended."""
        return self.declared is not None and self._clear_since is not None

    def evaluate_log(self, t_s: float, log_mu: NDArray[np.float64], *, hold: bool = False,
                     barred: NDArray[np.bool_] | None = None) -> list[Event]:
        """:meth:`evaluate` on log-probabilities, without the exponentials in the common case."""
        if self.declared is None and log_mu[0] > self._log_quiet:
            self._candidate = None
            return []
        return self.evaluate(t_s, np.exp(log_mu), hold=hold, barred=barred)

    def evaluate(self, t_s: float, mu: NDArray[np.float64], *, hold: bool = False,
                 barred: NDArray[np.bool_] | None = None) -> list[Event]:
        """The events of this evaluation. With ``hold``, no new target is declared and none is being
        confirmed (a candidate starts afresh once the hold ends); clearing and mode changes go on. With
        ``barred`` (one flag per hypothesis), a new target whose leading mode is barred is not declared
        meanwhile (its mass still counts: it is declared as soon as an unbarred mode leads)."""
        cfg = self.config
        eps = _EPS
        if self.declared is None and 1.0 - float(mu[0]) < cfg.declare_probability - eps:
            # the common case, exactly: no target's mass (at most 1 - mu[0]) can reach the threshold
            self._candidate = None
            return []
        events: list[Event] = []
        best = int(np.argmax(mu[1:])) + 1
        declared = self.declared
        hyps = self.bank.hypotheses
        same_target = declared is not None and hyps[best].target == hyps[declared].target
        if declared is None or not same_target:
            # a (new) target
            if hold:
                self._candidate = None
            elif (mass := self.group_mass(mu, best)) >= cfg.declare_probability - eps:
                if self._candidate is None or hyps[self._candidate].target != hyps[best].target:
                    self._candidate, self._candidate_since = best, t_s
                waited = t_s - self._candidate_since
                mode, mode_mass, member = self.leading_mode(mu, best)
                settled = mode_mass >= cfg.mode_share * mass - eps or waited >= cfg.mode_wait_s - eps
                confirm_s = confirmation_s(cfg, mass, self._frozen_confirm_s if mode == "stuck"
                                           or mode.startswith("stuck:") else cfg.declare_confirm_s)
                if waited >= confirm_s - eps and settled and (barred is None or not barred[member]):
                    if declared is not None:
                        events.append(self._event(t_s, "cleared", declared, self.group_mass(mu, declared), mu))
                    events.append(self._event(t_s, "declared", member, mass, mu))
                    self.declared, self.mode, self.mode_changes = member, mode, 0
                    self._candidate, self._switch, self._clear_since = None, None, None
                    return events
            else:
                self._candidate = None
        elif declared is not None:
            self._candidate = None
            # a mode change within the declared target
            mass = self.group_mass(mu, declared)
            mode, mode_mass, member = self.leading_mode(mu, declared)
            if (mode != self.mode and self.mode_changes < cfg.max_mode_changes - eps
                    and mode_mass >= cfg.mode_switch_share * mass - eps and mass >= cfg.declare_probability - eps):
                if self._switch != mode:
                    self._switch, self._switch_since = mode, t_s
                if t_s - self._switch_since >= cfg.mode_switch_confirm_s - eps:
                    old = self.mode or hyps[declared].mode
                    old_mass = sum(float(mu[m].sum()) for name, m in self._modes[declared] if name == old)
                    events.append(self._event(t_s, "cleared", declared, old_mass, mu))
                    events.append(self._event(t_s, "declared", member, mode_mass, mu))
                    self.declared, self.mode, self._switch, self._clear_since = member, mode, None, None
                    self.mode_changes += 1
                    return events
            else:
                self._switch = None
        if self.declared is not None:
            mass = self.group_mass(mu, self.declared)
            if mass < cfg.clear_probability:
                if self._clear_since is None:
                    self._clear_since = t_s
                if t_s - self._clear_since >= cfg.clear_confirm_s - eps:
                    events.append(self._event(t_s, "cleared", self.declared, mass, mu))
                    self.declared, self.mode, self._clear_since, self._switch = None, None, None, None
                    self.last_cleared_s = t_s
            else:
                self._clear_since = None
        return events

    def _event(self, t_s: float, action: Action, index: int, probability: float,
               mu: NDArray[np.float64]) -> Event:
        h = self.bank.hypotheses[index]
        mode = self.mode if action == "cleared" and self.mode is not None and index == self.declared else h.mode
        return Event(t_s, action, h.target, mode, probability, self.effectiveness(mu, index))


class HeldWatch:
    """What a sensor bank sees that its decision may not declare: a ``held`` event.

    While another target's declared failure explains a sensor's drifts
    (:meth:`fdi_monitor.fdi.pipeline.FdiPipeline._explanation`), its drift modes are not declared; a
    second, real failure of that sensor then waits for the first to clear
    (benchmarks/results/second_failure.md). The bank still sees it: its failure mass (the
    ``<sensor>_fail`` indicator, less the biases below ``bias_min_sigma``) reaches
    ``declare_probability``. This reports that once, as an advisory event with action ``held``: the target,
    the leading mode at that moment (not a settled identification) and the mass, confirmed as a declaration
    is (``declare_confirm_s`` at the strong probability, else ``declare_weak_confirm_s``) and only while a
    drift mode leads (a frozen or silent sensor is declared anyway). It cannot tell a second failure from
    the first one's effect on this sensor: both are held. The episode ends, silently, once the mass has
    stayed below ``clear_probability`` for ``clear_confirm_s``, or (the pipeline's :meth:`reset`) when the bank
    declares or nothing explains its drifts any more; a new episode may then be held again.
    """

    def __init__(self, decision: BankDecision, drift_modes: NDArray[np.bool_]) -> None:
        self._decision = decision
        self._drift = drift_modes
        self._since: float | None = None        # the mass at or above declare_probability since
        self._clear_since: float | None = None
        #: a held event was sent and its episode is not over
        self.held = False

    @property
    def busy(self) -> bool:
        """Whether :meth:`watch` must see every evaluation (a confirmation or an episode is under way)."""
        return self.held or self._since is not None

    def reset(self) -> None:
        self._since = self._clear_since = None
        self.held = False

    def watch(self, t_s: float, mu: NDArray[np.float64]) -> list[Event]:
        """The held event of this evaluation of the bank's posteriors ``mu``, if any."""
        cfg = self._decision.config
        mass = 1.0 - float(mu[0])
        if self.held:
            if mass >= cfg.clear_probability:
                self._clear_since = None
            elif self._clear_since is None:
                self._clear_since = t_s
            elif t_s - self._clear_since >= cfg.clear_confirm_s - _EPS:
                self.reset()
            return []
        if mass < cfg.declare_probability - _EPS:
            self._since = None
            return []
        if self._since is None:
            self._since = t_s
        if t_s - self._since < confirmation_s(cfg, mass, cfg.declare_confirm_s) - _EPS:
            return []
        mode, _, member = self._decision.leading_mode(mu, 1)
        if not self._drift[member]:
            return []
        self.held, self._since = True, None
        return [Event(t_s, "held", self._decision.bank.hypotheses[member].target, mode, mass)]
