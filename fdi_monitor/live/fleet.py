"""The fleet monitor: ``fdi-monitor run --sysid 1-N`` watches several vehicles on one link.

One :class:`~fdi_monitor.mavlink.linkset.LinkSet` (one socket per link, the tlog, the mirrors) and,
per vehicle, a whole :class:`~fdi_monitor.live.service.MonitorService` of its own: its inbox,
:class:`~fdi_monitor.mavlink.telemetry.TelemetryReader`, :class:`~fdi_monitor.runs.trace.PipelineDriver`,
watchdog, outputs, MM-FTC (``--ftc``) and MQTT publisher (one broker connection per vehicle, topics
``fdi/<k>/...``, its own Will, client id ``fdi-monitor-<k>``). What arrives is handed to the inbox of
the vehicle whose system id sent it (anything else is counted as ``other_system`` and dropped); what
vehicle k's monitor says goes out as system k, component 191, to vehicle k (replies pinned per vehicle
address, :class:`~fdi_monitor.mavlink.linkset.FleetPinPolicy`) and to every mirror.

Isolation: nothing one vehicle sends reaches another's pipeline; a vehicle joining, leaving (its
watchdog says its sensors are stale), rebooting (its filter restarts) or sending garbage (its own
counters) leaves the others as they were. Link-level rejections (a datagram that does not decode
names no vehicle) are counted by the link set and logged in the fleet's status line, not in any one
vehicle's ``fdi_drops``.

The vehicles are not batched: each runs its own pipeline per sample (see benchmarks/results/fleet.md
for what that costs and what a batched kernel would buy).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import signal
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from fdi_monitor.control.ftc import design_gains
from fdi_monitor.errors import ConfigError
from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.pipeline import warm_up
from fdi_monitor.live.outputs import MONITOR_COMPID
from fdi_monitor.live.service import MonitorService, ServiceOptions
from fdi_monitor.mavlink.link import Peer
from fdi_monitor.mavlink.linkset import FleetPinPolicy, LinkSet
from fdi_monitor.mavlink.sensor_map import SensorMap
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.signals import install_stop_handlers, remove_stop_handlers

__all__ = ["FleetService", "parse_sysids"]

logger = logging.getLogger(__name__)

MAX_SYSID = 250


def parse_sysids(text: str) -> tuple[int, ...]:
    """``"1"``, ``"1-20"``, ``"1-20,31"`` -> the sorted system ids. Raises :class:`ConfigError` naming
    the bad part (ids are 1..250; a range's end must not be below its start; no id twice)."""
    ids: list[int] = []
    parts = text.split(",")
    for part in parts:
        lo_s, dash, hi_s = part.strip().partition("-")
        try:
            lo = int(lo_s)
            hi = int(hi_s) if dash else lo
        except ValueError:
            raise ConfigError(f"--sysid: {part!r}: expected a system id N or a range N-M (ids 1..{MAX_SYSID}), "
                              f"in {text!r}") from None
        if not (1 <= lo <= MAX_SYSID and 1 <= hi <= MAX_SYSID) or hi < lo:
            raise ConfigError(f"--sysid: {part!r}: expected ids in 1..{MAX_SYSID} and a range N-M with N <= M, "
                              f"in {text!r}")
        for k in range(lo, hi + 1):
            if k in ids:
                raise ConfigError(f"--sysid: {part!r}: system id {k} given twice, in {text!r}")
            ids.append(k)
    return tuple(sorted(ids))


class FleetService:
    """Several vehicles, one link: :meth:`run` until :meth:`stop`, SIGINT or SIGTERM.

    ``options`` is the template of every vehicle's :class:`ServiceOptions`: its ``link``, ``tlog``,
    ``mirrors`` and ``signing_key`` are the fleet's; ``vehicle_sysid`` is replaced by each id of
    ``sysids`` (and the MQTT options' ``sysid`` with it)."""

    def __init__(self, model: VehicleModel, config: MonitorConfig, sensor_map: SensorMap, options: ServiceOptions,
                 sysids: tuple[int, ...], *, on_event: Callable[[int, Event], None] | None = None) -> None:
        if not sysids or len(set(sysids)) != len(sysids):
            raise ConfigError(f"FleetService.sysids: expected distinct system ids, got {sysids}")
        self.options = options
        self.sensor_map = sensor_map
        self.counters: Counter[str] = Counter()
        self.vehicles: dict[int, MonitorService] = {}
        # what every vehicle's monitor would do alike, done once: the LQR bank, the compiled kernels
        gains = design_gains(model, model.spec.controller) if options.ftc else None
        warm_up(model, config)
        for k in sysids:
            mqtt = None if options.mqtt is None else dataclasses.replace(options.mqtt, sysid=k)
            vehicle_options = dataclasses.replace(options, vehicle_sysid=k, mqtt=mqtt, tlog=None, mirrors=())
            service = MonitorService(model, config, sensor_map, vehicle_options, ftc_gains=gains, warm=False)
            if on_event is not None:
                service.on_event = (lambda e, k=k: on_event(k, e))
            self.vehicles[k] = service
        self._stop = asyncio.Event()
        self._links: LinkSet | None = None
        self._installed: list[signal.Signals] = []
        self.ready = asyncio.Event()
        self.stop_signal: signal.Signals | None = None
        self.started_monotonic = 0.0

    def stop(self) -> None:
        self._stop.set()
        for v in self.vehicles.values():
            v.stop()

    def _stopped_by(self, sig: signal.Signals) -> None:
        if self.stop_signal is None:
            self.stop_signal = sig

    def _dispatch(self, msg: Any, peer: Peer) -> None:
        """To the inbox of the vehicle that sent it; anything from another system is counted."""
        try:
            vehicle = self.vehicles.get(msg.get_srcSystem())
        except Exception:
            self.counters["unreadable_ids"] += 1
            return
        if vehicle is None:
            self.counters["other_system"] += 1
            return
        vehicle.inbox.put(msg, peer)

    @property
    def links(self) -> LinkSet | None:
        return self._links

    async def run(self) -> None:
        """Open the link set, run every vehicle's tasks until stopped, shut every vehicle down (each
        within its own bounded times, together), close the links."""
        o = self.options
        self._installed = install_stop_handlers(self.stop, on_signal=self._stopped_by)
        self.started_monotonic = time.monotonic()
        try:
            self._links = await LinkSet.open(
                [o.link], src_system=min(self.vehicles), src_component=MONITOR_COMPID, on_message=self._dispatch,
                mirrors=o.mirrors, tlog=o.tlog, signing_key=o.signing_key, fast_types=self.sensor_map.messages,
                pin=FleetPinPolicy(frozenset(self.vehicles), o.vehicle_compid, o.repin_after_s),
                counters=self.counters,
            )
            for v in self.vehicles.values():
                await v.startup(shared=self._links)
            async with asyncio.TaskGroup() as tg:
                for k, v in self.vehicles.items():
                    tg.create_task(v.serve(), name=f"vehicle-{k}")
                tg.create_task(self._status(), name="fleet-status")
                self.ready.set()
                await self._stop.wait()
                for v in self.vehicles.values():
                    v.stop()
                raise _Stopped
        except* _Stopped:
            pass
        finally:
            remove_stop_handlers(self._installed)
            self._installed = []
            await asyncio.gather(*(v.shutdown() for v in self.vehicles.values()), return_exceptions=True)
            if self._links is not None:
                try:
                    async with asyncio.timeout(o.shutdown_timeout_s):
                        await self._links.close()
                except TimeoutError:
                    logger.warning("fleet: links not closed within %.1f s", o.shutdown_timeout_s)

    async def _status(self) -> None:
        while True:
            await asyncio.sleep(self.options.status_period_s)
            with contextlib.suppress(Exception):
                self.log_status()

    def log_status(self) -> None:
        link = self._links.link_counters() if self._links is not None else {}
        logger.info("fleet: %d vehicles, events %d, fleet counters %s, link bad_data %d unsigned %d bad_signature %d",
                    len(self.vehicles), sum(len(v.events) for v in self.vehicles.values()), dict(self.counters),
                    link.get("bad_data", 0), link.get("unsigned_rejected", 0), link.get("bad_signature", 0))

    def total_drops(self) -> int:
        """Every vehicle's drops, the fleet's own (other systems) and the link's rejections."""
        link = self._links.link_counters() if self._links is not None else {}
        return (sum(v.total_drops() for v in self.vehicles.values())
                + sum(n for k, n in self.counters.items() if k in ("other_system", "unreadable_ids", "send_error"))
                + sum(link.get(k, 0) for k in ("bad_data", "unsigned_rejected", "bad_signature", "unknown_msgid",
                                               "truncated", "decode_error")))


class _Stopped(Exception):
    """Raised inside the task group to end it."""
