"""Tests for :mod:`fdi_monitor.mavlink.fastframe`: the same messages as pymavlink, the same rejections."""

from __future__ import annotations

import math
import struct
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.mavlink.fastframe import FastMessage, FrameDecoder
from fdi_monitor.mavlink.tlog import TlogStats, TlogWriter, read_tlog

MAPPED = ("HIGHRES_IMU", "ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD", "ACTUATOR_OUTPUT_STATUS")
F32 = st.floats(width=32, allow_nan=True, allow_infinity=True)


def _codec(sysid: int = 1, compid: int = 1, *, signed: bool = False) -> Any:
    codec = mavlink2.MAVLink(None, sysid, compid)
    if signed:
        codec.signing.secret_key = bytes(range(32))
        codec.signing.sign_outgoing = True
        codec.signing.timestamp = 1
    return codec


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b) and type(a) is type(b)


def _assert_matches_pymavlink(frame: bytes) -> FastMessage:
    ours = FrameDecoder(MAPPED).decode(frame)
    theirs = mavlink2.MAVLink(None).decode(bytearray(frame))
    assert isinstance(ours, FastMessage)
    assert ours.get_type() == theirs.get_type()
    assert (ours.get_srcSystem(), ours.get_srcComponent(), ours.get_seq()) == (
        theirs.get_srcSystem(), theirs.get_srcComponent(), theirs.get_seq())
    assert ours.get_msgbuf() == bytes(theirs.get_msgbuf())
    for name in theirs.get_fieldnames():
        assert _same(getattr(ours, name), getattr(theirs, name)), name
    return ours


@settings(max_examples=200, deadline=None)
@given(
    t=st.integers(0, 2**64 - 1), values=st.lists(F32, min_size=20, max_size=20), bits=st.integers(0, 0xFFFF),
    sysid=st.integers(0, 255), compid=st.integers(0, 255), signed=st.booleans(), v1=st.booleans(),
)
def test_every_mapped_message_decodes_as_pymavlink_decodes_it(
    t: int, values: list[float], bits: int, sysid: int, compid: int, signed: bool, v1: bool
) -> None:
    codec = _codec(sysid, compid, signed=signed and not v1)
    v = values
    msgs = [
        codec.highres_imu_encode(t, *v[:13], bits, 0),
        codec.attitude_encode(t & 0xFFFFFFFF, *v[:6]),
        codec.global_position_int_encode(t & 0xFFFFFFFF, -(t & 0x7FFFFFFF), t & 0x7FFFFFFF, 5, -5,
                                         1, -1, 0, bits),
        codec.vfr_hud_encode(v[0], v[1], -(bits >> 1), bits, v[2], v[3]),
        codec.actuator_output_status_encode(t, bits << 8, [*v, *v[:12]]),
    ]
    for m in msgs:
        if v1 and m.id > 255:
            continue
        _assert_matches_pymavlink(bytes(m.pack(codec, force_mavlink1=v1)))


def test_zero_trimmed_payload_and_extensions() -> None:
    codec = _codec()
    # all-zero fields: MAVLink 2 trims the payload to one byte; the decoder pads it back
    frame = bytes(codec.attitude_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(codec))
    assert frame[1] < struct.calcsize("<Iffffff")
    m = _assert_matches_pymavlink(frame)
    assert m.roll == 0.0 and m.time_boot_ms == 0
    # HIGHRES_IMU's extension field (id) is decoded; unknown trailing bytes would be ignored
    m = _assert_matches_pymavlink(bytes(codec.highres_imu_encode(1, *[0.5] * 13, 0x1FF, 3).pack(codec)))
    assert m.id == 3 and m.fields_updated == 0x1FF


def test_rejections_match_the_frame_checks() -> None:
    codec = _codec()
    decoder = FrameDecoder(MAPPED)
    good = bytearray(codec.attitude_encode(1000, 0.1, -0.2, 1.5, 0.01, 0.02, -0.03).pack(codec))
    assert isinstance(decoder.decode(good), FastMessage)
    bad_crc = good.copy()
    bad_crc[-1] ^= 0x01
    assert decoder.decode(bad_crc) is None
    bad_payload = good.copy()
    bad_payload[12] ^= 0x40
    assert decoder.decode(bad_payload) is None
    bad_len = good.copy()
    bad_len[1] += 1
    assert decoder.decode(bad_len) is None
    bad_flags = good.copy()
    bad_flags[2] |= 0x02
    assert decoder.decode(bad_flags) is None
    assert decoder.decode(b"\x00" + bytes(good[1:])) is None
    other = bytes(codec.heartbeat_encode(6, 8, 0, 0, 4).pack(codec))
    assert decoder.decode(other) is False  # not one of its types: left to pymavlink
    with pytest.raises(ValueError, match="NOT_A_MESSAGE"):
        FrameDecoder(["NOT_A_MESSAGE"])


@settings(max_examples=60, deadline=None)
@given(junk=st.binary(max_size=400), at=st.floats(0.0, 1.0), cut=st.integers(0, 30))
def test_read_tlog_yields_the_same_records_with_and_without_the_fast_decoder(
    junk: bytes, at: float, cut: int
) -> None:
    codec = _codec()
    packets = []
    for k in range(12):
        packets.append(bytes(codec.attitude_encode(10 * k, 0.1 * k, 0.0, 1.0, 0.0, 0.0, 0.0).pack(codec)))
        packets.append(bytes(codec.heartbeat_encode(6, 8, 0, 0, 4).pack(codec)))
        packets.append(bytes(codec.actuator_output_status_encode(k, 0x7F, [0.25] * 32).pack(codec)))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "a.tlog"
        with TlogWriter(path) as w:
            for i, p in enumerate(packets):
                w.write(p, 1_700_000_000_000_000 + i)
        data = path.read_bytes()
        split = int(at * len(data))
        data = (data[:split] + junk + data[split:])[: len(data) + len(junk) - cut]
        path.write_bytes(data)
        slow_stats, fast_stats = TlogStats(), TlogStats()
        slow = list(read_tlog(path, slow_stats))
        fast = list(read_tlog(path, fast_stats, fast=FrameDecoder(MAPPED)))
    assert slow_stats == fast_stats
    assert [(t, m.get_type(), bytes(m.get_msgbuf())) for t, m in slow] == [
        (t, m.get_type(), bytes(m.get_msgbuf())) for t, m in fast
    ]
    assert all(isinstance(m, FastMessage) for _, m in fast if m.get_type() != "HEARTBEAT")


def test_other_types_can_come_back_checked_but_without_fields() -> None:
    codec = _codec(3, 191)
    decoder = FrameDecoder(MAPPED, headers_only_for_others=True)
    frame = bytearray(codec.named_value_float_encode(5, b"gps_fail", 0.25).pack(codec))
    m = decoder.decode(frame)
    assert isinstance(m, FastMessage) and m.get_type() == "NAMED_VALUE_FLOAT"
    assert (m.get_srcSystem(), m.get_srcComponent()) == (3, 191) and not hasattr(m, "value")
    frame[-1] ^= 0x20
    assert decoder.decode(frame) is None        # still CRC-checked
    assert FrameDecoder(MAPPED).decode(bytes(codec.named_value_float_encode(5, b"x", 0.0).pack(codec))) is False
    assert isinstance(decoder.decode(bytes(codec.attitude_encode(1, 0.1, 0, 0, 0, 0, 0).pack(codec))).roll, float)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300), st.integers(0, 255))
def test_crc_chained_over_the_extra_byte_equals_pymavlinks_x25(data: bytes, extra: int) -> None:
    """The frame check computes the CRC over the frame in place and then over the CRC-extra byte;
    that equals pymavlink's X.25 CRC of the two joined, with fastcrc and without it."""
    from fdi_monitor.mavlink import fastframe

    expected = mavlink2.x25crc(data + bytes((extra,))).crc
    assert fastframe._crc(memoryview(bytearray(data)), bytes((extra,))) == expected
    saved = fastframe._MCRF4XX
    try:
        fastframe._MCRF4XX = None  # the pure-Python fallback
        assert fastframe._crc(memoryview(bytearray(data)), bytes((extra,))) == expected
    finally:
        fastframe._MCRF4XX = saved
