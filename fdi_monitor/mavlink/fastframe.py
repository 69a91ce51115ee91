"""A fast decoder for the few MAVLink messages a replay needs, with pymavlink's message definitions.

pymavlink decodes a frame in about 20 us of Python: header, CRC, field reordering and a message
object. Replaying a 100 Hz log spends most of its decoding time there on the five mapped message
types. :class:`FrameDecoder` decodes just those types itself, from the same definitions
(``MAVLink_<name>_message``: id, CRC extra, struct layout, wire order of the fields), into a light
:class:`FastMessage` with the attributes and accessors the sensor decoder uses; everything else is
left to pymavlink. The checks are pymavlink's: the length byte matches the frame, the CRC with the
message's CRC extra checks, a payload trimmed of trailing zeros (MAVLink 2) is zero-padded and
extension bytes beyond the known layout are ignored. Signatures are not checked (nor does a tlog
reader: there is no link to trust).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["FastMessage", "FrameDecoder"]

_MARKER_V1 = 0xFE
_MARKER_V2 = 0xFD
_IFLAG_SIGNED = 0x01
_SIGNATURE_LEN = 13
_CRC = struct.Struct("<H")


_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)  # fastcrc's CRC-16/MCRF4XX, when pymavlink found it


def _crc(data: bytes | bytearray | memoryview, extra: bytes) -> int:
    """MAVLink's X.25 CRC (CRC-16/MCRF4XX) of ``data`` then ``extra``, as pymavlink computes it."""
    if _MCRF4XX is not None:
        return int(_MCRF4XX(extra, _MCRF4XX(data, 0xFFFF)))  # no final XOR: the CRC of a + b chains
    return int(mavlink2.x25crc(bytes(data) + extra).crc)


class FastMessage:
    """A decoded message: its fields as attributes, and pymavlink's accessors for type, source and
    frame bytes."""

    _timestamp: float  # set by the tlog reader, as pymavlink's readers do

    def __init__(self, mtype: str, seq: int, sysid: int, compid: int, msgbuf: bytes, fields: dict[str, Any]) -> None:
        self.__dict__.update(fields)
        self._type = mtype
        self._seq = seq
        self._sysid = sysid
        self._compid = compid
        self._msgbuf = msgbuf

    def get_type(self) -> str:
        return self._type

    def get_seq(self) -> int:
        return self._seq

    def get_srcSystem(self) -> int:
        return self._sysid

    def get_srcComponent(self) -> int:
        return self._compid

    def get_msgbuf(self) -> bytes:
        return self._msgbuf


@dataclass(frozen=True)
class _Layout:
    name: str
    crc_extra: bytes
    unpacker: struct.Struct
    fields: tuple[tuple[str, int, int], ...]   # (name, first index in the unpacked tuple, count)
    headers_only: bool = False                  # checked, but returned without its fields
    scalar_names: tuple[str, ...] | None = None  # every field one number: the unpacked tuple in name order


def _layout(cls: Any) -> _Layout:
    fields = []
    start = 0
    for name, count in zip(cls.ordered_fieldnames, cls.lengths, strict=True):
        # a numeric array unpacks as ``count`` items (a list, as pymavlink gives it); a char[N] field
        # as one bytes item (count 1)
        fields.append((name, start, count))
        start += count
    scalar = all(count == 1 for count in cls.lengths) and "s" not in cls.unpacker.format
    return _Layout(cls.msgname, bytes((cls.crc_extra,)), cls.unpacker, tuple(fields),
                   scalar_names=tuple(cls.ordered_fieldnames) if scalar else None)


class FrameDecoder:
    """Decodes frames of the message types ``names`` (pymavlink names, e.g. ``"ATTITUDE"``).

    With ``headers_only_for_others``, frames of every other known type are checked the same way but
    come back without their fields (type, source and bytes only): for a reader that ignores them, as
    replay does with everything but the mapped messages (a live session's log is half the monitor's
    and the ground station's traffic)."""

    def __init__(self, names: Iterable[str], *, headers_only_for_others: bool = False) -> None:
        self._layouts: dict[int, _Layout] = {}
        by_name = {cls.msgname: (msg_id, cls) for msg_id, cls in mavlink2.mavlink_map.items()}
        for name in names:
            if name not in by_name:
                raise ValueError(f"unknown MAVLink message {name!r}")
            msg_id, cls = by_name[name]
            self._layouts[msg_id] = _layout(cls)
        self._headers: dict[int, _Layout] = {}
        if headers_only_for_others:
            for msg_id, cls in mavlink2.mavlink_map.items():
                if msg_id not in self._layouts:
                    self._headers[msg_id] = _Layout(cls.msgname, bytes((cls.crc_extra,)), cls.unpacker, (), True)

    def decode(self, frame: bytes | bytearray) -> FastMessage | Literal[False] | None:
        """The message of ``frame`` (one whole MAVLink 1 or 2 frame); None if it is not a valid frame
        (marker, flags, length, CRC) of one of the types; False if it is not one of the types (decode
        it otherwise)."""
        if frame[0] == _MARKER_V2:
            if frame[2] & ~_IFLAG_SIGNED:
                return None  # unknown incompatibility flags: pymavlink's parser rejects these too
            header_len = 10
            msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
            signature_len = _SIGNATURE_LEN if frame[2] & _IFLAG_SIGNED else 0
            seq, sysid, compid = frame[4], frame[5], frame[6]
        elif frame[0] == _MARKER_V1:
            header_len = 6
            msg_id = frame[5]
            signature_len = 0
            seq, sysid, compid = frame[2], frame[3], frame[4]
        else:
            return None
        layout = self._layouts.get(msg_id)
        if layout is None:
            layout = self._headers.get(msg_id)
            if layout is None:
                return False
        end = len(frame) - 2 - signature_len
        if frame[1] != end - header_len:
            return None
        (crc,) = _CRC.unpack_from(frame, end)
        if crc != _crc(memoryview(frame)[1:end], layout.crc_extra):
            return None
        msgbuf = bytes(frame)
        if layout.headers_only:
            return FastMessage(layout.name, seq, sysid, compid, msgbuf, {})
        payload = msgbuf[header_len:end]
        size = layout.unpacker.size
        if len(payload) < size:
            payload += bytes(size - len(payload))
        values = layout.unpacker.unpack_from(payload)
        if layout.scalar_names is not None:
            scalars = dict(zip(layout.scalar_names, values, strict=True))
            return FastMessage(layout.name, seq, sysid, compid, msgbuf, scalars)
        fields: dict[str, Any] = {}
        for name, start, count in layout.fields:
            v = values[start]
            if count > 1:
                fields[name] = list(values[start : start + count])
            elif isinstance(v, bytes):
                fields[name] = v.rstrip(b"\x00")
            else:
                fields[name] = v
        return FastMessage(layout.name, seq, sysid, compid, msgbuf, fields)
