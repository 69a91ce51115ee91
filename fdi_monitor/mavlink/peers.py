"""The reply targets of a listening UDP link: the peers heard from recently.

A ``udpin`` link answers every peer that sent it a good message within ``timeout_s`` (a ground station
and a router, say), keeping at most ``max_peers``: the least recently heard is evicted first, so a
flood of made-up source addresses cannot grow the table. (A monitor pins its vehicle's address on
top of this, so that a stray datagram never redirects its replies: :meth:`Link.pin_peer`.)
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

from fdi_monitor.mavlink.sockets import Peer

__all__ = ["PeerTable"]


class PeerTable:
    """Peers by the time they were last heard from (monotonic seconds), oldest first."""

    def __init__(self, timeout_s: float, max_peers: int, *, on_expired: Callable[[], None],
                 on_evicted: Callable[[], None]) -> None:
        self._timeout_s = timeout_s
        self._max_peers = max_peers
        self._on_expired = on_expired
        self._on_evicted = on_evicted
        self._heard: OrderedDict[Peer, float] = OrderedDict()

    def heard(self, peer: Peer, now: float) -> bool:
        """``peer`` sent a good message at ``now``; True if it was not a live peer before."""
        is_new = peer not in self._heard
        self._heard[peer] = now
        self._heard.move_to_end(peer)
        self._expire(now)
        while len(self._heard) > self._max_peers:
            self._heard.popitem(last=False)
            self._on_evicted()
        return is_new

    def live(self, now: float) -> tuple[Peer, ...]:
        """The peers heard within the timeout, least recently heard first."""
        self._expire(now)
        return tuple(self._heard)

    def __len__(self) -> int:
        return len(self._heard)

    def _expire(self, now: float) -> None:
        # ordered by last heard, so the stale ones are at the front
        while self._heard:
            peer, heard_at = next(iter(self._heard.items()))
            if now - heard_at <= self._timeout_s:
                break
            del self._heard[peer]
            self._on_expired()
