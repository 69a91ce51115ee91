"""Where one vehicle's base tick goes, and what a vehicle axis would buy the compiled kernels.

    .venv/bin/python -m benchmarks.kernel_cost [--vehicles 1,10,50] [--repeats 5] [--out FILE]

Two tables, CPU time of this thread (``time.thread_time``: a shared machine's other processes do not
count against it; caches and memory bandwidth they share still do), best of ``--repeats``:

1. **One vehicle's tick**, with the bundled Eagle-Eye and ``config/monitor.toml`` (every bank, 100
   hypotheses): the whole pipeline per base tick (a 10 s hover-to-climb with two sensor failures through
   the one drive step, as ``benchmarks/fleet.py`` measures it), then each compiled step called from
   Python on the filter's state after that flight (``CoupledImm.predict`` once per tick,
   ``CoupledImm.update`` per sensor sample), weighted by how often each runs per base tick.
2. **A vehicle axis**: ``V`` vehicles' models stacked along the kernels' model axis (what a batched
   fleet kernel would sweep in one call), per vehicle: ``kernels.predict`` (every model's
   ``x <- Ad x + Bd u``, ``P <- Ad P Ad' + Q``) and ``kernels.scalar_updates`` with one gyro sample on
   every model. If batching helped, the per-vehicle cost would fall with ``V``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba
import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _best(fn: Callable[[], Any], calls: int, repeats: int) -> float:
    """Best per-call CPU time of ``fn`` over ``repeats`` rounds of ``calls`` calls (us)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.thread_time()
        for _ in range(calls):
            fn()
        best = min(best, (time.thread_time() - t0) / calls)
    return best * 1e6


def _flown_imm() -> tuple[Any, Any, Any]:
    """A CoupledImm after 3 s of hover data, with the model and config."""
    from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, load_monitor_config, load_vehicle
    from fdi_monitor.fdi.imm import CoupledImm
    from fdi_monitor.fdi.pipeline import warm_up

    model = load_vehicle(DEFAULT_VEHICLE)
    config = load_monitor_config(DEFAULT_MONITOR, n_states=model.n_states, sensors=[s.name for s in model.sensors])
    warm_up(model, config)
    imm = CoupledImm(model, config.fdi)
    u = np.zeros(model.n_actuators)
    for k in range(300):
        imm.predict(u)
        for i, s in enumerate(model.sensors):
            if k % max(1, round(1.0 / (s.rate_hz * model.dt_s))) == 0:
                imm.update(i, k * model.dt_s, s.c0.copy(), u)
    return imm, model, u


def tick_table(repeats: int) -> list[tuple[str, float, float]]:
    """(what, us per call, calls per base tick) rows of table 1."""
    import tempfile

    from benchmarks.fleet import pipeline_cost_us_per_tick

    with tempfile.TemporaryDirectory() as work:
        total = pipeline_cost_us_per_tick(Path(work), clock=time.thread_time)
    imm, model, u = _flown_imm()
    rows: list[tuple[str, float, float]] = [("whole pipeline, per base tick", total, 1.0)]
    rows.append(("CoupledImm.predict (predict_step)", _best(lambda: imm.predict(u), 1000, repeats), 1.0))
    t = [3.0]
    for i, s in enumerate(model.sensors):
        z = s.c0.copy()

        def one(i: int = i, z: Any = z) -> None:
            t[0] += model.dt_s
            imm.update(i, t[0], z, u)

        rows.append((f"CoupledImm.update, {s.name} ({s.size} ch, {s.rate_hz:g} Hz)", _best(one, 500, repeats),
                     s.rate_hz * model.dt_s))
    return rows


def vehicle_axis_table(vehicles: list[int], repeats: int) -> list[tuple[int, float, float]]:
    """(V, predict us per vehicle, gyro scalar updates us per vehicle) rows of table 2."""
    from fdi_monitor.fdi import kernels

    @numba.njit
    def predict_loop(x: Any, P: Any, Ad: Any, Bd: Any, Q: Any, u_eff: Any, var_max: Any, n: int) -> None:
        for _ in range(n):
            kernels.predict(x, P, Ad, Bd, Q, u_eff, var_max)

    @numba.njit
    def update_loop(x: Any, P: Any, C: Any, c0: Any, D: Any, r: Any, z: Any, u_eff: Any, h: Any, o: Any, f: Any,
                    e: Any, loglik: Any, n: int) -> None:
        # the other models' update with the gyro's expected model, without the bias models' cross-covariance
        # updates (a fifth of the models carry them): the sweep over the model axis alone
        m = x.shape[1]
        no_bias, no_cov, no_cross = np.zeros((1, m)), np.zeros((1, 1, m)), np.zeros((x.shape[0], 1, m))
        for _ in range(n):
            kernels.scalar_updates(x, P, 0, m, C, c0, D, r, z, u_eff, h, o, f, e, True, loglik, 1e9,
                                   no_bias, no_cov, no_cross, no_bias, np.zeros(0, dtype=np.int64), 0)

    imm, model, _ = _flown_imm()
    a = imm._update_args[0]
    h, f, o, e = imm._expected_rows[0]
    z = np.asarray(model.sensors[0].c0, dtype=float)
    rows = []
    for v in vehicles:
        x0, P0 = np.tile(imm._xs, (1, v)), np.tile(imm._Ps, (1, 1, v))
        u_eff = np.ascontiguousarray(np.tile(imm._u_eff_s, (1, v)))
        x, P = x0.copy(), P0.copy()
        loglik = np.zeros(x.shape[1])
        calls = max(20, 2000 // v)
        best_p = best_u = float("inf")
        for _ in range(repeats):
            t0 = time.thread_time()
            predict_loop(x, P, imm._Ad, imm._Bd, imm._Q, u_eff, imm._var_max, calls)
            best_p = min(best_p, (time.thread_time() - t0) / calls / v)
            x[:], P[:] = x0, P0
            t0 = time.thread_time()
            update_loop(x, P, a.C, a.c0, a.D, a.r, z, u_eff, h, o, f, e, loglik, calls)
            best_u = min(best_u, (time.thread_time() - t0) / calls / v)
            x[:], P[:] = x0, P0
        rows.append((v, best_p * 1e6, best_u * 1e6))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.kernel_cost", description=__doc__.split("\n")[0])
    p.add_argument("--vehicles", default="1,10,50", help="vehicle counts stacked on the model axis")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", type=Path, help="append the Markdown tables to this file")
    args = p.parse_args(argv)
    vehicles = [int(v) for v in args.vehicles.split(",")]
    ticks = tick_table(args.repeats)
    lines = ["| what | CPU per call (us) | calls per base tick | per base tick (us) |", "|---|---|---|---|"]
    lines += [f"| {w} | {us:.1f} | {n:g} | {us * n:.1f} |" for w, us, n in ticks]
    kernels_per_tick = sum(us * n for _, us, n in ticks[1:])
    lines.append(f"| the IMM steps together (compiled, with their call overhead) | | | {kernels_per_tick:.1f} |")
    python_us = ticks[0][1] - kernels_per_tick
    lines.append(f"| the pipeline's Python around them (decisions, clock, checks) | | | {python_us:.1f} |")
    lines += ["", "| vehicles stacked (V) | kernels.predict per vehicle (us) | gyro scalar updates per vehicle (us) |",
              "|---|---|---|"]
    lines += [f"| {v} | {pp:.2f} | {uu:.2f} |" for v, pp, uu in vehicle_axis_table(vehicles, args.repeats)]
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.out is not None:
        with args.out.open("a") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
