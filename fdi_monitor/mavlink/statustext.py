"""STATUSTEXT with MAVLink 2 chunking: texts longer than the 50-byte field span several messages.

All chunks of one text share a non-zero ``id``; ``chunk_seq`` counts from 0; a chunk shorter than 50
bytes ends the text, so a text that fills its last chunk exactly is followed by an empty chunk (a
receiver could not otherwise tell that it has ended). A text that fits in one message is sent with
``id = 0``, as MAVLink 1 receivers expect.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator

from pymavlink.dialects.v20 import common as mavlink2

TEXT_BYTES = 50
MAX_CHUNKS = 255


class StatusTextEncoder:
    """Turns texts into STATUSTEXT messages, allocating chunk-group ids 1..65535 in turn."""

    def __init__(self, codec: mavlink2.MAVLink) -> None:
        self._codec = codec
        self._ids = itertools.cycle(range(1, 65536))

    def encode(self, severity: int, text: str) -> list[mavlink2.MAVLink_message]:
        data = text.encode("utf-8", errors="replace")
        if len(data) <= TEXT_BYTES:
            return [self._codec.statustext_encode(severity, data)]
        group = next(self._ids)
        chunks = [data[i : i + TEXT_BYTES] for i in range(0, len(data), TEXT_BYTES)]
        if len(chunks[-1]) == TEXT_BYTES:
            chunks.append(b"")  # the end marker: a chunk shorter than the field
        chunks = chunks[:MAX_CHUNKS]
        return [self._codec.statustext_encode(severity, c, group, seq) for seq, c in enumerate(chunks)]


def _text_of(msg: mavlink2.MAVLink_message) -> str:
    text = msg.text
    return text if isinstance(text, str) else bytes(text).decode("utf-8", errors="replace")


def reassemble(messages: Iterable[mavlink2.MAVLink_message]) -> Iterator[str]:
    """Join chunked STATUSTEXT messages (in arrival order) back into texts."""
    pending: dict[tuple[int, int], list[str]] = {}
    for msg in messages:
        group = getattr(msg, "id", 0)
        text = _text_of(msg).rstrip("\x00")
        if group == 0:
            yield text
            continue
        key = (msg.get_srcSystem(), group)
        parts = pending.setdefault(key, [])
        parts.append(text)
        if len(text.encode("utf-8")) < TEXT_BYTES:
            yield "".join(pending.pop(key))
    for parts in pending.values():
        yield "".join(parts)
