"""Soak: a long simulated flight with a random fault injected and recovered about every minute.

    .venv/bin/python -m benchmarks.soak [--vehicle-hours 1.0] [--speedup 5] [--seed N] [--fault-every-s 60]
                                        [--climb-rate-mps 0.5] [--ftc] [--kinds total|partial|all]
                                        [--out FILE] [--events FILE]

Speed-up: the SITL and the monitor each take about 6 % of a core per 1x. On a 2-core machine shared with
other work, 20x does not fit: the monitor falls behind, the kernel drops datagrams, the filter restarts
on the gap and the score is meaningless; 8x kept up once and fell behind once; 5x (the default, 12
minutes for the hour) keeps up. The report shows lost samples, kernel drops and restarts, so a run that
did not keep up says so.

The SITL (``python -m sim_bridge.cli``, a separate process) flies a generated scenario at ``--speedup``
and sends to 127.0.0.1; the monitor (:class:`~fdi_monitor.live.service.MonitorService`, in *this* process, so
its memory and its filter can be inspected) listens there (``udpin``). The flight is the bundled
hover-to-climb, but slower (hover, then a 0.5 m/s climb command from 2 s, ``--climb-rate-mps``), with
the Monte-Carlo's 5 % plant derivative scatter. Slower because the monitor's decoder refuses readings
more than 1e4 sigma from trim (``PLAUSIBLE_SIGMAS`` in :mod:`fdi_monitor.mavlink.sensor_map`: 3 km of
altitude): an hour at the bundled 2.5 m/s climbs 9 km and the air data goes stale after 20 minutes;
0.5 m/s ends 1.8 km up and still shows a dead climb-rate channel within 1-3 s.

One fault per period of ``--fault-every-s``: onset a few seconds into the period, lasting 15-25 s, then
recovered (``end_s``), so at least 30 s of nominal flight follow each fault. The faults are drawn
(seeded, as shuffled rounds over the list, so every kind comes up) from the failures README's
Monte-Carlo table documents as detected *and* identified in 100 % of runs: every sensor's ``no_signal``
and ``noisy``, the channel failures of the channels a hover-to-climb excites (not ``ay``, not ``tas``),
and ``floating`` collectives and longitudinal cyclics (not the flaperons nor the elevator, which hover
does not move). A dead accelerometer is documented as reported ``channel:az``; it counts as
declared (right target), its mode is recorded separately. ``--kinds partial`` draws the partial
failures instead (:func:`partial_kinds`: frozen sensors and channels, 10-sigma biases, stuck and
half-effective collectives, a stuck one documented as possibly named ``floating``), ``all`` both.

While it flies, a side task in the monitor's event loop samples every 2 s of vehicle time: this
process's resident memory (``VmRSS``), the SITL's, every model covariance of the IMM (relative asymmetry
``max|P - P'| / max|P|`` and the smallest eigenvalue; a Cholesky factorisation must succeed), the input
backlog (the service's queue and the kernel's socket buffer). Every sample the monitor
processes is counted per sensor (lost datagrams would show as missing samples: no counter sees them).

Scored:

* a fault is *declared* when a declaration on its target falls in ``[start, end + 1 s]``; delay to the
  first one; its mode is the first declared mode (and the one held at recovery);
* *cleared*: the first "cleared" event on the target after ``end_s``; time to clear from ``end_s``;
* *false declarations*: any declaration (stale included) on a target that is not faulted then, where a
  fault's target counts as faulted from ``start_s`` to ``end_s`` + 5 s (``clear_tolerance_s``). They
  are split into "between faults" (no fault active or clearing) and "on another target during a fault"
  (a mode change of a target already declared, cleared and re-declared at one instant, is not counted again);
* memory: RSS at the end of ``--warmup-s`` (120 s of vehicle time), at the end, and the growth (largest
  RSS after warm-up minus RSS at warm-up); Python objects tracked by the collector, by type, at warm-up
  and at the end (a per-message leak in a container shows there);
* keeping up: vehicle time processed when the SITL exits, samples processed against samples sent, the
  service's drop counters, the largest input backlog, CPU of this process.

Events emitted after the last sample (the service's wall-clock watchdog reporting every sensor stale
once the SITL has exited and gone silent) are listed but not scored.

Results go to stdout in Markdown and to ``benchmarks/results/soak.md`` (``--out``). Not run in CI; the
two-minute version is ``tests/test_soak.py``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import datetime
import gc
import json
import math
import os
import platform
import resource
import shlex
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fdi_monitor.mavlink.sensor_map import SensorMap
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.campaign import Campaign

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "soak.md"

#: Targets: RSS growth after warm-up (MB).
RSS_GROWTH_TARGET_MB = 10.0
#: Messages the SITL sends per second of vehicle time (HIGHRES_IMU 100, ACTUATOR_OUTPUT_STATUS 100,
#: ATTITUDE 25, GLOBAL_POSITION_INT 12.5, VFR_HUD 3, HEARTBEAT 1): converts a backlog into vehicle time.
MESSAGES_PER_VEHICLE_S = 241.5
_EPS = 1e-6


# --------------------------------------------------------------------------------------------------
# What is injected


@dataclass(frozen=True)
class FaultKind:
    """One injectable failure the monitor is documented to detect and identify."""

    target: str
    mode: str                 # scenario mode: no_signal | channel | noisy | floating | stuck | bias | loss
    channel: str | None = None
    #: the mode README documents the monitor reports, when it is not the injected one
    documented_label: str | None = None
    value: float | None = None  # mode bias: the offset
    scale: float | None = None  # mode loss: the remaining effectiveness

    @property
    def label(self) -> str:
        """The IMM's event mode for this failure (``channel:theta``, ``no_signal``, ``stuck:p``, ...)."""
        if self.mode == "channel" or (self.channel is not None and self.mode in ("stuck", "bias")):
            return f"{self.mode}:{self.channel}"
        return self.mode

    @property
    def expected_labels(self) -> tuple[str, ...]:
        return (self.label,) if self.documented_label is None else (self.label, self.documented_label)

    @property
    def name(self) -> str:
        return f"{self.target} {self.label}"


def _sensor_kinds(sensor: str, channels: Sequence[str], *, no_signal_as: str | None = None) -> list[FaultKind]:
    target = f"sensor:{sensor}"
    return [FaultKind(target, "no_signal", documented_label=no_signal_as),
            *(FaultKind(target, "channel", c) for c in channels), FaultKind(target, "noisy")]


#: README "Monte-Carlo over every single failure": the failures identified in 100 % of runs (IMM ident
#: 1.00), plus the dead accelerometer (detected in 100 %, reported as ``channel:az``). Left out, as
#: documented undetectable in a hover-to-climb: accel ``channel:ay``, air_data ``channel:tas``, floating
#: ``flap_L``, ``flap_R``, ``elev``.
FAULT_KINDS: tuple[FaultKind, ...] = (
    *_sensor_kinds("gyro", ("p", "q", "r")),
    *_sensor_kinds("accel", ("az",), no_signal_as="channel:az"),
    *_sensor_kinds("ahrs", ("phi", "theta", "psi")),
    *_sensor_kinds("gps", ("vn", "ve")),
    *_sensor_kinds("air_data", ("h", "hdot")),
    *(FaultKind(f"actuator:{a}", "floating") for a in ("coll_L", "coll_R", "lon_L", "lon_R")),
)


def partial_kinds(model: VehicleModel) -> tuple[FaultKind, ...]:
    """The partial failures ``benchmarks/results/partial_failures.md`` finds identified in 100 % of its
    Monte-Carlo runs (or detected, named as documented): every frozen sensor and channel; biases of 10
    sensor sigma of the whole gyro, AHRS, gps and air data and of each AHRS and air-data channel; stuck
    collectives (named ``floating`` when held near trim) and collectives at 0.5 effectiveness."""
    out: list[FaultKind] = []
    for sensor in model.sensors:
        target = f"sensor:{sensor.name}"
        out.append(FaultKind(target, "stuck"))
        out += [FaultKind(target, "stuck", c) for c in sensor.channels]
        if sensor.name != "accel":
            out.append(FaultKind(target, "bias", value=10.0 * float(np.max(sensor.sigma))))
        if sensor.name in ("ahrs", "air_data"):
            out += [FaultKind(target, "bias", c, value=10.0 * float(sensor.sigma[i]))
                    for i, c in enumerate(sensor.channels)]
    for a in ("coll_L", "coll_R"):
        out += [FaultKind(f"actuator:{a}", "stuck", documented_label="floating"),
                FaultKind(f"actuator:{a}", "loss", scale=0.5)]
    return tuple(out)


def fault_kinds(which: str, model: VehicleModel) -> tuple[FaultKind, ...]:
    """``total`` (the default set above), ``partial`` or ``all`` (both)."""
    if which == "total":
        return FAULT_KINDS
    if which == "partial":
        return partial_kinds(model)
    if which == "all":
        return FAULT_KINDS + partial_kinds(model)
    raise ValueError(f"kinds: expected total, partial or all, got {which!r}")


@dataclass(frozen=True)
class PlannedFault:
    index: int
    kind: FaultKind
    start_s: float
    end_s: float


@dataclass(frozen=True)
class SoakOptions:
    vehicle_s: float = 3600.0
    speedup: float = 5.0
    seed: int = 1
    fault_every_s: float = 60.0
    first_fault_s: float = 20.0        # start of the first period (the filter's warm-up is 2 s)
    onset_jitter_s: float = 5.0        # onset uniform in [period start, period start + jitter]
    fault_min_s: float = 15.0
    fault_max_s: float = 25.0
    min_gap_s: float = 30.0            # nominal flight guaranteed between a recovery and the next onset
    tail_s: float = 10.0               # nominal flight after the last recovery
    warmup_s: float = 120.0            # RSS baseline taken at this vehicle time
    sample_every_s: float = 2.0        # vehicle seconds between samples of RSS and covariances
    detect_tolerance_s: float = 1.0    # a declaration up to this long after end_s still counts
    clear_tolerance_s: float = 5.0     # the target counts as faulted this long after end_s
    derivative_scatter: float = 0.05
    climb_rate_mps: float = 0.5       # see the module docstring: the decoder refuses h beyond 3 km of trim
    ftc: bool = False
    drain_timeout_s: float = 30.0      # wall time the monitor gets to finish its backlog after the SITL exits
    kinds: str = "total"               # which failures: total | partial | all (fault_kinds)

    def check(self) -> None:
        need = self.onset_jitter_s + self.fault_max_s + self.min_gap_s
        if self.fault_every_s + _EPS < need:
            raise ValueError(f"--fault-every-s {self.fault_every_s:g} is too short: onset jitter + longest fault + "
                             f"nominal gap need {need:g} s")
        if not (0 < self.fault_min_s <= self.fault_max_s):
            raise ValueError("expected 0 < fault_min_s <= fault_max_s")
        if self.clear_tolerance_s > self.min_gap_s or self.clear_tolerance_s > self.tail_s:
            raise ValueError("clear_tolerance_s must not exceed the nominal gap or the tail")
        if not self.speedup > 0 or not self.vehicle_s > 0:
            raise ValueError("expected speedup > 0 and vehicle_s > 0")


def plan_faults(opts: SoakOptions, kinds: Sequence[FaultKind] = FAULT_KINDS) -> list[PlannedFault]:
    """One fault per period; kinds drawn as shuffled rounds over ``kinds`` (seeded)."""
    rng = np.random.default_rng([opts.seed, 6_004])
    out: list[PlannedFault] = []
    order: list[int] = []
    period = opts.first_fault_s
    while True:
        start = period + float(rng.uniform(0.0, opts.onset_jitter_s))
        end = start + float(rng.uniform(opts.fault_min_s, opts.fault_max_s))
        start, end = round(start, 2), round(end, 2)
        if end > opts.vehicle_s - opts.tail_s + _EPS:
            break
        if not order:
            order = [int(i) for i in rng.permutation(len(kinds))]
        out.append(PlannedFault(len(out), kinds[order.pop()], start, end))
        period += opts.fault_every_s
    return out


def _documented_kinds(outcomes: Sequence[Any]) -> str:
    """``accel no_signal -> channel:az``, ... for the faults whose documented mode differs."""
    seen = dict.fromkeys(f"{o.fault.kind.target.split(':')[1]} {o.fault.kind.label} -> {o.fault.kind.documented_label}"
                         for o in outcomes)
    return ", ".join(seen)


def scenario_toml(opts: SoakOptions, faults: Sequence[PlannedFault]) -> str:
    lines = [
        "# Generated by benchmarks/soak.py",
        f'name = "soak-{opts.vehicle_s:g}s-seed{opts.seed}"',
        f"duration_s = {opts.vehicle_s!r}",
        f"seed = {opts.seed}",
        "[manoeuvre]",
        "climb_start_s = 2.0",
        f"climb_rate_mps = {opts.climb_rate_mps!r}",
        "[plant]",
        f"derivative_scatter = {opts.derivative_scatter!r}",
    ]
    for f in faults:
        lines += ["[[faults]]", f'target = "{f.kind.target}"', f'mode = "{f.kind.mode}"']
        if f.kind.channel is not None:
            lines.append(f'channel = "{f.kind.channel}"')
        if f.kind.mode == "noisy":
            lines.append("scale = 10.0")
        if f.kind.value is not None:
            lines.append(f"value = {f.kind.value!r}")
        if f.kind.scale is not None:
            lines.append(f"scale = {f.kind.scale!r}")
        lines += [f"start_s = {f.start_s!r}", f"end_s = {f.end_s!r}"]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------------
# Flying it


@dataclass(frozen=True)
class Ev:
    t_s: float
    action: str
    target: str
    mode: str
    probability: float


class _Series:
    """``(vehicle t, kB)`` pairs in storage allocated up front, so that sampling the memory does not
    itself grow it (Python lists of tuples would add ~0.3 MB per hour)."""

    def __init__(self, capacity: int) -> None:
        self._a = np.zeros((max(capacity, 1), 2))
        self.n = 0
        self.overflow = 0

    def append(self, t_s: float, kb: int) -> None:
        if self.n < len(self._a):
            self._a[self.n] = (t_s, kb)
            self.n += 1
        else:
            self.overflow += 1

    def items(self) -> list[tuple[float, int]]:
        return [(float(t), int(v)) for t, v in self._a[: self.n]]


@dataclass
class Probe:
    """What the side task saw, over the run."""

    rss: _Series = field(default_factory=lambda: _Series(0))        # (vehicle t, kB) of this process
    sitl_rss: _Series = field(default_factory=lambda: _Series(0))   # (vehicle t, kB) of the SITL
    rss_warm_kb: int | None = None
    sitl_rss_warm_kb: int | None = None
    worst_asym: float = 0.0           # max over samples and models of max|P - P'| / max|P|
    min_eig: float = math.inf         # smallest eigenvalue of any model covariance
    min_eig_rel: float = math.inf     # smallest eigenvalue / largest eigenvalue of the same model
    cholesky_failures: int = 0
    nonfinite: int = 0
    checks: int = 0
    models: int = 0                   # how many covariances each check saw
    max_backlog: int = 0              # messages in the service's input queue
    max_rx_queue: int = 0             # bytes waiting in the monitor's UDP socket (kernel)
    kernel_drops: int = 0             # datagrams the kernel dropped on that socket (receive buffer full)
    truesize: int = 0                 # bytes a ~1 kB loopback datagram occupies in a receive queue
    gc_warm: Counter[str] = field(default_factory=Counter)
    gc_end: Counter[str] = field(default_factory=Counter)
    sizes_warm: dict[str, int] = field(default_factory=dict)
    sizes_end: dict[str, int] = field(default_factory=dict)


@dataclass
class RawRun:
    opts: SoakOptions
    faults: list[PlannedFault]
    events: list[Ev]
    after_flight: list[Ev]          # emitted after the last sample (the wall-clock watchdog's stale reports)
    probe: Probe
    samples: Counter[str]
    expected_samples: dict[str, int]
    t_at_sitl_exit_s: float
    t_end_s: float
    backlog_at_exit: int
    drain_wall_s: float
    sitl_wall_s: float
    sitl_rc: int | None
    sitl_cpu_s: float
    monitor_cpu_s: float
    drops: int
    counters: dict[str, int]
    decoder_counters: dict[str, int]
    link_counters: dict[str, int]
    restarts: int
    active_at_end: list[tuple[str, str]]
    sitl_out: str


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rss_kb(pid: int | str = "self") -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def _udp_socket_stats(port: int) -> tuple[int, int] | None:
    """``(rx_queue bytes, drops)`` of the UDP socket bound to 127.0.0.1:``port``, from /proc/net/udp."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        f = line.split()
        if len(f) >= 13 and f[1] == f"0100007F:{port:04X}":
            return int(f[4].split(":")[1], 16), int(f[12])
    return None


def _datagram_truesize(size: int = 1000, n: int = 8) -> int:
    """What one ``size``-byte datagram adds to a loopback socket's rx_queue (skb overhead included)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        rx.bind(("127.0.0.1", 0))
        port = int(rx.getsockname()[1])
        for _ in range(n):
            tx.sendto(b"\0" * size, ("127.0.0.1", port))
        for _ in range(100):
            stats = _udp_socket_stats(port)
            if stats is not None and stats[0] > 0:
                return stats[0] // n
            time.sleep(0.001)
    return 0


def _gc_census() -> Counter[str]:
    counts: Counter[str] = Counter(type(o).__qualname__ for o in gc.get_objects())
    return counts


def _container_sizes(service: Any) -> dict[str, int]:
    """Lengths of the service's, link's and pipeline's growable containers (per-event ones included)."""
    return dict(service.sizes())


def _check_covariances(P: np.ndarray, probe: Probe) -> None:
    probe.checks += 1
    probe.models = len(P)
    if not np.all(np.isfinite(P)):
        probe.nonfinite += 1
        return
    scale = np.max(np.abs(P), axis=(1, 2))
    asym = np.max(np.abs(P - np.swapaxes(P, 1, 2)), axis=(1, 2)) / np.where(scale > 0, scale, 1.0)
    probe.worst_asym = max(probe.worst_asym, float(asym.max()))
    eig = np.linalg.eigvalsh(0.5 * (P + np.swapaxes(P, 1, 2)))
    probe.min_eig = min(probe.min_eig, float(eig[:, 0].min()))
    probe.min_eig_rel = min(probe.min_eig_rel, float((eig[:, 0] / eig[:, -1]).min()))
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        probe.cholesky_failures += 1


def prepare_flight(opts: SoakOptions, faults: Sequence[PlannedFault],
                   workdir: Path) -> tuple[VehicleModel, MonitorConfig, SensorMap, Path]:
    """The bundled Eagle-Eye, its monitor configuration and sensor map, and the soak's scenario written to
    ``workdir/soak.toml``."""
    from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, load_monitor_config, load_sensor_map, load_vehicle

    model = load_vehicle(DEFAULT_VEHICLE)
    config = load_monitor_config(DEFAULT_MONITOR, n_states=model.n_states, sensors=[s.name for s in model.sensors])
    scenario = workdir / "soak.toml"
    scenario.write_text(scenario_toml(opts, faults))
    return model, config, load_sensor_map(DEFAULT_MONITOR, model), scenario


async def wait_ready(ready: asyncio.Event, task: asyncio.Task[Any], timeout_s: float) -> None:
    """Wait until the monitor has opened its link (``ready``); its task ending first raises its error,
    the timeout a RuntimeError."""
    waiter = asyncio.create_task(ready.wait())
    await asyncio.wait({task, waiter}, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
    if not ready.is_set():
        waiter.cancel()
        if task.done():
            await task
        raise RuntimeError(f"the monitor did not open its link within {timeout_s:g} s")


async def stop_flight(stop: Callable[[], None], task: asyncio.Task[Any], sitl: subprocess.Popen[bytes] | None,
                      timeout_s: float) -> None:
    """End a soak's flight: stop the monitor and wait up to ``timeout_s`` for its task (then cancel it),
    and end the SITL process (terminate, then kill after 5 s)."""
    stop()
    try:
        await asyncio.wait_for(task, timeout_s)
    except TimeoutError:
        task.cancel()
    if sitl is not None and sitl.poll() is None:
        sitl.terminate()
        try:
            sitl.wait(5.0)
        except subprocess.TimeoutExpired:
            sitl.kill()
            sitl.wait()


def expected_samples(model: VehicleModel, vehicle_s: float) -> dict[str, int]:
    """Samples each sensor sends in ``vehicle_s`` of flight (the first at t = 0)."""
    return {s.name: math.floor(vehicle_s * s.rate_hz + 1e-6) + 1 for s in model.sensors}


async def _fly(opts: SoakOptions, faults: list[PlannedFault], workdir: Path) -> RawRun:
    from fdi_monitor.fdi.decision import Event
    from fdi_monitor.fdi.samples import Sample
    from fdi_monitor.live.service import MonitorService, ServiceOptions
    from fdi_monitor.model.scenario import Manoeuvre

    model, config, sensor_map, scenario = prepare_flight(opts, faults, workdir)
    port = _free_udp_port()
    events: list[Ev] = []
    emitted_wall: list[float] = []
    samples: Counter[str] = Counter()
    last_sample_wall = [0.0]

    def on_event(e: Event) -> None:
        events.append(Ev(e.t_s, e.action, e.target, e.mode, e.probability))
        emitted_wall.append(time.monotonic())

    def on_sample(s: Sample) -> None:
        samples[s.sensor] += 1
        last_sample_wall[0] = time.monotonic()

    service = MonitorService(
        model, config, sensor_map,
        ServiceOptions(link=f"udpin:127.0.0.1:{port}", ftc=opts.ftc,
                       manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=opts.climb_rate_mps) if opts.ftc else None,
                       status_period_s=3600.0),
        on_event=on_event, on_sample=on_sample,
    )
    task = asyncio.create_task(service.run(), name="monitor")
    capacity = math.ceil(opts.vehicle_s / opts.sample_every_s) + 16
    probe = Probe(truesize=_datagram_truesize(), rss=_Series(capacity), sitl_rss=_Series(capacity))
    sitl: subprocess.Popen[bytes] | None = None
    sitl_log = workdir / "sitl.log"
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    try:
        await wait_ready(service.ready, task, 10.0)
        with sitl_log.open("wb") as log:
            sitl = subprocess.Popen(
                [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--speedup", f"{opts.speedup:g}",
                 "--out", f"udpout:127.0.0.1:{port}"],
                cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            )
        wall0 = time.monotonic()
        cpu0 = time.process_time()
        period_wall = opts.sample_every_s / opts.speedup
        next_sample_t = 0.0
        while sitl.poll() is None:
            await asyncio.sleep(min(period_wall, 0.25))
            if task.done():
                break
            pipe = service.pipeline
            probe.max_backlog = max(probe.max_backlog, service.backlog)
            sock = _udp_socket_stats(port)
            if sock is not None:
                probe.max_rx_queue = max(probe.max_rx_queue, sock[0])
                probe.kernel_drops = sock[1]
            if pipe.t_s < next_sample_t:
                continue
            next_sample_t = pipe.t_s + opts.sample_every_s
            _check_covariances(pipe.imm.P, probe)
            warm = probe.rss_warm_kb is None and pipe.t_s >= opts.warmup_s
            if warm:  # the census first: what its own allocations leave behind belongs to the baseline
                probe.sizes_warm = _container_sizes(service)
                probe.gc_warm = _gc_census()
            rss, sitl_rss = _rss_kb(), _rss_kb(sitl.pid)
            probe.rss.append(pipe.t_s, rss)
            probe.sitl_rss.append(pipe.t_s, sitl_rss)
            if warm:
                probe.rss_warm_kb, probe.sitl_rss_warm_kb = rss, sitl_rss
        sitl_wall = time.monotonic() - wall0
        sitl_rc = sitl.wait()
        t_exit = service.pipeline.t_s
        backlog_exit = service.backlog
        sock = _udp_socket_stats(port)
        if sock is not None:
            probe.kernel_drops = sock[1]
        drain0 = time.monotonic()
        last_t, still_since = service.pipeline.t_s, time.monotonic()
        while time.monotonic() - drain0 < opts.drain_timeout_s and not task.done():
            await asyncio.sleep(0.05)
            t_now = service.pipeline.t_s
            if t_now != last_t:
                last_t, still_since = t_now, time.monotonic()
            idle = not service.backlog and (_udp_socket_stats(port) or (0, 0))[0] == 0
            if idle and (t_now >= opts.vehicle_s - 0.05 or time.monotonic() - still_since > 1.0):
                break
        drain_wall = time.monotonic() - drain0
        monitor_cpu = time.process_time() - cpu0
        _check_covariances(service.pipeline.imm.P, probe)
        probe.rss.append(service.pipeline.t_s, _rss_kb())
        probe.sizes_end = _container_sizes(service)
        probe.gc_end = _gc_census()
        active = service.pipeline.active_failures()
        drops = service.total_drops()
        counters = dict(service.counters)
        decoder_counters = dict(service.decoder.counters)
        link = service.link
        link_counters = dict(link.counters) if link is not None else {}
        t_end = service.pipeline.t_s
        restarts = service.pipeline.restarts
    finally:
        await stop_flight(service.stop, task, sitl, 10.0)
    children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    sitl_cpu = (children1.ru_utime + children1.ru_stime) - (children0.ru_utime + children0.ru_stime)
    expected = expected_samples(model, opts.vehicle_s)
    # Events emitted after the last sample was processed are not the flight's: the service's wall-clock
    # watchdog reports every sensor stale once the SITL has exited (as it should for a silent vehicle).
    n_flight = sum(1 for w in emitted_wall if w <= last_sample_wall[0] + 0.1)
    after = events[n_flight:]
    active = [a for a in active if not any(e.target == a[0] and e.mode == a[1] for e in after)]
    return RawRun(
        opts=opts, faults=faults, events=events[:n_flight], after_flight=after, probe=probe, samples=samples,
        expected_samples=expected,
        t_at_sitl_exit_s=t_exit, t_end_s=t_end, backlog_at_exit=backlog_exit, drain_wall_s=drain_wall,
        sitl_wall_s=sitl_wall, sitl_rc=sitl_rc, sitl_cpu_s=sitl_cpu, monitor_cpu_s=monitor_cpu, drops=drops,
        counters=counters, decoder_counters=decoder_counters, link_counters=link_counters, restarts=restarts,
        active_at_end=active, sitl_out=sitl_log.read_text(errors="replace"),
    )


# --------------------------------------------------------------------------------------------------
# Scoring


@dataclass(frozen=True)
class FaultOutcome:
    fault: PlannedFault
    declared_t_s: float | None
    first_mode: str | None
    held_mode: str | None          # the mode declared at end_s (None: not declared then)
    cleared_t_s: float | None
    cleared_early: int             # clears on the target inside the fault (mode switches excluded)
    mode_changes: int = 0          # mode switches on the target (cleared + declared at one instant) in its window

    @property
    def declared(self) -> bool:
        return self.declared_t_s is not None

    @property
    def delay_s(self) -> float | None:
        return None if self.declared_t_s is None else self.declared_t_s - self.fault.start_s

    @property
    def mode_as_injected(self) -> bool:
        return self.fault.kind.label in (self.first_mode, self.held_mode)

    @property
    def mode_as_documented(self) -> bool:
        return any(m in self.fault.kind.expected_labels for m in (self.first_mode, self.held_mode))

    @property
    def clear_s(self) -> float | None:
        return None if self.cleared_t_s is None else self.cleared_t_s - self.fault.end_s


@dataclass
class Score:
    outcomes: list[FaultOutcome]
    false_between: list[Ev]
    false_other_target: list[Ev]

    @property
    def false_declarations(self) -> list[Ev]:
        return sorted(self.false_between + self.false_other_target, key=lambda e: e.t_s)


def score(faults: Sequence[PlannedFault], events: Sequence[Ev], opts: SoakOptions) -> Score:
    events = [e for e in events if e.action != "held"]  # advisories (decision.held_events), not declarations
    declared = [e for e in events if e.action == "declared"]
    cleared = [e for e in events if e.action == "cleared"]

    def is_switch(e: Ev) -> bool:  # a mode change: cleared and declared on the target at the same instant
        other = declared if e.action == "cleared" else cleared
        return any(o.target == e.target and abs(o.t_s - e.t_s) < _EPS for o in other)

    outcomes = []
    for f in faults:
        lo, hi = f.start_s - _EPS, f.end_s + opts.detect_tolerance_s
        mine = [d for d in declared if d.target == f.kind.target and lo <= d.t_s <= hi]
        first = mine[0] if mine else None
        held_mode = None
        for e in events:
            if e.target != f.kind.target or e.t_s > f.end_s + _EPS or e.t_s < lo:
                continue
            held_mode = e.mode if e.action == "declared" else None
        clear = None
        if first is not None:
            after = max(first.t_s, f.end_s) - _EPS
            clear = next((c for c in cleared if c.target == f.kind.target and c.t_s >= after and not is_switch(c)),
                         None)
        early = sum(1 for c in cleared if c.target == f.kind.target and first is not None
                    and first.t_s <= c.t_s < f.end_s and not is_switch(c))
        switches = sum(1 for d in declared if d.target == f.kind.target
                       and lo <= d.t_s < f.end_s + opts.clear_tolerance_s and is_switch(d))
        outcomes.append(FaultOutcome(f, None if first is None else first.t_s, None if first is None else first.mode,
                                     held_mode, None if clear is None else clear.t_s, early, switches))
    false_between, false_other = [], []
    for d in declared:
        if is_switch(d):
            continue  # a mode change of a target already declared: the same episode, counted once
        windows = [(f.start_s - _EPS, f.end_s + opts.clear_tolerance_s) for f in faults]
        own = any(f.kind.target == d.target and a <= d.t_s < b for f, (a, b) in zip(faults, windows, strict=True))
        if own:
            continue
        if any(a <= d.t_s < b for a, b in windows):
            false_other.append(d)
        else:
            false_between.append(d)
    return Score(outcomes, false_between, false_other)


# --------------------------------------------------------------------------------------------------
# Report


@dataclass
class SoakResult:
    raw: RawRun
    score: Score
    wall_s: float

    # the figures the test asserts on
    @property
    def rss_growth_mb(self) -> float:
        p = self.raw.probe
        if p.rss_warm_kb is None:
            return math.nan
        after = [r for t, r in p.rss.items() if t >= self.raw.opts.warmup_s]
        return (max(after) - p.rss_warm_kb) / 1024.0

    @property
    def all_declared(self) -> bool:
        return all(o.declared for o in self.score.outcomes)

    @property
    def covariances_spd(self) -> bool:
        p = self.raw.probe
        return p.checks > 0 and p.cholesky_failures == 0 and p.nonfinite == 0 and p.min_eig > 0.0

    @property
    def max_lag_s(self) -> float | None:
        """Largest backlog as vehicle time: the kernel socket's bytes over the bytes one datagram takes
        there (measured at start) and the datagrams per vehicle second, plus the service queue."""
        r, p = self.raw, self.raw.probe
        datagrams = r.link_counters.get("rx_datagrams", 0)
        if not p.truesize or not datagrams or r.t_end_s <= 0:
            return None
        per_s = datagrams / r.t_end_s
        return p.max_rx_queue / p.truesize / per_s + p.max_backlog / MESSAGES_PER_VEHICLE_S

    @property
    def samples_lost(self) -> int:
        r = self.raw
        return sum(max(0, n - r.samples.get(s, 0)) for s, n in r.expected_samples.items())


def _fmt(x: float | None, unit: str = "s", digits: int = 2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f} {unit}".rstrip()


def _ev(e: Ev) -> str:
    return f"{e.t_s:.2f} s {e.target} {e.mode}"


def _mode_changes(outcomes: Sequence[FaultOutcome]) -> str:
    total = sum(o.mode_changes for o in outcomes)
    if not total:
        return "0"
    by_kind: Counter[str] = Counter()
    faults_of: Counter[str] = Counter()
    for o in outcomes:
        if o.mode_changes:
            by_kind[o.fault.kind.name] += o.mode_changes
            faults_of[o.fault.kind.name] += 1
    worst = ", ".join(f"{k} {v} in {faults_of[k]} faults" for k, v in by_kind.most_common(3))
    return f"{total} in {sum(faults_of.values())} faults ({worst})"


def outcome_lines(outcomes: Sequence[tuple[str, FaultOutcome]]) -> list[str]:
    """The report's lines on the faults missed and those declared with another mode; each outcome comes
    with the name of the flight it was in (``seed 3``, ``2`` for a fleet's vehicle)."""
    out: list[str] = []
    missed = [(k, x) for k, x in outcomes if not x.declared]
    misnamed = [(k, x) for k, x in outcomes if x.declared and not x.mode_as_documented]
    if missed:
        out += ["Missed (no declaration on the target in its window): " + "; ".join(
            f"{k}: #{x.fault.index} {x.fault.kind.name} at {x.fault.start_s:.2f} s" for k, x in missed) + ".", ""]
    if misnamed:
        out += ["Declared with another mode (first mode): " + "; ".join(
            f"{k}: #{x.fault.index} {x.fault.kind.name} as {x.first_mode}" for k, x in misnamed) + ".", ""]
    return out


def _context(e: Ev, faults: Sequence[PlannedFault]) -> str:
    """Where a declaration fell relative to the injected faults."""
    for f in faults:
        if f.start_s <= e.t_s < f.end_s:
            return f"during #{f.index} {f.kind.name}"
    before = [f for f in faults if f.end_s <= e.t_s]
    if not before:
        return "before the first fault"
    last = before[-1]
    return f"{e.t_s - last.end_s:.2f} s after #{last.index} {last.kind.name} ended"


def _spread(series: Sequence[tuple[float, int]], n: int) -> list[tuple[float, int]]:
    """About ``n`` evenly spaced points of ``series`` (first and last included)."""
    if len(series) <= n:
        return list(series)
    idx = sorted({round(i * (len(series) - 1) / (n - 1)) for i in range(n)})
    return [series[i] for i in idx]


def report(res: SoakResult, command: str) -> str:
    r, s, p, o = res.raw, res.score, res.raw.probe, res.raw.opts
    n = len(s.outcomes)
    declared = [x for x in s.outcomes if x.declared]
    delays = [x.delay_s for x in declared if x.delay_s is not None]
    clears = [x.clear_s for x in s.outcomes if x.clear_s is not None]
    documented = [x for x in s.outcomes if x.fault.kind.documented_label is not None]
    mode_injected = sum(x.mode_as_injected for x in s.outcomes)
    mode_documented = sum(x.mode_as_documented for x in s.outcomes)
    not_cleared = [x for x in declared if x.cleared_t_s is None]
    early = sum(x.cleared_early for x in s.outcomes)
    sent = sum(r.expected_samples.values())
    got = sum(r.samples.values())
    mb = 1 / 1024.0
    rss_warm = None if p.rss_warm_kb is None else p.rss_warm_kb * mb
    rss_series = p.rss.items()
    rss_end = rss_series[-1][1] * mb if rss_series else None
    sitl_after = [v for t, v in p.sitl_rss.items() if t >= o.warmup_s]
    sitl_growth = (max(sitl_after) - p.sitl_rss_warm_kb) * mb if sitl_after and p.sitl_rss_warm_kb else None
    hours = o.vehicle_s / 3600.0
    ok = "" if res.all_declared else " (**missed**)"
    rows = [
        ("vehicle time flown (SITL)", f"{o.vehicle_s:g} s ({hours:.2f} h) in {r.sitl_wall_s:.0f} s wall: "
         f"{o.vehicle_s / r.sitl_wall_s:.1f}x (asked {o.speedup:g}x)", ""),
        ("faults injected and recovered", f"{n} ({len({x.fault.kind for x in s.outcomes})} kinds)", ""),
        ("faults declared (right target) in their window", f"{len(declared)} / {n}{ok}", "all"),
        ("  mode as injected", f"{mode_injected} / {n}" + (
            f" (named as documented instead: {sum(x.mode_as_documented and not x.mode_as_injected for x in documented)}"
            f" of {len(documented)}: {_documented_kinds(documented)})" if documented else ""), ""),
        ("  mode as injected or as documented", f"{mode_documented} / {n}", ""),
        ("  declaration delay median / max", f"{_fmt(statistics.median(delays) if delays else None)} / "
         f"{_fmt(max(delays) if delays else None)}", ""),
        ("cleared after recovery", f"{len(declared) - len(not_cleared)} / {len(declared)}", "all"),
        ("  time to clear median / max", f"{_fmt(statistics.median(clears) if clears else None)} / "
         f"{_fmt(max(clears) if clears else None)}", ""),
        ("  cleared before the fault ended (flapping)", f"{early}", "0"),
        ("  mode changes while declared (cleared + re-declared at one instant)", _mode_changes(s.outcomes), ""),
        ("false declarations between faults", f"{len(s.false_between)}", "0"),
        ("declarations on another target during a fault", f"{len(s.false_other_target)}", "0"),
        ("held events (decision.held_events: seen, not declared)",
         f"{sum(e.action == 'held' for e in r.events)}", ""),
        ("declared at the end of the flight", f"{len(r.active_at_end)}", "0"),
        ("RSS of the monitor process at warm-up / end", f"{_fmt(rss_warm, 'MB', 1)} / {_fmt(rss_end, 'MB', 1)} "
         f"(warm-up = {o.warmup_s:g} s vehicle time)", ""),
        ("RSS growth after warm-up (max - at warm-up)", f"**{_fmt(res.rss_growth_mb, 'MB', 2)}**",
         f"<= {RSS_GROWTH_TARGET_MB:g} MB"),
        ("  the SITL process's RSS growth", _fmt(sitl_growth, "MB", 2), ""),
        (f"covariance checks (all {p.models} models each)", f"{p.checks} (every {o.sample_every_s:g} s vehicle time)",
         ""),
        ("  worst relative asymmetry max abs(P - P')/max abs(P)", f"{p.worst_asym:.1e}", "symmetric"),
        ("  smallest eigenvalue (smallest / largest of one model)",
         f"{p.min_eig:.2e} ({p.min_eig_rel:.1e}); Cholesky failures {p.cholesky_failures}, non-finite "
         f"{p.nonfinite}", "> 0"),
        ("monitor vehicle time when the SITL exited", f"{r.t_at_sitl_exit_s:.2f} s of {o.vehicle_s:g} s "
         f"(backlog {r.backlog_at_exit} messages; drained in {r.drain_wall_s:.2f} s)", ""),
        ("  largest input backlog: service queue / kernel socket (as vehicle time)",
         f"{p.max_backlog} messages / {p.max_rx_queue / 1024:.0f} KiB (~{_fmt(res.max_lag_s)})", ""),
        ("  datagrams dropped by the kernel (socket buffer full)", f"{p.kernel_drops}", "0"),
        ("  samples processed / sent", f"{got} / {sent} (lost {res.samples_lost})", "all"),
        ("  inputs dropped (service.total_drops())", f"{r.drops}", "0"),
        ("  filter restarts", f"{r.restarts}", "0"),
        ("CPU: monitor process / SITL process", f"{100 * r.monitor_cpu_s / r.sitl_wall_s:.0f} % / "
         f"{100 * r.sitl_cpu_s / max(r.sitl_wall_s, 1e-9):.0f} % of one core", ""),
    ]
    growth_types = (p.gc_end - p.gc_warm).most_common(5)
    sizes = ", ".join(f"{k} {p.sizes_warm.get(k, '?')} -> {v}" for k, v in p.sizes_end.items())
    when = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    out = [
        f"# Soak: {hours:.2f} h of simulated flight, a fault every {o.fault_every_s:g} s",
        "",
        f"`{command}` ({when}; {platform.node() or 'host'}: {os.cpu_count()} cores, Python "
        f"{platform.python_version()}; {res.wall_s:.0f} s wall in all). SITL (separate process) at "
        f"{o.speedup:g}x on 127.0.0.1, monitor in-process ({'with' if o.ftc else 'without'} MM-FTC; the SITL's "
        f"FCS flies{' only as fallback' if o.ftc else ''}), hover then a {o.climb_rate_mps:g} m/s climb from 2 s, "
        f"{100 * o.derivative_scatter:g} % plant derivative scatter, seed {o.seed}.",
        "",
        "| quantity | measured | target |",
        "|---|---|---|",
        *(f"| {a} | {b} | {c} |" for a, b, c in rows),
        "",
        "RSS of the monitor over vehicle time: " + ", ".join(
            f"{t:.0f} s {v * mb:.1f}" for t, v in _spread(rss_series, 11)) + " MB.",
        f"Python objects tracked by the collector: {sum(p.gc_warm.values())} at warm-up, "
        f"{sum(p.gc_end.values())} at the end; largest growth by type: "
        + (", ".join(f"{k} +{v}" for k, v in growth_types) or "none") + ".",
        f"Containers (warm-up -> end): {sizes}.",
        "",
    ]
    if s.false_declarations:
        out += ["False declarations: " + "; ".join(f"{_ev(e)} ({_context(e, r.faults)})" for e in s.false_declarations),
                ""]
    if r.after_flight:
        out += [f"After the SITL exited ({len(r.after_flight)} events, not scored): "
                + "; ".join(f"{e.action} {e.target} {e.mode}" for e in r.after_flight), ""]
    if r.active_at_end:
        out += [f"Still declared at the end: {r.active_at_end}", ""]
    extra = {k: v for k, v in r.counters.items() if v}
    if extra or r.drops:
        out += [f"Service counters: {extra}; decoder {r.decoder_counters}", ""]
    out += ["Per fault:", "", "| # | fault | window (s) | declared after | first mode / held at recovery | "
            "cleared after recovery | cleared during the fault | mode changes |", "|---|---|---|---|---|---|---|---|"]
    for x in s.outcomes:
        f = x.fault
        modes = "n/a" if x.first_mode is None else f"{x.first_mode} / {x.held_mode or '-'}"
        out.append(f"| {f.index} | {f.kind.name} | {f.start_s:.2f}-{f.end_s:.2f} | {_fmt(x.delay_s)} | {modes} | "
                   f"{_fmt(x.clear_s)} | {x.cleared_early or ''} | {x.mode_changes or ''} |")
    out.append("")
    return "\n".join(out)


# --------------------------------------------------------------------------------------------------
# Entry points


def run_soak(opts: SoakOptions) -> SoakResult:
    """Plan, fly and score one soak (blocking; runs its own event loop)."""
    from fdi_monitor.config import DEFAULT_VEHICLE, load_vehicle

    opts.check()
    faults = plan_faults(opts, fault_kinds(opts.kinds, load_vehicle(DEFAULT_VEHICLE)))
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="fdi-soak-") as tmp:
        raw = asyncio.run(_fly(opts, faults, Path(tmp)))
    return SoakResult(raw, score(faults, raw.events, opts), time.monotonic() - started)


def build_parser() -> argparse.ArgumentParser:
    d = SoakOptions()
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--vehicle-hours", type=float, default=d.vehicle_s / 3600.0, help="simulated flight (default 1)")
    p.add_argument("--speedup", type=float, default=d.speedup, help="SITL speed-up over real time (default 5)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--fault-every-s", type=float, default=d.fault_every_s, help="one fault per period (default 60)")
    p.add_argument("--fault-s", type=float, nargs=2, default=(d.fault_min_s, d.fault_max_s), metavar=("MIN", "MAX"),
                   help="fault length, uniform (default 15 25)")
    p.add_argument("--first-fault-s", type=float, default=d.first_fault_s)
    p.add_argument("--min-gap-s", type=float, default=d.min_gap_s, help="nominal flight between faults (default 30)")
    p.add_argument("--warmup-s", type=float, default=d.warmup_s, help="RSS baseline at this vehicle time (default 120)")
    p.add_argument("--scatter", type=float, default=d.derivative_scatter, help="plant derivative scatter (0.05)")
    p.add_argument("--climb-rate-mps", type=float, default=d.climb_rate_mps,
                   help="climb-rate command from 2 s (default 0.5: stays within the decoder's 3 km altitude gate)")
    p.add_argument("--ftc", action="store_true", help="run the MM-FTC too (it then flies the vehicle)")
    p.add_argument("--kinds", choices=("total", "partial", "all"), default=d.kinds,
                   help="the failures drawn: total (default), partial (frozen, biased, stuck, weakened) or all")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="Markdown results file ('-': none)")
    p.add_argument("--events", type=Path, help="also write the monitor's events (JSON lines) to this file")
    p.add_argument("--seeds", help="several soaks, one task each (e.g. 1,2,3): on --scheduler or a local cluster")
    p.add_argument("--scheduler", metavar="ADDRESS", help="with --seeds: the Dask scheduler (default: a local "
                   "cluster of --jobs workers); each worker runs its own SITL process and monitor")
    p.add_argument("--jobs", type=int, default=1, help="with --seeds and no --scheduler: soaks at once (default 1)")
    return p


def run_campaign(opts: SoakOptions, seeds: list[int], *, scheduler: str | None, jobs: int) -> list[SoakResult]:
    """One soak per seed, one task each (fdi_monitor/runs/campaign.py), in the seeds' order. A soak is a
    live run on the wall clock: its scores are those of the run, not bit-identical between runs."""
    with Campaign(scheduler=scheduler, jobs=jobs) as campaign:
        print(f"soak: {len(seeds)} soaks on {campaign.description}", file=sys.stderr, flush=True)
        return campaign.map(run_soak, [dataclasses.replace(opts, seed=s) for s in seeds])


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    opts = SoakOptions(
        vehicle_s=args.vehicle_hours * 3600.0, speedup=args.speedup, seed=args.seed, fault_every_s=args.fault_every_s,
        fault_min_s=args.fault_s[0], fault_max_s=args.fault_s[1], first_fault_s=args.first_fault_s,
        min_gap_s=args.min_gap_s, warmup_s=args.warmup_s, derivative_scatter=args.scatter, ftc=args.ftc,
        climb_rate_mps=args.climb_rate_mps, kinds=args.kinds,
    )
    try:
        opts.check()
    except ValueError as exc:
        print(f"soak: {exc}", file=sys.stderr)
        return 2
    command = "python -m benchmarks.soak " + shlex.join(sys.argv[1:] if argv is None else argv)
    if args.seeds:
        try:
            seeds = [int(x) for x in args.seeds.split(",")]
        except ValueError:
            print(f"soak: --seeds: expected integers separated by commas, got {args.seeds!r}", file=sys.stderr)
            return 2
        results = run_campaign(opts, seeds, scheduler=args.scheduler, jobs=args.jobs)
        text = "\n\n".join(report(r, f"{command.strip()} (seed {r.raw.opts.seed})") for r in results)
        print(text)
        if str(args.out) != "-":
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(text)
        return 0 if all(r.all_declared and not r.score.false_declarations for r in results) else 1
    res = run_soak(opts)
    text = report(res, command.strip())
    print(text)
    if str(args.out) != "-":
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    if args.events is not None:
        args.events.write_text("".join(json.dumps(dataclasses.asdict(e)) + "\n" for e in res.raw.events))
    if res.raw.sitl_rc not in (0, None):
        print(f"soak: the SITL exited {res.raw.sitl_rc}:\n{res.raw.sitl_out}", file=sys.stderr)
    ok = (res.all_declared and not res.score.false_declarations and res.covariances_spd
          and res.rss_growth_mb <= RSS_GROWTH_TARGET_MB)
    return 0 if ok else 1


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        raise SystemExit(main())
