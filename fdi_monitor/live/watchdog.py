"""Silence by wall clock: with the link down no vehicle time arrives, so the pipeline cannot find its
sensors stale by vehicle time. A sensor silent for its stale limit in wall-clock time is reported
stale here (not failed; nothing else changes), and cleared by its next sample as usual. Only while
nothing arrives from the vehicle and nothing waits in the inbox: a link that is alive but slow to be
processed (a busy machine) is not a silent one, and per-sensor silence on a live link is the
pipeline's to find by vehicle time.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["SilenceWatchdog"]


class SilenceWatchdog:
    """Remembers when each sensor's latest sample arrived (monotonic seconds)."""

    def __init__(self, limit_s: Callable[[str], float]) -> None:
        self._limit_s = limit_s
        self._heard: dict[str, float] = {}

    def heard(self, sensor: str, now: float) -> None:
        self._heard[sensor] = now

    def forget(self) -> None:
        """A new timeline: its sensors are watched from their first sample on."""
        self._heard.clear()

    def silent(self, now: float, *, vehicle_heard: float, backlog: int) -> list[str]:
        """The sensors silent for longer than their limit while the vehicle itself was too."""
        if backlog:
            return []
        return [s for s, t in self._heard.items()
                if now - t > self._limit_s(s) and now - vehicle_heard > self._limit_s(s)]
