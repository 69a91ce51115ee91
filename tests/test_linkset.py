"""The link set of one MAVLink node on real 127.0.0.1 sockets: tlog of both directions, mirror fan-out,
reply pinning to the vehicle's address."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.mavlink.link import Link, Peer
from fdi_monitor.mavlink.linkset import LinkSet, PinPolicy
from fdi_monitor.mavlink.tlog import read_tlog
from tests.conftest import free_udp_port

pytestmark = pytest.mark.network


def _addr(link: Link) -> Peer:
    """Where a udpout link's datagrams come from, as the receiver sees it (it binds the wildcard)."""
    local = link.local_address
    assert local is not None
    return ("127.0.0.1", local[1])


def _heartbeat(codec: mavlink2.MAVLink) -> mavlink2.MAVLink_message:
    return codec.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)


async def _until(predicate: Callable[[], bool], what: str, timeout_s: float = 3.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():
            await asyncio.sleep(0.005)
    assert predicate(), what


async def test_tlog_mirrors_and_pinning(tmp_path: Path) -> None:
    port, mirror_port = free_udp_port(), free_udp_port()
    got: list[tuple[str, Peer]] = []
    at_mirror: list[str] = []
    node = await LinkSet.open([f"udpin:127.0.0.1:{port}"], src_system=1, src_component=191,
                              on_message=lambda m, p: got.append((m.get_type(), p)),
                              mirrors=[f"udpout:127.0.0.1:{mirror_port}"], tlog=tmp_path / "node.tlog",
                              pin=PinPolicy(1, 1, repin_after_s=0.3))
    vehicle = await Link.open(f"udpout:127.0.0.1:{port}", src_system=1, src_component=1,
                              on_message=lambda m, p: got.append(("vehicle got " + m.get_type(), p)))
    spoofer = await Link.open(f"udpout:127.0.0.1:{port}", src_system=1, src_component=1,
                              on_message=lambda m, p: got.append(("spoofer got " + m.get_type(), p)))
    gcs = await Link.open(f"udpin:127.0.0.1:{mirror_port}", src_system=255, src_component=190,
                          on_message=lambda m, p: at_mirror.append(m.get_type()))
    try:
        vehicle.send(_heartbeat(vehicle.codec))
        await _until(lambda: len(got) == 1, "the vehicle's heartbeat")
        primary = node.primary
        assert primary is not None and primary.pinned_peer == _addr(vehicle)
        # the spoofer shares the vehicle's ids but not its address: the pin holds while the vehicle is fresh
        spoofer.send(_heartbeat(spoofer.codec))
        await _until(lambda: len(got) == 2, "the spoofer's heartbeat")
        assert primary.pinned_peer == _addr(vehicle)
        node.send([_heartbeat(node.primary.codec)])  # type: ignore[union-attr]
        await _until(lambda: any(t == "vehicle got HEARTBEAT" for t, _ in got), "the reply at the vehicle")
        await _until(lambda: at_mirror == ["HEARTBEAT"], "the copy at the mirror")
        assert not any(t.startswith("spoofer got") for t, _ in got)
        # input on a mirror is counted, never delivered
        gcs.send(_heartbeat(gcs.codec))
        await _until(lambda: node.counters["mirror_input_ignored"] == 1, "the mirror's input counted")
        # after the vehicle's address has been silent for repin_after_s, the new address takes over
        await asyncio.sleep(0.4)
        spoofer.send(_heartbeat(spoofer.codec))
        await _until(lambda: primary.pinned_peer == _addr(spoofer), "re-pinned after silence")
        # a message no link can encode is counted, not raised
        bad = mavlink2.MAVLink_named_value_float_message(0, b"x", 0.0)
        bad.time_boot_ms = -1
        assert node.send([bad]) == []
        assert node.counters["send_error"] == 1
    finally:
        for link in (vehicle, spoofer, gcs):
            await link.close()
        await node.close()
    records = [msg for _, msg in read_tlog(tmp_path / "node.tlog")]
    received = [m for m in records if m.get_srcComponent() == 1]
    sent = [m for m in records if m.get_srcComponent() == 191]
    assert len(received) == 3  # vehicle, spoofer, spoofer again (the mirror's input is not the node's)
    assert [m.get_type() for m in sent] == ["HEARTBEAT"]


async def test_without_pinning_a_listening_node_answers_every_recent_peer() -> None:
    port = free_udp_port()
    node = await LinkSet.open([f"udpin:127.0.0.1:{port}"], src_system=1, src_component=1,
                              on_message=lambda m, p: None)
    heard: dict[str, int] = {"a": 0, "b": 0}

    def counter(key: str) -> Callable[[mavlink2.MAVLink_message, Peer], None]:
        return lambda m, p: heard.__setitem__(key, heard[key] + 1)

    a = await Link.open(f"udpout:127.0.0.1:{port}", src_system=255, src_component=190, on_message=counter("a"))
    b = await Link.open(f"udpout:127.0.0.1:{port}", src_system=255, src_component=191, on_message=counter("b"))
    try:
        a.send(_heartbeat(a.codec))
        b.send(_heartbeat(b.codec))
        primary = node.primary
        assert primary is not None
        await _until(lambda: len(primary.peers) == 2, "both peers heard")
        node.send([_heartbeat(primary.codec)])
        await _until(lambda: heard == {"a": 1, "b": 1}, "the reply at both peers")
        assert primary.pinned_peer is None
    finally:
        for link in (a, b):
            await link.close()
        await node.close()
