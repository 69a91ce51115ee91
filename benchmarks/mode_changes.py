"""Mode changes per fault and the named mode at onset: what a pilot sees (issue 13, decisions).

Run from the repository root::

    .venv/bin/python -m benchmarks.mode_changes [--seeds N]

Each case is one fault (onset 4.37 s + 0.37 s per seed, to the end of a 20 s hover-to-climb, 4 %
plant derivative scatter, the MM-FTC flying) through :func:`fdi_monitor.runs.simulate.run_simulation`,
the code path of ``fdi-monitor simulate``. Per case: declarations on the failed target (so mode changes
= declarations - runs), runs whose first declared mode is the injected one, the delay of that first
declaration, and declarations on other targets after onset.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, load_monitor_config, load_vehicle
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.runs.simulate import run_simulation

CASES: tuple[tuple[str, str, dict[str, object], str], ...] = (
    ("sensor:accel", "noisy", {"scale": 10.0}, "noisy"),
    ("sensor:ahrs", "no_signal", {}, "no_signal"),
    ("sensor:gyro", "noisy", {"scale": 10.0}, "noisy"),
    ("sensor:ahrs", "channel", {"channel": "theta"}, "channel:theta"),
    ("sensor:gyro", "no_signal", {}, "no_signal"),
    ("sensor:air_data", "noisy", {"scale": 10.0}, "noisy"),
)


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.mode_changes", description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=8)
    args = p.parse_args(argv)
    model = load_vehicle(DEFAULT_VEHICLE)
    config = load_monitor_config(DEFAULT_MONITOR)
    n = args.seeds
    print("| failure | runs | declarations on target | mode changes | first mode right | delay median / max (s) "
          "| other targets |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for target, mode, options, label in CASES:
        total = right = others = 0
        delays: list[float] = []
        for seed in range(1, n + 1):
            onset = 4.0 + 0.37 * seed
            fault = FaultSpec(target, mode, onset, **options)  # type: ignore[arg-type]
            sc = Scenario(name="modes", duration_s=20.0, seed=seed, manoeuvre=Manoeuvre(2.0, 2.5),
                          plant=PlantOptions(0.04), faults=(fault,))
            trace = run_simulation(model, config, sc, seed=seed, controller="mm-ftc")
            after = [e for e in trace.events if e.action == "declared" and e.t_s >= onset]
            on = [e for e in after if e.target == target]
            total += len(on)
            others += len([e for e in after if e.target != target and e.mode != "stale"])
            if on and on[0].mode == label:
                right += 1
                delays.append(on[0].t_s - onset)
        delays.sort()
        med = f"{delays[len(delays) // 2]:.2f} / {delays[-1]:.2f}" if delays else "n/a"
        print(f"| {target} {label} | {n} | {total} | {total - n} | {right}/{n} | {med} | {others} |", flush=True)


if __name__ == "__main__":
    main()
