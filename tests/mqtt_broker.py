"""A real mosquitto broker for the MQTT tests: free 127.0.0.1 port, temp config, stop and restart.

The broker is the Debian ``mosquitto`` binary (``apt-get install -y mosquitto``), run as a child
process with its own config file in a temporary directory::

    listener PORT 127.0.0.1
    allow_anonymous true
    persistence false

``start()`` returns once the port accepts TCP connections; ``stop()`` sends SIGTERM to the PID it
started and waits (bounded), then SIGKILLs; ``restart()`` is stop + start on the SAME port, so clients
configured with that port see "broker went away and came back"; ``pause()``/``resume()`` (SIGSTOP /
SIGCONT) make it hang with its connections open, as a silent network would.

With ``persistence=True`` the broker keeps its in-memory state in ``workdir/mosquitto.db`` (written on
SIGTERM, read on start): retained messages, and the sessions and queued QoS 1 messages of subscribers
that connected with ``clean_session=False``, survive a restart. The tests use this so a subscriber
can be offline while the broker is down and still receive, exactly once, what was published for it.
"""

from __future__ import annotations

import getpass
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from types import TracebackType
from typing import IO, Self

HOST = "127.0.0.1"

#: Debian installs mosquitto in /usr/sbin, which is often not on a normal user's PATH.
_EXTRA_DIRS = ("/usr/sbin", "/usr/local/sbin", "/sbin")


def find_mosquitto() -> str | None:
    """Path of the mosquitto executable, or None if it is not installed."""
    found = shutil.which("mosquitto")
    if found is not None:
        return found
    for directory in _EXTRA_DIRS:
        candidate = Path(directory) / "mosquitto"
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    return None


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def _accepts(port: int) -> bool:
    try:
        with socket.create_connection((HOST, port), timeout=0.2):
            return True
    except OSError:
        return False


class BrokerError(RuntimeError):
    """mosquitto did not start or stop as asked; the message carries the tail of its log."""


class MosquittoBroker:
    """One mosquitto child process on a fixed 127.0.0.1 port (chosen free at construction)."""

    def __init__(
        self,
        executable: str,
        workdir: Path,
        *,
        port: int | None = None,
        persistence: bool = False,
        extra_config: tuple[str, ...] = (),
    ) -> None:
        self.executable = executable
        self.workdir = workdir
        self.host = HOST
        self.port = free_tcp_port() if port is None else port
        self.persistence = persistence
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.config_path = workdir / "mosquitto.conf"
        self.log_path = workdir / "mosquitto.log"
        lines = [
            f"listener {self.port} {HOST}",
            "allow_anonymous true",
            f"persistence {'true' if persistence else 'false'}",
            # Run as whoever runs the tests: as root, mosquitto would otherwise switch to the user
            # "mosquitto", which cannot write the persistence file into our temp directory.
            f"user {getpass.getuser()}",
            *extra_config,
        ]
        if persistence:
            lines.append(f"persistence_location {workdir}/")
        self.config_path.write_text("\n".join(lines) + "\n")
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def log_tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def start(self, timeout_s: float = 5.0) -> None:
        """Start mosquitto and return once its port accepts connections."""
        if self.running:
            raise BrokerError(f"mosquitto already running (pid {self.pid})")
        self._log = open(self.log_path, "ab")  # noqa: SIM115 (closed in stop())
        self._proc = subprocess.Popen(
            [self.executable, "-c", str(self.config_path)],
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + timeout_s
        while not _accepts(self.port):
            if self._proc.poll() is not None:
                code = self._proc.returncode
                self._reap()
                raise BrokerError(f"mosquitto exited with {code} on port {self.port}:\n{self.log_tail()}")
            if time.monotonic() > deadline:
                self.stop()
                raise BrokerError(
                    f"mosquitto did not accept on port {self.port} within {timeout_s} s:\n{self.log_tail()}"
                )
            time.sleep(0.01)
        if self._proc.poll() is not None:  # something else answered on our port
            code = self._proc.returncode
            self._reap()
            raise BrokerError(f"mosquitto exited with {code} on port {self.port}:\n{self.log_tail()}")

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGTERM the process we started, wait up to ``timeout_s``, then SIGKILL. Idempotent."""
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)  # in case it is paused: a stopped process ignores SIGTERM
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout_s)
        self._reap()

    def pause(self) -> None:
        """SIGSTOP: the broker hangs with its sockets open (a silent network, as seen by clients)."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        """SIGCONT after :meth:`pause`."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGCONT)

    def restart(self, down_s: float = 0.0, timeout_s: float = 5.0) -> None:
        """Stop, stay down for ``down_s``, start again on the same port."""
        self.stop(timeout_s)
        if down_s > 0:
            time.sleep(down_s)
        self.start(timeout_s)

    def _reap(self) -> None:
        if self._proc is not None:
            self._proc.wait()
            self._proc = None
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()
