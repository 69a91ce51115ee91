"""Floating = the vehicle file's floating position (a JSBSim aircraft: zero deflection, engine out), not
"held at trim": the actuator bank's floating hypotheses carry the affine term ``B_j effect_j (floating_j -
trim_j)``; without ``[actuators] floating_rad`` (the Eagle-Eye) nothing changes."""

from __future__ import annotations

import re
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fdi_monitor.config import load_monitor_config, load_scenario, load_vehicle
from fdi_monitor.errors import ConfigError
from fdi_monitor.fdi import kernels
from fdi_monitor.fdi.hypotheses import build_banks
from fdi_monitor.fdi.imm import CoupledImm
from fdi_monitor.model.monitor_config import FdiConfig, parse_monitor_config
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.model.vehicle_file import parse_vehicle
from fdi_monitor.runs.simulate import run_simulation
from sim_bridge.sim import Simulation

ROOT = Path(__file__).resolve().parent.parent
C172X = ROOT / "config" / "vehicles" / "c172x.toml"
MONITOR = ROOT / "config" / "vehicles" / "c172x-monitor.toml"
SCENARIOS = ROOT / "config" / "scenarios"


def test_the_affine_term_of_a_two_state_toy_by_hand() -> None:
    """Two states, two actuators trimmed at u_trim = (0.3, -0.2), both floating to 0 absolute (actuator 0
    with a measured effect of 0.5): the floating models predict x' = Ad x + Bd u_eff with the floating
    actuator's input replaced by effect * (0 - trim), the affine term -B_j effect_j u_trim_j; every other
    model the posterior-expected input."""
    Ad = np.array([[0.9, 0.1], [0.0, 0.8]])
    Bd = np.array([[0.5, 0.0], [0.2, 1.0]])
    u = np.array([0.05, -0.02])                       # the command (perturbation from trim)
    # actuator bank: nominal, actuator 0 floating, actuator 1 floating (as build_banks lays it out)
    health = np.array([[1.0, 1.0], [0.0, 1.0], [1.0, 0.0]])
    held = np.zeros((3, 2))
    offset = np.array([[0.0, 0.0], [0.5 * (0.0 - 0.3), 0.0], [0.0, 0.0 - (-0.2)]])
    mu = np.array([0.7, 0.2, 0.1])
    act_first = 1                                     # model 0: one sensor-bank model before the bank
    # the kernels keep the model axis last: u_eff is (actuators, models); .T views it model by model
    u_eff_s = np.zeros((2, 4))
    kernels.effective_inputs(u, act_first, np.log(mu), health, held, np.zeros((3, 2)), u_eff_s, offset)
    u_eff = u_eff_s.T
    # by hand: nominal (0.05, -0.02); actuator 0 floating (-0.15, -0.02); actuator 1 floating (0.05, 0.2)
    np.testing.assert_allclose(u_eff[1], [0.05, -0.02], atol=1e-15)
    np.testing.assert_allclose(u_eff[2], [-0.15, -0.02], atol=1e-15)
    np.testing.assert_allclose(u_eff[3], [0.05, 0.2], atol=1e-15)
    # the sensor-bank model: 0.7 (0.05, -0.02) + 0.2 (-0.15, -0.02) + 0.1 (0.05, 0.2)
    np.testing.assert_allclose(u_eff[0], [0.035 - 0.03 + 0.005, -0.014 - 0.004 + 0.02], atol=1e-15)

    x_s = np.ascontiguousarray(np.array([[1.0, -1.0]] * 4).T)
    P_s = np.ascontiguousarray(np.tile(np.eye(2), (4, 1, 1)).transpose(1, 2, 0))
    kernels.predict(x_s, P_s, Ad, Bd, np.zeros((2, 2)), u_eff_s, np.full(2, np.inf))
    x = x_s.T
    # actuator 0 floating: Ad (1, -1) = (0.8, -0.8); Bd (-0.15, -0.02) = (-0.075, -0.05)
    np.testing.assert_allclose(x[2], [0.8 - 0.075, -0.8 - 0.05], atol=1e-14)
    # actuator 1 floating: Bd (0.05, 0.2) = (0.025, 0.21)
    np.testing.assert_allclose(x[3], [0.8 + 0.025, -0.8 + 0.21], atol=1e-14)


def test_the_c172x_floating_hypotheses_carry_zero_absolute_command() -> None:
    model = load_vehicle(C172X)
    act = model.actuators
    assert act.floating_rad is not None and act.floating_effect is not None
    np.testing.assert_array_equal(act.floating_rad, 0.0)
    assert 0.2 < act.floating_effect[0] < 0.6    # the throttle's measured secant over tangent
    # the surfaces' measured position change: the elevator's hysteresis stops it short of zero
    assert 0.7 < act.floating_effect[2] < 0.95
    assert all(0.0 < e <= 1.0 for e in act.floating_effect[1:])
    np.testing.assert_allclose(act.floating_delta, act.floating_effect * (0.0 - act.trim_rad))
    bank = build_banks(model, FdiConfig())[-1]
    assert bank.actuator_offset is not None
    for i, h in enumerate(bank.hypotheses):
        expected = np.zeros(model.n_actuators)
        if h.label == "floating":
            j = act.names.index(h.target.removeprefix("actuator:"))
            expected[j] = act.floating_delta[j]
        np.testing.assert_array_equal(bank.actuator_offset[i], expected, err_msg=h.column)
    # the elevator trims at 0.22 of travel: its floating hypothesis is fed ~-0.18 (0.84 of -0.22), not 0
    e = act.names.index("elevator")
    assert act.trim_rad[e] > 0.1 and act.floating_delta[e] < -0.7 * act.trim_rad[e]


def _c172x_config(model: VehicleModel) -> FdiConfig:
    return load_monitor_config(MONITOR, n_states=model.n_states, sensors=[s.name for s in model.sensors],
                               actuators=model.actuators.names).fdi


def test_a_floating_model_predicts_ad_x_plus_bd_with_its_floating_position() -> None:
    model = load_vehicle(C172X)
    imm = CoupledImm(model, _c172x_config(model))
    ab = imm.actuator_bank
    thr = [h.column for h in ab.hypotheses].index("actuator:throttle:floating")
    rng = np.random.default_rng(3)
    imm.x[:] = 0.01 * rng.standard_normal(imm.x.shape)
    x0 = imm.x[ab.first + thr].copy()
    u = np.array([0.1, 0.02, -0.03, 0.01])
    # no mixing effect: every actuator model starts from the same state
    imm.x[ab.first:ab.stop] = x0
    imm.predict(u)
    u_eff = u.copy()
    u_eff[0] = model.actuators.floating_delta[0]     # the throttle at 0: -effect * trim
    np.testing.assert_allclose(imm.x[ab.first + thr], model.Ad @ x0 + model.Bd @ u_eff, rtol=1e-9, atol=1e-12)


def test_the_eagle_eye_floating_hypotheses_are_unchanged(model: VehicleModel) -> None:
    """No floating_rad in config/eagle_eye.toml: floating = no perturbation (column of B zeroed), no affine
    term, although its actuators trim away from zero (collective 0.17, flaperons 1.05 rad)."""
    assert model.spec.actuator_floating_rad is None and model.actuators.floating_rad is None
    assert np.any(model.actuators.trim_rad != 0.0)
    np.testing.assert_array_equal(model.actuators.floating_delta, 0.0)
    bank = build_banks(model, FdiConfig())[-1]
    assert bank.actuator_offset is not None
    np.testing.assert_array_equal(bank.actuator_offset, 0.0)
    imm = CoupledImm(model, FdiConfig())
    ab = imm.actuator_bank
    j = [h.column for h in ab.hypotheses].index("actuator:coll_L:floating")
    x0 = np.linspace(-0.1, 0.1, model.n_states)
    imm.x[ab.first:ab.stop] = x0
    u = np.full(model.n_actuators, 0.01)
    imm.predict(u)
    a = np.ones(model.n_actuators)
    a[0] = 0.0
    np.testing.assert_allclose(imm.x[ab.first + j], model.Ad @ x0 + model.Bd @ (a * u), rtol=1e-12, atol=1e-14)


def _c172x_data() -> dict[str, object]:
    return tomllib.loads(C172X.read_text())


@pytest.mark.parametrize(("key", "value", "message"), [
    ("floating_rad", [0.0, 0.0, 1.5, 0.0],
     "actuators.floating_rad: expected elevator's floating position within its travel [min_rad, max_rad] = "
     "[-1.0, 1.0], got 1.5"),
    ("floating_rad", [0.0, 0.0], "actuators.floating_rad: expected a list of 4 numbers"),
    ("floating_effect", [0.4, 1.0, -1.0, 1.0], "actuators.floating_effect: expected every entry >= 0"),
])
def test_bad_floating_keys_are_refused_naming_the_key(key: str, value: list[float], message: str) -> None:
    data = _c172x_data()
    act = dict(data["actuators"])  # type: ignore[call-overload]
    act[key] = value
    data["actuators"] = act
    with pytest.raises(ConfigError) as info:
        parse_vehicle(data, source="bad.toml")
    assert f"bad.toml: {message}" in str(info.value)


def test_a_floating_effect_needs_its_floating_position() -> None:
    data = _c172x_data()
    act = dict(data["actuators"])  # type: ignore[call-overload]
    del act["floating_rad"]
    data["actuators"] = act
    message = "bad.toml: actuators.floating_effect: expected floating_rad beside it"
    with pytest.raises(ConfigError, match=re.escape(message)):
        parse_vehicle(data, source="bad.toml")


def test_the_linear_plant_puts_a_floating_actuator_at_its_floating_position() -> None:
    model = load_vehicle(C172X)
    scenario = Scenario(name="t", duration_s=0.5, seed=1, manoeuvre=Manoeuvre(0.0, 0.0),
                        faults=(FaultSpec("actuator:elevator", "floating", 0.2),),
                        plant=PlantOptions(kind="linear"))
    sim = Simulation(model, scenario, seed=1)
    e = model.actuators.names.index("elevator")
    while not sim.finished:
        out = sim.tick(np.array([0.0, 0.0, 0.05, 0.0]))
        expected = model.actuators.floating_delta[e] if out.t_s >= 0.2 else 0.05
        assert out.effective_rad[e] == pytest.approx(expected)


def test_per_actuator_recovery_rates() -> None:
    config = parse_monitor_config({"fdi": {"actuator_recovery_rate_per_h": 7200.0,
                                           "actuator_recovery_rates_per_h": {"throttle": 360.0}}},
                                  source="m.toml", actuators=("throttle", "aileron", "elevator", "rudder"))
    model = load_vehicle(C172X)
    bank = build_banks(model, config.fdi)[-1]
    for i, h in enumerate(bank.hypotheses[1:], start=1):
        rate = 360.0 if h.target == "actuator:throttle" else 7200.0
        assert bank.generator[i, 0] == pytest.approx(rate / 3600.0), h.column
    with pytest.raises(ConfigError, match=re.escape("m.toml: fdi.actuator_recovery_rates_per_h.throtle: unknown "
                                                    "actuator 'throtle' (did you mean 'throttle'?)")):
        parse_monitor_config({"fdi": {"actuator_recovery_rates_per_h": {"throtle": 360.0}}}, source="m.toml",
                             actuators=("throttle", "aileron"))
    with pytest.raises(ConfigError, match=re.escape("m.toml: fdi.actuator_recovery_rates_per_h.throttle: expected a "
                                                    "rate per hour >= 0, got -1")):
        parse_monitor_config({"fdi": {"actuator_recovery_rates_per_h": {"throttle": -1}}}, source="m.toml")
    with pytest.raises(ConfigError, match=re.escape("fdi.actuator_recovery_rates_per_h: unknown actuator 'coll_L'")):
        build_banks(model, replace(FdiConfig(), actuator_recovery_rates_per_h=(("coll_L", 1.0),)))


def test_c172x_engine_out_is_identified_as_throttle_floating() -> None:
    """JSBSim plant, light turbulence, the built-in FCS flying: the engine stops at 5 s."""
    model = load_vehicle(C172X)
    config = load_monitor_config(MONITOR, n_states=model.n_states, sensors=[s.name for s in model.sensors],
                                 actuators=model.actuators.names)
    assert config.fdi.actuator_recovery_rate("throttle") < config.fdi.actuator_recovery_rate("elevator")
    scenario = load_scenario(SCENARIOS / "c172x-engine-out.toml", model.sensor_channels(), model.actuators.names)
    trace = run_simulation(model, config, scenario, seed=1, controller="fcs")
    declared = [e for e in trace.events if e.action == "declared"]
    assert declared, "nothing declared"
    first = declared[0]
    assert (first.target, first.mode) == ("actuator:throttle", "floating")
    assert 5.0 < first.t_s <= 8.0
