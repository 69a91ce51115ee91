"""Compiled inner loops of the batched IMM (numba): predict, scalar measurement updates, mixing.

The IMM's matrices are small (10 states, 1-3 channels, 11-36 models per bank) and numerous (100 models),
so numpy's per-call overhead dominates a vectorised formulation (about 1 ms per 100 Hz tick here).
These kernels run the same algebra as explicit loops, in place on the stacked arrays, compiled once
(``cache=True`` keeps the machine code next to this file between runs).

Layout: the model axis last (``x (n, M)``, ``P (n, n, M)``, inputs ``(n_act, M)``): every model takes
the same products, so each is one contiguous (vectorised) sweep over the models; ``CoupledImm`` shows
the same memory model by model (``x[m]``, ``P[m]``).

Every kernel is the textbook formula written out; :mod:`fdi_monitor.fdi.imm` documents the cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
from numpy.typing import NDArray

F = TypeVar("F", bound=Callable[..., Any])
_LOG_2PI = math.log(2.0 * math.pi)
A = NDArray[np.float64]
I = NDArray[np.int64]


def _jit(f: F) -> F:
    return cast(F, numba.njit(cache=True, nogil=True)(f))


def _jit_fast(f: F) -> F:
    """Reassociation and contraction allowed (vectorised sums); no assumptions about NaN or inf."""
    return cast(F, numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})(f))


def _jit_contract(f: F) -> F:
    """Multiply-adds fused (``fma``), nothing reordered: ``P - (a b) k`` stays exactly symmetric."""
    return cast(F, numba.njit(cache=True, nogil=True, fastmath={"contract"})(f))


@numba.njit(inline="always", fastmath={"contract"})
def _axpy(dst: A, a: float, src: A) -> None:
    """``dst += a src`` (equal lengths): the one inner loop of the sweeps over models."""
    for m in range(dst.shape[0]):
        dst[m] += a * src[m]


@_jit_fast
def predict(x: A, P: A, Ad: A, Bd: A, Q: A, u_eff: A) -> None:
    """``x_m <- Ad x_m + Bd u_eff_m``, ``P_m <- Ad P_m Ad' + Q`` (upper triangle mirrored, so
    exactly symmetric) for every model ``m``; ``u_eff[:, m]`` is model ``m``'s effective actuator
    input (:func:`effective_inputs`). Layout: the model axis last (``x (n, M)``, ``P (n, n, M)``,
    ``u_eff (n_act, M)``), so every product is a contiguous sweep over the models.

    Only the nonzero entries of ``Ad`` and ``Bd`` enter the products (a hover model's discrete
    dynamics are mostly decoupled: 30 of the Eagle-Eye's 100 entries of ``Ad`` are nonzero)."""
    n, n_models = x.shape
    ad_count, ad_col, ad_val = _row_nonzeros(Ad)
    bd_count, bd_col, bd_val = _row_nonzeros(Bd)
    xn = np.zeros((n, n_models))
    for i in range(n):
        row = xn[i]
        for c in range(ad_count[i]):
            _axpy(row, ad_val[i, c], x[ad_col[i, c]])
        for c in range(bd_count[i]):
            _axpy(row, bd_val[i, c], u_eff[bd_col[i, c]])
    x[:, :] = xn
    # T = Ad P: row i of T combines the rows of P that row i of Ad picks
    T = np.zeros((n, n, n_models))
    for i in range(n):
        for c in range(ad_count[i]):
            for j in range(n):
                _axpy(T[i, j], ad_val[i, c], P[ad_col[i, c], j])
    # P = T Ad' + Q: element (i, j) is row i of T dotted with row j of Ad (upper triangle, mirrored)
    for i in range(n):
        for j in range(i, n):
            dst = P[i, j]
            dst[:] = 0.5 * (Q[i, j] + Q[j, i])
            for c in range(ad_count[j]):
                _axpy(dst, ad_val[j, c], T[i, ad_col[j, c]])
            if j != i:
                P[j, i, :] = dst


@_jit
def _row_nonzeros(M: A) -> tuple[I, I, A]:
    """Each row's nonzero entries of ``M`` as (count, columns, values)."""
    rows, cols = M.shape
    count = np.zeros(rows, dtype=np.int64)
    col = np.empty((rows, cols), dtype=np.int64)
    val = np.empty((rows, cols))
    for i in range(rows):
        c = 0
        for k in range(cols):
            if M[i, k] != 0.0:
                col[i, c] = k
                val[i, c] = M[i, k]
                c += 1
        count[i] = c
    return count, col, val


@_jit
def effective_inputs(u: A, act_first: int, act_log_mu: A, own_health: A, own_held: A, u_held: A, u_eff: A) -> None:
    """Each model's effective actuator input ``u_eff[:, m]``: actuator-bank model ``i`` applies
    ``a_i * u + s_i * u_held_i`` (effectiveness ``a``; a stuck actuator, ``s = 1``, applies its held
    position, an affine term ``B_j u_held``); every other model (``0..act_first-1``) the actuator
    bank's posterior-expected input ``sum_i mu_i (a_i * u + s_i * u_held_i)`` (the paper's expected
    ``B(k)``, extended to the affine term)."""
    size = act_log_mu.shape[0]
    n_act = u.shape[0]
    bar = np.zeros(n_act)
    for i in range(size):
        mu = math.exp(act_log_mu[i])
        for j in range(n_act):
            v = own_health[i, j] * u[j] + own_held[i, j] * u_held[i, j]
            u_eff[j, act_first + i] = v
            bar[j] += mu * v
    for j in range(n_act):
        u_eff[j, :act_first] = bar[j]


@_jit_contract
def scalar_updates(
    x: A, P: A, lo: int, hi: int, C: A, c0: A, D: A, r: A, z: A, u_eff: A,
    health: A, offset: A, variance: A, extra: A, shared: bool, loglik: A, gate: float,
    update_bias: bool, biased: A, bias: A, bias_var: A, ll_from: int = 0,
) -> None:
    """Sequential scalar Kalman updates of models ``lo..hi-1`` with every channel of one sample
    (layout: the model axis last, as :func:`predict`).

    Model ``m`` sees channel ``c`` as ``h (c0_c + C_c x + D_c u_eff_m) + o + v``,
    ``v ~ N(0, f r_c + e)``, with ``(h, o, f, e) = (health, offset, variance, extra)[row, c]`` and
    ``row = 0`` if ``shared`` else ``m - lo``. ``o`` is a frozen channel's previous reading or a
    biased channel's bias estimate, ``e`` that estimate's variance. Adds each model's log-likelihood to
    ``loglik[m]`` (for ``m >= ll_from``: the others' are not wanted). With ``update_bias``, a channel
    with ``biased[row, c] = 1`` updates its bias estimate ``bias[row, c]`` (variance ``bias_var``)
    instead of the state: gain ``bias_var / s``, with ``s = c P c' + f r + bias_var``. The state of a
    bias hypothesis comes from the other channels and sensors only, so the pair stays honest without a
    state-bias cross-covariance (updating both from the same innovation without it made both
    overconfident: a bias model absorbing a transient then passed its wrong state to the nominal model
    through mixing, and never let go).

    ``P <- P - (P c)(P c)' / s`` is computed element by element as ``P_ij - (pc_i pc_j) (1 / s)``: the
    product ``pc_i pc_j`` is the same number for ``(i, j)`` and ``(j, i)``, so a symmetric ``P`` stays
    exactly symmetric. Measurement rows are mostly unit vectors: only the nonzero entries of ``C`` and
    ``D`` enter the products. A channel with ``h = 0`` (dead or frozen) carries no information about
    the state (its ``P c`` is zero, so the update adds exactly nothing): only its likelihood is taken.

    Validation gate: an innovation beyond ``gate`` standard deviations does not update that model's
    state (a gross outlier would otherwise drag it anywhere), and its log-likelihood is that of an
    innovation at the gate, which still rules the model out against one that explains the reading.
    """
    n = x.shape[0]
    n_ch = C.shape[0]
    nm = hi - lo
    if nm <= 0:
        return
    c_count, c_col, c_val = _row_nonzeros(C)
    d_count, d_col, d_val = _row_nonzeros(D)
    pc = np.empty((n, nm))
    nu, gain, inv_s, hv, tmp = np.empty(nm), np.empty(nm), np.empty(nm), np.empty(nm), np.empty(nm)
    gate2 = gate * gate
    for ch in range(n_ch):
        for q in range(nm):
            row = 0 if shared else q
            hv[q] = health[row, ch]
        # the prediction of the reading: c0 + C x + D u, then the innovation
        nu[:] = c0[ch]
        for e in range(c_count[ch]):
            _axpy(nu, c_val[ch, e], x[c_col[ch, e], lo:hi])
        for e in range(d_count[ch]):
            _axpy(nu, d_val[ch, e], u_eff[d_col[ch, e], lo:hi])
        for q in range(nm):
            row = 0 if shared else q
            nu[q] = z[ch] - hv[q] * nu[q] - offset[row, ch]
        # P c from the rows of P that c picks (P is exactly symmetric), times h
        for i in range(n):
            dst = pc[i]
            dst[:] = 0.0
            for e in range(c_count[ch]):
                _axpy(dst, c_val[ch, e], P[c_col[ch, e], i, lo:hi])
            for q in range(nm):
                dst[q] *= hv[q]
        for q in range(nm):
            row = 0 if shared else q
            cpc = 0.0
            for e in range(c_count[ch]):
                cpc += c_val[ch, e] * pc[c_col[ch, e], q]
            s = variance[row, ch] * r[ch] + extra[row, ch] + hv[q] * cpc
            nis = nu[q] * nu[q] / s
            gated = nis > gate2
            if lo + q >= ll_from:
                loglik[lo + q] += -0.5 * ((gate2 if gated else nis) + math.log(s) + _LOG_2PI)
            if gated:
                gain[q] = 0.0
                inv_s[q] = 0.0
            else:
                gain[q] = nu[q] / s
                inv_s[q] = 1.0 / s
                if update_bias and hv[q] != 0.0 and biased[row, ch] != 0.0:
                    pb = bias_var[row, ch]
                    bias[row, ch] += pb * gain[q]
                    bias_var[row, ch] = pb - pb * pb * inv_s[q]
        for i in range(n):
            dst = x[i, lo:hi]
            src = pc[i]
            for q in range(nm):
                dst[q] += src[q] * gain[q]
        # P_ij and P_ji take the same product (upper triangle computed once: exactly symmetric)
        for i in range(n):
            pci = pc[i]
            for j in range(i, n):
                pcj = pc[j]
                for q in range(nm):
                    tmp[q] = (pci[q] * pcj[q]) * inv_s[q]
                dst = P[i, j, lo:hi]
                for q in range(nm):
                    dst[q] -= tmp[q]
                if j != i:
                    dst = P[j, i, lo:hi]
                    for q in range(nm):
                        dst[q] -= tmp[q]


@_jit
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
        free = 0.0
        for i in range(n):
            if floored[i]:
                k += 1
            elif log_mu[i] < log_floor:
                floored[i] = True
                changed = True
                k += 1
            else:
                free += math.exp(log_mu[i])
        if not changed:
            return
        if free <= 0.0:
            for i in range(n):
                log_mu[i] = -math.log(n)
            return
        shift = math.log(1.0 - k * floor_mass) - math.log(free)
        for i in range(n):
            log_mu[i] = log_floor if floored[i] else log_mu[i] + shift


@_jit
def mix_bank(x: A, P: A, first: int, log_mu: A, pi: A, log_floor: float, w_self: A, alias: I) -> None:
    """The IMM interaction step of one bank with transition matrix ``pi``: mixed estimates in place and
    the predicted mode probabilities ``c_j = sum_i pi_ij mu_i`` written back to ``log_mu``;
    ``w_self[j] = mu_{j|j}``, the weight of model ``j``'s own estimate in its mixed one (what its
    per-model quantities, a held actuator position or a bias estimate, keep)."""
    size = log_mu.shape[0]
    mu = np.exp(log_mu)
    w = np.empty((size, size))
    for j in range(size):
        c = 0.0
        for i in range(size):
            w[i, j] = pi[i, j] * mu[i]
            c += w[i, j]
        for i in range(size):
            w[i, j] /= c
        log_mu[j] = math.log(c)
        w_self[j] = w[j, j]
    log_normalise(log_mu, log_floor)
    mix(x, P, first, w, mu, alias)


@_jit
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


@_jit
def mixture(x: A, P: A, first: int, log_mu: A, xm: A, Pm: A) -> None:
    """Posterior mixture of one bank: ``xm = sum mu_i x_i``, ``Pm = sum mu_i (P_i + d_i d_i')``
    (layout: the model axis last, as :func:`predict`)."""
    size = log_mu.shape[0]
    n = x.shape[0]
    mu = np.exp(log_mu)
    for a in range(n):
        acc = 0.0
        for i in range(size):
            acc += mu[i] * x[a, first + i]
        xm[a] = acc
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


@_jit_contract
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
            for b in range(n):
                Sb[i, a * n + b] = P[a, b, first + i] + ea * e[b]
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


# ---------------------------------------------------------------------------- fused steps
# One compiled call per base tick and one per sample: the Python side of the IMM then costs a few
# microseconds of dispatch instead of one per kernel and per numpy temporary (the per-call overhead
# was most of the pipeline's time). They call the kernels above, so the algebra is theirs.


@_jit
def predict_step(
    x: A, P: A, Ad: A, Bd: A, Q: A, u_eff: A, u: A,
    act_first: int, act_log_mu: A, act_pi: A, own_health: A, own_held: A, u_held: A, held_var: A, u_last: A,
    log_floor: float, w_self: A, alias: I,
) -> None:
    """One base tick of the coupled IMM: the actuator bank mixes with ``act_pi`` (and its stuck
    models' held positions with it: :func:`mix_fresh`, a stuck actuator starting now holds the
    command of the tick before, ``u_last``); every model's effective input
    (:func:`effective_inputs`); every model predicts (:func:`predict`); ``u_last <- u``."""
    mix_bank(x, P, act_first, act_log_mu, act_pi, log_floor, w_self, alias)
    mix_fresh(u_held, held_var, own_held, w_self, u_last, np.zeros(u.shape[0]))
    effective_inputs(u, act_first, act_log_mu, own_health, own_held, u_held, u_eff)
    predict(x, P, Ad, Bd, Q, u_eff)
    u_last[:] = u


@_jit
def _take_likelihoods(log_mu: A, loglik: A, first: int, log_floor: float) -> None:
    """Bayes' rule for one bank (models ``first..``) in the log domain: add the models' log-likelihoods
    (less their maximum: only differences matter, and log_mu stays small), then normalise and floor."""
    size = log_mu.shape[0]
    top = loglik[first]
    for i in range(1, size):
        top = max(top, loglik[first + i])
    for i in range(size):
        log_mu[i] += loglik[first + i] - top
    log_normalise(log_mu, log_floor)


@_jit
def update_step(
    x: A, P: A, first: int, stop: int, act_first: int,
    C: A, c0: A, D: A, r: A, z: A, u_eff: A,
    channel_health: A, channel_variance: A, channel_held: A, channel_biased: A,
    bias: A, bias_var: A, bias_prior_var: A, z_prev: A, offset: A, extra: A,
    log_mu: A, act_log_mu: A,
    pi: A, do_mix: bool, learning: bool, log_floor: float, gate: float,
    expected_health: A, expected_variance: A, expected_offset: A, expected_extra: A, loglik: A, w_self: A,
    bias_allowed: bool, alias: I,
) -> None:
    """One sample of the sensor whose bank is models ``first..stop-1`` (see
    :meth:`fdi_monitor.fdi.imm.CoupledImm.update` for the cycle): mix that bank (if ``do_mix``; its
    bias estimates with it, :func:`mix_fresh`), update it model by model (a frozen channel predicts
    ``z_prev``, a biased one adds its bias estimate and updates it), update its probabilities (if
    ``learning``), write its posterior-expected channel health, variance, offset and extra variance,
    update every other model with them, give the actuator bank (models ``act_first..``) its
    likelihoods, and keep ``z`` as the next ``z_prev``. Without ``bias_allowed`` the bias hypotheses
    are held at the probability floor (their likelihood is taken as nil). A model without a state of
    its own (``alias[m] != m``: a frozen sensor's or channel's, whose twin is the dead sensor's or
    channel's model) holds a copy of its twin's state (:func:`mix` keeps the two slots equal, and
    every other step treats them alike: they read the same channels as their twin with the same
    health), so its likelihood, taken like any model's, is its twin's on the channels it reads and
    its own frozen one on the others."""
    size = stop - first
    n_ch = channel_health.shape[1]
    if do_mix:
        mix_bank(x, P, first, log_mu, pi, log_floor, w_self, alias)
        mix_fresh(bias, bias_var, channel_biased, w_self, np.zeros(n_ch), bias_prior_var)
    # a bias hypothesis on the floor is "a bias appearing now": the nominal model's estimate and a new
    # bias from the prior (left to itself it would keep a bias it learnt from any old transient, the
    # sensor banks' transitions being too rare to refresh it through mixing)
    fresh_below = log_floor + math.log(10.0)
    for i in range(1, size):
        if log_mu[i] > fresh_below:
            continue
        is_bias = False
        for c in range(n_ch):
            if channel_biased[i, c] != 0.0:
                is_bias = True
                bias[i, c] = 0.0
                bias_var[i, c] = bias_prior_var[c]
        if is_bias:
            x[:, first + i] = x[:, first]
            P[:, :, first + i] = P[:, :, first]
    for i in range(size):
        for c in range(n_ch):
            offset[i, c] = channel_held[i, c] * z_prev[c] + channel_biased[i, c] * bias[i, c]
            extra[i, c] = channel_biased[i, c] * bias_var[i, c]
    loglik[:] = 0.0
    scalar_updates(x, P, first, stop, C, c0, D, r, z, u_eff, channel_health, offset, channel_variance, extra,
                   False, loglik, gate, True, channel_biased, bias, bias_var)
    if not bias_allowed:
        for i in range(size):
            for c in range(n_ch):
                if channel_biased[i, c] != 0.0:
                    loglik[first + i] = -1e300
                    break
    if learning:
        _take_likelihoods(log_mu, loglik, first, log_floor)
    for c in range(n_ch):
        h = 0.0
        f = 0.0
        o = 0.0
        e = 0.0
        for i in range(size):
            mu = math.exp(log_mu[i])
            h += mu * channel_health[i, c]
            f += mu * channel_variance[i, c]
            o += mu * (channel_held[i, c] * z_prev[c] + channel_biased[i, c] * bias[i, c])
            e += mu * channel_biased[i, c] * bias_var[i, c]
        expected_health[0, c] = h
        expected_variance[0, c] = f
        expected_offset[0, c] = o
        expected_extra[0, c] = e
    # every other model, with the bank's expected model (only the actuator bank's likelihoods are used)
    n_models = x.shape[1]
    if first > 0:
        scalar_updates(x, P, 0, first, C, c0, D, r, z, u_eff, expected_health, expected_offset, expected_variance,
                       expected_extra, True, loglik, gate, False, expected_extra, expected_extra, expected_extra,
                       act_first)
    if stop < n_models:
        scalar_updates(x, P, stop, n_models, C, c0, D, r, z, u_eff, expected_health, expected_offset,
                       expected_variance, expected_extra, True, loglik, gate, False, expected_extra, expected_extra,
                       expected_extra, act_first)
    if learning:
        _take_likelihoods(act_log_mu, loglik, act_first, log_floor)
    for c in range(n_ch):
        z_prev[c] = z[c]
