"""A real MQTT broker for the MQTT tests: free 127.0.0.1 port, temp config, stop and restart.

:func:`make_broker` gives the Debian ``mosquitto`` binary when it is installed (``apt-get install -y
mosquitto``; CI installs it) and otherwise ``amqtt``, a broker written in Python that the ``test``
extra installs, so every test runs from a plain ``pip install -e '.[test]'`` too. Either runs as a
child process with its own config file in a temporary directory. mosquitto's::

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
import sys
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

    name = "mosquitto"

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

    def command(self) -> list[str]:
        return [self.executable, "-c", str(self.config_path)]

    def start(self, timeout_s: float = 5.0) -> None:
        """Start the broker and return once its port accepts connections."""
        if self.running:
            raise BrokerError(f"{self.name} already running (pid {self.pid})")
        self._log = open(self.log_path, "ab")  # noqa: SIM115 (closed in stop())
        self._proc = subprocess.Popen(
            self.command(),
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + timeout_s
        while not _accepts(self.port):
            if self._proc.poll() is not None:
                code = self._proc.returncode
                self._reap()
                raise BrokerError(f"{self.name} exited with {code} on port {self.port}:\n{self.log_tail()}")
            if time.monotonic() > deadline:
                self.stop()
                raise BrokerError(
                    f"{self.name} did not accept on port {self.port} within {timeout_s} s:\n{self.log_tail()}"
                )
            time.sleep(0.01)
        if self._proc.poll() is not None:  # something else answered on our port
            code = self._proc.returncode
            self._reap()
            raise BrokerError(f"{self.name} exited with {code} on port {self.port}:\n{self.log_tail()}")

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


class AmqttBroker(MosquittoBroker):
    """The same broker interface, served by ``amqtt`` (pure Python) in a child process.

    Persistence (retained messages, and the sessions and queued QoS 1 messages of ``clean_session=False``
    subscribers, across a restart) is amqtt's ``SessionDBPlugin`` on an SQLite file in ``workdir``.
    ``extra_config`` lines are mosquitto's syntax and do not apply here (amqtt's queues are unbounded)."""

    name = "amqtt"

    def __init__(self, workdir: Path, *, port: int | None = None, persistence: bool = False,
                 extra_config: tuple[str, ...] = ()) -> None:
        super().__init__(sys.executable, workdir, port=port, persistence=persistence)
        self.config_path = workdir / "amqtt.yaml"
        self.log_path = workdir / "amqtt.log"
        lines = [
            "listeners:",
            "  default:",
            "    type: tcp",
            f"    bind: {HOST}:{self.port}",
            "plugins:",
            "  amqtt.plugins.authentication.AnonymousAuthPlugin:",
            "    allow_anonymous: true",
        ]
        if persistence:
            lines += [
                "  amqtt.contrib.persistence.SessionDBPlugin:",
                f"    connection: sqlite+aiosqlite:///{workdir / 'amqtt.db'}",
                "    clear_on_shutdown: false",
            ]
        self.config_path.write_text("\n".join(lines) + "\n")

    def command(self) -> list[str]:
        return [sys.executable, "-m", "amqtt.scripts.broker_script", "-c", str(self.config_path)]


def broker_kind() -> str:
    """Which broker :func:`make_broker` starts: ``mosquitto`` if installed, else ``amqtt``;
    ``FDI_TEST_BROKER=amqtt`` forces the Python broker (to test the fallback where mosquitto exists)."""
    forced = os.environ.get("FDI_TEST_BROKER", "")
    if forced in ("mosquitto", "amqtt"):
        return forced
    return "mosquitto" if find_mosquitto() is not None else "amqtt"


def make_broker(workdir: Path, *, port: int | None = None, persistence: bool = False,
                extra_config: tuple[str, ...] = ()) -> MosquittoBroker:
    """A broker (not started) on a free 127.0.0.1 port: mosquitto if installed, else amqtt."""
    if broker_kind() == "mosquitto":
        exe = find_mosquitto()
        if exe is None:
            raise BrokerError("FDI_TEST_BROKER=mosquitto, but mosquitto is not installed")
        return MosquittoBroker(exe, workdir, port=port, persistence=persistence, extra_config=extra_config)
    return AmqttBroker(workdir, port=port, persistence=persistence, extra_config=extra_config)
