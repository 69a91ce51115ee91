"""MM-FTC benchmark: every single floating actuator and the paper's combined scenario, flown by each
controller over several seeds; stuck actuators (which the FDI does not model) as a robustness case.

    .venv/bin/python -m benchmarks.ftc [--seeds N] [--jobs J] [--quick]

Controllers: ``mm-ftc`` (posterior-blended LQRs on the FDI estimate), ``nominal`` (the no-failure LQR on
the same estimate), ``oracle`` (the true failure's LQR from onset; for a stuck actuator its floating
model). Metrics per run (fdi_monitor.runs.metrics.control_metrics): climb-rate RMS error from onset to the
end, max attitude, max altitude error against the commanded profile, stable (attitude < 30 deg and body
speeds < 20 m/s throughout).
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import time
from dataclasses import replace
from pathlib import Path

from fdi_monitor.config import DEFAULT_SCENARIOS, load_monitor_config, load_scenario, load_vehicle
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import ACTUATORS
from fdi_monitor.runs.metrics import control_metrics
from fdi_monitor.runs.simulate import run_simulation

CONTROLLERS = ("mm-ftc", "nominal", "oracle")
RESULTS = Path(__file__).resolve().parent / "results" / "ftc.md"


def cases(duration_s: float) -> list[tuple[str, Scenario]]:
    base = Scenario(
        name="ftc",
        duration_s=duration_s,
        seed=0,
        manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=2.5),
        plant=PlantOptions(derivative_scatter=0.05),
        source="benchmarks/ftc.py",
    )
    out = [(f"{a} floating", replace(base, faults=(FaultSpec(f"actuator:{a}", "floating", 3.0),))) for a in ACTUATORS]
    combined = load_scenario(DEFAULT_SCENARIOS / "paper-combined.toml",
                             {"gyro": ("p", "q", "r"), "accel": ("ay", "az"), "ahrs": ("phi", "theta", "psi"),
                              "gps": ("vn", "ve"), "air_data": ("h", "hdot", "tas")}, ACTUATORS)
    out.append(("paper-combined", replace(combined, plant=PlantOptions(derivative_scatter=0.05))))
    out += [(f"{a} stuck", replace(base, faults=(FaultSpec(f"actuator:{a}", "stuck", 3.0),))) for a in ACTUATORS]
    return out


def _run(job: tuple[str, Scenario, str, int]) -> tuple[str, str, int, dict[str, object]]:
    name, scenario, controller, seed = job
    model = load_vehicle()
    config = load_monitor_config()
    trace = run_simulation(model, config, scenario, seed=seed, controller=controller)  # type: ignore[arg-type]
    return name, controller, seed, control_metrics(model, trace, scenario.manoeuvre)


def table(results: list[tuple[str, str, int, dict[str, object]]], names: list[str]) -> str:
    lines = [
        "| case | controller | stable | climb-rate RMS error, m/s (mean / worst) | vs oracle | max attitude, deg "
        "(mean / worst) | max altitude error, m (mean / worst) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in names:
        oracle = [float(m["climb_rate_rms_error_mps"]) for n, c, _, m in results if n == name and c == "oracle"]
        ref = statistics.mean(oracle) if oracle else float("nan")
        for controller in CONTROLLERS:
            rows = [m for n, c, _, m in results if n == name and c == controller]
            if not rows:
                continue
            climb = [float(m["climb_rate_rms_error_mps"]) for m in rows]
            att = [float(m["max_attitude_deg"]) for m in rows]
            alt = [float(m["max_altitude_error_m"]) for m in rows]
            stable = sum(bool(m["stable"]) for m in rows)
            lines.append(
                f"| {name} | {controller} | {stable}/{len(rows)} | {statistics.mean(climb):.3f} / {max(climb):.3f} "
                f"| {statistics.mean(climb) / ref:.2f}x | {statistics.mean(att):.1f} / {max(att):.1f} "
                f"| {statistics.mean(alt):.2f} / {max(alt):.2f} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--duration-s", type=float, default=20.0)
    p.add_argument("--quick", action="store_true", help="two cases, one seed, 8 s: a smoke run")
    args = p.parse_args(argv)
    all_cases = cases(8.0 if args.quick else args.duration_s)
    if args.quick:
        all_cases = [c for c in all_cases if c[0] in ("coll_L floating", "lon_L stuck")]
    seeds = range(1, 2 if args.quick else args.seeds + 1)
    jobs = [(n, replace(s, seed=seed), c, seed) for n, s in all_cases for c in CONTROLLERS for seed in seeds]
    started = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        results = []
        for i, r in enumerate(pool.imap_unordered(_run, jobs), 1):
            results.append(r)
            print(f"\r{i}/{len(jobs)} runs", end="", flush=True)
    print()
    names = [n for n, _ in all_cases]
    text = (
        f"MM-FTC benchmark: {len(names)} cases x {len(CONTROLLERS)} controllers x {len(seeds)} seeds, "
        f"{all_cases[0][1].duration_s:g} s hover-to-climb (climb 2.5 m/s from 2 s), failure from 3 s "
        f"(paper-combined: lon_L 3-10 s, gps 3.5-16 s), 5 % plant derivative scatter. "
        f"Wall time {time.perf_counter() - started:.0f} s.\n\n" + table(results, names) + "\n"
    )
    print(text)
    if not args.quick:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
