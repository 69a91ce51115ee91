"""FTC table on the JSBSim c172x: mm-ftc vs nominal vs oracle for each actuator failure.

    .venv/bin/python -m benchmarks.jsbsim_ftc [--seeds N]

Each actuator failure (surfaces floating = zero deflection and stuck, engine out = throttle floating)
at 5 s of a 15 s run in light turbulence (cruise, then a 2 m/s climb command from 3 s), flown by each
controller through :func:`fdi_monitor.runs.simulate.run_simulation`; scored by its control metrics
(climb-rate RMS error from onset, largest attitude, stability: attitude < 30 deg and perturbation
speeds < 20 m/s). Appends a table to ``benchmarks/results/jsbsim.md`` (``--out``) and prints it.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from fdi_monitor.config import load_monitor_config, load_vehicle
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.runs.metrics import control_metrics
from fdi_monitor.runs.simulate import run_simulation

ROOT = Path(__file__).resolve().parent.parent
VEHICLE = ROOT / "config" / "vehicles" / "c172x.toml"
MONITOR = ROOT / "config" / "vehicles" / "c172x-monitor.toml"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "jsbsim.md")
    args = p.parse_args(argv)
    model = load_vehicle(VEHICLE)
    config = load_monitor_config(MONITOR, n_states=model.n_states, sensors=[s.name for s in model.sensors])
    failures = [(a, "floating") for a in model.actuators.names] + [
        (a, "stuck") for a in model.actuators.names if a != "throttle"]
    lines = ["## FTC on the c172x (light turbulence)", "",
             f"`.venv/bin/python -m benchmarks.jsbsim_ftc --seeds {args.seeds}`: failure at 5 s of 15 s, a 2 m/s "
             "climb command from 3 s. Per controller: climb-rate RMS error from onset (m/s, median over seeds), "
             "largest attitude (deg, median), runs stable.", "",
             "| failure | mm-ftc climb err / att / stable | nominal | oracle |", "|---|---|---|---|"]
    for actuator, mode in failures:
        cells = []
        for controller in ("mm-ftc", "nominal", "oracle"):
            errs, atts, stable = [], [], 0
            for seed in range(1, args.seeds + 1):
                scenario = Scenario(name="jsbsim-ftc", duration_s=15.0, seed=seed,
                                    manoeuvre=Manoeuvre(climb_start_s=3.0, climb_rate_mps=2.0),
                                    plant=PlantOptions(kind="jsbsim", turbulence="light"),
                                    faults=(FaultSpec(f"actuator:{actuator}", mode, 5.0),), source="<benchmark>")
                trace = run_simulation(model, config, scenario, seed=seed, controller=controller)  # type: ignore[arg-type]
                c = control_metrics(model, trace, scenario.manoeuvre)
                errs.append(float(c["climb_rate_rms_error_mps"]))  # type: ignore[arg-type]
                atts.append(float(c["max_attitude_deg"]))  # type: ignore[arg-type]
                stable += bool(c["stable"])
            cells.append(f"{statistics.median(errs):.2f} / {statistics.median(atts):.1f} / {stable}/{args.seeds}")
        name = "engine out" if (actuator, mode) == ("throttle", "floating") else f"{actuator} {mode}"
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    with args.out.open("a") as f:
        f.write("\n" + text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
