"""Campaigns (fdi_monitor/runs/campaign.py): the same results serially and on a local Dask cluster, for
the Monte-Carlo's runs and for ``fdi-monitor replay A.tlog B.tlog ... --out DIR``."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from fdi_monitor.cli import main
from fdi_monitor.config import load_scenario
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.campaign import Campaign
from tests.conftest import SCENARIOS
from tests.test_replay import write_sitl_log

pytest.importorskip("distributed")

_CALLS: list[int] = []


def _init(offset: int) -> None:
    _CALLS.append(offset)


def _task(x: int) -> tuple[int, int]:
    return x, x * x + _CALLS[-1]


def test_campaign_runs_in_order_with_init_serial_and_on_dask() -> None:
    items = list(range(12))
    with Campaign(jobs=1, init=_init, init_args=(7,)) as serial:
        assert serial.mode == "serial"
        expected = serial.map(_task, items)
    assert expected == [(x, x * x + 7) for x in items] and _CALLS == [7]  # init once, not per task
    with Campaign(jobs=2, init=_init, init_args=(7,)) as dask:
        assert dask.mode == "dask" and "local Dask cluster of 2" in dask.description
        assert dask.map(_task, items) == expected


def _strip(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k not in ("replay_wall_s", "task_wall_s", "worker_pid", "report")}


def test_replay_of_many_logs_same_on_dask_as_serial(tmp_path: Path, model: VehicleModel) -> None:
    base = load_scenario(SCENARIOS / "paper-double-sensor.toml", model.sensor_channels(), model.actuators.names)
    logs = []
    for seed, duration in ((1, 6.0), (2, 5.0), (3, 6.0)):
        path = tmp_path / f"flight{seed}.tlog"
        write_sitl_log(path, model, None, replace(base, seed=seed, duration_s=duration))
        logs.append(str(path))
    serial, dask = tmp_path / "serial", tmp_path / "dask"
    assert main(["replay", *logs, "--out", str(serial), "--jobs", "1", "--no-plots"]) == 0
    assert main(["replay", *logs, "--out", str(dask), "--jobs", "2", "--no-plots"]) == 0
    a = json.loads((serial / "summary.json").read_text())
    b = json.loads((dask / "summary.json").read_text())
    assert "serial" in a["runner"] and "Dask" in b["runner"]
    assert [_strip(r) for r in a["logs"]] == [_strip(r) for r in b["logs"]]
    assert [Path(r["log"]).name for r in b["logs"]] == ["flight1.tlog", "flight2.tlog", "flight3.tlog"]
    assert all(r["events"] for r in a["logs"])  # the AHRS and air data failures were declared
    for name in ("flight1", "flight2", "flight3"):
        ra = json.loads((serial / name / "result.json").read_text())
        rb = json.loads((dask / name / "result.json").read_text())
        assert ra["events"] == rb["events"] and (dask / name / "indicators.csv").read_bytes() == (
            serial / name / "indicators.csv").read_bytes()


def test_replay_of_many_refuses_bad_input_before_writing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = tmp_path / "a.tlog"
    a.write_bytes(b"x" * 100)
    other = tmp_path / "sub"
    other.mkdir()
    (other / "a.tlog").write_bytes(b"y" * 100)
    out = tmp_path / "out"
    code = main(["replay", str(a), str(tmp_path / "missing.tlog"), str(other / "a.tlog"), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "missing.tlog: file not found" in err and "same report name 'a'" in err, err
    assert not out.exists()


def test_montecarlo_runs_identical_serial_and_on_dask(model: VehicleModel) -> None:
    from benchmarks import fdi_montecarlo as mc

    cases = [c for c in mc.failure_cases(model) if c.name in ("sensor:air_data no_signal", "actuator:lon_L floating")]
    specs = mc.make_runs(tuple(cases), 1, 8.0, 10.0 / 3600.0, 10.0)
    init = (str(SCENARIOS.parent / "eagle_eye.toml"), str(SCENARIOS.parent / "monitor.toml"), mc.GateConfig())
    serial = list(mc._run_all(specs, 1, init))
    on_dask = list(mc._run_all(specs, 2, init))
    key = lambda r: (r.spec.case_index is not None, r.spec.case_index or 0, r.spec.seed)  # noqa: E731
    serial.sort(key=key)
    on_dask.sort(key=key)
    assert len(serial) == len(specs) >= 3
    assert [(r.spec, r.outcomes, r.ticks) for r in serial] == [(r.spec, r.outcomes, r.ticks) for r in on_dask]
