"""The vehicle's timeline: telling a reboot or a long link gap from a bad time stamp.

Vehicle time (the messages' time fields) drives the filter, so a time stamp that jumps matters: the
vehicle rebooted (time restarts near zero), or the link was down for a while (time jumps ahead), or
one packet is simply wrong (a corrupt or spoofed stamp hours away). The first two need the filter
re-initialised; the last must not touch it. :class:`Timeline` tells them apart by confirmation: a time
off the current timeline (more than ``back_s`` behind its latest time, or more than ``gap_s`` ahead)
is held as a candidate, and only ``confirm`` consecutive off-timeline times that agree with each other
and show a running clock (each at most ``disorder_s`` behind and ``gap_s`` ahead of the candidate's
latest, together spanning at least ``min_span_s``) switch the timeline. Any time on the current timeline cancels the
candidate, so a stray stamp, a burst of one frozen stamp, or a stranger interleaving stamps with the
vehicle's, is dropped and counted rather than followed. (A stranger who can send a few consecutive
well-formed packets as the vehicle, with a running clock, can force a restart: a signed link is the
defence.)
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
    ``confirm``: consecutive off-timeline times that switch to a new timeline if they run like a clock:
    each at most ``disorder_s`` behind the candidate's latest, all spanning at least ``min_span_s``
    (20 stamps over 0.1 s by default: about 70 ms of the vehicle's data after a reboot)."""

    gap_s: float = 1.0
    back_s: float = 1.0
    confirm: int = 20
    min_span_s: float = 0.1
    disorder_s: float = 0.1

    def __post_init__(self) -> None:
        if not (self.gap_s > 0 and self.back_s >= 0 and math.isfinite(self.gap_s) and math.isfinite(self.back_s)):
            raise ValueError(f"timeline policy: expected gap_s > 0 and back_s >= 0, got {self.gap_s}, {self.back_s}")
        if not all(v >= 0 and math.isfinite(v) for v in (self.min_span_s, self.disorder_s)):
            raise ValueError(f"timeline policy: expected min_span_s, disorder_s >= 0, got "
                             f"{self.min_span_s}, {self.disorder_s}")
        if self.confirm < 1:
            raise ValueError(f"timeline policy: expected confirm >= 1, got {self.confirm}")


class Timeline:
    """Classifies each vehicle time stamp (finite, seconds) as on the timeline, held, or switching."""

    def __init__(self, policy: TimelinePolicy | None = None) -> None:
        self.policy = policy or TimelinePolicy()
        self.latest: float | None = None
        self.switched_from: float | None = None   # the old timeline's latest time, after a switch
        self._candidate: float | None = None
        self._candidate_first = 0.0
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
        cand = self._candidate
        if cand is not None and cand - self.policy.disorder_s <= t_s <= cand + self.policy.gap_s:
            latest = max(cand, t_s)
            self._candidate_first = min(self._candidate_first, t_s)
            self._agreeing += 1
        else:
            latest, self._candidate_first, self._agreeing = t_s, t_s, 1
        self._candidate = latest
        if self._agreeing < self.policy.confirm or latest - self._candidate_first < self.policy.min_span_s:
            return "held"
        self.switched_from, self.latest = self.latest, latest
        self._candidate, self._agreeing = None, 0
        return "switched"
