"""Probing benchmark: detection of the excitation-starved actuators against the tracking cost.

    .venv/bin/python -m benchmarks.probe [--seeds N] [--jobs J] [--levels 5,10,20,40] [--quick]

What is flown: ``fdi-monitor simulate``'s code path (:func:`fdi_monitor.runs.simulate.run_simulation`,
MM-FTC, 5 % plant derivative scatter, the hover-to-climb: 2.5 m/s climb command from 2 s), 12 s runs.
Failure runs: each probed actuator (flap_L, flap_R, elev, lon_L, lon_R) floating from an onset drawn
uniformly in [3, 7] s per seed to the end; nominal runs: no fault. Every run is flown with the same seed
(plant scatter, turbulence, sensor noise, onset) at every probe setting: ``off``, ``always`` at each
level of ``probe.information_per_s`` (``--levels``; the designed information rate per second, which
sets each actuator's amplitude, listed in the table) and ``auto`` at the configured level.

Scored with :mod:`fdi_monitor.runs.metrics` (the scorer of ``simulate``): ``metrics()['faults']`` for the
declaration of the right mode (``floating``) on the failed actuator, the delay from onset, also any mode
on the right target (``stuck`` for a floating actuator is the named alternative: a floating actuator is
one stuck at trim); ``false_declarations`` in the nominal runs (and on other targets in the failure
runs); ``control_metrics()`` for the climb-rate RMS error (m/s) and the roll/pitch RMS (deg) from onset
(nominal: the whole run) to the end. The cost is the per-seed difference against the ``off`` run on the
same seed and case (mean and worst).

Cost-only runs: each collective floating (same onsets), whose reconfigured controller needs the
flaperons' travel.

Results: ``benchmarks/results/probe.md`` and ``probe.png`` (``--quick``: stdout only).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from fdi_monitor.config import load_monitor_config, load_vehicle
from fdi_monitor.control.lqr import design_lqr
from fdi_monitor.control.probe import design_probe
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.runs.metrics import control_metrics, metrics
from fdi_monitor.runs.simulate import run_simulation

RESULTS = Path(__file__).resolve().parent / "results"
TARGETS = ("flap_L", "flap_R", "elev", "lon_L", "lon_R")
#: failures of the other actuators, for the cost only: the reconfigured controller then needs the probed
#: actuators' travel (a floating collective's controller rolls with the flaperons)
OTHERS = ("coll_L", "coll_R")
CASES = (*TARGETS, *OTHERS, "nominal")
WITHIN_S = 1.0

Setting = tuple[str, float]           # (mode, information_per_s)
Job = tuple[str, int, Setting, float, float | None]  # case, seed, setting, duration, stuck_near_trim_fraction


def onset_s(seed: int) -> float:
    return float(np.random.default_rng(1000 + seed).uniform(3.0, 7.0))


def scenario(case: str, seed: int, duration_s: float) -> Scenario:
    faults = () if case == "nominal" else (FaultSpec(f"actuator:{case}", "floating", onset_s(seed)),)
    return Scenario(name=f"probe-{case}", duration_s=duration_s, seed=seed,
                    manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=2.5),
                    plant=PlantOptions(derivative_scatter=0.05), faults=faults, source="benchmarks/probe.py")


def _run(job: Job) -> tuple[str, int, Setting, dict[str, object]]:
    case, seed, setting, duration_s, near_trim = job
    mode, level = setting
    model = load_vehicle()
    config = load_monitor_config()
    if near_trim is not None:
        config = replace(config, decision=replace(config.decision, stuck_near_trim_fraction=near_trim))
    if mode != "off":
        config = replace(config, probe=replace(config.probe, information_per_s=level))
    sc = scenario(case, seed, duration_s)
    trace = run_simulation(model, config, sc, seed=seed, controller="mm-ftc", probe=mode)
    m = metrics(model, trace)
    c = control_metrics(model, trace, sc.manoeuvre)
    row: dict[str, object] = {
        "climb": float(c["climb_rate_rms_error_mps"]),  # type: ignore[arg-type]
        "attitude": float(c["attitude_rms_error_deg"]),  # type: ignore[arg-type]
        "finite": bool(np.all(np.isfinite(trace.x_true))) if trace.x_true is not None else False,
        "false": len(m["false_declarations"]),  # type: ignore[arg-type]
        "delay": None, "any_delay": None, "mass_delay": None,
    }
    if case in TARGETS:
        f = m["faults"][0]  # type: ignore[index]
        row["delay"] = f["delay_s"] if f["detected"] else None
        start = sc.faults[0].start_s
        anym = [e.t_s - start for e in trace.events
                if e.action == "declared" and e.target == f"actuator:{case}" and e.t_s >= start]
        row["any_delay"] = round(anym[0], 6) if anym else None
        # the FDI's detection before the naming: the failure mass on the target (every mode) >= the
        # declaration threshold for the confirmation time (what the decisions then take up to
        # decision.mode_wait_s more to name)
        cols = [i for i, name in enumerate(trace.columns) if name.startswith(f"actuator:{case}:")]
        mass = trace.probabilities[:, cols].sum(axis=1)
        confirm = round(config.decision.declare_confirm_s / model.dt_s)
        above = (mass >= config.decision.declare_probability) & (trace.t_s >= start)
        run = np.convolve(above.astype(float), np.ones(confirm + 1), mode="valid") >= confirm + 1
        first = np.flatnonzero(run)
        row["mass_delay"] = round(float(trace.t_s[first[0] + confirm]) - start, 6) if len(first) else None
    if case != "nominal":
        # a declaration on the failed target in another mode is not a false alarm of the probe
        row["false"] = sum(1 for e in m["false_declarations"]  # type: ignore[attr-defined]
                           if e["target"] != f"actuator:{case}")
    return case, seed, setting, row


def _nominal(job: tuple[int, str, float]) -> tuple[int, str, list[dict[str, object]]]:
    """One long fault-free run (odd seeds: pure hover, even: the hover-to-climb) at a probe setting."""
    seed, mode, duration_s = job
    model = load_vehicle()
    config = load_monitor_config()
    sc = replace(scenario("nominal", seed, duration_s),
                 manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=0.0 if seed % 2 else 2.5))
    trace = run_simulation(model, config, sc, seed=seed, controller="mm-ftc", probe=mode)
    return seed, mode, list(metrics(model, trace)["false_declarations"])  # type: ignore[call-overload]


def nominal_flight(hours: float, run_s: float, jobs: int) -> str:
    """False declarations in long nominal flight, off against the default probe on the same seeds."""
    from fdi_monitor.control.probe import DEFAULT_PROBE

    n = max(1, round(hours * 3600.0 / run_s))
    work = [(100 + k, mode, run_s) for k in range(n) for mode in ("off", DEFAULT_PROBE)]
    with multiprocessing.get_context("spawn").Pool(jobs) as pool:
        done = pool.map(_nominal, work)
    lines = [f"### Nominal flight: {n} runs of {run_s:g} s ({n * run_s / 3600:.2f} h per setting; seeds 100-{99 + n}, "
             "odd seeds pure hover, even the hover-to-climb; 5 % scatter, MM-FTC)", "",
             "| probe | false declarations | per hour | which |", "|---|---:|---:|---|"]
    for mode in ("off", DEFAULT_PROBE):
        false = [e for _, m, f in done if m == mode for e in f]
        which = ", ".join(f"{e['target']} {e['mode']} at {e['t_s']:.1f} s" for e in false[:6]) or "none"  # type: ignore[index]
        lines.append(f"| {mode} | {len(false)} | {len(false) / (n * run_s / 3600):.1f} | {which} |")
    return "\n".join(lines)


Partial = tuple[str, str, str, int, tuple[str, float] | None, float, float]


def _partial(job: tuple[str, str, str, int]) -> Partial:
    """One run of a stuck or half-effective actuator: its first declaration (mode, delay), the climb-rate
    RMS error (m/s) and the roll/pitch RMS (deg) from onset."""
    case, mode, probe, seed = job
    model = load_vehicle()
    config = load_monitor_config()
    fault = FaultSpec(f"actuator:{case}", mode, onset_s(seed), scale=0.5 if mode == "loss" else None)
    sc = replace(scenario("nominal", seed, 12.0), faults=(fault,))
    trace = run_simulation(model, config, sc, seed=seed, controller="mm-ftc", probe=probe)
    first = next(((e.mode, round(e.t_s - fault.start_s, 3)) for e in trace.events
                  if e.action == "declared" and e.target == fault.target and e.t_s >= fault.start_s), None)
    c = control_metrics(model, trace, sc.manoeuvre)
    return (case, mode, probe, seed, first, float(c["climb_rate_rms_error_mps"]),  # type: ignore[arg-type]
            float(c["attitude_rms_error_deg"]))  # type: ignore[arg-type]


def partial_failures(seeds: int, jobs: int) -> str:
    """Stuck and 0.5-loss probed actuators (and stuck collectives, for the cost), off against the default
    probe: identification, delay, tracking cost."""
    from fdi_monitor.control.probe import DEFAULT_PROBE

    cases = [(c, mode) for c in TARGETS for mode in ("stuck", "loss")] + [(c, "stuck") for c in OTHERS]
    work = [(c, mode, probe, s) for c, mode in cases for probe in ("off", DEFAULT_PROBE) for s in range(1, seeds + 1)]
    with multiprocessing.get_context("spawn").Pool(jobs) as pool:
        done = pool.map(_partial, work)
    lines = [f"### Stuck and weakened (loss, 0.5 effectiveness) probed actuators: seeds 1-{seeds}, 12 s runs, onset "
             "in [3, 7] s, 5 % scatter, MM-FTC", "",
             "| actuator | fault | probe | right mode declared | median delay (s) | first declarations (mode delay) "
             "| climb-rate RMS error, m/s (extra vs off: mean / worst) | roll/pitch RMS, deg (extra) |",
             "|---|---|---|---:|---:|---|---|---|"]
    by = {(cc, mm, pp, s): (f, cl, at) for cc, mm, pp, s, f, cl, at in done}
    for c, mode in cases:
        for probe in ("off", DEFAULT_PROBE):
            rows = [by[(c, mode, probe, s)] for s in range(1, seeds + 1)]
            base = [by[(c, mode, "off", s)] for s in range(1, seeds + 1)]
            right = [f[1] for f, _, _ in rows if f is not None and f[0] == mode]
            firsts = ", ".join("none" if f is None else f"{f[0]} {f[1]:.2f}" for f, _, _ in rows)
            med = f"{statistics.median(right):.2f}" if right else "n/a"
            dc = [r[1] - b[1] for r, b in zip(rows, base, strict=True)]
            da = [r[2] - b[2] for r, b in zip(rows, base, strict=True)]
            lines.append(f"| {c} | {mode} | {probe} | {len(right)}/{len(rows)} | {med} | {firsts} "
                         f"| {statistics.mean(r[1] for r in rows):.3f} ({statistics.mean(dc):+.3f} / {max(dc):+.3f}) "
                         f"| {statistics.mean(r[2] for r in rows):.2f} ({statistics.mean(da):+.2f} / {max(da):+.2f}) |")
    return "\n".join(lines)


def label(setting: Setting) -> str:
    mode, level = setting
    return "off" if mode == "off" else f"{mode} {level:g}/s"


def amplitudes(levels: list[float]) -> dict[float, str]:
    """Per level: each probed actuator's own amplitude (deg) and the travel scale."""
    model = load_vehicle()
    config = load_monitor_config()
    gain = design_lqr(model, model.spec.controller)
    out = {}
    for level in levels:
        d = design_probe(model, gain, replace(config.probe, information_per_s=level))
        names = [model.actuators.names[j] for j in d.targets]
        out[level] = ", ".join(f"{n} {np.degrees(a):.1f}" for n, a in zip(names, d.amplitudes_rad, strict=True))
        if np.any(d.scales < 1.0):
            out[level] += " (travel-limited: x" + ", x".join(f"{v:.2f}" for v in d.scales) + ")"
    return out


def summarise(results: list[tuple[str, int, Setting, dict[str, object]]], settings: list[Setting]) -> dict:
    by = {(c, s, st): r for c, s, st, r in results}
    seeds = sorted({s for _, s, _, _ in results})
    out: dict = {}
    for st in settings:
        for case in CASES:
            rows = [by[(case, s, st)] for s in seeds if (case, s, st) in by]
            base = [by[(case, s, ("off", 0.0))] for s in seeds if (case, s, ("off", 0.0)) in by]
            d_climb = [r["climb"] - b["climb"] for r, b in zip(rows, base, strict=True)]
            d_att = [r["attitude"] - b["attitude"] for r, b in zip(rows, base, strict=True)]
            delays = [r["delay"] for r in rows if r["delay"] is not None]
            anyd = [r["any_delay"] for r in rows if r["any_delay"] is not None]
            massd = [r["mass_delay"] for r in rows if r["mass_delay"] is not None]
            out[(st, case)] = {
                "runs": len(rows),
                "rate": len(delays) / len(rows) if rows else 0.0,
                "within": sum(1 for d in delays if d <= WITHIN_S) / len(rows) if rows else 0.0,
                "median": statistics.median(delays) if delays else None,
                "worst": max(delays) if delays else None,
                "any_within": sum(1 for d in anyd if d <= WITHIN_S) / len(rows) if rows else 0.0,
                "any_median": statistics.median(anyd) if anyd else None,
                "mass_within": sum(1 for d in massd if d <= WITHIN_S) / len(rows) if rows else 0.0,
                "mass_median": statistics.median(massd) if massd else None,
                "false": sum(int(r["false"]) for r in rows),
                "finite": all(bool(r["finite"]) for r in rows),
                "climb": statistics.mean(r["climb"] for r in rows),
                "attitude": statistics.mean(r["attitude"] for r in rows),
                "d_climb": statistics.mean(d_climb), "d_climb_worst": max(d_climb),
                "d_att": statistics.mean(d_att), "d_att_worst": max(d_att),
            }
    return out


def _f(v: float | None, fmt: str = "{:.2f}") -> str:
    return "n/a" if v is None else fmt.format(v)


def tables(summary: dict, settings: list[Setting]) -> str:
    lines = ["### Detection (declared `floating`; also any mode on the failed actuator, and the failure mass "
             "before the naming)", "",
             "| probe | actuator | runs | declared | within 1.0 s | median / worst delay (s) "
             "| any mode within 1.0 s, median | failure mass >= 0.9 within 1.0 s, median |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for st in settings:
        for case in TARGETS:
            s = summary[(st, case)]
            lines.append(f"| {label(st)} | {case} | {s['runs']} | {s['rate']:.0%} | {s['within']:.0%} "
                         f"| {_f(s['median'])} / {_f(s['worst'])} | {s['any_within']:.0%}, {_f(s['any_median'])} "
                         f"| {s['mass_within']:.0%}, {_f(s['mass_median'])} |")
    lines += ["", "### Tracking cost against `off` on the same seeds (mean / worst of the per-seed differences)", "",
              "| probe | runs | climb-rate RMS error, m/s | extra | attitude RMS, deg | extra | false declarations "
              "(other targets) | finite |",
              "|---|---|---:|---:|---:|---:|---:|---|"]
    for st in settings:
        for group, cases in (("nominal", ("nominal",)), ("failure runs", TARGETS), ("collective floating", OTHERS)):
            rows = [summary[(st, c)] for c in cases]
            n = sum(r["runs"] for r in rows)
            climb = statistics.mean(r["climb"] for r in rows)
            att = statistics.mean(r["attitude"] for r in rows)
            dc = statistics.mean(r["d_climb"] for r in rows)
            dcw = max(r["d_climb_worst"] for r in rows)
            da = statistics.mean(r["d_att"] for r in rows)
            daw = max(r["d_att_worst"] for r in rows)
            false = sum(r["false"] for r in rows)
            fin = all(r["finite"] for r in rows)
            lines.append(f"| {label(st)} | {group} ({n}) | {climb:.4f} | {dc:+.4f} / {dcw:+.4f} | {att:.3f} "
                         f"| {da:+.3f} / {daw:+.3f} | {false} | {'yes' if fin else 'NO'} |")
    return "\n".join(lines)


def plot(summary: dict, settings: list[Setting], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    always = [st for st in settings if st[0] in ("off", "always")]
    x = [st[1] for st in always]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    colours = dict(zip(TARGETS, ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"), strict=True))
    for case in TARGETS:
        axes[0].plot(x, [100 * summary[(st, case)]["within"] for st in always], "o-", color=colours[case],
                     label=f"{case} declared floating")
        axes[0].plot(x, [100 * summary[(st, case)]["mass_within"] for st in always], "x--", color=colours[case],
                     lw=0.8, label=f"{case} failure mass >= 0.9")
        axes[1].plot(x, [summary[(st, case)]["median"] if summary[(st, case)]["median"] is not None else np.nan
                         for st in always], "o-", color=colours[case], label=f"{case} declared floating")
        axes[1].plot(x, [summary[(st, case)]["mass_median"] if summary[(st, case)]["mass_median"] is not None
                         else np.nan for st in always], "x--", color=colours[case], lw=0.8,
                     label=f"{case} failure mass >= 0.9")
    axes[0].axhline(99, color="k", ls=":", lw=0.8)
    axes[0].set_ylabel("within 1.0 s of onset [% of runs]")
    axes[1].axhline(1.0, color="k", ls=":", lw=0.8)
    axes[1].axhline(0.5, color="grey", ls=":", lw=0.8)
    axes[1].set_ylabel("median delay [s] (runs that got there)")
    for group, cases, marker in (("nominal", ("nominal",), "s"), ("failure runs", TARGETS, "o")):
        dc = [statistics.mean(summary[(st, c)]["d_climb"] for c in cases) for st in always]
        da = [statistics.mean(summary[(st, c)]["d_att"] for c in cases) for st in always]
        axes[2].plot(x, dc, f"{marker}-", color="tab:blue", label=f"climb-rate RMS, m/s ({group})")
        axes[2].plot(x, [v / 25.0 for v in da], f"{marker}--", color="tab:red",
                     label=f"attitude RMS / 25, deg ({group})")
    axes[2].axhline(0.02, color="k", ls=":", lw=0.8)
    axes[2].set_ylabel("extra error against off (limit 0.02 m/s, 0.5 deg)")
    for ax in axes:
        ax.set_xlabel("probe information per second (0 = off)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=2 if ax is not axes[2] else 1)
    fig.suptitle("MM-FTC probing, always on: detection of floating actuators against tracking cost "
                 "(Eagle-Eye, 5 % scatter, hover-to-climb)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--duration-s", type=float, default=12.0)
    p.add_argument("--levels", default="10,20,40,80", help="probe.information_per_s levels for 'always'")
    p.add_argument("--quick", action="store_true", help="flap_L and nominal, one seed, one level, 9 s")
    p.add_argument("--nominal-hours", type=float, default=0.0,
                   help="only: this much fault-free flight per setting (off, the default probe), false declarations")
    p.add_argument("--nominal-run-s", type=float, default=300.0)
    p.add_argument("--stuck-near-trim", type=float,
                   help="an experiment: decision.stuck_near_trim_fraction for every run (results to probe_<F>_*)")
    p.add_argument("--partial", action="store_true", help="only: stuck and loss faults of the probed actuators")
    args = p.parse_args(argv)
    if args.partial:
        started = time.perf_counter()
        text = partial_failures(args.seeds, args.jobs)
        text += (f"\n\nCommand: `.venv/bin/python -m benchmarks.probe --partial --seeds {args.seeds} "
                 f"--jobs {args.jobs}`; wall {time.perf_counter() - started:.0f} s.\n")
        print(text)
        (RESULTS / "probe_partial.md").write_text(text)
        return 0
    if args.nominal_hours > 0:
        started = time.perf_counter()
        text = nominal_flight(args.nominal_hours, args.nominal_run_s, args.jobs)
        wall = time.perf_counter() - started
        text += (f"\n\nCommand: `.venv/bin/python -m benchmarks.probe --nominal-hours {args.nominal_hours:g} "
                 f"--nominal-run-s {args.nominal_run_s:g} --jobs {args.jobs}`; wall {wall:.0f} s.\n")
        print(text)
        (RESULTS / "probe_nominal.md").write_text(text)
        return 0
    levels = [float(v) for v in args.levels.split(",")]
    config = load_monitor_config()
    settings: list[Setting] = [("off", 0.0), *(("always", v) for v in levels),
                               ("auto", config.probe.information_per_s)]
    cases = CASES
    seeds = range(1, args.seeds + 1)
    duration = args.duration_s
    if args.quick:
        settings = [("off", 0.0), ("always", levels[-1])]
        cases = ("flap_L", "nominal")
        seeds = range(1, 2)
        duration = 9.0
    jobs: list[Job] = [(c, s, st, duration, args.stuck_near_trim) for c in cases for s in seeds for st in settings]
    started = time.perf_counter()
    results = []
    if args.jobs <= 1:
        results = [_run(j) for j in jobs]
    else:
        with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
            for i, r in enumerate(pool.imap_unordered(_run, jobs), 1):
                results.append(r)
                print(f"\r{i}/{len(jobs)} runs", end="", flush=True)
        print()
    wall = time.perf_counter() - started
    if args.quick:
        for c, s, st, r in sorted(results, key=lambda x: (x[0], x[2])):
            print(c, s, label(st), r)
        return 0
    summary = summarise(results, settings)
    amp = amplitudes([*levels, config.probe.information_per_s])
    text = (
        f"Probing benchmark: {len(TARGETS)} floating actuators + nominal, seeds 1-{args.seeds}, {duration:g} s "
        f"hover-to-climb runs (2.5 m/s from 2 s), onset uniform in [3, 7] s, 5 % plant derivative scatter, "
        f"MM-FTC; {len(jobs)} runs, wall {wall:.0f} s on {args.jobs} processes.\n\n"
        "Command: `.venv/bin/python -m benchmarks.probe "
        f"--seeds {args.seeds} --jobs {args.jobs} --levels {args.levels}`\n\n"
        "Probe amplitudes per level (each probed actuator's own sine, deg; `information_per_s`, the design "
        "target, sets them):\n\n" + "\n".join(f"- {v:g}/s: {amp[v]}" for v in amp) + "\n\n"
        + tables(summary, settings) + "\n"
    )
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "probe" if args.stuck_near_trim is None else f"probe_near_trim_{args.stuck_near_trim:g}"
    if args.stuck_near_trim is not None:
        text = f"Experiment: `decision.stuck_near_trim_fraction = {args.stuck_near_trim:g}` in every run.\n\n" + text
        text = text.replace("--levels", f"--stuck-near-trim {args.stuck_near_trim:g} --levels")
    (RESULTS / f"{stem}_runs.json").write_text(json.dumps(
        [{"case": c, "seed": s, "probe": st[0], "information_per_s": st[1], **r} for c, s, st, r in
         sorted(results, key=lambda x: (x[0], x[1], x[2]))], indent=0) + "\n")
    (RESULTS / f"{stem}_table.md").write_text(text)
    plot(summary, settings, RESULTS / f"{stem}.png")
    print(f"wrote {RESULTS / stem}_table.md, {stem}_runs.json and {stem}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
