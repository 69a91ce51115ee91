"""``fdi-monitor``: the IMM-KF failure detection and identification monitor."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fdi_monitor.config import (
    DEFAULT_MONITOR,
    DEFAULT_VEHICLE,
    load_monitor_config,
    load_scenario,
    load_vehicle,
    read_signing_key,
)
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
    rp = sub.add_parser("replay", help="run the FDI pipeline on a recorded .tlog and write the report files")
    rp.add_argument("tlog", type=Path, help="the log (8-byte big-endian microsecond stamp + packet per record)")
    rp.add_argument("--out", type=Path, required=True, help="report directory (created)")
    rp.add_argument("--no-plots", action="store_true")
    rp.add_argument("--sysid", type=int, default=1, help="the vehicle's MAVLink system id (default 1)")
    rp.add_argument("--compid", type=int, default=1, help="the vehicle's component id (default 1)")
    rp.add_argument("--vehicle", type=Path, default=DEFAULT_VEHICLE)
    rp.add_argument("--config", type=Path, default=DEFAULT_MONITOR)

    run = sub.add_parser("run", help="the live monitor on a MAVLink link")
    run.add_argument("--link", required=True,
                     help="udpin:HOST:PORT | udpout:HOST:PORT | tcpin:HOST:PORT | tcp:HOST:PORT")
    run.add_argument("--config", type=Path, default=DEFAULT_MONITOR)
    run.add_argument("--vehicle", type=Path, default=DEFAULT_VEHICLE)
    run.add_argument("--ftc", action="store_true", help="stream SET_ACTUATOR_CONTROL_TARGET from the MM-FTC")
    run.add_argument("--out", action="append", default=[], metavar="URL",
                     help="extra link (repeatable, e.g. a GCS) that gets a copy of events, indicators and heartbeats")
    run.add_argument("--scenario", type=Path,
                     help="with --ftc: track this scenario's climb-rate command (default: hover)")
    run.add_argument("--mqtt", metavar="HOST[:PORT]", help="also publish to this MQTT broker")
    run.add_argument("--tlog", type=Path, help="record everything sent and received")
    run.add_argument("--signing-key", type=Path, help="32-byte MAVLink 2 signing key file (raw, or 64 hex digits)")
    run.add_argument("--sysid", type=int, default=1, help="the vehicle's system id (default 1)")
    run.add_argument("-v", "--verbose", action="store_true")

    demo = sub.add_parser("demo", help="SITL + live monitor with MM-FTC on the paper's combined scenario")
    demo.add_argument("--speedup", type=float, default=1.0, help="run K times faster than real time")
    demo.add_argument("--scenario", type=Path, default=DEFAULT_VEHICLE.parent / "scenarios" / "paper-combined.toml")
    demo.add_argument("--out", type=Path, default=Path("demo-report"), help="report directory (default demo-report)")
    demo.add_argument("--no-plots", action="store_true")
    return p


def _sensor_map(config_path: Path, model):  # type: ignore[no-untyped-def]
    from fdi_monitor.config import load_toml
    from fdi_monitor.mavlink.sensor_map import parse_sensor_map

    raw = load_toml(config_path).get("sensor_map")
    return parse_sensor_map(raw, source=str(config_path), model=model)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "simulate":
            return _simulate(args)
        if args.command == "replay":
            from fdi_monitor.replay import run_replay_cli

            return run_replay_cli(args)
        if args.command == "run":
            return _run(args)
        if args.command == "demo":
            return _demo(args)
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


def _run(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from fdi_monitor.service import MonitorService, ServiceOptions

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    model = load_vehicle(args.vehicle)
    config = load_monitor_config(args.config, n_states=model.n_states)
    manoeuvre = None
    if args.scenario is not None:
        manoeuvre = load_scenario(args.scenario, model.sensor_channels(), model.actuators.names).manoeuvre
    mqtt = None
    if args.mqtt:
        from fdi_monitor.mqtt import MqttOptions

        host, _, port = args.mqtt.partition(":")
        mqtt = MqttOptions(host=host, port=int(port) if port else 1883, sysid=args.sysid)
    options = ServiceOptions(
        link=args.link, ftc=args.ftc, manoeuvre=manoeuvre, tlog=args.tlog, vehicle_sysid=args.sysid,
        signing_key=None if args.signing_key is None else read_signing_key(args.signing_key), mqtt=mqtt,
        mirrors=tuple(args.out),
    )
    service = MonitorService(model, config, _sensor_map(args.config, model), options)
    service.on_event = lambda e: print(f"t={e.t_s:7.2f} s  {e.action:8s} {e.target} {e.mode} p={e.probability:.2f}",
                                       flush=True)
    print(f"fdi-monitor: watching {args.link} (vehicle sysid {args.sysid}){' with MM-FTC' if args.ftc else ''}",
          flush=True)
    asyncio.run(service.run())
    print(f"fdi-monitor: stopped at vehicle t={service.pipeline.t_s:.2f} s; {len(service.events)} events, "
          f"{service.total_drops()} inputs dropped", flush=True)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from fdi_monitor.demo import run_demo

    model = load_vehicle()
    config = load_monitor_config(n_states=model.n_states)
    scenario = load_scenario(args.scenario, model.sensor_channels(), model.actuators.names)
    run_demo(model, config, _sensor_map(DEFAULT_MONITOR, model), args.scenario, scenario,
             speedup=args.speedup, out=args.out, plots=not args.no_plots)
    return 0


if __name__ == "__main__":
    sys.exit(main())
