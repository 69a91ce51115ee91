"""SIGINT / SIGTERM -> a clean stop, for the asyncio services (monitor and SITL)."""

from __future__ import annotations

import asyncio
import contextlib
import signal
from collections.abc import Callable

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def install_stop_handlers(
    stop: Callable[[], None], *, on_signal: Callable[[signal.Signals], None] | None = None
) -> list[signal.Signals]:
    """Make SIGINT and SIGTERM call ``stop`` in the running loop; returns those installed.

    ``on_signal(sig)``, if given, is called first with the signal that arrived, so a caller can tell
    a stop asked for by the user (Ctrl-C) from one it asked for itself.

    A loop that cannot take signal handlers (not the main thread, or a platform without
    ``add_signal_handler``) keeps Python's defaults; the service then stops on KeyboardInterrupt.
    """
    loop = asyncio.get_running_loop()

    def handler(sig: signal.Signals) -> None:
        if on_signal is not None:
            on_signal(sig)
        stop()

    installed = []
    for sig in STOP_SIGNALS:
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, handler, sig)
            installed.append(sig)
    return installed


def remove_stop_handlers(installed: list[signal.Signals]) -> None:
    """Restore the default handling of the signals :func:`install_stop_handlers` took."""
    loop = asyncio.get_running_loop()
    for sig in installed:
        loop.remove_signal_handler(sig)
