"""The SITL as a MAVLink 2 vehicle: paced stepping, streams out, commands and fault injection in.

Out (sysid 1, compid 1, MAV_TYPE_VTOL_TILTROTOR), in vehicle time:
HIGHRES_IMU 100 Hz, ATTITUDE 25 Hz, GLOBAL_POSITION_INT 12.5 Hz, VFR_HUD 3 Hz (see
:mod:`sim_bridge.messages`), ACTUATOR_OUTPUT_STATUS 100 Hz (commanded actuators, normalised), HEARTBEAT
1 Hz, STATUSTEXT for injected faults and refused commands, COMMAND_ACK for every COMMAND_LONG to us.

In:
* COMMAND_LONG MAV_CMD_INJECT_FAILURE (420): param1 unit, param2 type, param3 instance (docs/mavlink.md).
  Answered ACCEPTED, or DENIED (bad parameters, no such instance) / UNSUPPORTED (unit or type the
  SITL does not simulate) with a STATUSTEXT saying why. Other commands: UNSUPPORTED.
* SET_ACTUATOR_CONTROL_TARGET group 0, controls[0..6] normalised: an external controller flies the
  vehicle while its commands keep arriving; after ``external_timeout_s`` of vehicle time without one,
  the built-in FCS takes over again.

Who may send what (:class:`AllowPolicy`, ``[allow]`` of ``config/sitl.toml``, :func:`parse_sitl_config`):
by default external control only from the monitor (the vehicle's sysid, component 191: the entry
``"self:191"``, which in a fleet means each vehicle's own sysid) and commands only from ground stations
(system 255, any component). A command from anyone else has no effect and
is answered COMMAND_ACK MAV_RESULT_DENIED, so its sender knows why (``denied_foreign_command``);
external control from anyone else is ignored (``ignored_foreign_control``); both are logged. The
lists apply with signing too: a valid signature proves the sender holds the key, the lists say which
role may do what (and a key holder can write any ids, so they are no authentication).

Nothing a peer sends can stop the loop: every handler failure is caught and counted in ``counters``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.errors import ConfigError
from fdi_monitor.mavlink.link import Peer
from fdi_monitor.mavlink.linkset import LinkSet
from fdi_monitor.mavlink.statustext import StatusTextEncoder
from fdi_monitor.model.scenario import FaultSpec
from fdi_monitor.model.schema import Problems
from fdi_monitor.signals import install_stop_handlers, remove_stop_handlers
from sim_bridge.messages import MessageEncoder
from sim_bridge.sim import Simulation

logger = logging.getLogger(__name__)

SITL_SYSID = 1
SITL_COMPID = 1

# MAV_CMD_INJECT_FAILURE mapping (docs/mavlink.md)
_SENSOR_UNITS = {
    mavlink2.FAILURE_UNIT_SENSOR_GYRO: "gyro",
    mavlink2.FAILURE_UNIT_SENSOR_ACCEL: "accel",
    mavlink2.FAILURE_UNIT_SENSOR_MAG: "ahrs",
    mavlink2.FAILURE_UNIT_SENSOR_GPS: "gps",
    mavlink2.FAILURE_UNIT_SENSOR_BARO: "air_data",
    mavlink2.FAILURE_UNIT_SENSOR_AIRSPEED: "air_data",
}
_SENSOR_TYPES = {
    mavlink2.FAILURE_TYPE_OFF: "no_signal",
    mavlink2.FAILURE_TYPE_STUCK: "stuck",
    mavlink2.FAILURE_TYPE_GARBAGE: "noisy",
    mavlink2.FAILURE_TYPE_WRONG: "bias",
}
_ACTUATOR_TYPES = {mavlink2.FAILURE_TYPE_OFF: "floating", mavlink2.FAILURE_TYPE_STUCK: "stuck",
                   mavlink2.FAILURE_TYPE_WRONG: "loss"}
#: Remaining effectiveness of an injected WRONG (loss) servo failure.
INJECTED_LOSS_SCALE = 0.5
#: Offset of an injected WRONG (bias) failure, per sensor, in each channel's unit: about 10-20 sigma.
INJECTED_BIAS = {"gyro": 0.05, "accel": 0.5, "ahrs": 0.1, "gps": 1.0, "air_data": 3.0}


class CommandRefused(Exception):
    """A command we answer with a non-ACCEPTED result; ``result`` is the MAV_RESULT."""

    def __init__(self, result: int, why: str) -> None:
        super().__init__(why)
        self.result = result


def fault_from_inject(sim: Simulation, unit: float, ftype: float, instance: float) -> tuple[FaultSpec | None, str]:
    """Translate MAV_CMD_INJECT_FAILURE params into a fault (None = recover) and its target.

    Raises :class:`CommandRefused` with DENIED or UNSUPPORTED for anything the SITL cannot honour.
    """
    values = (unit, ftype, instance)
    if not all(math.isfinite(v) and float(v).is_integer() for v in values):
        raise CommandRefused(mavlink2.MAV_RESULT_DENIED, f"params must be whole numbers, got {values}")
    u, t, i = (int(v) for v in values)
    if u in _SENSOR_UNITS:
        if i not in (0, 1):
            raise CommandRefused(mavlink2.MAV_RESULT_DENIED, f"unit {u} has one instance (0 or 1), got {i}")
        target = f"sensor:{_SENSOR_UNITS[u]}"
        modes = _SENSOR_TYPES
    elif u == mavlink2.FAILURE_UNIT_SYSTEM_SERVO:
        names = sim.model.actuators.names
        if not 1 <= i <= len(names):
            raise CommandRefused(mavlink2.MAV_RESULT_DENIED, f"servo instance must be 1..{len(names)}, got {i}")
        target = f"actuator:{names[i - 1]}"
        modes = _ACTUATOR_TYPES
    else:
        raise CommandRefused(mavlink2.MAV_RESULT_UNSUPPORTED, f"failure unit {u} is not simulated")
    if t == mavlink2.FAILURE_TYPE_OK:
        return None, target
    if t not in modes:
        raise CommandRefused(mavlink2.MAV_RESULT_UNSUPPORTED, f"failure type {t} is not simulated for {target}")
    mode = modes[t]
    value = INJECTED_BIAS[target.partition(":")[2]] if mode == "bias" else None
    scale = INJECTED_LOSS_SCALE if mode == "loss" else None
    return FaultSpec(target=target, mode=mode, start_s=sim.t_s, value=value, scale=scale), target


# ---------------------------------------------------------------------- who may command the vehicle

GCS_SYSID = 255  # ground stations (QGroundControl 255:190, MAVProxy 255:230)
_ENTRY = re.compile(r"([0-9]{1,3}|self):([0-9]{1,3}|\*)")
_ENTRY_FORM = ('"SYS:COMP" (each 1..255), "SYS:*" (any component), "self:COMP" / "self:*" (the vehicle\'s own '
               'system id) or "*" (anyone)')
#: The ``system`` of an entry written ``self:...``: the vehicle's own system id (each vehicle's in a fleet).
SELF = "self"


@dataclass(frozen=True)
class Senders:
    """A set of MAVLink senders: ``anyone``, or ``(system, component)`` pairs (component None = any)."""

    entries: tuple[tuple[int | str, int | None], ...] = ()   # system is an id or SELF
    anyone: bool = False

    def permits(self, system: int, component: int, own_system: int = SITL_SYSID) -> bool:
        """Whether ``system:component`` is in the set, ``self`` entries standing for ``own_system``."""
        return self.anyone or any((own_system if s == SELF else s) == system and c in (None, component)
                                  for s, c in self.entries)

    def __str__(self) -> str:
        if self.anyone:
            return "*"
        if not self.entries:
            return "nobody"
        return ", ".join(f"{s}:{'*' if c is None else c}" for s, c in self.entries)


@dataclass(frozen=True)
class AllowPolicy:
    """Who the SITL obeys (``[allow]`` of ``config/sitl.toml``); the defaults are that file's."""

    control: Senders = Senders(((SELF, mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER),))
    commands: Senders = Senders(((GCS_SYSID, None),))

    def __str__(self) -> str:
        return f"control from {self.control}, commands from {self.commands}"


#: Everyone may send everything (the SITL's behaviour before the allow-list); from the command line:
#: a ``--config`` file with ``control = ["*"]`` and ``commands = ["*"]``.
ALLOW_ANYONE = AllowPolicy(Senders(anyone=True), Senders(anyone=True))


def _parse_senders(value: Any, where: str, p: Problems) -> Senders | None:
    if not isinstance(value, list):
        p.expected(where, f"a list of {_ENTRY_FORM}", value)
        return None
    entries: list[tuple[int | str, int | None]] = []
    anyone = False
    for i, item in enumerate(value):
        match = _ENTRY.fullmatch(item) if isinstance(item, str) else None
        ids: tuple[int | str, int | None] | None = None
        if match is not None:
            ids = (SELF if match[1] == SELF else int(match[1]), None if match[2] == "*" else int(match[2]))
        if item == "*":
            anyone = True
        elif (ids is None or not (ids[0] == SELF or 1 <= int(ids[0]) <= 255)
              or not (ids[1] is None or 1 <= ids[1] <= 255)):
            p.expected(f"{where}[{i}]", _ENTRY_FORM, item)
        else:
            entries.append(ids)
    return Senders(tuple(entries), anyone)


def parse_sitl_config(data: Mapping[str, Any], *, source: str) -> AllowPolicy:
    """Validate a ``sitl.toml`` mapping. Unknown sections and keys, lists that are not lists of strings
    and malformed entries are reported together, each naming the file and the item
    (``allow.control[1]``); a missing key keeps the default of :class:`AllowPolicy`.

    Raises :class:`~fdi_monitor.errors.ConfigError`.
    """
    p = Problems(source)
    p.unknown_keys(data, "", ("allow",))
    policy = AllowPolicy()
    allow = p.table(data.get("allow", {}), "allow") or {}
    p.unknown_keys(allow, "allow", ("control", "commands"))
    parsed: dict[str, Senders] = {}
    for key in ("control", "commands"):
        if key in allow:
            senders = _parse_senders(allow[key], f"allow.{key}", p)
            if senders is not None:
                parsed[key] = senders
    p.raise_if_any()
    return AllowPolicy(control=parsed.get("control", policy.control), commands=parsed.get("commands", policy.commands))


@dataclass
class SitlOptions:
    speedup: float = 1.0
    run_to_end: bool = True                 # exit after the scenario's duration_s
    external_timeout_s: float = 0.25        # vehicle time without SET_ACTUATOR_CONTROL_TARGET
    tlog: Path | None = None
    allow: AllowPolicy = field(default_factory=AllowPolicy)  # who may send control and commands
    signing_key: bytes | None = None                # sign output, reject unsigned / wrongly signed input


@dataclass
class _External:
    command_rad: np.ndarray
    t_s: float


@dataclass
class SitlServer:
    """Runs a :class:`Simulation` on real links, paced to real time (or ``speedup`` times faster)."""

    sim: Simulation
    options: SitlOptions = field(default_factory=SitlOptions)
    counters: dict[str, int] = field(default_factory=dict)
    sysid: int = SITL_SYSID   # this vehicle's system id (vehicle k of a fleet: k)

    def __post_init__(self) -> None:
        if not self.options.speedup > 0:
            raise ConfigError(f"--speedup: expected a number > 0, got {self.options.speedup}")
        if not 1 <= self.sysid <= 254:
            raise ConfigError(f"sysid: expected 1..254, got {self.sysid}")
        self._codec = mavlink2.MAVLink(None, self.sysid, SITL_COMPID)
        self._encoder = MessageEncoder(self.sim.model, self._codec)
        self._texts = StatusTextEncoder(self._codec)
        self._links: LinkSet | None = None
        self._external: _External | None = None
        self._pending: list[mavlink2.MAVLink_message] = []
        self._stop = asyncio.Event()
        self._logged_senders: set[tuple[str, int, int]] = set()
        for key in ("commands", "injections", "refused", "external_commands", "bad_external", "handler_errors",
                    "ignored_foreign_control", "denied_foreign_command"):
            self.counters.setdefault(key, 0)

    # ------------------------------------------------------------------ lifecycle
    def stop(self) -> None:
        self._stop.set()

    def link_counters(self) -> dict[str, int]:
        """The links' counters summed (bad data, unsigned_rejected, ...)."""
        return {} if self._links is None else self._links.link_counters()

    async def serve(self, urls: Sequence[str]) -> None:
        """Open the links, run until the scenario ends or :meth:`stop` / SIGINT / SIGTERM, close."""
        installed = install_stop_handlers(self.stop)
        try:
            # every link answers its peers; the link set records the tlog of all of them
            self._links = await LinkSet.open(
                urls, src_system=SITL_SYSID, src_component=SITL_COMPID, on_message=self._on_message,
                tlog=self.options.tlog, signing_key=self.options.signing_key,
            )
            await self._run()
        finally:
            remove_stop_handlers(installed)
            if self._links is not None:
                await self._links.close()

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        dt_wall = self.sim.model.dt_s / self.options.speedup
        start = loop.time()
        rate = self.sim.model.spec.base_rate_hz
        while not self._stop.is_set():
            if self.options.run_to_end and self.sim.finished:
                break
            delay = start + self.sim.k * dt_wall - loop.time()
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._stop.wait(), delay)
                if self._stop.is_set():
                    break
            elif self.sim.k % 10 == 0:
                await asyncio.sleep(0)  # behind schedule: still let the links breathe
            self._tick(rate)

    # ------------------------------------------------------------------ one tick
    def attach(self, links: LinkSet) -> None:
        """Share a fleet's link set (:mod:`sim_bridge.fleet`): this vehicle sends on it as its own
        sysid; the fleet opens and closes it and hands this vehicle its messages (:meth:`on_message`)."""
        self._links = links

    def tick(self) -> None:
        """One base-rate step of the vehicle and its messages (the fleet's loop calls it)."""
        self._tick(self.sim.model.spec.base_rate_hz)

    def on_message(self, msg: mavlink2.MAVLink_message, peer: Peer) -> None:
        """A message for this vehicle (the fleet dispatches by target system)."""
        self._on_message(msg, peer)

    def _tick(self, rate_hz: float) -> None:
        sim = self.sim
        ext = self._external
        command = None
        if ext is not None and sim.t_s - ext.t_s <= self.options.external_timeout_s:
            command = ext.command_rad
        elif ext is not None:
            self._external = None
            self._status(mavlink2.MAV_SEVERITY_WARNING, "SITL: external control timed out, FCS flies")
        out = sim.tick(command)
        messages = self._encoder.tick_messages(out, heartbeat=out.k % round(rate_hz) == 0)
        messages.extend(self._pending)
        self._pending.clear()
        self._send(messages)

    def _send(self, messages: list[mavlink2.MAVLink_message]) -> None:
        """One tick's messages, batched into as few datagrams as fit (as autopilots do)."""
        if self._links is not None:
            self._links.send(messages, as_system=None if self.sysid == SITL_SYSID else self.sysid)

    def _status(self, severity: int, text: str) -> None:
        self._pending.extend(self._texts.encode(severity, text))

    # ------------------------------------------------------------------ input
    def _on_message(self, msg: mavlink2.MAVLink_message, peer: Peer) -> None:
        try:
            msg_id = msg.get_msgId()
            if msg_id == mavlink2.MAVLINK_MSG_ID_COMMAND_LONG:
                self._on_command(msg)
            elif msg_id == mavlink2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
                self._on_actuator_target(msg)
        except Exception:  # a packet must never stop the vehicle; count and carry on
            self.counters["handler_errors"] += 1
            logger.exception("SITL: handler failed on %s from %s", msg.get_type(), peer)

    def _permitted(self, msg: mavlink2.MAVLink_message, kind: str) -> bool:
        """From a sender the allow-list permits for ``kind`` ("control" or "command"); a foreign sender is
        counted (``denied_foreign_command`` / ``ignored_foreign_control``) and logged (loudly the first
        time per sender and kind, for at most 64 senders, then quietly: a flood must not flood the log)."""
        allow = self.options.allow
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        if (allow.control if kind == "control" else allow.commands).permits(system, component, self.sysid):
            return True
        verb = "denied" if kind == "command" else "ignored"
        self.counters[f"{verb}_foreign_{kind}"] += 1
        sender = (kind, system, component)
        first = sender not in self._logged_senders and len(self._logged_senders) < 64
        if first:
            self._logged_senders.add(sender)
        logger.log(logging.WARNING if first else logging.DEBUG,
                   "SITL: %s %s from %d:%d (not in the allow-list: %s)%s", verb, msg.get_type(), system, component,
                   allow, "; further ones from it are only counted" if first else "")
        return False

    def _ack(self, msg: mavlink2.MAVLink_message, result: int) -> None:
        self._pending.append(
            self._codec.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        )

    def _on_command(self, msg: mavlink2.MAVLink_message) -> None:
        if msg.target_system not in (0, self.sysid):
            return
        if not self._permitted(msg, "command"):
            self._ack(msg, mavlink2.MAV_RESULT_DENIED)
            return
        self.counters["commands"] += 1
        result = mavlink2.MAV_RESULT_ACCEPTED
        if msg.command != mavlink2.MAV_CMD_INJECT_FAILURE:
            result = mavlink2.MAV_RESULT_UNSUPPORTED
            self._status(mavlink2.MAV_SEVERITY_INFO, f"SITL: command {msg.command} unsupported")
        else:
            try:
                fault, target = fault_from_inject(self.sim, msg.param1, msg.param2, msg.param3)
            except CommandRefused as refused:
                result = refused.result
                self.counters["refused"] += 1
                self._status(mavlink2.MAV_SEVERITY_WARNING, f"SITL: inject refused: {refused}")
            else:
                try:
                    if fault is None:
                        self.sim.recover(target)
                        self._status(mavlink2.MAV_SEVERITY_NOTICE, f"SITL: {target} recovered")
                    else:
                        self.sim.inject(fault)
                        self._status(mavlink2.MAV_SEVERITY_WARNING, f"SITL: injected {target} {fault.label}")
                    self.counters["injections"] += 1
                except Exception:  # a bug must not leave the sender without an answer
                    result = mavlink2.MAV_RESULT_FAILED
                    self.counters["handler_errors"] += 1
                    logger.exception("SITL: inject failed")
        self._ack(msg, result)

    def _on_actuator_target(self, msg: mavlink2.MAVLink_message) -> None:
        if msg.target_system not in (0, self.sysid) or msg.group_mlx != 0 or not self._permitted(msg, "control"):
            return
        n = self.sim.model.n_actuators
        controls = np.asarray(msg.controls[:n], dtype=float)
        if not np.all(np.isfinite(controls)):
            self.counters["bad_external"] += 1
            return
        self.counters["external_commands"] += 1
        if self._external is None:
            self._status(mavlink2.MAV_SEVERITY_NOTICE, "SITL: external controller flies")
        delta = self.sim.model.actuators.denormalise(np.clip(controls, -1.0, 1.0))
        self._external = _External(delta, self.sim.t_s)
