"""Tests for :mod:`fdi_monitor.mavlink.link` (with its url, signing and sockets parts) on 127.0.0.1 sockets.

Every link a test opens goes through the ``links`` fixture, which closes it at teardown; waits are
polls bounded by ``WAIT_S`` so a failure shows up as an assertion, not a hang.
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.errors import LinkError
from fdi_monitor.mavlink.link import Link, Peer
from fdi_monitor.mavlink.url import URL_FORMS, LinkUrl, parse_url

pytestmark = pytest.mark.network

WAIT_S = 2.0
KEY = bytes(range(32))


class Inbox:
    """Collects what a link delivers."""

    def __init__(self) -> None:
        self.items: list[tuple[Any, Peer]] = []

    def __call__(self, msg: Any, peer: Peer) -> None:
        self.items.append((msg, peer))

    def types(self) -> list[str]:
        return [m.get_type() for m, _ in self.items]

    def of_type(self, msg_type: str) -> list[tuple[Any, Peer]]:
        return [(m, p) for m, p in self.items if m.get_type() == msg_type]


async def wait_until(predicate: Callable[[], bool], timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout_s} s")
        await asyncio.sleep(0.005)


def heartbeat(link: Link, custom_mode: int = 0) -> Any:
    return link.codec.heartbeat_encode(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, custom_mode, 0
    )


def raw_heartbeat(src_system: int = 42) -> bytes:
    codec = mavlink2.MAVLink(None, src_system, 1)
    return bytes(codec.heartbeat_encode(1, 3, 0, 7, 4).pack(codec))


class Links:
    """Opens links and remembers them so the fixture can close them all."""

    def __init__(self) -> None:
        self.opened: list[Link] = []

    async def open(
        self,
        url: str,
        *,
        src_system: int = 1,
        on_message: Callable[[Any, Peer], None] | None = None,
        **kw: Any,
    ) -> Link:
        link = await Link.open(
            url,
            src_system=src_system,
            src_component=191,
            on_message=on_message if on_message is not None else Inbox(),
            **kw,
        )
        self.opened.append(link)
        return link


@pytest.fixture
async def links() -> AsyncIterator[Links]:
    opener = Links()
    try:
        yield opener
    finally:
        for link in opener.opened:
            await link.close()


def port_of(link: Link) -> int:
    address = link.local_address
    assert address is not None
    return address[1]


# ---------------------------------------------------------------------------- parse_url


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:0.0.0.0:14550", LinkUrl("udpin", "0.0.0.0", 14550)),
        ("udpout:127.0.0.1:14551", LinkUrl("udpout", "127.0.0.1", 14551)),
        ("tcpin:localhost:5760", LinkUrl("tcpin", "localhost", 5760)),
        ("tcp:[::1]:5760", LinkUrl("tcp", "::1", 5760)),
        ("udpin:127.0.0.1:0", LinkUrl("udpin", "127.0.0.1", 0)),
        ("  tcp:example.org:1  ", LinkUrl("tcp", "example.org", 1)),
    ],
)
def test_parse_url_accepts_the_four_forms(url: str, expected: LinkUrl) -> None:
    parsed = parse_url(url)
    assert parsed == expected
    assert parse_url(str(parsed)) == parsed


@pytest.mark.parametrize(
    "url",
    [
        "",
        "udpin",
        "udp:127.0.0.1:14550",
        "serial:/dev/ttyUSB0:57600",
        "udpin:127.0.0.1",
        "udpin::14550",
        "udpin:127.0.0.1:",
        "tcp:host:abc",
        "tcp:host:-1",
        "tcp:host:0",
        "udpout:host:70000",
        "tcp:::1:5760",
    ],
)
def test_parse_url_rejects_bad_strings_with_a_helpful_message(url: str) -> None:
    with pytest.raises(LinkError) as info:
        parse_url(url)
    assert isinstance(info.value, OSError)
    assert repr(url) in str(info.value)
    assert URL_FORMS in str(info.value)


# ---------------------------------------------------------------------------- UDP


async def test_udpout_udpin_round_trip_is_mavlink2(links: Links) -> None:
    server_inbox, client_inbox = Inbox(), Inbox()
    server = await links.open("udpin:127.0.0.1:0", src_system=1, on_message=server_inbox)
    client = await links.open(f"udpout:127.0.0.1:{port_of(server)}", src_system=7, on_message=client_inbox)

    first = client.send(heartbeat(client, custom_mode=11))
    second = client.send(heartbeat(client, custom_mode=12))
    assert first[0] == 0xFD and second[0] == 0xFD
    assert (first[4], second[4]) == (0, 1)  # sequence numbers advance

    await wait_until(lambda: len(server_inbox.items) == 2)
    (msg, peer), (msg2, _) = server_inbox.items
    assert msg.get_type() == "HEARTBEAT"
    assert msg.get_msgbuf()[0] == 0xFD
    assert msg.get_header().mlen == len(first) - 12
    assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()) == (7, 191, 0)
    assert (msg.type, msg.autopilot, msg.custom_mode) == (
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_AUTOPILOT_INVALID,
        11,
    )
    assert msg2.custom_mode == 12
    assert peer == ("127.0.0.1", port_of(client))
    assert server.peers == (peer,)

    server.send(heartbeat(server, custom_mode=99))
    await wait_until(lambda: len(client_inbox.items) == 1)
    reply, reply_peer = client_inbox.items[0]
    assert (reply.get_srcSystem(), reply.custom_mode) == (1, 99)
    assert reply_peer == ("127.0.0.1", port_of(server))
    assert server.counters["rx_messages"] == 2
    assert client.counters["tx_messages"] == 2


async def test_udpin_replies_to_every_live_peer_then_only_to_the_pinned_one(links: Links) -> None:
    server = await links.open("udpin:127.0.0.1:0")
    inbox_a, inbox_b = Inbox(), Inbox()
    a = await links.open(f"udpout:127.0.0.1:{port_of(server)}", src_system=2, on_message=inbox_a)
    b = await links.open(f"udpout:127.0.0.1:{port_of(server)}", src_system=3, on_message=inbox_b)
    assert server.send(heartbeat(server))[0] == 0xFD  # nobody heard yet: encoded, not sent
    assert server.counters["send_no_peer"] == 1

    a.send(heartbeat(a))
    b.send(heartbeat(b))
    await server.wait_for_peers(2, timeout_s=WAIT_S)
    assert set(server.peers) == {("127.0.0.1", port_of(a)), ("127.0.0.1", port_of(b))}

    server.send(heartbeat(server, custom_mode=1))
    await wait_until(lambda: len(inbox_a.items) == 1 and len(inbox_b.items) == 1)

    server.pin_peer(("127.0.0.1", port_of(a)))
    assert server.targets == (("127.0.0.1", port_of(a)),)
    b.send(heartbeat(b))  # hearing from b again must not redirect replies
    await wait_until(lambda: server.counters["rx_messages"] == 3)
    server.send(heartbeat(server, custom_mode=2))
    await wait_until(lambda: len(inbox_a.items) == 2)
    await asyncio.sleep(0.1)
    assert [m.custom_mode for m, _ in inbox_a.items] == [1, 2]
    assert [m.custom_mode for m, _ in inbox_b.items] == [1]

    server.pin_peer(None)
    server.send(heartbeat(server, custom_mode=3))
    await wait_until(lambda: len(inbox_a.items) == 3 and len(inbox_b.items) == 2)


async def test_udpin_peers_expire_and_are_bounded(links: Links) -> None:
    server = await links.open("udpin:127.0.0.1:0", peer_timeout_s=0.5, max_peers=2)
    clients = [await links.open(f"udpout:127.0.0.1:{port_of(server)}", src_system=10 + i) for i in range(3)]
    for client in clients:
        client.send(heartbeat(client))
        address = ("127.0.0.1", port_of(client))
        await wait_until(lambda: address in server.peers)  # noqa: B023 - awaited in this iteration
    assert server.peers == tuple(("127.0.0.1", port_of(c)) for c in clients[1:])
    assert server.counters["peer_evicted"] == 1

    await asyncio.sleep(0.7)
    assert server.peers == ()
    assert server.counters["peer_expired"] == 2
    server.send(heartbeat(server))
    assert server.counters["send_no_peer"] == 1


async def test_peer_filter_drops_rejected_peers(links: Links) -> None:
    inbox = Inbox()
    blocked: set[int] = set()
    server = await links.open(
        "udpin:127.0.0.1:0", on_message=inbox, peer_filter=lambda p: p[1] not in blocked
    )
    good = await links.open(f"udpout:127.0.0.1:{port_of(server)}", src_system=2)
    bad = await links.open(f"udpout:127.0.0.1:{port_of(server)}", src_system=3)
    blocked.add(port_of(bad))
    bad.send(heartbeat(bad))
    good.send(heartbeat(good))
    await wait_until(lambda: len(inbox.items) == 1)
    await wait_until(lambda: server.counters["peer_rejected"] == 1)
    assert inbox.items[0][0].get_srcSystem() == 2
    assert server.peers == (("127.0.0.1", port_of(good)),)


async def test_garbage_and_truncated_datagrams_are_counted_and_do_not_stop_the_link(links: Links) -> None:
    inbox = Inbox()
    server = await links.open("udpin:127.0.0.1:0", on_message=inbox)
    address = ("127.0.0.1", port_of(server))
    rng = np.random.default_rng(20240611)
    frame = raw_heartbeat()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        # Garbage without frame markers, then a frame cut short, then a marker claiming a long frame.
        garbage = bytes(
            b for b in rng.integers(0, 256, 300, dtype=np.uint8).tobytes() if b not in (0xFD, 0xFE)
        )
        raw.sendto(garbage, address)
        raw.sendto(frame[:10], address)
        raw.sendto(b"\xfd\xff\x00\x00" + bytes(20), address)
        raw.sendto(frame, address)
        await wait_until(lambda: len(inbox.items) == 1)
        assert server.counters["bad_data"] >= 1
        assert server.counters["truncated"] == 2
        # A valid frame with one payload bit flipped fails its CRC.
        corrupt = bytearray(frame)
        corrupt[12] ^= 0x01
        raw.sendto(bytes(corrupt), address)
        # Hostile random datagrams of every size, markers included; then a good frame still decodes.
        for size in rng.integers(1, 600, 200):
            raw.sendto(rng.integers(0, 256, int(size), dtype=np.uint8).tobytes(), address)
            await asyncio.sleep(0)  # let the loop read, or the kernel drops datagrams from a full buffer
        raw.sendto(frame, address)
        await wait_until(lambda: len(inbox.items) == 2)
    assert inbox.types() == ["HEARTBEAT", "HEARTBEAT"]
    counters = server.counters
    assert counters["rx_datagrams"] == 206
    assert counters["decode_error"] == 0
    assert counters["bad_data"] + counters["unknown_msgid"] + counters["truncated"] >= 200


async def test_a_raising_callback_is_counted_and_the_link_goes_on(links: Links) -> None:
    seen: list[int] = []

    def explode_on_first(msg: Any, peer: Peer) -> None:
        seen.append(msg.custom_mode)
        if len(seen) == 1:
            raise RuntimeError("callback bug")

    server = await links.open("udpin:127.0.0.1:0", on_message=explode_on_first)
    client = await links.open(f"udpout:127.0.0.1:{port_of(server)}")
    client.send(heartbeat(client, custom_mode=1))
    await wait_until(lambda: server.counters["callback_error"] == 1)
    client.send(heartbeat(client, custom_mode=2))
    await wait_until(lambda: seen == [1, 2])
    assert server.counters["callback_error"] == 1


# ---------------------------------------------------------------------------- TCP


async def test_tcpin_tcp_round_trip_both_ways_with_two_clients(links: Links) -> None:
    server_inbox = Inbox()
    server = await links.open("tcpin:127.0.0.1:0", src_system=1, on_message=server_inbox)
    inboxes = [Inbox(), Inbox()]
    clients = [
        await links.open(f"tcp:127.0.0.1:{port_of(server)}", src_system=20 + i, on_message=inboxes[i])
        for i in range(2)
    ]
    await server.wait_for_peers(2, timeout_s=WAIT_S)
    for client in clients:
        assert client.peers == (("127.0.0.1", port_of(server)),)
        client.send(heartbeat(client, custom_mode=client.codec.srcSystem))
    await wait_until(lambda: len(server_inbox.items) == 2)
    by_system = {m.get_srcSystem(): p for m, p in server_inbox.items}
    assert set(by_system) == {20, 21}
    assert by_system[20] != by_system[21]
    assert set(server.peers) == set(by_system.values())

    server.send(heartbeat(server, custom_mode=5))
    await wait_until(lambda: all(len(i.items) == 1 for i in inboxes))
    assert [i.items[0][0].custom_mode for i in inboxes] == [5, 5]

    server.pin_peer(by_system[21])
    server.send(heartbeat(server, custom_mode=6))
    await wait_until(lambda: len(inboxes[1].items) == 2)
    await asyncio.sleep(0.1)
    assert len(inboxes[0].items) == 1

    await clients[0].close()
    await wait_until(lambda: len(server.peers) == 1)
    assert server.counters["disconnects"] == 1


async def test_tcp_stream_reassembles_split_frames_and_survives_garbage(links: Links) -> None:
    inbox = Inbox()
    server = await links.open("tcpin:127.0.0.1:0", on_message=inbox)
    frame = raw_heartbeat(src_system=9)
    _reader, writer = await asyncio.open_connection("127.0.0.1", port_of(server))
    try:
        for part in (frame[:3], frame[3:15], frame[15:]):
            writer.write(part)
            await writer.drain()
            await asyncio.sleep(0.02)
        writer.write(b"\x00\x01garbage-without-markers" + frame + frame)
        await writer.drain()
        await wait_until(lambda: len(inbox.items) == 3)
    finally:
        writer.close()
        await writer.wait_closed()
    assert server.counters["bad_data"] == 1
    assert {m.get_srcSystem() for m, _ in inbox.items} == {9}


async def test_tcpin_refuses_clients_beyond_max_peers(links: Links) -> None:
    server = await links.open("tcpin:127.0.0.1:0", max_peers=1)
    await links.open(f"tcp:127.0.0.1:{port_of(server)}")
    await server.wait_for_peers(1, timeout_s=WAIT_S)
    reader, writer = await asyncio.open_connection("127.0.0.1", port_of(server))
    try:
        async with asyncio.timeout(WAIT_S):
            assert await reader.read() == b""  # refused: closed by the server
    finally:
        writer.close()
        await writer.wait_closed()
    assert server.counters["peer_rejected"] == 1
    assert len(server.peers) == 1


async def test_tcp_client_fails_clearly_when_nobody_listens() -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # bound but not listening: connections are refused
        started = time.monotonic()
        with pytest.raises(LinkError, match=rf"tcp:127\.0\.0\.1:{port}: no server accepted within 0\.3 s"):
            await Link.open(
                f"tcp:127.0.0.1:{port}",
                src_system=1,
                src_component=1,
                on_message=Inbox(),
                connect_timeout_s=0.3,
            )
    assert time.monotonic() - started < 1.5


async def test_tcp_client_reconnects_when_the_server_comes_back(links: Links) -> None:
    first = await links.open("tcpin:127.0.0.1:0")
    port = port_of(first)
    inbox = Inbox()
    client = await links.open(f"tcp:127.0.0.1:{port}", on_message=inbox)
    await first.wait_for_peers(1, timeout_s=WAIT_S)
    await first.close()
    await wait_until(lambda: client.peers == ())
    client.send(heartbeat(client))
    assert client.counters["send_no_peer"] == 1

    second = await links.open(f"tcpin:127.0.0.1:{port}")
    await client.wait_for_peers(1, timeout_s=3.0)
    await second.wait_for_peers(1, timeout_s=WAIT_S)
    second.send(heartbeat(second, custom_mode=4))
    await wait_until(lambda: len(inbox.items) == 1)
    assert client.counters["reconnects"] == 1
    assert client.counters["disconnects"] == 1


# ---------------------------------------------------------------------------- closing


@pytest.mark.parametrize("kind", ["udpin", "udpout", "tcpin", "tcp"])
async def test_close_is_prompt_and_idempotent(links: Links, kind: str) -> None:
    server = await links.open("tcpin:127.0.0.1:0")
    urls = {
        "udpin": "udpin:127.0.0.1:0",
        "udpout": "udpout:127.0.0.1:9",  # nobody needs to listen
        "tcpin": "tcpin:127.0.0.1:0",
        "tcp": f"tcp:127.0.0.1:{port_of(server)}",
    }
    link = await Link.open(urls[kind], src_system=2, src_component=1, on_message=Inbox())
    link.send(heartbeat(link))
    started = time.monotonic()
    await link.close()
    assert time.monotonic() - started < 0.5
    await link.close()
    assert link.is_closed
    with pytest.raises(LinkError, match="closed"):
        link.send(heartbeat(link))


async def test_async_with_closes_the_link() -> None:
    async with await Link.open(
        "udpin:127.0.0.1:0", src_system=1, src_component=1, on_message=Inbox()
    ) as link:
        assert not link.is_closed
    assert link.is_closed


async def test_close_is_prompt_with_a_client_that_never_reads(links: Links) -> None:
    server = await links.open("tcpin:127.0.0.1:0")
    with socket.create_connection(("127.0.0.1", port_of(server))) as lazy:
        lazy.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        await server.wait_for_peers(1, timeout_s=WAIT_S)
        big = server.codec.file_transfer_protocol_encode(0, 0, 0, list(range(1, 252)))
        for _ in range(100_000):  # up to 26 MB: far more than the kernel buffers for a reader that sleeps
            server.send(big)
            if server.counters["send_dropped"]:
                break
        assert server.counters["send_dropped"] >= 1
        started = time.monotonic()
        await server.close()
        assert time.monotonic() - started < 0.5


# ---------------------------------------------------------------------------- signing


async def test_signing_rejects_unsigned_and_accepts_signed(links: Links) -> None:
    inbox = Inbox()
    server = await links.open("udpin:127.0.0.1:0", on_message=inbox)
    server.setup_signing(KEY, sign_outgoing=False)
    sender = await links.open(f"udpout:127.0.0.1:{port_of(server)}", src_system=5)

    sender.send(heartbeat(sender, custom_mode=1))
    await wait_until(lambda: server.counters["unsigned_rejected"] == 1)

    sender.setup_signing(bytes(32), sign_outgoing=True)  # wrong key
    sender.send(heartbeat(sender, custom_mode=2))
    await wait_until(lambda: server.counters["bad_signature"] == 1)

    sender.setup_signing(KEY, sign_outgoing=True)
    packet = sender.send(heartbeat(sender, custom_mode=3))
    assert packet[2] & 0x01  # incompat flag: signed
    await wait_until(lambda: len(inbox.items) == 1)
    msg, _ = inbox.items[0]
    assert msg.custom_mode == 3
    assert msg._signed
    assert server.peers == (("127.0.0.1", port_of(sender)),)


async def test_allow_unsigned_lets_chosen_messages_through(links: Links) -> None:
    inbox = Inbox()
    server = await links.open("udpin:127.0.0.1:0", on_message=inbox)
    server.setup_signing(
        KEY,
        sign_outgoing=True,
        allow_unsigned=lambda codec, msg_id: msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
    )
    sender = await links.open(f"udpout:127.0.0.1:{port_of(server)}", src_system=5)
    sender.send(sender.codec.system_time_encode(0, 0))
    sender.send(heartbeat(sender))
    await wait_until(lambda: len(inbox.items) == 1)
    assert inbox.types() == ["HEARTBEAT"]
    assert server.counters["unsigned_allowed"] == 1
    assert server.counters["unsigned_rejected"] == 1
    assert server.send(heartbeat(server))[2] & 0x01


async def test_a_raising_allow_unsigned_rejects_and_is_counted(links: Links) -> None:
    inbox = Inbox()
    server = await links.open("udpin:127.0.0.1:0", on_message=inbox)

    def broken(codec: Any, msg_id: int) -> bool:
        raise KeyError(msg_id)

    server.setup_signing(KEY, sign_outgoing=False, allow_unsigned=broken)
    sender = await links.open(f"udpout:127.0.0.1:{port_of(server)}", src_system=5)
    sender.send(heartbeat(sender))
    await wait_until(lambda: server.counters["unsigned_rejected"] == 1)
    assert server.counters["callback_error"] == 1
    server.disable_signing()
    sender.send(heartbeat(sender))
    await wait_until(lambda: len(inbox.items) == 1)
    assert server.counters["decode_error"] == 0


async def test_setup_signing_rejects_a_short_key(links: Links) -> None:
    link = await links.open("udpin:127.0.0.1:0")
    with pytest.raises(ValueError, match="32 bytes"):
        link.setup_signing(b"short", sign_outgoing=True)


# ---------------------------------------------------------------------------- fast decoding


async def test_fast_types_deliver_what_pymavlink_delivers_and_fall_back_for_anything_else(links: Links) -> None:
    """A link with ``fast_types`` and one without get the same datagrams: they deliver the same
    messages (type, source, every field) and count the same; only the datagrams made wholly of valid
    frames of the fast types come out as FastMessage."""
    from fdi_monitor.mavlink.fastframe import FastMessage

    fast_inbox, slow_inbox = Inbox(), Inbox()
    fast = await links.open("udpin:127.0.0.1:0", on_message=fast_inbox,
                            fast_types=("HIGHRES_IMU", "ATTITUDE", "ACTUATOR_OUTPUT_STATUS"))
    slow = await links.open("udpin:127.0.0.1:0", on_message=slow_inbox)
    codec = mavlink2.MAVLink(None, 1, 1)

    def pack(msg: Any) -> bytes:
        return bytes(msg.pack(codec))

    imu = pack(codec.highres_imu_encode(10_000, 0.1, 0.2, -9.8, 0.01, -0.02, 0.03, 0, 0, 0, 0, 0, 0, 0x3F, 0))
    att = pack(codec.attitude_encode(10, 0.01, 0.02, 0.7, 0.0, 0.0, 0.0))
    aos = pack(codec.actuator_output_status_encode(10_000, 127, [0.1 * i for i in range(32)]))
    hb = raw_heartbeat(src_system=1)
    flipped = bytearray(att)
    flipped[14] ^= 0x10
    datagrams = [
        imu + att + aos,            # all fast: decoded without pymavlink
        imu + hb,                   # a HEARTBEAT in it: pymavlink decodes the whole datagram
        att[:-3],                   # cut short
        bytes(flipped),             # bad CRC
        b"\x00\x01garbage" + att,   # garbage before a frame
        aos + b"\xfd\x05",          # a frame, then the start of another
        att,
    ]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        for datagram in datagrams:
            raw.sendto(datagram, ("127.0.0.1", port_of(fast)))
            raw.sendto(datagram, ("127.0.0.1", port_of(slow)))
            await asyncio.sleep(0)
        await wait_until(lambda: fast.counters["rx_datagrams"] == len(datagrams)
                         and slow.counters["rx_datagrams"] == len(datagrams))
    assert fast_inbox.types() == slow_inbox.types()
    assert fast_inbox.types()[:3] == ["HIGHRES_IMU", "ATTITUDE", "ACTUATOR_OUTPUT_STATUS"]
    for (f, _), (s, _) in zip(fast_inbox.items, slow_inbox.items, strict=True):
        assert (f.get_srcSystem(), f.get_srcComponent(), f.get_seq()) == (
            s.get_srcSystem(), s.get_srcComponent(), s.get_seq())
        assert bytes(f.get_msgbuf()) == bytes(s.get_msgbuf())
        for name in s.get_fieldnames():
            assert getattr(f, name) == getattr(s, name), name
    fast_decoded = [type(m) is FastMessage for m, _ in fast_inbox.items]
    assert fast_decoded == [True] * 3 + [False] * (len(fast_decoded) - 4) + [True]
    for name in ("rx_messages", "bad_data", "truncated", "unknown_msgid", "decode_error"):
        assert fast.counters[name] == slow.counters[name], name
