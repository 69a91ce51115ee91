"""Declare / clear decisions from a bank's posteriors, with thresholds and confirmation times.

Per bank at most one failure is declared at a time (the hypotheses of one bank are mutually
exclusive). A failure hypothesis is **declared** once it has been the most probable failure mode with
posterior >= ``declare_probability`` for ``declare_confirm_s`` of vehicle time, counted from the first
evaluation at which it crossed; a declared failure is **cleared** once its posterior has stayed below
``clear_probability`` for ``clear_confirm_s``. The two thresholds give hysteresis, the two times
debounce. If another failure mode of the same bank is confirmed while one is declared, the old one is
cleared and the new one declared at the same instant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from fdi_monitor.core.hypotheses import Bank
from fdi_monitor.core.monitor_config import DecisionConfig

Action = Literal["declared", "cleared"]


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
    """The declare/clear state machine of one bank."""

    def __init__(self, bank: Bank, config: DecisionConfig) -> None:
        self.bank = bank
        self.config = config
        self.declared: int | None = None
        self._candidate: int | None = None
        self._candidate_since = 0.0
        self._clear_since: float | None = None

    def evaluate(self, t_s: float, mu: NDArray[np.float64]) -> list[Event]:
        cfg = self.config
        events: list[Event] = []
        failures = mu[1:]
        best = int(np.argmax(failures)) + 1
        if mu[best] >= cfg.declare_probability and best != self.declared:
            if self._candidate != best:
                self._candidate, self._candidate_since = best, t_s
            if t_s - self._candidate_since >= cfg.declare_confirm_s - 1e-9:
                if self.declared is not None:
                    events.append(self._event(t_s, "cleared", self.declared, mu))
                events.append(self._event(t_s, "declared", best, mu))
                self.declared, self._candidate, self._clear_since = best, None, None
        elif self._candidate is not None and (mu[self._candidate] < cfg.declare_probability or best != self._candidate):
            self._candidate = None
        if self.declared is not None and not events:
            if mu[self.declared] < cfg.clear_probability:
                if self._clear_since is None:
                    self._clear_since = t_s
                if t_s - self._clear_since >= cfg.clear_confirm_s - 1e-9:
                    events.append(self._event(t_s, "cleared", self.declared, mu))
                    self.declared, self._clear_since = None, None
            else:
                self._clear_since = None
        return events

    def _event(self, t_s: float, action: Action, index: int, mu: NDArray[np.float64]) -> Event:
        h = self.bank.hypotheses[index]
        return Event(t_s, action, h.target, h.label, float(mu[index]))
