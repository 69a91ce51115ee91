"""Declare / clear decisions from a bank's posteriors, with thresholds and confirmation times.

Per bank at most one failure is declared at a time (the hypotheses of one bank are mutually
exclusive); see :class:`BankDecision` for the rules. The two thresholds give hysteresis, the two
confirmation times (vehicle time, from the first evaluation past the threshold) debounce.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.fdi.hypotheses import Bank
from fdi_monitor.model.monitor_config import DecisionConfig

Action = Literal["declared", "cleared"]
_EPS = 1e-9  # times and probabilities within this of a threshold count as reaching it


@dataclass(frozen=True)
class Event:
    """A failure event, as result.json, STATUSTEXT and MQTT carry it."""

    t_s: float
    action: Action
    target: str         # "sensor:ahrs", "actuator:lon_L"
    mode: str           # "no_signal", "channel:theta", "noisy", "floating", "stale"
    probability: float

    def as_dict(self) -> dict[str, object]:
        return {
            "t_s": round(self.t_s, 6),
            "action": self.action,
            "target": self.target,
            "mode": self.mode,
            "probability": round(self.probability, 6),
        }


class BankDecision:
    """The declare/clear state machine of one bank.

    Hypotheses that fail the same target form a group (a sensor bank: all its failure modes; the
    actuator bank: one group per actuator). A target is declared when its group's posterior mass stays
    >= ``declare_probability`` for ``declare_confirm_s``, with the group's most probable mode as the
    mode: a dead accelerometer whose y channel reads about zero in hover (so ``no_signal`` and
    ``channel:az`` explain the data equally) is still declared failed. The declared mode changes only
    when another mode *alone* reaches ``declare_probability`` for the confirmation time (a cleared and
    a declared event at the same instant), so near-ties do not flip-flop. A declared target is cleared
    when its group's mass stays below ``clear_probability`` for ``clear_confirm_s``. Event
    probabilities are the group mass (declared, cleared) or the mode's probability (mode changes).
    """

    def __init__(self, bank: Bank, config: DecisionConfig) -> None:
        self.bank = bank
        self.config = config
        targets = [h.target for h in bank.hypotheses]
        self._group = [
            np.array([j for j in range(1, len(targets)) if targets[j] == targets[i]]) for i in range(len(targets))
        ]
        self.declared: int | None = None
        self._candidate: int | None = None      # group representative (a mode index) being confirmed
        self._candidate_since = 0.0
        self._switch: int | None = None         # a mode of the declared target being confirmed
        self._switch_since = 0.0
        self._clear_since: float | None = None
        # evaluate's common case ("no target can reach the threshold"), as a bound on log mu[0]; the
        # margin (far above exp's rounding) makes it imply evaluate's own test, so the result is the same
        self._log_quiet = math.log(1.0 - (config.declare_probability - _EPS)) + 1e-12

    def group_mass(self, mu: NDArray[np.float64], index: int) -> float:
        """The posterior mass of every failure mode of hypothesis ``index``'s target."""
        return float(mu[self._group[index]].sum())

    @property
    def recovering(self) -> bool:
        """A declared target whose mass is below the clear threshold, waiting out the clear
        confirmation: the bank already believes the failure has ended."""
        return self.declared is not None and self._clear_since is not None

    def evaluate_log(self, t_s: float, log_mu: NDArray[np.float64], *, hold: bool = False) -> list[Event]:
        """:meth:`evaluate` on log-probabilities, without the exponentials in the common case."""
        if self.declared is None and log_mu[0] > self._log_quiet:
            self._candidate = None
            return []
        return self.evaluate(t_s, np.exp(log_mu), hold=hold)

    def evaluate(self, t_s: float, mu: NDArray[np.float64], *, hold: bool = False) -> list[Event]:
        """The events of this evaluation. With ``hold``, no new target is declared and none is being
        confirmed (a candidate starts afresh once the hold ends); clearing and mode changes go on."""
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
            elif self.group_mass(mu, best) >= cfg.declare_probability:
                if self._candidate is None or hyps[self._candidate].target != hyps[best].target:
                    self._candidate, self._candidate_since = best, t_s
                if t_s - self._candidate_since >= cfg.declare_confirm_s - eps:
                    if declared is not None:
                        events.append(self._event(t_s, "cleared", declared, self.group_mass(mu, declared)))
                    events.append(self._event(t_s, "declared", best, self.group_mass(mu, best)))
                    self.declared, self._candidate, self._switch, self._clear_since = best, None, None, None
                    return events
            else:
                self._candidate = None
        else:
            self._candidate = None
            # a mode change within the declared target
            if best != declared and mu[best] >= cfg.declare_probability:
                if self._switch != best:
                    self._switch, self._switch_since = best, t_s
                if t_s - self._switch_since >= cfg.declare_confirm_s - eps:
                    events.append(self._event(t_s, "cleared", declared, float(mu[declared])))
                    events.append(self._event(t_s, "declared", best, float(mu[best])))
                    self.declared, self._switch, self._clear_since = best, None, None
                    return events
            else:
                self._switch = None
        if self.declared is not None:
            mass = self.group_mass(mu, self.declared)
            if mass < cfg.clear_probability:
                if self._clear_since is None:
                    self._clear_since = t_s
                if t_s - self._clear_since >= cfg.clear_confirm_s - eps:
                    events.append(self._event(t_s, "cleared", self.declared, mass))
                    self.declared, self._clear_since, self._switch = None, None, None
            else:
                self._clear_since = None
        return events

    def _event(self, t_s: float, action: Action, index: int, probability: float) -> Event:
        h = self.bank.hypotheses[index]
        return Event(t_s, action, h.target, h.label, probability)
