"""Naming rules of the decisions (issue 13): a stuck actuator held closer to its floating position than the
data can resolve while the mode is named counts as floating (fdi_monitor.fdi.decision.stuck_fold_rad)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fdi_monitor.config import load_monitor_config, load_vehicle
from fdi_monitor.fdi.decision import Event, offset_information, stuck_fold_rad
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.model.monitor_config import MonitorConfig
from fdi_monitor.model.vehicle import VehicleModel


@pytest.fixture(scope="module")
def model() -> VehicleModel:
    return load_vehicle()


@pytest.fixture(scope="module")
def config() -> MonitorConfig:
    return load_monitor_config()


def test_offset_information_by_hand_for_a_flaperon(model: VehicleModel, config: MonitorConfig) -> None:
    j = model.actuators.names.index("flap_R")
    q = np.diag(model.Qc)
    by_hand = sum(model.B[i, j] ** 2 / q[i] for i in range(model.n_states) if q[i] > 0)
    for s in model.sensors:
        r = np.square(s.sigma) * config.fdi.variance_scale(s.name)
        by_hand += sum(s.D[c, j] ** 2 / r[c] for c in range(s.size)) / s.period_s
    assert offset_information(model, config.fdi)[j] == pytest.approx(by_hand, rel=1e-12)
    assert by_hand > 0.0


def test_the_fold_is_where_the_naming_window_separates_the_two_by_the_settled_odds(
        model: VehicleModel, config: MonitorConfig) -> None:
    d = config.decision
    fold = stuck_fold_rad(model, config.fdi, d)
    g = offset_information(model, config.fdi)
    # at the fold, the expected log-likelihood ratio over mode_wait_s is the odds of a settled mode
    kl = 0.5 * d.mode_wait_s * fold ** 2 * g
    np.testing.assert_allclose(kl, math.log(d.mode_share / (1.0 - d.mode_share)), rtol=1e-12)
    half = 0.5 * (np.asarray(model.actuators.high) - np.asarray(model.actuators.low))
    names = model.actuators.names
    frac = dict(zip(names, fold / half, strict=True))
    # the collectives' effect is resolved far inside 5 % of their travel, the flaperons' and elevator's not
    assert frac["coll_L"] < 0.05 and frac["coll_R"] < 0.05
    assert frac["flap_L"] > 0.1 and frac["flap_R"] > 0.1 and frac["elev"] > 0.1
    # a longer naming window resolves smaller offsets
    from dataclasses import replace
    longer = stuck_fold_rad(model, config.fdi, replace(d, mode_wait_s=4 * d.mode_wait_s))
    np.testing.assert_allclose(longer, fold / 2.0, rtol=1e-12)


def test_an_actuator_without_an_information_measure_keeps_the_fraction_of_travel(config: MonitorConfig) -> None:
    model = load_vehicle("config/vehicles/j3cub.toml")
    g = offset_information(model, config.fdi)
    half = 0.5 * (np.asarray(model.actuators.high) - np.asarray(model.actuators.low))
    fold = stuck_fold_rad(model, config.fdi, config.decision)
    none = g == 0.0
    assert none.any()
    np.testing.assert_allclose(fold[none], config.decision.stuck_near_trim_fraction * half[none], rtol=1e-12)


@pytest.mark.parametrize("inside", [True, False])
def test_the_decision_view_folds_a_stuck_flaperon_only_inside_the_fold(
        model: VehicleModel, config: MonitorConfig, inside: bool) -> None:
    pipe = FdiPipeline(model, config)
    ab = pipe.imm.actuator_bank
    cols = [h.column for h in ab.hypotheses]
    j = model.actuators.names.index("flap_R")
    stuck, floating = cols.index("actuator:flap_R:stuck"), cols.index("actuator:flap_R:floating")
    fold = stuck_fold_rad(model, config.fdi, config.decision)[j]
    pipe.imm.u_held[stuck, j] = (0.9 if inside else 1.1) * fold
    mu = np.full(ab.size, 1e-6)
    mu[stuck], mu[floating], mu[0] = 0.6, 0.3, 0.1
    mu /= mu.sum()
    pipe.imm.log_mu[-1][:] = np.log(mu)
    view = pipe._decision_view(len(pipe.decisions) - 1)
    assert view is not None
    # (flap_R's loss points, on no evidence yet, count as floating too: the next tests)
    unresolved = [cols.index(f"actuator:flap_R:loss:{e:g}") for e in config.fdi.loss_effectiveness_grid
                  if e <= config.decision.loss_max_effectiveness]
    loss = float(mu[unresolved].sum())
    if inside:
        assert view[stuck] == 0.0
        assert view[floating] == pytest.approx(mu[stuck] + mu[floating] + loss, rel=1e-9)
    else:
        assert view[stuck] == pytest.approx(mu[stuck], rel=1e-9)
        assert view[floating] == pytest.approx(mu[floating] + loss, rel=1e-9)


def test_a_loss_counts_as_floating_until_the_data_have_told_them_apart(
        model: VehicleModel, config: MonitorConfig) -> None:
    pipe = FdiPipeline(model, config)
    ab = pipe.imm.actuator_bank
    cols = [h.column for h in ab.hypotheses]
    j = model.actuators.names.index("flap_L")
    floating = cols.index("actuator:flap_L:floating")
    quarter, half = cols.index("actuator:flap_L:loss:0.25"), cols.index("actuator:flap_L:loss:0.5")
    mu = np.full(ab.size, 1e-6)
    mu[quarter], mu[half], mu[floating], mu[0] = 0.4, 0.2, 0.3, 0.1
    mu /= mu.sum()
    pipe.imm.log_mu[-1][:] = np.log(mu)  # nominal 0.1: below clear_probability, the information gathers
    amplitude = np.radians(16.0)
    g = offset_information(model, config.fdi)[j]
    odds = math.log(config.decision.mode_share / (1.0 - config.decision.mode_share))
    by_hand = {0.25: 0.0, 0.5: 0.0}
    view = None
    for k in range(200):
        pipe._u = np.zeros(model.n_actuators)
        pipe._u[j] = amplitude * math.sin(2 * math.pi * 3.0 * k * model.dt_s)
        pipe._gather_loss_information()
        for e in by_hand:
            by_hand[e] += 0.5 * g * (e * pipe._u[j]) ** 2 * model.dt_s
        view = pipe._decision_view(len(pipe.decisions) - 1)
        assert view is not None
        for e, row in ((0.25, quarter), (0.5, half)):
            if by_hand[e] <= odds * (1 - 1e-9):
                assert view[row] == 0.0, (k, e)
            elif by_hand[e] > odds * (1 + 1e-9):
                assert view[row] == pytest.approx(mu[row], rel=1e-9), (k, e)
    # after 2 s of a 16 deg sine both are told apart (0.5 loses its fold 4x sooner than 0.25)
    assert by_hand[0.25] > odds and view is not None and view[quarter] > 0.0
    # the nominal back above clear_probability: the information starts afresh
    pipe.imm.log_mu[-1][:] = np.log(np.r_[0.99, np.full(ab.size - 1, 0.01 / (ab.size - 1))])
    pipe._gather_loss_information()
    assert not pipe._loss_kl.any()


# --------------------------------------------------------------------------- one sensor's bias, one sensor's failure


def _declare(pipe: FdiPipeline, sensor: str, label: str) -> int:
    bank = next(i for i, b in enumerate(pipe.imm.sensor_banks) if b.name == f"sensor:{sensor}")
    d = pipe.decisions[bank]
    d.declared = [h.label for h in d.bank.hypotheses].index(label)
    d.mode = label
    pipe._refresh_explanations()
    return bank


def test_another_sensors_declared_bias_explains_the_drift_modes_only(
        model: VehicleModel, config: MonitorConfig) -> None:
    pipe = FdiPipeline(model, config)
    _declare(pipe, "gyro", "bias")
    ahrs = next(i for i, b in enumerate(pipe.imm.sensor_banks) if b.name == "sensor:ahrs")
    gyro = next(i for i, b in enumerate(pipe.imm.sensor_banks) if b.name == "sensor:gyro")
    assert pipe._explained(ahrs)
    assert not pipe._explained(gyro)  # not by its own declaration
    labels = [h.label for h in pipe.imm.sensor_banks[ahrs].hypotheses]
    mu = np.full(len(labels), 0.01)
    for lab in ("bias:theta", "channel:phi", "noisy", "stuck:psi", "no_signal"):
        mu[labels.index(lab)] = 0.1
    mu /= mu.sum()
    pipe.imm.log_mu[ahrs][:] = np.log(mu)
    pipe.imm.bias[ahrs][labels.index("bias:theta")] = 1.0  # a large learnt bias: not one the view folds anyway
    view = pipe._decision_view(ahrs)
    assert view is not None
    drift = np.array([lab.startswith(("bias", "channel:")) or lab == "noisy" for lab in labels])
    assert np.all(view[drift] == 0.0)
    kept = ~drift
    kept[0] = False
    np.testing.assert_allclose(view[kept], mu[kept], rtol=1e-12)  # stuck and no_signal: no drift explains them
    assert view[0] == pytest.approx(mu[0] + mu[drift].sum(), rel=1e-12)
    # the bank's own belief is untouched (only the decisions are held)
    np.testing.assert_allclose(np.exp(pipe.imm.log_mu[ahrs]), mu, rtol=1e-12)


def test_an_explained_sensors_bias_hypotheses_do_not_learn(model: VehicleModel, config: MonitorConfig) -> None:
    from fdi_monitor.fdi.samples import Sample

    pipe = FdiPipeline(model, config)
    ahrs = next(i for i, b in enumerate(pipe.imm.sensor_banks) if b.name == "sensor:ahrs")
    gyro = next(i for i, b in enumerate(pipe.imm.sensor_banks) if b.name == "sensor:gyro")
    pipe.on_sample(Sample(0.0, "ahrs", model.sensors[ahrs].c0.copy()))
    assert pipe.imm.bias_allowed
    _declare(pipe, "gyro", "bias")
    pipe.on_sample(Sample(0.04, "ahrs", model.sensors[ahrs].c0.copy()))
    assert not pipe.imm.bias_allowed
    pipe.on_sample(Sample(0.05, "gyro", model.sensors[gyro].c0.copy()))
    assert pipe.imm.bias_allowed  # the gyro's own bias hypotheses go on learning


def test_the_hold_lasts_the_grace_after_the_bias_is_cleared(model: VehicleModel, config: MonitorConfig) -> None:
    pipe = FdiPipeline(model, config)
    gyro = _declare(pipe, "gyro", "bias")
    ahrs = next(i for i, b in enumerate(pipe.imm.sensor_banks) if b.name == "sensor:ahrs")
    pipe.k = 1000  # 10 s
    d = pipe.decisions[gyro]
    d.declared, d.mode = None, None
    grace = config.decision.bias_recovery_grace_s
    pipe._drift_cleared_s[gyro] = pipe.t_s - 0.5 * grace
    pipe._refresh_explanations()
    assert pipe._explained(ahrs)
    pipe._drift_cleared_s[gyro] = pipe.t_s - 1.01 * grace
    pipe._refresh_explanations()
    assert not pipe._explained(ahrs)
    # a declared failure that is not a drift (a dead gyro) explains the drifts only with "any-failure"
    _declare(pipe, "gyro", "no_signal")
    assert pipe._explained(ahrs)
    strict = FdiPipeline(model, replace(config, decision=replace(config.decision, drift_explained_by="sensor-drift")))
    _declare(strict, "gyro", "no_signal")
    assert not strict._explained(ahrs)


def _declare_actuator(pipe: FdiPipeline, actuator: str, mode: str) -> None:
    d = pipe.decisions[-1]
    d.declared = [h.column for h in d.bank.hypotheses].index(f"actuator:{actuator}:{mode}")
    d.mode = mode
    pipe._refresh_explanations()


def _hold_mass(pipe: FdiPipeline, bank: int, masses: dict[int, float]) -> None:
    mu = np.full(pipe.imm.sensor_banks[bank].size, 1e-9)
    for i, m in masses.items():
        mu[i] = m
    mu[0] = 1.0 - (mu.sum() - mu[0])
    pipe.imm.log_mu[bank][:] = np.log(mu)


@pytest.mark.parametrize("explained_by", ["sensor-drift", "any-failure"])
def test_a_declared_actuator_failure_bars_the_sensors_drift_modes(
        model: VehicleModel, config: MonitorConfig, explained_by: str) -> None:
    """A stuck collective's model error drifts the air data (the soak's ``noisy`` mid-fault): with
    "any-failure" its declaration, and the grace after it clears, bar every sensor's drift modes from
    being declared, while the target's mass still counts (a silent sensor, whose onset first splits its
    mass with the drift modes, is declared as soon as ``no_signal`` leads); with "sensor-drift" nothing
    an actuator does explains a sensor's drift."""
    pipe = FdiPipeline(model, replace(config, decision=replace(config.decision, drift_explained_by=explained_by)))
    pipe.imm.learning = True  # past the warm-up
    names = [b.name for b in pipe.imm.sensor_banks]
    air = names.index("sensor:air_data")
    labels = [h.label for h in pipe.imm.sensor_banks[air].hypotheses]
    noisy, dead = labels.index("noisy"), labels.index("no_signal")
    pipe.k = 1000  # 10 s
    assert not pipe._explained(air)
    _declare_actuator(pipe, "coll_R", "stuck")
    bars = explained_by == "any-failure"
    assert all(pipe._explained(i) is bars for i in range(len(names)))
    # noisy holds 0.95 for twice the weak confirmation: declared only when nothing explains it
    _hold_mass(pipe, air, {noisy: 0.95})
    steps = round(2 * config.decision.declare_weak_confirm_s / model.dt_s)
    seen: list[Event] = []
    for _ in range(steps):
        pipe.k += 1
        seen += pipe._evaluate(air, pipe.t_s)
        if any(e.action == "declared" for e in seen):
            break
    events = [e for e in seen if e.action != "held"]
    if bars:
        assert events == [] and pipe.decisions[air].declared is None
        # ... nor held: an actuator's failure bars it, which the bundled decision.held_events ("sensor") does
        # not report (tests/test_held.py)
        assert seen == []
        # the same mass, now with no_signal leading: declared at once (the target has waited long enough)
        _hold_mass(pipe, air, {noisy: 0.15, dead: 0.8})
        pipe.k += 1
        events = pipe._evaluate(air, pipe.t_s)
        assert [(e.action, e.mode) for e in events] == [("declared", "no_signal")]
    else:
        assert [(e.action, e.target, e.mode) for e in events] == [("declared", "sensor:air_data", "noisy")]
        return
    # the actuator cleared through its bank's own decision: the bar lasts the grace from that event
    ab = pipe.imm.log_mu[-1]
    ab[:] = math.log(1e-12)
    ab[0] = 0.0
    grace = config.decision.bias_recovery_grace_s
    t0 = pipe.t_s
    for _ in range(round(config.decision.clear_confirm_s / model.dt_s) + 1):
        pipe.k += 1
        pipe._evaluate(len(pipe.decisions) - 1, pipe.t_s)
    assert pipe.decisions[-1].declared is None and pipe.decisions[-1].last_cleared_s >= t0
    gps = names.index("sensor:gps")
    assert pipe._explained(gps)  # the air data's declared failure bars the others' drift modes too
    pipe.decisions[air].declared, pipe.decisions[air].mode = None, None
    pipe._refresh_explanations()
    assert pipe._explained(gps)  # the actuator's grace
    pipe.k += round(1.01 * grace / model.dt_s)
    assert not pipe._explained(gps)


def test_a_whole_gyro_bias_is_not_blamed_on_the_ahrs() -> None:
    """The cascade of benchmarks/results/partial_failures.md (seed 1 of the gyro-bias runs: before this rule
    the AHRS was declared ``bias`` 4.8 s after the gyro's bias was)."""
    from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
    from fdi_monitor.runs.simulate import run_simulation

    model, config = load_vehicle(), load_monitor_config()
    sc = Scenario(name="gyro-bias", duration_s=14.0, seed=1, manoeuvre=Manoeuvre(climb_start_s=2.0, climb_rate_mps=2.5),
                  plant=PlantOptions(derivative_scatter=0.05),
                  faults=(FaultSpec("sensor:gyro", "bias", 5.0, value=0.03),), source="test")
    trace = run_simulation(model, config, sc, seed=1, controller="fcs", probe="off")
    declared = [(e.target, e.mode) for e in trace.events if e.action == "declared"]
    assert ("sensor:gyro", "bias") in declared
    assert [t for t, _ in declared if t != "sensor:gyro"] == []


def test_no_fold_once_the_bank_has_told_stuck_from_floating(model: VehicleModel, config: MonitorConfig) -> None:
    """Inside the fold, but stuck leads floating by more than the settled odds (4:1): the data have
    resolved them (the actuator is jammed further out than the stuck model's averaged position)."""
    pipe = FdiPipeline(model, config)
    ab = pipe.imm.actuator_bank
    cols = [h.column for h in ab.hypotheses]
    j = model.actuators.names.index("elev")
    stuck, floating = cols.index("actuator:elev:stuck"), cols.index("actuator:elev:floating")
    pipe.imm.u_held[stuck, j] = 0.5 * stuck_fold_rad(model, config.fdi, config.decision)[j]
    odds = config.decision.mode_share / (1.0 - config.decision.mode_share)
    for ratio, folded in ((0.9 * odds, True), (1.1 * odds, False)):
        mu = np.full(ab.size, 1e-6)
        mu[floating], mu[0] = 0.15, 0.05
        mu[stuck] = ratio * mu[floating]
        mu /= mu.sum()
        pipe.imm.log_mu[-1][:] = np.log(mu)
        view = pipe._decision_view(len(pipe.decisions) - 1)
        assert view is not None
        assert bool(view[stuck] == 0.0) is folded, ratio
