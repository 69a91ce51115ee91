"""The live monitor: an asyncio MAVLink service around the FDI pipeline (and, with ``ftc``, the MM-FTC).

Tasks (one :class:`asyncio.TaskGroup`, each named): ``ingest`` (decode -> pipeline -> events and
control), ``heartbeat`` (1 Hz), ``indicators`` (NAMED_VALUE_FLOAT at ``indicator_rate_hz``),
``status`` (a periodic log line with the drop counters), ``mqtt`` (optional) and ``stop``.

Input path: the link's callback puts each decoded message on a bounded queue (``queue_size``); when
it is full the **oldest** message is dropped and counted (``queue_dropped``): for a monitor the newest
data matters most, and the callback never blocks the socket. Nothing a peer sends stops the service:
decoder rejections, pipeline :class:`~fdi_monitor.errors.InputError` and handler failures are
counted by reason (:attr:`MonitorService.counters`, logged every ``status_period_s`` and sent as the
``fdi_drops`` NAMED_VALUE_FLOAT).

Output (system = the vehicle's sysid, component 191 MAV_COMP_ID_ONBOARD_COMPUTER, MAVLink 2):
HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID) at 1 Hz; a STATUSTEXT per event
(declared: MAV_SEVERITY_CRITICAL, cleared: MAV_SEVERITY_NOTICE, ``FDI <target> <mode> p=<p>``);
NAMED_VALUE_FLOAT indicators (:data:`INDICATOR_NAMES`; until the first sample is processed only
``fdi_drops``, since the posteriors are then only the prior); with ``ftc``, SET_ACTUATOR_CONTROL_TARGET
(group 0, controls[0..6] normalised) once per vehicle tick, computed when the vehicle's
ACTUATOR_OUTPUT_STATUS for that tick arrives (the SITL sends it after that tick's sensor messages).
On ``udpin`` the replies go to the address the vehicle's own messages come from (pinned on its first
message, re-pinned only after that address has been silent for ``repin_after_s``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.control.ftc import MultipleModelController, design_gains
from fdi_monitor.control.reference import climb_rate_command
from fdi_monitor.errors import InputError
from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.pipeline import FdiPipeline, warm_up
from fdi_monitor.fdi.samples import ActuatorCommand, Sample, TimelineRestart
from fdi_monitor.mavlink.sensor_map import MavlinkDecoder, SensorMap
from fdi_monitor.mavlink.statustext import StatusTextEncoder
from fdi_monitor.mavlink.tlog import TlogWriter
from fdi_monitor.mavlink.transport import MavLink, Peer
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.scenario import Manoeuvre
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.signals import install_stop_handlers, remove_stop_handlers

logger = logging.getLogger(__name__)

MONITOR_COMPID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
MQTT_DRAIN_S = 1.2  # at shutdown, time the MQTT publisher gets to deliver its buffer
WATCHDOG_PERIOD_S = 0.1  # how often silent sensors are looked for (wall clock)
_NOT_DROPS = frozenset({"control_sent", "mirror_input_ignored", "restarts", "stale_by_wall_clock"})

#: NAMED_VALUE_FLOAT names (<= 10 characters): per sensor, the posterior that it has failed (sum over its
#: failure modes); per actuator, the posterior that it floats; and the count of dropped inputs.
SENSOR_INDICATORS = {"gyro": "gyro_fail", "accel": "accel_fail", "ahrs": "ahrs_fail", "gps": "gps_fail",
                     "air_data": "air_fail"}
ACTUATOR_INDICATORS = {"coll_L": "collL_flt", "coll_R": "collR_flt", "lon_L": "lonL_flt", "lon_R": "lonR_flt",
                       "flap_L": "flapL_flt", "flap_R": "flapR_flt", "elev": "elev_flt"}
DROPS_INDICATOR = "fdi_drops"
INDICATOR_NAMES = (*SENSOR_INDICATORS.values(), *ACTUATOR_INDICATORS.values(), DROPS_INDICATOR)


@dataclass(frozen=True)
class ServiceOptions:
    link: str
    ftc: bool = False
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


@dataclass
class TickRecord:
    t_s: float
    x_est: np.ndarray
    probabilities: np.ndarray


@dataclass
class MonitorService:
    """One monitored vehicle on one link. :meth:`run` until :meth:`stop`, SIGINT or SIGTERM."""

    model: VehicleModel
    config: MonitorConfig
    sensor_map: SensorMap
    options: ServiceOptions
    on_event: Callable[[Event], None] | None = None
    on_tick: Callable[[TickRecord], None] | None = None
    on_sample: Callable[[Sample], None] | None = None
    counters: Counter[str] = field(default_factory=Counter)

    def __post_init__(self) -> None:
        o = self.options
        self.pipeline = FdiPipeline(self.model, self.config)
        self.decoder = MavlinkDecoder(self.model, self.sensor_map, vehicle_sysid=o.vehicle_sysid,
                                      vehicle_compid=o.vehicle_compid)
        self._codec = mavlink2.MAVLink(None, o.vehicle_sysid, MONITOR_COMPID)
        self._texts = StatusTextEncoder(self._codec)
        self._queue: deque[tuple[Any, Peer]] = deque()
        self._wake = asyncio.Event()
        self._stop = asyncio.Event()
        self._link: MavLink | None = None
        self._mirrors: list[MavLink] = []
        self._tlog: TlogWriter | None = None
        self._mqtt: Any = None
        self._pinned_at = 0.0
        self._last_k = -1
        self.ftc: MultipleModelController | None = None
        if o.ftc:
            self.ftc = MultipleModelController(self.model, design_gains(self.model, self.model.spec.controller),
                                               blend_rate_per_s=self.config.ftc.blend_rate_per_s)
        self._bank_of = {b.name: i for i, b in enumerate(self.pipeline.imm.banks)}
        warm_up(self.model, self.config)
        self.started_monotonic = 0.0
        self.events: list[Event] = []
        self._heard_wall: dict[str, float] = {}   # sensor -> monotonic time of its latest sample
        self._link_heard = 0.0                    # monotonic time the vehicle was last heard on the link
        self._vehicle_ids = (self.options.vehicle_sysid, self.options.vehicle_compid)
        #: The signal (SIGINT / SIGTERM) that stopped :meth:`run`, or None (not stopped, or by :meth:`stop`).
        self.stop_signal: signal.Signals | None = None

    # ------------------------------------------------------------------ lifecycle
    def stop(self) -> None:
        self._stop.set()
        self._wake.set()

    @property
    def stopping(self) -> bool:
        """True once a stop was asked for (:meth:`stop`, SIGINT or SIGTERM)."""
        return self._stop.is_set()

    def _stopped_by(self, sig: signal.Signals) -> None:
        if self.stop_signal is None:
            self.stop_signal = sig

    async def run(self) -> None:
        installed = install_stop_handlers(self.stop, on_signal=self._stopped_by)
        self.started_monotonic = time.monotonic()
        try:
            if self.options.tlog is not None:
                self._tlog = TlogWriter(self.options.tlog)
            # the mapped messages skip pymavlink's parser on unsigned UDP (the bulk of the input)
            self._link = await MavLink.open(self.options.link, src_system=self.options.vehicle_sysid,
                                            src_component=MONITOR_COMPID, on_message=self._on_message,
                                            fast_types=self.sensor_map.messages)
            if self.options.signing_key is not None:
                self._link.setup_signing(self.options.signing_key, sign_outgoing=True, allow_unsigned=None)
            for url in self.options.mirrors:
                mirror = await MavLink.open(url, src_system=self.options.vehicle_sysid, src_component=MONITOR_COMPID,
                                            on_message=self._on_mirror_message)
                if self.options.signing_key is not None:
                    mirror.setup_signing(self.options.signing_key, sign_outgoing=True, allow_unsigned=None)
                self._mirrors.append(mirror)
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._ingest(), name="ingest")
                tg.create_task(self._every(self.options.heartbeat_period_s, self._heartbeat), name="heartbeat")
                tg.create_task(self._every(1.0 / self.options.indicator_rate_hz, self._indicators), name="indicators")
                tg.create_task(self._every(self.options.status_period_s, self._log_status), name="status")
                tg.create_task(self._every(WATCHDOG_PERIOD_S, self._watch_link), name="watchdog")
                mqtt_task = None
                if self.options.mqtt is not None:
                    from fdi_monitor.live.mqtt import MqttPublisher

                    self._mqtt = MqttPublisher(self.options.mqtt)
                    mqtt_task = tg.create_task(self._mqtt.run(), name="mqtt")
                await self._stop.wait()
                if self._mqtt is not None and mqtt_task is not None:
                    # let the publisher deliver what is buffered and say "offline", within the 2 s
                    # shutdown budget; what is left after that is lost (counted by the publisher)
                    self._mqtt.stop()
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(asyncio.shield(mqtt_task), MQTT_DRAIN_S)
                raise _Stopped
        except* _Stopped:
            pass
        finally:
            remove_stop_handlers(installed)
            with contextlib.suppress(Exception):
                self._log_status(final=True)
            if self._link is not None:
                await self._link.close()
            for mirror in self._mirrors:
                await mirror.close()
            if self._tlog is not None:
                self._tlog.close()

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
    def _on_message(self, msg: Any, peer: Peer) -> None:
        if self._tlog is not None:
            with contextlib.suppress(Exception):
                self._tlog.write(bytes(msg.get_msgbuf()))
        if len(self._queue) >= self.options.queue_size:
            self._queue.popleft()
            self.counters["queue_dropped"] += 1
        self._queue.append((msg, peer))
        with contextlib.suppress(Exception):
            if (msg.get_srcSystem(), msg.get_srcComponent()) == self._vehicle_ids:
                self._link_heard = time.monotonic()
        self._wake.set()

    async def _ingest(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            n = 0
            while self._queue:
                msg, peer = self._queue.popleft()
                try:
                    self._handle(msg, peer)
                except Exception:  # never die on a packet
                    self.counters["handler_error"] += 1
                    logger.exception("monitor: handler failed on %s", msg.get_type())
                n += 1
                if n % 256 == 0:
                    await asyncio.sleep(0)

    def _handle(self, msg: Any, peer: Peer) -> None:
        if msg.get_srcSystem() == self.options.vehicle_sysid and msg.get_srcComponent() == self.options.vehicle_compid:
            self._pin(peer)
        for item in self.decoder.decode(msg):
            try:
                if isinstance(item, TimelineRestart):
                    self._restart(item)
                elif isinstance(item, Sample):
                    self._heard_wall[item.sensor] = time.monotonic()
                    events = self.pipeline.on_sample(item)
                    if self.on_sample is not None:
                        self.on_sample(item)
                    self._emit(events)
                    self._record_tick()
                else:
                    self.pipeline.on_command(item)
                    if self.ftc is not None:
                        self._control(item)
            except InputError as exc:
                self.counters[f"input_error:{type(item).__name__}"] += 1
                logger.debug("dropped %s: %s", type(item).__name__, exc)

    def _watch_link(self) -> None:
        """With the link down no vehicle time arrives, so the pipeline cannot find its sensors stale by
        vehicle time: a sensor silent for its stale limit in wall-clock time is reported stale here
        (not failed; nothing else changes), and cleared by its next sample as usual. Only while nothing
        arrives from the vehicle and nothing waits in the queue: a link that is alive but slow to be processed
        (a busy machine) is not a silent one, and per-sensor silence on a live link is the pipeline's
        to find by vehicle time."""
        now = time.monotonic()
        if self._queue:
            return
        for sensor, heard in self._heard_wall.items():
            limit = self.pipeline.stale_limit_s(sensor)
            if now - heard > limit and now - self._link_heard > limit:
                events = self.pipeline.mark_stale(sensor)
                if events:
                    self.counters["stale_by_wall_clock"] += 1
                    self._emit(events)

    def _restart(self, restart: TimelineRestart) -> None:
        """The vehicle rebooted or the link was down too long: say so, clear what was declared, and
        start the filter (and the MM-FTC's blend and integrator) afresh on the new timeline."""
        self.counters["restarts"] += 1
        logger.warning("monitor: %s: re-initialising the filter", restart.reason)
        for m in self._texts.encode(mavlink2.MAV_SEVERITY_NOTICE, f"FDI restart: {restart.reason}"):
            self._send(m)
        self._emit(self.pipeline.restart())
        self._heard_wall.clear()  # the new timeline's sensors are watched from their first sample on
        if self.ftc is not None:
            self.ftc = MultipleModelController(self.model, self.ftc.gains,
                                               blend_rate_per_s=self.config.ftc.blend_rate_per_s)

    def _pin(self, peer: Peer) -> None:
        link = self._link
        if link is None or link.url.kind != "udpin":
            return
        now = time.monotonic()
        stale = link.pinned_peer is None or now - self._pinned_at > self.options.repin_after_s
        if link.pinned_peer != peer and stale:
            link.pin_peer(peer)
            logger.info("monitor: replying to the vehicle at %s:%d", *peer)
        if link.pinned_peer == peer:
            self._pinned_at = now

    def _record_tick(self) -> None:
        k = self.pipeline.k
        if k != self._last_k and self.on_tick is not None:
            self._last_k = k
            self.on_tick(TickRecord(self.pipeline.t_s, self.pipeline.estimate(), self.pipeline.probabilities()))

    # ------------------------------------------------------------------ output
    def _on_mirror_message(self, msg: Any, peer: Peer) -> None:
        """Mirrors are output only: what a GCS sends there is counted, not acted on."""
        self.counters["mirror_input_ignored"] += 1

    def _send(self, msg: Any, *, mirror: bool = True) -> None:
        self._send_all([msg], mirror=mirror)

    def _send_all(self, msgs: list[Any], *, mirror: bool = True) -> None:
        """Several messages at once, packed into as few datagrams as fit (one syscall instead of one
        per message: on loopback the sender pays for the delivery), to the link, its tlog and (unless
        ``mirror`` is False) the mirrors. A failure is counted, never raised."""
        if self._link is None or not msgs:
            return
        try:
            packets = self._link.send_batch(msgs)
        except Exception:
            self.counters["send_error"] += 1
            return
        if self._tlog is not None:
            for packet in packets:
                self._tlog.write(packet)
        for link in self._mirrors if mirror else ():
            try:
                link.send_batch(msgs)
            except Exception:
                self.counters["mirror_send_error"] += 1

    def _emit(self, events: list[Event]) -> None:
        for e in events:
            self.events.append(e)
            severity = mavlink2.MAV_SEVERITY_CRITICAL if e.action == "declared" else mavlink2.MAV_SEVERITY_NOTICE
            for m in self._texts.encode(severity, e.text):
                self._send(m)
            if self._mqtt is not None:
                self._mqtt.publish_event(e.as_dict())
                self._mqtt.set_faults(e.t_s, self.pipeline.active_failures())
            if self.on_event is not None:
                self.on_event(e)

    def _control(self, command: ActuatorCommand) -> None:
        ftc = self.ftc
        if ftc is None:
            return
        t = command.t_s
        m = self.options.manoeuvre
        ramp = self.model.spec.controller.climb_ramp_s
        climb = 0.0 if m is None else climb_rate_command(t, m.climb_start_s, m.climb_rate_mps, ramp)
        weights = self.pipeline.imm.controller_weights()
        u = ftc.step(self.pipeline.estimate(), climb, weights)
        controls = [float(v) for v in self.model.actuators.normalise(u)] + [0.0]
        self._send(self._codec.set_actuator_control_target_encode(
            round(t * 1e6), 0, self.options.vehicle_sysid, self.options.vehicle_compid, controls), mirror=False)
        self.counters["control_sent"] += 1

    def _heartbeat(self) -> None:
        self._send(self._codec.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID,
                                                0, 0, mavlink2.MAV_STATE_ACTIVE))

    def indicator_values(self) -> dict[str, float]:
        imm = self.pipeline.imm
        out: dict[str, float] = {}
        for name, label in SENSOR_INDICATORS.items():
            i = self._bank_of.get(f"sensor:{name}")
            if i is not None:
                out[label] = float(1.0 - imm.probabilities(i)[0])
        act = imm.probabilities(len(imm.banks) - 1)
        for j, name in enumerate(self.model.actuators.names):
            out[ACTUATOR_INDICATORS[name]] = float(act[j + 1])
        out[DROPS_INDICATOR] = float(self.total_drops())
        return out

    def _indicators(self) -> None:
        t_ms = max(0, round(self.pipeline.t_s * 1e3))
        values = self.indicator_values()
        if self.pipeline.k == 0:
            # No sample processed yet: the posteriors are only the prior and would read "healthy", so
            # only the drop counter goes out (a link that rejects everything, e.g. unsigned input to
            # a signing monitor, must still show that it is dropping it).
            values = {DROPS_INDICATOR: values[DROPS_INDICATOR]}
        self._send_all([self._codec.named_value_float_encode(t_ms, name.encode(), value)
                        for name, value in values.items()])
        if self._mqtt is not None:
            self._mqtt.set_indicators(self.pipeline.t_s, values)

    def total_drops(self) -> int:
        dropped = sum(v for k, v in self.counters.items() if k not in _NOT_DROPS)
        dropped += sum(v for k, v in self.decoder.counters.items() if not k.startswith("ignored"))
        if self._link is not None:
            c = self._link.counters
            dropped += sum(c.get(k, 0) for k in ("bad_data", "unsigned_rejected", "bad_signature", "unknown_msgid",
                                                 "truncated", "decode_error"))
        return dropped

    def _log_status(self, *, final: bool = False) -> None:
        if not final and time.monotonic() - self.started_monotonic < 1e-3:
            return
        link = dict(self._link.counters) if self._link is not None else {}
        logger.info(
            "monitor%s: t=%.2f s, events %d, drops %d (service %s, decoder %s, link bad_data %d unsigned %d "
            "bad_signature %d)",
            " stopped" if final else "", self.pipeline.t_s, len(self.events), self.total_drops(),
            dict(self.counters), dict(self.decoder.counters), link.get("bad_data", 0),
            link.get("unsigned_rejected", 0), link.get("bad_signature", 0),
        )


class _Stopped(Exception):
    """Raised inside the task group to end it (cancels the other tasks)."""

