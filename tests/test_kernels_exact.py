"""The compiled kernels' speed rewrites keep the arithmetic of the formulas they implement, operation for
operation: these compare them bit for bit with a plain re-computation in the same order (float64
products, sums and quotients are the same numbers in numpy, Python and the compiled code)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdi_monitor.fdi import kernels, mixing

Array = np.ndarray


def spd_stack(rng: np.random.Generator, n: int, m: int) -> Array:
    """``m`` random symmetric positive-definite ``n x n`` matrices, model axis last (exactly symmetric)."""
    out = np.empty((n, n, m))
    for k in range(m):
        a = rng.standard_normal((n, n))
        s = a @ a.T + n * np.eye(n)
        out[:, :, k] = np.triu(s) + np.triu(s, 1).T
    return out


@pytest.mark.parametrize("n_models", [1, 7, 14, 86])
def test_downdate_off_diagonal_is_the_formula_bit_for_bit(n_models: int) -> None:
    """One unit-row channel read by every model with the shared expected model: P c is row k of P, s is
    r + P_kk; every off-diagonal entry is exactly ``P_ij - (pc_i pc_j) (1 / s)`` with the product
    rounded before the difference, and P comes out exactly symmetric."""
    rng = np.random.default_rng(n_models)
    n, k = 10, 3
    P0 = spd_stack(rng, n, n_models)
    P = P0.copy()
    x = rng.standard_normal((n, n_models))
    C = np.zeros((1, n))
    C[0, k] = 1.0
    r = np.array([0.3])
    ll = np.zeros(n_models)
    kernels.scalar_updates(
        x, P, 0, n_models, C, np.zeros(1), np.zeros((1, 2)), r, np.array([0.1]), np.zeros((2, n_models)),
        np.ones((1, 1)), np.zeros((1, 1)), np.ones((1, 1)), np.zeros((1, 1)), True, ll, 1e9,
        np.zeros((1, n_models)), np.zeros((1, 1, n_models)), np.zeros((n, 1, n_models)), np.zeros((1, n_models)),
        np.zeros(0, dtype=np.int64),
    )
    pc = P0[k]                       # (n, M): P c
    inv_s = 1.0 / (r[0] + P0[k, k])  # 1 / s per model
    expected = P0 - (pc[:, None, :] * pc[None, :, :]) * inv_s
    off = ~np.eye(n, dtype=bool)
    np.testing.assert_array_equal(P[off], expected[off])
    np.testing.assert_allclose(P[~off], expected[~off], rtol=1e-12)  # the diagonal: a fused multiply-add
    np.testing.assert_array_equal(P, np.transpose(P, (1, 0, 2)))


def test_gate_is_the_branching_formula() -> None:
    rng = np.random.default_rng(2)
    nu = rng.standard_normal(50) * 10.0
    sv = rng.uniform(0.01, 2.0, 50)
    gate2 = 25.0
    gain, inv_s, nisv = np.empty(50), np.empty(50), np.empty(50)
    kernels._gate(nu, sv, gate2, gain, inv_s, nisv)
    nis = nu * nu / sv
    gated = nis > gate2
    assert gated.any() and not gated.all()
    np.testing.assert_array_equal(gain, np.where(gated, 0.0, nu / sv))
    np.testing.assert_array_equal(inv_s, np.where(gated, 0.0, 1.0 / sv))
    np.testing.assert_array_equal(nisv, np.where(gated, gate2, nis))


def test_mixing_weights_sum_in_model_order() -> None:
    rng = np.random.default_rng(3)
    size = 36
    pi = rng.uniform(0.0, 1.0, (size, size)) + np.eye(size)
    pi /= pi.sum(axis=1, keepdims=True)
    mu = rng.dirichlet(np.ones(size))
    w, c = np.empty((size, size)), np.empty(size)
    mixing._mixing_weights(pi, mu, w, c)
    for j in range(size):
        total = 0.0
        for i in range(size):
            total += pi[i, j] * mu[i]
        assert c[j] == total
        np.testing.assert_array_equal(w[:, j], pi[:, j] * mu / total)


def test_mixture_mean_is_the_mixtures_mean() -> None:
    rng = np.random.default_rng(4)
    n, m, first, size = 10, 100, 64, 36
    x = rng.standard_normal((n, m))
    P = spd_stack(rng, n, m)
    log_mu = np.log(rng.dirichlet(np.ones(size)))
    xm, Pm, xm_only = np.empty(n), np.empty((n, n)), np.empty(n)
    mixing.mixture(x, P, first, log_mu, xm, Pm)
    mixing.mixture_mean(x, first, log_mu, xm_only)
    np.testing.assert_array_equal(xm_only, xm)


def _log_normalise_reference(log_mu: Array, log_floor: float) -> Array:
    """The normalisation and flooring of :func:`mixing.log_normalise`, written out in Python."""
    v = [float(t) for t in log_mu]
    n = len(v)
    top = max(v)
    total = 0.0
    for t in v:
        total += math.exp(t - top)
    log_total = math.log(total)
    v = [(t - top) - log_total for t in v]
    floored = [False] * n
    for _ in range(n):
        changed, k, free = False, 0, 0.0
        for i in range(n):
            if floored[i]:
                k += 1
            elif v[i] < log_floor:
                floored[i], changed = True, True
                k += 1
            else:
                free += math.exp(v[i])
        if not changed:
            break
        shift = math.log(1.0 - k * math.exp(log_floor)) - math.log(free)
        v = [log_floor if floored[i] else v[i] + shift for i in range(n)]
    return np.array(v)


@pytest.mark.parametrize("seed", range(5))
def test_log_normalise_matches_its_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    log_mu = rng.normal(0.0, 12.0, 36)  # some entries far below the floor, some near it
    log_floor = math.log(1e-9)
    out = log_mu.copy()
    mixing.log_normalise(out, log_floor)
    assert (out == log_floor).any()
    np.testing.assert_array_equal(out, _log_normalise_reference(log_mu, log_floor))
