"""The live monitor: an asyncio MAVLink service around the FDI pipeline (and, with ``ftc``, the MM-FTC).

Lifecycle, as uvicorn's server has it: :meth:`MonitorService.startup` opens the links (and the tlog,
the mirrors), :meth:`~MonitorService.serve` runs the tasks until :meth:`~MonitorService.stop`, SIGINT or
SIGTERM, :meth:`~MonitorService.shutdown` lets MQTT drain and closes everything within bounded times
(:class:`ServiceOptions` ``mqtt_drain_s``, ``shutdown_timeout_s``); :meth:`~MonitorService.run` is the
three in order, and :attr:`~MonitorService.ready` is set once serving.

The parts: an :class:`~fdi_monitor.live.inbox.Inbox` (the link's callback puts each decoded message on
a bounded drop-oldest queue), the decoder and the one drive step
(:class:`~fdi_monitor.runs.trace.PipelineDriver`), a
:class:`~fdi_monitor.live.watchdog.SilenceWatchdog` (stale sensors by wall clock when the link is
down), the outputs (:class:`~fdi_monitor.live.outputs.MonitorOutputs`: STATUSTEXT, NAMED_VALUE_FLOAT,
HEARTBEAT, SET_ACTUATOR_CONTROL_TARGET, MQTT), and the node's links
(:class:`~fdi_monitor.mavlink.linkset.LinkSet`: tlog, mirrors, replies pinned to the vehicle's
address). Tasks (one :class:`asyncio.TaskGroup`, each named): ``ingest``, ``heartbeat`` (1 Hz),
``indicators`` (``indicator_rate_hz``), ``status`` (a periodic log line with the drop counters),
``watchdog`` and ``mqtt`` (optional).

Nothing a peer sends stops the service: decoder rejections, pipeline
:class:`~fdi_monitor.errors.InputError` and handler failures are counted by reason
(:attr:`MonitorService.counters`, logged every ``status_period_s`` and sent as the ``fdi_drops``
NAMED_VALUE_FLOAT). The messages and their contents are contracts: docs/mavlink.md. With ``ftc`` the
MM-FTC's command goes out once per vehicle tick, computed when the vehicle's ACTUATOR_OUTPUT_STATUS
for that tick arrives (the SITL sends it after that tick's sensor messages).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdi_monitor.control.ftc import MultipleModelController, design_gains
from fdi_monitor.control.probe import DEFAULT_PROBE, make_probe
from fdi_monitor.control.reference import manoeuvre_climb_rate
from fdi_monitor.errors import InputError
from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.pipeline import FdiPipeline, warm_up
from fdi_monitor.fdi.samples import ActuatorCommand, Sample, TimelineRestart
from fdi_monitor.live.inbox import Inbox
from fdi_monitor.live.outputs import (
    DROPS_INDICATOR,
    MONITOR_COMPID,
    SENSOR_INDICATORS,
    MonitorOutputs,
    actuator_indicator,
)
from fdi_monitor.live.watchdog import SilenceWatchdog
from fdi_monitor.mavlink.link import Link, Peer
from fdi_monitor.mavlink.linkset import LinkSet, PinPolicy
from fdi_monitor.mavlink.sensor_map import SensorMap
from fdi_monitor.mavlink.telemetry import TelemetryReader
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.scenario import Manoeuvre
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.trace import PipelineDriver
from fdi_monitor.signals import install_stop_handlers, remove_stop_handlers

logger = logging.getLogger(__name__)

WATCHDOG_PERIOD_S = 0.1  # how often silent sensors are looked for (wall clock)
_NOT_DROPS = frozenset({"control_sent", "mirror_input_ignored", "restarts", "stale_by_wall_clock"})


@dataclass(frozen=True)
class ServiceOptions:
    link: str
    ftc: bool = False
    probe: str = DEFAULT_PROBE             # with ftc: the MM-FTC's --probe (off | auto | always)
    manoeuvre: Manoeuvre | None = None     # the climb-rate reference the MM-FTC tracks (None: hover)
    tlog: Path | None = None
    signing_key: bytes | None = None
    vehicle_sysid: int = 1
    vehicle_compid: int = 1
    indicator_rate_hz: float = 5.0
    heartbeat_period_s: float = 1.0
    status_period_s: float = 10.0
    queue_size: int = 4096
    repin_after_s: float = 5.0
    mqtt: Any = None                       # fdi_monitor.live.mqtt.MqttOptions, imported only when used
    mirrors: tuple[str, ...] = ()          # extra links (a GCS) that get a copy of events, indicators, heartbeats
    record_trace: bool = False             # keep the run's trace (MonitorService.driver.trace()): memory grows
    mqtt_drain_s: float = 1.2              # at shutdown, time MQTT gets to deliver its buffer and say offline
    shutdown_timeout_s: float = 2.0        # shutdown closes everything within this (links, tlog), then gives up


@dataclass
class MonitorService:
    """One monitored vehicle on one link. :meth:`run` until :meth:`stop`, SIGINT or SIGTERM."""

    model: VehicleModel
    config: MonitorConfig
    sensor_map: SensorMap
    options: ServiceOptions
    on_event: Callable[[Event], None] | None = None
    on_sample: Callable[[Sample], None] | None = None
    counters: Counter[str] = field(default_factory=Counter)
    #: The MM-FTC's LQR bank (:func:`design_gains`), when the caller designed it already (a fleet: once for
    #: every vehicle); None designs it here. ``warm`` False: the caller has loaded the compiled kernels.
    ftc_gains: Any = None
    warm: bool = True

    def __post_init__(self) -> None:
        o = self.options
        self.pipeline = FdiPipeline(self.model, self.config)
        # the one drive step every run uses; a trace is kept only when asked for (the demo's report)
        self.driver = PipelineDriver(self.pipeline, record=o.record_trace)
        self.decoder = TelemetryReader(self.model, self.sensor_map, vehicle_sysid=o.vehicle_sysid,
                                      vehicle_compid=o.vehicle_compid)
        self.inbox = Inbox(o.queue_size, self.counters, vehicle=(o.vehicle_sysid, o.vehicle_compid))
        self.outputs = MonitorOutputs(vehicle_sysid=o.vehicle_sysid, vehicle_compid=o.vehicle_compid,
                                      send=self._send)
        self.watchdog = SilenceWatchdog(self.pipeline.stale_limit_s)
        self._stop = asyncio.Event()
        #: Set once the links are open and every task runs: ``await service.ready.wait()``.
        self.ready = asyncio.Event()
        self._links: LinkSet | None = None
        self._shared_links = False  # a fleet's link set: opened and closed by the fleet, not by us
        self.ftc: MultipleModelController | None = None
        if o.ftc:
            gains = self.ftc_gains
            if gains is None:
                gains = design_gains(self.model, self.model.spec.controller)
            self.ftc = self._controller(gains)
        self._bank_of = {b.name: i for i, b in enumerate(self.pipeline.imm.banks)}
        if self.warm:
            warm_up(self.model, self.config)
        self.started_monotonic = 0.0
        self.events: list[Event] = []
        self._installed: list[signal.Signals] = []
        self._mqtt_task: asyncio.Task[None] | None = None
        #: The signal (SIGINT / SIGTERM) that stopped :meth:`run`, or None (not stopped, or by :meth:`stop`).
        self.stop_signal: signal.Signals | None = None

    # ------------------------------------------------------------------ lifecycle
    def stop(self) -> None:
        self._stop.set()
        self.inbox.wake()

    @property
    def stopping(self) -> bool:
        """True once a stop was asked for (:meth:`stop`, SIGINT or SIGTERM)."""
        return self._stop.is_set()

    def _stopped_by(self, sig: signal.Signals) -> None:
        if self.stop_signal is None:
            self.stop_signal = sig

    async def run(self) -> None:
        """:meth:`startup`, :meth:`serve` until stopped, then :meth:`shutdown` (also after a failure)."""
        try:
            await self.startup()
            await self.serve()
        finally:
            await self.shutdown()

    async def startup(self, shared: LinkSet | None = None) -> None:
        """Take SIGINT/SIGTERM (restored by :meth:`shutdown`) and open the links, the mirrors and the
        tlog. Raises :class:`~fdi_monitor.errors.LinkError` for an address that cannot be opened.

        ``shared`` (a fleet, :mod:`fdi_monitor.live.fleet`): the fleet's link set, which owns the
        signals, the socket, the tlog and the mirrors; this vehicle then only sends on it, as its own
        sysid, and the fleet hands it its messages (:attr:`inbox`)."""
        self.started_monotonic = time.monotonic()
        if shared is not None:
            self._links, self._shared_links = shared, True
            return
        self._installed = install_stop_handlers(self.stop, on_signal=self._stopped_by)
        o = self.options
        # the mapped messages skip pymavlink's parser on unsigned UDP (the bulk of the input); the
        # link set records the tlog, fans out to the mirrors and pins replies to the vehicle
        self._links = await LinkSet.open(
            [o.link], src_system=o.vehicle_sysid, src_component=MONITOR_COMPID, on_message=self.inbox.put,
            mirrors=o.mirrors, tlog=o.tlog, signing_key=o.signing_key, fast_types=self.sensor_map.messages,
            pin=PinPolicy(o.vehicle_sysid, o.vehicle_compid, o.repin_after_s), counters=self.counters,
        )

    async def serve(self) -> None:
        """Run every task until a stop is asked for; :attr:`ready` is set once they run."""
        o = self.options
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self.inbox.consume(self._handle_safely), name="ingest")
                tg.create_task(self._every(o.heartbeat_period_s, self.outputs.heartbeat), name="heartbeat")
                tg.create_task(self._every(1.0 / o.indicator_rate_hz, self._indicators), name="indicators")
                tg.create_task(self._every(o.status_period_s, self._log_status), name="status")
                tg.create_task(self._every(WATCHDOG_PERIOD_S, self._watch_link), name="watchdog")
                if o.mqtt is not None:
                    from fdi_monitor.live.mqtt import MqttPublisher

                    self.outputs.mqtt = MqttPublisher(o.mqtt)
                    # not in the group: it must outlive it, to drain at shutdown
                    self._mqtt_task = asyncio.create_task(self.outputs.mqtt.run(), name="mqtt")
                self.ready.set()
                await self._stop.wait()
                raise _Stopped
        except* _Stopped:
            pass

    async def shutdown(self) -> None:
        """Let MQTT deliver what is buffered and say "offline" (at most ``mqtt_drain_s``; what is left
        is lost, counted by the publisher), close the links and the tlog (at most
        ``shutdown_timeout_s``), restore the signal handlers. Idempotent."""
        remove_stop_handlers(self._installed)
        self._installed = []
        mqtt, task = self.outputs.mqtt, self._mqtt_task
        if mqtt is not None and task is not None:
            mqtt.stop()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.shield(task), self.options.mqtt_drain_s)
            if not task.done():
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
            self._mqtt_task = None
        with contextlib.suppress(Exception):
            self._log_status(final=True)
        if self._links is not None and not self._shared_links:
            try:
                async with asyncio.timeout(self.options.shutdown_timeout_s):
                    await self._links.close()
            except TimeoutError:
                logger.warning("monitor: links not closed within %.1f s", self.options.shutdown_timeout_s)

    async def _every(self, period_s: float, fn: Callable[[], None]) -> None:
        """Call ``fn`` every ``period_s`` on a fixed schedule (monotonic clock), so the heartbeat stays
        at 1 Hz instead of drifting by ``fn``'s run time and the loop's latency each period; after a
        stall it fires once at once and keeps the period from there (no burst of missed calls)."""
        loop = asyncio.get_running_loop()
        next_at = loop.time()
        while True:
            try:
                fn()
            except Exception:  # an output failure must not stop the monitor
                self.counters["task_error"] += 1
                logger.exception("periodic task failed")
            next_at += period_s
            now = loop.time()
            if next_at < now:
                next_at = now
            await asyncio.sleep(next_at - now)

    # ------------------------------------------------------------------ input
    def _handle_safely(self, msg: Any, peer: Peer) -> None:
        try:
            self._handle(msg, peer)
        except Exception:  # never die on a packet
            self.counters["handler_error"] += 1
            logger.exception("monitor: handler failed on %s", msg.get_type())

    def _handle(self, msg: Any, peer: Peer) -> None:
        for item in self.decoder.decode(msg):
            try:
                if isinstance(item, TimelineRestart):
                    self._restart(item)
                elif isinstance(item, Sample):
                    self.watchdog.heard(item.sensor, time.monotonic())
                    events = self.driver.feed(item)
                    if self.on_sample is not None:
                        self.on_sample(item)
                    self._emit(events)
                else:
                    self.driver.feed(item)
                    if self.ftc is not None:
                        self._control(item)
            except InputError as exc:
                self.counters[f"input_error:{type(item).__name__}"] += 1
                logger.debug("dropped %s: %s", type(item).__name__, exc)

    def _watch_link(self) -> None:
        """Stale sensors by wall clock while the link is silent (:mod:`fdi_monitor.live.watchdog`)."""
        for sensor in self.watchdog.silent(time.monotonic(), vehicle_heard=self.inbox.vehicle_heard,
                                           backlog=len(self.inbox)):
            events = self.pipeline.mark_stale(sensor)
            if events:
                self.counters["stale_by_wall_clock"] += 1
                self._emit(events)

    def _restart(self, restart: TimelineRestart) -> None:
        """The vehicle rebooted or the link was down too long: say so, clear what was declared, and
        start the filter (and the MM-FTC's blend and integrator) afresh on the new timeline."""
        self.counters["restarts"] += 1
        logger.warning("monitor: %s: re-initialising the filter", restart.reason)
        self.outputs.restart(restart.reason)
        self._emit(self.driver.feed(restart))
        self.watchdog.forget()  # the new timeline's sensors are watched from their first sample on
        if self.ftc is not None:
            self.ftc = self._controller(self.ftc.gains)

    def _controller(self, gains: Any) -> MultipleModelController:
        """A fresh MM-FTC (blend, integrator and probe as new) on the designed LQR bank."""
        probe = make_probe(self.model, gains[0], self.config.probe, self.options.probe)
        return MultipleModelController(self.model, gains, blend_rate_per_s=self.config.ftc.blend_rate_per_s,
                                       probe=probe)

    def _send(self, msgs: Sequence[Any], mirror: bool) -> None:
        """To the vehicle's link, its tlog and (unless ``mirror`` is False) the mirrors, packed into as
        few datagrams as fit. A failure is counted, never raised."""
        if self._links is not None:
            if self._shared_links:
                self._links.send(msgs, mirror=mirror, as_system=self.options.vehicle_sysid)
            else:
                self._links.send(msgs, mirror=mirror)

    def _emit(self, events: list[Event]) -> None:
        for e in events:
            self.events.append(e)
            self.outputs.event(e, self.pipeline.active_failures())
            if self.on_event is not None:
                self.on_event(e)

    def _control(self, command: ActuatorCommand) -> None:
        ftc = self.ftc
        if ftc is None:
            return
        t = command.t_s
        m = self.options.manoeuvre
        ramp = self.model.spec.controller.climb_ramp_s
        climb = 0.0 if m is None else manoeuvre_climb_rate(m, t, ramp)
        weights = self.pipeline.imm.controller_weights()
        u = ftc.step(self.pipeline.estimate(), climb, weights, t_s=t)
        self.outputs.control(t, self.model.actuators.normalise(u))
        self.counters["control_sent"] += 1

    def indicator_values(self) -> dict[str, float]:
        imm = self.pipeline.imm
        out: dict[str, float] = {}
        for name, label in SENSOR_INDICATORS.items():
            i = self._bank_of.get(f"sensor:{name}")
            if i is not None:
                out[label] = float(1.0 - imm.probabilities(i)[0])
        act = imm.probabilities(len(imm.banks) - 1)
        for j, name in enumerate(self.model.actuators.names):
            out[actuator_indicator(name)] = float(act[j + 1])
        out[DROPS_INDICATOR] = float(self.total_drops())
        return out

    def _indicators(self) -> None:
        values = self.indicator_values()
        if self.pipeline.k == 0:
            # No sample processed yet: the posteriors are only the prior and would read "healthy", so
            # only the drop counter goes out (a link that rejects everything, e.g. unsigned input to
            # a signing monitor, must still show that it is dropping it).
            values = {DROPS_INDICATOR: values[DROPS_INDICATOR]}
        self.outputs.indicators(self.pipeline.t_s, values)

    @property
    def link(self) -> Link | None:
        """The vehicle link (None before :meth:`run` opened it)."""
        return None if self._links is None else self._links.primary

    @property
    def backlog(self) -> int:
        """Decoded messages waiting to be processed."""
        return len(self.inbox)

    def sizes(self) -> dict[str, int]:
        """Lengths of every container that grows with the run (for leak checks of long runs)."""
        out = {"MonitorService.events": len(self.events), "MonitorService.counters": len(self.counters),
               "TelemetryReader.counters": len(self.decoder.counters), **self.pipeline.sizes()}
        if self._links is not None and not self._shared_links:
            out.update(self._links.sizes())
        return out

    def total_drops(self) -> int:
        dropped = sum(v for k, v in self.counters.items() if k not in _NOT_DROPS)
        dropped += sum(v for k, v in self.decoder.counters.items() if not k.startswith("ignored"))
        if self._links is not None and not self._shared_links:  # a fleet's link rejections name no vehicle
            c = self._links.link_counters()
            dropped += sum(c.get(k, 0) for k in ("bad_data", "unsigned_rejected", "bad_signature", "unknown_msgid",
                                                 "truncated", "decode_error"))
        return dropped

    def _log_status(self, *, final: bool = False) -> None:
        if not final and time.monotonic() - self.started_monotonic < 1e-3:
            return
        link = self._links.link_counters() if self._links is not None else {}
        logger.info(
            "monitor%s: t=%.2f s, events %d, drops %d (service %s, decoder %s, link bad_data %d unsigned %d "
            "bad_signature %d)",
            " stopped" if final else "", self.pipeline.t_s, len(self.events), self.total_drops(),
            dict(self.counters), dict(self.decoder.counters), link.get("bad_data", 0),
            link.get("unsigned_rejected", 0), link.get("bad_signature", 0),
        )


class _Stopped(Exception):
    """Raised inside the task group to end it (cancels the other tasks)."""

