"""Probing on the JSBSim c172x: the rudder (and stuck aileron) with and without the designed probe.

    .venv/bin/python -m benchmarks.jsbsim_probe [--seeds N] [--nominal-runs K] [--jobs J] [--out FILE]

What is flown: ``fdi-monitor simulate``'s code path (:func:`fdi_monitor.runs.simulate.run_simulation`) on
the JSBSim c172x (``config/vehicles/c172x.toml``, its monitor file ``c172x-monitor.toml`` with its
``[probe]``), the MM-FTC flying, cruise at 100 kt then a 2 m/s climb command from 3 s, 15 s runs, light
and moderate turbulence. Failure runs: rudder floating, rudder stuck, aileron stuck, from an onset drawn
uniformly in [4, 8] s to the end; nominal runs of ``--nominal-run-s`` (60 s) for the false declarations
and the probe's cost in nominal flight. Every run is flown with the same seed (turbulence, sensor noise,
onset) with ``--probe off`` and ``--probe always``.

Scores: the first declaration on the failed target with the right mode (and its delay from onset), a
declaration on it in another mode, declarations on other targets or before onset; the probe's cost as
the per-seed difference against ``off`` of the climb-rate RMS error (m/s), the roll/pitch RMS (deg) and
the heading RMS (deg) from onset (nominal: the whole run).
"""

from __future__ import annotations

import argparse
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from fdi_monitor.config import load_monitor_config, load_vehicle
from fdi_monitor.control.ftc import design_gains
from fdi_monitor.control.probe import design_probe
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.runs.metrics import control_metrics
from fdi_monitor.runs.simulate import run_simulation

ROOT = Path(__file__).resolve().parent.parent
VEHICLE = ROOT / "config" / "vehicles" / "c172x.toml"
MONITOR = ROOT / "config" / "vehicles" / "c172x-monitor.toml"
CASES = (("rudder", "floating"), ("rudder", "stuck"), ("aileron", "stuck"))
PROBES = ("off", "always")

#: (case index or -1 for nominal, turbulence, seed, probe, duration)
Job = tuple[int, str, int, str, float]


def onset(seed: int) -> float:
    return round(float(np.random.default_rng(seed).uniform(4.0, 8.0)), 2)


def _run(job: Job) -> tuple[Job, dict[str, object]]:
    ci, turbulence, seed, probe, duration_s = job
    model = load_vehicle(VEHICLE)
    config = load_monitor_config(MONITOR, n_states=model.n_states, sensors=model.sensor_channels(),
                                 actuators=model.actuators.names)
    nominal = ci < 0
    faults = () if nominal else (FaultSpec(f"actuator:{CASES[ci][0]}", CASES[ci][1], onset(seed)),)
    manoeuvre = Manoeuvre(climb_start_s=10.0 if nominal else 3.0, climb_rate_mps=2.0)
    scenario = Scenario(name="jsbsim-probe", duration_s=duration_s, seed=seed, manoeuvre=manoeuvre,
                        plant=PlantOptions(kind="jsbsim", turbulence=turbulence), faults=faults,
                        source="benchmarks/jsbsim_probe.py")
    trace = run_simulation(model, config, scenario, seed=seed, controller="mm-ftc", probe=probe)
    c = control_metrics(model, trace, manoeuvre)
    start = 0.0 if nominal else faults[0].start_s
    assert trace.x_true is not None
    after = trace.t_s >= start
    psi = trace.x_true[after, model.state_index("psi")]
    declared = [(round(e.t_s - start, 3), e.target, e.mode) for e in trace.events
                if e.action == "declared" and e.mode != "stale"]
    return job, {
        "declared": declared,
        "climb": float(c["climb_rate_rms_error_mps"]),  # type: ignore[arg-type]
        "attitude": float(c["attitude_rms_error_deg"]),  # type: ignore[arg-type]
        "heading": float(np.degrees(np.sqrt(np.mean(psi ** 2)))),
        "stable": bool(c["stable"]),
    }


def _cost(rows: dict[str, list[dict[str, object]]], key: str) -> str:
    on, off = rows["always"], rows["off"]
    d = [float(a[key]) - float(b[key]) for a, b in zip(on, off, strict=True)]  # type: ignore[arg-type]
    return f"{statistics.mean(float(r[key]) for r in on):.3f} ({statistics.mean(d):+.3f} / {max(d):+.3f})"  # type: ignore[arg-type]


def report(done: list[tuple[Job, dict[str, object]]], *, seeds: int, nominal_runs: int, nominal_run_s: float,
           wall_s: float) -> str:
    model = load_vehicle(VEHICLE)
    config = load_monitor_config(MONITOR, n_states=model.n_states, sensors=model.sensor_channels())
    design = design_probe(model, design_gains(model, model.spec.controller)[0], config.probe)
    names = model.actuators.names
    probed = ", ".join(f"{names[j]} {a:.3f} of travel at {f:g} Hz" for j, a, f in
                       zip(design.targets, design.amplitudes_rad, design.frequencies_hz, strict=True)) or "none"
    natural = ", ".join(f"{n} {v:.3g}" for n, v in zip(names, design.natural_information_per_s, strict=True))
    lines = [f"`.venv/bin/python -m benchmarks.jsbsim_probe --seeds {seeds} --nominal-runs {nominal_runs}` "
             f"({wall_s:.0f} s wall). MM-FTC, 15 s runs, onset uniform in [4, 8] s, climb 2 m/s from 3 s. "
             f"Probe design (c172x-monitor.toml [probe]): natural information per s {natural}; probed: {probed}.",
             "",
             "| failure | turbulence | probe | right mode declared | median delay (s) | other mode on it | other "
             "targets / before onset (runs) | climb-rate RMS err, m/s (extra vs off: mean / worst) | roll/pitch "
             "RMS, deg (extra) | heading RMS, deg (extra) |",
             "|---|---|---|---:|---:|---:|---|---|---|---|"]
    by: dict[tuple[int, str, str], list[dict[str, object]]] = {}
    for (ci, turb, _seed, probe, _d), row in sorted(done, key=lambda item: item[0][2]):
        by.setdefault((ci, turb, probe), []).append(row)
    for ci, (actuator, mode) in enumerate(CASES):
        for turb in ("light", "moderate"):
            rows = {p: by.get((ci, turb, p), []) for p in PROBES}
            if not rows["off"]:
                continue
            target = f"actuator:{actuator}"
            for p in PROBES:
                right, wrong, other = [], 0, 0
                for r in rows[p]:
                    decl = r["declared"]
                    hits = [d for d in decl if d[1] == target and d[0] >= 0]  # type: ignore[attr-defined]
                    good = [d for d in hits if d[2] == mode]
                    if good:
                        right.append(good[0][0])
                    wrong += bool(hits) and not good
                    other += any(d[1] != target or d[0] < 0 for d in decl)  # type: ignore[attr-defined]
                n = len(rows[p])
                med = f"{statistics.median(right):.2f}" if right else "n/a"
                cost = [_cost(rows, k) if p == "always" else "-" for k in ("climb", "attitude", "heading")]
                lines.append(f"| {actuator} {mode} | {turb} | {p} | {len(right)}/{n} | {med} | {wrong} | {other} of "
                             f"{n} | {' | '.join(cost)} |")
    lines += ["", f"Nominal flight: {nominal_runs} runs of {nominal_run_s:g} s per turbulence level and setting (climb "
              "2 m/s from 10 s), MM-FTC.", "",
              "| turbulence | probe | flight (h) | declarations | per hour | which | climb-rate RMS err (extra) | "
              "roll/pitch RMS (extra) | heading RMS (extra) |", "|---|---|---:|---:|---:|---|---|---|---|"]
    for turb in ("light", "moderate"):
        rows = {p: by.get((-1, turb, p), []) for p in PROBES}
        if not rows["off"]:
            continue
        for p in PROBES:
            hours = len(rows[p]) * nominal_run_s / 3600.0
            decl = [d for r in rows[p] for d in r["declared"]]  # type: ignore[attr-defined]
            which = ", ".join(sorted({f"{d[1]} {d[2]}" for d in decl})) or "none"
            cost = [_cost(rows, k) if p == "always" else "-" for k in ("climb", "attitude", "heading")]
            lines.append(f"| {turb} | {p} | {hours:.2f} | {len(decl)} | {len(decl) / hours:.1f} | {which} | "
                         f"{' | '.join(cost)} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=12)
    p.add_argument("--nominal-runs", type=int, default=10)
    p.add_argument("--nominal-run-s", type=float, default=60.0)
    p.add_argument("--turbulence", nargs="+", default=["light", "moderate"])
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = p.parse_args(argv)
    jobs: list[Job] = []
    for turb in args.turbulence:
        level = 0 if turb == "light" else 500
        for ci in range(len(CASES)):
            for s in range(args.seeds):
                jobs += [(ci, turb, 70000 + 1000 * ci + s + level, probe, 15.0) for probe in PROBES]
        for k in range(args.nominal_runs):
            jobs += [(-1, turb, 79000 + k + level, probe, args.nominal_run_s) for probe in PROBES]
    started = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        done = list(pool.map(_run, jobs, chunksize=2))
    text = report(done, seeds=args.seeds, nominal_runs=args.nominal_runs, nominal_run_s=args.nominal_run_s,
                  wall_s=time.perf_counter() - started)
    print(text)
    if args.out is not None:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
