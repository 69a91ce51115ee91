"""The MQTT outbox's policies without a broker or an event loop: event order and drop-oldest, in-flight
eviction, the fault set's versions, the indicators' rate limit, JSON payloads."""

from __future__ import annotations

import json
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fdi_monitor.fdi.decision import Event
from fdi_monitor.live.mqtt import COUNTER_NAMES
from fdi_monitor.live.outbox import MqttOutbox, dumps


def _box(capacity: int = 3, interval_s: float = 0.2) -> tuple[MqttOutbox, dict[str, int], list[int]]:
    counters = dict.fromkeys(COUNTER_NAMES, 0)
    wakes: list[int] = []
    box = MqttOutbox(event_buffer=capacity, indicator_min_interval_s=interval_s, counters=counters,
                     on_change=lambda: wakes.append(1))
    return box, counters, wakes


def _event(i: int) -> Event:
    return Event(0.01 * i, "declared", f"sensor:s{i}", "no_signal", 0.9)


def _deliver_all(box: MqttOutbox) -> list[str]:
    out = []
    while (head := box.next_event()) is not None:
        seq, payload = head
        box.sending(seq)
        box.sent(seq, delivered=True)
        out.append(json.loads(payload)["target"])
    return out


def test_events_in_order_and_the_oldest_dropped_when_full() -> None:
    box, counters, wakes = _box(capacity=3)
    for i in range(5):
        box.publish_event(_event(i))
    assert len(wakes) == 5 and box.events_pending == 3 and counters["events_dropped"] == 2
    assert _deliver_all(box) == ["sensor:s2", "sensor:s3", "sensor:s4"]
    assert counters["events_published"] == 3 and box.events_pending == 0
    assert not box.drained  # the initial (empty) fault set is still to be sent


def test_a_failed_publish_keeps_the_event_for_the_next_session() -> None:
    box, counters, _ = _box()
    box.publish_event(_event(0))
    seq, payload = box.next_event() or (None, b"")
    assert seq == 0
    box.sending(0)
    box.sent(0, delivered=False)
    assert box.events_pending == 1 and counters["events_published"] == 0
    assert box.next_event() == (0, payload)  # the same event again, first


def test_evicted_while_in_flight_is_counted_by_the_publish_outcome() -> None:
    for delivered in (True, False):
        box, counters, _ = _box(capacity=2)
        box.publish_event(_event(0))
        assert box.next_event() is not None
        box.sending(0)
        box.publish_event(_event(1))
        box.publish_event(_event(2))  # evicts event 0 while it is in flight: not counted yet
        assert counters["events_dropped"] == 0 and box.events_pending == 2
        box.sent(0, delivered=delivered)
        assert (counters["events_dropped"], counters["events_published"]) == ((0, 1) if delivered else (1, 0))
        assert box.events_pending == 2  # the events behind it are left alone
        assert _deliver_all(box) == ["sensor:s1", "sensor:s2"]


def test_faults_due_on_change_only_and_again_after_a_reconnect() -> None:
    box, counters, _ = _box()
    first = box.faults_due()
    assert first is not None and json.loads(first[1]) == {"t_s": None, "active": []}  # overwrites a stale set
    box.faults_sent(first[0])
    assert box.faults_due() is None
    box.set_faults(4.04, [("sensor:ahrs", "no_signal")])
    box.set_faults(4.05, [("sensor:ahrs", "no_signal")])  # same set: no new version
    due = box.faults_due()
    assert due is not None
    assert json.loads(due[1]) == {"t_s": 4.04, "active": [{"target": "sensor:ahrs", "mode": "no_signal"}]}
    box.faults_sent(due[0])
    assert box.faults_due() is None and counters["faults_published"] == 2
    box.faults_resend()
    assert box.faults_due() == due


def test_indicators_newest_wins_at_most_once_per_interval() -> None:
    box, counters, wakes = _box(interval_s=0.2)
    assert box.indicator_delay_s(0.0) is None
    box.set_indicators(1.0, {"a": 1.0})
    box.set_indicators(1.1, {"a": 2.0})  # replaces the unsent one; no second wake-up
    assert len(wakes) == 1
    payload = box.indicators_due(10.0)
    assert payload is not None and json.loads(payload) == {"t_s": 1.1, "values": {"a": 2.0}}
    box.indicators_sent()
    box.set_indicators(1.2, {"a": 3.0})
    delay = box.indicator_delay_s(10.05)
    assert delay is not None and math.isclose(delay, 0.15, abs_tol=1e-9)
    assert box.indicators_due(10.1) is None           # too soon
    assert box.indicators_due(10.2) is not None       # the interval has passed
    assert counters["indicators_published"] == 1


def test_bad_input_is_counted_never_raised() -> None:
    box, counters, _ = _box()
    box.set_faults(1.0, [("only-one",)])  # type: ignore[list-item]
    box.set_indicators(1.0, None)  # type: ignore[arg-type]
    box.publish_event({"t_s": object()})  # accepted, found out when serialised
    assert counters["events_invalid"] == 2
    assert box.next_event() is None and counters["events_invalid"] == 3 and box.events_pending == 0


@settings(max_examples=50, deadline=None)
@given(st.dictionaries(st.text(max_size=5), st.one_of(st.floats(), st.integers(), st.none(), st.text(max_size=5)),
                       max_size=6))
def test_payloads_are_standard_json_whatever_the_floats(values: dict[str, object]) -> None:
    payload = dumps({"t_s": np.float64("nan"), "values": values})

    def refuse(constant: str) -> object:
        raise AssertionError(f"non-standard JSON constant {constant} in {payload!r}")

    decoded = json.loads(payload, parse_constant=refuse)  # NaN / Infinity are not JSON: other parsers refuse them
    assert decoded["t_s"] is None
    for k, v in values.items():
        assert decoded["values"][k] == (None if isinstance(v, float) and not math.isfinite(v) else v)
