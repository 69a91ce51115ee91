"""The monitor's input queue: the link's callback puts, the ingest task takes.

Bounded (``size`` messages); when it is full the **oldest** message is dropped and counted
(``queue_dropped``): for a monitor the newest data matters most, and the link's callback, which runs
inside the socket's protocol, never blocks.
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from fdi_monitor.mavlink.link import Peer

__all__ = ["Inbox"]


class Inbox:
    """A bounded drop-oldest queue of ``(message, peer)`` with a wake-up event."""

    def __init__(self, size: int, counters: Counter[str], *, vehicle: tuple[int, int]) -> None:
        if size < 1:
            raise ValueError(f"Inbox size: expected >= 1, got {size}")
        self._size = size
        self._counters = counters
        self._vehicle = vehicle
        self._queue: deque[tuple[Any, Peer]] = deque()
        self._wake = asyncio.Event()
        #: monotonic time the vehicle was last heard on the link (0 before), whatever it sent
        self.vehicle_heard = 0.0

    def put(self, msg: Any, peer: Peer) -> None:
        """From the link's callback: queue ``msg``, dropping the oldest if full. Never raises for a
        message it cannot read the ids of."""
        if len(self._queue) >= self._size:
            self._queue.popleft()
            self._counters["queue_dropped"] += 1
        self._queue.append((msg, peer))
        try:
            if (msg.get_srcSystem(), msg.get_srcComponent()) == self._vehicle:
                self.vehicle_heard = time.monotonic()
        except Exception:  # a message without ids still waits its turn; the handler counts it
            pass
        self._wake.set()

    def __len__(self) -> int:
        return len(self._queue)

    def wake(self) -> None:
        """Wake the consumer (to let it see a stop)."""
        self._wake.set()

    def take_all(self, handle: Callable[[Any, Peer], None]) -> int:
        """Hand every queued message to ``handle`` now (synchronously); returns how many."""
        n = 0
        while self._queue:
            handle(*self._queue.popleft())
            n += 1
        return n

    async def consume(self, handle: Callable[[Any, Peer], None], *, yield_every: int = 256) -> None:
        """For ever: wait for messages and hand each to ``handle`` in arrival order, yielding to the
        event loop every ``yield_every`` so a flood cannot starve the heartbeat and the outputs."""
        while True:
            await self._wake.wait()
            self._wake.clear()
            n = 0
            while self._queue:
                handle(*self._queue.popleft())
                n += 1
                if n % yield_every == 0:
                    await asyncio.sleep(0)
