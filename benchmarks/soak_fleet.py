"""The soak on a fleet: many vehicle-hours on one machine, N vehicles flying at once.

    .venv/bin/python -m benchmarks.soak_fleet --vehicles 10 [--vehicle-hours-each 1.0] [--speedup 2]
                                              [--seed N] [--kinds total|partial|all] [--out FILE]

The single-vehicle soak (:mod:`benchmarks.soak`) takes two hours of wall time per ten vehicle-hours on
this machine; a fleet flies them at once. ``eagle-eye-sitl --vehicles N`` (a separate process) flies the
soak's generated scenario (:func:`benchmarks.soak.plan_faults`: a fault about every minute, drawn from
``--kinds``, recovered, then at least 30 s of nominal flight) on N vehicles, vehicle ``k`` with seed
``seed + k - 1`` (its own sensor noise, turbulence and 5 % plant derivative scatter); every vehicle
gets the same fault schedule. The monitor is a :class:`~fdi_monitor.live.fleet.FleetService` in this
process, on one UDP socket, one pipeline per vehicle.

Each vehicle is scored alone with the single soak's rules (:func:`benchmarks.soak.score`): a fault is
declared when a declaration on its target falls in its window; a declaration anywhere else (on another
target during a fault, or between faults) is false. Every 2 s of vehicle time a side task checks every
vehicle's model covariances (symmetric, positive definite) and this process's memory. Samples lost,
kernel drops and filter restarts are reported per vehicle: a run that did not keep up says so.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime
import math
import re
import resource
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from benchmarks.soak import (
    Ev,
    PlannedFault,
    Probe,
    Score,
    SoakOptions,
    _check_covariances,
    _context,
    _ev,
    _fmt,
    _rss_kb,
    _Series,
    _udp_socket_stats,
    expected_samples,
    fault_kinds,
    outcome_lines,
    plan_faults,
    prepare_flight,
    score,
    stop_flight,
    wait_ready,
)
from fdi_monitor.runs.demo import free_udp_port

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "soak_fleet.md"


@dataclass
class VehicleRun:
    """One vehicle's part of the fleet soak."""

    sysid: int
    events: list[Ev]
    after_flight: list[Ev]          # emitted after its last sample (the wall-clock watchdog's stale reports)
    samples: Counter[str]
    drops: int
    restarts: int
    t_end_s: float
    score: Score

    def samples_lost(self, expected: dict[str, int]) -> int:
        return sum(max(0, n - self.samples.get(s, 0)) for s, n in expected.items())


@dataclass
class FleetSoakResult:
    opts: SoakOptions
    faults: list[PlannedFault]
    vehicles: list[VehicleRun]
    probe: Probe
    expected_samples: dict[str, int]
    sitl_wall_s: float
    sitl_cpu_s: float
    monitor_cpu_s: float
    sitl_late_ticks: int | None
    link_drops: int
    sitl_rc: int | None
    sitl_out: str
    wall_s: float = 0.0

    @property
    def vehicle_hours(self) -> float:
        return len(self.vehicles) * self.opts.vehicle_s / 3600.0

    @property
    def false_declarations(self) -> list[tuple[int, Ev]]:
        return [(v.sysid, e) for v in self.vehicles for e in v.score.false_declarations]


async def _fly(opts: SoakOptions, n: int, faults: list[PlannedFault], workdir: Path) -> FleetSoakResult:
    from fdi_monitor.fdi.decision import Event
    from fdi_monitor.fdi.samples import Sample
    from fdi_monitor.live.fleet import FleetService
    from fdi_monitor.live.service import ServiceOptions
    from fdi_monitor.model.scenario import Manoeuvre

    model, config, sensor_map, scenario = prepare_flight(opts, faults, workdir)
    port = free_udp_port()
    sysids = tuple(range(1, n + 1))
    events: dict[int, list[tuple[Ev, float]]] = {k: [] for k in sysids}
    samples: dict[int, Counter[str]] = {k: Counter() for k in sysids}
    last_sample_wall = dict.fromkeys(sysids, 0.0)

    def on_event(k: int, e: Event) -> None:
        events[k].append((Ev(e.t_s, e.action, e.target, e.mode, e.probability), time.monotonic()))

    options = ServiceOptions(
        link=f"udpin:127.0.0.1:{port}", ftc=opts.ftc, status_period_s=3600.0,
        manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=opts.climb_rate_mps) if opts.ftc else None)
    fleet = FleetService(model, config, sensor_map, options, sysids, on_event=on_event)
    for k, service in fleet.vehicles.items():
        def on_sample(s: Sample, k: int = k) -> None:
            samples[k][s.sensor] += 1
            last_sample_wall[k] = time.monotonic()
        service.on_sample = on_sample
    task = asyncio.create_task(fleet.run(), name="fleet-monitor")
    capacity = math.ceil(opts.vehicle_s / opts.sample_every_s) + 16
    probe = Probe(rss=_Series(capacity))  # this process's RSS over vehicle time (the SITL's is not sampled)
    sitl: subprocess.Popen[bytes] | None = None
    sitl_log = workdir / "sitl.log"
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    first = fleet.vehicles[1]
    try:
        await wait_ready(fleet.ready, task, 10.0 + n)
        with sitl_log.open("wb") as log:
            sitl = subprocess.Popen(
                [sys.executable, "-m", "sim_bridge.cli", "--scenario", str(scenario), "--vehicles", str(n),
                 "--speedup", f"{opts.speedup:g}", "--out", f"udpout:127.0.0.1:{port}"],
                cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            )
        wall0, cpu0 = time.monotonic(), time.process_time()
        next_sample_t = 0.0
        while sitl.poll() is None:
            await asyncio.sleep(min(opts.sample_every_s / opts.speedup, 0.25))
            if task.done():
                break
            sock = _udp_socket_stats(port)
            if sock is not None:
                probe.max_rx_queue = max(probe.max_rx_queue, sock[0])
                probe.kernel_drops = sock[1]
            probe.max_backlog = max(probe.max_backlog, max(v.backlog for v in fleet.vehicles.values()))
            if first.pipeline.t_s < next_sample_t:
                continue
            next_sample_t = first.pipeline.t_s + opts.sample_every_s
            for v in fleet.vehicles.values():
                _check_covariances(v.pipeline.imm.P, probe)
            rss = _rss_kb()
            probe.rss.append(first.pipeline.t_s, rss)
            if probe.rss_warm_kb is None and first.pipeline.t_s >= opts.warmup_s:
                probe.rss_warm_kb = rss
        sitl_wall = time.monotonic() - wall0
        if task.done() and sitl.poll() is None:  # the monitor stopped (a signal, an error): so does the flight
            sitl.terminate()
        sitl_rc = sitl.wait()
        drain0 = time.monotonic()
        while time.monotonic() - drain0 < opts.drain_timeout_s and not task.done():
            await asyncio.sleep(0.05)
            idle = not any(v.backlog for v in fleet.vehicles.values()) and (_udp_socket_stats(port) or (0, 0))[0] == 0
            done = all(v.pipeline.t_s >= opts.vehicle_s - 0.05 for v in fleet.vehicles.values())
            if idle and (done or time.monotonic() - max(last_sample_wall.values()) > 1.0):
                break
        monitor_cpu = time.process_time() - cpu0
        for v in fleet.vehicles.values():
            _check_covariances(v.pipeline.imm.P, probe)
        probe.rss.append(first.pipeline.t_s, _rss_kb())
        runs = []
        for k, v in fleet.vehicles.items():
            # events emitted after the vehicle's last sample are the wall-clock watchdog's, once the SITL
            # has gone silent: listed, not scored (as in the single soak)
            flight = [e for e, at in events[k] if at <= last_sample_wall[k] + 0.1]
            after = [e for e, at in events[k] if at > last_sample_wall[k] + 0.1]
            runs.append(VehicleRun(k, flight, after, samples[k], v.total_drops(), v.pipeline.restarts,
                                   v.pipeline.t_s, score(faults, flight, opts)))
        link_drops = fleet.total_drops() - sum(r.drops for r in runs)
    finally:
        await stop_flight(fleet.stop, task, sitl, 10.0 + n)
    children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    sitl_out = sitl_log.read_text(errors="replace")
    late = re.search(r"'late_ticks': (\d+)", sitl_out)
    expected = expected_samples(model, opts.vehicle_s)
    return FleetSoakResult(
        opts, faults, runs, probe, expected, sitl_wall,
        (children1.ru_utime + children1.ru_stime) - (children0.ru_utime + children0.ru_stime), monitor_cpu,
        int(late[1]) if late else None, link_drops, sitl_rc, sitl_out,
    )


def run_fleet_soak(opts: SoakOptions, n: int) -> FleetSoakResult:
    """Plan, fly and score a fleet soak (blocking; runs its own event loop)."""
    from fdi_monitor.config import DEFAULT_VEHICLE, load_vehicle

    opts.check()
    if not 1 <= n <= 250:
        raise ValueError(f"--vehicles: expected 1..250, got {n}")
    faults = plan_faults(opts, fault_kinds(opts.kinds, load_vehicle(DEFAULT_VEHICLE)))
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="fdi-soak-fleet-") as tmp:
        res = asyncio.run(_fly(opts, n, faults, Path(tmp)))
    res.wall_s = time.monotonic() - started
    return res


def _rows(res: FleetSoakResult) -> list[str]:
    lines = ["| vehicle (seed) | faults declared (right target) | mode as injected or documented | "
             "delay median / max | false between faults | on another target during a fault | samples lost | "
             "inputs dropped | restarts |",
             "|---|---|---|---|---|---|---|---|---|"]
    for v in res.vehicles:
        out = v.score.outcomes
        delays = [o.delay_s for o in out if o.delay_s is not None]
        lines.append(
            f"| {v.sysid} ({res.opts.seed + v.sysid - 1}) | {sum(o.declared for o in out)} / {len(out)} | "
            f"{sum(o.mode_as_documented for o in out)} / {len(out)} | "
            f"{_fmt(statistics.median(delays) if delays else None)} / {_fmt(max(delays) if delays else None)} | "
            f"{len(v.score.false_between)} | {len(v.score.false_other_target)} | "
            f"{v.samples_lost(res.expected_samples)} | {v.drops} | {v.restarts} |")
    return lines


def report(res: FleetSoakResult, command: str) -> str:
    o, p = res.opts, res.probe
    n = len(res.vehicles)
    faults_total = sum(len(v.score.outcomes) for v in res.vehicles)
    declared = sum(sum(x.declared for x in v.score.outcomes) for v in res.vehicles)
    moded = sum(sum(x.mode_as_documented for x in v.score.outcomes) for v in res.vehicles)
    false = res.false_declarations
    between = sum(len(v.score.false_between) for v in res.vehicles)
    lost = sum(v.samples_lost(res.expected_samples) for v in res.vehicles)
    warm = p.rss_warm_kb
    growth = None if warm is None else (max(r for t, r in p.rss.items() if t >= o.warmup_s) - warm) / 1024
    when = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    by_kind: Counter[str] = Counter()
    for _, e in false:
        by_kind[f"{e.target} {e.mode}"] += 1
    out = [
        f"# Fleet soak: {n} vehicles x {o.vehicle_s / 3600:.2f} h = {res.vehicle_hours:.1f} vehicle-hours",
        "",
        f"`{command}` ({when}; {res.wall_s:.0f} s wall in all). `eagle-eye-sitl --vehicles {n}` (separate process) "
        f"at {o.speedup:g}x on 127.0.0.1, the fleet monitor in-process; hover then a {o.climb_rate_mps:g} m/s climb "
        f"from 2 s, {100 * o.derivative_scatter:g} % plant derivative scatter, seeds {o.seed}..{o.seed + n - 1}, "
        f"faults `--kinds {o.kinds}` ({len(res.faults)} per vehicle, the same schedule on every vehicle).",
        "",
        "| quantity | measured | target |",
        "|---|---|---|",
        f"| vehicle time flown | {n} x {o.vehicle_s:g} s in {res.sitl_wall_s:.0f} s wall "
        f"({n * o.vehicle_s / max(res.sitl_wall_s, 1e-9):.1f} vehicle-s per s; SITL late ticks "
        f"{res.sitl_late_ticks}) | |",
        f"| faults declared on the right target | {declared} / {faults_total} | all |",
        f"|   mode as injected or as documented | {moded} / {faults_total} | |",
        f"| false declarations (all vehicles) | **{len(false)}** ({len(false) / res.vehicle_hours:.1f} per "
        f"vehicle-hour; {between} between faults, {len(false) - between} on another target during a fault) | 0 |",
        f"| covariance checks ({p.models} models each, every vehicle every {o.sample_every_s:g} s) | {p.checks}: "
        f"worst asymmetry {p.worst_asym:.1e}, smallest eigenvalue {p.min_eig:.2e}, Cholesky failures "
        f"{p.cholesky_failures}, non-finite {p.nonfinite} | SPD |",
        f"| monitor RSS growth after warm-up | {_fmt(growth, 'MB', 2)} | <= 10 MB |",
        f"| samples lost / kernel drops / link rejections | {lost} / {p.kernel_drops} / {res.link_drops} | 0 |",
        f"| CPU: monitor / SITL | {res.monitor_cpu_s / max(res.sitl_wall_s, 1e-9):.2f} / "
        f"{res.sitl_cpu_s / max(res.sitl_wall_s, 1e-9):.2f} cores | |",
        "",
        *_rows(res),
        "",
    ]
    out += outcome_lines([(str(v.sysid), x) for v in res.vehicles for x in v.score.outcomes])
    if by_kind:
        out += ["False declarations by target and mode: " + ", ".join(f"{k} {v}" for k, v in by_kind.most_common())
                + ".", "", "Each (vehicle: time, target, mode, where it fell):", ""]
        out += [f"- {k}: {_ev(e)} ({_context(e, res.faults)})" for k, e in false]
        out.append("")
    after = sum(len(v.after_flight) for v in res.vehicles)
    if after:
        out += [f"After the SITL exited: {after} events (the wall-clock watchdog's stale reports), not scored.", ""]
    return "\n".join(out)


def build_parser() -> argparse.ArgumentParser:
    d = SoakOptions()
    p = argparse.ArgumentParser(prog="python -m benchmarks.soak_fleet", description=(__doc__ or "").splitlines()[0])
    p.add_argument("--vehicles", type=int, default=10, help="vehicles flying at once (default 10)")
    p.add_argument("--vehicle-hours-each", type=float, default=1.0, help="flight per vehicle, h (default 1)")
    p.add_argument("--speedup", type=float, default=2.0, help="SITL speed-up over real time (default 2)")
    p.add_argument("--seed", type=int, default=d.seed, help="vehicle k flies seed + k - 1")
    p.add_argument("--kinds", choices=("total", "partial", "all"), default="all",
                   help="the failures drawn (default all: total and partial)")
    p.add_argument("--fault-every-s", type=float, default=d.fault_every_s)
    p.add_argument("--ftc", action="store_true", help="the MM-FTC flies every vehicle")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="Markdown results file ('-': none)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    opts = SoakOptions(vehicle_s=args.vehicle_hours_each * 3600.0, speedup=args.speedup, seed=args.seed,
                       fault_every_s=args.fault_every_s, kinds=args.kinds, ftc=args.ftc)
    try:
        opts.check()
        if not 1 <= args.vehicles <= 250:
            raise ValueError(f"--vehicles: expected 1..250, got {args.vehicles}")
    except ValueError as exc:
        print(f"soak_fleet: {exc}", file=sys.stderr)
        return 2
    res = run_fleet_soak(opts, args.vehicles)
    text = report(res, "python -m benchmarks.soak_fleet " + shlex.join(sys.argv[1:] if argv is None else argv))
    print(text)
    if str(args.out) != "-":
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    if res.sitl_rc not in (0, None):
        print(f"soak_fleet: the SITL exited {res.sitl_rc}:\n{res.sitl_out}", file=sys.stderr)
    ok = all(all(x.declared for x in v.score.outcomes) for v in res.vehicles) and not res.false_declarations
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
