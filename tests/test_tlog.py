"""Tests for :mod:`fdi_monitor.mavlink.tlog`: round trips, pymavlink's own reader, damaged files."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.errors import InputError
from fdi_monitor.mavlink.tlog import TlogStats, TlogWriter, read_tlog

T0_USEC = 1_718_000_000_123_456  # a June 2024 wall-clock stamp


def sample_packets() -> list[bytes]:
    """A mix of message shapes: arrays, strings, trailing-zero truncation, a signed packet, MAVLink 1."""
    codec = mavlink2.MAVLink(None, 1, 1)
    packets = [
        codec.heartbeat_encode(21, 3, 81, 7, 4).pack(codec),
        codec.attitude_encode(1000, 0.1, -0.2, 1.5, 0.01, 0.02, -0.03).pack(codec),
        codec.statustext_encode(mavlink2.MAV_SEVERITY_CRITICAL, b"FDI: gyro 1 stuck", 0, 0).pack(codec),
        codec.highres_imu_encode(
            123456, 0.0, 0.1, -9.81, 0.01, 0.0, 0.0, 0.2, 0.0, 0.4, 1013.25, 0.0, 0.0, 25.0, 0x1FF
        ).pack(codec),
        codec.named_value_float_encode(2000, b"p_fault", 0.75).pack(codec),
        codec.heartbeat_encode(0, 0, 0, 0, 0).pack(codec),  # payload almost all zeros: trimmed on the wire
        codec.heartbeat_encode(6, 8, 0, 0, 4).pack(codec, force_mavlink1=True),
    ]
    codec.signing.secret_key = bytes(range(32))
    codec.signing.sign_outgoing = True
    codec.signing.timestamp = 1
    packets.append(codec.vfr_hud_encode(18.5, 19.0, 90, 55, 120.25, 1.5).pack(codec))
    return [bytes(p) for p in packets]


def write_sample(path: Path) -> tuple[list[bytes], list[int]]:
    packets = sample_packets()
    stamps = [T0_USEC + 10_000 * i + i for i in range(len(packets))]
    with TlogWriter(path) as writer:
        for packet, stamp in zip(packets, stamps, strict=True):
            writer.write(packet, stamp)
    return packets, stamps


def test_round_trip_with_our_reader(tmp_path: Path) -> None:
    path = tmp_path / "deep" / "dir" / "flight.tlog"
    packets, stamps = write_sample(path)
    assert path.stat().st_size == sum(8 + len(p) for p in packets)

    stats = TlogStats()
    records = list(read_tlog(path, stats))
    assert [bytes(m.get_msgbuf()) for _, m in records] == packets
    assert [t for t, _ in records] == [s / 1e6 for s in stamps]
    assert [m._timestamp for _, m in records] == [s / 1e6 for s in stamps]
    assert [m.get_type() for _, m in records] == [
        "HEARTBEAT",
        "ATTITUDE",
        "STATUSTEXT",
        "HIGHRES_IMU",
        "NAMED_VALUE_FLOAT",
        "HEARTBEAT",
        "HEARTBEAT",
        "VFR_HUD",
    ]
    msgs = [m for _, m in records]
    assert (msgs[0].type, msgs[0].autopilot, msgs[0].custom_mode) == (21, 3, 7)
    assert msgs[1].yaw == pytest.approx(1.5, rel=1e-6)
    assert msgs[2].text == "FDI: gyro 1 stuck"
    assert msgs[3].zacc == pytest.approx(-9.81, rel=1e-6)
    assert msgs[3].fields_updated == 0x1FF
    assert (msgs[4].name, msgs[4].value) == ("p_fault", 0.75)
    assert msgs[5].custom_mode == 0
    assert msgs[6].get_msgbuf()[0] == 0xFE  # MAVLink 1 still readable
    assert msgs[7].alt == pytest.approx(120.25)
    assert stats == TlogStats(records=len(packets))
    assert stats.clean


MAVUTIL_DUMP = """
import json, os, sys
os.environ["MAVLINK20"] = "1"  # before the import: mavutil picks its dialect then
from pymavlink import mavutil
log = mavutil.mavlink_connection(sys.argv[1])
out = []
while True:
    msg = log.recv_match()
    if msg is None:
        break
    out.append({"type": msg.get_type(), "t": msg._timestamp, "fields": msg.to_dict()})
log.close()
print(json.dumps(out))
"""


def mavutil_read(path: Path) -> list[dict[str, Any]]:
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK20", "MAVLINK_DIALECT")}
    result = subprocess.run(
        [sys.executable, "-c", MAVUTIL_DUMP, str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=True,
    )
    records: list[dict[str, Any]] = json.loads(result.stdout)
    return records


def test_pymavlink_reads_what_we_write(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    _, stamps = write_sample(path)
    theirs = mavutil_read(path)
    ours = list(read_tlog(path))
    assert [r["type"] for r in theirs] == [m.get_type() for _, m in ours]
    assert [r["t"] for r in theirs] == pytest.approx([s / 1e6 for s in stamps], abs=1e-6)
    assert theirs[2]["fields"]["text"] == "FDI: gyro 1 stuck"
    assert theirs[3]["fields"]["zacc"] == pytest.approx(-9.81, rel=1e-6)
    for record, (_, msg) in zip(theirs, ours, strict=True):
        for name, value in record["fields"].items():
            if name == "mavpackettype":
                continue
            expected = getattr(msg, name)
            if isinstance(expected, float):
                assert value == pytest.approx(expected, rel=1e-6), name
            else:
                assert value == expected, name


def test_truncated_tail_is_skipped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "cut.tlog"
    packets, _ = write_sample(path)
    size = path.stat().st_size
    cut = 8 + len(packets[-1]) // 2
    with path.open("r+b") as file:
        file.truncate(size - cut)
    stats = TlogStats()
    records = list(read_tlog(path, stats))
    assert [bytes(m.get_msgbuf()) for _, m in records] == packets[:-1]
    assert stats.truncated_tail_bytes == 8 + len(packets[-1]) - cut
    assert (stats.corrupt_regions, stats.skipped_bytes) == (0, 0)
    assert not stats.clean

    # A cut inside the timestamp of the last record, too.
    with path.open("r+b") as file:
        file.truncate(sum(8 + len(p) for p in packets[:-2]) + 5)
    stats = TlogStats()
    assert len(list(read_tlog(path, stats))) == len(packets) - 2
    assert stats.truncated_tail_bytes == 5


def test_garbage_and_a_corrupt_record_in_the_middle_are_skipped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "damaged.tlog"
    packets = sample_packets()
    rng = np.random.default_rng(7)
    garbage = (
        rng.integers(0, 256, 333, dtype=np.uint8).tobytes() + b"\xfd\xff\x00"
    )  # ends claiming a long frame
    flipped = bytearray(packets[4])
    flipped[12] ^= 0x40  # one payload bit: CRC fails
    records = [(T0_USEC + i, p) for i, p in enumerate(packets)]
    with path.open("wb") as file:
        for i, (stamp, packet) in enumerate(records):
            if i == 2:
                file.write(garbage)
            file.write(stamp.to_bytes(8, "big") + (bytes(flipped) if i == 4 else packet))

    stats = TlogStats()
    got = list(read_tlog(path, stats))
    expected = [p for i, p in enumerate(packets) if i != 4]
    assert [bytes(m.get_msgbuf()) for _, m in got] == expected
    assert [round(t * 1e6) for t, _ in got] == [T0_USEC + i for i in range(len(packets)) if i != 4]
    assert stats.corrupt_regions == 2
    assert stats.skipped_bytes == len(garbage) + 8 + len(packets[4])
    assert stats.records == len(expected)
    assert stats.truncated_tail_bytes == 0


def test_empty_and_missing_files(tmp_path: Path) -> None:
    empty = tmp_path / "empty.tlog"
    empty.touch()
    stats = TlogStats()
    assert list(read_tlog(empty, stats)) == []
    assert stats.clean
    with pytest.raises(OSError):
        list(read_tlog(tmp_path / "missing.tlog"))


@settings(max_examples=150, deadline=None)
@given(
    prefix=st.binary(max_size=64),
    junk=st.binary(max_size=600),
    split=st.floats(min_value=0.0, max_value=1.0),
    cut=st.integers(min_value=0, max_value=40),
)
def test_reader_never_raises_and_accounts_for_every_byte(
    prefix: bytes, junk: bytes, split: float, cut: int
) -> None:
    records = [(T0_USEC + i).to_bytes(8, "big") + p for i, p in enumerate(sample_packets() * 4)]
    body = b"".join(records)
    at = int(split * len(body))
    data = prefix + body[:at] + junk + body[at:]
    data = data[: len(data) - cut]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.tlog"
        path.write_bytes(data)
        stats = TlogStats()
        got = list(read_tlog(path, stats))

    yielded_bytes = sum(8 + len(m.get_msgbuf()) for _, m in got)
    accounted = yielded_bytes + stats.skipped_bytes + stats.truncated_tail_bytes
    assert stats.records == len(got)
    assert accounted <= len(data)
    if stats.unknown_messages == 0:
        assert accounted == len(data)

    # Damage costs at most one maximal frame (288 bytes) of good records after it: every record that
    # starts further than that beyond the junk and is not cut off must come back.
    yielded = [round(t * 1e6) for t, _ in got]
    offset = len(prefix)
    for i, record in enumerate(records):
        start = offset + (len(junk) if offset - len(prefix) >= at else 0)
        offset += len(record)
        in_second_half = start >= len(prefix) + at + len(junk) + 288
        if in_second_half and start + len(record) <= len(data):
            assert T0_USEC + i in yielded, f"record {i} lost"


def test_writer_stamps_with_the_wall_clock_by_default(tmp_path: Path) -> None:
    path = tmp_path / "now.tlog"
    before = time.time()
    with TlogWriter(path) as writer:
        writer.write(sample_packets()[0])
        writer.write_message(_decoded_heartbeat())
    after = time.time()
    stamps = [t for t, _ in read_tlog(path)]
    assert len(stamps) == 2
    assert all(before - 1e-6 <= t <= after + 1e-6 for t in stamps)


def _decoded_heartbeat() -> Any:
    decoder = mavlink2.MAVLink(None)
    return decoder.decode(bytearray(sample_packets()[0]))


def test_writer_validates_input_and_close_is_idempotent(tmp_path: Path) -> None:
    writer = TlogWriter(tmp_path / "v.tlog")
    packet = sample_packets()[0]
    with pytest.raises(InputError, match="not a MAVLink packet"):
        writer.write(b"hello")
    with pytest.raises(InputError, match="not a MAVLink packet"):
        writer.write(b"")
    for bad in (-1, 1 << 64, 1.5, "1", True):
        with pytest.raises(InputError, match="t_usec"):
            writer.write(packet, bad)  # type: ignore[arg-type]
    writer.write(packet, np.int64(T0_USEC))  # numpy integers are integers
    writer.close()
    writer.close()
    assert writer.closed
    with pytest.raises(ValueError, match="closed"):
        writer.write(packet, T0_USEC)
    assert [round(t * 1e6) for t, _ in read_tlog(writer.path)] == [T0_USEC]


def test_append_mode_keeps_existing_records(tmp_path: Path) -> None:
    path = tmp_path / "a.tlog"
    packet = sample_packets()[1]
    with TlogWriter(path) as writer:
        writer.write(packet, T0_USEC)
    with TlogWriter(path, append=True) as writer:
        writer.write(packet, T0_USEC + 1)
    with TlogWriter(path.with_name("b.tlog")) as writer:
        writer.write(packet, T0_USEC + 2)
    assert [round(t * 1e6) for t, _ in read_tlog(path)] == [T0_USEC, T0_USEC + 1]


def test_writer_flushes_on_a_later_write_after_the_interval(tmp_path: Path) -> None:
    path = tmp_path / "sync.tlog"
    packet = sample_packets()[0]
    with TlogWriter(path, flush_interval_s=0.05) as writer:
        writer.write(packet, T0_USEC)
        assert path.stat().st_size == 0  # buffered
        time.sleep(0.08)
        writer.write(packet, T0_USEC + 1)
        assert path.stat().st_size == 2 * (8 + len(packet))


async def test_writer_flushes_on_a_timer_inside_an_event_loop(tmp_path: Path) -> None:
    path = tmp_path / "async.tlog"
    packet = sample_packets()[0]
    with TlogWriter(path, flush_interval_s=0.1) as writer:
        writer.write(packet, T0_USEC)
        assert path.stat().st_size == 0
        deadline = time.monotonic() + 2.0
        while path.stat().st_size == 0 and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        assert path.stat().st_size == 8 + len(packet)
