"""What healthy flight says about the dead-sensor hypotheses: the evidence each one gathers per sample.

    .venv/bin/python -m benchmarks.dead_channel_evidence [--runs 6] [--duration-s 600] [--monitor FILE]
                                                         [--out FILE]

A dead channel (``no_signal``, ``channel:<c>``) reads noise about zero. A healthy channel whose true value
sits near zero reads the same, and when the filter's prediction of it is broader than the sensor's own
noise (a velocity the accelerometer does not measure, driven by turbulence between two GPS samples), "it
reads zero" is the *sharper* explanation of such a reading: the hypothesis then gains evidence from healthy
data. Whether it does is a property of the data and the model, not of the decision thresholds; this
measures it.

Flown: the Monte-Carlo's nominal runs (:mod:`benchmarks.fdi_montecarlo`: the same seeds, the hover-to-climb at
2.5 m/s alternating with a pure hover, 5 % plant derivative scatter), ``--runs`` of ``--duration-s``. After
every sample past the filter's warm-up, each dead-sensor hypothesis's log-likelihood of the sample less its
bank's nominal model's (:meth:`fdi_monitor.fdi.imm.CoupledImm.own_log_likelihoods`: each model with its own
state, as the IMM weighs them). Per hypothesis: the mean per sample and per second (positive: healthy flight
drifts toward it), the share of samples that favour it, and the largest gain within any 2 s (from its prior,
about 1e-3 per mode, a hypothesis needs about 9 nats to reach the declaring 0.9). Also, per channel, the
nominal model's predictive spread at the sample (``S / R`` with ``S = C P C' + R``, median) against the dead
channel's modelled noise (``x R``), and whether that spread is honest (the mean normalised innovation squared,
``(z - z_hat)^2 / S``: 1 for a consistent filter). At a true value of zero, a dead channel modelled at ``f`` R
beats a healthy prediction of spread ``s`` R on average when ``ln f + 1/f < ln s + 1``.

Results: ``benchmarks/results/dead_channel_evidence.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import hashlib
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.fdi_montecarlo import (
    _SEED_BASE_NOMINAL,
    CLIMB_START_S,
    DERIVATIVE_SCATTER,
    NOMINAL_CLIMB_RATES_MPS,
    md_table,
)
from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, load_monitor_config, load_vehicle
from fdi_monitor.fdi.hypotheses import build_banks
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.fdi.samples import ActuatorCommand
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.scenario import Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from sim_bridge.sim import Simulation

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "dead_channel_evidence.md"
WINDOW_S = 2.0
#: a 2-s gain this large takes a hypothesis from its prior (about 1e-3) to about 0.13 (9 nats reach 0.9)
GAIN_NATS = 5.0


@dataclass
class Evidence:
    """One dead-sensor hypothesis's per-sample log-likelihood ratios against its bank's nominal model."""

    sensor: str
    label: str
    rate_hz: float
    dead_factor: float                       # its dead channels' modelled noise, x R (the smallest)
    llr: list[float]
    best_window: float = -np.inf             # largest sum over any WINDOW_S of one run
    crossings: int = 0                       # times the WINDOW_S sum rose to GAIN_NATS or above

    def add_run(self, t_s: np.ndarray, llr: np.ndarray) -> None:
        self.llr.extend(llr.tolist())
        if llr.size:
            c = np.concatenate(([0.0], np.cumsum(llr)))
            start = np.searchsorted(t_s, t_s - WINDOW_S, side="right")
            gain = c[1:] - c[start]
            self.best_window = max(self.best_window, float(np.max(gain)))
            above = gain >= GAIN_NATS
            self.crossings += int(above[0]) + int(np.count_nonzero(above[1:] & ~above[:-1]))


def fly(model: VehicleModel, config: MonitorConfig, run: int, duration_s: float,
        table: dict[tuple[str, str], Evidence], spread: dict[tuple[str, str], list[float]],
        nis: dict[tuple[str, str], list[float]]) -> int:
    """One nominal run; adds every dead-sensor hypothesis's evidence to ``table``; returns its ticks."""
    scenario = Scenario(
        name="nominal", duration_s=duration_s, seed=_SEED_BASE_NOMINAL + run,
        manoeuvre=Manoeuvre(climb_start_s=CLIMB_START_S,
                            climb_rate_mps=NOMINAL_CLIMB_RATES_MPS[run % len(NOMINAL_CLIMB_RATES_MPS)]),
        plant=PlantOptions(derivative_scatter=DERIVATIVE_SCATTER),
    )
    sim = Simulation(model, scenario)
    pipe = FdiPipeline(model, config)
    imm = pipe.imm
    r = [np.square(s.sigma) * config.fdi.channel_variance_scale(s.name, s.size) for s in model.sensors]
    per_run: dict[tuple[str, str], tuple[list[float], list[float]]] = {k: ([], []) for k in table}
    n_ticks = round(duration_s * model.spec.base_rate_hz) + 1
    for _ in range(n_ticks):
        out = sim.tick()
        for sample in out.samples:
            s = model.sensor(sample.sensor)
            bank = imm.sensor_banks[s.index]
            pipe.advance_to(sample.t_s)  # predicted to the sample (what on_sample does first)
            if out.t_s >= config.fdi.warmup_s:   # the nominal model's prediction, before the update
                m = bank.first
                S = np.diag(s.C @ imm.P[m] @ s.C.T) + r[s.index]
                innovation = sample.z - s.predict(imm.x[m], imm.u_eff[m])
                for c, name in enumerate(s.channels):
                    spread[(s.name, name)].append(float(S[c] / r[s.index][c]))
                    nis[(s.name, name)].append(float(innovation[c] ** 2 / S[c]))
            pipe.on_sample(sample)
            if out.t_s < config.fdi.warmup_s:
                continue
            ll = imm.own_log_likelihoods(s.index)
            for i, hyp in enumerate(bank.hypotheses):
                key = (s.name, hyp.label)
                if key in per_run:
                    per_run[key][0].append(sample.t_s)
                    per_run[key][1].append(float(ll[i] - ll[0]))
        pipe.on_command(ActuatorCommand(out.t_s, out.command_rad))
    for key, (ts, llr) in per_run.items():
        table[key].add_run(np.asarray(ts), np.asarray(llr))
    return n_ticks


def dead_hypotheses(model: VehicleModel, config: MonitorConfig) -> dict[tuple[str, str], Evidence]:
    """Every sensor bank's ``no_signal`` and ``channel:<c>`` hypotheses, with their dead channels' noise as
    the banks model it (the variance factor on R of the channels they zero)."""
    out: dict[tuple[str, str], Evidence] = {}
    for bank in build_banks(model, config.fdi):
        if bank.sensor_index is None or bank.channel_health is None or bank.channel_variance is None:
            continue  # the actuator bank
        s = model.sensors[bank.sensor_index]
        for row, h in enumerate(bank.hypotheses):
            if h.label == "no_signal" or h.label.startswith("channel:"):
                dead = bank.channel_health[row] == 0.0
                factor = float(np.min(bank.channel_variance[row][dead]))
                out[(s.name, h.label)] = Evidence(s.name, h.label, s.rate_hz, factor, [])
    return out


def report(table: dict[tuple[str, str], Evidence], spread: dict[tuple[str, str], list[float]],
           nis: dict[tuple[str, str], list[float]], header: str, hours: float) -> str:
    rows = []
    for (sensor, label), ev in table.items():
        llr = np.asarray(ev.llr)
        channel = label.partition(":")[2]
        s = f"{np.median(spread[(sensor, channel)]):.2f}" if channel else "n/a"
        consistency = f"{np.mean(nis[(sensor, channel)]):.2f}" if channel else "n/a"
        mean = float(np.mean(llr)) if llr.size else float("nan")
        rows.append((f"sensor:{sensor} {label}", llr.size, f"{ev.dead_factor:g}", s, consistency, f"{mean:+.3f}",
                     f"{mean * ev.rate_hz:+.2f}", f"{np.mean(llr > 0):.0%}", f"{ev.best_window:+.1f}",
                     f"{ev.crossings} ({ev.crossings / hours:.1f})"))
    headers = ("hypothesis", "samples", "dead noise (x R)", "healthy spread S/R (median)", "NIS (mean)",
               "mean nats / sample", "nats / s", "samples favouring it", f"largest gain in {WINDOW_S:g} s (nats)",
               f"{WINDOW_S:g}-s gains >= {GAIN_NATS:g} nats (per h)")
    return header + "\n\n" + md_table(headers, rows) + "\n"


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=6, help="nominal runs, the Monte-Carlo's seeds (default 6)")
    p.add_argument("--duration-s", type=float, default=600.0,
                   help="length of each run, s (default 600: 6 runs are the Monte-Carlo's nominal hour)")
    p.add_argument("--vehicle", default=str(DEFAULT_VEHICLE))
    p.add_argument("--monitor", default=str(DEFAULT_MONITOR))
    p.add_argument("--out", default=str(DEFAULT_OUT), help="Markdown output ('-': stdout only)")
    args = p.parse_args(argv)
    if args.runs < 1:
        p.error(f"--runs: expected >= 1, got {args.runs}")
    if not args.duration_s > 10.0:
        p.error(f"--duration-s: expected > 10, got {args.duration_s:g}")
    return args


def main(argv: Sequence[str] | None = None) -> str:
    args = parse_args(argv)
    model = load_vehicle(args.vehicle)
    config = load_monitor_config(args.monitor, n_states=model.n_states, sensors=[s.name for s in model.sensors])
    table = dead_hypotheses(model, config)
    spread: dict[tuple[str, str], list[float]] = {(s.name, c): [] for s in model.sensors for c in s.channels}
    nis: dict[tuple[str, str], list[float]] = {(s.name, c): [] for s in model.sensors for c in s.channels}
    wall0 = time.monotonic()
    ticks = sum(fly(model, config, j, args.duration_s, table, spread, nis) for j in range(args.runs))
    shown = Path(args.monitor).resolve()
    with contextlib.suppress(ValueError):
        shown = shown.relative_to(Path(__file__).resolve().parent.parent)
    digest = hashlib.sha256(Path(args.monitor).read_bytes()).hexdigest()[:12]
    argv_shown = " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    header = (
        f"`python -m benchmarks.dead_channel_evidence {argv_shown}` "
        f"({datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, {time.monotonic() - wall0:.0f} s wall): "
        f"{args.runs} nominal runs of {args.duration_s:g} s ({ticks} ticks; the Monte-Carlo's seeds "
        f"{_SEED_BASE_NOMINAL}..{_SEED_BASE_NOMINAL + args.runs - 1}, climbing at "
        f"{NOMINAL_CLIMB_RATES_MPS[0]:g} m/s and hovering in turn), monitor config `{shown}` (sha256 {digest})."
    )
    text = report(table, spread, nis, header, args.runs * args.duration_s / 3600.0)
    print(text)
    if args.out != "-":
        Path(args.out).write_text(text)
    return text


if __name__ == "__main__":
    main()
