"""Smoke test of the FDI Monte-Carlo benchmark and unit tests of its chi-square baseline."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks.baselines import BASELINE_MODE, ChiSquareGatedKf, GateConfig
from fdi_monitor.config import load_monitor_config
from fdi_monitor.fdi.samples import ActuatorCommand, Sample
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from sim_bridge.sim import Simulation

ROOT = Path(__file__).resolve().parent.parent


# --------------------------------------------------------------------------------------------------
# The baseline


def _fly(model: VehicleModel, duration_s: float, faults: tuple[FaultSpec, ...], seed: int) -> ChiSquareGatedKf:
    """Hover (no climb command) with the bundled FCS, feeding the baseline every sample and command."""
    scenario = Scenario(
        name="baseline-test",
        duration_s=duration_s,
        seed=seed,
        manoeuvre=Manoeuvre(climb_start_s=0.0, climb_rate_mps=0.0),
        plant=PlantOptions(derivative_scatter=0.0),
        faults=faults,
    )
    sim = Simulation(model, scenario)
    base = ChiSquareGatedKf(model, load_monitor_config().fdi)
    for _ in range(round(duration_s * model.spec.base_rate_hz) + 1):
        out = sim.tick()
        base.on_samples(out.samples)
        base.on_command(ActuatorCommand(out.t_s, out.command_rad))
    return base


def test_healthy_stream_is_never_declared(model: VehicleModel) -> None:
    base = _fly(model, 20.0, (), seed=11)
    assert base.events == []
    assert base.declared() == ()
    # a consistent filter rejects about 1 - gate_probability of the samples
    for name, fused in base.fused_samples.items():
        rejected = base.rejected_samples[name]
        assert rejected <= max(3, 0.01 * (fused + rejected)), (name, rejected, fused)


def test_gross_outlier_is_rejected_and_not_fused(model: VehicleModel) -> None:
    base = _fly(model, 3.0, (), seed=12)
    x_before = base.estimate()
    air = model.sensor("air_data")
    t = base.t_s + 0.01
    z = air.c0 + np.array([50.0, 0.0, 0.0])  # altitude 50 m off in one sample
    events = base.on_sample(Sample(t, "air_data", z))
    verdict = base.verdicts["air_data"]
    assert not verdict.accepted
    assert verdict.test_ratio > 100.0
    assert events == []  # one outlier is not a failure
    # not fused: only the prediction to the next tick moved the state
    assert abs(base.estimate()[model.state_index("h")] - x_before[model.state_index("h")]) < 0.1


def test_dead_altimeter_is_declared(model: VehicleModel) -> None:
    onset_s = 4.0
    fault = FaultSpec("sensor:air_data", "no_signal", onset_s)  # reads noise about 0 instead of ~trim altitude
    assert float(model.sensor("air_data").c0[0]) > 50.0
    base = _fly(model, 8.0, (fault,), seed=13)
    declared = [e for e in base.events if e.action == "declared"]
    assert [e.target for e in declared] == ["sensor:air_data"]
    assert declared[0].mode == BASELINE_MODE
    # 2 rejections of a 3-sample window at 3 Hz: within about a second of onset
    assert onset_s <= declared[0].t_s <= onset_s + 1.0
    assert base.declared() == ("sensor:air_data",)


def test_gate_config_validates() -> None:
    with pytest.raises(ValueError, match="gate_probability"):
        GateConfig(gate_probability=1.0)
    with pytest.raises(ValueError, match="clear_fraction"):
        GateConfig(declare_fraction=0.5, clear_fraction=0.5)


def test_window_sizes_follow_rates(model: VehicleModel) -> None:
    base = ChiSquareGatedKf(model, load_monitor_config().fdi, GateConfig(window_s=0.3, min_window_samples=3))
    sizes = base.window_sizes()
    assert sizes["gyro"] == (30, 18, 6)
    assert sizes["air_data"][0] == 3  # 0.3 s at 3 Hz is less than the minimum window


# --------------------------------------------------------------------------------------------------
# The Monte-Carlo driver, --quick


def _tables(report: str) -> list[tuple[list[str], list[list[str]]]]:
    """Every Markdown table of the report as (headers, rows)."""
    tables: list[tuple[list[str], list[list[str]]]] = []
    lines = report.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("| ") and i + 1 < len(lines) and lines[i + 1].startswith("| ---"):
            headers = [c.strip() for c in lines[i].strip("|").split("|")]
            rows = []
            i += 2
            while i < len(lines) and lines[i].startswith("| "):
                rows.append([c.strip() for c in lines[i].strip("|").split("|")])
                i += 1
            tables.append((headers, rows))
        else:
            i += 1
    return tables


def _number(cell: str) -> float | None:
    return None if cell == "n/a" else float(cell)


@pytest.mark.slow
def test_quick_benchmark_produces_sane_tables(tmp_path: Path) -> None:
    pytest.importorskip("filterpy")
    pytest.importorskip("tqdm")
    from benchmarks.fdi_montecarlo import FAILURE_HEADERS, FALSE_HEADERS

    out = tmp_path / "quick.md"
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.fdi_montecarlo", "--quick", "--jobs", "2", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=100,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = out.read_text()
    assert report.strip() == proc.stdout.strip()
    tables = _tables(report)
    assert len(tables) == 6  # IMM, baseline, false declarations, nominal breakdown, RMS, compute

    expected_rows = ["sensor:air_data no_signal", "actuator:lon_L floating"]
    for headers, rows in tables[:2]:
        assert headers == list(FAILURE_HEADERS)
        assert [r[0] for r in rows] == expected_rows
        for row in rows:
            cells = dict(zip(headers, row, strict=True))
            assert int(cells["runs"]) == 1
            for key in ("detect rate", "ident rate", "any alarm after onset"):
                rate = _number(cells[key])
                assert rate is not None and 0.0 <= rate <= 1.0
            for key in ("detect delay med (s)", "detect delay p90 (s)", "ident delay med (s)", "ident delay p90 (s)"):
                delay = _number(cells[key])
                assert delay is None or delay >= 0.0
            for key in ("false before onset /run", "false other target after onset /run", "false /h"):
                value = _number(cells[key])
                assert value is not None and value >= 0.0
    # the baseline catches a dead altimeter even in the tiny version (the IMM's numbers depend on its
    # tuning, which this smoke test does not judge)
    base_air = dict(zip(tables[1][0], tables[1][1][0], strict=True))
    assert base_air["detect rate"] == "1.00"
    assert base_air["ident rate"] == "0.00"  # the baseline cannot identify a mode

    false_headers, false_rows = tables[2]
    assert false_headers == list(FALSE_HEADERS)
    assert len(false_rows) == 4
    for row in false_rows:
        assert all(float(c) >= 0.0 for c in row[1:])

    rms_headers, rms_rows = tables[4]
    assert rms_headers[:3] == ["failed", "runs", "window (s)"]
    assert [r[0] for r in rms_rows] == ["sensor:air_data", "actuator:lon_L", "nominal (whole runs)"]
    for row in rms_rows:
        assert all(float(c) >= 0.0 for c in row[1:])

    compute_headers, compute_rows = tables[5]
    assert compute_headers == ["estimator", "ticks", "us per 100 Hz tick", "relative to IMM"]
    assert len(compute_rows) == 4
    assert all(float(r[2]) > 0.0 for r in compute_rows)
    assert "filterpy" in compute_rows[3][0]


def test_kernel_cost_benchmark_tables(tmp_path: Path) -> None:
    """benchmarks/kernel_cost.py runs and writes both tables with a positive cost in every row."""
    out = tmp_path / "kernel.md"
    done = subprocess.run([sys.executable, "-m", "benchmarks.kernel_cost", "--vehicles", "1,2", "--repeats", "1",
                           "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    text = out.read_text()
    assert "| whole pipeline, per base tick |" in text
    for name in ("gyro", "accel", "ahrs", "gps", "air_data"):
        assert f"CoupledImm.update, {name} " in text
    stacked = [line.split("|") for line in text.splitlines() if line.startswith(("| 1 |", "| 2 |"))]
    assert [int(r[1]) for r in stacked] == [1, 2]
    assert all(float(r[2]) > 0.0 and float(r[3]) > 0.0 for r in stacked)


def test_offline_soak_flies_the_schedule_and_scores_it(tmp_path: Path) -> None:
    """Two vehicles through the soak's schedule offline (total failures: every one observable): each
    planned fault is scored on each vehicle, every one is declared on its target, and the report's
    totals are the vehicles' own."""
    from benchmarks import soak_offline
    from benchmarks.soak import SoakOptions

    opts = SoakOptions(vehicle_s=200.0, seed=3, kinds="total")
    faults, flights, _ = soak_offline.run(opts, vehicles=2, jobs=1)
    assert len(faults) == 3
    assert [f.seed for f in flights] == [3, 4]
    for f in flights:
        assert [o.fault for o in f.score.outcomes] == faults
        missed = [o.fault.kind.name for o in f.score.outcomes if not o.declared]
        assert missed == []
        assert all(0.0 <= e.t_s <= opts.vehicle_s for e in f.events)
    n_false = sum(len(f.score.false_declarations) for f in flights)
    text = soak_offline.report(opts, faults, flights, 1.0, "test")
    assert "| faults declared on the right target | 6 / 6 | all |" in text
    assert f"| false declarations (all vehicles) | **{n_false}** " in text
    out = tmp_path / "soak.md"
    assert soak_offline.main(["--vehicles", "1", "--vehicle-hours-each", "0.02", "--out", str(out)]) == 0
    assert out.read_text().startswith("# Offline soak: 1 vehicles x 0.02 h")
    assert soak_offline.main(["--vehicles", "0", "--out", "-"]) == 2


def test_dead_channel_evidence_measures_every_dead_hypothesis(tmp_path: Path) -> None:
    """benchmarks/dead_channel_evidence.py on one short nominal run: a row per dead-sensor hypothesis, every
    sample past the warm-up counted, and a dead channel whose healthy reading is far from zero (the
    accelerometer's az reads -g at trim) losing about the innovation gate's 0.5 x 30^2 nats per sample."""
    from benchmarks import dead_channel_evidence

    out = tmp_path / "dce.md"
    text = dead_channel_evidence.main(["--runs", "1", "--duration-s", "12", "--out", str(out)])
    assert out.read_text() == text
    lines = [line for line in text.splitlines() if line.startswith("| ")]
    headers = [c.strip() for c in lines[0].split("|")[2:-1]]
    rows = {line.split("|")[1].strip(): dict(zip(headers, (c.strip() for c in line.split("|")[2:-1]), strict=True))
            for line in lines if line.startswith("| sensor:")}
    # no_signal per sensor and channel:<c> per channel of the five multi-channel sensors
    assert len(rows) == 5 + (3 + 2 + 3 + 2 + 3)
    samples = {name: int(cells["samples"]) for name, cells in rows.items()}
    # 10 s past the 2 s warm-up: 1000 gyro samples, 125 GPS samples, 30 air-data samples (+-1 at the edges)
    assert abs(samples["sensor:gyro channel:p"] - 1000) <= 2
    assert abs(samples["sensor:gps channel:vn"] - 125) <= 2
    assert abs(samples["sensor:air_data no_signal"] - 30) <= 2
    az_mean = float(rows["sensor:accel channel:az"]["mean nats / sample"])
    assert -460.0 < az_mean < -440.0
    # the filter's innovations are consistent where its R is the sensor's (the gyro, the AHRS: NIS about 1)
    for channel in ("sensor:gyro channel:p", "sensor:ahrs channel:theta"):
        assert 0.7 < float(rows[channel]["NIS (mean)"]) < 1.4, rows[channel]


def test_second_failure_benchmark_shows_the_price_of_one_failure_at_a_time(tmp_path: Path) -> None:
    """benchmarks/second_failure.py --quick: an air-data bias:h alone, and 3 s after the AHRS froze, under each
    ``drift_explained_by`` rule. The AHRS is named first; under "any-failure" the bias that follows is barred
    for as long as the AHRS stays failed; under "sensor-drift" and "coupled" (a frozen AHRS leaves the air
    data's predictions as they were: fdi/coupling.py) it is named."""
    from benchmarks import second_failure

    out = tmp_path / "second.md"
    text = second_failure.main(["--quick", "--out", str(out)])
    assert out.read_text() == text
    lines = [line for line in text.splitlines() if line.startswith("| ")]
    headers = [c.strip() for c in lines[0].split("|")[1:-1]]
    rows = [dict(zip(headers, (c.strip() for c in line.split("|")[1:-1]), strict=True)) for line in lines[2:]]
    assert [(r["first failure"], r["rule"]) for r in rows] == [("(none: alone)", "n/a")] + [
        ("sensor:ahrs stuck", rule) for rule in ("any-failure", "sensor-drift", "coupled")]
    assert all(r["second failure"] == "sensor:air_data bias:h" and r["runs"] == "1" for r in rows)
    alone, barred, folded, coupled = rows
    assert alone["second named"] == "1.00" and alone["others /run"] == "0.00"
    assert barred["first named"] == "1.00" and barred["second named"] == "0.00" and barred["second's target"] == "0.00"
    # ... though the IMM sees it: the air data's bank leaves its nominal; only the decisions hold it
    assert barred["seen"] == "1.00" and alone["seen"] == "1.00"
    # ... and says so: a held event on the air data (decision.held_events), in that row only
    assert barred["second held"] == "1.00" and barred["others held /run"] == "0.00"
    assert [r["second held"] for r in (alone, folded, coupled)] == ["0.00"] * 3
    for row in (folded, coupled):
        assert row["first named"] == "1.00" and row["second named"] == "1.00" and row["its first modes"] == "bias:h x1"
    # the chi-square peer, which has no such rule, alarms on the air data in every row
    assert [r["baseline: second's target"] for r in rows] == ["1.00"] * 4
