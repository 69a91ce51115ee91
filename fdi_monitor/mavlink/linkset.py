"""The links of one MAVLink node (the SITL, or the monitor), with its tlog and its reply pinning.

A node listens and answers on its **links**, copies what it sends to **mirrors** (output-only links:
a ground station that should see the monitor's events; what arrives there is counted and ignored),
records everything it receives on its links and everything it sends in one **tlog**, and, with a
:class:`PinPolicy`, answers on a listening UDP link only the address its vehicle sends from, so a stray
or hostile datagram never redirects its replies. Sending never raises: failures are counted
(:attr:`LinkSet.counters`).
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20.common import MAVLink, MAVLink_message

from fdi_monitor.errors import ConfigError
from fdi_monitor.mavlink.link import Link, OnMessage, Peer
from fdi_monitor.mavlink.tlog import TlogWriter

__all__ = ["COUNTER_NAMES", "FleetPinPolicy", "LinkSet", "PinPolicy"]

logger = logging.getLogger(__name__)

#: What :attr:`LinkSet.counters` counts.
COUNTER_NAMES = ("send_error", "mirror_send_error", "mirror_input_ignored", "tlog_error")


@dataclass(frozen=True)
class PinPolicy:
    """Answer, on a ``udpin`` link, only the address that ``(system, component)`` sends from: pinned on
    its first message, moved to a new address only once the pinned one has been silent for
    ``repin_after_s`` (a vehicle whose address changed; a spoofer sending from elsewhere meanwhile
    cannot take the replies over)."""

    system: int
    component: int
    repin_after_s: float = 5.0

    def __post_init__(self) -> None:
        if not self.repin_after_s > 0:
            raise ConfigError(f"PinPolicy.repin_after_s: expected a number > 0, got {self.repin_after_s}")


@dataclass(frozen=True)
class FleetPinPolicy:
    """:class:`PinPolicy` for a node that speaks for several vehicles (a fleet monitor): each system of
    ``systems`` (component ``component``) is pinned on its own, and what is sent for vehicle ``k``
    (:meth:`LinkSet.send` ``as_system=k``) goes only to the address vehicle ``k`` sends from (before it
    was heard: to the link's default targets). One vehicle's address never moves another's replies."""

    systems: frozenset[int]
    component: int
    repin_after_s: float = 5.0

    def __post_init__(self) -> None:
        if not self.repin_after_s > 0:
            raise ConfigError(f"FleetPinPolicy.repin_after_s: expected a number > 0, got {self.repin_after_s}")


class LinkSet:
    """Open with :meth:`open`, close with :meth:`close`; :meth:`send` fans out, :attr:`primary` is the
    first link (the one pinned)."""

    def __init__(self, on_message: OnMessage, *, tlog: TlogWriter | None, pin: PinPolicy | FleetPinPolicy | None,
                 codec: MAVLink, counters: Counter[str] | None = None) -> None:
        self._on_message = on_message
        self._tlog = tlog
        self._pin = pin if isinstance(pin, PinPolicy) else None
        self._fleet_pin = pin if isinstance(pin, FleetPinPolicy) else None
        self._fleet_pinned: dict[int, tuple[Peer, float]] = {}  # system -> (address, last heard there)
        self._codec = codec  # packs for the tlog when there is no link to send on
        self.links: list[Link] = []
        self.mirrors: list[Link] = []
        #: ``COUNTER_NAMES``; the owner's own counter when it passed one (one account of its drops)
        self.counters: Counter[str] = Counter() if counters is None else counters
        self._pinned_at = 0.0

    @classmethod
    async def open(
        cls,
        urls: Sequence[str],
        *,
        src_system: int,
        src_component: int,
        on_message: OnMessage,
        mirrors: Sequence[str] = (),
        tlog: Path | None = None,
        signing_key: bytes | None = None,
        fast_types: Iterable[str] = (),
        pin: PinPolicy | FleetPinPolicy | None = None,
        counters: Counter[str] | None = None,
    ) -> LinkSet:
        """Open every link and mirror (and the tlog); on any failure close what was opened and raise
        (:class:`~fdi_monitor.errors.LinkError` for a bad or busy address). ``fast_types`` go to the
        links (:meth:`Link.open`); ``signing_key`` signs everything sent and rejects unsigned input."""
        writer = TlogWriter(tlog) if tlog is not None else None
        node = cls(on_message, tlog=writer, pin=pin, codec=MAVLink(None, src_system, src_component),
                   counters=counters)
        try:
            for url in urls:
                link = await Link.open(url, src_system=src_system, src_component=src_component,
                                       on_message=node._received, fast_types=fast_types)
                node.links.append(link)
            for url in mirrors:
                mirror = await Link.open(url, src_system=src_system, src_component=src_component,
                                         on_message=node._mirror_received)
                node.mirrors.append(mirror)
            if signing_key is not None:
                for link in (*node.links, *node.mirrors):
                    link.setup_signing(signing_key, sign_outgoing=True, allow_unsigned=None)
        except BaseException:
            await node.close()
            raise
        return node

    @property
    def primary(self) -> Link | None:
        return self.links[0] if self.links else None

    # ------------------------------------------------------------------ receiving
    def _received(self, msg: MAVLink_message, peer: Peer) -> None:
        if self._tlog is not None:
            try:
                self._tlog.write(bytes(msg.get_msgbuf()))
            except Exception:
                self.counters["tlog_error"] += 1
        if self._pin is not None:
            self._repin(msg, peer)
        elif self._fleet_pin is not None:
            self._repin_fleet(msg, peer)
        self._on_message(msg, peer)

    def _mirror_received(self, msg: MAVLink_message, peer: Peer) -> None:
        """Mirrors are output only: what a ground station sends there is counted, not acted on."""
        self.counters["mirror_input_ignored"] += 1

    def _repin(self, msg: MAVLink_message, peer: Peer) -> None:
        pin, link = self._pin, self.primary
        if pin is None or link is None or link.url.kind != "udpin":
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (pin.system, pin.component):
            return
        now = time.monotonic()
        stale = link.pinned_peer is None or now - self._pinned_at > pin.repin_after_s
        if link.pinned_peer != peer and stale:
            link.pin_peer(peer)
            logger.info("%s: replying to %d:%d at %s:%d", link.url, pin.system, pin.component, *peer)
        if link.pinned_peer == peer:
            self._pinned_at = now

    def _repin_fleet(self, msg: MAVLink_message, peer: Peer) -> None:
        pin, link = self._fleet_pin, self.primary
        if pin is None or link is None or link.url.kind != "udpin":
            return
        system = msg.get_srcSystem()
        if system not in pin.systems or msg.get_srcComponent() != pin.component:
            return
        now = time.monotonic()
        current = self._fleet_pinned.get(system)
        if current is None or current[0] == peer or now - current[1] > pin.repin_after_s:
            if current is None or current[0] != peer:
                logger.info("%s: replying to %d:%d at %s:%d", link.url, system, pin.component, *peer)
            self._fleet_pinned[system] = (peer, now)

    def pinned(self, system: int) -> Peer | None:
        """With a :class:`FleetPinPolicy`: the address vehicle ``system``'s replies go to (None: not yet)."""
        current = self._fleet_pinned.get(system)
        return None if current is None else current[0]

    # ------------------------------------------------------------------ sending
    def send(self, messages: Sequence[MAVLink_message], *, mirror: bool = True,
             as_system: int | None = None) -> list[bytes]:
        """Send ``messages`` on every link (packed into as few datagrams as fit) and, unless ``mirror``
        is False, every mirror; record them in the tlog. Returns the packets as the first link sent
        them. Never raises: a failure is counted (``send_error`` / ``mirror_send_error``).

        ``as_system`` (a fleet node): the packets carry that system id (:meth:`Link.send_batch`); with
        a :class:`FleetPinPolicy` the first link sends them only to that vehicle's pinned address."""
        if not messages:
            return []
        packets: list[bytes] = []
        to = None
        if as_system is not None and self._fleet_pin is not None:
            pinned = self._fleet_pinned.get(as_system)
            to = None if pinned is None else (pinned[0],)
        for i, link in enumerate(self.links):
            try:
                sent = link.send_batch(messages, as_system=as_system, to=to if i == 0 else None)
            except Exception:
                self.counters["send_error"] += 1
                continue
            if i == 0:
                packets = sent
        if not self.links:
            with contextlib.suppress(Exception):
                packets = [bytes(m.pack(self._codec)) for m in messages]
        if self._tlog is not None:
            try:
                for packet in packets:
                    self._tlog.write(packet)
            except Exception:
                self.counters["tlog_error"] += 1
        for link in self.mirrors if mirror else ():
            try:
                link.send_batch(messages, as_system=as_system)
            except Exception:
                self.counters["mirror_send_error"] += 1
        return packets

    # ------------------------------------------------------------------ state
    def link_counters(self) -> dict[str, int]:
        """The links' counters summed (bad data, unsigned_rejected, ...); mirrors not included."""
        out: dict[str, int] = {}
        for link in self.links:
            for k, v in link.counters.items():
                out[k] = out.get(k, 0) + v
        return out

    def sizes(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for link in self.links:
            for k, v in link.sizes().items():
                out[k] = out.get(k, 0) + v
        return out

    async def close(self) -> None:
        """Close every link and mirror, then the tlog. Idempotent."""
        for link in (*self.links, *self.mirrors):
            await link.close()
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None
