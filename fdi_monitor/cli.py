"""``fdi-monitor``: the IMM-KF failure detection and identification monitor."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from fdi_monitor.argtypes import config_file, positive_float, seed_arg
from fdi_monitor.config import (
    DEFAULT_SCENARIOS,
    DEFAULT_VEHICLE,
    load_monitor_config,
    load_scenario,
    load_sensor_map,
    load_vehicle,
    monitor_config_for,
    read_signing_key,
)
from fdi_monitor.control.probe import DEFAULT_PROBE, PROBE_MODES
from fdi_monitor.errors import ConfigError, FdiError

if TYPE_CHECKING:
    from fdi_monitor.mavlink.sensor_map import SensorMap
    from fdi_monitor.model.monitor_config import MonitorConfig
    from fdi_monitor.model.scenario import Scenario
    from fdi_monitor.model.vehicle import VehicleModel


def report_dir_arg(text: str) -> Path:
    """``--out DIR``: a directory to write the report into (created if missing); an existing file there
    is refused before anything runs."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a directory (the report is a directory)")
    return path


def _broker(text: str) -> tuple[str, int]:
    """argparse type of ``--mqtt``: ``HOST[:PORT]`` (port 1..65535, default 1883)."""
    host, sep, port_text = text.rpartition(":") if ":" in text else (text, "", "")
    if not host or (sep and not (port_text.isdigit() and 1 <= int(port_text) <= 65535)):
        raise argparse.ArgumentTypeError(f"expected HOST[:PORT] with a port in 1..65535, got {text!r}")
    return host, int(port_text) if sep else 1883


PROBE_HELP = (f"the MM-FTC's probe on the actuators it barely moves (flaperons, elevator, cyclics in hover): off, "
              f"auto (while the FDI is unsure of one), always (default {DEFAULT_PROBE}; amplitude and frequency: "
              "[probe] of the monitor configuration)")
CONFIG_HELP = ("monitor configuration file (default: <vehicle>-monitor.toml beside the vehicle file if there is one, "
               "else the bundled config/monitor.toml)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fdi-monitor", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="plant + FDI in-process, deterministic, faster than real time")
    sim.add_argument("--scenario", type=config_file, required=True, help="scenario file (config/scenarios/*.toml)")
    sim.add_argument("--out", type=report_dir_arg, required=True, help="report directory (created)")
    sim.add_argument("--seed", type=seed_arg, help="override the scenario's seed")
    sim.add_argument("--no-plots", action="store_true", help="write result.json and indicators.csv only")
    sim.add_argument("--controller", choices=("mm-ftc", "nominal", "oracle", "fcs"), default="mm-ftc",
                     help="who flies: mm-ftc (posterior-blended LQRs on the FDI estimate, default), nominal "
                     "(the no-failure LQR on the same estimate), oracle (the true failure's LQR from onset), "
                     "fcs (the SITL's built-in FCS on the true state)")
    sim.add_argument("--probe", choices=PROBE_MODES, default=DEFAULT_PROBE, help=PROBE_HELP)
    sim.add_argument("--vehicle", type=config_file, default=DEFAULT_VEHICLE, help="vehicle model file")
    sim.add_argument("--config", type=config_file, help=CONFIG_HELP)
    rp = sub.add_parser("replay", help="run the FDI pipeline on a recorded .tlog and write the report files")
    rp.add_argument("tlog", type=Path, nargs="+",
                    help="the log (8-byte big-endian microsecond stamp + packet per record); several: one report "
                    "each in DIR/<name>/ and DIR/summary.json, run as a campaign")
    rp.add_argument("--out", type=report_dir_arg, required=True, help="report directory (created)")
    rp.add_argument("--scheduler", metavar="ADDRESS",
                    help="several logs: the Dask scheduler to run them on (default: a local cluster of --jobs)")
    rp.add_argument("--jobs", type=int, help="several logs: local worker processes (default: CPU count; 1: serial)")
    rp.add_argument("--no-plots", action="store_true")
    rp.add_argument("--sysid", type=int, default=1, help="the vehicle's MAVLink system id (default 1)")
    rp.add_argument("--compid", type=int, default=1, help="the vehicle's component id (default 1)")
    rp.add_argument("--vehicle", type=config_file, default=DEFAULT_VEHICLE)
    rp.add_argument("--config", type=config_file, help=CONFIG_HELP)

    run = sub.add_parser("run", help="the live monitor on a MAVLink link")
    run.add_argument("--link", required=True,
                     help="udpin:HOST:PORT | udpout:HOST:PORT | tcpin:HOST:PORT | tcp:HOST:PORT")
    run.add_argument("--config", type=config_file, help=CONFIG_HELP)
    run.add_argument("--vehicle", type=config_file, default=DEFAULT_VEHICLE)
    run.add_argument("--ftc", action="store_true", help="stream SET_ACTUATOR_CONTROL_TARGET from the MM-FTC")
    run.add_argument("--probe", choices=PROBE_MODES, help=f"with --ftc: {PROBE_HELP}")
    run.add_argument("--out", action="append", default=[], metavar="URL",
                     help="extra link (repeatable, e.g. a GCS) that gets a copy of events, indicators and heartbeats")
    run.add_argument("--scenario", type=config_file,
                     help="with --ftc: track this scenario's climb-rate command (default: hover)")
    run.add_argument("--mqtt", metavar="HOST[:PORT]", type=_broker, help="also publish to this MQTT broker")
    run.add_argument("--tlog", type=Path, help="record everything sent and received")
    run.add_argument("--signing-key", type=Path, help="32-byte MAVLink 2 signing key file (raw, or 64 hex digits)")
    run.add_argument("--sysid", default="1", metavar="IDS",
                     help="the vehicle's system id (default 1), or a fleet: ranges and lists such as 1-20 or "
                     "1-20,31 (one pipeline per vehicle on the one link)")
    run.add_argument("-v", "--verbose", action="store_true")

    demo = sub.add_parser("demo", help="SITL + live monitor with MM-FTC on the paper's combined scenario")
    demo.add_argument("--speedup", type=positive_float, default=1.0, help="run K times faster than real time")
    demo.add_argument("--scenario", type=config_file,
                      help="scenario to fly (default: the paper's combined one; required with --vehicle)")
    demo.add_argument("--vehicle", type=config_file, help="vehicle file (default: the bundled Eagle-Eye)")
    demo.add_argument("--config", type=config_file, help=CONFIG_HELP)
    demo.add_argument("--out", type=report_dir_arg, default=Path("demo-report"),
                      help="report directory (default demo-report); a previous demo report there is replaced, "
                      "any other non-empty directory is refused")
    demo.add_argument("--no-plots", action="store_true")

    mdl = sub.add_parser("model", help="generate a vehicle file: model jsbsim AIRCRAFT (trim + linearise)")
    mdl.add_argument("source", choices=("jsbsim",), help="where the model comes from")
    mdl.add_argument("aircraft", help="a JSBSim aircraft shipped with the jsbsim wheel (c172x, J3Cub, ...)")
    mdl.add_argument("--speed-kt", type=positive_float, default=100.0, help="calibrated airspeed (default 100)")
    mdl.add_argument("--altitude-ft", type=float, default=3000.0, help="altitude above sea level (default 3000)")
    mdl.add_argument("--out", type=Path, required=True, help="vehicle file to write (replaced only on success)")
    mdl.add_argument("--timeout-s", type=positive_float, default=60.0, help="bound on the trim (default 60)")
    return p


def _load_configuration(
    vehicle_path: Path, config_path: Path | None, scenario_path: Path | None
) -> tuple[VehicleModel, MonitorConfig, SensorMap, Scenario | None]:
    """Every configuration file a command uses, validated before anything is started (no socket,
    subprocess, output directory or tlog yet): the vehicle model (shapes, names, rates, stabilisability,
    the controller bank), the monitor configuration with its ``[sensor_map]``, and the scenario.
    Raises :class:`~fdi_monitor.errors.ConfigError` naming the file and the item. Without
    ``config_path``, the vehicle's own monitor configuration (:func:`~fdi_monitor.config.monitor_config_for`)."""
    if config_path is None:
        config_path = monitor_config_for(vehicle_path)
    model = load_vehicle(vehicle_path)
    config = load_monitor_config(config_path, n_states=model.n_states, sensors=model.sensor_channels(),
                                 actuators=model.actuators.names)
    sensor_map = load_sensor_map(config_path, model)
    scenario = None
    if scenario_path is not None:
        scenario = load_scenario(scenario_path, model.sensor_channels(), model.actuators.names)
    return model, config, sensor_map, scenario


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "simulate":
            return _simulate(args)
        if args.command == "replay":
            if len(args.tlog) > 1 or args.scheduler is not None or args.jobs is not None:
                from fdi_monitor.runs.replay_many import run_replay_many_cli

                return run_replay_many_cli(args)
            from fdi_monitor.runs.replay import run_replay_cli

            args.tlog = args.tlog[0]
            return run_replay_cli(args)
        if args.command == "run":
            return _run(args)
        if args.command == "demo":
            return _demo(args)
        if args.command == "model":
            from fdi_monitor.jsbsim.generate import generate

            out = generate(args.aircraft, args.speed_kt, args.altitude_ft, args.out, timeout_s=args.timeout_s)
            print(f"wrote {out}")
            return 0
    except FdiError as exc:
        print(f"fdi-monitor: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # stdout closed early (`fdi-monitor replay ... | head`): not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 0
    return 2


def _simulate(args: argparse.Namespace) -> int:
    from fdi_monitor.runs import report
    from fdi_monitor.runs.metrics import control_metrics, metrics
    from fdi_monitor.runs.simulate import run_simulation

    model, config, _, scenario = _load_configuration(args.vehicle, args.config, args.scenario)
    assert scenario is not None  # --scenario is required
    seed = scenario.seed if args.seed is None else args.seed
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)  # before the run: a long simulation must not fail at its end
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create the report directory ({exc.strerror or exc})") from exc
    started = time.perf_counter()
    trace = run_simulation(model, config, scenario, seed=seed, controller=args.controller, probe=args.probe)
    wall = time.perf_counter() - started
    m = metrics(model, trace)
    m["control"] = control_metrics(model, trace, scenario.manoeuvre)
    m["wall_time_s"] = round(wall, 3)
    report.write_result(out, scenario=scenario.name, seed=seed, duration_s=scenario.duration_s, trace=trace, metrics=m)
    report.write_indicators(out, trace)
    probe = "" if args.controller == "fcs" else f", probe {args.probe}"
    title = f"{scenario.name} (seed {seed}, {args.controller}{probe})"
    figures = [] if args.no_plots else report.write_figures(out, model, trace, title)
    print(f"scenario {scenario.name!r} seed {seed}, controller {args.controller}{probe}: "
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

    from fdi_monitor.live.service import MonitorService, ServiceOptions
    from fdi_monitor.mavlink.url import parse_url

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from fdi_monitor.live.fleet import parse_sysids

    sysids = parse_sysids(args.sysid)
    if args.probe is not None and not args.ftc:
        raise ConfigError(f"--probe {args.probe}: the probe is the MM-FTC's; it needs --ftc")
    args.probe = args.probe or DEFAULT_PROBE
    for url in (args.link, *args.out):
        parse_url(url)  # a bad connection string fails here, before the tlog is created
    model, config, sensor_map, scenario = _load_configuration(args.vehicle, args.config, args.scenario)
    if len(sysids) > 1:
        return _run_fleet(args, sysids, model, config, sensor_map, scenario)
    args.sysid = sysids[0]
    manoeuvre = None if scenario is None else scenario.manoeuvre
    mqtt = None
    if args.mqtt:
        from fdi_monitor.live.mqtt import MqttOptions

        host, port = args.mqtt
        mqtt = MqttOptions(host=host, port=port, sysid=args.sysid)
    options = ServiceOptions(
        link=args.link, ftc=args.ftc, probe=args.probe, manoeuvre=manoeuvre, tlog=args.tlog, vehicle_sysid=args.sysid,
        signing_key=None if args.signing_key is None else read_signing_key(args.signing_key), mqtt=mqtt,
        mirrors=tuple(args.out),
    )
    service = MonitorService(model, config, sensor_map, options)
    service.on_event = lambda e: print(f"t={e.t_s:7.2f} s  {e.action:8s} {e.target} {e.mode} p={e.probability:.2f}",
                                       flush=True)
    print(f"fdi-monitor: watching {args.link} (vehicle sysid {args.sysid}){' with MM-FTC' if args.ftc else ''}",
          flush=True)
    asyncio.run(service.run())
    print(f"fdi-monitor: stopped at vehicle t={service.pipeline.t_s:.2f} s; {len(service.events)} events, "
          f"{service.total_drops()} inputs dropped", flush=True)
    return 0


def _run_fleet(args: argparse.Namespace, sysids: tuple[int, ...], model: VehicleModel, config: MonitorConfig,
               sensor_map: SensorMap, scenario: Scenario | None) -> int:
    import asyncio

    from fdi_monitor.live.fleet import FleetService
    from fdi_monitor.live.service import ServiceOptions

    mqtt = None
    if args.mqtt:
        from fdi_monitor.live.mqtt import MqttOptions

        host, port = args.mqtt
        mqtt = MqttOptions(host=host, port=port, sysid=sysids[0])  # each vehicle gets its own sysid
    options = ServiceOptions(
        link=args.link, ftc=args.ftc, probe=args.probe, manoeuvre=None if scenario is None else scenario.manoeuvre,
        tlog=args.tlog,
        signing_key=None if args.signing_key is None else read_signing_key(args.signing_key), mqtt=mqtt,
        mirrors=tuple(args.out),
    )
    fleet = FleetService(model, config, sensor_map, options, sysids, on_event=lambda k, e: print(
        f"vehicle {k}: t={e.t_s:7.2f} s  {e.action:8s} {e.target} {e.mode} p={e.probability:.2f}", flush=True))
    print(f"fdi-monitor: watching {args.link} (fleet of {len(sysids)} vehicles, sysid {args.sysid})"
          f"{' with MM-FTC' if args.ftc else ''}", flush=True)
    asyncio.run(fleet.run())
    for k, v in fleet.vehicles.items():
        print(f"fdi-monitor: vehicle {k} stopped at vehicle t={v.pipeline.t_s:.2f} s; {len(v.events)} events, "
              f"{v.total_drops()} inputs dropped, {v.counters['restarts']} restarts, "
              f"{sum(v.decoder.seen.values())} messages read", flush=True)
    print(f"fdi-monitor: fleet stopped; {sum(len(v.events) for v in fleet.vehicles.values())} events, "
          f"{fleet.total_drops()} inputs dropped (fleet {dict(fleet.counters)})", flush=True)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from fdi_monitor.runs.demo import run_demo

    # Validated here, in the parent, before the SITL subprocess starts (it loads the same bundled vehicle
    # and the same scenario file) and before the report directory is replaced.
    if args.vehicle is not None and args.scenario is None:
        raise ConfigError("demo --vehicle: give --scenario too (the default scenario is the Eagle-Eye's)")
    vehicle = DEFAULT_VEHICLE if args.vehicle is None else args.vehicle
    scenario_path = DEFAULT_SCENARIOS / "paper-combined.toml" if args.scenario is None else args.scenario
    model, config, sensor_map, scenario = _load_configuration(vehicle, args.config, scenario_path)
    if scenario is None:
        raise ConfigError(f"{scenario_path}: no scenario loaded")
    run_demo(model, config, sensor_map, scenario_path, scenario, speedup=args.speedup, out=args.out,
             plots=not args.no_plots, vehicle_path=args.vehicle)
    return 0


if __name__ == "__main__":
    sys.exit(main())
