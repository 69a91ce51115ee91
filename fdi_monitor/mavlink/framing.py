"""MAVLink frames on a datagram: how long a frame is, and many packets in few datagrams.

A MAVLink packet never spans UDP datagrams, so a datagram is decoded on its own; and an autopilot
sends a tick's messages together, several packets per datagram, which a receiver decodes in order.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

from fdi_monitor.mavlink.fastframe import FastMessage, FrameDecoder

__all__ = ["decode_whole_datagram", "frame_length", "is_signed_frame", "pack_datagrams"]

_PROTOCOL_MARKER_V2: Final = 0xFD
_IFLAG_SIGNED: Final = 0x01
_PROTOCOL_MARKER_V1: Final = 0xFE
_SIGNATURE_LEN: Final = 13


def is_signed_frame(data: bytes | bytearray) -> bool:
    """A MAVLink 2 frame with its signed flag set (what pymavlink's BAD_DATA kept of it)."""
    return len(data) > 2 and data[0] == _PROTOCOL_MARKER_V2 and bool(data[2] & _IFLAG_SIGNED)


def frame_length(data: bytes | bytearray, pos: int) -> int | None:
    """Length of the MAVLink frame (1 or 2, signed or not) starting at ``data[pos]``, from its header;
    None if no frame header starts there (the frame may still run past the end of ``data``)."""
    if len(data) - pos < 3:
        return None
    marker = data[pos]
    if marker == _PROTOCOL_MARKER_V2:
        return 12 + data[pos + 1] + (_SIGNATURE_LEN if data[pos + 2] & _IFLAG_SIGNED else 0)
    if marker == _PROTOCOL_MARKER_V1:
        return 8 + data[pos + 1]
    return None


def decode_whole_datagram(fast: FrameDecoder, data: bytes) -> list[FastMessage] | None:
    """Every message of ``data`` if it is made only of whole, valid frames of ``fast``'s types;
    None for any other datagram (the caller then gives it to pymavlink, which counts what it finds)."""
    out: list[FastMessage] = []
    pos, end = 0, len(data)
    while pos < end:
        frame_len = frame_length(data, pos)
        if frame_len is None or pos + frame_len > end:
            return None
        msg = fast.decode(data[pos : pos + frame_len])
        if not isinstance(msg, FastMessage):
            return None
        out.append(msg)
        pos += frame_len
    return out


def pack_datagrams(packets: Sequence[bytes], max_datagram_bytes: int) -> list[bytes]:
    """``packets`` in order, as few datagrams of at most ``max_datagram_bytes`` as they fit in (a packet
    larger than that goes alone)."""
    chunks: list[bytes] = []
    current = b""
    for packet in packets:
        if current and len(current) + len(packet) > max_datagram_bytes:
            chunks.append(current)
            current = b""
        current += packet
    chunks.append(current)
    return chunks
