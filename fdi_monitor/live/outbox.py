"""What the MQTT output has to say, and in which order: pure state, no broker, no asyncio.

:class:`MqttOutbox` is the half of :class:`~fdi_monitor.live.mqtt.MqttPublisher` that the FDI loop
talks to. The producer side (:meth:`~MqttOutbox.publish_event`, :meth:`~MqttOutbox.set_faults`,
:meth:`~MqttOutbox.set_indicators`) is O(1), never blocks and never raises; the consumer side (the
publisher's session loop) asks what is due and reports how each publish ended. The policies
(docs/mqtt.md):

- **Events**: a buffer of at most ``event_buffer``; when full the OLDEST is dropped and counted
  (``events_dropped``). An event leaves the buffer only once its publish completed (at least once, in
  order). The head may be evicted while its publish waits for the PUBACK: it is then counted as
  published if the publish completes and as dropped if it fails, never both.
- **Faults**: the active fault set, versioned; due once after every change (and, by the publisher,
  again after every reconnect).
- **Indicators**: only the newest set is kept; due at most once per ``indicator_min_interval_s``.
- Payloads are compact JSON; non-finite floats become ``null``.
"""

from __future__ import annotations

import json
import logging
import math
import numbers
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fdi_monitor.fdi.decision import Event

__all__ = ["MqttOutbox", "dumps"]

log = logging.getLogger("fdi_monitor.live.mqtt")


class MqttOutbox:
    """The buffered events, fault set and indicators of one vehicle's MQTT output."""

    def __init__(self, *, event_buffer: int, indicator_min_interval_s: float, counters: dict[str, int],
                 on_change: Callable[[], None] = lambda: None) -> None:
        self._capacity = event_buffer
        self._interval_s = indicator_min_interval_s
        self._counters = counters
        self._on_change = on_change
        # Events are numbered in production order; the head of the buffer has number
        # _next_seq - len(_events) (removals only ever happen at the head), which identifies the
        # in-flight event even if it is evicted while its publish is waiting for the PUBACK.
        # A buffered event is the Event itself (it is frozen) or a private copy of the caller's mapping,
        # serialised only when sent: publish_event allocates nothing for an Event, evictions cost nothing.
        self._events: deque[Event | dict[str, object]] = deque()
        self._next_seq = 0
        self._inflight_seq: int | None = None
        self._inflight_evicted = False
        self._faults_t_s: float | None = None
        self._faults: tuple[tuple[str, str], ...] = ()
        self._faults_version = 0
        self._faults_sent_version = -1
        self._indicators: tuple[float, dict[str, float]] | None = None
        self._indicators_sent_at = -math.inf

    # ---- producer side (the FDI loop) ---------------------------------------------------------------
    @property
    def events_pending(self) -> int:
        """Events buffered and not yet acknowledged."""
        return len(self._events)

    def publish_event(self, event: Event | Mapping[str, object]) -> None:
        """Queue one event (an :class:`Event` or its ``as_dict()``). Never blocks or raises."""
        if isinstance(event, Mapping):
            try:
                event = dict(event)  # the caller may reuse its dict
            except Exception:  # the FDI loop must never see an exception from here
                self._counters["events_invalid"] += 1
                log.exception("MQTT: unusable event %r dropped", event)
                return
        if len(self._events) >= self._capacity:
            if self._next_seq - len(self._events) == self._inflight_seq:
                self._inflight_evicted = True  # counted as dropped only if its publish then fails
            else:
                self._counters["events_dropped"] += 1
            self._events.popleft()
        self._events.append(event)
        self._next_seq += 1
        self._on_change()

    def set_faults(self, t_s: float, active: Iterable[tuple[str, str]]) -> None:
        """Record the active fault set, ``(target, mode)`` pairs; due if it changed."""
        try:
            faults = tuple((str(target), str(mode)) for target, mode in active)
            t = float(t_s)
        except Exception:  # never raise into the FDI loop
            self._counters["events_invalid"] += 1
            log.exception("MQTT: unusable fault set %r dropped", active)
            return
        if faults != self._faults:
            self._faults_t_s, self._faults = t, faults
            self._faults_version += 1
            self._on_change()

    def set_indicators(self, t_s: float, values: Mapping[str, float]) -> None:
        """Offer the latest indicator values; replaces any unsent older set. Never blocks or raises."""
        try:
            latest = (float(t_s), dict(values))
        except Exception:
            self._counters["events_invalid"] += 1
            log.exception("MQTT: unusable indicators %r dropped", values)
            return
        was_pending = self._indicators is not None
        self._indicators = latest
        if not was_pending:  # an already pending set means the sender already has a timer running
            self._on_change()

    # ---- consumer side (the session loop) -----------------------------------------------------------
    def next_event(self) -> tuple[int, bytes] | None:
        """The head event's number and payload, or None when none is buffered. An event that cannot be
        serialised is dropped and counted (``events_invalid``) here."""
        while self._events:
            event, seq = self._events[0], self._next_seq - len(self._events)
            try:
                return seq, dumps(event if isinstance(event, dict) else event.as_dict())
            except Exception:  # a bad event must not end the session; drop it and say so
                log.exception("MQTT: event %r is not serialisable; dropped", event)
                self._counters["events_invalid"] += 1
                self._events.popleft()
        return None

    def sending(self, seq: int) -> None:
        """Event ``seq`` is being published (it stays buffered until :meth:`sent`)."""
        self._inflight_seq, self._inflight_evicted = seq, False

    def sent(self, seq: int, *, delivered: bool) -> None:
        """The publish of event ``seq`` ended: acknowledged (``delivered``) or failed."""
        if self._inflight_evicted and not delivered:
            self._counters["events_dropped"] += 1
        self._inflight_seq, self._inflight_evicted = None, False
        if not delivered:
            return
        self._counters["events_published"] += 1
        if self._events and self._next_seq - len(self._events) == seq:  # unless evicted meanwhile
            self._events.popleft()

    def faults_due(self) -> tuple[int, bytes] | None:
        """``(version, payload)`` of the fault set if it changed since last sent, else None."""
        if self._faults_sent_version == self._faults_version:
            return None
        payload = dumps({
            "t_s": None if self._faults_t_s is None else round(self._faults_t_s, 6),
            "active": [{"target": target, "mode": mode} for target, mode in self._faults],
        })
        return self._faults_version, payload

    def faults_sent(self, version: int) -> None:
        self._faults_sent_version = version
        self._counters["faults_published"] += 1

    def faults_resend(self) -> None:
        """After a reconnect the retained set is sent again (a broker without persistence forgets it)."""
        self._faults_sent_version = -1

    def indicator_delay_s(self, now: float) -> float | None:
        """Seconds until the pending indicators may go out; None when none are pending."""
        if self._indicators is None:
            return None
        return max(self._indicators_sent_at + self._interval_s - now, 0.0)

    def indicators_due(self, now: float) -> bytes | None:
        """The pending indicators' payload if they may go out at ``now`` (they are then taken)."""
        if self._indicators is None or self.indicator_delay_s(now) != 0.0:
            return None
        t_s, values = self._indicators
        self._indicators = None
        self._indicators_sent_at = now
        return dumps({"t_s": t_s, "values": values})

    def indicators_sent(self) -> None:
        self._counters["indicators_published"] += 1

    @property
    def drained(self) -> bool:
        """No event and no fault-set change waits."""
        return not self._events and self._faults_sent_version == self._faults_version


def _json_value(value: object) -> object:
    """A JSON-safe scalar: non-finite floats become None, numpy scalars plain numbers, others stay."""
    if value is None or isinstance(value, str | bool | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, Mapping):
        return {str(k): _json_value(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_value(v) for v in value]
    return value  # json.dumps will reject it, and the caller counts it as invalid


def dumps(fields: Mapping[str, object]) -> bytes:
    """Compact standard JSON (no NaN or Infinity: non-finite floats become ``null``)."""
    return json.dumps(_json_value(fields), separators=(",", ":"), allow_nan=False).encode()
