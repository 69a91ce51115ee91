"""MQTT output against a real broker (mosquitto, else amqtt) on 127.0.0.1 (tests/mqtt_broker.py), seen by
real aiomqtt subscribers.

Exactly-once across a broker outage is checked with a *persistent* subscriber: the broker runs with
persistence on, the subscriber connects with a fixed client id and ``clean_session=False`` and a QoS 1
subscription, so what the publisher sends while the subscriber is away (including while the broker
restarts) is queued for it and delivered when it comes back. Subscribing afresh after the restart would
race the publisher's reconnect (events delivered before the new subscription would be missed), and
counting alone would not tell a loss from a duplicate: every event carries its index in ``target``, and
the tests compare the whole received sequence with the produced one.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import math
import random
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path
from typing import Any

import aiomqtt
import pytest

from fdi_monitor.errors import ConfigError
from fdi_monitor.fdi.decision import Event
from fdi_monitor.live.mqtt import COUNTER_NAMES, MqttOptions, MqttPublisher
from tests.mqtt_broker import HOST, MosquittoBroker, free_tcp_port, make_broker

pytestmark = [pytest.mark.network, pytest.mark.timeout(10)]

ROOT = Path(__file__).resolve().parent.parent
SYSID = 7
STATUS, EVENTS, FAULTS, INDICATORS = (f"fdi/{SYSID}/{t}" for t in ("status", "events", "faults", "indicators"))
EVENT_FIELDS = ["t_s", "action", "target", "mode", "probability"]


# ---- fixtures and helpers ------------------------------------------------------------------------

@pytest.fixture
def broker(tmp_path: Path) -> Iterator[MosquittoBroker]:
    """A running broker without persistence (mosquitto, or amqtt where it is not installed)."""
    b = make_broker(tmp_path / "broker")
    b.start()
    yield b
    b.stop()


@pytest.fixture
def persistent_broker(tmp_path: Path) -> Iterator[MosquittoBroker]:
    """A broker with persistence on, NOT started: the test decides when it is up."""
    b = make_broker(tmp_path / "broker", persistence=True, extra_config=("max_queued_messages 20000",))
    yield b
    b.stop()


def options(port: int, **kw: Any) -> MqttOptions:
    return MqttOptions(host=HOST, port=port, sysid=SYSID, **kw)


def event(i: int) -> Event:
    """Event number ``i``; its index is in ``target`` so sequences can be compared."""
    return Event(0.01 * i, "declared" if i % 2 == 0 else "cleared", f"sensor:s{i}", "no_signal", 0.5 + i / 1e5)


async def wait_until(predicate: Callable[[], bool], timeout_s: float = 3.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not met within {timeout_s} s")
        await asyncio.sleep(0.01)


@contextlib.asynccontextmanager
async def running(publisher: MqttPublisher) -> AsyncIterator[asyncio.Task[None]]:
    """Run the publisher as a task; on exit stop it and require it to end within 5 s."""
    task = asyncio.create_task(publisher.run(), name="mqtt-under-test")
    try:
        yield task
    finally:
        publisher.stop()
        done, _ = await asyncio.wait({task}, timeout=5.0)
        if not done:
            task.cancel()
            await asyncio.wait({task}, timeout=5.0)
            raise AssertionError("publisher did not stop within 5 s")
        if not task.cancelled() and task.exception() is not None:
            raise AssertionError("publisher task failed") from task.exception()


class Subscriber:
    """Collects every message (with its arrival time) of one aiomqtt client."""

    def __init__(self, client: aiomqtt.Client) -> None:
        self.client = client
        self.received: list[tuple[float, aiomqtt.Message]] = []
        self.lost = False

    async def collect(self) -> None:
        try:
            async for m in self.client.messages:
                self.received.append((time.monotonic(), m))
        except aiomqtt.MqttError:
            self.lost = True  # broker went away

    def on(self, topic: str) -> list[aiomqtt.Message]:
        return [m for _, m in self.received if m.topic.matches(topic)]

    def texts(self, topic: str) -> list[str]:
        out = []
        for m in self.on(topic):
            assert isinstance(m.payload, bytes), type(m.payload)  # received payloads are always bytes
            out.append(m.payload.decode())
        return out

    def json(self, topic: str) -> list[Any]:
        return [json.loads(t) for t in self.texts(topic)]

    def targets(self) -> list[str]:
        return [d["target"] for d in self.json(EVENTS)]


def once(texts: list[str]) -> list[str]:
    """A retained message as a new subscriber sees it. mosquitto delivers it once; amqtt (the fallback
    broker) delivers it twice for one subscription. That is the broker's doing, not the publisher's,
    so only consecutive copies are merged: two different retained values still show."""
    return [t for i, t in enumerate(texts) if i == 0 or texts[i - 1] != t]


@contextlib.asynccontextmanager
async def subscribed(port: int, *topics: str, identifier: str | None = None,
                     clean_session: bool = True) -> AsyncIterator[Subscriber]:
    client = aiomqtt.Client(HOST, port, identifier=identifier, clean_session=clean_session, timeout=3)
    async with client:
        for topic in topics:
            await client.subscribe(topic, qos=1)
        sub = Subscriber(client)
        task = asyncio.create_task(sub.collect(), name="subscriber")
        try:
            yield sub
        finally:
            task.cancel()
            await asyncio.wait({task})


# ---- options -------------------------------------------------------------------------------------

@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"sysid": 0}, "sysid"),
        ({"port": 70000}, "port"),
        ({"event_buffer": 0}, "event_buffer"),
        ({"reconnect_min_s": 2.0, "reconnect_max_s": 1.0}, "reconnect_max_s"),
        ({"keepalive_s": 0}, "keepalive_s"),
        ({"indicator_min_interval_s": math.nan}, "indicator_min_interval_s"),
        ({"client_id": ""}, "client_id"),
    ],
)
def test_options_reject_bad_values_naming_the_field(kw: dict[str, Any], field: str) -> None:
    args: dict[str, Any] = {"host": HOST, "sysid": 1} | kw
    with pytest.raises(ConfigError, match=rf"MqttOptions\.{field}\b"):
        MqttOptions(**args)


def test_options_defaults() -> None:
    o = MqttOptions(host="broker", sysid=3)
    assert (o.port, o.event_buffer, o.indicator_min_interval_s, o.keepalive_s) == (1883, 1000, 0.2, 5)
    assert (o.reconnect_min_s, o.reconnect_max_s) == (0.5, 3.0)  # back within 3 s of a broker's return
    assert o.identifier == "fdi-monitor-3" and o.topic_prefix == "fdi/3"


def test_backoff_is_jittered_exponential_within_bounds() -> None:
    pub = MqttPublisher(MqttOptions(host=HOST, sysid=1), rng=random.Random(1))
    for failures, high in [(0, 1.0), (1, 2.0), (2, 3.0), (3, 3.0), (50, 3.0)]:
        delays = [pub._backoff_s(failures) for _ in range(200)]
        assert min(delays) >= 0.5 and max(delays) <= high
        assert max(delays) - min(delays) > 0.25 * (high - 0.5)  # really jittered


# ---- the non-blocking API without any broker ------------------------------------------------------

def test_api_never_raises_on_bad_input() -> None:
    pub = MqttPublisher(options(free_tcp_port()))
    pub.set_faults(1.0, [("only-one",)])  # type: ignore[list-item]
    pub.set_indicators(1.0, None)  # type: ignore[arg-type]
    pub.publish_event(object())  # type: ignore[arg-type]  # found out (and counted) when sent
    assert pub.counters["events_invalid"] == 2
    assert set(pub.counters) == set(COUNTER_NAMES)


def test_overflow_drops_oldest_and_counts_it() -> None:
    pub = MqttPublisher(options(free_tcp_port(), event_buffer=3))
    for i in range(5):
        pub.publish_event(event(i))
    assert pub.events_pending == 3
    assert pub.counters["events_dropped"] == 2


async def test_overflow_then_delivery_keeps_the_newest(broker: MosquittoBroker) -> None:
    pub = MqttPublisher(options(broker.port, event_buffer=3))
    for i in range(5):
        pub.publish_event(event(i))
    async with subscribed(broker.port, EVENTS) as sub, running(pub):
        await wait_until(lambda: len(sub.on(EVENTS)) >= 3, what="3 events")
        await asyncio.sleep(0.1)
        assert sub.targets() == ["sensor:s2", "sensor:s3", "sensor:s4"]
    assert pub.counters["events_dropped"] == 2 and pub.counters["events_published"] == 3


class GatedClient:
    """Stands in for aiomqtt.Client in white-box tests: each publish waits until the gate opens."""

    def __init__(self, fail: bool) -> None:
        self.fail = fail
        self.gate = asyncio.Event()
        self.sent: list[bytes] = []

    async def publish(self, topic: str, payload: bytes, *, qos: int, retain: bool, timeout: float) -> None:
        self.sent.append(payload)
        await self.gate.wait()
        if self.fail:
            raise aiomqtt.MqttError("connection lost")


@pytest.mark.parametrize("fail", [False, True])
async def test_evicting_the_in_flight_event_is_counted_by_its_outcome(fail: bool) -> None:
    """The oldest event may be evicted while its publish waits for the PUBACK: it is then counted as
    published if the PUBACK comes, as dropped if the publish fails, never both, and the events behind
    it are left alone."""
    pub = MqttPublisher(options(free_tcp_port(), event_buffer=2))
    client = GatedClient(fail)
    pub.publish_event(event(0))
    sender = asyncio.create_task(pub._send_events(client))  # type: ignore[arg-type]
    await wait_until(lambda: len(client.sent) == 1)
    pub.publish_event(event(1))
    pub.publish_event(event(2))  # evicts event 0, in flight
    assert pub.counters["events_dropped"] == 0 and pub.events_pending == 2
    client.gate.set()
    if fail:
        with pytest.raises(aiomqtt.MqttError):
            await sender
        assert (pub.counters["events_dropped"], pub.counters["events_published"], pub.events_pending) == (1, 0, 2)
    else:
        await sender
        assert (pub.counters["events_dropped"], pub.counters["events_published"], pub.events_pending) == (0, 3, 0)
        assert [json.loads(p)["target"] for p in client.sent] == ["sensor:s0", "sensor:s1", "sensor:s2"]


# ---- status and Will -----------------------------------------------------------------------------

async def test_status_online_retained_and_will_offline_when_the_process_dies(broker: MosquittoBroker) -> None:
    """A monitor process killed with SIGKILL sends no DISCONNECT: the broker publishes the Will."""
    code = (
        "import asyncio, sys\n"
        "from fdi_monitor.live.mqtt import MqttOptions, MqttPublisher\n"
        "o = MqttOptions(host='127.0.0.1', port=int(sys.argv[1]), sysid=int(sys.argv[2]))\n"
        "asyncio.run(MqttPublisher(o).run())\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(broker.port), str(SYSID)], cwd=ROOT)
    try:
        async with subscribed(broker.port, STATUS) as live:
            await wait_until(lambda: live.texts(STATUS)[-1:] == ["online"], 6.0, "online")
            async with subscribed(broker.port, STATUS) as late:
                await wait_until(lambda: bool(late.on(STATUS)), what="retained status")
                assert once(late.texts(STATUS)) == ["online"] and late.on(STATUS)[0].retain
            proc.kill()
            proc.wait(timeout=5)
            await wait_until(lambda: live.texts(STATUS)[-1:] == ["offline"], what="Will")
        async with subscribed(broker.port, STATUS) as after:
            await wait_until(lambda: bool(after.on(STATUS)), what="retained Will")
            assert once(after.texts(STATUS)) == ["offline"] and after.on(STATUS)[0].retain
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)


async def test_stop_drains_publishes_offline_and_returns(broker: MosquittoBroker) -> None:
    pub = MqttPublisher(options(broker.port))
    async with subscribed(broker.port, STATUS, EVENTS) as sub:
        async with running(pub) as task:
            await wait_until(lambda: pub.status == "connected")
            for i in range(20):
                pub.publish_event(event(i))
            pub.stop()
            await asyncio.wait_for(task, 3.0)
        assert pub.status == "disconnected"
        await wait_until(lambda: sub.texts(STATUS)[-1:] == ["offline"], what="offline")
        assert sub.targets() == [f"sensor:s{i}" for i in range(20)]
    assert pub.counters["disconnects"] == 0 and pub.events_pending == 0
    async with subscribed(broker.port, STATUS) as late:
        await wait_until(lambda: bool(late.on(STATUS)))
        assert once(late.texts(STATUS)) == ["offline"]


async def test_cancellation_publishes_offline_and_propagates(broker: MosquittoBroker) -> None:
    pub = MqttPublisher(options(broker.port))
    task = asyncio.create_task(pub.run())
    await wait_until(lambda: pub.status == "connected")
    async with subscribed(broker.port, STATUS) as sub:
        await wait_until(lambda: sub.texts(STATUS) == ["online"])
        t0 = time.monotonic()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert time.monotonic() - t0 < 1.0
        await wait_until(lambda: sub.texts(STATUS)[-1:] == ["offline"], what="offline")
    assert pub.status == "disconnected"


async def test_stop_while_broker_is_down_returns_promptly() -> None:
    pub = MqttPublisher(options(free_tcp_port()))
    task = asyncio.create_task(pub.run())
    await wait_until(lambda: pub.counters["connect_errors"] >= 1)
    t0 = time.monotonic()
    pub.stop()
    await asyncio.wait_for(task, 2.0)
    assert time.monotonic() - t0 < 0.5
    assert pub.counters["connects"] == 0


# ---- events, faults, indicators ------------------------------------------------------------------

async def test_events_arrive_in_order_with_exactly_the_event_fields(broker: MosquittoBroker) -> None:
    pub = MqttPublisher(options(broker.port))
    events = [event(i) for i in range(50)]
    nan_event = Event(9.0, "declared", "actuator:lon_L", "floating", math.nan)
    async with subscribed(broker.port, EVENTS) as sub, running(pub):
        await wait_until(lambda: pub.status == "connected")
        for e in events:
            pub.publish_event(e)
        pub.publish_event(object())  # type: ignore[arg-type]  # skipped and counted, not fatal
        pub.publish_event(events[3].as_dict())  # the dict form is accepted too
        pub.publish_event(nan_event)
        await wait_until(lambda: len(sub.on(EVENTS)) >= 52, what="52 events")
        await asyncio.sleep(0.1)
        got = sub.json(EVENTS)
        assert len(got) == 52
        assert got[:51] == [e.as_dict() for e in events] + [events[3].as_dict()]
        assert all(list(d) == EVENT_FIELDS for d in got)
        assert got[51]["probability"] is None  # NaN is not JSON; it is sent as null
        assert {m.qos for m in sub.on(EVENTS)} == {1}
        assert not any(m.retain for m in sub.on(EVENTS))
    c = pub.counters
    assert (c["events_published"], c["events_invalid"], c["publish_errors"], c["disconnects"]) == (52, 1, 0, 0)


async def test_faults_retained_published_on_change_only(broker: MosquittoBroker) -> None:
    pub = MqttPublisher(options(broker.port))
    active = [("sensor:gps_speed", "no_signal"), ("actuator:lon_L", "floating")]
    async with running(pub):
        await wait_until(lambda: pub.counters["faults_published"] == 1, what="initial empty fault set")
        pub.set_faults(3.5, active)
        pub.set_faults(3.6, list(active))  # same set: no new message
        await wait_until(lambda: pub.counters["faults_published"] == 2)
        await asyncio.sleep(0.1)
        assert pub.counters["faults_published"] == 2
        async with subscribed(broker.port, FAULTS) as late:
            await wait_until(lambda: bool(late.on(FAULTS)), what="retained faults")
            assert late.on(FAULTS)[0].retain
            assert late.json(FAULTS) == [{
                "t_s": 3.5,
                "active": [{"target": "sensor:gps_speed", "mode": "no_signal"},
                           {"target": "actuator:lon_L", "mode": "floating"}],
            }]
            pub.set_faults(7.0, [])
            await wait_until(lambda: len(late.on(FAULTS)) == 2)
            assert late.json(FAULTS)[1] == {"t_s": 7.0, "active": []}


async def test_indicators_rate_limited_newest_wins(broker: MosquittoBroker) -> None:
    interval_s = 0.2
    pub = MqttPublisher(options(broker.port, indicator_min_interval_s=interval_s))
    async with subscribed(broker.port, INDICATORS) as sub, running(pub):
        await wait_until(lambda: pub.status == "connected")
        t0 = time.monotonic()
        for i in range(100):
            pub.set_indicators(0.001 * i, {"sensor:ahrs": i / 100, "log_lik": -math.inf})
            await asyncio.sleep(0.001)
        burst_s = time.monotonic() - t0
        await asyncio.sleep(2 * interval_s + 0.1)
        got = sub.json(INDICATORS)
        times = [t for t, m in sub.received if m.topic.matches(INDICATORS)]
    # One at once, then at most one per interval; whatever was newest when a slot opened.
    assert 1 <= len(got) <= 1 + math.ceil(burst_s / interval_s), (len(got), burst_s)
    assert got[-1] == {"t_s": 0.099, "values": {"sensor:ahrs": 0.99, "log_lik": None}}
    assert all(b - a >= interval_s - 0.05 for a, b in itertools.pairwise(times))
    assert pub.counters["indicators_published"] == len(got)


# ---- broker outages ------------------------------------------------------------------------------

async def test_broker_down_at_start_api_stays_fast_and_buffer_arrives_later(
    persistent_broker: MosquittoBroker,
) -> None:
    broker, sub_id = persistent_broker, "test-sub-down-at-start"
    # Register a persistent subscription, then take the broker down before the publisher starts.
    await asyncio.to_thread(broker.start)
    async with subscribed(broker.port, EVENTS, identifier=sub_id, clean_session=False):
        pass
    await asyncio.to_thread(broker.stop)

    pub = MqttPublisher(options(broker.port))  # defaults: 1000-event buffer, 0.5..5 s backoff
    events = [event(i) for i in range(10_000)]
    async with running(pub):
        await wait_until(lambda: pub.counters["connect_errors"] >= 1, what="a failed connect")
        batch_s = []
        for _ in range(3):  # best of 3 batches: the call's cost, not the load of a shared CI machine
            t0 = time.perf_counter()
            for e in events:
                pub.publish_event(e)
            batch_s.append(time.perf_counter() - t0)
        pub.set_faults(1.0, [("sensor:ahrs", "no_signal")])
        pub.set_indicators(1.0, {"sensor:ahrs": 0.9})
        assert min(batch_s) < 0.05, f"10,000 publish_event calls took {min(batch_s) * 1e3:.1f} ms"
        assert pub.status == "disconnected"
        assert pub.events_pending == 1000 and pub.counters["events_dropped"] == 29_000

        await asyncio.to_thread(broker.start)
        async with subscribed(broker.port, EVENTS, identifier=sub_id, clean_session=False) as sub:
            await wait_until(lambda: len(sub.on(EVENTS)) >= 1000, 7.0, "1000 buffered events")
            await asyncio.sleep(0.2)
            assert sub.targets() == [e.target for e in events[9000:]]  # the newest 1000, in order, once
        assert pub.counters["connects"] == 1 and pub.counters["events_published"] == 1000


@pytest.mark.slow
async def test_broker_restart_mid_run_reconnects_and_delivers_outage_events_once(
    persistent_broker: MosquittoBroker,
) -> None:
    broker, sub_id = persistent_broker, "test-sub-restart"
    if broker.name == "amqtt":
        pytest.skip("amqtt re-delivers a persistent session's queued QoS 1 messages out of order after a "
                    "restart, so exactly-once-in-order across a restart needs mosquitto (CI installs it)")
    await asyncio.to_thread(broker.start)
    pub = MqttPublisher(options(broker.port), rng=random.Random(3))  # default backoff: 0.5..5 s
    async with running(pub):
        async with subscribed(broker.port, EVENTS, identifier=sub_id, clean_session=False) as before:
            await wait_until(lambda: pub.status == "connected")
            for i in range(10):
                pub.publish_event(event(i))
            await wait_until(lambda: len(before.on(EVENTS)) == 10)
            await asyncio.sleep(0.1)  # let the subscriber's PUBACKs reach the broker before it dies
            await asyncio.to_thread(broker.stop)
            await wait_until(lambda: pub.status == "disconnected", 2.0, "publisher notices the outage")
        worst_call_s = 0.0
        for i in range(10, 30):  # ~2 s of outage, one event every 0.1 s
            t0 = time.perf_counter()
            pub.publish_event(event(i))
            pub.set_indicators(0.01 * i, {"x": float(i)})
            worst_call_s = max(worst_call_s, time.perf_counter() - t0)
            await asyncio.sleep(0.1)
        assert worst_call_s < 0.005
        assert pub.events_pending == 20

        await asyncio.to_thread(broker.start)
        back = time.monotonic()
        await wait_until(lambda: pub.status == "connected", 5.5, "reconnect")
        reconnect_s = time.monotonic() - back
        assert reconnect_s < 5.0
        async with subscribed(broker.port, EVENTS, identifier=sub_id, clean_session=False) as after:
            await wait_until(lambda: len(after.on(EVENTS)) >= 20, 3.0, "outage events")
            await asyncio.sleep(0.2)
            assert before.targets() + after.targets() == [f"sensor:s{i}" for i in range(30)]
    c = pub.counters
    assert (c["connects"], c["disconnects"], c["events_published"], c["events_dropped"]) == (2, 1, 30, 0)


async def test_reconnect_republishes_retained_status_and_faults(broker: MosquittoBroker) -> None:
    """Without persistence the broker forgets retained messages when it restarts; the publisher
    republishes "online" and the fault set on every connect."""
    pub = MqttPublisher(options(broker.port, reconnect_min_s=0.05, reconnect_max_s=0.2))
    async with running(pub):
        await wait_until(lambda: pub.status == "connected")
        pub.set_faults(2.0, [("sensor:ahrs", "stale")])
        await wait_until(lambda: pub.counters["faults_published"] == 2)
        await asyncio.to_thread(broker.restart)
        await wait_until(lambda: pub.counters["connects"] == 2, 3.0, "reconnect")
        async with subscribed(broker.port, STATUS, FAULTS) as late:
            await wait_until(lambda: bool(late.on(STATUS)) and bool(late.on(FAULTS)), what="retained state")
            assert late.texts(STATUS) == ["online"]
            assert late.json(FAULTS) == [{"t_s": 2.0, "active": [{"target": "sensor:ahrs", "mode": "stale"}]}]


@pytest.mark.slow
async def test_silent_broker_detected_by_keepalive_then_recovered(broker: MosquittoBroker) -> None:
    """SIGSTOP the broker: no FIN, no RST, just silence. The publisher notices through the keepalive,
    its reconnect attempts are accepted by the kernel but never answered (CONNACK timeouts), and after
    SIGCONT it reconnects and delivers what was produced meanwhile."""
    pub = MqttPublisher(options(broker.port, keepalive_s=1, timeout_s=1.0, reconnect_min_s=0.1, reconnect_max_s=0.5))
    async with subscribed(broker.port, EVENTS, STATUS) as sub, running(pub):
        await wait_until(lambda: pub.status == "connected")
        broker.pause()
        try:
            t0 = time.monotonic()
            await wait_until(lambda: pub.status == "disconnected", 4.0, "keepalive notices the silence")
            detect_s = time.monotonic() - t0
            for i in range(5):
                pub.publish_event(event(i))
            await wait_until(lambda: pub.counters["connect_errors"] >= 1, 3.0, "a CONNACK timeout")
        finally:
            broker.resume()
        await wait_until(lambda: len(sub.on(EVENTS)) >= 5, 4.0, "events after resume")
        await wait_until(lambda: pub.status == "connected" and sub.texts(STATUS)[-1:] == ["online"], 3.0)
        await asyncio.sleep(0.2)
        assert sub.targets() == [f"sensor:s{i}" for i in range(5)]
    assert 0.5 < detect_s < 4.0


async def test_unanswering_broker_attempts_leak_no_sockets_or_tasks() -> None:
    """A server that accepts TCP and never sends CONNACK: every attempt times out and is closed
    (aiomqtt alone would leave each socket open and its paho-loop task running); cancellation
    during an attempt ends within ``timeout_s``."""
    open_now: set[asyncio.StreamWriter] = set()
    most_open = 0

    async def blackhole(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        nonlocal most_open
        open_now.add(writer)
        most_open = max(most_open, len(open_now))
        try:
            await reader.read()  # until the client closes
        finally:
            open_now.discard(writer)
            writer.close()

    server = await asyncio.start_server(blackhole, HOST, 0)
    port = server.sockets[0].getsockname()[1]
    pub = MqttPublisher(options(port, timeout_s=0.3, reconnect_min_s=0.05, reconnect_max_s=0.1))
    try:
        task = asyncio.create_task(pub.run())
        await wait_until(lambda: pub.counters["connect_errors"] >= 3, 4.0, "three CONNACK timeouts")
        await wait_until(lambda: len(open_now) == 1, 1.0, "an attempt in progress")
        t0 = time.monotonic()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert time.monotonic() - t0 < 0.3 + 0.2
        await wait_until(lambda: not open_now, 1.0, "every socket closed")
        assert most_open == 1
        await asyncio.sleep(0.05)
        assert not [t for t in asyncio.all_tasks() if "_misc_loop" in repr(t.get_coro())]
        assert pub.counters["connects"] == 0
    finally:
        server.close()
        await server.wait_closed()


@pytest.mark.slow
async def test_event_in_flight_when_the_link_dies_is_sent_again(broker: MosquittoBroker) -> None:
    """The at-least-once edge, shown rather than hidden: an event whose PUBLISH left but whose PUBACK
    never came (the broker hangs right then) stays in the buffer and is sent again on the next
    connection, while the broker, once it resumes, also processes the first copy from the old socket."""
    pub = MqttPublisher(options(broker.port, keepalive_s=1, timeout_s=1.0, reconnect_min_s=0.1, reconnect_max_s=0.5))
    async with subscribed(broker.port, EVENTS) as sub, running(pub):
        await wait_until(lambda: pub.status == "connected")
        broker.pause()
        try:
            pub.publish_event(event(0))
            await wait_until(lambda: pub.status == "disconnected", 4.0, "the link is declared dead")
            assert pub.events_pending == 1  # not acknowledged, so not removed
        finally:
            broker.resume()
        await wait_until(lambda: pub.status == "connected" and pub.events_pending == 0, 4.0)
        await asyncio.sleep(0.3)
        assert sub.targets() in (["sensor:s0"], ["sensor:s0", "sensor:s0"])  # at least once, at most twice
    assert pub.counters["events_published"] == 1
