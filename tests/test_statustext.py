"""STATUSTEXT chunking (MAVLink 2 id / chunk_seq) round trip."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.mavlink.statustext import TEXT_BYTES, StatusTextEncoder, reassemble


def _wire(msgs: list[mavlink2.MAVLink_message]) -> list[mavlink2.MAVLink_message]:
    tx = mavlink2.MAVLink(None, 1, 191)
    rx = mavlink2.MAVLink(None)
    out = []
    for m in msgs:
        out.extend(rx.parse_buffer(m.pack(tx)) or [])
    return out


def test_short_text_is_one_message_with_id_zero() -> None:
    enc = StatusTextEncoder(mavlink2.MAVLink(None, 1, 191))
    msgs = _wire(enc.encode(mavlink2.MAV_SEVERITY_CRITICAL, "FDI sensor:ahrs no_signal p=0.99"))
    assert len(msgs) == 1 and msgs[0].id == 0 and msgs[0].chunk_seq == 0
    assert list(reassemble(msgs)) == ["FDI sensor:ahrs no_signal p=0.99"]


def test_long_texts_are_chunked_and_reassembled() -> None:
    enc = StatusTextEncoder(mavlink2.MAVLink(None, 1, 191))
    first = "FDI sensor:air_data channel:hdot p=0.97 (declared after 0.42 s of confirmation)"
    second = "x" * (2 * TEXT_BYTES + 7)
    a = _wire(enc.encode(mavlink2.MAV_SEVERITY_CRITICAL, first))
    b = _wire(enc.encode(mavlink2.MAV_SEVERITY_NOTICE, second))
    assert [m.chunk_seq for m in a] == [0, 1] and len({m.id for m in a}) == 1 and a[0].id != 0
    assert [m.chunk_seq for m in b] == [0, 1, 2] and b[0].id != a[0].id
    interleaved = [a[0], b[0], a[1], b[1], b[2]]
    assert sorted(reassemble(interleaved)) == sorted([first, second])


def test_a_text_filling_its_last_chunk_exactly_is_terminated() -> None:
    """100 bytes fill two chunks: an empty third one says the text has ended, before the next one."""
    enc = StatusTextEncoder(mavlink2.MAVLink(None, 1, 191))
    exact = "y" * (2 * TEXT_BYTES)
    a = _wire(enc.encode(mavlink2.MAV_SEVERITY_NOTICE, exact))
    assert [m.chunk_seq for m in a] == [0, 1, 2] and a[2].text.rstrip("\x00") == ""
    b = _wire(enc.encode(mavlink2.MAV_SEVERITY_NOTICE, "short"))
    got = list(reassemble([*a, *b]))
    assert got == [exact, "short"]  # the exact text is complete when its end marker arrives
    assert list(reassemble(a[:2])) == [exact]  # without the marker, only the end of the stream ends it
