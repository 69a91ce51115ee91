"""Monte-Carlo FDI benchmark: the IMM pipeline against the chi-square-gated single Kalman filter.

Run it from the repository root::

    .venv/bin/python -m benchmarks.fdi_montecarlo [--seeds N] [--nominal-hours H] [--jobs J] [--quick]

What is simulated. Every single failure the IMM hypothesises: each of the five sensors ``no_signal``,
``channel:<c>`` for every channel of a multi-channel sensor and ``noisy`` (sigma x 10), and each of the
seven actuators ``floating``. Each failure is flown ``--seeds`` times, each run with its own seed (plant
derivative scatter of 5 % 1-sigma, turbulence, sensor noise) and its own onset drawn uniformly in
[3, 8] s; the fault lasts to the end of the ``--duration`` (20 s) run. Every run flies the paper's
hover-to-climb manoeuvre (hover, then a 2.5 m/s climb command from 2 s): a vertical climb, so the
ground speed (gps) and the true airspeed (air_data tas) stay near zero and a dead gps or tas channel
reads almost what a healthy one does. The scenarios are not tuned around that: the tables show it.
Nominal (fault-free) flight for the false-declaration rate: ``--nominal-hours`` of simulated flight in
runs of ``--nominal-run-s`` (10 min), alternating the hover-to-climb and a pure hover.

Each run feeds the *same* samples and commands to :class:`~fdi_monitor.fdi.pipeline.FdiPipeline` and
to :class:`benchmarks.baselines.ChiSquareGatedKf`.

Metrics, per failure and estimator (declarations only; "cleared" events are not counted):

* detection rate: runs with a declaration on the failed target at or after onset;
* identification rate: runs with a declaration on the failed target *and* the right mode (the
  scenario's label: ``no_signal``, ``channel:theta``, ``noisy``, ``floating``). The baseline cannot
  identify a mode (its events say ``innovation_gate``) nor name an actuator, so its identification rate
  is 0 by construction and an actuator failure can only give it declarations on sensors, counted as
  false declarations on other targets;
* detection delay (to the first declaration on the right target) and identification delay (to the
  first correct declaration), median and 90th percentile over the runs that achieved it;
* false declarations: every declaration before onset, and declarations on other targets after onset,
  per run and per hour of flight; with the nominal runs' declarations per hour in a separate table;
* RMS estimation error of altitude ``h`` (m) and the Euler angles (deg) over the failure windows
  (onset to end of run), pooled per failed sensor / actuator, IMM (``FdiPipeline.estimate()``, the
  actuator bank's mixture) vs the baseline's single filter.

A compute table times one recorded run per 100 Hz tick: the IMM pipeline, the baseline, and filterpy's
``IMMEstimator`` running the same model bank (:mod:`benchmarks.filterpy_peer`, a few hundred ticks).

Results go to stdout in Markdown and to ``benchmarks/results/fdi_montecarlo.md`` (``--out``).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import math
import os
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from benchmarks.baselines import ChiSquareGatedKf, GateConfig
from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, load_monitor_config, load_vehicle
from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.fdi.samples import ActuatorCommand, Sample
from fdi_monitor.model.monitor_config import FdiConfig, MonitorConfig
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.campaign import Campaign
from fdi_monitor.runs.trace import PipelineDriver
from sim_bridge.sim import Simulation, TickOutput

FloatArray = NDArray[np.float64]
Estimator = Literal["imm", "baseline"]
ESTIMATORS: tuple[Estimator, ...] = ("imm", "baseline")

RESULTS_DIR = Path(__file__).resolve().parent / "results"
DEFAULT_OUT = RESULTS_DIR / "fdi_montecarlo.md"
QUICK_OUT = RESULTS_DIR / "fdi_montecarlo_quick.md"

#: Plant derivative scatter of every run (relative 1-sigma).
DERIVATIVE_SCATTER = 0.05
#: The paper's hover-to-climb: climb command from this time ...
CLIMB_START_S = 2.0
#: ... at this rate. Nominal runs alternate it with a pure hover (0 m/s).
CLIMB_RATE_MPS = 2.5
NOMINAL_CLIMB_RATES_MPS = (CLIMB_RATE_MPS, 0.0)
#: Fault onset, uniform in this window (s).
ONSET_WINDOW_S = (3.0, 8.0)
#: Sigma factor of the injected "noisy" failures.
NOISY_SCALE = 10.0
#: Estimation-error quantities: state name, unit factor from the state's unit, column label.
ERROR_STATES = (("h", 1.0, "h (m)"), ("phi", math.degrees(1.0), "phi (deg)"),
                ("theta", math.degrees(1.0), "theta (deg)"), ("psi", math.degrees(1.0), "psi (deg)"))
#: Timing: best of this many repeats (filterpy: of FILTERPY_REPEATS).
TIMING_REPEATS = 3
FILTERPY_REPEATS = 2
#: Ticks every estimator runs untimed before its timing starts.
TIMING_WARMUP_TICKS = 100
_SEED_BASE_FAILURE = 10_000
_SEED_BASE_NOMINAL = 900_000
_ONSET_SEED = 20_261_213
_T_EPS = 1e-9
NA = "n/a"


# --------------------------------------------------------------------------------------------------
# What is flown


@dataclass(frozen=True)
class FailureCase:
    """One single failure to inject: the scenario's fault and the label the IMM should declare."""

    target: str                 # "sensor:ahrs", "actuator:lon_L"
    mode: str                   # the scenario mode: no_signal | channel | noisy | floating
    label: str                  # the IMM's hypothesis label: no_signal | channel:theta | noisy | floating
    channel: str | None = None
    scale: float | None = None
    value: float | None = None

    @property
    def name(self) -> str:
        return f"{self.target} {self.label}"

    def fault(self, onset_s: float) -> FaultSpec:
        return FaultSpec(self.target, self.mode, onset_s, channel=self.channel, scale=self.scale, value=self.value)


#: Which failure cases to fly: the total / noisy / floating ones, the partial ones, or both.
CASE_SETS = ("total", "partial", "all")
#: Bias of the injected ``bias`` failures, in the channel's sensor sigma (the issue's "10-sigma bias").
BIAS_SIGMA = 10.0
#: Remaining effectiveness of the injected ``loss`` failures (what MAV_CMD_INJECT_FAILURE WRONG injects).
LOSS_SCALE = 0.5


def failure_cases(model: VehicleModel, which: str = "all") -> tuple[FailureCase, ...]:
    """Every single failure the IMM hypothesises: ``total`` (no_signal, channel, noisy, floating, in the
    model's sensor and actuator order: the cases, seeds and onsets of the earlier benchmark),
    ``partial`` (frozen sensor and channel, a 10-sigma bias on one channel and on every channel, a
    stuck actuator, a loss of effectiveness to 0.5), or ``all`` (total first, then partial)."""
    total: list[FailureCase] = []
    for s in model.sensors:
        target = f"sensor:{s.name}"
        total.append(FailureCase(target, "no_signal", "no_signal"))
        if s.size > 1:
            total.extend(FailureCase(target, "channel", f"channel:{c}", channel=c) for c in s.channels)
        total.append(FailureCase(target, "noisy", "noisy", scale=NOISY_SCALE))
    total.extend(FailureCase(f"actuator:{a}", "floating", "floating") for a in model.actuators.names)
    partial: list[FailureCase] = []
    for s in model.sensors:
        target = f"sensor:{s.name}"
        partial.append(FailureCase(target, "stuck", "stuck"))
        if s.size > 1:
            partial.extend(FailureCase(target, "stuck", f"stuck:{c}", channel=c) for c in s.channels)
            partial.extend(FailureCase(target, "bias", f"bias:{c}", channel=c, value=BIAS_SIGMA * float(sig))
                           for c, sig in zip(s.channels, s.sigma, strict=True))
        # every channel biased (one value for all: 10 of the sensor's largest sigma)
        partial.append(FailureCase(target, "bias", "bias", value=BIAS_SIGMA * float(max(s.sigma))))
    for a in model.actuators.names:
        partial.append(FailureCase(f"actuator:{a}", "stuck", "stuck"))
        partial.append(FailureCase(f"actuator:{a}", "loss", "loss", scale=LOSS_SCALE))
    chosen = (total if which in ("total", "all") else []) + (partial if which in ("partial", "all") else [])
    return tuple(chosen)


@dataclass(frozen=True)
class RunSpec:
    """One simulated run: a failure case (``None`` = nominal), its seed, onset and length."""

    case_index: int | None
    case: FailureCase | None
    seed: int
    duration_s: float
    climb_rate_mps: float
    onset_s: float | None = None

    def scenario(self) -> Scenario:
        faults = () if self.case is None or self.onset_s is None else (self.case.fault(self.onset_s),)
        name = "nominal" if self.case is None else self.case.name
        return Scenario(
            name=name,
            duration_s=self.duration_s,
            seed=self.seed,
            manoeuvre=Manoeuvre(climb_start_s=CLIMB_START_S, climb_rate_mps=self.climb_rate_mps),
            plant=PlantOptions(derivative_scatter=DERIVATIVE_SCATTER),
            faults=faults,
        )


def make_runs(
    cases: Sequence[FailureCase], seeds: int, duration_s: float, nominal_hours: float, nominal_run_s: float,
    numbers: Sequence[int] | None = None,
) -> list[RunSpec]:
    """Nominal runs first (the long ones: better load balance), then ``seeds`` runs per failure case.
    ``numbers``: each case's position in the full list of cases, which sets its runs' seeds and onsets
    (default: its position in ``cases``), so that an ``--only`` subset flies exactly the full run's runs."""
    runs: list[RunSpec] = []
    total_s = nominal_hours * 3600.0
    n_nominal = math.ceil(total_s / nominal_run_s - 1e-9) if total_s > 0 else 0
    for j in range(n_nominal):
        length = min(nominal_run_s, total_s - j * nominal_run_s)
        rate = NOMINAL_CLIMB_RATES_MPS[j % len(NOMINAL_CLIMB_RATES_MPS)]
        runs.append(RunSpec(None, None, _SEED_BASE_NOMINAL + j, length, rate))
    for i, case in enumerate(cases):
        number = i if numbers is None else numbers[i]
        for j in range(seeds):
            rng = np.random.default_rng([_ONSET_SEED, number, j])
            onset = float(rng.uniform(*ONSET_WINDOW_S))
            runs.append(RunSpec(i, case, _SEED_BASE_FAILURE + 1000 * number + j, duration_s, CLIMB_RATE_MPS, onset))
    return runs


# --------------------------------------------------------------------------------------------------
# One run


@dataclass(frozen=True)
class Declaration:
    t_s: float
    target: str
    mode: str


@dataclass(frozen=True)
class EstimatorOutcome:
    """What one estimator did in one run: its declarations and its squared estimation errors."""

    declarations: tuple[Declaration, ...]
    sq_error: tuple[float, ...]     # sum over the window's ticks, per ERROR_STATES entry (state units)
    max_error: tuple[float, ...]    # largest |error| over the window, per ERROR_STATES entry (state units)
    n_error: int
    #: IMM only: first time at or after onset at which the failed target's bank put at least
    #: ``declare_probability`` on its failure hypotheses together (the failure is "seen", whichever mode).
    seen_t_s: float | None = None
    #: IMM only: its held events (decision.held_events), as declarations
    held: tuple[Declaration, ...] = ()


@dataclass(frozen=True)
class RunResult:
    spec: RunSpec
    outcomes: dict[Estimator, EstimatorOutcome]
    ticks: int
    wall_s: float


@dataclass
class _WorkerState:
    model: VehicleModel
    config: MonitorConfig
    gate: GateConfig


_WORKER: _WorkerState | None = None


def _init_worker(vehicle_path: str, monitor_path: str, gate: GateConfig) -> None:
    """Pool initializer: load the model and configuration once per process."""
    global _WORKER
    model = load_vehicle(vehicle_path)
    _WORKER = _WorkerState(model, load_monitor_config(monitor_path, n_states=model.n_states), gate)


def feed_both(out: TickOutput, drive: PipelineDriver, base: ChiSquareGatedKf) -> None:
    """One simulated tick's samples, then its command, to the IMM pipeline's drive step and to the baseline."""
    for sample in out.samples:
        drive.feed(sample)
    base.on_samples(out.samples)
    command = ActuatorCommand(out.t_s, out.command_rad)
    drive.feed(command)
    base.on_command(command)


def run_one(spec: RunSpec) -> RunResult:
    """Fly one run; the same samples and commands go to the IMM pipeline and the baseline."""
    if _WORKER is None:
        raise RuntimeError("run_one called before _init_worker")
    model, config = _WORKER.model, _WORKER.config
    t_start = time.perf_counter()
    sim = Simulation(model, spec.scenario())
    pipe = FdiPipeline(model, config)
    drive = PipelineDriver(pipe, record=False)  # the drive step every run uses; the trace is kept here
    base = ChiSquareGatedKf(model, config.fdi, _WORKER.gate)
    idx = np.array([model.state_index(s) for s, _, _ in ERROR_STATES])
    n_ticks = round(spec.duration_s * model.spec.base_rate_hz) + 1
    window_from = 0.0 if spec.onset_s is None else spec.onset_s
    est_imm = np.zeros((n_ticks, idx.size))
    est_base = np.zeros((n_ticks, idx.size))
    truth = np.zeros((n_ticks, idx.size))
    in_window = np.zeros(n_ticks, dtype=bool)
    # the bank that hypothesises about the failed target: its nominal model's posterior, per tick
    bank = None if spec.case is None else _bank_of(model, spec.case.target)
    p_nominal = np.ones(n_ticks)
    for k in range(n_ticks):
        out = sim.tick()
        feed_both(out, drive, base)
        est_imm[k] = pipe.estimate()[idx]
        est_base[k] = base.estimate()[idx]
        truth[k] = out.x_true[idx]
        in_window[k] = out.t_s >= window_from - _T_EPS
        if bank is not None:
            p_nominal[k] = pipe.imm.probabilities(bank)[0]
    seen = np.flatnonzero(in_window & (p_nominal <= 1.0 - config.decision.declare_probability))
    seen_t = float(seen[0] / model.spec.base_rate_hz) if seen.size and bank is not None else None

    def outcome(events: Iterable[Event], est: FloatArray, seen_t_s: float | None) -> EstimatorOutcome:
        events = tuple(events)
        decls, held = (tuple(Declaration(float(e.t_s), e.target, e.mode) for e in events if e.action == action)
                       for action in ("declared", "held"))
        err = est[in_window] - truth[in_window]
        return EstimatorOutcome(
            decls,
            tuple(float(v) for v in np.sum(err * err, axis=0)),
            tuple(float(v) for v in np.max(np.abs(err), axis=0)),
            int(err.shape[0]),
            seen_t_s,
            held,
        )

    return RunResult(
        spec,
        {"imm": outcome(pipe.events, est_imm, seen_t), "baseline": outcome(base.events, est_base, None)},
        n_ticks,
        time.perf_counter() - t_start,
    )


def _bank_of(model: VehicleModel, target: str) -> int:
    """Index of the IMM bank whose hypotheses are about ``target`` (the actuator bank is last)."""
    kind, _, name = target.partition(":")
    return model.sensor(name).index if kind == "sensor" else len(model.sensors)


# --------------------------------------------------------------------------------------------------
# Scoring


@dataclass
class CaseScore:
    """Scores of one estimator on one failure case, accumulated over runs."""

    runs: int = 0
    detected: int = 0
    identified: int = 0
    alarmed: int = 0
    seen: int = 0
    detect_delays: list[float] = field(default_factory=list)
    ident_delays: list[float] = field(default_factory=list)
    seen_delays: list[float] = field(default_factory=list)
    false_before: int = 0
    false_other_after: int = 0
    hours: float = 0.0
    hours_before: float = 0.0
    hours_after: float = 0.0

    def add(
        self, case: FailureCase, onset_s: float, duration_s: float, decls: Sequence[Declaration], seen_t_s: float | None
    ) -> None:
        self.runs += 1
        if seen_t_s is not None:
            self.seen += 1
            self.seen_delays.append(seen_t_s - onset_s)
        self.hours += duration_s / 3600.0
        self.hours_before += onset_s / 3600.0
        self.hours_after += (duration_s - onset_s) / 3600.0
        after = [d for d in decls if d.t_s >= onset_s - _T_EPS]
        self.false_before += len(decls) - len(after)
        right = [d for d in after if d.target == case.target]
        correct = [d for d in right if d.mode == case.label]
        self.false_other_after += len(after) - len(right)
        self.alarmed += bool(after)
        if right:
            self.detected += 1
            self.detect_delays.append(right[0].t_s - onset_s)
        if correct:
            self.identified += 1
            self.ident_delays.append(correct[0].t_s - onset_s)

    @property
    def false_declarations(self) -> int:
        return self.false_before + self.false_other_after


def _rate(k: int, n: int) -> str:
    return f"{k / n:.2f}" if n else NA


def _quantiles(values: Sequence[float]) -> tuple[str, str]:
    if not values:
        return NA, NA
    med, p90 = np.percentile(np.asarray(values), [50.0, 90.0])
    return f"{med:.2f}", f"{p90:.2f}"


def md_table(headers: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A GitHub-flavoured Markdown table (numbers right-aligned)."""
    body = [[str(c) for c in r] for r in rows]
    align = ["---"] + ["---:"] * (len(headers) - 1)
    lines = ["| " + " | ".join(headers) + " |", "| " + " | ".join(align) + " |"]
    lines.extend("| " + " | ".join(r) + " |" for r in body)
    return "\n".join(lines)


FAILURE_HEADERS = (
    "failure", "runs", "detect rate", "ident rate", "detect delay med (s)", "detect delay p90 (s)",
    "ident delay med (s)", "ident delay p90 (s)", "any alarm after onset", "false before onset /run",
    "false other target after onset /run", "false /h", "seen rate", "seen delay med (s)",
)


def failure_table(cases: Sequence[FailureCase], scores: Sequence[CaseScore], *, imm: bool) -> str:
    """One row per failure case; ``imm`` False blanks what the baseline cannot do (mode, "seen")."""
    rows = []
    for case, sc in zip(cases, scores, strict=True):
        dmed, dp90 = _quantiles(sc.detect_delays)
        imed, ip90 = _quantiles(sc.ident_delays) if imm else (NA, NA)
        fph = f"{sc.false_declarations / sc.hours:.1f}" if sc.hours > 0 else NA
        rows.append([
            case.name, sc.runs, _rate(sc.detected, sc.runs), _rate(sc.identified, sc.runs), dmed, dp90,
            imed, ip90, _rate(sc.alarmed, sc.runs), f"{sc.false_before / sc.runs:.2f}" if sc.runs else NA,
            f"{sc.false_other_after / sc.runs:.2f}" if sc.runs else NA, fph,
            _rate(sc.seen, sc.runs) if imm else NA, _quantiles(sc.seen_delays)[0] if imm else NA,
        ])
    return md_table(FAILURE_HEADERS, rows)


FALSE_HEADERS = ("flight", "hours", "IMM declarations", "IMM /h", "baseline declarations", "baseline /h")


def false_table(results: Sequence[RunResult], scores: dict[Estimator, list[CaseScore]]) -> str:
    nominal = [r for r in results if r.spec.case is None]
    hours = sum(r.spec.duration_s for r in nominal) / 3600.0
    counts = {e: sum(len(r.outcomes[e].declarations) for r in nominal) for e in ESTIMATORS}
    before_h = sum(s.hours_before for s in scores["imm"])
    after_h = sum(s.hours_after for s in scores["imm"])
    before = {e: sum(s.false_before for s in scores[e]) for e in scores}
    after = {e: sum(s.false_other_after for s in scores[e]) for e in scores}

    def per_h(k: int, h: float) -> str:
        return f"{k / h:.2f}" if h > 0 else NA

    rows = []
    for label, h, c in (
        ("nominal runs (any declaration)", hours, counts),
        ("failure runs before onset (any declaration)", before_h, before),
        ("failure runs after onset (other targets)", after_h, after),
    ):
        rows.append([label, f"{h:.3f}", c["imm"], per_h(c["imm"], h), c["baseline"], per_h(c["baseline"], h)])
    tot_h = hours + before_h + after_h
    tot = {e: counts[e] + before[e] + after[e] for e in counts}
    rows.append(["all of the above", f"{tot_h:.3f}", tot["imm"], per_h(tot["imm"], tot_h), tot["baseline"],
                 per_h(tot["baseline"], tot_h)])
    return md_table(FALSE_HEADERS, rows)


def nominal_breakdown(results: Sequence[RunResult]) -> str:
    """Which targets/modes the nominal runs' declarations hit."""
    counter: Counter[tuple[str, str, str]] = Counter()
    for r in results:
        if r.spec.case is None:
            for e in ESTIMATORS:
                for d in r.outcomes[e].declarations:
                    counter[(e, d.target, d.mode)] += 1
    rows: list[list[object]] = [
        [e, t, m, n] for (e, t, m), n in sorted(counter.items(), key=lambda kv: (kv[0][0], -kv[1]))
    ]
    for e in ESTIMATORS:
        if not any(k[0] == e for k in counter):
            rows.append([e, "(none)", "(none)", 0])
    return md_table(("estimator", "target", "mode", "declarations"), rows)


#: A run "diverged" when an estimate's error exceeded these over its window (h in m, angles in rad).
DIVERGED_H_M = 10.0
DIVERGED_ANGLE_RAD = math.radians(10.0)


def diverged(o: EstimatorOutcome) -> bool:
    """Whether the estimate ran away in this run's window (|h error| > 10 m or an angle's > 10 deg)."""
    limits = [DIVERGED_H_M if name == "h" else DIVERGED_ANGLE_RAD for name, _, _ in ERROR_STATES]
    return any(m > lim for m, lim in zip(o.max_error, limits, strict=True))


def rms_table(results: Sequence[RunResult]) -> str:
    groups: dict[str, dict[Estimator, list[float]]] = {}
    counts: dict[str, int] = {}
    runs: dict[str, int] = {}
    bad: dict[str, dict[Estimator, int]] = {}
    order: list[str] = []
    for r in results:
        key = "nominal (whole runs)" if r.spec.case is None else r.spec.case.target
        if key not in groups:
            groups[key] = {"imm": [0.0] * len(ERROR_STATES), "baseline": [0.0] * len(ERROR_STATES)}
            counts[key] = 0
            runs[key] = 0
            bad[key] = {"imm": 0, "baseline": 0}
            order.append(key)
        for e in ESTIMATORS:
            o = r.outcomes[e]
            groups[key][e] = [a + b for a, b in zip(groups[key][e], o.sq_error, strict=True)]
            bad[key][e] += diverged(o)
        counts[key] += r.outcomes["imm"].n_error
        runs[key] += 1
    order.sort(key=lambda k: (k.startswith("nominal"), k.startswith("actuator"), k))
    headers = ["failed", "runs", "window (s)"]
    for _, _, label in ERROR_STATES:
        headers += [f"IMM {label}", f"baseline {label}"]
    headers += ["IMM diverged runs", "baseline diverged runs"]
    rows = []
    for key in order:
        n = counts[key]
        row: list[object] = [key, runs[key], f"{n / 100.0:.0f}"]
        for q, (_, factor, _) in enumerate(ERROR_STATES):
            for e in ESTIMATORS:
                row.append(f"{math.sqrt(groups[key][e][q] / n) * factor:.3f}" if n else NA)
        row += [bad[key]["imm"], bad[key]["baseline"]]
        rows.append(row)
    return md_table(headers, rows)


# --------------------------------------------------------------------------------------------------
# Compute


@dataclass(frozen=True)
class RecordedTick:
    samples: tuple[Sample, ...]
    command: ActuatorCommand


def record_run(model: VehicleModel, duration_s: float, seed: int) -> list[RecordedTick]:
    """Samples and commands of one nominal hover-to-climb run, for replay."""
    spec = RunSpec(None, None, seed, duration_s, CLIMB_RATE_MPS)
    sim = Simulation(model, spec.scenario())
    ticks = []
    for _ in range(round(duration_s * model.spec.base_rate_hz) + 1):
        out = sim.tick()
        ticks.append(RecordedTick(out.samples, ActuatorCommand(out.t_s, out.command_rad)))
    return ticks


Step = Callable[[RecordedTick], None]


def _best_time_per_tick(make: Callable[[], Step], ticks: Sequence[RecordedTick], warm: int, repeats: int) -> float:
    """Best (smallest) mean seconds per tick over ``ticks[warm:]`` of ``repeats`` fresh estimators, each
    first fed ``ticks[:warm]`` untimed (caches filled, start-up transient over). The minimum is the figure
    least disturbed by other load on the machine (the ``timeit`` convention)."""
    best = math.inf
    for _ in range(repeats):
        step = make()
        for tk in ticks[:warm]:
            step(tk)
        t0 = time.perf_counter()
        for tk in ticks[warm:]:
            step(tk)
        best = min(best, (time.perf_counter() - t0) / max(1, len(ticks) - warm))
    return best


def _pipeline_step(model: VehicleModel, config: MonitorConfig) -> Step:
    pipe = FdiPipeline(model, config)

    def step(tk: RecordedTick) -> None:
        pipe.on_samples(tk.samples)
        pipe.on_command(tk.command)
        pipe.estimate()

    return step


def _baseline_step(model: VehicleModel, config: MonitorConfig, gate: GateConfig) -> Step:
    base = ChiSquareGatedKf(model, config.fdi, gate)

    def step(tk: RecordedTick) -> None:
        base.on_samples(tk.samples)
        base.on_command(tk.command)
        base.estimate()

    return step


def compute_table(
    model: VehicleModel, config: MonitorConfig, gate: GateConfig, duration_s: float, filterpy_ticks: int
) -> str:
    """Mean time per 100 Hz tick of each estimator on one recorded nominal run (this process only)."""
    from benchmarks.filterpy_peer import FilterpyCoupledImm

    ticks = record_run(model, duration_s, seed=_SEED_BASE_NOMINAL - 1)
    warm = min(TIMING_WARMUP_TICKS, len(ticks) // 2)
    short = ticks[: min(warm + filterpy_ticks, len(ticks))]
    n_short = len(short) - warm
    load = os.getloadavg()[0]
    us_imm = _best_time_per_tick(lambda: _pipeline_step(model, config), ticks, warm, TIMING_REPEATS) * 1e6
    us_imm_short = _best_time_per_tick(lambda: _pipeline_step(model, config), short, warm, TIMING_REPEATS) * 1e6
    us_base = _best_time_per_tick(lambda: _baseline_step(model, config, gate), ticks, warm, TIMING_REPEATS) * 1e6
    us_peer = math.inf
    d_mu = d_mu_last = 0.0
    d_x = np.zeros(model.n_states)
    for repeat in range(FILTERPY_REPEATS):
        peer = FilterpyCoupledImm(model, config.fdi)
        pipe = FdiPipeline(model, config)
        t_peer = 0.0
        for k, tk in enumerate(short):
            t0 = time.perf_counter()
            peer.tick(tk.samples, tk.command.delta_rad)
            peer.estimate()
            if k >= warm:
                t_peer += time.perf_counter() - t0
            if repeat == 0:  # sanity check against the pipeline on the same data (untimed)
                pipe.on_samples(tk.samples)
                pipe.on_command(tk.command)
                d_mu_last = float(np.max(np.abs(peer.probabilities() - pipe.probabilities())))
                d_mu = max(d_mu, d_mu_last)
                d_x = np.maximum(d_x, np.abs(peer.estimate() - pipe.estimate()))
        us_peer = min(us_peer, t_peer / max(1, n_short) * 1e6)
    n_long = len(ticks) - warm
    rows = [
        [f"IMM pipeline (FdiPipeline, numba kernels), ticks {warm}-{len(ticks) - 1}", n_long, f"{us_imm:.0f}", "1.0"],
        [f"IMM pipeline, ticks {warm}-{len(short) - 1}", n_short, f"{us_imm_short:.0f}", "1.0"],
        [f"chi-square baseline (one KF), ticks {warm}-{len(ticks) - 1}", n_long, f"{us_base:.0f}",
         f"{us_base / us_imm:.2f}"],
        [f"filterpy IMMEstimator bank, ticks {warm}-{len(short) - 1}", n_short, f"{us_peer:.0f}",
         f"{us_peer / us_imm_short:.1f}"],
    ]
    table = md_table(("estimator", "ticks", "us per 100 Hz tick", "relative to IMM"), rows)
    ix = model.state_index
    note = (
        f"\nEach estimator first runs {warm} ticks untimed; best of {TIMING_REPEATS} repeats "
        f"({FILTERPY_REPEATS} for filterpy); 1-min load average {load:.1f} on {os.cpu_count()} CPUs when timing "
        f"started (other load on the machine inflates every number). Speed ratio filterpy / IMM pipeline: "
        f"**{us_peer / us_imm_short:.1f}x** on the same {n_short} ticks. Real-time budget: 10000 us per tick. "
        f"Sanity check of the filterpy bank against the pipeline over ticks 0-{len(short) - 1}: max |difference| "
        f"of any mode probability {d_mu:.2g} ({d_mu_last:.2g} at the last tick), of h {d_x[ix('h')]:.2g} m, of "
        f"theta {math.degrees(d_x[ix('theta')]):.2g} deg (it mixes the sensor banks before their predict "
        "rather than before their update, so it is close to, not identical with, the pipeline)."
    )
    return table + "\n" + note


# --------------------------------------------------------------------------------------------------
# Driver


def _run_all(specs: Sequence[RunSpec], jobs: int, init_args: tuple[str, str, GateConfig],
             scheduler: str | None = None) -> Iterator[RunResult]:
    """Serial with ``--jobs 1`` and no scheduler; else one task per run on a campaign's workers
    (fdi_monitor/runs/campaign.py: ``--scheduler``, or a local Dask cluster, or a process pool)."""
    if jobs <= 1 and scheduler is None:
        _init_worker(*init_args)
        for spec in specs:
            yield run_one(spec)
        return
    with Campaign(scheduler=scheduler, jobs=jobs, init=_init_worker, init_args=init_args) as campaign:
        for _, result in campaign.map_unordered(run_one, specs):
            yield result


def _config_summary(config: MonitorConfig, monitor_path: str) -> str:
    digest = hashlib.sha256(Path(monitor_path).read_bytes()).hexdigest()[:12]
    f, d = config.fdi, config.decision
    shown = Path(monitor_path).resolve()
    with contextlib.suppress(ValueError):
        shown = shown.relative_to(Path(__file__).resolve().parent.parent)
    return (
        f"monitor config `{shown}` (sha256 {digest}): sensor/actuator failure rate "
        f"{f.sensor_failure_rate_per_h:g}/{f.actuator_failure_rate_per_h:g} per h, recovery "
        f"{f.sensor_recovery_rate_per_h:g}/{f.actuator_recovery_rate_per_h:g} per h, "
        f"noisy x{f.noisy_variance_factor:g} (of the {f.noisy_variance_of}'s noise), "
        f"Q scale {f.process_noise_scale:g}; declare p >= {d.declare_probability:g} for {d.declare_confirm_s:g} s "
        f"if then >= {d.declare_strong_probability:g}, else for {d.declare_weak_confirm_s:g} s; "
        f"clear p < {d.clear_probability:g} for {d.clear_confirm_s:g} s"
    )


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.fdi_montecarlo", description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=None, help="runs per failure (default 12; quick: 1)")
    p.add_argument("--nominal-hours", type=float, default=None, help="nominal flight, h (default 1.0; quick: 60 s)")
    p.add_argument("--nominal-run-s", type=float, default=None, help="length of one nominal run, s (default 600)")
    p.add_argument("--duration", type=float, default=None, help="length of a failure run, s (default 20)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: CPU count; quick: 1)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler to run on (default: a local Dask cluster of --jobs, if dask is installed)")
    p.add_argument("--filterpy-ticks", type=int, default=None, help="ticks timed for filterpy (default 300)")
    p.add_argument("--out", type=Path, default=None, help=f"Markdown output (default {DEFAULT_OUT})")
    p.add_argument("--quick", action="store_true", help="tiny version for a smoke test (2 failures, 1 seed)")
    p.add_argument("--cases", choices=CASE_SETS, default="all", help="which failures to fly (default all)")
    p.add_argument("--only", action="append", default=[],
                   help="fly only the failures whose name starts with this (repeatable), e.g. 'actuator:coll_L'")
    p.add_argument("--no-compute", action="store_true", help="skip the compute (timing) table")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--vehicle", default=str(DEFAULT_VEHICLE), help="vehicle model file")
    p.add_argument("--monitor", default=str(DEFAULT_MONITOR), help="monitor configuration file")
    p.add_argument("--gate-probability", type=float, default=GateConfig.gate_probability)
    p.add_argument("--gate-window-s", type=float, default=GateConfig.window_s)
    p.add_argument("--gate-declare-fraction", type=float, default=GateConfig.declare_fraction)
    p.add_argument("--gate-clear-fraction", type=float, default=GateConfig.clear_fraction)
    args = p.parse_args(argv)
    q = args.quick
    args.seeds = args.seeds if args.seeds is not None else (1 if q else 12)
    args.nominal_hours = args.nominal_hours if args.nominal_hours is not None else (60.0 / 3600.0 if q else 1.0)
    args.nominal_run_s = args.nominal_run_s if args.nominal_run_s is not None else (60.0 if q else 600.0)
    args.duration = args.duration if args.duration is not None else (12.0 if q else 20.0)
    args.jobs = args.jobs if args.jobs is not None else (1 if q else (os.cpu_count() or 1))
    args.filterpy_ticks = args.filterpy_ticks if args.filterpy_ticks is not None else (50 if q else 300)
    args.out = args.out if args.out is not None else (QUICK_OUT if q else DEFAULT_OUT)
    if args.seeds < 1:
        p.error("--seeds must be >= 1")
    if args.duration <= ONSET_WINDOW_S[1]:
        p.error(f"--duration must exceed the latest onset ({ONSET_WINDOW_S[1]} s)")
    return args


def main(argv: Sequence[str] | None = None) -> str:
    """Run the benchmark; print the report and write it to ``--out``. Returns the report."""
    args = parse_args(argv)
    wall0 = time.perf_counter()
    model = load_vehicle(args.vehicle)
    config = load_monitor_config(args.monitor, n_states=model.n_states)
    gate = GateConfig(
        gate_probability=args.gate_probability,
        window_s=args.gate_window_s,
        declare_fraction=args.gate_declare_fraction,
        clear_fraction=args.gate_clear_fraction,
    )
    every_case = failure_cases(model, args.cases)
    chosen = list(enumerate(every_case))
    if args.only:
        chosen = [(i, c) for i, c in chosen if any(c.name.startswith(o) for o in args.only)]
    if args.quick:  # the smoke test's two cases, numbered 0 and 1 as they always were (its seeds and onsets)
        chosen = list(enumerate(c for _, c in chosen if c.name in ("sensor:air_data no_signal",
                                                                    "actuator:lon_L floating")))
    cases = tuple(c for _, c in chosen)
    specs = make_runs(cases, args.seeds, args.duration, args.nominal_hours, args.nominal_run_s,
                      numbers=[i for i, _ in chosen])

    compute = "(skipped: --no-compute)" if args.no_compute else compute_table(
        model, config, gate, args.duration, args.filterpy_ticks)

    results: list[RunResult] = []
    iterator = _run_all(specs, args.jobs, (args.vehicle, args.monitor, gate), args.scheduler)
    if not args.no_progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, total=len(specs), unit="run", desc="fdi monte-carlo", file=sys.stderr)
    for r in iterator:
        results.append(r)
    results.sort(key=lambda r: (r.spec.case_index is not None, r.spec.case_index or 0, r.spec.seed))

    scores: dict[Estimator, list[CaseScore]] = {e: [CaseScore() for _ in cases] for e in ESTIMATORS}
    for r in results:
        if r.spec.case is None or r.spec.case_index is None or r.spec.onset_s is None:
            continue
        for e in ESTIMATORS:
            scores[e][r.spec.case_index].add(r.spec.case, r.spec.onset_s, r.spec.duration_s, r.outcomes[e].declarations,
                                          r.outcomes[e].seen_t_s)

    ticks = sum(r.ticks for r in results)
    run_cpu = sum(r.wall_s for r in results)
    wall = time.perf_counter() - wall0
    n_nominal = sum(r.spec.case is None for r in results)
    nominal_h = sum(r.spec.duration_s for r in results if r.spec.case is None) / 3600.0
    windows = base_windows(model, gate)
    cmd = "python -m benchmarks.fdi_montecarlo " + " ".join(sys.argv[1:] if argv is None else argv)
    report = "\n".join([
        "# FDI Monte-Carlo: IMM pipeline vs chi-square-gated Kalman filter",
        "",
        f"Command: `{cmd.strip()}`  ",
        f"{len(cases)} failures x {args.seeds} seeds of {args.duration:g} s (onset uniform in "
        f"[{ONSET_WINDOW_S[0]:g}, {ONSET_WINDOW_S[1]:g}] s, fault to the end of the run) + {n_nominal} nominal runs "
        f"({nominal_h:.2f} h); plant derivative scatter {DERIVATIVE_SCATTER:g}; hover, then a "
        f"{CLIMB_RATE_MPS:g} m/s climb command from {CLIMB_START_S:g} s (nominal runs alternate it with a pure "
        f"hover). {len(results)} runs, {ticks} ticks, {run_cpu:.0f} s of worker time on {args.jobs} process(es); "
        f"wall time {wall:.0f} s.  ",
        _config_summary(config, args.monitor) + ".  ",
        f"Baseline gate: chi-square {gate.gate_probability:g} quantile of the sensor's dimension; declared at "
        f">= {gate.declare_fraction:g} rejected of a {gate.window_s:g} s window, cleared at <= "
        f"{gate.clear_fraction:g} (window, declare, clear in samples: {windows}).",
        "",
        "Columns: *detect* = a declaration on the failed target at or after onset; *ident* = on the failed "
        "target with the right mode; delays are to the first such declaration, over the runs that had one; "
        "*any alarm* = any declaration at all after onset; *false* = declarations before onset plus those on "
        "other targets after onset (per run, and per hour of those runs); *seen* (IMM only) = the failed "
        "target's bank put at least the declare probability on its failure hypotheses *together* at some "
        "time after onset (the failure is visible to the IMM even when no single mode reaches the threshold, "
        "so nothing is declared); a run *diverged* when an estimate's error exceeded "
        f"{DIVERGED_H_M:g} m in h or {math.degrees(DIVERGED_ANGLE_RAD):g} deg in an Euler angle.",
        "",
        "## IMM pipeline (FdiPipeline)",
        "",
        failure_table(cases, scores["imm"], imm=True),
        "",
        "## Baseline: one Kalman filter with chi-square innovation gating (EKF2/EKF3 test ratio)",
        "",
        "It cannot identify a mode (ident rate 0 by construction) nor name an actuator: in actuator rows any "
        "declaration is on a sensor, i.e. a false declaration on another target.",
        "",
        failure_table(cases, scores["baseline"], imm=False),
        "",
        "## False declarations per hour of flight",
        "",
        false_table(results, scores),
        "",
        "Nominal-run declarations by target:",
        "",
        nominal_breakdown(results),
        "",
        "## Held events (IMM): sensor failures another declared failure keeps from being declared",
        "",
        held_table(results),
        "",
        "## RMS estimation error during the failure windows (onset to end of run)",
        "",
        rms_table(results),
        "",
        "The baseline never resets its state to a sensor it has been rejecting (EKF2/EKF3 do, after a "
        "timeout): once its estimate has drifted away from a healthy sensor's readings it keeps rejecting "
        "them (lock-out); the *diverged* columns count such runs.",
        "",
        "## Compute (one recorded nominal run, this process, per 100 Hz tick)",
        "",
        compute,
        "",
    ])
    print(report)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report)
    print(f"Wall time {wall:.1f} s; written to {args.out}", file=sys.stderr)
    return report


def held_table(results: Sequence[RunResult]) -> str:
    """The IMM's held events (decision.held_events) per failure, the rows that have any: a held event names a
    sensor failure that another declared failure keeps from being declared, so in these single-failure runs
    every one on another target is that failure's effect, not a second failure."""
    # per failure (or nominal flight): each run's held events on its failed target and on the others
    groups: dict[str, list[tuple[list[Declaration], list[Declaration]]]] = {}
    for r in results:
        target = None if r.spec.case is None else r.spec.case.target
        held = r.outcomes["imm"].held
        groups.setdefault("(nominal)" if r.spec.case is None else r.spec.case.name, []).append(
            ([d for d in held if d.target == target], [d for d in held if d.target != target]))
    rows = []
    total = 0
    for name, group in groups.items():
        n = len(group)
        other = [d for _, others in group for d in others]
        total += len(other) + sum(len(own) for own, _ in group)
        if not other and not any(own for own, _ in group):
            continue
        modes = Counter(f"{d.target.removeprefix('sensor:')} {d.mode}" for d in other)
        rows.append([name, n, _rate(sum(bool(own) for own, _ in group), n),
                     _rate(sum(bool(others) for _, others in group), n), f"{len(other) / n:.2f}",
                     ", ".join(f"{m} x{k}" for m, k in modes.most_common(3))])
    hours = sum(r.spec.duration_s for r in results) / 3600.0
    if not rows:
        return f"No held events in {hours:.2f} h of flight."
    return "\n".join([md_table(("failure", "runs", "held on its target", "runs held on another",
                                 "held on another /run", "most held"), rows), "",
                      f"Held events in all: {total} in {hours:.2f} h of flight."])


def base_windows(model: VehicleModel, gate: GateConfig) -> str:
    """The baseline's per-sensor window sizes, as text."""
    sizes = ChiSquareGatedKf(model, FdiConfig(), gate).window_sizes()
    return ", ".join(f"{name} {w}/{d}/{c}" for name, (w, d, c) in sizes.items())


if __name__ == "__main__":
    main()
