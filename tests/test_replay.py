"""tlog replay: a SITL log through the same pipeline gives the in-process pipeline's declarations;
damaged logs replay what is intact; unusable logs fail with a clear message, never a traceback."""

from __future__ import annotations

import csv
import io
import json
import types
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fdi_monitor.config import load_monitor_config, load_scenario
from fdi_monitor.fdi.decision import Event
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.fdi.samples import ActuatorCommand
from fdi_monitor.mavlink.tlog import TlogWriter
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.scenario import Scenario
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs import replay as replay_module
from fdi_monitor.runs.replay import ReplayError, replay, run_replay_cli
from sim_bridge.messages import MessageEncoder
from sim_bridge.sim import Simulation
from tests.conftest import SCENARIOS

T0_USEC = 1_700_000_000_000_000   # wall-clock stamp of the first record


@pytest.fixture(scope="module")
def config() -> MonitorConfig:
    return load_monitor_config()


@pytest.fixture(scope="module")
def scenario(model: VehicleModel) -> Scenario:
    return load_scenario(SCENARIOS / "paper-double-sensor.toml", model.sensor_channels(), model.actuators.names)


@dataclass
class Log:
    path: Path
    reference: list[Event]     # what the in-process pipeline declared on the same samples
    ticks: int


def write_sitl_log(
    path: Path,
    model: VehicleModel,
    config: MonitorConfig | None,
    scenario: Scenario,
    *,
    keep: Callable[[mavlink2.MAVLink_message], bool] = lambda m: True,
    sysid: int = 1,
) -> Log:
    """Fly ``scenario`` with the SITL's built-in FCS and log the SITL's messages as its endpoint sends
    them (sensor messages, then ACTUATOR_OUTPUT_STATUS, heartbeat at 1 Hz), plus the traffic MAVProxy
    would log from others: the monitor (compid 191) and a ground station (255). If ``config`` is given,
    the same samples and commands also go straight into an FdiPipeline: the reference."""
    sim = Simulation(model, scenario)
    codec = mavlink2.MAVLink(None, sysid, 1)
    encoder = MessageEncoder(model, codec)
    monitor = mavlink2.MAVLink(None, sysid, 191)
    gcs = mavlink2.MAVLink(None, 255, 190)
    pipe = FdiPipeline(model, config) if config is not None else None
    n_ticks = round(scenario.duration_s * model.spec.base_rate_hz) + 1
    with TlogWriter(path) as writer:
        for k in range(n_ticks):
            out = sim.tick()
            if pipe is not None:
                pipe.on_samples(out.samples)
                pipe.on_command(ActuatorCommand(out.t_s, out.command_rad))
            encoder.advance_position(out.x_true, model.dt_s)
            messages = [*encoder.sensor_messages(out.samples, out.x_true),
                        encoder.actuator_status(out.t_s, out.command_rad)]
            others: list[tuple[mavlink2.MAVLink, mavlink2.MAVLink_message]] = []
            if k % 100 == 0:
                messages.append(encoder.heartbeat())
                others += [(monitor, monitor.heartbeat_encode(18, 8, 0, 0, 4)),
                           (gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4))]
            if k % 10 == 5:   # the monitor's indicators, and a stray IMU from the GCS's own board
                others += [(monitor, monitor.named_value_float_encode(k * 10, b"p_ahrs_ns", 0.5)),
                           (gcs, gcs.highres_imu_encode(k * 10_000, 0, 0, 0, 9.0, 9.0, 9.0, 0, 0, 0, 0, 0, 0, 0,
                                                        0xFFFF))]
            stamp = T0_USEC + k * 10_000
            for m in messages:
                if keep(m):
                    writer.write(m.pack(codec), stamp)
            for c, m in others:
                writer.write(m.pack(c), stamp)
    return Log(path, list(pipe.events) if pipe is not None else [], n_ticks)


@pytest.fixture(scope="module")
def sitl_log(tmp_path_factory: pytest.TempPathFactory, model: VehicleModel, config: MonitorConfig,
             scenario: Scenario) -> Log:
    """20 s of the paper's double sensor failure (AHRS and air data dead 3.5 s to 16 s)."""
    return write_sitl_log(tmp_path_factory.mktemp("replay") / "run.tlog", model, config, scenario)


@pytest.fixture(scope="module")
def short_scenario(scenario: Scenario) -> Scenario:
    return replace(scenario, duration_s=2.0)


def first(events: list[Event] | list[dict[str, object]], action: str, target: str, mode: str) -> float:
    for e in events:
        d = e.as_dict() if isinstance(e, Event) else e
        if (d["action"], d["target"], d["mode"]) == (action, target, mode):
            return float(d["t_s"])  # type: ignore[arg-type]
    raise AssertionError(f"no {action} {target} {mode} in {events}")


def cli_args(tlog: Path, out: Path, *, no_plots: bool = True) -> types.SimpleNamespace:
    return types.SimpleNamespace(tlog=tlog, out=out, no_plots=no_plots, vehicle=None, config=None)


# ======================================================================================= the real thing


def test_replay_cli_declares_what_the_in_process_pipeline_declares(
    sitl_log: Log, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "report"
    assert run_replay_cli(cli_args(sitl_log.path, out, no_plots=False)) == 0
    result = json.loads((out / "result.json").read_text())
    assert (result["scenario"], result["seed"], result["duration_s"], result["faults"]) == ("run.tlog", 0, 20.0, [])
    events = result["events"]
    for action in ("declared", "cleared"):
        for target in ("sensor:ahrs", "sensor:air_data"):
            ref = first(sitl_log.reference, action, target, "no_signal")
            assert abs(first(events, action, target, "no_signal") - ref) <= 0.01 + 1e-9, (action, target)
    declared = [(e["target"], e["mode"]) for e in events if e["action"] == "declared"]
    assert sorted(declared) == [("sensor:ahrs", "no_signal"), ("sensor:air_data", "no_signal")]
    assert 3.5 <= first(events, "declared", "sensor:ahrs", "no_signal") <= 3.6

    metrics = result["metrics"]
    assert metrics["faults"] == [] and metrics["declarations"] == 2
    r = metrics["replay"]
    assert r["samples"] == {"gyro": 2001, "accel": 1001, "ahrs": 501, "gps": 251, "air_data": 61}
    assert r["commands"] == 2001 and r["ticks"] == 2001 and r["rejected"] == {}
    assert r["corrupt_regions"] == 0 and r["truncated_tail_bytes"] == 0
    # the monitor's (191) and the ground station's (255) traffic is ignored, not decoded
    assert r["decoder"]["ignored_other_component"] == 21 + 200
    assert r["decoder"]["ignored_other_system"] == 21 + 200
    assert r["vehicle_start_s"] == 0.0 and r["vehicle_end_s"] == 20.0
    assert r["wall_clock_span_s"] == pytest.approx(20.0)

    with (out / "indicators.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0][0] == "t_s" and "sensor:ahrs:no_signal" in rows[0] and len(rows) == 1 + 2001
    assert [float(rows[i][0]) for i in (1, 2, -1)] == [0.0, 0.01, 20.0]
    assert sum(float(v) for v in rows[1000][1:]) == pytest.approx(6.0, abs=1e-5)
    for png in ("vertical.png", "sensor_indicators.png", "actuator_indicators.png", "euler.png"):
        assert (out / png).stat().st_size > 10_000
    stdout = capsys.readouterr().out
    assert "replay run.tlog:" in stdout and "declared sensor:ahrs no_signal" in stdout and "log: clean" in stdout


def test_trace_matches_the_in_process_estimate(sitl_log: Log, model: VehicleModel, config: MonitorConfig) -> None:
    result = replay(sitl_log.path, model, config, progress=False)
    trace = result.trace
    assert trace.x_true is None and trace.climb_rate_cmd_mps is None and trace.faults == ()
    assert trace.t_s.shape == (2001,) and trace.x_est.shape == (2001, model.n_states)
    np.testing.assert_allclose(np.diff(trace.t_s), model.dt_s, atol=1e-9)
    assert trace.probabilities.shape == (2001, len(trace.columns))
    assert len(trace.samples) == 2001 + 1001 + 501 + 251 + 61
    assert result.duration_s == 20.0 and result.commands == 2001


def test_damaged_log_skips_and_counts_and_replays_the_rest(
    sitl_log: Log, model: VehicleModel, config: MonitorConfig, tmp_path: Path
) -> None:
    data = sitl_log.path.read_bytes()
    middle = len(data) // 2 + 3           # mid-fault (about t = 10 s), inside some record
    garbage = bytes(np.random.default_rng(5).integers(0, 256, 500, dtype=np.uint8))
    damaged = tmp_path / "damaged.tlog"
    damaged.write_bytes(data[:middle] + garbage + data[middle:-7])    # and a record cut off at the end
    result = replay(damaged, model, config, progress=False)
    assert result.stats.corrupt_regions >= 1 and result.stats.skipped_bytes >= len(garbage)
    assert result.stats.truncated_tail_bytes > 0
    assert result.stats.records >= 4878 - 2 - 1 - 21 * 2 - 200 * 2 - 5
    for target in ("sensor:ahrs", "sensor:air_data"):
        assert abs(first(result.trace.events, "declared", target, "no_signal")
                   - first(sitl_log.reference, "declared", target, "no_signal")) <= 0.01 + 1e-9
        assert first(result.trace.events, "cleared", target, "no_signal") > 16.0
    assert result.ticks >= 2000


def test_batched_decoding_gives_the_record_by_record_trace(
    sitl_log: Log, model: VehicleModel, config: MonitorConfig
) -> None:
    """replay() decodes a batch of records before feeding their items: the trace and the events are
    exactly those of feeding each record's items as soon as it is read."""
    from fdi_monitor.mavlink.fastframe import FrameDecoder
    from fdi_monitor.mavlink.sensor_map import parse_sensor_map
    from fdi_monitor.mavlink.telemetry import TelemetryReader
    from fdi_monitor.mavlink.tlog import read_tlog
    from fdi_monitor.runs.trace import PipelineDriver

    smap = parse_sensor_map(None, source="<defaults>", model=model)
    decoder = TelemetryReader(model, smap)
    driver = PipelineDriver(FdiPipeline(model, config))
    records = 0
    for _, msg in read_tlog(sitl_log.path, fast=FrameDecoder(smap.messages, headers_only_for_others=True)):
        records += 1
        for item in decoder.decode(msg):
            driver.feed(item)
    driver.finish()
    reference = driver.trace()
    assert records > 3 * replay_module._BATCH_RECORDS and records % replay_module._BATCH_RECORDS != 0
    trace = replay(sitl_log.path, model, config, progress=False).trace
    assert np.array_equal(trace.t_s, reference.t_s)
    assert np.array_equal(trace.x_est, reference.x_est)
    assert np.array_equal(trace.probabilities, reference.probabilities)
    assert trace.events == reference.events and len(trace.events) == 4
    assert [s.t_s for s in trace.samples] == [s.t_s for s in reference.samples]


def test_late_samples_the_pipeline_refuses_are_counted(
    tmp_path: Path, model: VehicleModel, config: MonitorConfig, short_scenario: Scenario
) -> None:
    """A GLOBAL_POSITION_INT logged a few ticks late (before the next one): in order for the decoder
    (its own sensor's time grows), behind the filter's tick for the pipeline: refused, counted, and
    the replay goes on."""
    log = write_sitl_log(tmp_path / "ordered.tlog", model, None, short_scenario)
    from fdi_monitor.mavlink.tlog import read_tlog

    records = list(read_tlog(log.path))
    gps = next(i for i, (_, m) in enumerate(records) if m.get_type() == "GLOBAL_POSITION_INT" and i > 100)
    moved = records[:gps] + records[gps + 1 : gps + 12] + [records[gps]] + records[gps + 12 :]
    late = tmp_path / "late.tlog"
    with TlogWriter(late) as w:
        for stamp, m in moved:
            w.write(m.get_msgbuf(), round(stamp * 1e6))
    result = replay(late, model, config, progress=False)
    assert result.rejected == {"sample:gps": 1}
    assert "time goes backwards" in result.rejected_examples[0]
    assert result.samples["gps"] == 26 and result.ticks == log.ticks
    assert not [k for k in result.decoder_counters if not k.startswith("ignored_")]


def test_progress_bar_goes_to_the_given_stream(
    tmp_path: Path, model: VehicleModel, config: MonitorConfig, short_scenario: Scenario,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    log = write_sitl_log(tmp_path / "p.tlog", model, None, short_scenario)
    stream = io.StringIO()
    replay(log.path, model, config, progress=True, progress_stream=stream)
    assert stream.getvalue() == ""                       # a short log gets no bar
    monkeypatch.setattr(replay_module, "PROGRESS_MIN_BYTES", 0)
    replay(log.path, model, config, progress=True, progress_stream=stream)
    assert "100%" in stream.getvalue() and "p.tlog" in stream.getvalue()


# ============================================================================================ errors


def _fails(tlog: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    assert run_replay_cli(cli_args(tlog, tmp_path / "out")) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("fdi-monitor: ") and "Traceback" not in captured.err
    assert not (tmp_path / "out" / "result.json").exists()
    return captured.err


def test_missing_empty_and_non_tlog_files_fail_clearly(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "nope.tlog: file not found" in _fails(tmp_path / "nope.tlog", tmp_path, capsys)
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    assert "empty.tlog: empty file" in _fails(empty, tmp_path, capsys)
    noise = tmp_path / "noise.tlog"
    noise.write_bytes(bytes(np.random.default_rng(7).integers(0, 256, 100_000, dtype=np.uint8)))
    assert "noise.tlog: not a tlog" in _fails(noise, tmp_path, capsys)
    text = tmp_path / "notes.tlog"
    text.write_text("this is a text file, not telemetry\n" * 100)
    assert "notes.tlog: not a tlog" in _fails(text, tmp_path, capsys)
    assert "expected a .tlog file, got a directory" in _fails(tmp_path, tmp_path, capsys)


def test_log_without_vfr_hud_names_what_is_missing(
    tmp_path: Path, model: VehicleModel, short_scenario: Scenario, capsys: pytest.CaptureFixture[str]
) -> None:
    log = write_sitl_log(tmp_path / "run.tlog", model, None, short_scenario, keep=lambda m: m.get_type() != "VFR_HUD")
    err = _fails(log.path, tmp_path, capsys)
    assert "no VFR_HUD (air_data) from the vehicle, system 1 component 1, in run.tlog" in err
    assert "gyro" not in err and "ahrs" not in err


def test_log_of_another_system_says_where_the_messages_came_from(
    tmp_path: Path, model: VehicleModel, config: MonitorConfig, short_scenario: Scenario,
    capsys: pytest.CaptureFixture[str],
) -> None:
    log = write_sitl_log(tmp_path / "sys7.tlog", model, None, short_scenario, sysid=7)
    err = _fails(log.path, tmp_path, capsys)
    assert "no HIGHRES_IMU (gyro) from the vehicle, system 1 component 1" in err
    assert "(it came only from system 7 component 1)" in err
    with pytest.raises(ReplayError, match="ACTUATOR_OUTPUT_STATUS \\(actuators\\)"):
        replay(log.path, model, config, progress=False)
    assert replay(log.path, model, config, progress=False, vehicle_sysid=7).ticks == log.ticks
