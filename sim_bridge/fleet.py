"""``eagle-eye-sitl --vehicles N``: N simulated vehicles on the same links, one MAVLink system each.

Vehicle ``k`` (1..N) is a :class:`~sim_bridge.endpoint.SitlServer` with system id ``k`` (component 1)
flying the same scenario with seed ``seed + k - 1``. All of them share one
:class:`~fdi_monitor.mavlink.linkset.LinkSet` (one socket per link, one tlog): each tick every vehicle
steps once and sends its own messages as its own sysid. What arrives is handed to the vehicle it is
addressed to (``target_system`` = k; 0 = broadcast, to every vehicle), so MAV_CMD_INJECT_FAILURE to
system k acts on vehicle k only; each vehicle answers with its own COMMAND_ACK and STATUSTEXT. The
allow-list entry ``self:191`` (the default) means each vehicle's own sysid: vehicle k obeys external
control from ``k:191`` only (docs/mavlink.md).

Pacing is the fleet's: one schedule for all vehicles; when the machine cannot keep up, every vehicle
falls behind together (the tick counter ``late_ticks`` counts base ticks started late by more than one
period).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.errors import ConfigError
from fdi_monitor.mavlink.link import Peer
from fdi_monitor.mavlink.linkset import LinkSet
from fdi_monitor.signals import install_stop_handlers, remove_stop_handlers
from sim_bridge.endpoint import SITL_COMPID, SitlServer

__all__ = ["MAX_VEHICLES", "FleetServer"]

logger = logging.getLogger(__name__)

MAX_VEHICLES = 250  # system ids 1..250 (251..255 are ground stations and the broadcast-ish ids)


@dataclass
class FleetServer:
    """Run several :class:`SitlServer` vehicles (``vehicles[k-1]`` has sysid k) on one set of links."""

    vehicles: list[SitlServer]
    counters: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 1 <= len(self.vehicles) <= MAX_VEHICLES:
            raise ConfigError(f"--vehicles: expected 1..{MAX_VEHICLES}, got {len(self.vehicles)}")
        self._by_sysid = {v.sysid: v for v in self.vehicles}
        if len(self._by_sysid) != len(self.vehicles):
            raise ConfigError("FleetServer: two vehicles with the same sysid")
        first = self.vehicles[0]
        self.options = first.options
        self._stop = asyncio.Event()
        self._links: LinkSet | None = None
        for key in ("ticks", "late_ticks", "not_for_us"):
            self.counters.setdefault(key, 0)

    def stop(self) -> None:
        self._stop.set()

    def link_counters(self) -> dict[str, int]:
        return {} if self._links is None else self._links.link_counters()

    def vehicle_counters(self) -> dict[str, int]:
        """Every vehicle's counters summed."""
        out: dict[str, int] = {}
        for v in self.vehicles:
            for k, n in v.counters.items():
                out[k] = out.get(k, 0) + n
        return out

    async def serve(self, urls: Sequence[str]) -> None:
        installed = install_stop_handlers(self.stop)
        try:
            self._links = await LinkSet.open(
                urls, src_system=self.vehicles[0].sysid, src_component=SITL_COMPID, on_message=self._dispatch,
                tlog=self.options.tlog, signing_key=self.options.signing_key,
            )
            for v in self.vehicles:
                v.attach(self._links)
            await self._run()
        finally:
            remove_stop_handlers(installed)
            if self._links is not None:
                await self._links.close()

    def _dispatch(self, msg: mavlink2.MAVLink_message, peer: Peer) -> None:
        """To the vehicle the message is addressed to (0: every vehicle); others are counted."""
        target = getattr(msg, "target_system", None)
        if target is None:
            return  # telemetry of other nodes (a monitor's heartbeat): nothing for a vehicle to act on
        if target == 0:
            for v in self.vehicles:
                v.on_message(msg, peer)
            return
        vehicle = self._by_sysid.get(target)
        if vehicle is None:
            self.counters["not_for_us"] += 1
            return
        vehicle.on_message(msg, peer)

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        first = self.vehicles[0]
        dt_wall = first.sim.model.dt_s / self.options.speedup
        start = loop.time()
        k = 0
        while not self._stop.is_set():
            if self.options.run_to_end and all(v.sim.finished for v in self.vehicles):
                break
            delay = start + k * dt_wall - loop.time()
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._stop.wait(), delay)
                if self._stop.is_set():
                    break
            else:
                if -delay > dt_wall:
                    self.counters["late_ticks"] += 1
                if k % 10 == 0:
                    await asyncio.sleep(0)  # behind schedule: still let the links breathe
            for v in self.vehicles:
                if not (self.options.run_to_end and v.sim.finished):
                    v.tick()
            k += 1
            self.counters["ticks"] += 1
