"""The MM-FTC's probe (issue 13, item 2): design from the model, cancellation, gating, detection, flags."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fdi_monitor.cli import main
from fdi_monitor.config import load_monitor_config
from fdi_monitor.control.lqr import LqrGain, design_lqr
from fdi_monitor.control.probe import (
    ProbeGenerator,
    check_probe_mode,
    design_probe,
    make_probe,
    natural_information,
)
from fdi_monitor.errors import ConfigError
from fdi_monitor.model.monitor_config import ProbeConfig, parse_monitor_config
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.simulate import run_simulation
from tests.conftest import SCENARIOS


@pytest.fixture(scope="module")
def nominal(model: VehicleModel) -> LqrGain:
    return design_lqr(model, model.spec.controller)


def _weight(model: VehicleModel) -> np.ndarray:
    q = np.diag(model.Qc)
    return np.where(q > 0, 1.0 / np.where(q > 0, q, 1.0), 0.0)


def test_the_starved_actuators_come_from_the_model(model: VehicleModel, nominal: LqrGain) -> None:
    """In hover the collectives fly the aircraft; the cyclics, flaperons and elevator are barely moved:
    their natural excitation information is below the threshold, the collectives' far above it."""
    info = natural_information(model, nominal)
    names = model.actuators.names
    settings = ProbeConfig()
    d = design_probe(model, nominal, settings)
    assert {names[j] for j in d.targets} == {"lon_L", "lon_R", "flap_L", "flap_R", "elev"}
    assert info[names.index("coll_L")] > 3 * settings.starved_information_per_s
    assert info[names.index("flap_L")] < 1e-2 and info[names.index("elev")] < 1e-2
    # raising the threshold above the collectives' information probes them too
    assert len(design_probe(model, nominal, replace(settings, starved_information_per_s=1e3)).targets) == 7


def test_amplitude_tops_the_information_up_to_the_design_rate(model: VehicleModel, nominal: LqrGain) -> None:
    settings = ProbeConfig(information_per_s=5.0, max_travel_fraction=0.99)
    d = design_probe(model, nominal, settings)
    assert np.all(d.scales == 1.0)  # not travel-limited at this level
    info = natural_information(model, nominal)
    G = model.B.T @ (_weight(model)[:, None] * model.B)
    for k, j in enumerate(d.targets):
        added = 0.5 * d.amplitudes_rad[k] ** 2 * G[j, j]  # a sine of amplitude a: a^2 b'Qc^-1 b / 2
        assert added == pytest.approx(settings.information_per_s - info[j], rel=1e-9)
        assert d.directions[j, k] == pytest.approx(d.amplitudes_rad[k], rel=1e-12)


def test_flaperon_probe_is_cancelled_through_the_healthy_b(model: VehicleModel, nominal: LqrGain) -> None:
    """The flaperons' probe directions lie near the null space of the healthy B: their effect on the
    aircraft (state derivatives, in turbulence units) is a few percent of the uncancelled one; a floating
    flaperon leaves its own share uncancelled, which is what the FDI sees."""
    d = design_probe(model, nominal, ProbeConfig())
    w = np.sqrt(_weight(model))
    names = model.actuators.names
    residual = d.residual(model)
    np.testing.assert_allclose(residual, model.B @ d.directions)
    for k, j in enumerate(d.targets):
        uncancelled = np.linalg.norm(w * model.B[:, j] * d.amplitudes_rad[k])
        left = np.linalg.norm(w * residual[:, k])
        if names[j].startswith("flap"):
            assert left < 0.06 * uncancelled, names[j]
            # the uncancelled rows of the healthy response: climb (w'), roll (p'), pitch (q') below 2 %
            for state in ("w", "p", "q"):
                i = model.state_index(state)
                assert abs(residual[i, k]) < 0.02 * np.abs(model.B[:, j]).max() * d.amplitudes_rad[k], state
            # with the flaperon floating, its share is what is left of the probe: the test signal
            failed = residual[:, k] - model.B[:, j] * d.directions[j, k]
            assert np.linalg.norm(w * failed) > 0.9 * uncancelled
        assert left <= uncancelled * (1 + 1e-9)  # never worse than no cancellation


def test_probe_stays_within_the_travel_limit(model: VehicleModel, nominal: LqrGain) -> None:
    half = 0.5 * (model.actuators.high - model.actuators.low)
    for level in (5.0, 40.0, 400.0):
        settings = ProbeConfig(information_per_s=level)
        d = design_probe(model, nominal, settings)
        peak = np.abs(d.directions).sum(axis=1)
        assert np.all(peak <= settings.max_travel_fraction * half + 1e-12)
        gen = ProbeGenerator(d, "always", settings)
        signal = np.array([gen.signal(k * model.dt_s, np.zeros(model.n_actuators)) for k in range(300)])
        assert np.all(np.abs(signal) <= peak + 1e-12)
        assert np.abs(signal).max() > 0.5 * peak.max()


def test_probe_yields_to_a_controller_that_needs_the_travel(model: VehicleModel, nominal: LqrGain) -> None:
    """A reconfigured controller driving a flaperon to its limit (a floating collective's controller
    rolls with it) gets the flaperon: every target whose direction moves it is scaled down to what fits,
    whole (its cancellation holds), and the sum stays within the travel; the others keep probing."""
    settings = ProbeConfig()
    d = design_probe(model, nominal, settings)
    names = model.actuators.names
    flap = names.index("flap_L")
    gen = ProbeGenerator(d, "always", settings)
    base = np.zeros(model.n_actuators)
    base[flap] = model.actuators.high[flap]          # at the limit
    for k in range(100):
        u = base + gen.signal(k * model.dt_s, np.zeros(model.n_actuators), base)
        assert np.all(u <= model.actuators.high + 1e-12) and np.all(u >= model.actuators.low - 1e-12)
    users = np.abs(d.directions[flap]) > 0
    assert np.all(gen.headroom_scale[users] == 0.0)
    assert np.all(gen.headroom_scale[~users] == 1.0)
    # half-way to the limit: scaled to what fits
    base[flap] = 0.5 * model.actuators.high[flap]
    gen.signal(1.0, np.zeros(model.n_actuators), base)
    peak = np.abs(d.directions[flap]).sum()
    expected = min(1.0, (model.actuators.high[flap] - base[flap]) / peak)
    assert gen.headroom_scale[users].max() <= expected + 1e-12


def test_off_is_no_probe_at_all(model: VehicleModel, nominal: LqrGain) -> None:
    settings = ProbeConfig()
    assert make_probe(model, nominal, settings, "off") is None
    gen = ProbeGenerator(design_probe(model, nominal, settings), "off", settings)
    for k in range(50):
        assert not np.any(gen.signal(k * model.dt_s, np.ones(model.n_actuators)))


def test_auto_probes_only_while_the_fdi_is_unsure(model: VehicleModel, nominal: LqrGain) -> None:
    settings = ProbeConfig(auto_on_mass=0.02, auto_hold_s=0.5, auto_period_s=0.0)
    d = design_probe(model, nominal, settings)
    gen = ProbeGenerator(d, "auto", settings)
    quiet = np.full(model.n_actuators, 0.001)
    unsure = quiet.copy()
    unsure[model.actuators.names.index("elev")] = 0.05
    dt = model.dt_s
    out = [gen.signal(k * dt, quiet) for k in range(100)]
    assert not np.any(out)                                   # sure of every actuator: no probe
    on = [gen.signal((100 + k) * dt, unsure) for k in range(50)]
    assert np.abs(on[-1]).max() > 0.0 and gen.active.sum() == 1  # only the elevator's direction
    k_elev = d.targets.index(model.actuators.names.index("elev"))
    assert gen.active[k_elev]
    held = [gen.signal((150 + k) * dt, quiet) for k in range(40)]  # within auto_hold_s: still probing
    assert gen.active[k_elev] and np.abs(held[-1]).max() > 0.0
    after = [gen.signal((190 + k) * dt, quiet) for k in range(50)]  # hold over, faded out
    assert not np.any(after[-1]) and not gen.active.any()


def test_auto_runs_a_periodic_built_in_test(model: VehicleModel, nominal: LqrGain) -> None:
    settings = ProbeConfig(auto_period_s=2.0, auto_burst_s=0.5)
    gen = ProbeGenerator(design_probe(model, nominal, settings), "auto", settings)
    quiet = np.zeros(model.n_actuators)
    dt = model.dt_s
    out, active = [], []
    for k in range(400):  # 0 .. 4 s
        out.append(gen.signal(k * dt, quiet))
        active.append(gen.active.all())
    t = np.arange(400) * dt
    burst = np.fmod(t, 2.0) < 0.5
    idle = np.fmod(t, 2.0) >= 0.6  # after the 0.05 s fade-out
    assert np.all(np.array(active)[burst]) and not np.any(np.array(active)[idle])
    assert not np.any(np.array(out)[idle])
    assert np.mean(np.abs(np.array(out)[burst]).max(axis=1) > 1e-3) > 0.9


def test_bad_mode_is_a_named_error(model: VehicleModel) -> None:
    with pytest.raises(ConfigError, match=r"--probe: expected one of off, auto, always, got 'sometimes'"):
        check_probe_mode("sometimes")
    scenario = Scenario(name="x", duration_s=0.1, seed=1, manoeuvre=Manoeuvre(2.0, 0.0), source="test")
    with pytest.raises(ConfigError, match="--probe"):
        run_simulation(model, load_monitor_config(), scenario, probe="sometimes")


def test_bad_flag_value_exits_2(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    scenario = str(SCENARIOS / "paper-combined.toml")
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--scenario", scenario, "--out", str(tmp_path / "x"), "--probe", "sometimes"])
    assert exc.value.code == 2
    assert "--probe: invalid choice: 'sometimes'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert main(["run", "--link", "udpin:127.0.0.1:9", "--probe", "always"]) == 2
    assert "needs --ftc" in capsys.readouterr().err


def test_probe_settings_are_checked() -> None:
    with pytest.raises(ConfigError) as exc:
        parse_monitor_config({"probe": {"frequency_hz": 0, "max_travel_fraction": 1.5, "amplitude": 1}},
                             source="m.toml")
    text = str(exc.value)
    assert "m.toml: probe.frequency_hz: expected a number > 0, got 0" in text
    assert "m.toml: probe.max_travel_fraction: expected a number in (0, 1), got 1.5" in text
    assert "m.toml: probe.amplitude: unknown key" in text
    cfg = parse_monitor_config({"probe": {"information_per_s": 12.5}}, source="m.toml")
    assert cfg.probe.information_per_s == 12.5 and cfg.probe.frequency_hz == ProbeConfig().frequency_hz


def test_nyquist_is_refused(model: VehicleModel, nominal: LqrGain) -> None:
    with pytest.raises(ConfigError, match="Nyquist"):
        design_probe(model, nominal, ProbeConfig(frequency_hz=45.0, frequency_step_hz=2.0))


def _floating(name: str, seed: int) -> Scenario:
    return Scenario(name="probe-test", duration_s=8.0, seed=seed,
                    manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=2.5),
                    plant=PlantOptions(derivative_scatter=0.05),
                    faults=(FaultSpec(f"actuator:{name}", "floating", 4.0),), source="test")


@pytest.mark.parametrize("name", ["flap_R", "elev"])
def test_floating_surface_is_declared_with_probing_and_not_without(model: VehicleModel, name: str) -> None:
    config = load_monitor_config()
    scenario = _floating(name, 2)
    declared = {}
    for mode in ("off", "always"):
        trace = run_simulation(model, config, scenario, probe=mode)
        assert trace.x_true is not None and np.all(np.isfinite(trace.x_true))
        assert trace.probe == mode
        on_target = [e for e in trace.events if e.action == "declared" and e.target == f"actuator:{name}"]
        declared[mode] = on_target[0].t_s - 4.0 if on_target else None
        others = [e for e in trace.events if e.action == "declared" and e.target != f"actuator:{name}"]
        assert not others, others
    assert declared["off"] is None
    assert declared["always"] is not None and declared["always"] < 2.5


def test_nominal_flight_with_probe_has_no_declarations_and_little_cost(model: VehicleModel) -> None:
    from fdi_monitor.runs.metrics import control_metrics

    config = load_monitor_config()
    scenario = replace(_floating("elev", 3), faults=())
    costs = {}
    for mode in ("off", "always"):
        trace = run_simulation(model, config, scenario, probe=mode)
        assert not [e for e in trace.events if e.action == "declared"]
        costs[mode] = control_metrics(model, trace, scenario.manoeuvre)
        if mode == "always":
            assert trace.commands is not None
            flap = model.actuators.names.index("flap_L")
            assert np.ptp(trace.commands[:, flap]) > 0.05  # the probe really moves the flaperon
    assert abs(costs["always"]["climb_rate_rms_error_mps"] - costs["off"]["climb_rate_rms_error_mps"]) < 0.02  # type: ignore[operator]
    assert abs(costs["always"]["attitude_rms_error_deg"] - costs["off"]["attitude_rms_error_deg"]) < 0.5  # type: ignore[operator]


def test_benchmark_smoke(capsys) -> None:  # type: ignore[no-untyped-def]
    from benchmarks import probe

    assert probe.main(["--quick", "--jobs", "1", "--levels", "20"]) == 0
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith(("flap_L 1", "nominal 1"))]
    assert len(lines) == 4
    assert all("'finite': True" in ln for ln in lines)


def test_paper_combined_with_the_default_probe(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The paper's combined run with the MM-FTC and the default probe: both failures declared on the
    right targets (lon_L's mode on seed 1 is loss:0.25, the neighbour of floating the bank takes longest
    to tell apart: benchmarks/results/probe.md), nothing else, and the climb flown as without the probe."""
    import json

    out = tmp_path / "pc"
    assert main(["simulate", "--scenario", str(SCENARIOS / "paper-combined.toml"), "--out", str(out),
                 "--no-plots"]) == 0
    result = json.loads((out / "result.json").read_text())
    control = result["metrics"]["control"]
    assert control["probe"] == "always" and control["stable"] is True
    assert control["climb_rate_rms_error_mps"] < 0.13 and control["max_attitude_deg"] < 3.0
    declared = [(e["target"], e["mode"], e["t_s"]) for e in result["events"] if e["action"] == "declared"]
    assert {t for t, _, _ in declared} == {"actuator:lon_L", "sensor:gps"}
    lon = next(t for target, _, t in declared if target == "actuator:lon_L")
    assert 3.0 < lon < 5.0  # onset 3 s; 1.86 s after onset without the probe
    cleared = [e for e in result["events"] if e["action"] == "cleared" and e["target"] == "actuator:lon_L"]
    assert cleared and cleared[0]["t_s"] - 10.0 < 1.0  # the probe shows the recovery: 1.96 s without it


def test_effective_inputs_fold_actuator_lags_into_the_airframe(model: VehicleModel) -> None:
    """The Eagle-Eye has no actuator-lag states: its B is kept exactly (its probe is unchanged). The
    generated c172x's commands reach the airframe only through first-order lags: each lag state's column
    of A (its static gain is 1) becomes the actuator's effective column, so the rudder and the throttle,
    whose lags carry no process noise, get an information measure at all."""
    from fdi_monitor.config import load_vehicle
    from fdi_monitor.control.probe import effective_inputs
    from tests.conftest import ROOT

    np.testing.assert_array_equal(effective_inputs(model), model.B)
    c172x = load_vehicle(ROOT / "config" / "vehicles" / "c172x.toml")
    eff = effective_inputs(c172x)
    lags = [c172x.state_index(f"d_{a}") for a in c172x.actuators.names]
    assert np.all(eff[lags] == 0.0)
    for j, i in enumerate(lags):
        np.testing.assert_allclose(eff[:, j], np.where(np.arange(c172x.n_states) == i, 0.0, c172x.A[:, i]),
                                   rtol=1e-12, atol=0)
    assert eff[c172x.state_index("r"), 3] != 0.0 and eff[c172x.state_index("u"), 0] > 0.0


def test_the_c172x_probe_is_on_the_rudder_alone() -> None:
    """Under the c172x's nominal LQR in cruise the aileron and elevator are moved plenty (hundreds per
    second of information), the throttle enough; the rudder (trimmed at zero deflection, barely moved in
    wings-level flight) is starved: with its monitor file's [probe] it is the only target."""
    from fdi_monitor.config import load_vehicle
    from tests.conftest import ROOT

    c172x = load_vehicle(ROOT / "config" / "vehicles" / "c172x.toml")
    config = load_monitor_config(ROOT / "config" / "vehicles" / "c172x-monitor.toml", n_states=c172x.n_states,
                                 sensors=c172x.sensor_channels())
    gain = design_lqr(c172x, c172x.spec.controller)
    d = design_probe(c172x, gain, config.probe)
    names = c172x.actuators.names
    info = dict(zip(names, d.natural_information_per_s, strict=True))
    assert info["rudder"] < config.probe.starved_information_per_s < min(info["aileron"], info["elevator"],
                                                                         info["throttle"])
    assert [names[j] for j in d.targets] == ["rudder"]
    rudder = d.directions[:, 0]
    assert abs(rudder[names.index("rudder")]) == pytest.approx(d.amplitudes_rad[0]) and d.amplitudes_rad[0] > 0.01
    assert d.amplitudes_rad[0] <= config.probe.max_travel_fraction   # within the travel (half-travel 1)
