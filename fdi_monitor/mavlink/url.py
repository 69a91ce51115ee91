"""MAVLink connection strings (pymavlink's forms): ``KIND:HOST:PORT`` parsed into a :class:`LinkUrl`.

Kinds (:data:`URL_FORMS`)::

    udpin:HOST:PORT    bind and listen; reply to the peers heard from recently (or to a pinned one)
    udpout:HOST:PORT   send to a fixed peer; replies arrive on the link's own socket
    tcpin:HOST:PORT    TCP server; every connected client is a peer
    tcp:HOST:PORT      TCP client; the server is the peer (reconnects after the server goes away)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal, TypeAlias

from fdi_monitor.errors import LinkError

__all__ = ["URL_FORMS", "LinkKind", "LinkUrl", "parse_url"]

LinkKind: TypeAlias = Literal["udpin", "udpout", "tcpin", "tcp"]
URL_FORMS: Final = "udpin:HOST:PORT | udpout:HOST:PORT | tcpin:HOST:PORT | tcp:HOST:PORT"
_KINDS: Final[tuple[LinkKind, ...]] = ("udpin", "udpout", "tcpin", "tcp")


def _url_error(url: str, why: str) -> LinkError:
    return LinkError(f"bad MAVLink connection string {url!r}: {why}; expected {URL_FORMS}")


@dataclass(frozen=True)
class LinkUrl:
    """A parsed connection string. ``port`` 0 is allowed for the listening kinds (pick a free port)."""

    kind: LinkKind
    host: str
    port: int

    def __post_init__(self) -> None:
        text = f"{self.kind}:{self.host}:{self.port}"
        if self.kind not in _KINDS:
            raise _url_error(text, f"unknown kind {self.kind!r}")
        if not self.host:
            raise _url_error(text, "empty host")
        if isinstance(self.port, bool) or not isinstance(self.port, int):
            raise _url_error(text, "port must be an integer")
        low = 0 if self.kind in ("udpin", "tcpin") else 1
        if not low <= self.port <= 65535:
            raise _url_error(text, f"port must be in {low}..65535")

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.kind}:{host}:{self.port}"


def parse_url(url: str) -> LinkUrl:
    """Parse ``KIND:HOST:PORT`` (IPv6 hosts in brackets, ``tcp:[::1]:5760``) into a :class:`LinkUrl`.

    Raises :class:`~fdi_monitor.errors.LinkError` naming the string and the accepted forms.
    """
    if not isinstance(url, str):
        raise _url_error(repr(url), "not a string")
    kind, sep, rest = url.strip().partition(":")
    if not sep:
        raise _url_error(url, "missing ':'")
    if kind not in _KINDS:
        raise _url_error(url, f"unknown kind {kind!r}")
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        raise _url_error(url, "missing port")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise _url_error(url, "IPv6 hosts must be written in brackets")
    if not port_text.isdigit():
        raise _url_error(url, f"port {port_text!r} is not a number")
    return LinkUrl(kind, host, int(port_text))
