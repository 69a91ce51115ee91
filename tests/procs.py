"""Helpers for the tests that run the monitor, the SITL and the demo as real processes.

:class:`Output` reads a child's stdout or stderr in a thread, so a test can wait for a line while it
does other work (and a chatty child never blocks on a full pipe); :func:`children_of` lists a
process's children from ``/proc`` (no psutil); :class:`MavlinkRecorder` time-stamps MAVLink messages
as they arrive on a UDP port; :func:`stop_process` stops a child the test started, by its Popen handle
(so by its own PID, never by name).
"""

from __future__ import annotations

import re
import select
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path
from typing import IO, Any

#: the monitor's printed event lines (``t=  4.04 s  declared sensor:ahrs no_signal p=1.00``), its stop
#: line, and its final status log line: what the live tests read back
MONITOR_EVENT = re.compile(r"t=\s*([0-9.]+) s\s+(declared|cleared|held)\s+(\S+) (\S+) p=")
MONITOR_STOPPED = re.compile(r"fdi-monitor: stopped at vehicle t=([0-9.]+) s; (\d+) events, (\d+) inputs dropped")
MONITOR_FINAL_STATUS = re.compile(r"monitor stopped: t=[0-9.]+ s, events \d+, drops (\d+) .*link bad_data (\d+) "
                                  r"unsigned (\d+) bad_signature (\d+)\)")


#: The scenario of the monitor's signing and spoofing tests: a 7 s hover-to-climb (1 m/s from 2 s) with
#: the AHRS dead from :data:`AHRS_FAULT_AT_S` (declared within 0.3 s when nothing interferes).
AHRS_FAULT_AT_S = 4.0
AHRS_FAULT_SCENARIO = f"""
name = "ahrs-fault"
duration_s = 7.0
seed = 4
[manoeuvre]
climb_start_s = 2.0
climb_rate_mps = 1.0
[[faults]]
target = "sensor:ahrs"
mode = "no_signal"
start_s = {AHRS_FAULT_AT_S}
"""


def monitor_events(text: str) -> list[tuple[float, str, str, str]]:
    """``(t_s, action, target, mode)`` of every event line the monitor printed."""
    return [(float(m[1]), m[2], m[3], m[4]) for m in MONITOR_EVENT.finditer(text)]


class Output:
    """Lines of one text stream of a child process, each with its arrival time (``time.monotonic()``)."""

    def __init__(self, stream: IO[str] | None, name: str = "output") -> None:
        if stream is None:
            raise ValueError(f"{name}: the stream must be a pipe (stdout=subprocess.PIPE)")
        self.lines: list[tuple[float, str]] = []
        self.eof = False
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(stream,), name=f"reader-{name}", daemon=True)
        self._thread.start()

    def _read(self, stream: IO[str]) -> None:
        try:
            for line in stream:
                with self._cond:
                    self.lines.append((time.monotonic(), line))
                    self._cond.notify_all()
        finally:
            stream.close()
            with self._cond:
                self.eof = True
                self._cond.notify_all()

    def wait_for(self, pattern: str, timeout_s: float, *, start: int = 0) -> tuple[float, re.Match[str]] | None:
        """The first line (from index ``start``) matching ``pattern``, waiting up to ``timeout_s``;
        returns its arrival time and the match, or None (timeout or end of stream)."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        seen = start
        with self._cond:
            while True:
                for at, line in self.lines[seen:]:
                    m = regex.search(line)
                    if m is not None:
                        return at, m
                seen = len(self.lines)
                remaining = deadline - time.monotonic()
                if self.eof or remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def text(self) -> str:
        with self._cond:
            return "".join(line for _, line in self.lines)

    def close(self, timeout_s: float = 5.0) -> str:
        """Wait for the end of the stream (the child has exited) and return everything read."""
        self._thread.join(timeout_s)
        return self.text()


def wait_for_line(proc: subprocess.Popen[str], text: str, timeout_s: float, *, what: str | None = None) -> None:
    """Read ``proc``'s stdout until a line holds ``text`` (then wait 0.3 s more: a monitor binds its socket
    just after printing "watching"); AssertionError if it never comes within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            break
        line = proc.stdout.readline()
        if not line:
            break
        if text in line:
            time.sleep(0.3)
            return
    raise AssertionError(f"{what or repr(text) + ' never printed'}: {proc.poll()=}")


def parent_of(pid: int) -> int | None:
    """The parent PID of ``pid`` from ``/proc/PID/stat``, or None if there is no such process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # "pid (comm) state ppid ...": comm may hold spaces and parentheses, so split after the last ')'
    return int(stat.rpartition(")")[2].split()[1])


def children_of(pid: int) -> list[int]:
    """PIDs whose parent is ``pid`` right now (any of its threads), from ``/proc``."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and parent_of(int(entry.name)) == pid:
            out.append(int(entry.name))
    return sorted(out)


def cmdline(pid: int) -> list[str]:
    """The command line of ``pid``, or [] if it is gone (or a zombie)."""
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return []
    return [part.decode(errors="replace") for part in raw.split(b"\0") if part]


class MavlinkRecorder:
    """A UDP socket on 127.0.0.1 that records, in a thread, every MAVLink 2 message it receives with its
    arrival time (``time.monotonic()``), so arrival times stay exact while the test blocks elsewhere.

    ``keep``: message types to store (None: all); the others are decoded and counted in ``seen``."""

    def __init__(self, port: int, *, keep: frozenset[str] | None = None) -> None:
        from pymavlink.dialects.v20 import common as mavlink2

        self.port = port
        self.keep = keep
        self.messages: list[tuple[float, Any]] = []
        self.seen = 0
        self._lock = threading.Lock()
        self._codec = mavlink2.MAVLink(None)
        self._codec.robust_parsing = True
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        self._sock.bind(("127.0.0.1", port))
        self._sock.settimeout(0.05)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"mavlink-recorder-{port}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            at = time.monotonic()
            for m in self._codec.parse_buffer(data) or ():
                if m.get_type() == "BAD_DATA":
                    continue
                with self._lock:
                    self.seen += 1
                    if self.keep is None or m.get_type() in self.keep:
                        self.messages.append((at, m))

    def of(self, msg_type: str) -> list[tuple[float, Any]]:
        with self._lock:
            return [(t, m) for t, m in self.messages if m.get_type() == msg_type]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()


def kill_leftovers(*procs: subprocess.Popen[Any] | None) -> None:
    """Teardown: kill and reap whichever of ``procs`` (ours, by their Popen) still runs."""
    for proc in procs:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()


def stop_process(proc: subprocess.Popen[str], *, within_s: float = 5.0, sig: int = signal.SIGINT) -> float:
    """Signal a child we started (whose output something else reads), wait up to ``within_s``, kill it
    if it is still there; returns how long it took to exit."""
    started = time.monotonic()
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        proc.wait(timeout=within_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    return time.monotonic() - started
