"""FdiPipeline: input validation at the boundary, the time / tick / command convention (a frozen IMM
driven through the pipeline is a plain Kalman filter), and staleness (silence is not failure)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.special
import scipy.stats
from numpy.typing import NDArray

from fdi_monitor.config import load_monitor_config, load_scenario
from fdi_monitor.errors import FdiError, InputError
from fdi_monitor.fdi.pipeline import FdiPipeline
from fdi_monitor.fdi.samples import ActuatorCommand, Sample
from fdi_monitor.model.monitor_config import DecisionConfig, FdiConfig, MonitorConfig
from fdi_monitor.model.scenario import FaultSpec, Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from fdi_monitor.runs.simulate import run_simulation
from sim_bridge.sim import Simulation, TickOutput

Array = NDArray[np.float64]

FROZEN = FdiConfig(
    sensor_failure_rate_per_h=1e-9,
    sensor_recovery_rate_per_h=1e-9,
    actuator_failure_rate_per_h=1e-9,
    actuator_recovery_rate_per_h=1e-9,
    probability_floor=1e-300,
)


@pytest.fixture(scope="module")
def config() -> MonitorConfig:
    return load_monitor_config()


@pytest.fixture(scope="module")
def ticks(model: VehicleModel) -> list[TickOutput]:
    """4.5 s of nominal hover-to-climb (climb from 0.5 s), every base tick of the SITL plant."""
    sc = Scenario(
        name="pipeline-test",
        duration_s=5.0,
        seed=11,
        manoeuvre=Manoeuvre(climb_start_s=0.5, climb_rate_mps=2.5),
        plant=PlantOptions(derivative_scatter=0.0),
        faults=(),
        source="test",
    )
    sim = Simulation(model, sc)
    return [sim.tick() for _ in range(451)]


def drive(pipe: FdiPipeline, ticks: list[TickOutput], *, silent: str = "", silent_s: tuple[float, float] = (0.0, 0.0),
          command_first: bool = False) -> tuple[Array, list[Array]]:
    """Feed the SITL's ticks as the offline simulation does (the samples of the tick, then the command
    for the next period); samples of ``silent`` in ``[silent_s)`` are withheld. Returns the
    probabilities after every tick and every bank's log-probabilities after every tick."""
    probs, log_mu = [], []
    for tick in ticks:
        command = ActuatorCommand(tick.t_s, tick.command_rad)
        if command_first:
            pipe.on_command(command)
        for s in tick.samples:
            if not (s.sensor == silent and silent_s[0] <= s.t_s < silent_s[1]):
                pipe.on_sample(s)
        if not command_first:
            pipe.on_command(command)
        probs.append(pipe.probabilities())
        log_mu.append(np.concatenate(pipe.imm.log_mu))
    return np.array(probs), log_mu


# ============================================================================================= validation


def started(model: VehicleModel, config: MonitorConfig) -> FdiPipeline:
    pipe = FdiPipeline(model, config)
    for k in range(11):  # 0 .. 0.10 s of gyro samples
        pipe.on_sample(Sample(k * 0.01, "gyro", np.zeros(3)))
    assert math.isclose(pipe.t_s, 0.1) and pipe.k == 10
    return pipe


def assert_untouched(pipe: FdiPipeline, x: Array, log_mu: Array, k: int) -> None:
    np.testing.assert_array_equal(pipe.imm.x, x)
    np.testing.assert_array_equal(np.concatenate(pipe.imm.log_mu), log_mu)
    assert pipe.k == k


@pytest.mark.parametrize(
    ("sample", "message"),
    [
        (Sample(0.2, "lidar", np.zeros(1)), "unknown sensor 'lidar'"),
        (Sample(0.2, "gyro", np.zeros(2)), "expected 3 values, got 2"),
        (Sample(0.2, "air_data", np.zeros(4)), "expected 3 values, got 4"),
        (Sample(0.05, "accel", np.zeros(2)), "time goes backwards"),
        (Sample(0.1, "gyro", np.zeros(3)), "not after its previous sample"),
    ],
    ids=["unknown-sensor", "short", "long", "backwards", "repeated"],
)
def test_bad_samples_are_rejected_before_touching_the_filter(
    model: VehicleModel, config: MonitorConfig, sample: Sample, message: str
) -> None:
    pipe = started(model, config)
    x, log_mu, k = pipe.imm.x.copy(), np.concatenate(pipe.imm.log_mu), pipe.k
    with pytest.raises(InputError, match=message):
        pipe.on_sample(sample)
    assert_untouched(pipe, x, log_mu, k)


def test_input_error_is_a_value_error_and_an_fdi_error(model: VehicleModel, config: MonitorConfig) -> None:
    pipe = FdiPipeline(model, config)
    with pytest.raises(ValueError) as info:
        pipe.on_sample(Sample(0.0, "magnetometer", np.zeros(3)))
    assert isinstance(info.value, FdiError)
    assert "gyro, accel, ahrs, gps, air_data" in str(info.value)


@pytest.mark.parametrize(
    ("t_s", "z"),
    [
        (0.0, [math.nan, 0.0, 0.0]),
        (0.0, [0.0, math.inf, 0.0]),
        (0.0, [0.0, 0.0, -math.inf]),
        (math.nan, [0.0, 0.0, 0.0]),
        (math.inf, [0.0, 0.0, 0.0]),
    ],
)
def test_sample_rejects_non_finite_values(t_s: float, z: list[float]) -> None:
    with pytest.raises(InputError, match=r"not finite|non-finite"):
        Sample(t_s, "gyro", np.array(z))


def test_sample_rejects_a_matrix() -> None:
    with pytest.raises(InputError, match="1-D"):
        Sample(0.0, "gyro", np.zeros((3, 1)))


def test_command_rejects_nan_wrong_length_and_time_going_backwards(
    model: VehicleModel, config: MonitorConfig
) -> None:
    with pytest.raises(InputError, match="finite"):
        ActuatorCommand(0.0, np.array([0.0] * 6 + [math.nan]))
    pipe = started(model, config)
    x, log_mu, k = pipe.imm.x.copy(), np.concatenate(pipe.imm.log_mu), pipe.k
    with pytest.raises(InputError, match="expected 7 values, got 6"):
        pipe.on_command(ActuatorCommand(0.2, np.zeros(6)))
    with pytest.raises(InputError, match="time goes backwards"):
        pipe.on_command(ActuatorCommand(0.05, np.zeros(7)))
    assert_untouched(pipe, x, log_mu, k)


def test_a_sample_late_by_less_than_a_period_is_applied_at_the_current_tick(
    model: VehicleModel, config: MonitorConfig
) -> None:
    """The filter is at 0.10 s; an accel sample stamped 0.095 s (inside the preceding period) is taken and
    applied at the current tick, without predicting."""
    pipe = started(model, config)
    k = pipe.k
    before = pipe.imm.x.copy()
    pipe.on_sample(Sample(0.095, "accel", np.array([0.0, -model.spec.g_mps2])))
    assert pipe.k == k
    assert not np.array_equal(pipe.imm.x, before)


def test_samples_between_ticks_go_to_the_next_tick(model: VehicleModel, config: MonitorConfig) -> None:
    pipe = FdiPipeline(model, config)
    pipe.on_sample(Sample(0.0, "air_data", model.sensor("air_data").c0))
    pipe.on_sample(Sample(1.0 / 3.0, "air_data", model.sensor("air_data").c0))
    assert pipe.k == 34 and math.isclose(pipe.t_s, 0.34)
    pipe.on_sample(Sample(0.35, "gyro", np.zeros(3)))  # exactly on the grid: that tick, not the next
    assert pipe.k == 35


# ============================================================================== convention: a frozen KF


def plain_kalman_filter(model: VehicleModel, config: FdiConfig, ticks: list[TickOutput]) -> Array:
    """Textbook KF on the nominal model: samples taken in ``(t_{k-1}, t_k]`` are applied at ``t_k`` after
    predicting with the command of the preceding period, which is also the ``u`` of their ``D u``."""
    n = model.n_states
    x = np.zeros(n)
    P = np.diag(np.square(config.initial_sigma))
    Q = config.process_noise_scale * model.Qd
    u = np.zeros(model.n_actuators)
    out = []
    assert config.measurement_variance_scale == ()  # the filter's R is then the model's
    for k, tick in enumerate(ticks):
        if k > 0:
            x = model.Ad @ x + model.Bd @ u
            P = model.Ad @ P @ model.Ad.T + Q
        for sample in tick.samples:
            s = model.sensor(sample.sensor)
            S = s.C @ P @ s.C.T + s.R
            K = np.linalg.solve(S, s.C @ P).T
            x = x + K @ (sample.z - s.c0 - s.C @ x - s.D @ u)
            P = (np.eye(n) - K @ s.C) @ P
        u = tick.command_rad
        out.append(x)
    return np.array(out)


def frozen_pipeline(model: VehicleModel) -> FdiPipeline:
    pipe = FdiPipeline(model, MonitorConfig(fdi=FROZEN))
    for log_mu in pipe.imm.log_mu:  # start on nominal: failures on the floor, not at the constructor's 1e-6
        log_mu[:] = math.log(FROZEN.probability_floor)
        log_mu[0] = 0.0
    return pipe


def test_frozen_pipeline_is_a_plain_kalman_filter(model: VehicleModel, ticks: list[TickOutput]) -> None:
    pipe = frozen_pipeline(model)
    nominal = pipe.imm.actuator_bank.first
    x_ref = plain_kalman_filter(model, FROZEN, ticks[:301])
    for k, tick in enumerate(ticks[:301]):
        pipe.on_samples(tick.samples)
        pipe.on_command(ActuatorCommand(tick.t_s, tick.command_rad))
        assert pipe.k == k
        np.testing.assert_allclose(pipe.imm.x[nominal], x_ref[k], rtol=0, atol=1e-8)
    np.testing.assert_allclose(pipe.estimate(), x_ref[-1], rtol=0, atol=1e-8)
    assert pipe.events == []
    assert np.abs(x_ref).max() > 0.1


def test_a_command_and_samples_with_the_same_stamp_commute(model: VehicleModel, ticks: list[TickOutput]) -> None:
    after, _ = drive(frozen_pipeline(model), ticks[:100])
    first = frozen_pipeline(model)
    before, _ = drive(first, ticks[:100], command_first=True)
    reference = plain_kalman_filter(model, FROZEN, ticks[:100])[-1]
    np.testing.assert_allclose(first.imm.x[first.imm.actuator_bank.first], reference, rtol=0, atol=1e-8)
    np.testing.assert_allclose(before, after, rtol=0, atol=1e-12)


# ================================================================================================ staleness


GPS_SILENT_S = (2.5, 3.5)  # after the warm-up (monitor.toml fdi.warmup_s = 2 s)
LAST_GPS_BEFORE_S, FIRST_GPS_BACK_S = 2.48, 3.52  # 12.5 Hz: samples at n / 12.5


@pytest.fixture(scope="module")
def full_run(model: VehicleModel, config: MonitorConfig, ticks: list[TickOutput]) -> tuple[FdiPipeline, Array]:
    pipe = FdiPipeline(model, config)
    probs, _ = drive(pipe, ticks)
    return pipe, probs


@pytest.fixture(scope="module")
def silent_run(
    model: VehicleModel, config: MonitorConfig, ticks: list[TickOutput]
) -> tuple[FdiPipeline, Array, list[Array]]:
    pipe = FdiPipeline(model, config)
    probs, log_mu = drive(pipe, ticks, silent="gps", silent_s=GPS_SILENT_S)
    return pipe, probs, log_mu


def test_silence_is_reported_stale_not_failed(
    model: VehicleModel, config: MonitorConfig, silent_run: tuple[FdiPipeline, Array, list[Array]]
) -> None:
    pipe, _, _ = silent_run
    assert config.fdi.warmup_s < GPS_SILENT_S[0]
    gps = model.sensor("gps")
    last_before = LAST_GPS_BEFORE_S
    limit = config.stale.limit_s(gps.period_s)  # max(5 x 0.08 s, stale.min_s)
    events = [(e.action, e.target, e.mode) for e in pipe.events]
    assert events == [("declared", "sensor:gps", "stale"), ("cleared", "sensor:gps", "stale")]
    declared, cleared = pipe.events
    # declared at the first tick more than the stale limit after the last sample
    assert last_before + limit < declared.t_s <= last_before + limit + model.dt_s + 1e-9
    assert math.isclose(cleared.t_s, FIRST_GPS_BACK_S)  # with the first sample back
    assert (declared.probability, cleared.probability) == (1.0, 0.0)
    assert pipe.active_failures() == []


def test_a_silent_bank_is_frozen_and_the_others_are_not_moved(
    model: VehicleModel,
    silent_run: tuple[FdiPipeline, Array, list[Array]],
    full_run: tuple[FdiPipeline, Array],
) -> None:
    pipe, probs, log_mu = silent_run
    _, probs_full = full_run
    bank = pipe.imm.sensor_banks[model.sensor("gps").index]
    gps_cols = np.arange(bank.first, bank.stop)
    assert pipe.imm.learning
    # from the tick the gps is declared stale to the tick before its first sample after the silence (before
    # that its bank takes the other sensors' likelihoods: fdi.cross_likelihoods)
    assert pipe.config.fdi.cross_likelihoods
    stale = next(e for e in pipe.events if e.mode == "stale" and e.action == "declared")
    first, back = round(stale.t_s / model.dt_s), round(FIRST_GPS_BACK_S / model.dt_s)
    frozen = np.array([lm[gps_cols] for lm in log_mu[first:back]])
    assert len(frozen) == back - first > 50
    np.testing.assert_array_equal(frozen, np.broadcast_to(frozen[0], frozen.shape))
    assert not np.array_equal(log_mu[first - 5][gps_cols], frozen[0])  # the other sensors' samples moved it
    assert not np.array_equal(log_mu[back][gps_cols], frozen[0])  # moves again with its first sample
    others = np.setdiff1d(np.arange(probs.shape[1]), gps_cols)
    np.testing.assert_allclose(probs[:, others], probs_full[:, others], rtol=0, atol=0.01)
    for bank_probs in np.split(probs[-1], [b.stop for b in pipe.imm.banks[:-1]]):
        np.testing.assert_allclose(bank_probs.sum(), 1.0, rtol=0, atol=1e-12)


def test_a_sensor_that_never_reports_goes_stale(model: VehicleModel, config: MonitorConfig) -> None:
    pipe = FdiPipeline(model, config)
    events = []
    for k in range(200):
        events.extend(pipe.on_sample(Sample(k * 0.01, "gyro", np.zeros(3))))
    stale = {e.target: round(e.t_s, 6) for e in events if e.mode == "stale" and e.action == "declared"}
    for s in model.sensors:
        if s.name == "gyro":
            assert s.name not in stale
            continue
        assert stale[f"sensor:{s.name}"] == round(
            math.ceil(config.stale.limit_s(s.period_s) / model.dt_s + 1e-6) * model.dt_s, 6
        ), s.name
    assert all(e.mode == "stale" for e in events)


def bank_posterior_by_hand(pipe: FdiPipeline, sensor: int, sample: Sample, u: Array, dt_s: float) -> Array:
    """The posterior of one sensor bank after ``sample``: IMM mixing with ``Pi(dt_s)``, a vector Kalman update
    of every model with its own measurement model (``u``: the command of the period), Bayes' rule on the
    mixed probabilities, the floor."""
    imm = pipe.imm
    bank = imm.sensor_banks[sensor]
    assert bank.channel_health is not None and bank.channel_variance is not None
    s = pipe.model.sensors[sensor]
    a_eff = imm.expected_actuator_health()  # no actuator stuck: every sensor-bank model's input is a_bar * u
    mu = imm.probabilities(sensor)
    pi = bank.transition(dt_s)
    c = pi.T @ mu
    w = pi * mu[:, None] / c[None, :]
    x, P = imm.x[bank.first : bank.stop], imm.P[bank.first : bank.stop]
    assert bank.channel_held is not None and bank.channel_biased is not None
    r = s.sigma**2 * imm.config.variance_scale(s.name)
    prior = imm.config.bias_prior_sigma_factor**2 * r
    loglik = []
    for j in range(bank.size):
        x0 = w[:, j] @ x
        P0 = sum(w[i, j] * (P[i] + np.outer(x[i] - x0, x[i] - x0)) for i in range(bank.size))
        h, f = bank.channel_health[j], bank.channel_variance[j]
        # a bias model keeps its own estimate (and its cross-covariance with the state) with weight w_jj;
        # the rest is a new bias, N(0, prior), uncorrelated with the state: the augmented filter of (x, b)
        m, wj = bank.first + j, w[j, j]
        b, Pb, K = imm._bias_s[: s.size, m], imm._bias_cov_s[: s.size, : s.size, m], imm._cross_s[:, : s.size, m]
        beta = bank.channel_biased[j]
        b0 = wj * b
        Pb0 = wj * (Pb + np.outer(b - b0, b - b0)) + (1 - wj) * (np.diag(prior * beta) + np.outer(b0, b0))
        Pa = np.block([[P0, wj * K], [wj * K.T, Pb0]])
        H = np.hstack([h[:, None] * s.C, np.diag(beta)])
        nu = sample.z - h * (s.c0 + s.D @ (a_eff * u)) - bank.channel_held[j] * imm.z_prev[sensor] - H @ np.r_[x0, b0]
        S = H @ Pa @ H.T + np.diag(f * r)
        loglik.append(scipy.stats.multivariate_normal(np.zeros(s.size), S).logpdf(nu))
    post = np.exp(np.log(c) + loglik - scipy.special.logsumexp(np.log(c) + loglik))
    post = np.maximum(post, imm.config.probability_floor)
    out: Array = post / post.sum()
    return out


def test_the_first_sample_after_a_silence_mixes_over_one_base_period(
    model: VehicleModel, config: MonitorConfig, ticks: list[TickOutput]
) -> None:
    """After a stale period the bank mixes with Pi(dt), not Pi(gap): a silence does not make failure more
    probable (the 1.04 s gap would raise every failure's prior a hundredfold)."""
    pipe = FdiPipeline(model, config)
    gps = model.sensor("gps")
    k_back = round(FIRST_GPS_BACK_S / model.dt_s)
    drive(pipe, ticks[:k_back], silent="gps", silent_s=GPS_SILENT_S)
    back = next(s for s in ticks[k_back].samples if s.sensor == "gps")
    for s in ticks[k_back].samples:
        if s is back:
            break
        pipe.on_sample(s)
    assert pipe.imm.learning
    u = ticks[k_back - 1].command_rad
    one_period = bank_posterior_by_hand(pipe, gps.index, back, u, model.dt_s)
    whole_gap = bank_posterior_by_hand(pipe, gps.index, back, u, back.t_s - LAST_GPS_BEFORE_S)
    events = pipe.on_sample(back)
    assert [(e.action, e.mode) for e in events] == [("cleared", "stale")]
    got = pipe.imm.probabilities(gps.index)
    np.testing.assert_allclose(got, one_period, rtol=1e-7, atol=1e-15)
    assert np.max(np.abs(got[1:] / whole_gap[1:] - 1.0)) > 0.5


# ============================================================================= actuator recovery


def _recovery_scenario(tmp_path: Path, model: VehicleModel, actuator: str, seed: int, extra: str = "") -> Scenario:
    path = tmp_path / f"recovery-{actuator}-{seed}.toml"
    path.write_text(
        f'name = "recovery"\nduration_s = 20.0\nseed = {seed}\n[manoeuvre]\nclimb_start_s = 2.0\n'
        f'climb_rate_mps = 0.5\n[plant]\nderivative_scatter = 0.05\n[[faults]]\ntarget = "actuator:{actuator}"\n'
        f'mode = "floating"\nstart_s = 5.0\nend_s = 15.0\n{extra}'
    )
    return load_scenario(path, model.sensor_channels(), model.actuators.names)


@pytest.mark.parametrize(("actuator", "seed"), [("coll_R", 1), ("coll_L", 2)])
def test_no_sensor_is_blamed_when_a_floating_collective_recovers(
    tmp_path: Path, model: VehicleModel, config: MonitorConfig, actuator: str, seed: int
) -> None:
    """When a floating collective comes back, the sensor banks (which predicted with it failed until
    then) see its sudden authority in the rates; without the hold the gyro was declared failed 0.05 s
    after the recovery in these runs (the soak found it 4 times in 4). With it: the collective's failure
    is declared and cleared, nothing else."""
    trace = run_simulation(model, config, _recovery_scenario(tmp_path, model, actuator, seed), controller="fcs")
    assert [(e.action, e.target) for e in trace.events] == [("declared", f"actuator:{actuator}"),
                                                            ("cleared", f"actuator:{actuator}")]


def test_a_sensor_failing_right_after_a_recovery_is_declared_once_the_recovery_is_confirmed(
    tmp_path: Path, model: VehicleModel, config: MonitorConfig
) -> None:
    """The hold's price: a gyro dying 0.1 s after the collective recovers waits for the recovery's clear
    confirmation (0.5 s) instead of being declared within 0.04 s."""
    gyro = '[[faults]]\ntarget = "sensor:gyro"\nmode = "no_signal"\nstart_s = 15.1\n'
    trace = run_simulation(model, config, _recovery_scenario(tmp_path, model, "coll_R", 1, gyro), controller="fcs")
    cleared = next(e.t_s for e in trace.events if e.action == "cleared" and e.target == "actuator:coll_R")
    declared = [e.t_s for e in trace.events if e.action == "declared" and e.target == "sensor:gyro"]
    assert declared and cleared <= declared[0] <= cleared + 2 * config.decision.declare_confirm_s + 1e-9
    assert declared[0] - 15.1 < 0.5 + config.decision.clear_confirm_s


# ============================================================================= partial failures


def _partial(fault: FaultSpec, seed: int = 1) -> Scenario:
    return Scenario(name="partial", duration_s=10.0, seed=seed, manoeuvre=Manoeuvre(2.0, 2.5),
                    plant=PlantOptions(derivative_scatter=0.04), faults=(fault,))


@pytest.mark.parametrize(
    ("fault", "within_s"),
    [
        # a frozen sensor within 3 of its samples; the 100 Hz gyro's first frozen sample is already
        # decisive, then the 0.04 s confirmation (4 of its periods) runs
        (FaultSpec("sensor:gyro", "stuck", 4.005), 1 / 100 + 0.04),
        (FaultSpec("sensor:ahrs", "stuck", 4.005), 3 / 25),
        (FaultSpec("sensor:air_data", "stuck", 4.005), 3 / 3),
        # a 10-sigma bias within 1 s, on one channel and on all of them
        (FaultSpec("sensor:air_data", "bias", 4.0, channel="h", value=10 * 0.3), 1.0),
        (FaultSpec("sensor:gps", "bias", 4.0, value=1.0), 1.0),
        # stuck and weakened actuators within 1 s during the climb
        (FaultSpec("actuator:coll_L", "stuck", 4.0), 1.0),
        (FaultSpec("actuator:coll_R", "loss", 4.0, scale=0.5), 1.0),
    ],
    ids=["gyro-stuck", "ahrs-stuck", "air-stuck", "baro-bias-h", "gps-bias", "coll_L-stuck", "coll_R-loss"],
)
def test_partial_failures_are_named_on_time_and_nothing_else(
    model: VehicleModel, config: MonitorConfig, fault: FaultSpec, within_s: float
) -> None:
    """The new hypotheses in the loop (MM-FTC, 4 % derivative scatter): the fault is declared with its
    mode (``FaultSpec.label``), once, within the target delay, and nothing else is declared."""
    if fault.target == "sensor:air_data" and fault.mode == "bias":
        assert model.sensor("air_data").sigma[0] == pytest.approx(0.3)  # so that the bias is 10 sigma
    trace = run_simulation(model, config, _partial(fault), controller="mm-ftc")
    declared = [e for e in trace.events if e.action == "declared"]
    assert [(e.target, e.mode) for e in declared] == [(fault.target, fault.label)], declared
    assert declared[0].t_s - fault.start_s <= within_s + 1e-9
    if fault.mode == "loss":
        assert declared[0].effectiveness is not None and abs(declared[0].effectiveness - 0.5) < 0.15
        assert declared[0].as_dict()["effectiveness"] == pytest.approx(declared[0].effectiveness, abs=1e-6)


@pytest.mark.parametrize("explained_by", ["sensor-drift", "any-failure"])
def test_a_declared_dead_channel_explains_another_sensors_drift(model: VehicleModel, explained_by: str) -> None:
    """A declared gyro ``channel:q`` (a drift mode: its wrong q readings drift the shared pitch) makes the
    AHRS bank's drift modes (``channel:theta``, ``bias``, ``noisy``) count as its nominal for the
    decisions, while a frozen or silent AHRS (``stuck``, ``no_signal``) still shows. A gyro declared
    ``stuck`` (not a drift mode) leaves the view as it is; with ``drift_explained_by = "any-failure"`` it
    bars the AHRS's drift modes from being declared instead (tests/test_naming.py)."""
    from fdi_monitor.fdi.pipeline import _BY_DRIFT, _BY_FAILURE, _UNEXPLAINED

    pipe = FdiPipeline(model, MonitorConfig(decision=DecisionConfig(drift_explained_by=explained_by)))
    names = [b.name for b in pipe.imm.sensor_banks]
    gyro, ahrs = names.index("sensor:gyro"), names.index("sensor:ahrs")
    ahrs_labels = [h.label for h in pipe.imm.sensor_banks[ahrs].hypotheses]
    theta, dead = ahrs_labels.index("channel:theta"), ahrs_labels.index("no_signal")
    log_mu = np.full(len(ahrs_labels), math.log(1e-9))
    log_mu[theta] = math.log(0.95)
    log_mu[0] = math.log(0.05)
    pipe.imm.log_mu[ahrs][:] = log_mu
    assert pipe._explanation(ahrs, 0.0) == _UNEXPLAINED and not pipe._explained(ahrs, 0.0)
    by_stuck = _BY_FAILURE if explained_by == "any-failure" else _UNEXPLAINED
    for mode, explanation in (("channel:q", _BY_DRIFT), ("stuck", by_stuck)):
        d = pipe.decisions[gyro]
        d.declared = [h.label for h in pipe.imm.sensor_banks[gyro].hypotheses].index(mode)
        d.mode = mode
        pipe._refresh_explanations()
        assert pipe._explanation(ahrs, 0.0) == explanation, mode
        assert pipe._explained(ahrs, 0.0) is (explanation != _UNEXPLAINED)
        view = pipe._decision_view(ahrs, 0.0)
        if explanation == _BY_DRIFT:
            assert view is not None and view[theta] == 0.0 and view[0] == pytest.approx(1.0, abs=1e-6)
            assert view[dead] > 0.0  # a silent AHRS is no drift: still its own
        else:
            assert view is None or view[theta] == pytest.approx(0.95)
