"""``eagle-eye-sitl``: the bundled Eagle-Eye simulator, live on MAVLink or offline."""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from fdi_monitor.argtypes import config_file, seed_arg
from fdi_monitor.config import (
    DEFAULT_SCENARIOS,
    DEFAULT_SITL_CONFIG,
    DEFAULT_VEHICLE,
    load_scenario,
    load_toml,
    load_vehicle,
    read_signing_key,
)
from fdi_monitor.errors import ConfigError, FdiError

if TYPE_CHECKING:
    from fdi_monitor.model.scenario import Scenario
    from fdi_monitor.model.vehicle import VehicleModel
    from sim_bridge.endpoint import SitlOptions

DEFAULT_SCENARIO = DEFAULT_SCENARIOS / "nominal.toml"
REJECT_COUNTERS = ("bad_data", "unsigned_rejected", "bad_signature", "unknown_msgid", "truncated", "decode_error")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="eagle-eye-sitl",
        description="Eagle-Eye tiltrotor SITL: a linear hover model with multirate sensors and fault injection, "
        "speaking MAVLink 2 (sysid 1, compid 1).",
    )
    p.add_argument("--scenario", type=config_file, help="scenario file; the SITL exits after its duration_s. "
                   "Without one it flies the manoeuvre of config/scenarios/nominal.toml until stopped")
    p.add_argument("--out", action="append", metavar="URL",
                   help="MAVLink link (repeatable): udpout:HOST:PORT, udpin:HOST:PORT, tcpin:HOST:PORT, tcp:HOST:PORT "
                   "(default udpout:127.0.0.1:14550)")
    p.add_argument("--speedup", type=float, default=1.0, help="run K times faster than real time (default 1)")
    p.add_argument("--tlog", type=Path, help="record everything sent and received to this tlog")
    p.add_argument("--seed", type=seed_arg, help="override the scenario's seed")
    p.add_argument("--vehicle", type=config_file, default=DEFAULT_VEHICLE, help="vehicle model file")
    p.add_argument("--config", type=config_file, default=DEFAULT_SITL_CONFIG,
                   help="SITL configuration: [allow] who may send external control and commands "
                   "(default config/sitl.toml: control from self:191 = the vehicle's own sysid, commands from 255:*)")
    p.add_argument("--external-timeout-s", type=float, default=0.25,
                   help="vehicle time without SET_ACTUATOR_CONTROL_TARGET before the built-in FCS takes back "
                   "control (default 0.25 s)")
    p.add_argument("--offline", action="store_true",
                   help="no link: fly the scenario as fast as possible, print a summary and save a plot")
    p.add_argument("--plot", type=Path, default=Path("sitl-report/sitl.png"),
                   help="with --offline: where to save the plot (default sitl-report/sitl.png)")
    p.add_argument("--signing-key", type=Path,
                   help="32-byte MAVLink 2 signing key file (raw or 64 hex digits): sign what the SITL sends and "
                   "reject unsigned or wrongly signed input (commands, external control)")
    p.add_argument("--vehicles", type=int, default=1, metavar="N",
                   help="fly N vehicles (1..250) on the same links: vehicle k has system id k and seed seed + k - 1 "
                   "(default 1)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return _run(args)
    except FdiError as exc:
        print(f"eagle-eye-sitl: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _run(args: argparse.Namespace) -> int:
    from fdi_monitor.mavlink.url import parse_url
    from sim_bridge.endpoint import SitlOptions, SitlServer, parse_sitl_config
    from sim_bridge.plants import make_simulation

    # Everything is validated before anything is started (no socket, no tlog, no plot): a bad file is a
    # ConfigError naming the file and the item, a bad connection string a LinkError; both exit 2.
    urls = args.out or ["udpout:127.0.0.1:14550"]
    if not args.offline:
        for url in urls:
            parse_url(url)
    if args.vehicles != 1 and args.offline:
        raise ConfigError("--vehicles: a fleet flies on links only (not with --offline)")
    from sim_bridge.fleet import MAX_VEHICLES

    if not 1 <= args.vehicles <= MAX_VEHICLES:
        raise ConfigError(f"--vehicles: expected 1..{MAX_VEHICLES}, got {args.vehicles}")
    allow = parse_sitl_config(load_toml(args.config), source=str(args.config))
    model = load_vehicle(args.vehicle)
    scenario_path = args.scenario or DEFAULT_SCENARIO
    scenario = load_scenario(scenario_path, model.sensor_channels(), model.actuators.names)
    sim = make_simulation(model, scenario, seed=args.seed)
    if args.offline:
        from sim_bridge.offline import fly, plot, summary

        record = fly(sim)
        print(summary(sim, record))
        print(f"plot: {plot(sim, record, args.plot)}")
        return 0
    options = SitlOptions(
        speedup=args.speedup,
        run_to_end=args.scenario is not None,
        external_timeout_s=args.external_timeout_s,
        tlog=args.tlog,
        allow=allow,
        signing_key=None if args.signing_key is None else read_signing_key(args.signing_key),
    )
    if args.vehicles > 1:
        return _run_fleet(args, model, scenario, sim.seed, options, urls)
    server = SitlServer(sim, options)
    print(f"eagle-eye-sitl: scenario {scenario.name!r}, seed {sim.seed}, speedup {args.speedup:g}, "
          f"links {', '.join(urls)}; {allow}{'; signed' if options.signing_key else ''}", flush=True)
    asyncio.run(server.serve(urls))
    rejected = {k: v for k, v in server.link_counters().items() if k in REJECT_COUNTERS and v}
    print(f"eagle-eye-sitl: stopped at t={sim.t_s:.2f} s; counters {server.counters}; rejected input {rejected}",
          flush=True)
    return 0


def _run_fleet(args: argparse.Namespace, model: VehicleModel, scenario: Scenario, seed: int,
               options: SitlOptions, urls: list[str]) -> int:
    from sim_bridge.endpoint import SitlServer
    from sim_bridge.fleet import FleetServer
    from sim_bridge.sim import Simulation

    vehicles = [SitlServer(Simulation(model, scenario, seed=seed + k - 1), options, sysid=k)
                for k in range(1, args.vehicles + 1)]
    fleet = FleetServer(vehicles)
    print(f"eagle-eye-sitl: fleet of {args.vehicles} vehicles (sysid 1..{args.vehicles}, seeds {seed}.."
          f"{seed + args.vehicles - 1}), scenario {scenario.name!r}, speedup {args.speedup:g}, "
          f"links {', '.join(urls)}; {options.allow}", flush=True)
    asyncio.run(fleet.serve(urls))
    rejected = {k: v for k, v in fleet.link_counters().items() if k in REJECT_COUNTERS and v}
    print(f"eagle-eye-sitl: fleet stopped at t={vehicles[0].sim.t_s:.2f} s; counters {fleet.vehicle_counters()}; "
          f"fleet {fleet.counters}; rejected input {rejected}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
