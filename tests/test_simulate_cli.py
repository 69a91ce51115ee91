"""`fdi-monitor simulate` end to end: the docs/files.md output contract and the paper's two scenarios."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from fdi_monitor.cli import main
from tests.conftest import SCENARIOS


def _run(tmp_path: Path, scenario: str, *extra: str) -> tuple[dict[str, object], list[list[str]]]:
    out = tmp_path / scenario
    assert main(["simulate", "--scenario", str(SCENARIOS / f"{scenario}.toml"), "--out", str(out), *extra]) == 0
    result = json.loads((out / "result.json").read_text())
    with (out / "indicators.csv").open() as f:
        rows = list(csv.reader(f))
    return result, rows


def _event(result: dict[str, object], action: str, target: str, mode: str) -> dict[str, object]:
    events = [e for e in result["events"] if (e["action"], e["target"], e["mode"]) == (action, target, mode)]  # type: ignore[index, union-attr]
    assert events, f"no {action} {target} {mode} in {result['events']}"
    return events[0]  # type: ignore[no-any-return]


def test_double_sensor_failure_contract_and_paper_targets(tmp_path: Path) -> None:
    result, rows = _run(tmp_path, "paper-double-sensor", "--no-plots", "--controller", "fcs")
    assert result["scenario"] == "paper-double-sensor" and result["seed"] == 1 and result["duration_s"] == 20.0
    assert result["faults"] == [
        {"target": "sensor:ahrs", "mode": "no_signal", "start_s": 3.5, "end_s": 16.0},
        {"target": "sensor:air_data", "mode": "no_signal", "start_s": 3.5, "end_s": 16.0},
    ]
    for e in result["events"]:  # type: ignore[union-attr]
        assert set(e) == {"t_s", "action", "target", "mode", "probability"}
        assert 0.0 <= e["probability"] <= 1.0
    ahrs = _event(result, "declared", "sensor:ahrs", "no_signal")
    air = _event(result, "declared", "sensor:air_data", "no_signal")
    assert 3.5 <= ahrs["t_s"] <= 3.6          # paper target: within 0.1 s
    assert 3.5 <= air["t_s"] <= 4.2           # within 0.7 s (3 Hz sensor)
    assert 16.0 <= _event(result, "cleared", "sensor:ahrs", "no_signal")["t_s"] <= 17.5
    assert 16.0 <= _event(result, "cleared", "sensor:air_data", "no_signal")["t_s"] <= 17.5
    metrics = result["metrics"]
    assert metrics["false_declarations"] == []  # type: ignore[index]
    # the altitude estimate stays accurate while the altimeter reads noise
    assert metrics["rms_error_in_failure"]["h_m"] < 2.0  # type: ignore[index]
    assert metrics["max_abs_altitude_error_m"] < 3.0  # type: ignore[index]
    assert metrics["rms_error_in_failure"]["psi_deg"] < 1.0  # type: ignore[index]
    # indicators.csv: time plus one column per hypothesis, one row per base tick
    header = rows[0]
    assert header[0] == "t_s" and "sensor:ahrs:no_signal" in header and "actuator:lon_L:floating" in header
    assert "sensor:gps:channel:vn" in header and "sensor:air_data:noisy" in header
    assert len(header) == 1 + 100 and len(rows) == 1 + 2001  # 64 sensor and 36 actuator hypotheses
    values = [float(v) for v in rows[1500][1:]]
    assert all(0.0 <= v <= 1.0 for v in values)
    # six banks, each sums to one; each value is written to 6 significant digits (%.6g), off by at most
    # 5e-6 of itself, so the six banks' sum is off by at most 6 x 5e-6
    assert abs(sum(values) - 6.0) <= 6 * 5e-6
    assert not list((tmp_path / "paper-double-sensor").glob("*.png"))


def test_combined_failure_with_figures(tmp_path: Path) -> None:
    """The FDI part of the paper, flown by the SITL's built-in FCS (as in the paper's FDI runs)."""
    result, _ = _run(tmp_path, "paper-combined", "--controller", "fcs")
    lon = _event(result, "declared", "actuator:lon_L", "floating")
    gps = _event(result, "declared", "sensor:gps", "no_signal")
    assert 3.0 <= lon["t_s"] < 10.0     # declared while the failure lasts (paper target 0.5 s: see README)
    assert 3.5 <= gps["t_s"] < 16.0     # before the failure ends
    assert 10.0 <= _event(result, "cleared", "actuator:lon_L", "floating")["t_s"] <= 11.5
    assert 16.0 <= _event(result, "cleared", "sensor:gps", "no_signal")["t_s"] <= 17.5
    assert result["metrics"]["false_declarations"] == []  # type: ignore[index]
    out = tmp_path / "paper-combined"
    for name in ("vertical", "sensor_indicators", "actuator_indicators", "euler"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_bad_scenario_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nduration_s = 5.0\nseed = 1\n[manoeuvre]\nclimb_start_s = 1.0\nclimb_rate_mps = 1.0\n'
                   '[[faults]]\ntarget = "sensor:sonar"\nmode = "no_signal"\nstart_s = 1.0\n')
    assert main(["simulate", "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "faults[0].target" in err
    assert not (tmp_path / "o").exists()


def test_mm_ftc_flies_the_combined_scenario(tmp_path: Path) -> None:
    # the paper's MM-FTC, without the probe (with it, seed 1's lon_L is named loss:0.25: tests/test_probe.py)
    result, _ = _run(tmp_path, "paper-combined", "--no-plots", "--probe", "off")  # default controller: mm-ftc
    control = result["metrics"]["control"]  # type: ignore[index]
    assert control["controller"] == "mm-ftc" and control["probe"] == "off" and control["stable"] is True
    assert control["climb_rate_rms_error_mps"] < 0.3
    assert control["max_attitude_deg"] < 10.0
    _event(result, "declared", "actuator:lon_L", "floating")
    _event(result, "declared", "sensor:gps", "no_signal")


def test_a_vehicle_file_brings_its_own_monitor_configuration(tmp_path: Path) -> None:
    """Without --config, <vehicle>-monitor.toml beside the vehicle file is used (the generated c172x's
    has 20 initial sigmas; the bundled Eagle-Eye one, 10, would be refused for it)."""
    from fdi_monitor.config import DEFAULT_MONITOR, DEFAULT_VEHICLE, monitor_config_for

    c172x = DEFAULT_VEHICLE.parent / "vehicles" / "c172x.toml"
    assert monitor_config_for(c172x) == c172x.with_name("c172x-monitor.toml")
    assert monitor_config_for(DEFAULT_VEHICLE) == DEFAULT_MONITOR
    out = tmp_path / "c172x"
    assert main(["simulate", "--vehicle", str(c172x), "--scenario",
                 str(DEFAULT_VEHICLE.parent / "scenarios" / "c172x-nominal.toml"), "--controller", "fcs",
                 "--seed", "3", "--out", str(out), "--no-plots"]) == 0
    result = json.loads((out / "result.json").read_text())
    header = (out / "indicators.csv").read_text().split("\n")[0].split(",")
    assert "actuator:elevator:floating" in header and "actuator:coll_L:floating" not in header
    assert result["faults"] == []


def test_demo_with_another_vehicle_needs_its_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--vehicle", "config/vehicles/c172x.toml", "--out", "unused-demo-dir"]) == 2
    assert "demo --vehicle: give --scenario too" in capsys.readouterr().err
    assert not Path("unused-demo-dir").exists()
