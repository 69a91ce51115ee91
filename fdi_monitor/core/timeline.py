"""The vehicle's timeline: telling a reboot or a long link gap from a bad time stamp.

Vehicle time (the messages' time fields) drives the filter, so a time stamp that jumps matters: the
vehicle rebooted (time restarts near zero), or the link was down for a while (time jumps ahead), or
one packet is simply wrong (a corrupt or spoofed stamp hours away). The first two need the filter
re-initialised; the last must not touch it. :class:`Timeline` tells them apart by confirmation: a time
off the current timeline (more than ``back_s`` behind its latest time, or more than ``gap_s`` ahead)
is held as a candidate, and only ``confirm`` consecutive off-timeline times that agree with each other
(each within ``back_s`` behind / ``gap_s`` ahead of the candidate's latest) switch the timeline. Any
time on the current timeline cancels the candidate, so a stray stamp, or a stranger interleaving
stamps with the vehicle's, is dropped and counted rather than followed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

__all__ = ["Timeline", "TimelinePolicy", "Verdict"]

Verdict = Literal["ok", "held", "switched"]


@dataclass(frozen=True)
class TimelinePolicy:
    """``gap_s``: the largest forward step (s of vehicle time) still on the timeline; ``back_s``: the
    largest backward step (messages of different streams arrive slightly out of order);
    ``confirm``: consecutive agreeing off-timeline times that switch to a new timeline."""

    gap_s: float = 1.0
    back_s: float = 1.0
    confirm: int = 5

    def __post_init__(self) -> None:
        if not (self.gap_s > 0 and self.back_s >= 0 and math.isfinite(self.gap_s) and math.isfinite(self.back_s)):
            raise ValueError(f"timeline policy: expected gap_s > 0 and back_s >= 0, got {self.gap_s}, {self.back_s}")
        if self.confirm < 1:
            raise ValueError(f"timeline policy: expected confirm >= 1, got {self.confirm}")


class Timeline:
    """Classifies each vehicle time stamp (finite, seconds) as on the timeline, held, or switching."""

    def __init__(self, policy: TimelinePolicy | None = None) -> None:
        self.policy = policy or TimelinePolicy()
        self.latest: float | None = None
        self.switched_from: float | None = None   # the old timeline's latest time, after a switch
        self._candidate: float | None = None
        self._agreeing = 0

    def _near(self, t_s: float, ref: float) -> bool:
        return ref - self.policy.back_s <= t_s <= ref + self.policy.gap_s

    def check(self, t_s: float) -> Verdict:
        """``"ok"``: use it; ``"held"``: drop it (off the timeline, not confirmed); ``"switched"``: the
        timeline restarted at this time (``switched_from`` holds the old one's latest time): re-initialise,
        then use it."""
        if self.latest is None or self._near(t_s, self.latest):
            self.latest = t_s if self.latest is None else max(self.latest, t_s)
            self._candidate, self._agreeing = None, 0
            return "ok"
        if self._candidate is not None and self._near(t_s, self._candidate):
            self._candidate = max(self._candidate, t_s)
            self._agreeing += 1
        else:
            self._candidate, self._agreeing = t_s, 1
        if self._agreeing < self.policy.confirm:
            return "held"
        self.switched_from, self.latest = self.latest, self._candidate
        self._candidate, self._agreeing = None, 0
        return "switched"
