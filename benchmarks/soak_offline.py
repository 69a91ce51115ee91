"""The soak's fault schedule flown offline: many vehicle-hours of the monitor's decisions in minutes.

    .venv/bin/python -m benchmarks.soak_offline [--vehicles 10] [--vehicle-hours-each 1.0] [--seed N]
                                                [--kinds total|partial|all] [--jobs J] [--out FILE]

The live soaks (:mod:`benchmarks.soak`, :mod:`benchmarks.soak_fleet`) fly the SITL in real time (or a few
times faster) over UDP: ten vehicle-hours take 40 minutes of wall time and most of this machine. This
flies the same generated schedule (:func:`benchmarks.soak.plan_faults`: a fault about every minute,
drawn from ``--kinds``, recovered, then at least 30 s of nominal flight; the same schedule for every
vehicle, vehicle ``k`` with seed ``seed + k - 1``) through ``fdi-monitor simulate``'s in-process path
(:func:`fdi_monitor.runs.simulate.run_simulation`: the SITL's plant, sensors, turbulence and FCS, the
same :class:`~fdi_monitor.fdi.pipeline.FdiPipeline`), as fast as the CPU allows, and scores each vehicle
with the soak's rules (:func:`benchmarks.soak.score`). What it leaves out is the link: the readings are
not quantised by the MAVLink encoding and nothing is lost or late, so it measures the decisions, not the
service (the live soaks measure both).
"""

from __future__ import annotations

import argparse
import datetime
import multiprocessing
import shlex
import statistics
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from benchmarks.soak import (
    Ev,
    PlannedFault,
    Score,
    SoakOptions,
    _context,
    _ev,
    _fmt,
    fault_kinds,
    outcome_lines,
    plan_faults,
    prepare_flight,
    score,
)

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "soak_offline.md"


@dataclass(frozen=True)
class VehicleFlight:
    seed: int
    events: list[Ev]
    score: Score
    cpu_s: float


def fly(opts: SoakOptions, faults: list[PlannedFault], seed: int) -> VehicleFlight:
    """One vehicle: the soak's scenario through the in-process simulation with the SITL's FCS, scored."""
    from fdi_monitor.config import load_scenario
    from fdi_monitor.runs.simulate import run_simulation

    cpu0 = time.process_time()
    with tempfile.TemporaryDirectory(prefix="fdi-soak-offline-") as tmp:
        model, config, _, path = prepare_flight(opts, faults, Path(tmp))
        scenario = load_scenario(path, model.sensor_channels(), model.actuators.names)
    trace = run_simulation(model, config, scenario, seed=seed, controller="fcs", probe="off")
    events = [Ev(e.t_s, e.action, e.target, e.mode, e.probability) for e in trace.events]
    return VehicleFlight(seed, events, score(faults, events, opts), time.process_time() - cpu0)


def _fly_task(args: tuple[SoakOptions, list[PlannedFault], int]) -> VehicleFlight:
    return fly(*args)


def run(opts: SoakOptions, vehicles: int, jobs: int) -> tuple[list[PlannedFault], list[VehicleFlight], float]:
    from fdi_monitor.config import DEFAULT_VEHICLE, load_vehicle

    opts.check()
    if vehicles < 1:
        raise ValueError(f"--vehicles: expected >= 1, got {vehicles}")
    if jobs < 1:
        raise ValueError(f"--jobs: expected >= 1, got {jobs}")
    faults = plan_faults(opts, fault_kinds(opts.kinds, load_vehicle(DEFAULT_VEHICLE)))
    tasks = [(opts, faults, opts.seed + k) for k in range(vehicles)]
    wall0 = time.monotonic()
    if jobs == 1:
        flights = [_fly_task(t) for t in tasks]
    else:
        with multiprocessing.get_context("spawn").Pool(jobs) as pool:
            flights = pool.map(_fly_task, tasks)
    return faults, flights, time.monotonic() - wall0


def _held_summary(held: list[Ev], faults: list[PlannedFault]) -> str:
    """Held events counted by target and mode and by the fault they fell during or after."""
    if not held:
        return "none"
    return (_counts((f"{e.target} {e.mode}" for e in held), "; ") + "; during or after: "
            + _counts(_near(e, faults) for e in held))


def _counts(items: Iterable[str], sep: str = ", ") -> str:
    """``a 2, b 1``: each distinct item with its count, the most frequent first."""
    return sep.join(f"{k} {v}" for k, v in Counter(items).most_common())


def report(opts: SoakOptions, faults: list[PlannedFault], flights: list[VehicleFlight], wall_s: float,
           command: str) -> str:
    n = len(flights)
    hours = n * opts.vehicle_s / 3600.0
    outcomes = [(f.seed, o) for f in flights for o in f.score.outcomes]
    declared = sum(o.declared for _, o in outcomes)
    moded = sum(o.mode_as_documented for _, o in outcomes)
    false = sorted(((f.seed, e) for f in flights for e in f.score.false_declarations), key=lambda p: (p[0], p[1].t_s))
    between = sum(len(f.score.false_between) for f in flights)
    held = [e for f in flights for e in f.events if e.action == "held"]
    when = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    out = [
        f"# Offline soak: {n} vehicles x {opts.vehicle_s / 3600:.2f} h = {hours:.1f} vehicle-hours",
        "",
        f"`{command}` ({when}; {wall_s:.0f} s wall, {sum(f.cpu_s for f in flights):.0f} s CPU). The soak's schedule "
        f"through the in-process simulation (SITL plant and FCS, no link): hover then a {opts.climb_rate_mps:g} m/s "
        f"climb from 2 s, {100 * opts.derivative_scatter:g} % plant derivative scatter, seeds {opts.seed}.."
        f"{opts.seed + n - 1}, faults `--kinds {opts.kinds}` ({len(faults)} per vehicle, the same schedule on "
        f"every vehicle).",
        "",
        "| quantity | measured | target |",
        "|---|---|---|",
        f"| faults declared on the right target | {declared} / {len(outcomes)} | all |",
        f"|   mode as injected or as documented | {moded} / {len(outcomes)} | |",
        f"| false declarations (all vehicles) | **{len(false)}** ({len(false) / hours:.1f} per vehicle-hour; "
        f"{between} between faults, {len(false) - between} on another target during a fault) | 0 |",
        f"| held events (decision.held_events: seen, not declared) | {len(held)} ({_held_summary(held, faults)}) | |",
        "",
        "| seed | faults declared (right target) | mode as injected or documented | delay median / max | "
        "false between faults | on another target during a fault |",
        "|---|---|---|---|---|---|",
    ]
    for f in flights:
        o = f.score.outcomes
        delays = [x.delay_s for x in o if x.delay_s is not None]
        out.append(f"| {f.seed} | {sum(x.declared for x in o)} / {len(o)} | {sum(x.mode_as_documented for x in o)} / "
                   f"{len(o)} | {_fmt(statistics.median(delays) if delays else None)} / "
                   f"{_fmt(max(delays) if delays else None)} | {len(f.score.false_between)} | "
                   f"{len(f.score.false_other_target)} |")
    out.append("")
    out += outcome_lines([(f"seed {s}", x) for s, x in outcomes])
    if false:
        kinds = _counts(f"{e.target} {e.mode}" for _, e in false)
        near = _counts(_near(e, faults) for _, e in false)
        out += [f"False declarations by target and mode: {kinds}.", "",
                f"By the fault they fell during or after: {near}.", "",
                "Each (seed: time, target, mode, where it fell):", ""]
        out += [f"- {s}: {_ev(e)} ({_context(e, faults)})" for s, e in false]
        out.append("")
    return "\n".join(out)


def _near(e: Ev, faults: list[PlannedFault]) -> str:
    """The kind of the fault a declaration fell during, or after (the last one that had ended)."""
    last = "no fault yet"
    for f in faults:
        if f.start_s <= e.t_s:
            last = f.kind.name
    return last


def build_parser() -> argparse.ArgumentParser:
    d = SoakOptions()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicles", type=int, default=10, help="vehicles (seeds) flown (default 10)")
    p.add_argument("--vehicle-hours-each", type=float, default=1.0, help="flight per vehicle, h (default 1)")
    p.add_argument("--seed", type=int, default=d.seed, help="vehicle k flies seed + k - 1")
    p.add_argument("--kinds", choices=("total", "partial", "all"), default="all",
                   help="which failures the schedule draws from (default all)")
    p.add_argument("--fault-every-s", type=float, default=d.fault_every_s)
    p.add_argument("--jobs", type=int, default=1, help="vehicles flown at once, one process each (default 1)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="Markdown results file ('-': none)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    opts = SoakOptions(vehicle_s=args.vehicle_hours_each * 3600.0, seed=args.seed, kinds=args.kinds,
                       fault_every_s=args.fault_every_s)
    try:
        faults, flights, wall = run(opts, args.vehicles, args.jobs)
    except ValueError as e:
        print(f"soak_offline: {e}", file=sys.stderr)
        return 2
    command = "python -m benchmarks.soak_offline " + shlex.join(sys.argv[1:] if argv is None else argv)
    text = report(opts, faults, flights, wall, command.strip())
    print(text)
    if str(args.out) != "-":
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
