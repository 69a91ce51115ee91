"""Optional MQTT output of the live monitor (aiomqtt 2.x), which never blocks the FDI loop.

Topics, with ``<sysid>`` the MAVLink system id of the monitored vehicle (docs/mqtt.md):

``fdi/<sysid>/status``
    ``online`` (retained, QoS 1) after every connect; the MQTT Will is a retained ``offline``, so a
    crash, a SIGKILL or a network loss shows once the broker notices (at once for a closed socket,
    after 1.5 keepalive periods of silence otherwise). A requested stop publishes ``offline``
    explicitly, because a clean DISCONNECT makes the broker discard the Will.
``fdi/<sysid>/events``
    One JSON object per decision event, exactly the fields of
    :meth:`fdi_monitor.fdi.decision.Event.as_dict` (``t_s, action, target, mode, probability``), QoS 1,
    in the order they were produced.
``fdi/<sysid>/faults``
    Retained JSON of the active fault set, ``{"t_s": 12.5, "active": [{"target": "sensor:ahrs",
    "mode": "no_signal"}]}``; published when the set changes and again after every (re)connect (a
    broker without persistence forgets retained messages when it restarts). Before the first
    :meth:`MqttPublisher.set_faults` it is ``{"t_s": null, "active": []}``, which overwrites a stale
    set left by an earlier run.
``fdi/<sysid>/indicators``
    ``{"t_s": ..., "values": {"name": value, ...}}``, QoS 0, not retained, at most one message per
    ``indicator_min_interval_s``; only the newest set is kept (a newer one replaces an unsent older one).

Non-finite floats (NaN, inf) are sent as JSON ``null``, so every payload is standard JSON.

The FDI loop calls the plain (non-``async``) methods :meth:`~MqttPublisher.publish_event`,
:meth:`~MqttPublisher.set_faults` and :meth:`~MqttPublisher.set_indicators` from the event loop's
thread; they only touch in-memory state, in O(1) (O(number of fields)), and never raise or wait,
whatever the broker does. Delivery happens in :meth:`MqttPublisher.run`, a task of the same loop.

Delivery guarantee for events: **at least once, in order, from the client's point of view.** An event
stays at the head of the buffer until its QoS 1 PUBACK arrives, then it is removed; one publish is in
flight at a time (so throughput is one broker round trip per event: thousands per second on a LAN,
plenty for decision events). Each connection is a clean session, and after a reconnect the buffer is
sent again from its head. So if the PUBACK never comes (the connection dies, or ``timeout_s`` passes)
after the broker did get the PUBLISH, that one event is sent twice and a subscriber sees it twice: the
only duplicate case (subscribers may de-duplicate on ``t_s, action, target, mode``). Nothing is lost
while the buffer has room: events produced while the broker is unreachable wait in it. What is still
buffered when :meth:`MqttPublisher.stop`'s drain times out, or when the task is cancelled, is lost.

Buffer: ``event_buffer`` events (default 1000, a few hundred bytes each, so ~0.5 MB at most). When it
is full, the OLDEST event is dropped and counted in ``counters["events_dropped"]``: the newest events
describe the vehicle's present state, which is what a ground station needs after an outage.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
import random
import time
from collections.abc import Awaitable, Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Final, Literal, TypeVar

import aiomqtt

from fdi_monitor.errors import ConfigError
from fdi_monitor.live.outbox import MqttOutbox

if TYPE_CHECKING:
    from fdi_monitor.fdi.decision import Event

__all__ = ["COUNTER_NAMES", "MqttOptions", "MqttPublisher", "Status"]

log = logging.getLogger(__name__)

Status = Literal["connected", "disconnected"]
_T = TypeVar("_T")

#: Keys of :attr:`MqttPublisher.counters`.
COUNTER_NAMES: Final = (
    "connects",              # CONNACKs received
    "connect_errors",        # connection attempts that failed (broker down, refused, timed out)
    "disconnects",           # connected sessions that ended with a connection error (not stop / cancel)
    "events_published",      # events whose QoS 1 publish completed (PUBACK received)
    "events_dropped",        # events evicted from the full buffer before being delivered
    "events_invalid",        # publish_event / set_faults / set_indicators arguments that were unusable
    "faults_published",      # retained fault-set messages sent
    "indicators_published",  # indicator messages sent
    "publish_errors",        # publish calls that failed (connection lost, timeout)
)


@dataclass(frozen=True, kw_only=True)
class MqttOptions:
    """Connection and rate settings of the MQTT output; validated on construction.

    Parameters
    ----------
    host, port
        The broker.
    sysid
        MAVLink system id of the monitored vehicle (1..255); the topics are ``fdi/<sysid>/...``.
    client_id
        MQTT client identifier; default ``fdi-monitor-<sysid>``. Keep it fixed per vehicle: when a
        restarted monitor connects with the same id, the broker closes the dead predecessor's session
        at once (publishing its Will before our "online"), instead of letting its Will overwrite our
        "online" a keepalive later. Two live monitors for one sysid on one broker would kick each
        other off.
    event_buffer
        Capacity, in events, of the buffer of undelivered events (see the module docstring).
    indicator_min_interval_s
        Minimum time between two indicator messages (monotonic clock).
    reconnect_min_s, reconnect_max_s
        Bounds of the jittered exponential backoff between connection attempts.
    keepalive_s
        MQTT keepalive. A silent network (no FIN, no RST) is noticed by the broker after 1.5 of it
        (then it publishes the Will) and by this client after one to two of it, plus up to 1 s
        (paho sends PINGREQ after a keepalive without traffic and gives up a keepalive later without
        an answer; aiomqtt runs that check once a second), or earlier by a PUBACK ``timeout_s``.
    timeout_s
        Bound on each broker round trip: CONNACK, PUBACK, DISCONNECT.
    shutdown_timeout_s
        After :meth:`MqttPublisher.stop`, how long to keep delivering buffered events before the
        final "offline" and DISCONNECT.
    """

    host: str
    port: int = 1883
    sysid: int
    client_id: str | None = None
    event_buffer: int = 1000
    indicator_min_interval_s: float = 0.2
    reconnect_min_s: float = 0.5
    reconnect_max_s: float = 3.0
    keepalive_s: int = 5
    timeout_s: float = 5.0
    shutdown_timeout_s: float = 2.0

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> ConfigError:
            return ConfigError(f"MqttOptions.{name}: expected {expected}, got {getattr(self, name)!r}")

        if not isinstance(self.host, str) or not self.host:
            raise bad("host", "a non-empty host name or address")
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 1 <= self.port <= 65535:
            raise bad("port", "an integer in 1..65535")
        if isinstance(self.sysid, bool) or not isinstance(self.sysid, int) or not 1 <= self.sysid <= 255:
            raise bad("sysid", "a MAVLink system id, an integer in 1..255")
        if self.client_id is not None and (not isinstance(self.client_id, str) or not self.client_id):
            raise bad("client_id", "None or a non-empty string")
        if isinstance(self.event_buffer, bool) or not isinstance(self.event_buffer, int) or self.event_buffer < 1:
            raise bad("event_buffer", "an integer >= 1")
        if isinstance(self.keepalive_s, bool) or not isinstance(self.keepalive_s, int) or self.keepalive_s < 1:
            raise bad("keepalive_s", "an integer number of seconds >= 1")
        for name in ("reconnect_min_s", "reconnect_max_s", "timeout_s", "shutdown_timeout_s"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise bad(name, "a finite number of seconds > 0")
        value = self.indicator_min_interval_s
        if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
            raise bad("indicator_min_interval_s", "a finite number of seconds >= 0")
        if self.reconnect_max_s < self.reconnect_min_s:
            raise bad("reconnect_max_s", f">= reconnect_min_s ({self.reconnect_min_s})")

    @property
    def identifier(self) -> str:
        """The MQTT client id actually used."""
        return self.client_id if self.client_id is not None else f"fdi-monitor-{self.sysid}"

    @property
    def topic_prefix(self) -> str:
        return f"fdi/{self.sysid}"


class MqttPublisher:
    """MQTT output of one monitored vehicle; :meth:`run` is its task in the service's event loop.

    Typical use::

        publisher = MqttPublisher(MqttOptions(host="localhost", sysid=1))
        async with asyncio.TaskGroup() as tg:
            tg.create_task(publisher.run(), name="mqtt")
            ...  # FDI loop: publisher.publish_event(e), publisher.set_faults(t, active), ...
            publisher.stop()  # drains (bounded), publishes "offline", disconnects; run() returns

    Cancelling the run task instead publishes "offline" (bounded by ``timeout_s``) without draining
    the buffer, disconnects and re-raises the cancellation. :meth:`run` is one-shot: after
    :meth:`stop` it returns at once.
    """

    def __init__(self, options: MqttOptions, *, rng: random.Random | None = None) -> None:
        self.options = options
        self._rng = rng if rng is not None else random.Random()
        prefix = options.topic_prefix
        self.topic_status: Final = f"{prefix}/status"
        self.topic_events: Final = f"{prefix}/events"
        self.topic_faults: Final = f"{prefix}/faults"
        self.topic_indicators: Final = f"{prefix}/indicators"

        self._counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        #: Live read-only view of the counters (see :data:`COUNTER_NAMES`).
        self.counters: Final[Mapping[str, int]] = MappingProxyType(self._counters)

        #: The buffered events, fault set and indicators (pure state: fdi_monitor.live.outbox).
        self.outbox = MqttOutbox(event_buffer=options.event_buffer,
                                 indicator_min_interval_s=options.indicator_min_interval_s,
                                 counters=self._counters, on_change=lambda: self._wake.set())

        self._wake = asyncio.Event()      # something to send (set by the API, cleared by the sender)
        self._stop = asyncio.Event()
        self._draining = False
        self._status: Status = "disconnected"
        self._running = False

    # ---- non-blocking API for the FDI loop -------------------------------------------------------

    @property
    def status(self) -> Status:
        """``"connected"`` between CONNACK and the end of the session, else ``"disconnected"``."""
        return self._status

    @property
    def events_pending(self) -> int:
        """Events buffered and not yet acknowledged by the broker."""
        return self.outbox.events_pending

    def publish_event(self, event: Event | Mapping[str, object]) -> None:
        """Queue one event (an :class:`Event` or its ``as_dict()``) for QoS 1 delivery. Never blocks or raises."""
        self.outbox.publish_event(event)

    def set_faults(self, t_s: float, active: Iterable[tuple[str, str]]) -> None:
        """Record the active fault set, ``(target, mode)`` pairs; it is published (retained) if it changed."""
        self.outbox.set_faults(t_s, active)

    def set_indicators(self, t_s: float, values: Mapping[str, float]) -> None:
        """Offer the latest indicator values; replaces any unsent older set. Never blocks or raises."""
        self.outbox.set_indicators(t_s, values)

    def stop(self) -> None:
        """Ask :meth:`run` to drain (at most ``shutdown_timeout_s``), publish "offline", disconnect and return.

        Non-blocking; await the run task afterwards. If the broker is unreachable at that moment,
        run() returns at once and the buffered events are not delivered.
        """
        self._stop.set()
        self._wake.set()

    # ---- the task ---------------------------------------------------------------------------------

    async def run(self) -> None:
        """Connect, publish, reconnect with jittered exponential backoff, until :meth:`stop` or cancellation."""
        if self._running:
            raise RuntimeError("MqttPublisher.run() is already running")
        self._running = True
        failures = 0  # consecutive connection attempts that did not get a session
        try:
            while not self._stop.is_set():
                error: aiomqtt.MqttError | None = None
                had_session = False
                try:
                    await self._session()
                except* aiomqtt.MqttError as group:
                    error = _first_mqtt_error(group)
                    had_session = self._status == "connected"
                finally:
                    self._status = "disconnected"
                if error is None or self._stop.is_set():
                    break  # stopped (or lost while stopping): nothing to reconnect for
                where = f"{self.options.host}:{self.options.port}"
                if had_session:
                    self._counters["disconnects"] += 1
                    failures = 0
                    log.warning("MQTT: connection to %s lost (%s); reconnecting", where, error)
                else:
                    self._counters["connect_errors"] += 1
                    if failures == 0:
                        log.warning("MQTT: cannot connect to %s (%s); retrying with backoff", where, error)
                delay_s = self._backoff_s(failures)
                failures += 1
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(delay_s):
                        await self._stop.wait()
        finally:
            self._status = "disconnected"
            self._running = False

    def _backoff_s(self, failures: int) -> float:
        """Jittered exponential backoff: uniform in [min, min(max, min * 2^(failures+1))] seconds."""
        o = self.options
        high = min(o.reconnect_max_s, o.reconnect_min_s * 2.0 ** min(failures + 1, 32))
        return self._rng.uniform(o.reconnect_min_s, high)

    def _new_client(self) -> aiomqtt.Client:
        o = self.options
        return aiomqtt.Client(
            o.host,
            o.port,
            identifier=o.identifier,
            will=aiomqtt.Will(self.topic_status, b"offline", qos=1, retain=True),
            clean_session=True,
            keepalive=o.keepalive_s,
            timeout=o.timeout_s,
        )

    async def _session(self) -> None:
        """One connection: returns after a requested stop; raises MqttError (maybe grouped) when it fails."""
        client = self._new_client()
        await self._connect(client)
        try:
            self._status = "connected"
            self._counters["connects"] += 1
            self.outbox.faults_resend()  # the broker may have lost the retained set
            log.info("MQTT: connected to %s:%d", self.options.host, self.options.port)
            try:
                await self._serve(client)
            except asyncio.CancelledError:
                with contextlib.suppress(aiomqtt.MqttError, TimeoutError):
                    async with asyncio.timeout(self.options.timeout_s):
                        await self._publish(client, self.topic_status, b"offline", qos=1, retain=True)
                raise
        except BaseException as exc:
            await client.__aexit__(type(exc), exc, exc.__traceback__)
            raise
        await _keeping_cancellation(client.__aexit__(None, None, None))

    async def _connect(self, client: aiomqtt.Client) -> None:
        """``client.__aenter__()``, made leak-free.

        A failed attempt is closed with :func:`_abandon` (aiomqtt leaves the socket of a CONNACK
        timeout open). On cancellation the attempt is NOT cancelled: that would cancel aiomqtt's
        internal CONNACK future, after which its disconnect callback raises inside paho and the socket
        stays open. The attempt ends by itself (aiomqtt bounds it: TCP connect, then ``timeout_s``);
        we wait for it up to ``timeout_s`` and a done-callback closes whatever it leaves, connected or
        not, so no half-open connection keeps sending keepalive pings after we are gone.
        """
        attempt = asyncio.create_task(client.__aenter__(), name=f"mqtt-connect-{self.options.sysid}")
        try:
            await asyncio.shield(attempt)
        except aiomqtt.MqttError:
            _abandon(client)
            raise
        except asyncio.CancelledError:
            attempt.add_done_callback(functools.partial(_close_attempt, client))
            await asyncio.wait({attempt}, timeout=self.options.timeout_s)
            raise

    async def _serve(self, client: aiomqtt.Client) -> None:
        """The connected session: status, then the sender until stop() (drain, "offline")."""
        async with asyncio.TaskGroup() as tg:
            watch = tg.create_task(_watch_connection(client), name=f"mqtt-watch-{self.options.sysid}")
            await self._publish(client, self.topic_status, b"online", qos=1, retain=True)
            sender = tg.create_task(self._send_forever(client), name=f"mqtt-send-{self.options.sysid}")
            await self._stop.wait()
            self._draining = True
            self._wake.set()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.options.shutdown_timeout_s):
                    await asyncio.shield(sender)
            sender.cancel()
            await self._publish(client, self.topic_status, b"offline", qos=1, retain=True)
            watch.cancel()

    async def _send_forever(self, client: aiomqtt.Client) -> None:
        box = self.outbox
        while True:
            self._wake.clear()  # before sending, so anything queued meanwhile wakes the next round
            await self._send_events(client)
            await self._send_faults(client)
            if self._draining:
                if box.drained:
                    return
                continue
            await self._send_indicators(client)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(box.indicator_delay_s(time.monotonic())):
                    await self._wake.wait()

    async def _send_events(self, client: aiomqtt.Client) -> None:
        box = self.outbox
        while (head := box.next_event()) is not None:
            seq, payload = head
            box.sending(seq)
            delivered = False
            try:
                await self._publish(client, self.topic_events, payload, qos=1)
                delivered = True
            finally:
                box.sent(seq, delivered=delivered)

    async def _send_faults(self, client: aiomqtt.Client) -> None:
        due = self.outbox.faults_due()
        if due is None:
            return
        version, payload = due
        await self._publish(client, self.topic_faults, payload, qos=1, retain=True)
        self.outbox.faults_sent(version)

    async def _send_indicators(self, client: aiomqtt.Client) -> None:
        payload = self.outbox.indicators_due(time.monotonic())
        if payload is None:
            return
        await self._publish(client, self.topic_indicators, payload, qos=0)
        self.outbox.indicators_sent()

    async def _publish(
        self, client: aiomqtt.Client, topic: str, payload: bytes, *, qos: int, retain: bool = False
    ) -> None:
        try:
            await _keeping_cancellation(
                client.publish(topic, payload, qos=qos, retain=retain, timeout=self.options.timeout_s)
            )
        except aiomqtt.MqttError:
            self._counters["publish_errors"] += 1
            raise


async def _keeping_cancellation(awaitable: Awaitable[_T]) -> _T:
    """``await awaitable``, but re-raise a cancellation that it swallowed.

    aiomqtt waits for PUBACK, CONNACK and DISCONNECT with ``asyncio.wait_for``, which in Python 3.11
    returns the result and DROPS a cancellation that arrives in the same loop iteration as the result
    (fixed in 3.12). A stop or cancel would then be lost and the TaskGroup would wait forever for a
    sender that went back to sleep. A cancellation request raises the task's ``cancelling()`` count; if
    it grew while we awaited and we still got a result, it was swallowed: raise it again.
    """
    task = asyncio.current_task()
    before = task.cancelling() if task is not None else 0
    result = await awaitable
    if task is not None and task.cancelling() > before:
        raise asyncio.CancelledError
    return result


async def _watch_connection(client: aiomqtt.Client) -> None:
    """Raise MqttError as soon as the connection drops.

    aiomqtt 2.x does not fail a publish that waits for its PUBACK when the connection dies; it waits
    for its timeout. Its message iterator, however, raises at once on disconnection, so iterating it
    (we subscribe to nothing, so no message ever comes) is a public way to watch the connection.
    """
    async for _message in client.messages:
        pass


def _abandon(client: aiomqtt.Client) -> None:
    """Close the socket of a connection attempt that failed.

    aiomqtt 2.5 does not: after a CONNACK timeout the TCP connection stays open and its ``_misc_loop``
    task keeps running, one more of each per reconnect attempt against a broker that accepts TCP but
    does not answer. paho's public ``disconnect()`` on the wrapped client sends DISCONNECT and closes
    the socket, which also ends the task; without a socket it is a no-op. ``_client`` is aiomqtt's
    private attribute, hence the defensive access (aiomqtt is pinned to <3).
    """
    paho = getattr(client, "_client", None)
    disconnect = getattr(paho, "disconnect", None)
    if callable(disconnect):
        with contextlib.suppress(Exception):
            disconnect()


def _close_attempt(client: aiomqtt.Client, attempt: asyncio.Task[aiomqtt.Client]) -> None:
    """Done-callback of a connection attempt given up by a cancelled run(): close it, whatever its outcome."""
    if not attempt.cancelled():
        attempt.exception()  # retrieved, so asyncio does not log "Task exception was never retrieved"
    _abandon(client)


def _first_mqtt_error(group: BaseExceptionGroup[aiomqtt.MqttError]) -> aiomqtt.MqttError:
    first = group.exceptions[0]
    return _first_mqtt_error(first) if isinstance(first, BaseExceptionGroup) else first
