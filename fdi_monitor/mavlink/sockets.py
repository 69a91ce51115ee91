"""The asyncio protocol objects under a :class:`~fdi_monitor.mavlink.link.Link`: they only forward bytes,
flow control and closure to the link that owns them."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from typing import TYPE_CHECKING, Any, Final, TypeAlias, cast

from fdi_monitor.mavlink.signing import new_decoder

if TYPE_CHECKING:
    from fdi_monitor.mavlink.link import Link

__all__ = ["UDP_BUFFER_BYTES", "DatagramProtocol", "Peer", "StreamProtocol", "as_peer", "enlarge_buffers"]

logger = logging.getLogger("fdi_monitor.mavlink.link")

Peer: TypeAlias = tuple[str, int]
"""A remote endpoint as ``(host, port)``; for TCP it identifies one connection."""


def as_peer(addr: Any) -> Peer:
    """Reduce a socket address (IPv4 pair or IPv6 4-tuple) to ``(host, port)``."""
    return (str(addr[0]), int(addr[1]))


UDP_BUFFER_BYTES: Final = 4 * 1024 * 1024


def enlarge_buffers(transport: asyncio.BaseTransport) -> None:
    """Ask for 4 MiB socket buffers: a 100 Hz vehicle sends ~1,200 datagrams per second (more at a SITL
    speed-up), and the default ~200 KiB receive buffer overflows silently whenever the event loop is
    busy for a few tens of milliseconds. The kernel may grant less (net.core.rmem_max); that is fine."""
    sock = transport.get_extra_info("socket")
    if sock is None:
        return
    for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, opt, UDP_BUFFER_BYTES)


class _FlowControl:
    """What both protocols track: asyncio's write flow control (``paused`` while the transport's buffer is
    above its high-water mark) and a future done once the connection is lost."""

    def __init__(self) -> None:
        self.paused = False
        self.closed: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def pause_writing(self) -> None:
        self.paused = True

    def resume_writing(self) -> None:
        self.paused = False

    def _lost(self) -> None:
        if not self.closed.done():
            self.closed.set_result(None)


class DatagramProtocol(_FlowControl, asyncio.DatagramProtocol):
    """Forwards datagrams to the owning link; tracks flow control and closure."""

    def __init__(self, link: Link) -> None:
        super().__init__()
        self._link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._link.on_datagram(data, as_peer(addr))

    def error_received(self, exc: Exception) -> None:
        self._link.count("socket_error")
        logger.debug("%s: socket error %s", self._link.url, exc)

    def connection_lost(self, exc: Exception | None) -> None:
        self._lost()


class StreamProtocol(_FlowControl, asyncio.Protocol):
    """One TCP connection: its own decoder, flow-control flag and closure future."""

    def __init__(self, link: Link) -> None:
        super().__init__()
        self._link = link
        self.transport: asyncio.Transport | None = None
        self.peer: Peer = ("", 0)
        self.decoder = new_decoder(link.signing_state)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)
        self.peer = as_peer(transport.get_extra_info("peername"))
        self._link.on_stream_open(self)

    def data_received(self, data: bytes) -> None:
        self._link.on_stream_data(self, data)

    def connection_lost(self, exc: Exception | None) -> None:
        self._lost()
        self._link.on_stream_closed(self)
