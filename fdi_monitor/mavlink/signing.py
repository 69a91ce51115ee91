"""MAVLink 2 signing and the per-peer decoders that check it.

pymavlink's decoder checks a signature *after* letting the packet's timestamp move its stream's replay
window; :class:`VerifyingDecoder` does it in the order the MAVLink signing specification asks (see its
docstring for the attack this closes). Outgoing timestamps follow the wall clock
(:func:`signing_now`), so a receiver that starts later still accepts us as a new stream.
"""

from __future__ import annotations

import hashlib
import hmac
import time
from typing import Final

from pymavlink.dialects.v20.common import MAVLink, MAVLinkSigning

__all__ = ["SIGNING_KEY_LEN", "VerifyingDecoder", "compact_decoder", "new_decoder", "reset_decoder", "signing_now"]

_SIGNING_EPOCH_S: Final = 1420070400  # MAVLink signing timestamps count 10 us units from 2015-01-01
SIGNING_KEY_LEN: Final = 32
_DECODER_COMPACT_BYTES: Final = 4096
_REPLAY_WINDOW: Final = 6_000_000  # a new stream may start at most one minute (10 us units) behind our clock


class VerifyingDecoder(MAVLink):  # type: ignore[misc]  # pymavlink is untyped here
    """pymavlink's decoder with the MAVLink 2 signature check done in the right order.

    pymavlink 2.4's ``check_signature`` records a packet's timestamp as the newest of its stream
    ``(link id, system, component)`` *before* it compares the signature. One packet signed with a
    wrong key, carrying the vehicle's ids and a timestamp ahead of the vehicle's, then moves that
    stream's replay window forward, and every genuine packet after it fails as replayed: anyone who
    can reach the socket blinds a signing receiver without knowing the key (and can fill the stream
    table with made-up ids). Here the signature is checked first; only a verified packet is subject to
    the timestamp rules (newer than the stream's last one; a new stream at most one minute behind our
    own clock) and moves the window, as the MAVLink signing specification asks.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        if signing.secret_key is None:
            return False
        digest = hashlib.sha256(bytes(signing.secret_key) + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            return False
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        if last is not None:
            if timestamp <= last:
                return False  # replayed (or reordered) packet
        elif timestamp + _REPLAY_WINDOW < signing.timestamp:
            return False  # a "new" stream from the past: a replay of an old session
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True


def new_decoder(signing: MAVLinkSigning) -> MAVLink:
    decoder = VerifyingDecoder(None)
    decoder.robust_parsing = True
    # One signing state for the whole link, shared by every decoder and the encoder: replay protection
    # (per-stream timestamps) then holds across peers, as it does in pymavlink's single-codec links.
    decoder.signing = signing
    return decoder


def reset_decoder(decoder: MAVLink) -> None:
    """Discard a decoder's partial frame (pymavlink has no public reset)."""
    decoder.buf = bytearray()
    decoder.buf_index = 0
    decoder.expected_length = 8  # HEADER_LEN_V1 + 2, pymavlink's idle value


def compact_decoder(decoder: MAVLink) -> None:
    """Drop consumed bytes; pymavlink only frees its buffer when it happens to be empty."""
    if decoder.buf_index > _DECODER_COMPACT_BYTES:
        del decoder.buf[: decoder.buf_index]
        decoder.buf_index = 0


def signing_now() -> int:
    """The wall clock as a MAVLink signing timestamp (10 us units since 2015-01-01)."""
    return int((max(time.time(), _SIGNING_EPOCH_S) - _SIGNING_EPOCH_S) * 100_000)
