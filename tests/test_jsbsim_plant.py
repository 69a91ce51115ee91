"""The JSBSim plant behind the SITL's Simulation interface: flights, faults, and the FDI on them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fdi_monitor import cli
from fdi_monitor.config import load_monitor_config, load_scenario, load_vehicle
from fdi_monitor.errors import ConfigError
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, parse_scenario
from fdi_monitor.runs.metrics import metrics
from fdi_monitor.runs.simulate import run_simulation
from sim_bridge.jsbsim_plant import JsbsimSimulation
from sim_bridge.plants import make_simulation, plant_kind
from sim_bridge.sim import Simulation

ROOT = Path(__file__).resolve().parent.parent
C172X = ROOT / "config" / "vehicles" / "c172x.toml"
MONITOR = ROOT / "config" / "vehicles" / "c172x-monitor.toml"
SCENARIOS = ROOT / "config" / "scenarios"


@pytest.fixture(scope="module")
def c172x():  # type: ignore[no-untyped-def]
    model = load_vehicle(C172X)
    config = load_monitor_config(MONITOR, n_states=model.n_states, sensors=[s.name for s in model.sensors])
    return model, config


def _scenario(model, name: str):  # type: ignore[no-untyped-def]
    return load_scenario(SCENARIOS / name, model.sensor_channels(), model.actuators.names)


def test_the_vehicle_file_chooses_the_plant(c172x) -> None:  # type: ignore[no-untyped-def]
    model, _ = c172x
    scenario = _scenario(model, "c172x-cruise.toml")
    assert plant_kind(model, replace(scenario, plant=PlantOptions())) == "jsbsim"   # from [origin]
    assert isinstance(make_simulation(model, scenario), JsbsimSimulation)
    eagle = load_vehicle()
    nominal = load_scenario(SCENARIOS / "nominal.toml", eagle.sensor_channels(), eagle.actuators.names)
    assert plant_kind(eagle, nominal) == "linear"
    assert isinstance(make_simulation(eagle, nominal), Simulation)
    with pytest.raises(ConfigError, match=r"plant.turbulence: JSBSim's turbulence needs plant.kind"):
        make_simulation(eagle, replace(nominal, plant=PlantOptions(turbulence="light")))
    with pytest.raises(ConfigError, match=r"origin.jsbsim_aircraft"):
        make_simulation(eagle, replace(nominal, plant=PlantOptions(kind="jsbsim")))


def test_scenario_plant_keys_are_checked() -> None:
    base = {"name": "x", "duration_s": 5.0, "seed": 1, "manoeuvre": {"climb_start_s": 1.0, "climb_rate_mps": 0.0}}
    good = parse_scenario({**base, "plant": {"kind": "jsbsim", "turbulence": "moderate"}}, source="s.toml",
                          sensors={}, actuators=())
    assert good.plant.kind == "jsbsim" and good.plant.turbulence == "moderate"
    with pytest.raises(ConfigError) as info:
        parse_scenario({**base, "plant": {"kind": "nonlinear", "turbulence": 3}}, source="s.toml",
                       sensors={}, actuators=())
    assert str(info.value).splitlines() == [
        "s.toml: plant.kind: expected one of 'linear', 'jsbsim', got 'nonlinear'",
        "s.toml: plant.turbulence: expected one of 'none', 'light', 'moderate', 'severe', got integer 3",
    ]


def test_fcs_holds_the_trim_and_follows_the_climb(c172x) -> None:  # type: ignore[no-untyped-def]
    model, _ = c172x
    scenario = replace(_scenario(model, "c172x-nominal.toml"), duration_s=15.0,
                       manoeuvre=Manoeuvre(climb_start_s=3.0, climb_rate_mps=2.0))
    sim = make_simulation(model, scenario, seed=3)
    h, w = model.state_index("h"), model.state_index("w")
    climb = []
    while not sim.finished:
        out = sim.tick()
        climb.append((out.t_s, -out.x_true[w], out.x_true[h]))
    t, rate, alt = np.array(climb).T
    # climbing at the commanded 2 m/s (on average over the last 5 s, light turbulence) and ~20 m up
    assert np.mean(rate[t > 10.0]) == pytest.approx(2.0, abs=0.5)
    assert 10.0 < alt[-1] < 30.0
    assert np.max(np.abs(np.degrees(sim.x_true[[model.state_index("phi"), model.state_index("theta")]]))) < 15.0


def test_actuator_faults_act_on_the_aircraft(c172x) -> None:  # type: ignore[no-untyped-def]
    model, _ = c172x
    scenario = replace(_scenario(model, "c172x-cruise.toml"), duration_s=6.0, faults=(
        FaultSpec("actuator:elevator", "stuck", 1.0),
        FaultSpec("actuator:throttle", "floating", 2.0),
    ))
    sim = make_simulation(model, scenario, seed=1)
    assert isinstance(sim, JsbsimSimulation)
    e, thr = model.actuators.names.index("elevator"), model.actuators.names.index("throttle")
    held = None
    thrust = []
    while not sim.finished:
        out = sim.tick(np.array([0.0, 0.0, 0.05 * np.sin(3.0 * sim.t_s), 0.0]))
        if out.t_s >= 1.0:
            held = out.effective_rad[e] if held is None else held
            assert out.effective_rad[e] == held          # stuck: held at its value at onset
        if out.t_s >= 2.0:
            # engine out: throttle at zero, whatever the controller asks
            assert out.effective_rad[thr] == pytest.approx(-model.actuators.trim_rad[thr])
        thrust.append(sim._fdm["propulsion/engine/thrust-lbs"])
    assert thrust[150] > 200.0 and thrust[-1] < 0.5 * thrust[150]


def test_loss_of_effectiveness_acts_on_the_aircraft(c172x) -> None:  # type: ignore[no-untyped-def]
    """A ``loss`` fault (also what MAV_CMD_INJECT_FAILURE SYSTEM_SERVO WRONG injects) scales the actual
    deflection; it used to stop the JSBSim plant with "not simulated"."""
    model, _ = c172x
    scenario = replace(_scenario(model, "c172x-cruise.toml"), duration_s=3.0,
                       faults=(FaultSpec("actuator:aileron", "loss", 1.0, scale=0.5),))
    sim = make_simulation(model, scenario, seed=1)
    a = model.actuators.names.index("aileron")
    trim = model.actuators.trim_rad[a]
    while not sim.finished:
        out = sim.tick(np.array([0.0, 0.05, 0.0, 0.0]))
        expected = 0.5 * (trim + out.command_rad[a]) - trim if out.t_s >= 1.0 else out.command_rad[a]
        assert out.effective_rad[a] == pytest.approx(expected)


def test_sensor_faults_on_the_jsbsim_plant(c172x) -> None:  # type: ignore[no-untyped-def]
    model, _ = c172x
    scenario = replace(_scenario(model, "c172x-cruise.toml"), duration_s=3.0,
                       faults=(FaultSpec("sensor:accel", "no_signal", 1.0),))
    sim = make_simulation(model, scenario, seed=1)
    az_before, az_after = [], []
    while not sim.finished:
        for s in sim.tick().samples:
            if s.sensor == "accel":
                (az_after if s.t_s >= 1.0 else az_before).append(s.z[model.sensor("accel").channels.index("az")])
    assert np.mean(az_before) == pytest.approx(-9.78, abs=0.3)     # 1 g from JSBSim's forces
    assert abs(np.mean(az_after)) < 0.05 and np.std(az_after) < 0.1   # noise about zero


def test_nominal_cruise_nothing_declared(c172x) -> None:  # type: ignore[no-untyped-def]
    model, config = c172x
    scenario = replace(_scenario(model, "c172x-cruise.toml"), duration_s=15.0)
    trace = run_simulation(model, config, scenario, seed=1, controller="fcs")
    assert [e for e in trace.events if e.action == "declared"] == []


def test_elevator_floating_is_identified(c172x) -> None:  # type: ignore[no-untyped-def]
    model, config = c172x
    scenario = _scenario(model, "c172x-elevator.toml")
    trace = run_simulation(model, config, scenario, seed=1, controller="fcs")
    declared = [e for e in trace.events if e.action == "declared"]
    assert declared, "nothing declared"
    first = declared[0]
    assert (first.target, first.mode) == ("actuator:elevator", "floating")
    assert 5.0 <= first.t_s <= 5.5
    m = metrics(model, trace)
    assert m["faults"][0]["detected"] is True  # type: ignore[index]


def test_an_engine_out_is_not_blamed_on_the_sensors(c172x) -> None:  # type: ignore[no-untyped-def]
    """While the actuator bank is unsure (here: the engine out it has just declared) the sensor banks take
    only their own samples' likelihoods: with the other sensors' too, the air data's ``noisy`` explained
    the transient and was declared 0.9 s after the engine out (seeds 1 and 2)."""
    model, config = c172x
    assert config.fdi.cross_likelihoods
    scenario = _scenario(model, "c172x-engine-out.toml")
    for seed in (1, 2):
        trace = run_simulation(model, config, scenario, seed=seed, controller="fcs")
        declared = [(e.target, e.mode) for e in trace.events if e.action == "declared"]
        assert declared == [("actuator:throttle", "floating")], seed


def test_rudder_floating_is_declared_with_the_probe_and_not_without(c172x) -> None:  # type: ignore[no-untyped-def]
    """The rudder trims at zero deflection and wings-level cruise barely moves it: floating, it changes nothing
    the FDI can see. The MM-FTC's probe (c172x-monitor.toml [probe]: the rudder alone, 0.25 of its travel
    at 3 Hz) makes the difference: declared within 1.5 s with it, never without."""
    model, config = c172x
    scenario = replace(_scenario(model, "c172x-cruise.toml"), duration_s=10.0, seed=6,
                       faults=(FaultSpec("actuator:rudder", "floating", 6.0),))
    delays = {}
    for probe in ("off", "always"):
        trace = run_simulation(model, config, scenario, seed=6, controller="mm-ftc", probe=probe)
        hit = [e for e in trace.events if e.action == "declared" and e.target == "actuator:rudder"]
        delays[probe] = hit[0].t_s - 6.0 if hit else None
        if probe == "always":
            assert trace.commands is not None
            rudder = model.actuators.names.index("rudder")
            assert np.ptp(trace.commands[:, rudder]) > 0.4   # the probe really moves the rudder (+-0.25)
            assert hit and hit[0].mode == "floating"
    assert delays["off"] is None
    assert delays["always"] is not None and 0.0 <= delays["always"] < 1.5


def test_j3cub_from_the_same_command_flies_with_nothing_declared(tmp_path: Path) -> None:
    vehicle = tmp_path / "j3cub.toml"
    assert cli.main(["model", "jsbsim", "J3Cub", "--speed-kt", "65", "--altitude-ft", "2000",
                     "--out", str(vehicle)]) == 0
    out = tmp_path / "run"
    assert cli.main(["simulate", "--vehicle", str(vehicle), "--config", str(MONITOR), "--scenario",
                     str(SCENARIOS / "c172x-nominal.toml"), "--controller", "fcs", "--seed", "1", "--no-plots",
                     "--out", str(out)]) == 0
    import json

    result = json.loads((out / "result.json").read_text())
    assert result["events"] == []
    assert result["metrics"]["control"]["stable"] is True
