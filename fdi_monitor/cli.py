"""``fdi-monitor``: the IMM-KF failure detection and identification monitor."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, load_monitor_config, load_scenario, load_vehicle
from fdi_monitor.core.errors import FdiError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fdi-monitor", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="plant + FDI in-process, deterministic, faster than real time")
    sim.add_argument("--scenario", type=Path, required=True, help="scenario file (config/scenarios/*.toml)")
    sim.add_argument("--out", type=Path, required=True, help="report directory (created)")
    sim.add_argument("--seed", type=int, help="override the scenario's seed")
    sim.add_argument("--no-plots", action="store_true", help="write result.json and indicators.csv only")
    sim.add_argument("--controller", choices=("mm-ftc", "nominal", "oracle", "fcs"), default="mm-ftc",
                     help="who flies: mm-ftc (posterior-blended LQRs on the FDI estimate, default), nominal "
                     "(the no-failure LQR on the same estimate), oracle (the true failure's LQR from onset), "
                     "fcs (the SITL's built-in FCS on the true state)")
    sim.add_argument("--vehicle", type=Path, default=DEFAULT_VEHICLE, help="vehicle model file")
    sim.add_argument("--config", type=Path, default=DEFAULT_MONITOR, help="monitor configuration file")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "simulate":
            return _simulate(args)
    except FdiError as exc:
        print(f"fdi-monitor: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 2


def _simulate(args: argparse.Namespace) -> int:
    from fdi_monitor import report
    from fdi_monitor.simulate import control_metrics, metrics, run_simulation

    model = load_vehicle(args.vehicle)
    config = load_monitor_config(args.config, n_states=model.n_states)
    scenario = load_scenario(args.scenario, model.sensor_channels(), model.actuators.names)
    seed = scenario.seed if args.seed is None else args.seed
    started = time.perf_counter()
    trace = run_simulation(model, config, scenario, seed=seed, controller=args.controller)
    wall = time.perf_counter() - started
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    m = metrics(model, trace)
    m["control"] = control_metrics(model, trace, scenario.manoeuvre)
    m["wall_time_s"] = round(wall, 3)
    report.write_result(out, scenario=scenario.name, seed=seed, duration_s=scenario.duration_s, trace=trace, metrics=m)
    report.write_indicators(out, trace)
    title = f"{scenario.name} (seed {seed}, {args.controller})"
    figures = [] if args.no_plots else report.write_figures(out, model, trace, title)
    print(f"scenario {scenario.name!r} seed {seed}, controller {args.controller}: "
          f"{scenario.duration_s:g} s simulated in {wall:.2f} s")
    for e in trace.events:
        print(f"  t={e.t_s:7.2f} s  {e.action:8s} {e.target} {e.mode} p={e.probability:.3f}")
    for row in m["faults"]:  # type: ignore[attr-defined]
        delay = f"declared after {row['delay_s']:.2f} s" if row.get("detected") else "NOT declared"
        clear = f", cleared {row['clear_delay_s']:+.2f} s after recovery" if "clear_delay_s" in row else ""
        print(f"  fault {row['target']} {row['mode']}: {delay}{clear}")
    print(f"  false declarations: {len(m['false_declarations'])}")  # type: ignore[arg-type]
    rms = m.get("rms_error_in_failure")
    if isinstance(rms, dict) and rms.get("h_m") is not None:
        print(f"  RMS error during failures: altitude {rms['h_m']:.2f} m, roll {rms['phi_deg']:.2f}, "
              f"pitch {rms['theta_deg']:.2f}, yaw {rms['psi_deg']:.2f} deg")
    c = m["control"]
    if isinstance(c, dict) and c:
        print(f"  control: climb-rate RMS error {c['climb_rate_rms_error_mps']:.3f} m/s, max attitude "
              f"{c['max_attitude_deg']:.1f} deg, max altitude error {c['max_altitude_error_m']:.2f} m, "
              f"{'stable' if c['stable'] else 'NOT stable'}")
    print(f"report: {out}/ (result.json, indicators.csv{''.join(', ' + p.name for p in figures)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
