"""A second failure while a first is declared: what the one-failure-at-a-time decision rules cost.

Run it from the repository root::

    .venv/bin/python -m benchmarks.second_failure [--seeds N] [--jobs J] [--quick]

While a sensor's drift failure (``bias``, ``bias:<c>``, ``channel:<c>``, ``noisy``) is declared, the other
sensors' drift modes count as their nominal; while any other failure is declared (``decision.drift_explained_by
= "any-failure"``, the default), they are barred (docs/fdi.md, "Decisions"). Both rules took cascades out
(one failure's model error declared on a healthy sensor); their price is a *second, real* drift failure that
starts while the first is declared. The Monte-Carlo and the soak fly one failure at a time and cannot see it.

What is flown: a first failure (a frozen AHRS, a silent GPS, a floating collective, an accelerometer ``bias:ay``)
at an onset uniform in [3, 5] s, held to the end; a second failure on another sensor (an air-data ``bias:h``,
an accelerometer ``bias:ay``, a GPS ``noisy``, an AHRS ``channel:theta``: drift failures the Monte-Carlo
identifies alone) ``--gap`` (3 s) later, held to the end, which comes ``--after`` (8 s) after it. The same hover
then 2.5 m/s climb, 5 % derivative scatter, seeds and sensor noise as the Monte-Carlo's runs. Every pair is
flown under each ``drift_explained_by`` rule, and every second failure alone (the reference). The
chi-square-gated Kalman filter (:mod:`benchmarks.baselines`) gets the same samples.

Columns (every rate over the row's runs): *first named* = the first failure declared on its target with its mode
before the second's onset (else the pair was not "one after the other"); *second named* = a declaration on the
second's target with its mode at or after its onset, its delay from that onset; *second's target* = any
declaration on it (*its first modes*: the first mode declared on it in each such run); *seen* = its bank's
nominal fell to 1 - the declare probability at some time after its onset (the IMM sees the failure, whatever the
decisions make of it); *second held* = a ``held`` event on the second's target at or after its onset
(``decision.held_events``: what the bank saw that the rule kept from being declared), its delay from that onset
and the mode it named; *others* = declarations on neither target, per run (*others held*: held events). The
baseline cannot name a mode: its column counts the runs in which the second's target was declared after the
second's onset or was still declared then (an actuator's failure alarms it on sensors); its delay, over the runs
with a new declaration.

Results go to stdout in Markdown and to ``benchmarks/results/second_failure.md`` (``--out``).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from benchmarks import fdi_montecarlo
from benchmarks.baselines import ChiSquareGatedKf, GateConfig
from benchmarks.fdi_montecarlo import (
    CLIMB_RATE_MPS,
    CLIMB_START_S,
    DERIVATIVE_SCATTER,
    NA,
    FailureCase,
    _bank_of,
    _config_summary,
    _quantiles,
    _rate,
    failure_cases,
    feed_both,
    md_table,
)
from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, load_monitor_config, load_vehicle
from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.model.monitor_config import DRIFT_EXPLANATIONS
from fdi_monitor.model.scenario import Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.campaign import Campaign
from fdi_monitor.runs.trace import PipelineDriver
from sim_bridge.sim import Simulation

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "second_failure.md"
FIRSTS = ("sensor:ahrs stuck", "sensor:gps no_signal", "actuator:coll_L floating", "sensor:accel bias:ay")
SECONDS = ("sensor:air_data bias:h", "sensor:accel bias:ay", "sensor:gps noisy", "sensor:ahrs channel:theta")
FIRST_ONSET_S = (3.0, 5.0)
_SEED_BASE = 70_000
_T_EPS = 1e-9


@dataclass(frozen=True)
class PairRun:
    """One run: ``first`` (None: the second alone) and ``second``, their onsets, the rule, the seed."""

    first: FailureCase | None
    second: FailureCase
    rule: str
    seed: int
    first_onset_s: float
    second_onset_s: float
    duration_s: float

    def scenario(self) -> Scenario:
        faults = ((self.first.fault(self.first_onset_s),) if self.first is not None else ()) + (
            self.second.fault(self.second_onset_s),)
        return Scenario(
            name=f"{self.first.name if self.first else 'alone'} + {self.second.name}", duration_s=self.duration_s,
            seed=self.seed, manoeuvre=Manoeuvre(climb_start_s=CLIMB_START_S, climb_rate_mps=CLIMB_RATE_MPS),
            plant=PlantOptions(derivative_scatter=DERIVATIVE_SCATTER), faults=faults,
        )


@dataclass(frozen=True)
class PairOutcome:
    run: PairRun
    imm: tuple[tuple[float, str, str], ...]       # (t, target, mode) of every declaration
    baseline: tuple[tuple[float, str, str], ...]
    #: the baseline's declarations still standing at the second failure's onset (target names)
    baseline_standing: tuple[str, ...]
    #: first time at or after the second's onset at which its bank's nominal fell to ``1 - declare_probability``
    #: (the IMM sees it, whatever the decisions do), or None
    seen_t_s: float | None
    #: (t, target, mode) of every held event (decision.held_events)
    held: tuple[tuple[float, str, str], ...] = ()


def fly(run: PairRun) -> PairOutcome:
    """One run, the same samples and commands to the IMM pipeline (under ``run.rule``) and the baseline."""
    worker = fdi_montecarlo._WORKER  # the Monte-Carlo's worker state: model, configuration, the peer's gate
    if worker is None:
        raise RuntimeError("fly called before the Monte-Carlo's _init_worker")
    model, config = worker.model, worker.config
    config = replace(config, decision=replace(config.decision, drift_explained_by=run.rule))
    sim = Simulation(model, run.scenario())
    pipe = FdiPipeline(model, config)
    drive = PipelineDriver(pipe, record=False)
    base = ChiSquareGatedKf(model, config.fdi, worker.gate)
    bank = _bank_of(model, run.second.target)
    seen: float | None = None
    for _ in range(round(run.duration_s * model.spec.base_rate_hz) + 1):
        out = sim.tick()
        feed_both(out, drive, base)
        if (seen is None and out.t_s >= run.second_onset_s - _T_EPS
                and pipe.imm.probabilities(bank)[0] <= 1.0 - config.decision.declare_probability):
            seen = out.t_s

    def of(events: Sequence[Event], action: str = "declared") -> tuple[tuple[float, str, str], ...]:
        return tuple((float(e.t_s), e.target, e.mode) for e in events if e.action == action)

    standing: dict[str, bool] = {}
    for e in base.events:
        if e.t_s < run.second_onset_s - _T_EPS:
            standing[e.target] = e.action == "declared"
    return PairOutcome(run, of(pipe.events), of(base.events),
                       tuple(sorted(t for t, on in standing.items() if on)), seen, of(pipe.events, "held"))


def make_runs(model: VehicleModel, seeds: int, gap_s: float, after_s: float,
              firsts: Sequence[str] = FIRSTS, seconds: Sequence[str] = SECONDS) -> list[PairRun]:
    """Every (first, second) pair on two different targets, under every rule, and every second alone (once:
    the rule does not matter without a first failure); seed ``j`` of a second failure has the same seed and
    onsets whatever the first, so the rows differ only by the first failure."""
    cases = {c.name: c for c in failure_cases(model)}
    runs: list[PairRun] = []
    for si, second_name in enumerate(seconds):
        second = cases[second_name]
        for j in range(seeds):
            onset = float(np.random.default_rng([_SEED_BASE, si, j]).uniform(*FIRST_ONSET_S))
            common = dict(seed=_SEED_BASE + 100 * si + j, first_onset_s=onset, second_onset_s=onset + gap_s,
                          duration_s=onset + gap_s + after_s)
            runs.append(PairRun(None, second, DRIFT_EXPLANATIONS[0], **common))  # type: ignore[arg-type]
            for first_name in firsts:
                first = cases[first_name]
                if first.target == second.target:
                    continue
                runs.extend(PairRun(first, second, rule, **common)  # type: ignore[arg-type]
                            for rule in DRIFT_EXPLANATIONS)
    return runs


HEADERS = ("first failure", "second failure", "rule", "runs", "first named", "second named",
           "second named delay med / p90 (s)", "second's target", "its first modes", "seen",
           "second held", "held delay med (s)", "held modes",
           "others /run", "others held /run",
           "baseline: second's target", "baseline delay med (s)")


def table(outcomes: Sequence[PairOutcome]) -> str:
    groups: dict[tuple[str, str, str], list[PairOutcome]] = {}
    for o in outcomes:
        r = o.run
        key = (r.first.name if r.first else "(none: alone)", r.second.name, r.rule if r.first else "")
        groups.setdefault(key, []).append(o)
    rows = []
    for (first, second, rule), group in groups.items():
        n = len(group)
        first_named = second_named = second_target = base_hits = others = seen = held = others_held = 0
        delays: list[float] = []
        held_delays: list[float] = []
        held_modes: Counter[str] = Counter()
        modes: Counter[str] = Counter()
        base_delays: list[float] = []
        for o in group:
            r = o.run
            t2 = r.second_onset_s - _T_EPS
            if r.first is not None and any(t >= r.first_onset_s - _T_EPS and t < t2 and tg == r.first.target
                                           and m == r.first.label for t, tg, m in o.imm):
                first_named += 1
            named = [t for t, tg, m in o.imm if t >= t2 and tg == r.second.target and m == r.second.label]
            second_named += bool(named)
            if named:
                delays.append(named[0] - r.second_onset_s)
            on_second = [m for t, tg, m in o.imm if t >= t2 and tg == r.second.target]
            second_target += bool(on_second)
            if on_second:
                modes[on_second[0]] += 1
            seen += o.seen_t_s is not None
            targets = {r.second.target} | ({r.first.target} if r.first else set())
            others += sum(tg not in targets for _, tg, _ in o.imm)
            held_t = [(t, m) for t, tg, m in o.held if t >= t2 and tg == r.second.target]
            held += bool(held_t)
            if held_t:
                held_delays.append(held_t[0][0] - r.second_onset_s)
                held_modes[held_t[0][1]] += 1
            others_held += sum(tg not in targets for _, tg, _ in o.held)
            hits = [t for t, tg, _ in o.baseline if t >= t2 and tg == r.second.target]
            base_hits += bool(hits) or r.second.target in o.baseline_standing
            if hits:
                base_delays.append(hits[0] - r.second_onset_s)
        med, p90 = _quantiles(delays)
        rows.append([first, second, rule or NA, n, _rate(first_named, n) if first != "(none: alone)" else NA,
                     _rate(second_named, n), f"{med} / {p90}", _rate(second_target, n),
                     ", ".join(f"{m} x{k}" for m, k in modes.most_common()) or NA, _rate(seen, n), _rate(held, n),
                     _quantiles(held_delays)[0], ", ".join(f"{m} x{k}" for m, k in held_modes.most_common()) or NA,
                     f"{others / n:.2f}", f"{others_held / n:.2f}",
                     _rate(base_hits, n), _quantiles(base_delays)[0]])
    rows.sort(key=lambda row: (SECONDS.index(row[1]) if row[1] in SECONDS else 99, row[0] != "(none: alone)"))
    return md_table(HEADERS, rows)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.second_failure", description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=None, help="runs per pair and rule (default 6; quick: 1)")
    p.add_argument("--gap", type=float, default=3.0, help="second onset after the first, s (default 3)")
    p.add_argument("--after", type=float, default=8.0, help="flight after the second onset, s (default 8)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="Dask scheduler to run on")
    p.add_argument("--quick", action="store_true", help="one pair and one seed (a smoke run)")
    p.add_argument("--vehicle", default=str(DEFAULT_VEHICLE), help="vehicle model file")
    p.add_argument("--monitor", default=str(DEFAULT_MONITOR), help="monitor configuration file")
    p.add_argument("--out", default=str(DEFAULT_OUT), help="Markdown output ('-': none)")
    args = p.parse_args(argv)
    args.seeds = args.seeds if args.seeds is not None else (1 if args.quick else 6)
    if args.seeds < 1 or args.gap <= 0 or args.after <= 0:
        p.error("--seeds must be >= 1, --gap and --after > 0")
    return args


def main(argv: Sequence[str] | None = None) -> str:
    args = parse_args(argv)
    wall0 = time.perf_counter()
    model = load_vehicle(args.vehicle)
    firsts, seconds = (FIRSTS[:1], SECONDS[:1]) if args.quick else (FIRSTS, SECONDS)
    runs = make_runs(model, args.seeds, args.gap, args.after, firsts, seconds)
    with Campaign(scheduler=args.scheduler, jobs=args.jobs, init=fdi_montecarlo._init_worker,
                  init_args=(args.vehicle, args.monitor, GateConfig())) as campaign:
        outcomes = campaign.map(fly, runs)
    wall = time.perf_counter() - wall0
    shown = " ".join(["python -m benchmarks.second_failure", *(sys.argv[1:] if argv is None else argv)])
    config = load_monitor_config(args.monitor, n_states=model.n_states)
    report = "\n".join([
        "# A second failure while a first is declared (benchmarks/second_failure.py)", "",
        f"`{shown}` ({len(runs)} runs, "
        f"{wall:.0f} s wall). First failure's onset uniform in [{FIRST_ONSET_S[0]:g}, {FIRST_ONSET_S[1]:g}] s, the "
        f"second {args.gap:g} s later, {args.after:g} s of flight after it; hover then a {CLIMB_RATE_MPS:g} m/s "
        f"climb from {CLIMB_START_S:g} s, {DERIVATIVE_SCATTER:g} derivative scatter; "
        f"{_config_summary(config, args.monitor)}; its `drift_explained_by` replaced by each rule in turn.", "",
        table(outcomes), "",
    ])
    print(report)
    if args.out != "-":
        Path(args.out).write_text(report)
    return report


if __name__ == "__main__":
    main()
