"""The batched IMM against closed forms: numba kernels vs textbook formulas, one model = a Kalman filter,
the coupling order of docs/architecture.md, and Hypothesis invariants (finite state, SPD covariances, normalised
probabilities above the floor)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
import scipy.special
import scipy.stats
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from fdi_monitor.fdi import kernels, mixing
from fdi_monitor.fdi.imm import CoupledImm
from fdi_monitor.model.monitor_config import FdiConfig
from fdi_monitor.model.scenario import Manoeuvre, PlantOptions, Scenario
from fdi_monitor.model.vehicle import VehicleModel
from sim_bridge.sim import Simulation, TickOutput

Array = NDArray[np.float64]

#: An FDI whose every bank stays on nominal: transitions ~1e-9 per hour, a floor of 1e-300.
FROZEN = FdiConfig(
    sensor_failure_rate_per_h=1e-9,
    sensor_recovery_rate_per_h=1e-9,
    actuator_failure_rate_per_h=1e-9,
    actuator_recovery_rate_per_h=1e-9,
    probability_floor=1e-300,
)


def spd(rng: np.random.Generator, n: int, scale: float = 1.0) -> Array:
    """A random symmetric positive-definite matrix, well conditioned."""
    a = rng.standard_normal((n, n))
    out: Array = scale * (a @ a.T / n + 0.5 * np.eye(n))
    return 0.5 * (out + out.T)


def stack_spd(rng: np.random.Generator, m: int, n: int) -> Array:
    return np.stack([spd(rng, n) for _ in range(m)])


# The kernels keep the model axis last (x (n, M), P (n, n, M), u_eff (n_act, M)); the tests build and
# check model-by-model arrays (x (M, n), P (M, n, n)), so these call a kernel on the kernel's layout and
# write its result back.


def _soa(x: Array, P: Array) -> tuple[Array, Array]:
    return np.ascontiguousarray(x.T), np.ascontiguousarray(np.transpose(P, (1, 2, 0)))


def _back(xs: Array, Ps: Array, x: Array, P: Array) -> None:
    x[...] = xs.T
    P[...] = np.transpose(Ps, (2, 0, 1))


def predict_aos(x: Array, P: Array, Ad: Array, Bd: Array, Q: Array, u_eff: Array,
                var_max: Array | None = None) -> None:
    xs, Ps = _soa(x, P)
    ceiling = np.full(x.shape[1], np.inf) if var_max is None else var_max
    kernels.predict(xs, Ps, Ad, Bd, Q, np.ascontiguousarray(u_eff.T), ceiling)
    _back(xs, Ps, x, P)


def scalar_updates_aos(x: Array, P: Array, lo: int, hi: int, C: Array, c0: Array, D: Array, r: Array, z: Array,
                       u_eff: Array, *rest: object) -> None:
    xs, Ps = _soa(x, P)
    kernels.scalar_updates(xs, Ps, lo, hi, C, c0, D, r, z, np.ascontiguousarray(u_eff.T), *rest)
    _back(xs, Ps, x, P)


def no_bias(n: int, n_models: int) -> tuple[Array, Array, Array, Array, Array]:
    """scalar_updates' bias arguments for models without bias states."""
    return (np.zeros((1, n_models)), np.zeros((1, 1, n_models)), np.zeros((n, 1, n_models)),
            np.zeros((1, n_models)), np.zeros(0, dtype=np.int64))


def mix_aos(x: Array, P: Array, *rest: object) -> None:
    xs, Ps = _soa(x, P)
    mixing.mix(xs, Ps, *rest)
    _back(xs, Ps, x, P)


def mix_bank_aos(x: Array, P: Array, *rest: object) -> None:
    xs, Ps = _soa(x, P)
    mixing.mix_bank(xs, Ps, *rest)
    _back(xs, Ps, x, P)


def mixture_aos(x: Array, P: Array, *rest: object) -> None:
    xs, Ps = _soa(x, P)
    mixing.mixture(xs, Ps, *rest)


# ====================================================================================== kernels.predict


def test_predict_is_ad_x_plus_bd_au_and_ad_p_ad_plus_q() -> None:
    rng = np.random.default_rng(1)
    n_models, n, n_act = 4, 10, 7
    x = rng.standard_normal((n_models, n))
    P = stack_spd(rng, n_models, n)
    Ad = np.eye(n) + 0.05 * rng.standard_normal((n, n))
    Ad[2, 5] = 0.0  # the kernel skips zero entries of Ad: make sure some exist
    Bd = rng.standard_normal((n, n_act))
    Q = spd(rng, n, 1e-3)
    act_health = rng.uniform(0.0, 1.0, (n_models, n_act))
    act_health[1] = 1.0
    act_health[2, 3] = 0.0
    u = rng.standard_normal(n_act)
    x_ref = np.stack([Ad @ x[m] + Bd @ (act_health[m] * u) for m in range(n_models)])
    P_ref = np.stack([Ad @ P[m] @ Ad.T + Q for m in range(n_models)])

    # each model's effective input a_m * u
    predict_aos(x, P, Ad, Bd, Q, act_health * u[None, :])

    np.testing.assert_allclose(x, x_ref, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(P, P_ref, rtol=1e-12, atol=1e-13)
    np.testing.assert_array_equal(P, np.transpose(P, (0, 2, 1)))  # exactly symmetric


def test_predict_symmetrises_an_unsymmetric_q() -> None:
    rng = np.random.default_rng(2)
    n = 10
    x, P = np.zeros((1, n)), stack_spd(rng, 1, n)
    Ad = np.eye(n)
    Q = spd(rng, n, 1e-3)
    Q_skewed = Q + 1e-4 * np.triu(np.ones((n, n)), 1)
    P_ref = P[0] + 0.5 * (Q_skewed + Q_skewed.T)
    predict_aos(x, P, Ad, np.zeros((n, 7)), Q_skewed, np.zeros((1, 7)))
    np.testing.assert_allclose(P[0], P_ref, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(P[0], P[0].T)


def test_predict_ceiling_scales_a_runaway_variance_back_and_holds_the_estimate() -> None:
    """A variance above the ceiling is scaled onto it (``P <- S P S``): the other variances and every
    correlation stay, P stays exactly symmetric and positive definite; an estimate beyond
    ``sqrt(ceiling)`` is held at it."""
    rng = np.random.default_rng(4)
    n = 6
    P = stack_spd(rng, 2, n)
    P[0, 0, :] *= 1e5
    P[0, :, 0] *= 1e5  # a runaway state 0 (variance x 1e10), still positive definite
    x = np.zeros((2, n))
    x[0, 0], x[1, 3] = 1e7, -5.0
    var_max = np.full(n, 1e4)
    before = P.copy()
    corr = before[0] / np.sqrt(np.outer(np.diag(before[0]), np.diag(before[0])))
    predict_aos(x, P, np.eye(n), np.zeros((n, 1)), np.zeros((n, n)), np.zeros((2, 1)), var_max)
    assert P[0, 0, 0] == pytest.approx(1e4, rel=1e-12)
    np.testing.assert_allclose(np.diag(P[0])[1:], np.diag(before[0])[1:], rtol=1e-14)
    np.testing.assert_allclose(P[0] / np.sqrt(np.outer(np.diag(P[0]), np.diag(P[0]))), corr, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(P[1], before[1])  # within the ceiling: untouched
    np.testing.assert_array_equal(P, np.transpose(P, (0, 2, 1)))
    assert np.all(np.linalg.eigvalsh(P) > 0.0)
    assert x[0, 0] == 100.0 and x[1, 3] == -5.0


def test_an_unobserved_imm_stays_finite_and_positive_definite_under_the_ceiling(model: VehicleModel) -> None:
    """No sample for 300 s (30,000 base ticks): the open-loop hover dynamics are unstable, so without
    the ceiling the covariances grow without bound (1e124 after 800 s of attitude-only data); with it
    every variance stays at or below ``(max_sigma_factor * initial_sigma)^2``."""
    config = FdiConfig()
    imm = CoupledImm(model, config)
    u = np.zeros(model.n_actuators)
    for _ in range(30_000):
        imm.predict(u)
    var_max = np.square(config.max_sigma_factor * np.asarray(config.initial_sigma))
    diag = np.diagonal(imm.P, axis1=1, axis2=2)
    assert np.all(np.isfinite(imm.P)) and np.all(np.isfinite(imm.x))
    assert np.all(diag <= var_max * (1 + 1e-9))
    assert np.any(np.isclose(diag, var_max, rtol=1e-6))  # the ceiling was reached: it did something
    np.testing.assert_array_equal(imm.P, np.transpose(imm.P, (0, 2, 1)))
    assert np.all(np.linalg.eigvalsh(imm.P) > 0.0)


# ================================================================================ kernels.scalar_updates


@dataclass
class Channels:
    """One sensor of several channels for the update tests."""

    C: Array
    c0: Array
    D: Array
    r: Array
    z: Array
    u: Array


def channels(rng: np.random.Generator, n: int = 10, n_ch: int = 3, n_act: int = 7) -> Channels:
    return Channels(
        C=rng.standard_normal((n_ch, n)),
        c0=rng.standard_normal(n_ch),
        D=rng.standard_normal((n_ch, n_act)),
        r=rng.uniform(0.05, 0.5, n_ch),
        z=rng.standard_normal(n_ch) * 2.0,
        u=rng.standard_normal(n_act),
    )


def vector_update(
    x: Array, P: Array, ch: Channels, a: Array, h: Array, f: Array, o: Array | None = None, e: Array | None = None
) -> tuple[Array, Array, float]:
    """Textbook vector Kalman update of ``z = diag(h) (c0 + C x + D (a u)) + o + v``,
    ``v ~ N(0, diag(f r + e))``: ``K = P H' S^-1`` (solve, no inverse), ``x+ = x + K nu``,
    ``P+ = (I - K H) P``; and ``log N(nu; 0, S)``."""
    H = h[:, None] * ch.C
    offset = h * (ch.c0 + ch.D @ (a * ch.u)) + (0.0 if o is None else o)
    R = np.diag(f * ch.r + (0.0 if e is None else e))
    S = H @ P @ H.T + R
    nu = ch.z - offset - H @ x
    K = np.linalg.solve(S, H @ P).T  # S symmetric: K' = S^-1 H P
    x_new = x + K @ nu
    P_new = (np.eye(len(x)) - K @ H) @ P
    loglik = float(scipy.stats.multivariate_normal(mean=np.zeros(len(nu)), cov=S).logpdf(nu))
    return x_new, P_new, loglik


def run_scalar_updates(
    x: Array, P: Array, lo: int, hi: int, ch: Channels, act: Array, health: Array, variance: Array,
    shared: bool, loglik: Array, gate: float = math.inf,
) -> None:
    zeros = np.zeros_like(health)
    scalar_updates_aos(
        x, P, lo, hi, ch.C, ch.c0, ch.D, ch.r, ch.z, act * ch.u[None, :], health, zeros, variance, zeros, shared,
        loglik, gate, *no_bias(x.shape[1], x.shape[0]),
    )


@pytest.mark.parametrize(
    ("health", "variance"),
    [
        ([1.0, 1.0, 1.0], [1.0, 1.0, 1.0]),
        ([1.0, 1.0, 1.0], [100.0, 100.0, 100.0]),
        ([1.0, 0.0, 1.0], [1.0, 1.0, 1.0]),
        ([0.0, 1.0, 1.0], [1.0, 3.0, 1.0]),
        ([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]),
        ([0.3, 0.9, 1.0], [1.0, 2.0, 1.0]),  # a posterior-expected (fractional) health
    ],
    ids=["nominal", "noisy", "channel-1", "channel-0-scaled", "no-signal", "expected"],
)
def test_scalar_updates_equal_the_vector_kalman_update(health: list[float], variance: list[float]) -> None:
    rng = np.random.default_rng(3)
    n, n_models = 10, 3
    ch = channels(rng)
    x = rng.standard_normal((n_models, n))
    P = stack_spd(rng, n_models, n)
    act = rng.uniform(0.0, 1.0, (n_models, 7))
    act[1, 2] = 0.0  # a floating actuator: its D column is gone
    h, f = np.array(health), np.array(variance)
    x0, P0 = x.copy(), P.copy()
    loglik = np.array([0.25, -1.5, 7.0])  # accumulates: += its log-likelihood

    run_scalar_updates(x, P, 1, 2, ch, act, h[None, :], f[None, :], False, loglik)

    x_ref, P_ref, ll_ref = vector_update(x0[1], P0[1], ch, act[1], h, f)
    np.testing.assert_allclose(x[1], x_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P[1], P_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(loglik[1], -1.5 + ll_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(P[1], P[1].T)  # exactly symmetric
    # models outside lo..hi-1 are untouched, and so are their log-likelihoods
    np.testing.assert_array_equal(x[[0, 2]], x0[[0, 2]])
    np.testing.assert_array_equal(P[[0, 2]], P0[[0, 2]])
    np.testing.assert_array_equal(loglik[[0, 2]], [0.25, 7.0])


def test_dead_channel_has_no_effect_on_the_state_and_scores_as_noise_about_zero() -> None:
    """Health 0 on channel 1: the update equals the update by channels 0 and 2 alone, and the
    channel contributes ``log N(z_1; 0, f r_1)``."""
    rng = np.random.default_rng(4)
    n = 10
    ch = channels(rng)
    x, P = rng.standard_normal((1, n)), stack_spd(rng, 1, n)
    act = np.ones((1, 7))
    f = np.array([1.0, 2.5, 1.0])
    x_ref, P_ref = x[0].copy(), P[0].copy()
    keep = [0, 2]
    reduced = Channels(ch.C[keep], ch.c0[keep], ch.D[keep], ch.r[keep], ch.z[keep], ch.u)
    x_ref, P_ref, ll_alive = vector_update(x_ref, P_ref, reduced, act[0], np.ones(2), f[keep])
    ll_dead = float(scipy.stats.norm(0.0, math.sqrt(f[1] * ch.r[1])).logpdf(ch.z[1]))
    loglik = np.zeros(1)

    run_scalar_updates(x, P, 0, 1, ch, act, np.array([[1.0, 0.0, 1.0]]), f[None, :], False, loglik)

    np.testing.assert_allclose(x[0], x_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P[0], P_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(loglik[0], ll_alive + ll_dead, rtol=1e-12, atol=1e-12)


def test_all_channels_dead_leave_the_model_alone() -> None:
    rng = np.random.default_rng(5)
    ch = channels(rng)
    x, P = rng.standard_normal((1, 10)), stack_spd(rng, 1, 10)
    x0, P0 = x.copy(), P.copy()
    loglik = np.zeros(1)
    f = np.array([1.0, 1.0, 4.0])
    run_scalar_updates(x, P, 0, 1, ch, np.ones((1, 7)), np.zeros((1, 3)), f[None, :], False, loglik)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(P, P0)
    expected = scipy.stats.multivariate_normal(np.zeros(3), np.diag(f * ch.r)).logpdf(ch.z)
    np.testing.assert_allclose(loglik[0], expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("shared", [False, True])
def test_shared_flag_selects_the_health_row(shared: bool) -> None:
    """``shared``: every model uses row 0; otherwise model ``m`` uses row ``m - lo``."""
    rng = np.random.default_rng(6)
    n, n_models, lo, hi = 10, 5, 1, 4
    ch = channels(rng)
    x = rng.standard_normal((n_models, n))
    P = stack_spd(rng, n_models, n)
    act = rng.uniform(0.0, 1.0, (n_models, 7))
    health = np.array([[1.0, 1.0, 1.0], [0.0, 1.0, 1.0], [0.5, 0.0, 0.25]])
    variance = np.array([[1.0, 1.0, 1.0], [1.0, 10.0, 1.0], [2.0, 1.0, 3.0]])
    x0, P0 = x.copy(), P.copy()
    loglik = np.zeros(n_models)

    run_scalar_updates(x, P, lo, hi, ch, act, health, variance, shared, loglik)

    for m in range(lo, hi):
        row = 0 if shared else m - lo
        x_ref, P_ref, ll_ref = vector_update(x0[m], P0[m], ch, act[m], health[row], variance[row])
        np.testing.assert_allclose(x[m], x_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(P[m], P_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(loglik[m], ll_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(x[[0, 4]], x0[[0, 4]])
    assert loglik[0] == 0.0 and loglik[4] == 0.0


def test_d_term_uses_the_model_actuator_health() -> None:
    """Two models identical but for one actuator's health: the innovations differ by ``D_j u_j``."""
    rng = np.random.default_rng(7)
    ch = channels(rng)
    ch.C[:] = 0.0  # the innovation is then z - c0 - D (a u), independent of x and P
    x = np.zeros((2, 10))
    P = stack_spd(rng, 1, 10).repeat(2, axis=0)
    act = np.ones((2, 7))
    act[1, 4] = 0.0
    loglik = np.zeros(2)
    run_scalar_updates(x, P, 0, 2, ch, act, np.ones((1, 3)), np.ones((1, 3)), True, loglik)
    for m in range(2):
        nu = ch.z - ch.c0 - ch.D @ (act[m] * ch.u)
        expected = scipy.stats.multivariate_normal(np.zeros(3), np.diag(ch.r)).logpdf(nu)
        np.testing.assert_allclose(loglik[m], expected, rtol=1e-12, atol=1e-12)
    assert abs(loglik[0] - loglik[1]) > 1e-3  # the actuator's column matters


# ============================================================================= mixing.mix / mix_bank


def two_model_bank() -> tuple[Array, Array, Array, Array]:
    """Four stacked models; the bank under test is models 1 and 2 (first = 1)."""
    rng = np.random.default_rng(8)
    n = 4
    x = rng.standard_normal((4, n))
    P = stack_spd(rng, 4, n)
    pi = np.array([[0.95, 0.05], [0.10, 0.90]])
    mu = np.array([0.7, 0.3])
    return x, P, pi, mu


def hand_mixed(x: Array, P: Array, pi: Array, mu: Array) -> tuple[Array, Array, Array, Array]:
    """The two-model IMM interaction written out (Bar-Shalom, Li, Kirubarajan 2001, 11.6.6)."""
    x1, x2 = x[1], x[2]
    P1, P2 = P[1], P[2]
    # predicted mode probabilities c_j = sum_i pi_ij mu_i
    c0 = 0.95 * 0.7 + 0.10 * 0.3  # 0.695
    c1 = 0.05 * 0.7 + 0.90 * 0.3  # 0.305
    assert np.allclose([c0, c1], pi.T @ mu, rtol=1e-15, atol=0)
    # mixing weights mu_{i|j} = pi_ij mu_i / c_j
    w = np.array(
        [
            [0.95 * 0.7 / c0, 0.05 * 0.7 / c1],
            [0.10 * 0.3 / c0, 0.90 * 0.3 / c1],
        ]
    )
    x0 = np.stack([w[0, j] * x1 + w[1, j] * x2 for j in range(2)])
    P0 = np.stack(
        [
            w[0, j] * (P1 + np.outer(x1 - x0[j], x1 - x0[j])) + w[1, j] * (P2 + np.outer(x2 - x0[j], x2 - x0[j]))
            for j in range(2)
        ]
    )
    return np.array([c0, c1]), w, x0, P0


def test_mix_is_the_two_model_interaction_by_hand() -> None:
    x, P, pi, mu = two_model_bank()
    _, w, x0_ref, P0_ref = hand_mixed(x, P, pi, mu)
    x_before, P_before = x.copy(), P.copy()
    mix_aos(x, P, 1, w, mu, np.arange(4))
    np.testing.assert_allclose(x[1:3], x0_ref, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(P[1:3], P0_ref, rtol=1e-13, atol=1e-14)
    np.testing.assert_array_equal(P, np.transpose(P, (0, 2, 1)))
    np.testing.assert_array_equal(x[[0, 3]], x_before[[0, 3]])  # other banks untouched
    np.testing.assert_array_equal(P[[0, 3]], P_before[[0, 3]])


def test_mix_bank_computes_weights_and_predicted_probabilities() -> None:
    x, P, pi, mu = two_model_bank()
    c_ref, _, x0_ref, P0_ref = hand_mixed(x, P, pi, mu)
    log_mu = np.log(mu)
    w_self = np.zeros(2)
    mix_bank_aos(x, P, 1, log_mu, pi, math.log(1e-9), w_self, np.arange(4))
    np.testing.assert_allclose(w_self, [hand_mixed(*two_model_bank())[1][j, j] for j in range(2)], rtol=1e-13)
    np.testing.assert_allclose(np.exp(log_mu), c_ref, rtol=1e-13, atol=0)
    np.testing.assert_allclose(x[1:3], x0_ref, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(P[1:3], P0_ref, rtol=1e-13, atol=1e-14)


def test_mix_bank_with_identity_transition_changes_nothing() -> None:
    """No switching: each model mixes only with itself (mu_{i|j} = delta_ij)."""
    x, P, _, mu = two_model_bank()
    x0, P0 = x.copy(), P.copy()
    log_mu = np.log(mu)
    mix_bank_aos(x, P, 1, log_mu, np.eye(2), math.log(1e-9), np.zeros(2), np.arange(4))
    np.testing.assert_allclose(np.exp(log_mu), mu, rtol=1e-15)
    np.testing.assert_allclose(x, x0, rtol=1e-15, atol=0)
    np.testing.assert_allclose(P, P0, rtol=1e-15, atol=0)


# ====================================================================================== log_normalise


def test_log_normalise_is_log_sum_exp() -> None:
    rng = np.random.default_rng(9)
    raw = rng.uniform(-800.0, -700.0, 6)  # exp() of these underflows: only log-sum-exp copes
    log_mu = raw.copy()
    mixing.log_normalise(log_mu, math.log(1e-300))
    np.testing.assert_allclose(log_mu, raw - scipy.special.logsumexp(raw), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.exp(log_mu).sum(), 1.0, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "floor",
    [
        1e-300,
        1e-9,
        1e-3,
        0.009,
    ],
)
def test_log_normalise_sums_to_one_and_respects_the_floor(floor: float) -> None:
    raw = np.log(np.array([1.0, 1e-20, 1e-30, 1e-25, 1e-40, 1e-22, 1e-50, 1e-21]))
    log_mu = raw.copy()
    mixing.log_normalise(log_mu, math.log(floor))
    mu = np.exp(log_mu)
    assert np.all(mu >= floor * (1.0 - 1e-12))
    np.testing.assert_allclose(mu.sum(), 1.0, rtol=0, atol=1e-13)


def test_log_normalise_keeps_ratios_above_the_floor() -> None:
    raw = np.log(np.array([0.5, 0.3, 0.2, 1e-30]))
    log_mu = raw.copy()
    mixing.log_normalise(log_mu, math.log(1e-9))
    mu = np.exp(log_mu)
    np.testing.assert_allclose(mu[:3] / mu[0], [1.0, 0.6, 0.4], rtol=1e-12)
    np.testing.assert_allclose(mu[3], 1e-9, rtol=1e-12)
    np.testing.assert_allclose(mu.sum(), 1.0, rtol=0, atol=1e-14)




@pytest.mark.parametrize(
    "raw",
    [
        [-1e20, -1e20],
        [-1e6, -1e6 - math.log(3.0), -1e6 - 2.0],
        [-10.0, -10.0 - math.log(3.0), -12.0],
    ],
    ids=["tied-at-1e20", "at-1e6", "at-10"],
)
def test_log_normalise_is_exact_at_large_log_likelihoods(raw: list[float]) -> None:
    log_mu = np.array(raw)
    mixing.log_normalise(log_mu, math.log(1e-9))
    expected = scipy.special.softmax(np.array(raw))  # subtracts the maximum first
    np.testing.assert_allclose(np.exp(log_mu), expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.exp(log_mu).sum(), 1.0, rtol=0, atol=1e-13)


# ============================================================================================ mixture


def test_mixture_is_the_moment_matched_gaussian() -> None:
    rng = np.random.default_rng(10)
    n = 5
    x = rng.standard_normal((5, n))
    P = stack_spd(rng, 5, n)
    first = 1
    mu = np.array([0.5, 0.2, 0.25, 0.05])
    xm_ref = sum(mu[i] * x[first + i] for i in range(4))
    Pm_ref = sum(mu[i] * (P[first + i] + np.outer(x[first + i] - xm_ref, x[first + i] - xm_ref)) for i in range(4))
    xm, Pm = np.empty(n), np.empty((n, n))
    mixture_aos(x, P, first, np.log(mu), xm, Pm)
    np.testing.assert_allclose(xm, xm_ref, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(Pm, Pm_ref, rtol=1e-13, atol=1e-14)
    np.testing.assert_array_equal(Pm, Pm.T)


# ===================================================================== CoupledImm: one model = a KF


def flight(model: VehicleModel, n_ticks: int = 301, seed: int = 3) -> list[TickOutput]:
    """``n_ticks`` base ticks of a nominal hover-to-climb flight (climb from 0.5 s)."""
    sc = Scenario(
        name="imm-test",
        duration_s=n_ticks / model.spec.base_rate_hz + 1.0,
        seed=seed,
        manoeuvre=Manoeuvre(climb_start_s=0.5, climb_rate_mps=2.5),
        plant=PlantOptions(derivative_scatter=0.0),
        faults=(),
        source="test",
    )
    sim = Simulation(model, sc)
    return [sim.tick() for _ in range(n_ticks)]


def freeze_on_nominal(imm: CoupledImm) -> None:
    """Start every bank on nominal (the constructor gives each failure 1e-6; put them on the floor)."""
    for log_mu in imm.log_mu:
        log_mu[:] = math.log(imm.config.probability_floor)
        log_mu[0] = 0.0


def plain_kalman_filter(
    model: VehicleModel, config: FdiConfig, ticks: list[TickOutput]
) -> tuple[Array, Array]:
    """A textbook KF on the nominal model with the pipeline's convention: the samples of tick ``k`` are
    taken in ``(t_{k-1}, t_k]`` and applied at ``t_k``, after predicting with the command of the
    preceding period, which is also the ``u`` of their ``D u`` term."""
    n = model.n_states
    x = np.zeros(n)
    P = np.diag(np.square(config.initial_sigma))
    Q = config.process_noise_scale * model.Qd
    u = np.zeros(model.n_actuators)
    xs, Ps = [], []
    for k, tick in enumerate(ticks):
        if k > 0:
            x = model.Ad @ x + model.Bd @ u
            P = model.Ad @ P @ model.Ad.T + Q
        for sample in tick.samples:
            s = model.sensor(sample.sensor)
            S = s.C @ P @ s.C.T + config.variance_scale(s.name) * s.R
            K = np.linalg.solve(S, s.C @ P).T
            x = x + K @ (sample.z - s.c0 - s.C @ x - s.D @ u)
            P = (np.eye(n) - K @ s.C) @ P
        u = tick.command_rad
        xs.append(x)
        Ps.append(P)
    return np.array(xs), np.array(Ps)


def run_imm(imm: CoupledImm, ticks: list[TickOutput]) -> tuple[Array, Array]:
    """Drive the IMM as FdiPipeline does: predict with the held command, then each sample in order."""
    index = {s.name: s.index for s in imm.model.sensors}
    u = np.zeros(imm.model.n_actuators)
    nominal = imm.actuator_bank.first
    xs, Ps = [], []
    for k, tick in enumerate(ticks):
        if k > 0:
            imm.predict(u)
        for sample in tick.samples:
            imm.update(index[sample.sensor], sample.t_s, sample.z, u)
        u = tick.command_rad
        xs.append(imm.x[nominal].copy())
        Ps.append(imm.P[nominal].copy())
    return np.array(xs), np.array(Ps)


@pytest.mark.parametrize(
    "config",
    [FROZEN, replace(FROZEN, measurement_variance_scale=(("accel", 16.0), ("gps", 0.5)), process_noise_scale=1.0)],
    ids=["model-R", "scaled-R"],
)
def test_frozen_imm_nominal_is_a_plain_kalman_filter(model: VehicleModel, config: FdiConfig) -> None:
    ticks = flight(model)
    imm = CoupledImm(model, config)
    freeze_on_nominal(imm)
    xs, Ps = run_imm(imm, ticks)
    x_ref, P_ref = plain_kalman_filter(model, config, ticks)
    assert np.abs(x_ref).max() > 0.1  # the flight excites the states
    np.testing.assert_allclose(xs, x_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(Ps, P_ref, rtol=1e-7, atol=1e-12)
    # every bank stayed on nominal, so the expected models are the nominal ones
    for e in imm.expected:
        np.testing.assert_allclose(e.health, 1.0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(e.variance, 1.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(imm.expected_actuator_health(), 1.0, rtol=0, atol=1e-9)


# ============================================================== CoupledImm: one cycle by hand (Bayes)


def warm_imm(model: VehicleModel, config: FdiConfig, n_ticks: int = 60) -> tuple[CoupledImm, list[TickOutput]]:
    ticks = flight(model, n_ticks + 10)
    imm = CoupledImm(model, config)
    run_imm(imm, ticks[:n_ticks])
    return imm, ticks


def test_update_is_the_hand_computed_imm_cycle(model: VehicleModel) -> None:
    """One ahrs sample: the ahrs bank mixes over the time since its last sample, updates each model with
    its own measurement model and multiplies the predicted probabilities by the likelihoods; every other
    model is then updated with the bank's posterior-expected model, and the actuator bank's posteriors
    take those likelihoods."""
    config = FdiConfig()
    imm, ticks = warm_imm(model, config)
    ahrs = model.sensor("ahrs")
    bank = imm.sensor_banks[ahrs.index]
    assert bank.channel_health is not None and bank.channel_variance is not None
    u = ticks[59].command_rad
    # predict to tick 60 (the last ahrs sample was at 0.56 s), then hand-compute the update at 0.60 s
    imm.predict(u)
    ab = imm.actuator_bank
    assert ab.actuator_health is not None and ab.actuator_held is not None
    mu_act = imm.probabilities(len(imm.banks) - 1)
    own_input = ab.actuator_health * u[None, :] + ab.actuator_held * imm.u_held
    np.testing.assert_allclose(imm.u_eff[ab.first : ab.stop], own_input, rtol=1e-13, atol=0)
    np.testing.assert_allclose(imm.u_eff[: bank.stop], np.broadcast_to(mu_act @ own_input, (bank.stop, 7)),
                               rtol=1e-12, atol=1e-15)
    t_s = 0.60
    z = ahrs.predict(ticks[60].x_true, u) + np.array([0.001, -0.002, 0.004])
    x, P = imm.x.copy(), imm.P.copy()
    mu = imm.probabilities(ahrs.index)
    mu_gyro = imm.probabilities(model.sensor("gyro").index)
    u_eff = imm.u_eff.copy()
    z_prev = imm.z_prev[ahrs.index].copy()
    sl_ = slice(bank.first, bank.stop)
    b, Pb, K = imm._bias_s[:3, sl_].T.copy(), imm._bias_cov_s[:3, :3, sl_].copy(), imm._cross_s[:, :3, sl_].copy()
    assert bank.channel_held is not None and bank.channel_biased is not None
    held, beta = bank.channel_held, bank.channel_biased

    # 1. mixing with Pi(0.04 s); a bias model keeps its bias (and its cross-covariance with the state)
    #    with weight w_jj, the rest is a new N(0, prior) uncorrelated with the state
    pi = bank.transition(0.04)
    c = pi.T @ mu
    w = pi * mu[:, None] / c[None, :]
    sl = slice(bank.first, bank.stop)
    # a frozen sensor's (channel's) model has no state of its own: it is its dead twin's
    twin = imm.alias[sl] - bank.first
    own = twin == np.arange(bank.size)
    assert (~own).sum() == 1 + ahrs.size  # stuck and stuck:<c>
    xs, Ps = x[sl][twin], P[sl][twin]
    w_mix = np.where(w >= mixing.MIX_MIN_WEIGHT, w, 0.0)  # the kernel's documented pruning
    w_mix /= w_mix.sum(axis=0, keepdims=True)
    for j in range(bank.size):  # a model whose only weight is its own (its twin's) keeps its estimate
        if np.count_nonzero(w_mix[:, j]) == 1 and twin[np.flatnonzero(w_mix[:, j])[0]] == j:
            w_mix[:, j] = 0.0
            w_mix[j, j] = 1.0
    x0 = np.einsum("ij,ik->jk", w_mix, xs)
    P0 = np.stack(
        [sum(w_mix[i, j] * (Ps[i] + np.outer(xs[i] - x0[j], xs[i] - x0[j])) for i in range(bank.size))
         for j in range(bank.size)]
    )
    x0, P0 = x0[twin], P0[twin]
    r = ahrs.sigma**2
    prior = config.bias_prior_sigma_factor**2 * r
    # 2. each hypothesis with its own model: a frozen channel predicts z_prev, a biased one is the
    #    augmented filter of (x, b)
    ones = Channels(ahrs.C, ahrs.c0, ahrs.D, r, z, np.ones(7))
    post_x, post_ll, post_b = [], [], []
    for j in range(bank.size):
        if beta[j].any():
            wj = w[j, j]
            b0 = wj * b[j]
            Pb0 = wj * (Pb[:, :, j] + np.outer(b[j] - b0, b[j] - b0)) + (1 - wj) * (np.diag(prior * beta[j])
                                                                                    + np.outer(b0, b0))
            mm = bank.first + j
            shifted = Channels(ahrs.C, ahrs.c0 + ahrs.D @ u_eff[mm], ahrs.D, r, z, np.zeros(7))
            xj, _, bj, _, _, llj = augmented_update(x0[j], P0[j], b0, wj * K[:, :, j], Pb0, shifted, beta[j],
                                                    bank.channel_variance[j])
            post_b.append(bj)
        else:
            xj, _, llj = vector_update(x0[j], P0[j], ones, u_eff[bank.first + j], bank.channel_health[j],
                                       bank.channel_variance[j], held[j] * z_prev)
            post_b.append(np.zeros(3))
        post_x.append(xj)
        post_ll.append(llj)
    log_post = np.log(c) + np.array(post_ll)
    mu_post = np.exp(log_post - scipy.special.logsumexp(log_post))
    mu_post = np.maximum(mu_post, config.probability_floor)
    mu_post /= mu_post.sum()

    imm.update(ahrs.index, t_s, z, u)

    np.testing.assert_allclose(imm.probabilities(ahrs.index), mu_post, rtol=1e-8, atol=1e-15)
    # the diagnostic accessor reads each model's own log-likelihood of this sample (less a common constant;
    # a channel beyond the innovation gate scores as one at the gate, never worse than the hand's)
    ll, hand = imm.own_log_likelihoods(ahrs.index), np.array(post_ll)
    inside = hand - hand[0] > -100.0
    assert inside.sum() >= 8 and (~inside).sum() >= 4
    np.testing.assert_allclose((ll - ll[0])[inside], (hand - hand[0])[inside], rtol=1e-9, atol=1e-9)
    assert np.all((ll - ll[0])[~inside] > (hand - hand[0])[~inside])
    np.testing.assert_allclose(imm.x[sl][own], np.array(post_x)[own], rtol=1e-9, atol=1e-11)
    np.testing.assert_array_equal(imm.z_prev[ahrs.index], z)  # the next frozen prediction
    # 3. the posterior-expected model for everybody else (with the kernel's posterior bias estimates)
    b_post, pb_post = imm.bias[ahrs.index], imm.bias_var[ahrs.index]
    np.testing.assert_allclose(b_post, np.array(post_b), rtol=1e-9, atol=1e-12)
    mu_k = imm.probabilities(ahrs.index)  # (equal to mu_post, checked above, to 1e-8)
    h_bar, f_bar = mu_k @ bank.channel_health, mu_k @ bank.channel_variance
    o_bar, e_bar = mu_k @ (held * z_prev + beta * b_post), mu_k @ (beta * pb_post)
    np.testing.assert_allclose(imm.expected[ahrs.index].health, h_bar, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(imm.expected[ahrs.index].variance, f_bar, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(imm.expected[ahrs.index].offset, o_bar, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(imm.expected[ahrs.index].extra, e_bar, rtol=1e-9, atol=1e-20)
    act_ll = []
    act_x = []
    for m in range(ab.first, ab.stop):
        xm, _, llm = vector_update(x[m], P[m], ones, u_eff[m], h_bar, f_bar, o_bar, e_bar)
        act_x.append(xm)
        act_ll.append(llm)
    log_act = np.log(mu_act) + np.array(act_ll)
    mu_act_post = np.exp(log_act - scipy.special.logsumexp(log_act))
    mu_act_post = np.maximum(mu_act_post, config.probability_floor)
    mu_act_post /= mu_act_post.sum()
    np.testing.assert_allclose(imm.x[ab.first : ab.stop], np.array(act_x), rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(imm.probabilities(len(imm.banks) - 1), mu_act_post, rtol=1e-8, atol=1e-15)
    # 4. cross-likelihoods: every other sensor bank's posteriors take the same likelihoods (no mixing:
    #    that bank's own sample mixes it)
    assert config.cross_likelihoods
    gyro = imm.sensor_banks[model.sensor("gyro").index]
    ll_g = [vector_update(x[m], P[m], ones, u_eff[m], h_bar, f_bar, o_bar, e_bar)[2]
            for m in range(gyro.first, gyro.stop)]
    log_g = np.log(mu_gyro) + np.array(ll_g)
    mu_g_post = np.exp(log_g - scipy.special.logsumexp(log_g))
    mu_g_post = np.maximum(mu_g_post, config.probability_floor)
    mu_g_post /= mu_g_post.sum()
    np.testing.assert_allclose(imm.probabilities(model.sensor("gyro").index), mu_g_post, rtol=1e-8, atol=1e-15)


# ========================================================================= CoupledImm: coupling order


def test_failed_reading_does_not_drag_the_other_banks(model: VehicleModel) -> None:
    """docs/architecture.md (numerical rules): an ahrs no_signal reading (0, 0, 0) while the vehicle is
    banked and pitched at trim heading 40 deg. The ahrs bank identifies no_signal first; the other banks
    then see an expected health ~0 and their psi is not pulled toward 0 (a prior-expected update would
    pull it ~40 deg)."""
    assert abs(model.spec.trim_heading_rad) > math.radians(30.0)
    imm = CoupledImm(model, FdiConfig())
    ahrs = model.sensor("ahrs")
    iphi, itheta, ipsi = (model.state_index(s) for s in ("phi", "theta", "psi"))
    imm.x[:] = 0.0
    imm.x[:, iphi], imm.x[:, itheta] = 0.2, -0.15
    imm.P[:] = np.diag(np.square(FdiConfig().initial_sigma)) * 1e-2
    z = np.array([0.002, -0.001, 0.003])  # noise about zero in absolute terms
    before_x, before_P = imm.x.copy(), imm.P.copy()
    ab = imm.actuator_bank

    # what the stale (prior) expected model, health 1, would do to the actuator bank's nominal model
    dragged_x, dragged_P = before_x[ab.first : ab.first + 1].copy(), before_P[ab.first : ab.first + 1].copy()
    zeros = np.zeros((1, 3))
    scalar_updates_aos(
        dragged_x, dragged_P, 0, 1, ahrs.C, ahrs.c0, ahrs.D, ahrs.sigma**2, z, np.zeros((1, 7)),
        np.ones((1, 3)), zeros, np.ones((1, 3)), zeros, True, np.zeros(1), math.inf, *no_bias(dragged_x.shape[1], 1),
    )
    assert abs(dragged_x[0, ipsi] - before_x[ab.first, ipsi]) > math.radians(20.0)

    imm.update(ahrs.index, 0.0, z, np.zeros(7))

    mu = imm.probabilities(ahrs.index)
    labels = [h.label for h in imm.sensor_banks[ahrs.index].hypotheses]
    assert mu[labels.index("no_signal")] > 1.0 - 1e-6
    np.testing.assert_allclose(imm.expected[ahrs.index].health, 0.0, rtol=0, atol=1e-6)
    others = np.r_[0 : imm.sensor_banks[ahrs.index].first, imm.sensor_banks[ahrs.index].stop : imm.n_models]
    # psi (and phi, theta) of every model outside the ahrs bank stay where they were
    np.testing.assert_allclose(imm.x[others], before_x[others], rtol=0, atol=1e-7)
    np.testing.assert_allclose(imm.P[others], before_P[others], rtol=1e-6, atol=1e-12)
    psi_est = imm.estimate()[0][ipsi]
    assert abs(psi_est - before_x[ab.first, ipsi]) < 1e-7


def test_a_sensor_without_a_sample_keeps_its_probabilities(model: VehicleModel) -> None:
    """No sample, no likelihood, no mixing: without cross-likelihoods predicts and other sensors'
    samples leave a bank's probabilities bit for bit; only its own sample moves them."""
    imm, ticks = warm_imm(model, FdiConfig(cross_likelihoods=False), 40)
    gps = model.sensor("gps")
    frozen = imm.log_mu[gps.index].copy()
    act_before = imm.log_mu[-1].copy()
    index = {s.name: s.index for s in model.sensors}
    u = ticks[39].command_rad
    for tick in ticks[40:47]:  # 0.40 to 0.46 s: the gps sample at 0.40 s is withheld
        imm.predict(u)
        for sample in tick.samples:
            if sample.sensor != "gps":
                imm.update(index[sample.sensor], sample.t_s, sample.z, u)
        u = tick.command_rad
        np.testing.assert_array_equal(imm.log_mu[gps.index], frozen)
    assert not np.array_equal(imm.log_mu[-1], act_before)  # the actuator bank did move
    z = gps.predict(ticks[46].x_true, u)
    imm.update(gps.index, ticks[46].t_s, z, u)
    assert not np.array_equal(imm.log_mu[gps.index], frozen)


def test_cross_likelihoods_move_a_bank_by_the_other_sensors_likelihoods_alone(model: VehicleModel) -> None:
    """With cross-likelihoods another sensor's sample multiplies a bank's probabilities by its models'
    likelihoods under that sensor's expected model, with no mixing (no transition over the time since
    the bank's own last sample): by hand for one accelerometer sample seen by the gps bank."""
    imm, ticks = warm_imm(model, FdiConfig(), 40)
    gps, accel = model.sensor("gps"), model.sensor("accel")
    bank = imm.sensor_banks[gps.index]
    u = ticks[39].command_rad
    imm.predict(u)
    sample = next(s for s in ticks[40].samples if s.sensor == "accel")
    x, P, u_eff = imm.x.copy(), imm.P.copy(), imm.u_eff.copy()
    mu = imm.probabilities(gps.index)
    imm.update(accel.index, sample.t_s, sample.z, u)
    e = imm.expected[accel.index]
    r = accel.sigma**2 * imm.config.channel_variance_scale("accel", accel.size)
    ch = Channels(accel.C, accel.c0, accel.D, r, sample.z, np.ones(7))
    ll = np.array([vector_update(x[m], P[m], ch, u_eff[m], e.health, e.variance, e.offset, e.extra)[2]
                   for m in range(bank.first, bank.stop)])
    post = np.exp(np.log(mu) + ll - scipy.special.logsumexp(np.log(mu) + ll))
    post = np.maximum(post, imm.config.probability_floor)
    np.testing.assert_allclose(imm.probabilities(gps.index), post / post.sum(), rtol=1e-8, atol=1e-15)
    assert not np.allclose(post / post.sum(), mu, rtol=1e-6, atol=0)  # the sample did move it


def test_one_gross_outlier_keeps_the_actuator_bank_normalised(model: VehicleModel) -> None:
    imm = CoupledImm(model, FdiConfig())
    u = np.zeros(model.n_actuators)
    for k in range(20):
        imm.predict(u)
        imm.update(0, k * model.dt_s, np.zeros(3), u)
    imm.predict(u)
    imm.update(0, 0.2, np.array([1e6, 0.0, 0.0]), u)
    for bank in range(len(imm.banks)):
        np.testing.assert_allclose(imm.probabilities(bank).sum(), 1.0, rtol=0, atol=1e-12)


# ================================================================================= Hypothesis: invariants

_SIZES = (3, 2, 3, 2, 3)  # channels of gyro, accel, ahrs, gps, air_data


@st.composite
def plausible_tick(draw: st.DrawFn) -> tuple[list[float], list[tuple[int, list[float], str]]]:
    """A command anywhere in the actuator travel and the samples of a random subset of sensors in a
    random order. Each reading is ``c0 + sigma v`` with ``|v| <= 50`` (healthy, noisy or biased), or noise
    about zero on every channel or on one (a dead sensor or channel)."""
    u_frac = draw(st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7))
    order = draw(st.permutations(range(len(_SIZES))))
    n = draw(st.integers(0, len(_SIZES)))
    samples = []
    for s in order[:n]:
        v = draw(st.lists(st.floats(-50.0, 50.0), min_size=_SIZES[s], max_size=_SIZES[s]))
        kind = draw(st.sampled_from(["reading", "reading", "reading", "dead", "dead_channel"]))
        samples.append((s, v, kind))
    return u_frac, samples


@st.composite
def arbitrary_tick(draw: st.DrawFn) -> tuple[list[float], list[tuple[int, list[float], str]]]:
    """Like :func:`plausible_tick`, but every reading is any number in [-1e3, 1e3], with gross outliers
    (+-1e6) one time in ten."""
    u_frac = draw(st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7))
    order = draw(st.permutations(range(len(_SIZES))))
    n = draw(st.integers(0, len(_SIZES)))
    samples = []
    for s in order[:n]:
        z = [
            draw(st.sampled_from([-1e6, 1e6])) if draw(st.integers(0, 9)) == 0 else draw(st.floats(-1e3, 1e3))
            for _ in range(_SIZES[s])
        ]
        samples.append((s, z, "absolute"))
    return u_frac, samples


def reading(model: VehicleModel, sensor: int, v: list[float], kind: str) -> Array:
    s = model.sensors[sensor]
    values = np.array(v)
    if kind == "absolute":
        return values
    z: Array = s.c0 + s.sigma * values
    if kind == "dead":
        z = s.sigma * np.clip(values, -3.0, 3.0)
    elif kind == "dead_channel":
        z[0] = s.sigma[0] * float(np.clip(values[0], -3.0, 3.0))
    return z


def check_invariants(imm: CoupledImm) -> None:
    assert np.all(np.isfinite(imm.x))
    assert np.all(np.isfinite(imm.P))
    np.testing.assert_array_equal(imm.P, np.transpose(imm.P, (0, 2, 1)))
    np.linalg.cholesky(imm.P)  # raises LinAlgError unless every P is positive definite
    assert np.all(np.linalg.eigvalsh(imm.P) > 0.0)
    floor = imm.config.probability_floor
    for log_mu in imm.log_mu:
        mu = np.exp(log_mu)
        np.testing.assert_allclose(mu.sum(), 1.0, rtol=0, atol=1e-12)
        assert np.all(mu >= floor * (1.0 - 1e-9))
    for b, pb in zip(imm.bias, imm.bias_var, strict=True):
        assert np.all(np.isfinite(b)) and np.all(np.isfinite(pb)) and np.all(pb >= 0.0)
    for m in imm._carriers:  # a bias model's covariance of (x, b): symmetric, positive semidefinite
        Pa = imm.augmented_covariance(int(m))
        np.testing.assert_allclose(Pa, Pa.T, rtol=0, atol=1e-15 * np.abs(Pa).max())
        assert np.linalg.eigvalsh(Pa).min() >= -1e-9 * np.abs(Pa).max()
    assert np.all(np.isfinite(imm.u_held)) and np.all(np.isfinite(imm.u_eff))
    np.testing.assert_allclose(imm.controller_weights().sum(), 1.0, rtol=0, atol=1e-12)


def run_ticks(model: VehicleModel, ticks: list[tuple[list[float], list[tuple[int, list[float], str]]]]) -> None:
    imm = CoupledImm(model, FdiConfig())
    low, high = model.actuators.low, model.actuators.high
    for k, (u_frac, samples) in enumerate(ticks):
        u = low + np.array(u_frac) * (high - low)
        imm.predict(u)
        for sensor, v, kind in samples:
            imm.update(sensor, (k + 1) * model.dt_s, reading(model, sensor, v, kind), u)
        check_invariants(imm)


@settings(max_examples=30, deadline=None, database=None)
@given(ticks=st.lists(plausible_tick(), min_size=1, max_size=25))
def test_imm_stays_finite_spd_and_normalised_on_plausible_readings(
    model: VehicleModel, ticks: list[tuple[list[float], list[tuple[int, list[float], str]]]]
) -> None:
    run_ticks(model, ticks)


@settings(max_examples=40, deadline=None, database=None, derandomize=True, phases=[Phase.generate])
@given(ticks=st.lists(arbitrary_tick(), min_size=1, max_size=25))
def test_imm_stays_finite_spd_and_normalised_on_arbitrary_readings(
    model: VehicleModel, ticks: list[tuple[list[float], list[tuple[int, list[float], str]]]]
) -> None:
    run_ticks(model, ticks)


# ======================================================================== partial failures: closed forms


def test_a_frozen_channel_scores_its_repeat_by_hand_and_leaves_the_state_alone() -> None:
    """A stuck channel predicts the previous reading with variance f r (f tiny) and carries no
    information about the state: log N(z - z_prev; 0, f r), x and P unchanged."""
    rng = np.random.default_rng(11)
    ch = channels(rng)
    x = rng.standard_normal((1, 10))
    P = stack_spd(rng, 1, 10)
    x0, P0 = x.copy(), P.copy()
    z_prev = ch.z + np.array([0.0, 1e-4, 0.0])  # channel 0 and 2 repeat exactly, channel 1 moved a bit
    f = 1e-6
    health = np.zeros((1, 3))
    variance = np.full((1, 3), f)
    offset = z_prev[None, :]
    loglik = np.zeros(1)
    zeros = np.zeros((1, 3))
    scalar_updates_aos(x, P, 0, 1, ch.C, ch.c0, ch.D, ch.r, ch.z, np.zeros((1, 7)), health, offset, variance,
                           zeros, False, loglik, math.inf, *no_bias(10, 1))
    by_hand = sum(-0.5 * ((ch.z[c] - z_prev[c]) ** 2 / (f * ch.r[c]) + math.log(2 * math.pi * f * ch.r[c]))
                  for c in range(3))
    assert loglik[0] == pytest.approx(by_hand, rel=1e-12)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(P, P0)


def augmented_update(
    x: Array, P: Array, b: Array, K: Array, Pb: Array, ch: Channels, beta: Array, f: Array,
) -> tuple[Array, Array, Array, Array, Array, float]:
    """Textbook vector Kalman update of the augmented state ``(x, b)``, ``b`` the biases of the channels
    with ``beta = 1``: ``z = c0 + C x + D u + E b + v``, ``v ~ N(0, diag(f r))``."""
    k = np.flatnonzero(beta)
    E = np.eye(len(beta))[:, k]
    xa = np.r_[x, b[k]]
    Pa = np.block([[P, K[:, k]], [K[:, k].T, Pb[np.ix_(k, k)]]])
    H = np.hstack([ch.C, E])
    S = H @ Pa @ H.T + np.diag(f * ch.r)
    nu = ch.z - (ch.c0 + ch.D @ ch.u) - H @ xa
    G = np.linalg.solve(S, H @ Pa).T
    xa_new = xa + G @ nu
    Pa_new = (np.eye(len(xa)) - G @ H) @ Pa
    n = len(x)
    b_new, K_new, Pb_new = b.copy(), np.zeros_like(K), np.zeros_like(Pb)
    b_new[k] = xa_new[n:]
    K_new[:, k] = Pa_new[:n, n:]
    Pb_new[np.ix_(k, k)] = Pa_new[n:, n:]
    loglik = float(scipy.stats.multivariate_normal(mean=np.zeros(len(nu)), cov=S).logpdf(nu))
    return xa_new[:n], Pa_new[:n, :n], b_new, K_new, Pb_new, loglik


@pytest.mark.parametrize("beta", [[0.0, 1.0, 0.0], [1.0, 1.0, 1.0], [1.0, 0.0, 1.0]])
def test_a_bias_model_is_the_augmented_kalman_filter_of_state_and_bias(beta: list[float]) -> None:
    """A bias model (``bias:<c>`` or ``bias``) updated with its own sensor's sample: the sequential
    scalar updates equal the textbook vector update of the augmented state ``(x, b)`` with a nonzero
    state-bias cross-covariance and correlated biases, in the state, the biases, every block of the
    augmented covariance and the log-likelihood."""
    rng = np.random.default_rng(12)
    ch = channels(rng)
    n, nb = 10, 3
    mask = np.array(beta)
    k = np.flatnonzero(mask)
    Pa = stack_spd(rng, 1, n + len(k))[0]
    x = rng.standard_normal((1, n))
    P = Pa[None, :n, :n].copy()
    b, K, Pb = np.zeros(nb), np.zeros((n, nb)), np.zeros((nb, nb))
    b[k] = rng.standard_normal(len(k))
    K[:, k] = Pa[:n, n:]
    Pb[np.ix_(k, k)] = Pa[n:, n:]
    f = np.array([1.0, 2.0, 0.5])
    x_ref, P_ref, b_ref, K_ref, Pb_ref, ll_ref = augmented_update(x[0], P[0], b, K, Pb, ch, mask, f)

    bias, bias_cov, cross = b[:, None].copy(), Pb[:, :, None].copy(), K[:, :, None].copy()
    loglik = np.zeros(1)
    zeros = np.zeros((1, 3))
    scalar_updates_aos(x, P, 0, 1, ch.C, ch.c0, ch.D, ch.r, ch.z, ch.u[None, :], np.ones((1, 3)), zeros,
                       f[None, :], zeros, False, loglik, math.inf, bias, bias_cov, cross, mask[:, None].copy(),
                       np.array([0]))
    np.testing.assert_allclose(x[0], x_ref, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(P[0], P_ref, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(bias[:, 0], b_ref, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(cross[:, :, 0], K_ref, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(bias_cov[:, :, 0], Pb_ref, rtol=1e-9, atol=1e-11)
    np.testing.assert_array_equal(bias_cov[:, :, 0], bias_cov[:, :, 0].T)
    assert loglik[0] == pytest.approx(ll_ref, rel=1e-10)


def test_another_sensors_sample_corrects_a_bias_through_its_cross_covariance() -> None:
    """A bias model updated with another sensor's sample (``shared``: the augmented row is ``(h C, 0)``)
    moves its bias by ``K' c' nu / s`` and shrinks its variance by ``(K' c')^2 / s``; without the
    cross-covariance (``K = 0``) the bias is untouched, as the state's other sensors do not read it."""
    rng = np.random.default_rng(13)
    ch = channels(rng, n_ch=1)
    n = 10
    Pa = stack_spd(rng, 1, n + 1)[0]
    x = rng.standard_normal((1, n))
    P = Pa[None, :n, :n].copy()
    b0, pb0, K0 = 0.4, Pa[n, n], Pa[:n, n].copy()
    c = ch.C[0]
    s = c @ P[0] @ c + ch.r[0]
    nu = ch.z[0] - (ch.c0[0] + c @ x[0] + ch.D[0] @ ch.u)
    kc = K0 @ c
    pc = Pa[:n, :n] @ c
    bias, bias_cov, cross = np.array([[b0]]), np.array([[[pb0]]]), K0[:, None, None].copy()
    one = np.ones((1, 1))
    scalar_updates_aos(x, P, 0, 1, ch.C, ch.c0, ch.D, ch.r, ch.z, ch.u[None, :], one, np.zeros((1, 1)), one,
                       np.zeros((1, 1)), True, np.zeros(1), math.inf, bias, bias_cov, cross, one.copy(), np.array([0]))
    assert bias[0, 0] == pytest.approx(b0 + kc * nu / s, rel=1e-12)
    assert bias_cov[0, 0, 0] == pytest.approx(pb0 - kc**2 / s, rel=1e-12)
    np.testing.assert_allclose(cross[:, 0, 0], K0 - pc * kc / s, rtol=1e-10, atol=1e-12)
    bias, bias_cov, cross = np.array([[b0]]), np.array([[[pb0]]]), np.zeros((n, 1, 1))
    x, P = rng.standard_normal((1, n)), Pa[None, :n, :n].copy()
    scalar_updates_aos(x, P, 0, 1, ch.C, ch.c0, ch.D, ch.r, ch.z, ch.u[None, :], one, np.zeros((1, 1)), one,
                       np.zeros((1, 1)), True, np.zeros(1), math.inf, bias, bias_cov, cross, one.copy(), np.array([0]))
    assert (bias[0, 0], bias_cov[0, 0, 0]) == (b0, pb0)


def test_mix_fresh_bias_is_the_moment_matched_own_and_new_mixture() -> None:
    """Own ``(b, P_b, K)`` with weight w, the rest a new bias ``N(0, prior)`` uncorrelated with the state:
    on the diagonal :func:`mix_fresh` with a zero fresh value; off it ``w (P_b + d d') + (1 - w) b0 b0'``;
    ``K`` scaled by w; an unmasked channel and a model without biases untouched."""
    bias = np.array([[2.0, 0.0], [-1.0, 0.0], [0.0, 0.0]])          # (channels, models)
    cov = np.zeros((3, 3, 2))
    cov[:2, :2, 0] = [[0.5, 0.1], [0.1, 0.3]]
    cross = np.ones((4, 3, 2))
    mask = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    prior = np.array([4.0, 9.0, 16.0])
    w = 0.8
    mixing.mix_fresh_bias(bias, cov, cross, mask, np.array([0]), 0, 2, np.array([w, 0.5]), prior)
    b = np.array([2.0, -1.0])
    b0 = w * b
    d = b - b0
    own = np.array([[0.5, 0.1], [0.1, 0.3]])
    expected = w * (own + np.outer(d, d)) + (1 - w) * (np.diag(prior[:2]) + np.outer(b0, b0))
    np.testing.assert_allclose(bias[:2, 0], b0)
    np.testing.assert_allclose(cov[:2, :2, 0], expected, rtol=1e-14)
    value, var = b.copy()[None, :], np.array([[0.5, 0.3]])
    mixing.mix_fresh(value, var, np.ones((1, 2)), np.array([w]), np.zeros(2), prior[:2])
    np.testing.assert_allclose(np.diag(cov[:2, :2, 0]), var[0], rtol=1e-14)
    np.testing.assert_allclose(cross[:, :2, 0], w)
    assert cov[2, 2, 0] == 0.0 and bias[2, 0] == 0.0
    np.testing.assert_array_equal(cross[:, :, 1], 1.0)  # model 1 carries no bias
    np.testing.assert_array_equal(cov[:, :, 1], 0.0)


def test_mix_fresh_is_the_moment_matched_own_and_new_mixture() -> None:
    value, var = np.array([[2.0, 5.0]]), np.array([[0.5, 9.0]])
    mask = np.array([[1.0, 0.0]])
    mixing.mix_fresh(value, var, mask, np.array([0.8]), np.array([-1.0, 0.0]), np.array([4.0, 4.0]))
    v0 = 0.8 * 2.0 + 0.2 * -1.0
    assert value[0, 0] == pytest.approx(v0)
    assert var[0, 0] == pytest.approx(0.8 * (0.5 + (2.0 - v0) ** 2) + 0.2 * (4.0 + (-1.0 - v0) ** 2))
    assert (value[0, 1], var[0, 1]) == (5.0, 9.0)  # not masked: untouched


def test_a_stuck_actuator_predicts_ad_x_plus_bd_with_its_held_position(model: VehicleModel) -> None:
    """The stuck-lon_L model predicts ``Ad x + Bd (a * u) + Bd_j u_held`` (its column fed the held
    position, not the command), and a floored stuck model's held position follows the previous
    command (a fault starting now would hold it)."""
    imm = CoupledImm(model, FdiConfig())
    ab = imm.actuator_bank
    j = model.actuators.names.index("lon_L")
    m = next(i for i, h in enumerate(ab.hypotheses) if h.target == "actuator:lon_L" and h.label == "stuck")
    u_prev = np.linspace(-0.01, 0.01, 7)
    imm.log_mu[-1][:] = math.log(imm.config.probability_floor)  # every failure on the floor
    imm.log_mu[-1][0] = 0.0
    imm.predict(u_prev)
    # a floored stuck model: its held position is (almost) the command before this tick's
    np.testing.assert_allclose(imm.u_held[m, j], 0.0, atol=1e-9)  # the command before the first tick: zero
    imm.log_mu[-1][:] = math.log(imm.config.probability_floor)  # (a sample's likelihoods would floor it)
    imm.log_mu[-1][0] = 0.0
    imm.predict(u_prev)
    np.testing.assert_allclose(imm.u_held[m, j], u_prev[j], rtol=1e-3)
    # now hand it a held position and make it probable: its prediction by hand
    imm.u_held[m, j] = 0.05
    imm.log_mu[-1][:] = math.log(1e-9)
    imm.log_mu[-1][m] = 0.0
    x, P = imm.x[ab.first + m].copy(), imm.P[ab.first + m].copy()
    u = np.full(7, 0.002)
    a = np.ones(7)
    a[j] = 0.0
    held = np.zeros(7)
    held[j] = imm.u_held[m, j]
    # mixing with mu_m = 1: the model keeps its own estimate (w_mm = 1 up to the transitions' 1e-9)
    imm.predict(u)
    x_ref = model.Ad @ x + model.Bd @ (a * u + held)
    P_ref = model.Ad @ P @ model.Ad.T + imm.config.process_noise_scale * model.Qd
    np.testing.assert_allclose(imm.x[ab.first + m], x_ref, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(imm.P[ab.first + m], P_ref, rtol=1e-6, atol=1e-12)
    assert abs(imm.u_held[m, j] - 0.05) < 1e-4  # a probable stuck model keeps its held position


def test_controller_weights_fold_the_actuator_bank_onto_the_ftc_controllers(model: VehicleModel) -> None:
    imm = CoupledImm(model, FdiConfig())
    ab = imm.actuator_bank
    cols = [h.column for h in ab.hypotheses]
    mu = np.zeros(ab.size)
    mu[cols.index("actuator:nominal")] = 0.1
    mu[cols.index("actuator:coll_L:floating")] = 0.2
    mu[cols.index("actuator:coll_L:stuck")] = 0.3
    mu[cols.index("actuator:lon_R:loss:0.25")] = 0.4
    imm.log_mu[-1][:] = np.log(np.maximum(mu, 1e-300))
    w = imm.controller_weights()
    names = model.actuators.names
    assert w[1 + names.index("coll_L")] == pytest.approx(0.5)
    assert w[1 + names.index("lon_R")] == pytest.approx(0.4 * 0.75)
    assert w[0] == pytest.approx(0.1 + 0.4 * 0.25)
    assert w.sum() == pytest.approx(1.0, abs=1e-12)


def test_the_bank_sizes_follow_the_vehicle(model: VehicleModel) -> None:
    """Generated from the vehicle: per sensor of m > 1 channels 5 + 3 m models (nominal, no_signal,
    noisy, stuck, bias and per channel channel/stuck/bias); the actuator bank 1 + M (2 + grid)."""
    imm = CoupledImm(model, FdiConfig())
    for bank, sensor in zip(imm.sensor_banks, model.sensors, strict=True):
        assert bank.size == 5 + 3 * sensor.size
    grid = len(FdiConfig().loss_effectiveness_grid)
    assert imm.actuator_bank.size == 1 + model.n_actuators * (2 + grid)
    assert imm.n_models == 100


def test_a_quantised_sensor_s_frozen_variance_is_at_least_its_resolution(model: VehicleModel) -> None:
    """GLOBAL_POSITION_INT's whole cm/s: a healthy gps repeats readings by chance, so its frozen
    hypotheses predict the repeat with variance q^2 / (2 pi), not sigma^2 / 10^6."""
    from fdi_monitor.fdi.hypotheses import build_banks

    config = replace(FdiConfig(), frozen_resolution=(("gps", 0.01),))
    gps = model.sensor("gps")
    bank = build_banks(model, config)[gps.index]
    labels = [h.label for h in bank.hypotheses]
    assert bank.channel_variance is not None
    r = gps.sigma**2 * config.variance_scale("gps")
    np.testing.assert_allclose(bank.channel_variance[labels.index("stuck")] * r, 0.01**2 / (2 * math.pi), rtol=1e-12)
    stuck_ve = bank.channel_variance[labels.index("stuck:ve")]
    np.testing.assert_allclose(stuck_ve * r, [r[0], 0.01**2 / (2 * math.pi)], rtol=1e-12)
    ahrs = build_banks(model, config)[model.sensor("ahrs").index]
    assert ahrs.channel_variance is not None
    np.testing.assert_allclose(ahrs.channel_variance[[h.label for h in ahrs.hypotheses].index("stuck")],
                               config.frozen_variance_factor)


def test_a_frozen_channel_s_variance_is_the_sensor_s_noise_not_the_widened_r(model: VehicleModel) -> None:
    """measurement_variance_scale widens R for the model's error; a frozen channel repeats its previous
    reading, which involves no model: its predictive variance is frozen_variance_factor x sigma^2 whatever
    the scale (before, x1000 on an accelerometer made a healthy channel's chance near-repeats look frozen)."""
    from fdi_monitor.fdi.hypotheses import build_banks

    accel = model.sensor("accel")
    for scale in (1.0, 16.0, 1000.0):
        config = replace(FdiConfig(), measurement_variance_scale=(("accel", scale),))
        bank = build_banks(model, config)[accel.index]
        labels = [h.label for h in bank.hypotheses]
        assert bank.channel_variance is not None
        r = accel.sigma**2 * config.variance_scale("accel")
        np.testing.assert_allclose(r, accel.sigma**2 * scale, rtol=1e-12)
        frozen = bank.channel_variance[labels.index("stuck")] * r  # the kernels scale the factor by R
        np.testing.assert_allclose(frozen, config.frozen_variance_factor * accel.sigma**2, rtol=1e-12)
        one = bank.channel_variance[labels.index("stuck:ay")] * r
        np.testing.assert_allclose(one, [config.frozen_variance_factor * accel.sigma[0] ** 2, r[1]], rtol=1e-12)
