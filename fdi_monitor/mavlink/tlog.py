"""Telemetry logs (``.tlog``): the format MAVProxy, QGroundControl and ``mavlogdump.py`` read.

A tlog is a bare sequence of records, each an 8-byte big-endian wall-clock timestamp in microseconds
followed by one raw MAVLink packet; nothing marks where a record ends except the packet's own length
field. :class:`TlogWriter` appends records; :func:`read_tlog` reads them back without
``pymavlink.mavutil`` (whose choice of MAVLink 1 or 2 depends on the process-wide ``MAVLINK20``
environment variable) and without ever raising on damaged data: corrupt stretches are skipped by
resynchronising on the next record whose CRC checks, and everything skipped is counted in a
:class:`TlogStats`.
"""

from __future__ import annotations

import asyncio
import operator
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from types import TracebackType
from typing import BinaryIO, Final, Self, SupportsIndex

from pymavlink.dialects.v20.common import MAVLink, MAVLink_message, MAVLink_unknown

from fdi_monitor.errors import InputError
from fdi_monitor.mavlink.fastframe import FastMessage, FrameDecoder

__all__ = ["TlogStats", "TlogWriter", "read_tlog"]

_STAMP: Final = struct.Struct(">Q")
_STAMP_LEN: Final = _STAMP.size
_MARKER_V1: Final = 0xFE
_MARKER_V2: Final = 0xFD
_IFLAG_SIGNED: Final = 0x01
_HEADER_V1_LEN: Final = 6
_HEADER_V2_LEN: Final = 10
_CRC_LEN: Final = 2
_SIGNATURE_LEN: Final = 13
_PEEK_LEN: Final = _STAMP_LEN + 3  # stamp + marker, length, incompat flags: enough to size a frame
_MAX_RECORD_LEN: Final = _STAMP_LEN + _HEADER_V2_LEN + 255 + _CRC_LEN + _SIGNATURE_LEN
_READ_CHUNK_BYTES: Final = 1 << 20
_WRITE_BUFFER_BYTES: Final = 1 << 16
_MAX_USEC: Final = (1 << 64) - 1


class TlogWriter:
    """Write tlog records to ``path`` (parent directories are created; an existing file is replaced
    unless ``append``).

    Writes go through a 64 KiB buffer. The buffer is flushed at :meth:`close`, by :meth:`flush`, by
    the first :meth:`write` that comes ``flush_interval_s`` or more after the last flush, and, when
    writing from inside a running asyncio loop, by a timer ``flush_interval_s`` after the first
    unflushed write, so a log being watched (``mavlogdump.py --follow``) lags by at most that long
    even when writes stop.
    """

    def __init__(
        self, path: str | PathLike[str], *, append: bool = False, flush_interval_s: float = 1.0
    ) -> None:
        if not flush_interval_s > 0:
            raise InputError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        self._path = Path(path)
        self._path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO | None = open(  # noqa: SIM115 - owned until close()
            self._path, "ab" if append else "wb", buffering=_WRITE_BUFFER_BYTES
        )
        self._flush_interval_s = float(flush_interval_s)
        self._last_flush_s = time.monotonic()
        self._dirty = False
        self._timer: asyncio.TimerHandle | None = None
        self.records_written = 0

    @property
    def path(self) -> Path:
        """The file being written."""
        return self._path

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._file is None

    def write(self, packet: bytes | bytearray | memoryview, t_usec: SupportsIndex | None = None) -> None:
        """Append one record: ``t_usec`` (wall clock, microseconds since the Unix epoch; now if None)
        and one raw MAVLink packet, e.g. what :meth:`MavLink.send` returns or ``msg.get_msgbuf()``.

        Raises :class:`~fdi_monitor.errors.InputError` for an empty packet, one that does not
        start with a MAVLink 1/2 marker (it would make the log unreadable) or a timestamp outside
        0..2**64-1, and :class:`ValueError` once closed.
        """
        if self._file is None:
            raise ValueError(f"TlogWriter for {self._path} is closed")
        data = bytes(packet)
        if not data or data[0] not in (_MARKER_V1, _MARKER_V2):
            raise InputError(f"not a MAVLink packet (first byte {data[:1].hex() or 'missing'}), not logged")
        try:
            stamp = time.time_ns() // 1000 if t_usec is None else operator.index(t_usec)
        except TypeError as exc:
            raise InputError(f"t_usec must be an integer number of microseconds, got {t_usec!r}") from exc
        if isinstance(t_usec, bool) or not 0 <= stamp <= _MAX_USEC:
            raise InputError(f"t_usec must be an integer in 0..2**64-1, got {t_usec!r}")
        self._file.write(_STAMP.pack(stamp) + data)
        self.records_written += 1
        self._dirty = True
        if time.monotonic() - self._last_flush_s >= self._flush_interval_s:
            self.flush()
        else:
            self._arm_timer()

    def write_message(self, msg: MAVLink_message, t_usec: SupportsIndex | None = None) -> None:
        """Log an already packed or decoded message (its ``get_msgbuf()``)."""
        self.write(msg.get_msgbuf(), t_usec)

    def flush(self) -> None:
        """Push buffered records to the operating system."""
        self._cancel_timer()
        if self._file is not None and self._dirty:
            self._file.flush()
            self._dirty = False
        self._last_flush_s = time.monotonic()

    def close(self) -> None:
        """Flush and close; idempotent."""
        if self._file is None:
            return
        try:
            self.flush()
        finally:
            self._file.close()
            self._file = None

    def _arm_timer(self) -> None:
        if self._timer is not None:
            return
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return  # synchronous use: the next write or close() flushes
        delay_s = max(0.0, self._flush_interval_s - (time.monotonic() - self._last_flush_s))
        self._timer = loop.call_later(delay_s, self._on_timer)

    def _on_timer(self) -> None:
        self._timer = None
        if self._file is not None:
            self.flush()

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __del__(self) -> None:
        # Nothing clever: an unclosed writer should still not lose its buffered tail.
        if getattr(self, "_file", None) is not None:
            self.close()


@dataclass
class TlogStats:
    """What :func:`read_tlog` found; filled in while iterating.

    ``corrupt_regions`` counts stretches of bytes that were not a valid record (each resync is one),
    ``skipped_bytes`` their total length; ``unknown_messages`` are well-framed records whose message id
    the common dialect does not know (they cannot be CRC-checked and are not yielded);
    ``truncated_tail_bytes`` is the length of an incomplete last record (a log cut off mid-write).
    """

    records: int = 0
    corrupt_regions: int = 0
    skipped_bytes: int = 0
    unknown_messages: int = 0
    truncated_tail_bytes: int = 0

    @property
    def clean(self) -> bool:
        """True if every byte of the file was part of a yielded record."""
        return not (self.corrupt_regions or self.unknown_messages or self.truncated_tail_bytes)


def _frame_len(buf: bytearray, pos: int) -> int | None:
    """Length of the MAVLink frame starting at ``buf[pos]`` from its header, None if not a marker.

    Needs ``buf[pos:pos + 3]``; the caller guarantees it.
    """
    marker = buf[pos]
    if marker == _MARKER_V2:
        signature_len = _SIGNATURE_LEN if buf[pos + 2] & _IFLAG_SIGNED else 0
        return _HEADER_V2_LEN + buf[pos + 1] + _CRC_LEN + signature_len
    if marker == _MARKER_V1:
        return _HEADER_V1_LEN + buf[pos + 1] + _CRC_LEN
    return None


def _decode(decoder: MAVLink, frame: bytearray) -> MAVLink_message | None:
    """Decode one frame, None if it is not a valid packet (CRC, length, flags)."""
    if frame[0] == _MARKER_V2 and frame[2] & ~_IFLAG_SIGNED:
        return None  # unknown incompat flags: pymavlink's parser rejects these too
    try:
        return decoder.decode(frame)
    except Exception:  # MAVError mostly; never let damaged input escape as an exception
        return None


def read_tlog(
    path: str | PathLike[str], stats: TlogStats | None = None, fast: FrameDecoder | None = None
) -> Iterator[tuple[float, MAVLink_message | FastMessage]]:
    """Yield ``(timestamp_s, msg)`` for every valid record of the tlog at ``path``, in file order.

    ``timestamp_s`` is the record's wall-clock stamp in seconds (also set as ``msg._timestamp``, as
    ``mavutil`` does). Both MAVLink 1 and 2 packets are decoded with the MAVLink 2 codec; signatures
    are not checked. Damaged data never raises: a record whose packet does not decode starts a corrupt
    region, and reading resumes at the first later offset holding a record whose CRC checks; an
    incomplete last record ends the iteration. Pass ``stats`` to learn what was skipped. With ``fast``,
    the message types it knows are decoded by it (:class:`~fdi_monitor.mavlink.fastframe.FastMessage`,
    same checks, same field values) and the rest by pymavlink.

    Raises only :class:`OSError` if the file cannot be opened or read.
    """
    counts = stats if stats is not None else TlogStats()
    decoder = MAVLink(None)
    buf = bytearray()
    pos = 0
    eof = False
    in_sync = True  # False inside a corrupt region: only a CRC-checked record ends it
    with open(path, "rb") as file:
        while True:
            if not eof and len(buf) - pos < _MAX_RECORD_LEN:
                del buf[:pos]
                pos = 0
                chunk = file.read(_READ_CHUNK_BYTES)
                if chunk:
                    buf += chunk
                    continue
                eof = True
            # From here on either a whole record fits in buf or we are at the end of the file.
            remaining = len(buf) - pos
            if remaining == 0:
                return
            msg: MAVLink_message | FastMessage | None = None
            record_len = 0
            if remaining < _PEEK_LEN:
                if in_sync:
                    counts.truncated_tail_bytes = remaining
                    return
            else:
                frame_len = _frame_len(buf, pos + _STAMP_LEN)
                if frame_len is not None:
                    record_len = _STAMP_LEN + frame_len
                    if remaining < record_len:
                        if in_sync:
                            counts.truncated_tail_bytes = remaining
                            return
                        # Inside a corrupt region the "length" is just more garbage: keep scanning.
                    else:
                        frame = buf[pos + _STAMP_LEN : pos + record_len]
                        quick = fast.decode(frame) if fast is not None else False
                        msg = _decode(decoder, frame) if isinstance(quick, bool) else quick
                        if isinstance(msg, MAVLink_unknown):
                            if in_sync:
                                counts.unknown_messages += 1
                                pos += record_len
                                continue
                            msg = None  # its CRC cannot be checked, so it cannot end a corrupt region
            if msg is None:
                if in_sync:
                    counts.corrupt_regions += 1
                    in_sync = False
                counts.skipped_bytes += 1
                pos += 1
                continue
            in_sync = True
            (t_usec,) = _STAMP.unpack_from(buf, pos)
            pos += record_len
            counts.records += 1
            t_s = t_usec / 1e6
            msg._timestamp = t_s
            yield t_s, msg
