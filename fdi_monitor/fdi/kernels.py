"""Compiled inner loops of the batched IMM (numba): predict, scalar measurement updates, mixing.

The IMM's matrices are small (10 states, 1-3 channels, 11-36 models per bank) and numerous (100 models),
so numpy's per-call overhead dominates a vectorised formulation (about 1 ms per 100 Hz tick here).
These kernels run the same algebra as explicit loops over models, in place on the stacked arrays,
compiled once (``cache=True`` keeps the machine code next to this file between runs).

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


@_jit_fast
def predict(x: A, P: A, Ad: A, Bd: A, Q: A, u_eff: A, alias: I) -> None:
    """``x_m <- Ad x_m + Bd u_eff_m``, ``P_m <- Ad P_m Ad' + Q`` (upper triangle mirrored, so
    exactly symmetric) for every model ``m``; ``u_eff_m`` is model ``m``'s effective actuator input
    (:func:`effective_inputs`). Models with ``alias[m] != m`` have no state of their own (they use
    their twin's) and are skipped.

    Only the nonzero entries of ``Ad`` enter the products (a hover model's discrete dynamics are
    mostly decoupled: 30 of the Eagle-Eye's 100 entries are nonzero), found once per call."""
    n_models, n = x.shape
    n_act = u_eff.shape[1]
    # row i of Ad as (column, value) pairs
    nz_count = np.zeros(n, dtype=np.int64)
    nz_col = np.empty((n, n), dtype=np.int64)
    nz_val = np.empty((n, n))
    for i in range(n):
        c = 0
        for k in range(n):
            if Ad[i, k] != 0.0:
                nz_col[i, c] = k
                nz_val[i, c] = Ad[i, k]
                c += 1
        nz_count[i] = c
    xn = np.empty(n)
    T = np.empty((n, n))
    for m in range(n_models):
        if alias[m] != m:
            continue
        for i in range(n):
            acc = 0.0
            for c in range(nz_count[i]):
                acc += nz_val[i, c] * x[m, nz_col[i, c]]
            for j in range(n_act):
                acc += Bd[i, j] * u_eff[m, j]
            xn[i] = acc
        x[m, :] = xn
        # T = Ad P: row i of T combines the rows of P that row i of Ad picks
        for i in range(n):
            for j in range(n):
                T[i, j] = 0.0
            for c in range(nz_count[i]):
                a = nz_val[i, c]
                k = nz_col[i, c]
                for j in range(n):
                    T[i, j] += a * P[m, k, j]
        # P = T Ad' + Q: element (i, j) is row i of T dotted with row j of Ad
        for i in range(n):
            for j in range(i, n):
                acc = 0.0
                for c in range(nz_count[j]):
                    acc += T[i, nz_col[j, c]] * nz_val[j, c]
                v = acc + 0.5 * (Q[i, j] + Q[j, i])
                P[m, i, j] = v
                P[m, j, i] = v


@_jit
def effective_inputs(u: A, act_first: int, act_log_mu: A, own_health: A, own_held: A, u_held: A, u_eff: A,
                     own_offset: A) -> None:
    """Each model's effective actuator input: actuator-bank model ``i`` applies
    ``a_i * u + s_i * u_held_i + o_i`` (effectiveness ``a``; a stuck actuator, ``s = 1``, applies its held
    position, an affine term ``B_j u_held``; a floating one its fixed floating position ``o``, an affine
    term ``B_j o_j``); every other model (``0..act_first-1``) the actuator bank's posterior-expected
    input ``sum_i mu_i (a_i * u + s_i * u_held_i + o_i)`` (the paper's expected ``B(k)``, extended to
    the affine terms)."""
    size = act_log_mu.shape[0]
    n_act = u.shape[0]
    bar = np.zeros(n_act)
    for i in range(size):
        mu = math.exp(act_log_mu[i])
        for j in range(n_act):
            v = own_health[i, j] * u[j] + own_held[i, j] * u_held[i, j] + own_offset[i, j]
            u_eff[act_first + i, j] = v
            bar[j] += mu * v
    for m in range(act_first):
        for j in range(n_act):
            u_eff[m, j] = bar[j]


@_jit_contract
def scalar_updates(
    x: A, P: A, lo: int, hi: int, C: A, c0: A, D: A, r: A, z: A, u_eff: A,
    health: A, offset: A, variance: A, extra: A, shared: bool, loglik: A, gate: float,
    update_bias: bool, biased: A, bias: A, bias_var: A, alias: I, channel_loglik: A,
) -> None:
    """Sequential scalar Kalman updates of models ``lo..hi-1`` with every channel of one sample.

    Model ``m`` sees channel ``c`` as ``h (c0_c + C_c x + D_c u_eff_m) + o + v``,
    ``v ~ N(0, f r_c + e)``, with ``(h, o, f, e) = (health, offset, variance, extra)[row, c]`` and
    ``row = 0`` if ``shared`` else ``m - lo``. ``o`` is a frozen channel's previous reading or a
    biased channel's bias estimate, ``e`` that estimate's variance. Adds each model's log-likelihood to
    ``loglik[m]``. With ``update_bias``, a channel with ``biased[row, c] = 1`` updates its bias
    estimate ``bias[row, c]`` (variance ``bias_var``) instead of the state: gain ``bias_var / s``, with
    ``s = c P c' + f r + bias_var``. The state of a bias hypothesis comes from the other channels and
    sensors only, so the pair stays honest without a state-bias cross-covariance (updating both from
    the same innovation without it made both overconfident: a bias model absorbing a transient then
    passed its wrong state to the nominal model through mixing, and never let go).
    Models with ``alias[m] != m`` (no state of their own) are skipped; ``channel_loglik[m - lo, c]``
    keeps each updated model's per-channel log-likelihood when not ``shared`` (an aliased model's
    likelihood is assembled from its twin's, :func:`update_step`).

    ``P <- P - (P c)(P c)' / s`` is computed element by element as ``P_ij - (pc_i pc_j) (1 / s)``: the
    product ``pc_i pc_j`` is the same number for ``(i, j)`` and ``(j, i)``, so a symmetric ``P`` stays
    exactly symmetric while every row is updated whole (contiguous, vectorised). Measurement rows are
    mostly unit vectors: only the nonzero entries of ``C`` and ``D`` enter the products. A channel with
    ``h = 0`` (dead or frozen) carries no information about the state: only its likelihood is taken.

    Validation gate: an innovation beyond ``gate`` standard deviations does not update that model's
    state (a gross outlier would otherwise drag it anywhere), and its log-likelihood is that of an
    innovation at the gate, which still rules the model out against one that explains the reading.
    """
    n = x.shape[1]
    n_ch = C.shape[0]
    n_act = u_eff.shape[1]
    # the nonzero entries of each channel's C and D rows
    c_count = np.zeros(n_ch, dtype=np.int64)
    c_col = np.empty((n_ch, n), dtype=np.int64)
    d_count = np.zeros(n_ch, dtype=np.int64)
    d_col = np.empty((n_ch, n_act), dtype=np.int64)
    for ch in range(n_ch):
        for k in range(n):
            if C[ch, k] != 0.0:
                c_col[ch, c_count[ch]] = k
                c_count[ch] += 1
        for j in range(n_act):
            if D[ch, j] != 0.0:
                d_col[ch, d_count[ch]] = j
                d_count[ch] += 1
    pc = np.empty(n)
    for m in range(lo, hi):
        if alias[m] != m:
            continue
        row = 0 if shared else m - lo
        for ch in range(n_ch):
            h = health[row, ch]
            var = variance[row, ch] * r[ch] + extra[row, ch]
            if h == 0.0:
                nu = z[ch] - offset[row, ch]
                nis = nu * nu / var
                ll = -0.5 * (min(nis, gate * gate) + math.log(var) + _LOG_2PI)
                loglik[m] += ll
                if not shared:
                    channel_loglik[row, ch] = ll
                continue
            pred = c0[ch]
            for q in range(c_count[ch]):
                k = c_col[ch, q]
                pred += C[ch, k] * x[m, k]
            for q in range(d_count[ch]):
                j = d_col[ch, q]
                pred += D[ch, j] * u_eff[m, j]
            nu = z[ch] - h * pred - offset[row, ch]
            # P c from the rows of P that c picks (P is exactly symmetric)
            for i in range(n):
                pc[i] = 0.0
            for q in range(c_count[ch]):
                k = c_col[ch, q]
                c = C[ch, k]
                for i in range(n):
                    pc[i] += P[m, k, i] * c
            for i in range(n):
                pc[i] *= h
            cpc = 0.0
            for q in range(c_count[ch]):
                k = c_col[ch, q]
                cpc += C[ch, k] * pc[k]
            s = var + h * cpc
            nis = nu * nu / s
            if nis > gate * gate:
                ll = -0.5 * (gate * gate + math.log(s) + _LOG_2PI)
                loglik[m] += ll
                if not shared:
                    channel_loglik[row, ch] = ll
                continue
            g = nu / s
            inv_s = 1.0 / s
            ll = -0.5 * (nis + math.log(s) + _LOG_2PI)
            loglik[m] += ll
            if not shared:
                channel_loglik[row, ch] = ll
            if update_bias and biased[row, ch] != 0.0:
                pb = bias_var[row, ch]
                bias[row, ch] += pb * g
                bias_var[row, ch] = pb - pb * pb * inv_s
            for i in range(n):
                x[m, i] += pc[i] * g
            for i in range(n):
                pci = pc[i]
                for j in range(n):
                    P[m, i, j] -= (pci * pc[j]) * inv_s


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
    """Posterior mixture of one bank: ``xm = sum mu_i x_i``, ``Pm = sum mu_i (P_i + d_i d_i')``."""
    size = log_mu.shape[0]
    n = x.shape[1]
    xm[:] = 0.0
    Pm[:, :] = 0.0
    for i in range(size):
        mu = math.exp(log_mu[i])
        for a in range(n):
            xm[a] += mu * x[first + i, a]
    for i in range(size):
        mu = math.exp(log_mu[i])
        for a in range(n):
            da = x[first + i, a] - xm[a]
            for b in range(a, n):
                Pm[a, b] += mu * (P[first + i, a, b] + da * (x[first + i, b] - xm[b]))
    for a in range(n):
        for b in range(a + 1, n):
            Pm[b, a] = Pm[a, b]


#: mixing weights below this are left out of a mixed estimate (the kept ones renormalised): with 36
#: models in a bank most weights are 1e-9 to 1e-7 (floored hypotheses), and each term costs an n x n
#: accumulation; a term of weight 1e-7 moves a mixed estimate by 1e-7 of its spread
MIX_MIN_WEIGHT = 1e-7


@_jit_contract
def mix(x: A, P: A, first: int, w: A, mu: A, alias: I) -> None:
    """IMM interaction for one bank (models ``first..first+len(mu)-1``), in place.

    ``w[i, j] = mu_{i|j}`` are the mixing weights. ``x0_j = sum_i w_ij x_i`` and
    ``P0_j = sum_i w_ij (P_i + (x_i - x0_j)(x_i - x0_j)')`` (Bar-Shalom, Li, Kirubarajan 2001, 11.6.6),
    over the weights of at least :data:`MIX_MIN_WEIGHT` (renormalised); a model whose only such weight
    is its own keeps its estimate as it is. A model without a state of its own (``alias[m] != m``)
    contributes its twin's estimate and receives none. Each term ``w_ij (P_i[a, b] + d_a d_b)`` is the same number
    for ``(a, b)`` and ``(b, a)``, so the whole rows are accumulated (vectorised) and every ``P0_j`` is
    exactly symmetric.
    """
    size = mu.shape[0]
    n = x.shape[1]
    keep = np.empty(size, dtype=np.int64)
    changed = np.zeros(size, dtype=np.bool_)
    for j in range(size):
        if alias[first + j] != first + j:
            continue
        n_keep = 0
        for i in range(size):
            if w[i, j] >= MIX_MIN_WEIGHT:
                keep[n_keep] = i
                n_keep += 1
        if n_keep == 0 or (n_keep == 1 and alias[first + keep[0]] == first + j):
            continue
        changed[j] = True
    n_changed = 0
    for j in range(size):
        if changed[j]:
            n_changed += 1
    if n_changed == 0:
        return
    x0 = np.zeros((size, n))
    P0 = np.zeros((size, n, n))
    d = np.empty(n)
    for j in range(size):
        if not changed[j]:
            continue
        n_keep = 0
        total = 0.0
        for i in range(size):
            if w[i, j] >= MIX_MIN_WEIGHT:
                keep[n_keep] = i
                n_keep += 1
                total += w[i, j]
        for q in range(n_keep):
            i = keep[q]
            wij = w[i, j] / total
            src = alias[first + i]
            for k in range(n):
                x0[j, k] += wij * x[src, k]
        for q in range(n_keep):
            i = keep[q]
            wij = w[i, j] / total
            src = alias[first + i]
            for k in range(n):
                d[k] = x[src, k] - x0[j, k]
            for a in range(n):
                da = d[a]
                for b in range(n):
                    P0[j, a, b] += wij * (P[src, a, b] + da * d[b])
    for j in range(size):
        if not changed[j]:
            continue
        for a in range(n):
            x[first + j, a] = x0[j, a]
            for b in range(n):
                P[first + j, a, b] = P0[j, a, b]


# ---------------------------------------------------------------------------- fused steps
# One compiled call per base tick and one per sample: the Python side of the IMM then costs a few
# microseconds of dispatch instead of one per kernel and per numpy temporary (the per-call overhead
# was most of the pipeline's time). They call the kernels above, so the algebra is theirs.


@_jit
def predict_step(
    x: A, P: A, Ad: A, Bd: A, Q: A, u_eff: A, u: A,
    act_first: int, act_log_mu: A, act_pi: A, own_health: A, own_held: A, u_held: A, held_var: A, u_last: A,
    log_floor: float, w_self: A, alias: I, own_offset: A,
) -> None:
    """One base tick of the coupled IMM: the actuator bank mixes with ``act_pi`` (and its stuck
    models' held positions with it: :func:`mix_fresh`, a stuck actuator starting now holds the
    command of the tick before, ``u_last``); every model's effective input
    (:func:`effective_inputs`); every model predicts (:func:`predict`); ``u_last <- u``."""
    mix_bank(x, P, act_first, act_log_mu, act_pi, log_floor, w_self, alias)
    mix_fresh(u_held, held_var, own_held, w_self, u_last, np.zeros(u.shape[0]))
    effective_inputs(u, act_first, act_log_mu, own_health, own_held, u_held, u_eff, own_offset)
    predict(x, P, Ad, Bd, Q, u_eff, alias)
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
    bias_allowed: bool, alias: I, channel_loglik: A,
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
    channel's model) takes its twin's log-likelihood on the channels it reads as its twin does and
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
            x[first + i, :] = x[first, :]
            P[first + i, :, :] = P[first, :, :]
    for i in range(size):
        for c in range(n_ch):
            offset[i, c] = channel_held[i, c] * z_prev[c] + channel_biased[i, c] * bias[i, c]
            extra[i, c] = channel_biased[i, c] * bias_var[i, c]
    loglik[:] = 0.0
    scalar_updates(x, P, first, stop, C, c0, D, r, z, u_eff, channel_health, offset, channel_variance, extra,
                   False, loglik, gate, True, channel_biased, bias, bias_var, alias, channel_loglik)
    for i in range(size):
        twin = alias[first + i] - first
        if twin == i:
            continue
        acc = 0.0
        for c in range(n_ch):
            if channel_health[i, c] == 0.0:
                var = channel_variance[i, c] * r[c]
                nu = z[c] - offset[i, c]
                acc += -0.5 * (min(nu * nu / var, gate * gate) + math.log(var) + _LOG_2PI)
            else:
                acc += channel_loglik[twin, c]
        loglik[first + i] = acc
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
    n_models = x.shape[0]
    if first > 0:
        scalar_updates(x, P, 0, first, C, c0, D, r, z, u_eff, expected_health, expected_offset, expected_variance,
                       expected_extra, True, loglik, gate, False, expected_extra, expected_extra, expected_extra,
                       alias, channel_loglik)
    if stop < n_models:
        scalar_updates(x, P, stop, n_models, C, c0, D, r, z, u_eff, expected_health, expected_offset,
                       expected_variance, expected_extra, True, loglik, gate, False, expected_extra, expected_extra,
                       expected_extra, alias, channel_loglik)
    if learning:
        _take_likelihoods(act_log_mu, loglik, act_first, log_floor)
    for c in range(n_ch):
        z_prev[c] = z[c]
