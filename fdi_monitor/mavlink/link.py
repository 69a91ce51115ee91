"""An asyncio MAVLink 2 link opened from a pymavlink-style connection string (:mod:`~fdi_monitor.mavlink.url`).

Why not ``pymavlink.mavutil``: its connections are blocking sockets polled from threads, it picks the
wire protocol from the ``MAVLINK20`` environment variable (process-global, and switched behind your
back), and its ``udpin`` replies to whoever sent the last datagram, so any stray packet redirects the
link. Here the sockets are asyncio transports, the codec is always
:class:`pymavlink.dialects.v20.common.MAVLink` (MAVLink 2), and the reply policy is explicit.

Robustness rules, all visible in :attr:`Link.counters`:

* Decoding never raises out of the link: ``BAD_DATA`` from the robust parser, unknown message ids (their
  CRC cannot be checked), signature rejections and any exception thrown inside pymavlink are counted and
  dropped. An exception raised by the ``on_message`` callback is counted too.
* A MAVLink packet never spans UDP datagrams, so each datagram is decoded on its own: leftover bytes
  of a truncated frame are counted and discarded instead of swallowing the start of the next datagram.
* Sockets are plain asyncio transports with protocol callbacks (``create_datagram_endpoint``,
  ``create_server``, ``create_connection``): no threads, and no reader task per TCP client.
* Output is never queued without bound: while a transport's write buffer is above its high-water mark
  (asyncio ``pause_writing``), packets for it are dropped and counted.
* Signing (:meth:`Link.setup_signing`): a packet's signature is verified *before* its timestamp is
  allowed to move its stream's replay window (pymavlink does it the other way round, see
  :class:`~fdi_monitor.mavlink.signing.VerifyingDecoder`), and outgoing timestamps follow the wall
  clock rather than only counting packets, so a receiver that starts later still accepts us as a new
  stream.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import socket
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from types import TracebackType
from typing import Final, Self, TypeAlias

from pymavlink.dialects.v20.common import (
    MAVLink,
    MAVLink_bad_data,
    MAVLink_message,
    MAVLink_unknown,
    MAVLinkSigning,
)

from fdi_monitor.errors import ConfigError, InputError, LinkError
from fdi_monitor.mavlink.fastframe import FastMessage, FrameDecoder
from fdi_monitor.mavlink.framing import decode_whole_datagram, is_signed_frame, pack_datagrams
from fdi_monitor.mavlink.peers import PeerTable
from fdi_monitor.mavlink.signing import SIGNING_KEY_LEN, compact_decoder, new_decoder, reset_decoder, signing_now
from fdi_monitor.mavlink.sockets import (
    DatagramProtocol,
    Peer,
    StreamProtocol,
    as_peer,
    enlarge_buffers,
)
from fdi_monitor.mavlink.url import LinkUrl, parse_url

__all__ = [
    "COUNTER_NAMES",
    "AllowUnsigned",
    "Link",
    "OnMessage",
    "Peer",
    "PeerFilter",
]

logger = logging.getLogger(__name__)

OnMessage: TypeAlias = Callable[[MAVLink_message, Peer], None]
PeerFilter: TypeAlias = Callable[[Peer], bool]
AllowUnsigned: TypeAlias = Callable[[MAVLink, int], bool]
"""pymavlink's ``allow_unsigned_callback``: ``(codec, msg_id) -> accept``."""

COUNTER_NAMES: Final[tuple[str, ...]] = (
    "rx_bytes",  # bytes received (all peers, before filtering)
    "rx_datagrams",  # UDP datagrams received
    "rx_messages",  # good messages decoded (delivered to on_message)
    "tx_messages",  # messages encoded by send()
    "tx_bytes",  # bytes of encoded messages
    "bad_data",  # BAD_DATA from the parser: bad prefix, CRC, length, flags
    "unsigned_rejected",  # unsigned packet refused because signing is on
    "bad_signature",  # signed packet whose signature or timestamp did not verify
    "unsigned_allowed",  # packet without a valid signature let through by allow_unsigned
    "unknown_msgid",  # message id not in the common dialect (CRC unverifiable), dropped
    "truncated",  # datagram ending inside a frame; the partial frame was discarded
    "decode_error",  # exception raised inside pymavlink while decoding
    "callback_error",  # exception raised by on_message, peer_filter or allow_unsigned
    "send_error",  # OSError while writing to a peer
    "send_dropped",  # packet for a peer whose transport buffer is full
    "send_no_peer",  # send() with nobody to send to
    "peer_rejected",  # datagram or connection refused by peer_filter or the peer limit
    "peer_expired",  # udpin peer silent for more than peer_timeout_s
    "peer_evicted",  # udpin peer dropped to make room (more than max_peers live)
    "socket_error",  # error reported by the socket (e.g. ICMP unreachable)
    "disconnects",  # TCP connections that ended
    "reconnects",  # successful TCP client reconnections
)

_CLOSE_GRACE_S: Final = 0.2
_RETRY_MIN_S: Final = 0.05
_RETRY_MAX_S: Final = 1.0


class Link:
    """An open MAVLink 2 link. Create it with :meth:`open`; close it with :meth:`close` or ``async with``.

    Every good decoded message is handed to ``on_message(msg, peer)`` from the event loop; the callback
    must not block. :meth:`send` encodes with the link's own codec (so sequence numbers advance and the
    header carries ``src_system``/``src_component``), writes to the current reply targets
    (:attr:`targets`) and returns the packed bytes for logging.

    Reply targets by kind: ``udpin`` sends to every peer that sent at least one good message within
    ``peer_timeout_s`` (at most ``max_peers``, least recently heard evicted first); ``udpout`` to its
    fixed address; ``tcpin`` to every connected client (at most ``max_peers``; more are refused);
    ``tcp`` to the server. :meth:`pin_peer` overrides this with a single address.
    """

    def __init__(
        self,
        url: LinkUrl,
        *,
        src_system: int,
        src_component: int,
        on_message: OnMessage,
        peer_filter: PeerFilter | None,
        peer_timeout_s: float,
        max_peers: int,
        fast_types: Iterable[str] = (),
    ) -> None:
        """Use :meth:`open`; the constructor only prepares state and opens nothing."""
        if not (0 <= src_system <= 255 and 0 <= src_component <= 255):
            raise ConfigError(f"src_system/src_component must be 0..255, got {src_system}/{src_component}")
        if not peer_timeout_s > 0:
            raise ConfigError(f"peer_timeout_s must be > 0, got {peer_timeout_s}")
        if max_peers < 1:
            raise ConfigError(f"max_peers must be >= 1, got {max_peers}")
        self._url = url
        self._on_message = on_message
        self._peer_filter = peer_filter
        self._peer_timeout_s = float(peer_timeout_s)
        self._max_peers = int(max_peers)
        self._signing = MAVLinkSigning()
        self._codec = MAVLink(None, src_system, src_component)
        self._codec.signing = self._signing
        self._counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self._pinned: Peer | None = None
        self._fixed_peer: Peer | None = None
        self._udp_transport: asyncio.DatagramTransport | None = None
        self._udp_protocol: DatagramProtocol | None = None
        self._udp_decoders: OrderedDict[Peer, MAVLink] = OrderedDict()
        self._heard = PeerTable(peer_timeout_s, max_peers, on_expired=lambda: self.count("peer_expired"),
                                on_evicted=lambda: self.count("peer_evicted"))  # udpin reply targets
        self._server: asyncio.Server | None = None
        self._conns: dict[Peer, StreamProtocol] = {}
        self._reconnect_task: asyncio.Task[None] | None = None
        self._connecting = False  # the tcp client is inside _connect(): no second reconnect loop
        self._peers_changed = asyncio.Event()
        self._closing = False
        self._closed = asyncio.Event()
        self._callback_error_logged = False
        self._fast = FrameDecoder(fast_types) if fast_types else None
        self._system_seqs: dict[int, int] = {}  # send_batch(as_system=...): each system's own sequence

    # ------------------------------------------------------------------ opening

    @classmethod
    async def open(
        cls,
        url: str | LinkUrl,
        *,
        src_system: int,
        src_component: int,
        on_message: OnMessage,
        peer_filter: PeerFilter | None = None,
        peer_timeout_s: float = 10.0,
        max_peers: int = 8,
        connect_timeout_s: float = 5.0,
        fast_types: Iterable[str] = (),
    ) -> Link:
        """Open a link.

        Parameters
        ----------
        url
            Connection string (see :func:`parse_url`) or a parsed :class:`LinkUrl`.
        src_system, src_component
            Our MAVLink system and component ids, written into every packet we send.
        on_message
            Called as ``on_message(msg, peer)`` for each good message received.
        peer_filter
            ``peer_filter(peer) -> bool``; datagrams and TCP connections from a peer for which it
            returns False are dropped (counted as ``peer_rejected``).
        peer_timeout_s
            ``udpin`` only: a peer silent for longer stops being a reply target.
        max_peers
            ``udpin``: live reply targets kept; ``tcpin``: clients accepted at once.
        connect_timeout_s
            ``tcp`` only: how long to keep retrying the first connection before raising.
        fast_types
            Message types (pymavlink names) to decode with
            :class:`~fdi_monitor.mavlink.fastframe.FrameDecoder` instead of pymavlink's parser: on
            UDP without signing, a datagram made only of whole, valid frames of these types is
            decoded so (same checks, same field values, messages are
            :class:`~fdi_monitor.mavlink.fastframe.FastMessage`); any other datagram, and every
            datagram of a signed link, goes to pymavlink as before.

        Raises
        ------
        LinkError
            Bad connection string, address in use, host not resolvable, or (``tcp``) no server
            accepted a connection within ``connect_timeout_s``.
        """
        parsed = url if isinstance(url, LinkUrl) else parse_url(url)
        link = cls(
            parsed,
            src_system=src_system,
            src_component=src_component,
            on_message=on_message,
            peer_filter=peer_filter,
            peer_timeout_s=peer_timeout_s,
            max_peers=max_peers,
            fast_types=fast_types,
        )
        try:
            await link._start(connect_timeout_s)
        except BaseException:
            await link.close()
            raise
        return link

    async def _start(self, connect_timeout_s: float) -> None:
        loop = asyncio.get_running_loop()
        url = self._url
        try:
            if url.kind == "udpin":
                transport, protocol = await loop.create_datagram_endpoint(
                    lambda: DatagramProtocol(self), local_addr=(url.host, url.port)
                )
                self._udp_transport, self._udp_protocol = transport, protocol
                enlarge_buffers(transport)
            elif url.kind == "udpout":
                infos = await loop.getaddrinfo(url.host, url.port, type=socket.SOCK_DGRAM)
                if not infos:
                    raise LinkError(f"cannot resolve {url}")
                family, _, _, _, sockaddr = infos[0]
                self._fixed_peer = as_peer(sockaddr)
                wildcard = "::" if family == socket.AF_INET6 else "0.0.0.0"
                transport, protocol = await loop.create_datagram_endpoint(
                    lambda: DatagramProtocol(self), local_addr=(wildcard, 0), family=family
                )
                self._udp_transport, self._udp_protocol = transport, protocol
                enlarge_buffers(transport)
            elif url.kind == "tcpin":
                self._server = await loop.create_server(lambda: StreamProtocol(self), url.host, url.port)
            else:
                await self._connect(timeout_s=connect_timeout_s)
        except OSError as exc:
            if isinstance(exc, LinkError):
                raise
            raise LinkError(f"cannot open {url}: {exc}") from exc

    async def _connect(self, *, timeout_s: float | None) -> None:
        """Connect the TCP client, retrying with jittered backoff for ``timeout_s`` (None: forever)."""
        self._connecting = True
        try:
            await self._connect_loop(timeout_s)
        finally:
            self._connecting = False

    async def _connect_loop(self, timeout_s: float | None) -> None:
        loop = asyncio.get_running_loop()
        deadline_s = None if timeout_s is None else time.monotonic() + timeout_s
        delay_s = _RETRY_MIN_S
        attempts = 0
        while True:
            attempts += 1
            remaining_s = None if deadline_s is None else deadline_s - time.monotonic()
            try:
                async with asyncio.timeout(remaining_s):
                    await loop.create_connection(
                        lambda: StreamProtocol(self), self._url.host, self._url.port
                    )
                return
            except OSError as exc:  # includes TimeoutError and refused connections
                if deadline_s is not None and time.monotonic() + delay_s >= deadline_s:
                    raise LinkError(
                        f"cannot connect to {self._url}: no server accepted within {timeout_s} s"
                        f" ({attempts} attempt(s); last error: {str(exc) or type(exc).__name__})"
                    ) from exc
            await asyncio.sleep(delay_s * random.uniform(0.8, 1.2))
            delay_s = min(delay_s * 2, _RETRY_MAX_S)

    async def _reconnect(self) -> None:
        await self._connect(timeout_s=None)
        self.count("reconnects")

    # ------------------------------------------------------------------ public state

    @property
    def url(self) -> LinkUrl:
        """The parsed connection string."""
        return self._url

    @property
    def codec(self) -> MAVLink:
        """The outgoing codec, for its ``*_encode`` helpers (``link.codec.heartbeat_encode(...)``).

        Sending through ``codec.*_send`` is not supported (it has no file); use :meth:`send`.
        """
        return self._codec

    @property
    def signing_state(self) -> MAVLinkSigning:
        """The one signing state shared by the encoder and every peer's decoder."""
        return self._signing

    @property
    def counters(self) -> dict[str, int]:
        """A snapshot of the link's counters (names in :data:`COUNTER_NAMES`)."""
        return dict(self._counters)

    @property
    def is_closed(self) -> bool:
        """True once :meth:`close` has started."""
        return self._closing

    @property
    def local_address(self) -> Peer | None:
        """Our own bound address (useful with port 0), or None if there is no socket yet."""
        if self._udp_transport is not None:
            return as_peer(self._udp_transport.get_extra_info("sockname"))
        if self._server is not None and self._server.sockets:
            return as_peer(self._server.sockets[0].getsockname())
        for conn in self._conns.values():
            if conn.transport is not None:
                return as_peer(conn.transport.get_extra_info("sockname"))
        return None

    @property
    def peers(self) -> tuple[Peer, ...]:
        """The peers :meth:`send` would reach without a pin: see the class docstring."""
        kind = self._url.kind
        if kind == "udpin":
            return self._heard.live(time.monotonic())
        if kind == "udpout":
            return (self._fixed_peer,) if self._fixed_peer is not None else ()
        return tuple(self._conns)

    @property
    def pinned_peer(self) -> Peer | None:
        """The peer fixed by :meth:`pin_peer`, or None."""
        return self._pinned

    @property
    def targets(self) -> tuple[Peer, ...]:
        """Where :meth:`send` writes right now: the pinned peer if any (TCP: only while connected)."""
        if self._pinned is None:
            return self.peers
        if self._url.kind in ("udpin", "udpout") or self._pinned in self._conns:
            return (self._pinned,)
        return ()

    def sizes(self) -> dict[str, int]:
        """Lengths of the link's per-peer tables (for leak checks of long runs)."""
        return {"Link.udp_decoders": len(self._udp_decoders), "Link.heard": len(self._heard)}

    def pin_peer(self, addr: Peer | None) -> None:
        """Send only to ``addr`` from now on (None: back to the kind's default policy).

        The monitor pins the vehicle's address so that a stray datagram cannot redirect its replies.
        For UDP the pinned address is used whether or not it has been heard from; for TCP it must be a
        connected client's ``(host, port)``, otherwise nothing is sent.
        """
        self._pinned = None if addr is None else as_peer(addr)

    async def wait_for_peers(self, count: int = 1, *, timeout_s: float) -> tuple[Peer, ...]:
        """Wait until at least ``count`` peers are known (TCP: connected; udpin: heard from).

        Raises :class:`LinkError` if that does not happen within ``timeout_s``.
        """
        try:
            async with asyncio.timeout(timeout_s):
                while len(self.peers) < count:
                    self._peers_changed.clear()
                    await self._peers_changed.wait()
        except TimeoutError as exc:
            raise LinkError(f"{self._url}: {len(self.peers)} of {count} peer(s) after {timeout_s} s") from exc
        return self.peers

    # ------------------------------------------------------------------ signing

    def setup_signing(
        self,
        key: bytes,
        *,
        sign_outgoing: bool,
        allow_unsigned: AllowUnsigned | None = None,
        link_id: int = 0,
    ) -> None:
        """Turn on MAVLink 2 signing for the encoder and every peer's decoder (they share one state).

        ``key`` is the 32-byte secret. With a key set, received packets without a valid signature are
        dropped (``unsigned_rejected`` / ``bad_signature``) unless ``allow_unsigned(codec, msg_id)``
        returns True (``unsigned_allowed``). ``sign_outgoing`` makes :meth:`send` sign packets. The
        signing timestamp starts at the wall clock (10 us units since 2015-01-01), as pymavlink's
        ``mavutil.setup_signing`` does, so receivers accept it as a new stream.
        """
        if not isinstance(key, bytes | bytearray) or len(key) != SIGNING_KEY_LEN:
            raise ConfigError(f"signing key must be {SIGNING_KEY_LEN} bytes")
        if not 0 <= link_id <= 255:
            raise ConfigError(f"signing link_id must be 0..255, got {link_id}")
        signing = self._signing
        signing.secret_key = bytes(key)
        signing.sign_outgoing = bool(sign_outgoing)
        signing.link_id = link_id
        signing.allow_unsigned_callback = None if allow_unsigned is None else self._wrap_allow(allow_unsigned)
        signing.timestamp = max(signing.timestamp, signing_now())

    def _advance_signing_clock(self) -> None:
        """Keep the outgoing signing timestamp on the wall clock (never backwards).

        pymavlink only adds 1 (10 us) per signed packet, so a link sending a few hundred packets a
        second falls behind the clock by almost a second per second; after a minute or so a receiver
        that starts then (its own clock is the wall clock) rejects the whole stream as a replay.
        """
        signing = self._signing
        if signing.sign_outgoing:
            signing.timestamp = max(signing.timestamp, signing_now())

    def disable_signing(self) -> None:
        """Stop signing and accept unsigned packets again."""
        signing = self._signing
        signing.secret_key = None
        signing.sign_outgoing = False
        signing.allow_unsigned_callback = None

    def _wrap_allow(self, allow_unsigned: AllowUnsigned) -> AllowUnsigned:
        def allow(codec: MAVLink, msg_id: int) -> bool:
            try:
                accepted = bool(allow_unsigned(codec, msg_id))
            except Exception:
                self._callback_failed("allow_unsigned")
                return False
            if accepted:
                self.count("unsigned_allowed")
            return accepted

        return allow

    # ------------------------------------------------------------------ sending

    def send(self, msg: MAVLink_message) -> bytes:
        """Encode ``msg`` with the link's codec, write it to :attr:`targets`, return the packed bytes.

        The bytes are returned even when nobody receives them (counted as ``send_no_peer``), so a
        caller can still log what it meant to send. Raises :class:`LinkError` once the link is closed
        and :class:`~fdi_monitor.errors.InputError` if the message cannot be encoded (a field out
        of range for its wire type).
        """
        packet = self._encode_all([msg])[0]
        targets = self.targets
        if not targets:
            self.count("send_no_peer")
        for peer in targets:
            self._write(peer, packet)
        return packet

    def send_batch(self, messages: Iterable[MAVLink_message], *, max_datagram_bytes: int = 1200,
                   as_system: int | None = None, to: tuple[Peer, ...] | None = None) -> list[bytes]:
        """Encode several messages and write them together: on UDP as few datagrams as fit in
        ``max_datagram_bytes`` (several MAVLink packets per datagram, as autopilots do; a receiver
        decodes them in order), on TCP as one write. Returns each message's packed bytes, in order.
        Same errors as :meth:`send`.

        ``as_system`` (a node speaking for several systems, a fleet): the packets carry that system id
        instead of the link's, with a sequence number of that system's own (MAVLink counts loss per
        sender). ``to``: write to these peers instead of :attr:`targets` (a fleet's per-vehicle
        reply pinning)."""
        packets = self._encode_all(messages, as_system=as_system)
        if not packets:
            return packets
        chunks = pack_datagrams(packets, max_datagram_bytes)
        targets = self.targets if to is None else to
        if not targets:
            self.count("send_no_peer")
        for peer in targets:
            for chunk in chunks:
                self._write(peer, chunk)
        return packets

    def _encode_all(self, messages: Iterable[MAVLink_message], *, as_system: int | None = None) -> list[bytes]:
        """Pack each message with the link's codec (sequence numbers advance, signed if signing is on);
        with ``as_system``, as that system (its own sequence numbers)."""
        if self._closing:
            raise LinkError(f"{self._url} is closed")
        codec = self._codec
        self._advance_signing_clock()
        own = None
        if as_system is not None and as_system != codec.srcSystem:
            own = (codec.srcSystem, codec.seq)
            codec.srcSystem, codec.seq = as_system, self._system_seqs.get(as_system, 0)
        packets: list[bytes] = []
        try:
            for msg in messages:
                try:
                    packet = bytes(msg.pack(codec))
                except Exception as exc:  # pymavlink raises struct.error, TypeError, ... for bad field values
                    raise InputError(f"cannot encode {msg.get_type()}: {exc}") from exc
                codec.seq = (codec.seq + 1) % 256
                codec.total_packets_sent += 1
                codec.total_bytes_sent += len(packet)
                self._counters["tx_messages"] += 1
                self._counters["tx_bytes"] += len(packet)
                packets.append(packet)
        finally:
            if own is not None:
                self._system_seqs[codec.srcSystem] = codec.seq
                codec.srcSystem, codec.seq = own
        return packets

    def _write(self, peer: Peer, packet: bytes) -> None:
        try:
            if self._udp_transport is not None and self._udp_protocol is not None:
                if self._udp_protocol.paused:
                    self.count("send_dropped")
                    return
                self._udp_transport.sendto(packet, peer)
                return
            conn = self._conns.get(peer)
            if conn is None or conn.transport is None or conn.transport.is_closing():
                self.count("send_no_peer")
            elif conn.paused:
                self.count("send_dropped")
            else:
                conn.transport.write(packet)
        except (OSError, RuntimeError, ValueError) as exc:
            self.count("send_error")
            logger.debug("%s: cannot send to %s: %s", self._url, peer, exc)

    # ------------------------------------------------------------------ receiving

    def count(self, name: str, n: int = 1) -> None:
        self._counters[name] += n

    def _callback_failed(self, what: str) -> None:
        self.count("callback_error")
        # Log the first traceback loudly (it is usually a bug), later ones quietly (they can be many).
        level = logging.DEBUG if self._callback_error_logged else logging.WARNING
        self._callback_error_logged = True
        logger.log(level, "%s: %s raised", self._url, what, exc_info=True)

    def _peer_allowed(self, peer: Peer) -> bool:
        if self._peer_filter is None:
            return True
        try:
            allowed = bool(self._peer_filter(peer))
        except Exception:
            self._callback_failed("peer_filter")
            allowed = False
        if not allowed:
            self.count("peer_rejected")
        return allowed

    def _decode(self, decoder: MAVLink, data: bytes) -> list[MAVLink_message]:
        """Feed ``data`` to ``decoder`` and return the good messages; count everything else.

        This is ``parse_buffer``'s loop written out: if pymavlink raises part-way (it can, from an
        ``assert`` or from the ``allow_unsigned`` hook), the messages decoded before are kept instead of
        being lost with ``parse_buffer``'s local list.
        """
        good: list[MAVLink_message] = []
        try:
            msg = decoder.parse_char(data)
            while msg is not None:
                if self._is_good(msg):
                    good.append(msg)
                msg = decoder.parse_char(b"")
        except Exception:
            self.count("decode_error")
            logger.debug("%s: decoder raised", self._url, exc_info=True)
            reset_decoder(decoder)
        else:
            compact_decoder(decoder)
        return good

    def _decode_fast(self, data: bytes) -> list[FastMessage] | None:
        """Every message of a datagram made only of whole valid frames of the fast types; None for any
        other datagram (pymavlink then decodes it and counts what it finds)."""
        return None if self._fast is None else decode_whole_datagram(self._fast, data)

    def _is_good(self, msg: MAVLink_message) -> bool:
        if isinstance(msg, MAVLink_bad_data):
            if msg.reason == "Invalid signature":
                data = msg.data
                signed = is_signed_frame(data)
                self.count("bad_signature" if signed else "unsigned_rejected")
            else:
                self.count("bad_data")
            return False
        if isinstance(msg, MAVLink_unknown):
            self.count("unknown_msgid")
            return False
        self.count("rx_messages")
        return True

    def _deliver(self, messages: Iterable[MAVLink_message], peer: Peer) -> None:
        for msg in messages:
            try:
                self._on_message(msg, peer)
            except Exception:
                self._callback_failed("on_message")

    def on_datagram(self, data: bytes, peer: Peer) -> None:
        self._counters["rx_datagrams"] += 1
        self._counters["rx_bytes"] += len(data)
        if self._closing or not self._peer_allowed(peer):
            return
        decoder = self._udp_decoders.get(peer)
        if decoder is None:
            decoder = new_decoder(self._signing)
            self._udp_decoders[peer] = decoder
            while len(self._udp_decoders) > 4 * self._max_peers:
                self._udp_decoders.popitem(last=False)
        else:
            self._udp_decoders.move_to_end(peer)
        messages = self._decode_fast(data) if self._fast is not None and self._signing.secret_key is None else None
        if messages is not None:
            self._counters["rx_messages"] += len(messages)
        else:
            messages = self._decode(decoder, data)
            if decoder.buf_len() > 0:
                self.count("truncated")
                reset_decoder(decoder)
        if messages and self._url.kind == "udpin" and self._heard.heard(peer, time.monotonic()):
            self._peers_changed.set()
        self._deliver(messages, peer)

    def on_stream_open(self, conn: StreamProtocol) -> None:
        transport = conn.transport
        if transport is None:
            return
        refuse = self._closing or not self._peer_allowed(conn.peer)
        if not refuse and self._url.kind == "tcpin" and len(self._conns) >= self._max_peers:
            self.count("peer_rejected")
            refuse = True
        if refuse:
            transport.abort()
            return
        self._conns[conn.peer] = conn
        self._peers_changed.set()

    def on_stream_data(self, conn: StreamProtocol, data: bytes) -> None:
        self._counters["rx_bytes"] += len(data)
        if self._closing or self._conns.get(conn.peer) is not conn:
            return
        self._deliver(self._decode(conn.decoder, data), conn.peer)

    def on_stream_closed(self, conn: StreamProtocol) -> None:
        if self._conns.get(conn.peer) is not conn:
            return  # refused at connection_made
        del self._conns[conn.peer]
        self.count("disconnects")
        self._peers_changed.set()
        if self._url.kind == "tcp" and not (self._closing or self._connecting or self._reconnect_task):
            self._reconnect_task = asyncio.get_running_loop().create_task(
                self._reconnect(), name=f"mavlink-reconnect {self._url}"
            )
            self._reconnect_task.add_done_callback(self._reconnect_done)

    def _reconnect_done(self, task: asyncio.Task[None]) -> None:
        if self._reconnect_task is task:
            self._reconnect_task = None
        if not task.cancelled() and task.exception() is not None:
            logger.warning("%s: reconnect failed: %s", self._url, task.exception())

    # ------------------------------------------------------------------ closing

    async def close(self) -> None:
        """Close every socket and stop reconnecting; returns within about half a second. Idempotent."""
        if self._closing:
            await self._closed.wait()
            return
        self._closing = True
        try:
            task = self._reconnect_task
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            waits: list[asyncio.Future[None]] = []
            if self._udp_transport is not None and self._udp_protocol is not None:
                self._udp_transport.close()
                waits.append(self._udp_protocol.closed)
            if self._server is not None:
                self._server.close()
            conns = list(self._conns.values())
            for conn in conns:
                if conn.transport is not None:
                    conn.transport.close()
                waits.append(conn.closed)
            if waits:
                _, pending = await asyncio.wait(waits, timeout=_CLOSE_GRACE_S)
                if pending:
                    # A peer that does not read keeps close() waiting on its write buffer: cut it off.
                    for conn in conns:
                        if conn.transport is not None and not conn.closed.done():
                            conn.transport.abort()
                    await asyncio.wait(pending, timeout=_CLOSE_GRACE_S)
            if self._server is not None:
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(_CLOSE_GRACE_S):
                        await self._server.wait_closed()
        finally:
            self._closed.set()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closing else f"{len(self.peers)} peer(s)"
        return f"<Link {self._url} {state}>"
