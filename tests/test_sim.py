"""The SITL plant: determinism, multirate schedule, fault semantics, built-in FCS."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import ACTUATORS, VehicleModel
from sim_bridge.offline import fly
from sim_bridge.sim import Simulation


def scenario(duration_s: float = 10.0, faults: tuple[FaultSpec, ...] = (), scatter: float = 0.0,
             seed: int = 7) -> Scenario:
    return Scenario(
        name="test",
        duration_s=duration_s,
        seed=seed,
        manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=2.5),
        plant=PlantOptions(derivative_scatter=scatter),
        faults=faults,
        source="test",
    )


def readings(model: VehicleModel, sc: Scenario, sensor: str, seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    rec = fly(Simulation(model, sc, seed=seed))
    return rec.samples_of(sensor)


def test_same_seed_gives_identical_samples(model: VehicleModel) -> None:
    sc = scenario(5.0, scatter=0.05)
    a, b = fly(Simulation(model, sc)), fly(Simulation(model, sc))
    assert len(a.samples) == len(b.samples)
    for x, y in zip(a.samples, b.samples, strict=True):
        assert (x.t_s, x.sensor) == (y.t_s, y.sensor)
        np.testing.assert_array_equal(x.z, y.z)
    np.testing.assert_array_equal(a.x_true, b.x_true)
    c = fly(Simulation(model, sc, seed=8))
    assert not np.array_equal(a.x_true, c.x_true)


def test_a_fault_does_not_change_the_turbulence(model: VehicleModel) -> None:
    """Random streams are per purpose: a sensor fault changes readings, not the flight."""
    clean = fly(Simulation(model, scenario(5.0)))
    faulty = fly(Simulation(model, scenario(5.0, (FaultSpec("sensor:gps", "no_signal", 1.0),))))
    np.testing.assert_array_equal(clean.x_true, faulty.x_true)


@pytest.mark.parametrize(
    ("sensor", "rate_hz"), [("gyro", 100), ("accel", 50), ("ahrs", 25), ("gps", 12.5), ("air_data", 3)]
)
def test_sample_counts_and_exact_times(model: VehicleModel, sensor: str, rate_hz: float) -> None:
    t, _ = readings(model, scenario(10.0), sensor)
    in_window = t[(t >= 0.0) & (t < 10.0)]
    assert len(in_window) == round(10.0 * rate_hz)
    # exact n / rate, no accumulated drift (3 Hz does not divide 100 Hz)
    np.testing.assert_array_equal(in_window, np.arange(len(in_window)) / rate_hz)


def test_off_grid_samples_interpolate_the_state(model: VehicleModel) -> None:
    """The 3 Hz altitude at t = 1/3 s lies between the ticks at 0.33 and 0.34 s."""
    sim = Simulation(model, scenario(2.0))
    states = {}
    air = []
    for _ in range(80):
        out = sim.tick()
        states[out.k] = out.x_true
        air.extend(s for s in out.samples if s.sensor == "air_data")
    sample = next(s for s in air if abs(s.t_s - 1 / 3) < 1e-12)
    ih = model.state_index("h")
    lo, hi = states[33][ih], states[34][ih]
    h_true = lo + (1 / 3 - 0.33) / 0.01 * (hi - lo)
    c0 = model.sensor("air_data").c0[0]
    sigma = model.sensor("air_data").sigma[0]
    assert abs(sample.z[0] - c0 - h_true) < 5 * sigma


def _window(t: np.ndarray, z: np.ndarray, start: float, end: float) -> np.ndarray:
    return z[(t >= start) & (t < end)]


def test_no_signal_is_noise_about_zero_in_absolute_terms(model: VehicleModel) -> None:
    sc = scenario(10.0, (FaultSpec("sensor:air_data", "no_signal", 2.0, 8.0),))
    t, z = readings(model, sc, "air_data")
    failed = _window(t, z, 2.0, 8.0)
    sigma = model.sensor("air_data").sigma
    assert np.all(np.abs(failed.mean(axis=0)) < 4 * sigma / np.sqrt(len(failed)))
    assert np.all(np.abs(failed) < 5 * sigma)
    healthy = _window(t, z, 8.0, 10.0)
    assert np.all(healthy[:, 0] > 100.0)  # altitude is back after the window


def test_channel_fault_fails_only_that_channel(model: VehicleModel) -> None:
    sc = scenario(6.0, (FaultSpec("sensor:ahrs", "channel", 1.0, channel="psi"),))
    t, z = readings(model, sc, "ahrs")
    failed = _window(t, z, 1.0, 6.0)
    assert abs(failed[:, 2].mean()) < 0.01            # heading reads zero-mean noise
    assert abs(_window(t, z, 0.0, 1.0)[:, 2].mean() - model.spec.trim_heading_rad) < 0.01
    # roll and pitch still follow the truth (the same as a run without the fault)
    t0, z0 = readings(model, scenario(6.0), "ahrs")
    np.testing.assert_array_equal(failed[:, :2], _window(t0, z0, 1.0, 6.0)[:, :2])


def test_noisy_scales_the_noise(model: VehicleModel) -> None:
    sc = scenario(10.0, (FaultSpec("sensor:gyro", "noisy", 0.0, scale=10.0),))
    _, z = readings(model, sc, "gyro")
    _, z0 = readings(model, scenario(10.0), "gyro")
    extra = z - z0  # same turbulence and same draws: the difference is 9 sigma n
    ratio = extra.std(axis=0) / model.sensor("gyro").sigma
    np.testing.assert_allclose(ratio, 9.0, rtol=0.1)


def test_stuck_freezes_and_bias_offsets(model: VehicleModel) -> None:
    sc = scenario(8.0, (FaultSpec("sensor:air_data", "stuck", 4.0, 6.0),
                        FaultSpec("sensor:gps", "bias", 2.0, 5.0, channel="ve", value=1.5)))
    t, z = readings(model, sc, "air_data")
    stuck = _window(t, z, 4.0, 6.0)
    last_before = _window(t, z, 0.0, 4.0)[-1]
    np.testing.assert_array_equal(stuck, np.tile(last_before, (len(stuck), 1)))
    tg, zg = readings(model, sc, "gps")
    tg0, zg0 = readings(model, scenario(8.0), "gps")
    diff = _window(tg, zg, 2.0, 5.0) - _window(tg0, zg0, 2.0, 5.0)
    np.testing.assert_allclose(diff[:, 1], 1.5, atol=1e-12)
    np.testing.assert_allclose(diff[:, 0], 0.0, atol=0)


@pytest.mark.parametrize("actuator", ACTUATORS)
def test_a_floating_actuator_has_no_effect_on_the_plant(model: VehicleModel, actuator: str) -> None:
    j = ACTUATORS.index(actuator)
    sc = scenario(2.0, (FaultSpec(f"actuator:{actuator}", "floating", 0.0),))
    quiet, kicked = Simulation(model, sc), Simulation(model, sc)
    kick = np.zeros(7)
    kick[j] = 0.1
    for _ in range(100):
        a = quiet.tick(np.zeros(7))
        b = kicked.tick(kick)
    np.testing.assert_array_equal(a.x_true, b.x_true)
    assert b.effective_rad[j] == 0.0 and b.command_rad[j] == pytest.approx(min(0.1, model.actuators.high[j]))
    # and without the fault the same kick moves the vehicle
    free = Simulation(model, scenario(2.0))
    for _ in range(100):
        c = free.tick(kick)
    assert not np.allclose(c.x_true, a.x_true)


def test_stuck_actuator_holds_its_value_at_onset(model: VehicleModel) -> None:
    sc = scenario(3.0, (FaultSpec("actuator:lon_L", "stuck", 1.0, 2.0),))
    sim = Simulation(model, sc)
    outs = [sim.tick() for _ in range(300)]
    j = ACTUATORS.index("lon_L")
    before = outs[99].effective_rad[j]
    held = {round(o.effective_rad[j], 15) for o in outs[100:200]}
    assert held == {round(before, 15)}
    assert outs[250].effective_rad[j] == outs[250].command_rad[j]


def test_loss_of_effectiveness_scales_the_actuator(model: VehicleModel) -> None:
    j = ACTUATORS.index("coll_L")
    kick = np.zeros(7)
    kick[j] = 0.02
    half = np.zeros(7)
    half[j] = 0.01
    weak = Simulation(model, scenario(2.0, (FaultSpec("actuator:coll_L", "loss", 0.5, scale=0.5),)))
    ref = Simulation(model, scenario(2.0))
    for k in range(100):
        a = weak.tick(kick)
        b = ref.tick(half if k >= 50 else kick)
        if k < 50:
            assert a.effective_rad[j] == kick[j]
        else:
            assert a.effective_rad[j] == 0.5 * kick[j] and a.command_rad[j] == kick[j]
    # same turbulence, and half the command from the onset on: the same flight
    np.testing.assert_allclose(a.x_true, b.x_true, rtol=0, atol=1e-12)


def test_inject_failure_servo_wrong_is_loss_at_half(model: VehicleModel) -> None:
    from pymavlink.dialects.v20 import common as mavlink2

    from sim_bridge.endpoint import fault_from_inject

    sim = Simulation(model, scenario(5.0))
    fault, target = fault_from_inject(sim, mavlink2.FAILURE_UNIT_SYSTEM_SERVO, mavlink2.FAILURE_TYPE_WRONG, 3)
    assert target == "actuator:lon_L"
    assert fault is not None and fault.mode == "loss" and fault.scale == 0.5
    stuck, _ = fault_from_inject(sim, mavlink2.FAILURE_UNIT_SYSTEM_SERVO, mavlink2.FAILURE_TYPE_STUCK, 1)
    assert stuck is not None and stuck.mode == "stuck" and stuck.scale is None
    bias, _ = fault_from_inject(sim, mavlink2.FAILURE_UNIT_SENSOR_GPS, mavlink2.FAILURE_TYPE_WRONG, 0)
    assert bias is not None and bias.mode == "bias" and bias.value == 1.0


def test_runtime_injection_and_recovery(model: VehicleModel) -> None:
    sim = Simulation(model, scenario(5.0))
    for _ in range(100):
        sim.tick()
    sim.inject(FaultSpec("sensor:ahrs", "no_signal", 0.0))
    assert [f.target for f in sim.active_faults()] == ["sensor:ahrs"]
    assert sim.active_faults()[0].start_s == pytest.approx(1.0)
    for _ in range(50):
        sim.tick()
    assert sim.recover("sensor:ahrs") is True
    assert sim.active_faults() == ()
    assert sim.recover("sensor:ahrs") is False
    assert sim.faults()[0].end_s == pytest.approx(1.5)


def test_injections_and_a_recovery_within_one_tick(model: VehicleModel) -> None:
    """Two injections on one target in the same tick: the second replaces the first, which never took
    effect; an injection recovered in its own tick leaves nothing behind."""
    sim = Simulation(model, scenario(5.0))
    for _ in range(10):
        sim.tick()
    sim.inject(FaultSpec("sensor:gps", "no_signal", 0.0))
    sim.inject(FaultSpec("sensor:gps", "noisy", 0.0, scale=10.0))
    assert [(f.target, f.mode) for f in sim.active_faults()] == [("sensor:gps", "noisy")]
    assert sim.recover("sensor:gps") is True
    assert sim.active_faults() == () and sim.faults() == ()
    sim.tick()


def test_scatter_makes_the_plant_differ_from_the_model(model: VehicleModel) -> None:
    sim = Simulation(model, scenario(1.0, scatter=0.05))
    assert not np.allclose(sim.plant.A, model.A)
    same = Simulation(model, scenario(1.0))
    np.testing.assert_array_equal(same.plant.A, model.A)


@pytest.mark.parametrize("fault", [None, *(f"actuator:{a}" for a in ACTUATORS)])
def test_built_in_fcs_flies_the_hover_to_climb(model: VehicleModel, fault: str | None) -> None:
    faults = () if fault is None else (FaultSpec(fault, "floating", 3.0, 10.0),)
    sim = Simulation(model, scenario(20.0, faults, scatter=0.05))
    rec = fly(sim)
    ix = model.state_index
    climb = -rec.x_true[:, ix("w")]
    tail = rec.t_s >= 16.0
    assert abs(climb[tail].mean() - 2.5) < 0.1
    attitude_deg = np.degrees(np.abs(rec.x_true[:, [ix("phi"), ix("theta")]])).max()
    drift_mps = np.abs(rec.x_true[:, [ix("u"), ix("v")]]).max()
    if fault is None or not ("coll" in fault or "lon" in fault):
        assert attitude_deg < 3.0 and drift_mps < 1.5
    else:
        # a rotor control floating: the built-in (not reconfigured) FCS keeps the vehicle stable but
        # banks, yaws and drifts while the other rotor does the work; the MM-FTC is there for this
        assert attitude_deg < 30.0 and drift_mps < 20.0


def test_external_command_is_clipped_to_travel(model: VehicleModel) -> None:
    sim = Simulation(model, scenario(1.0))
    out = sim.tick(np.full(7, 5.0))
    np.testing.assert_allclose(out.command_rad, model.actuators.high)
    assert out.external is True
    assert sim.tick().external is False


def test_fault_windows_use_scenario_time(model: VehicleModel) -> None:
    f = FaultSpec("sensor:gps", "no_signal", 3.5, 16.0)
    sim = Simulation(model, scenario(20.0, (f,)))
    assert sim.active_faults(3.49) == () and sim.active_faults(3.5) == (f,)
    assert sim.active_faults(16.0) == ()
    assert replace(f, end_s=None).active_at(1e6)
