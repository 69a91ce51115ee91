"""Compiled IMM interaction (mixing) and mode-probability kernels (numba), on the model-axis-last
layout of :mod:`fdi_monitor.fdi.kernels` (``x (n, M)``, ``P (n, n, M)``)."""

from __future__ import annotations

import math

import numpy as np

from fdi_monitor.fdi.jit import A, I, jit, jit_contract, jit_ieee


@jit
def log_normalise(log_mu: A, log_floor: float) -> None:
    """Normalise log-probabilities in place (log-sum-exp, shifting by the maximum first so large
    magnitudes lose nothing), then floor them: floored entries sit exactly at the floor and the others
    are rescaled to share what is left, repeated until no further entry falls below it."""
    n = log_mu.shape[0]
    top = log_mu.max()
    total = 0.0
    for i in range(n):
        total += math.exp(log_mu[i] - top)
    log_total = math.log(total)
    for i in range(n):
        log_mu[i] = (log_mu[i] - top) - log_total
    floored = np.zeros(n, dtype=np.bool_)
    floor_mass = math.exp(log_floor)
    for _ in range(n):
        changed = False
        k = 0
        for i in range(n):
            if floored[i]:
                k += 1
            elif log_mu[i] < log_floor:
                floored[i] = True
                changed = True
                k += 1
        if not changed:
            return
        # the mass of the entries above the floor (only needed when some fell below it this pass)
        free = 0.0
        for i in range(n):
            if not floored[i]:
                free += math.exp(log_mu[i])
        if free <= 0.0:
            for i in range(n):
                log_mu[i] = -math.log(n)
            return
        shift = math.log(1.0 - k * floor_mass) - math.log(free)
        for i in range(n):
            log_mu[i] = log_floor if floored[i] else log_mu[i] + shift


@jit
def mix_bank(x: A, P: A, first: int, log_mu: A, pi: A, log_floor: float, w_self: A, alias: I) -> None:
    """The IMM interaction step of one bank with transition matrix ``pi``: mixed estimates in place and
    the predicted mode probabilities ``c_j = sum_i pi_ij mu_i`` written back to ``log_mu``;
    ``w_self[j] = mu_{j|j}``, the weight of model ``j``'s own estimate in its mixed one (what its
    per-model quantities, a held actuator position or a bias estimate, keep)."""
    size = log_mu.shape[0]
    mu = np.exp(log_mu)
    w = np.empty((size, size))
    c = np.empty(size)
    _mixing_weights(pi, mu, w, c)
    for j in range(size):
        log_mu[j] = math.log(c[j])
        w_self[j] = w[j, j]
    log_normalise(log_mu, log_floor)
    mix(x, P, first, w, mu, alias)


@jit_ieee
def _mixing_weights(pi: A, mu: A, w: A, c: A) -> None:
    """``w_ij = pi_ij mu_i / c_j``, ``c_j = sum_i pi_ij mu_i`` (summed over ``i`` in order), row by row
    (contiguous sweeps; ``c_j >= pi_jj mu_j > 0``, so no division check)."""
    size = mu.shape[0]
    for j in range(size):
        c[j] = 0.0
    for i in range(size):
        m = mu[i]
        for j in range(size):
            v = pi[i, j] * m
            w[i, j] = v
            c[j] += v
    for i in range(size):
        for j in range(size):
            w[i, j] /= c[j]


@jit
def mix_fresh(value: A, var: A, mask: A, w_self: A, fresh: A, fresh_var: A) -> None:
    """Mix a per-model quantity that exists only in its own model (a bias estimate, a held actuator
    position): model ``j`` keeps its own ``(value, var)`` with weight ``w_self[j]``; the rest of its
    mixed estimate comes from the other models, which hold no such quantity: there a failure starting
    now would begin, at ``(fresh, fresh_var)`` (a bias: zero mean and its prior variance; a stuck
    actuator: the position it is at). Moment-matched, only where ``mask`` is nonzero:
    ``v0 = w v + (1 - w) v_f``, ``var0 = w (var + (v - v0)^2) + (1 - w) (var_f + (v_f - v0)^2)``."""
    size, n = value.shape
    for j in range(size):
        w = w_self[j]
        for c in range(n):
            if mask[j, c] == 0.0:
                continue
            v = value[j, c]
            vf = fresh[c]
            v0 = w * v + (1.0 - w) * vf
            var[j, c] = w * (var[j, c] + (v - v0) ** 2) + (1.0 - w) * (fresh_var[c] + (vf - v0) ** 2)
            value[j, c] = v0


@jit
def mix_fresh_bias(bias: A, bias_cov: A, cross: A, mask: A, carriers: I, first: int, size: int, w_self: A,
                   prior_var: A) -> None:
    """:func:`mix_fresh` for the bias models of one bank (models ``first..first+size-1``), their
    biases a vector with a full covariance and a cross-covariance with the state (the augmented filters
    of :func:`fdi_monitor.fdi.kernels.scalar_updates`; ``carriers``: the models that have them): model
    ``j`` keeps its own ``(b, P_b, K)`` with weight ``w = w_self[j]``; the other models hold no bias, so
    the rest is a new one, ``N(0, P_0)`` (``P_0`` diagonal, ``prior_var`` on the masked channels) and
    uncorrelated with the state:
    ``b0 = w b``, ``P_b0 = w (P_b + (b - b0)(b - b0)') + (1 - w) (P_0 + b0 b0')``, ``K0 = w K`` (the
    spread term of the cross-covariance, ``w (x_j - x0_j) b'``, is left out: it needs the state before
    its own mixing, and vanishes as ``w`` goes to 1 or ``b`` to 0). On the diagonal this is
    :func:`mix_fresh` with a zero fresh value."""
    nb = bias.shape[0]
    for m in carriers:
        if not first <= m < first + size:
            continue
        w = w_self[m - first]
        for k in range(nb):
            bk = bias[k, m]
            b0k = w * bk
            for l in range(k, nb):
                bl = bias[l, m]
                b0l = w * bl
                v = w * (bias_cov[k, l, m] + (bk - b0k) * (bl - b0l)) + (1.0 - w) * b0k * b0l
                if l == k and mask[k, m] != 0.0:
                    v += (1.0 - w) * prior_var[k]
                bias_cov[k, l, m] = v
                bias_cov[l, k, m] = v
        for k in range(nb):
            bias[k, m] *= w
        cross[:, :, m] *= w


@jit
def mixture_mean(x: A, first: int, log_mu: A, xm: A) -> None:
    """:func:`mixture`'s ``xm`` alone (the same sums), without the covariance."""
    size = log_mu.shape[0]
    n = x.shape[0]
    mu = np.exp(log_mu)
    for a in range(n):
        acc = 0.0
        for i in range(size):
            acc += mu[i] * x[a, first + i]
        xm[a] = acc


@jit
def mixture(x: A, P: A, first: int, log_mu: A, xm: A, Pm: A) -> None:
    """Posterior mixture of one bank: ``xm = sum mu_i x_i``, ``Pm = sum mu_i (P_i + d_i d_i')``
    (layout: the model axis last, as :func:`predict`)."""
    size = log_mu.shape[0]
    n = x.shape[0]
    mixture_mean(x, first, log_mu, xm)
    mu = np.exp(log_mu)
    for a in range(n):
        for b in range(a, n):
            acc = 0.0
            for i in range(size):
                acc += mu[i] * (P[a, b, first + i] + (x[a, first + i] - xm[a]) * (x[b, first + i] - xm[b]))
            Pm[a, b] = acc
            Pm[b, a] = acc


#: mixing weights below this are left out of a mixed estimate (the kept ones renormalised): with 36
#: models in a bank most weights are 1e-9 to 1e-7 (floored hypotheses), and each term costs an n x n
#: accumulation; a term of weight 1e-7 moves a mixed estimate by 1e-7 of its spread
MIX_MIN_WEIGHT = 1e-7


@jit_contract
def mix(x: A, P: A, first: int, w: A, mu: A, alias: I) -> None:
    """IMM interaction for one bank (models ``first..first+len(mu)-1``), in place (layout: the model
    axis last, as :func:`predict`).

    ``w[i, j] = mu_{i|j}`` are the mixing weights. ``x0_j = sum_i w_ij x_i`` and
    ``P0_j = sum_i w_ij (P_i + (x_i - x0_j)(x_i - x0_j)')`` (Bar-Shalom, Li, Kirubarajan 2001, 11.6.6),
    over the weights of at least :data:`MIX_MIN_WEIGHT` (renormalised); a model whose only such weight
    is its own keeps its estimate as it is. A model without a state of its own (``alias[m] != m``)
    contributes its twin's estimate and receives its twin's mixed one (the two slots stay equal). The
    spread term is taken about the bank's mean ``r`` (``P0_j = sum_i w_ij (P_i + e_i e_i') - e0_j e0_j'``,
    ``e = x - r``: the same sum, each source's term computed once); every term is the same number for
    ``(a, b)`` and ``(b, a)``, so every ``P0_j`` is exactly symmetric.
    """
    size = mu.shape[0]
    n = x.shape[0]
    nn = n * n
    keep = np.empty((size, size), dtype=np.int64)
    n_keep = np.zeros(size, dtype=np.int64)
    used = np.zeros(size, dtype=np.bool_)
    changed = np.zeros(size, dtype=np.bool_)
    any_changed = False
    for j in range(size):
        if alias[first + j] != first + j:
            continue
        k = 0
        for i in range(size):
            if w[i, j] >= MIX_MIN_WEIGHT:
                keep[j, k] = i
                k += 1
        n_keep[j] = k
        if k == 0 or (k == 1 and alias[first + keep[j, 0]] == first + j):
            continue
        changed[j] = True
        any_changed = True
        for q in range(k):
            used[alias[first + keep[j, q]] - first] = True
    if not any_changed:
        return
    # the estimates that enter a mixture, model by model (their own slot, i.e. their twin's), and each
    # one's second moment about the bank's mean r: S_i = P_i + e_i e_i', e_i = x_i - r. Then
    # P0_j = sum_i w_ij S_i - (x0_j - r)(x0_j - r)' is the same sum as above, each term a contiguous
    # n x n sweep computed once per source instead of once per (source, target) pair.
    xb = np.empty((size, n))
    Sb = np.empty((size, nn))
    r = np.zeros(n)
    for i in range(size):
        src = alias[first + i]
        for a in range(n):
            xb[i, a] = x[a, src]
            r[a] += mu[i] * x[a, src]
    e = np.empty(n)
    for i in range(size):
        if not used[i]:
            continue
        for a in range(n):
            e[a] = xb[i, a] - r[a]
        for a in range(n):
            ea = e[a]
            for b in range(n):  # P's upper triangle (update_step keeps only that one up to date)
                Sb[i, a * n + b] = (P[a, b, first + i] if a <= b else P[b, a, first + i]) + ea * e[b]
    x0, P0 = np.empty(n), np.empty(nn)
    for j in range(size):
        if not changed[j]:
            continue
        total = 0.0
        for q in range(n_keep[j]):
            total += w[keep[j, q], j]
        x0[:] = 0.0
        P0[:] = 0.0
        for q in range(n_keep[j]):
            i = keep[j, q]
            wij = w[i, j] / total
            src = alias[first + i] - first
            xrow = xb[src]
            for a in range(n):
                x0[a] += wij * xrow[a]
            row = Sb[src]
            for k in range(nn):
                P0[k] += wij * row[k]
        for a in range(n):
            e[a] = x0[a] - r[a]
        for a in range(n):
            x[a, first + j] = x0[a]
            ea = e[a]
            for b in range(n):
                P[a, b, first + j] = P0[a * n + b] - ea * e[b]
    for j in range(size):
        twin = alias[first + j]
        if twin != first + j:
            x[:, first + j] = x[:, twin]
            P[:, :, first + j] = P[:, :, twin]


@jit
def mirror_upper(P: A) -> None:
    """``P_ji = P_ij`` for ``i < j`` on every model (layout: the model axis last): the lower triangle from
    the upper one, which :func:`fdi_monitor.fdi.kernels.update_step` alone keeps up to date."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            src, dst = P[i, j], P[j, i]
            for m in range(P.shape[2]):
                dst[m] = src[m]
