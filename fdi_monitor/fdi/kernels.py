"""Compiled inner loops of the batched IMM (numba): predict, scalar measurement updates, the fused steps.

The IMM's matrices are small (10 states, 1-3 channels, 11-36 models per bank) and numerous (100 models),
so numpy's per-call overhead dominates a vectorised formulation (about 1 ms per 100 Hz tick here).
These kernels run the same algebra as explicit loops, in place on the stacked arrays, compiled once
(``cache=True`` keeps the machine code next to this file between runs).

Layout: the model axis last (``x (n, M)``, ``P (n, n, M)``, inputs ``(n_act, M)``): every model takes
the same products, so each is one contiguous (vectorised) sweep over the models; ``CoupledImm`` shows
the same memory model by model (``x[m]``, ``P[m]``).

Every kernel is the textbook formula written out; :mod:`fdi_monitor.fdi.imm` documents the cycle, and
:mod:`fdi_monitor.fdi.mixing` holds the IMM interaction (mixing) and the probability kernels.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from fdi_monitor.fdi.jit import LOG_2PI, A, I, jit, jit_contract, jit_fast, jit_ieee
from fdi_monitor.fdi.mixing import log_normalise, mix_bank, mix_fresh, mix_fresh_bias


@numba.njit(inline="always", fastmath={"contract"})
def _axpy(dst: A, a: float, src: A) -> None:
    """``dst += a src`` (equal lengths): the one inner loop of the sweeps over models."""
    for m in range(dst.shape[0]):
        dst[m] += a * src[m]


@jit
def predict(x: A, P: A, Ad: A, Bd: A, Q: A, u_eff: A, var_max: A) -> None:
    """:func:`predict_models` for models without bias states."""
    predict_models(x, P, Ad, Bd, Q, u_eff, var_max, np.zeros((x.shape[0], 1, 1)), np.zeros(0, dtype=np.int64))


@jit_fast
def predict_models(x: A, P: A, Ad: A, Bd: A, Q: A, u_eff: A, var_max: A, cross: A, carriers: I) -> None:
    """``x_m <- Ad x_m + Bd u_eff_m``, ``P_m <- Ad P_m Ad' + Q`` (upper triangle mirrored, so
    exactly symmetric) for every model ``m``; ``u_eff[:, m]`` is model ``m``'s effective actuator
    input (:func:`effective_inputs`). Layout: the model axis last (``x (n, M)``, ``P (n, n, M)``,
    ``u_eff (n_act, M)``), so every product is a contiguous sweep over the models.

    Only the nonzero entries of ``Ad`` and ``Bd`` enter the products (a hover model's discrete
    dynamics are mostly decoupled: 30 of the Eagle-Eye's 100 entries of ``Ad`` are nonzero).

    Ceiling: a state the data stopped observing (its sensors silent) grows with the open-loop dynamics,
    unstable in hover, until its variance overflows; so a variance above ``var_max[i]`` is scaled back
    onto it (``P <- S P S``, ``S`` diagonal and positive: symmetric positive definite stays so, and
    exactly symmetric) and the estimate is held within ``+-sqrt(var_max[i])``.

    A bias model (``m`` in ``carriers``) also carries the cross-covariance ``K_m`` of its state with its
    bias estimates (``cross (n, channels, M)``; the biases are constant, so their own mean and
    covariance do not change): ``K_m <- Ad K_m``, its rows scaled with ``P``'s by the ceiling (so the
    augmented covariance ``[[P, K], [K', P_b]]`` stays positive semidefinite)."""
    n, n_models = x.shape
    nb = cross.shape[1]
    ad_count, ad_col, ad_val = _row_nonzeros(Ad)
    kn = np.empty((n, nb))
    for m in carriers:
        for i in range(n):
            for k in range(nb):
                acc = 0.0
                for c in range(ad_count[i]):
                    acc += ad_val[i, c] * cross[ad_col[i, c], k, m]
                kn[i, k] = acc
        cross[:, :, m] = kn
    bd_count, bd_col, bd_val = _row_nonzeros(Bd)
    xn = np.empty((n, n_models))
    for i in range(n):
        row = xn[i]
        if ad_count[i] == 0:
            row[:] = 0.0
        else:
            a0, src = ad_val[i, 0], x[ad_col[i, 0]]
            for m in range(n_models):
                row[m] = a0 * src[m]
        for c in range(1, ad_count[i]):
            _axpy(row, ad_val[i, c], x[ad_col[i, c]])
        for c in range(bd_count[i]):
            _axpy(row, bd_val[i, c], u_eff[bd_col[i, c]])
    x[:, :] = xn
    # T = Ad P: row i of T combines the rows of P that row i of Ad picks (the first one assigned)
    T = np.empty((n, n, n_models))
    for i in range(n):
        if ad_count[i] == 0:
            T[i] = 0.0
            continue
        a0, k0 = ad_val[i, 0], ad_col[i, 0]
        for j in range(n):
            dst, src = T[i, j], (P[k0, j] if k0 <= j else P[j, k0])  # P's upper triangle (update_step's)
            for m in range(n_models):
                dst[m] = a0 * src[m]
        for c in range(1, ad_count[i]):
            kc = ad_col[i, c]
            for j in range(n):
                _axpy(T[i, j], ad_val[i, c], P[kc, j] if kc <= j else P[j, kc])
    # P = T Ad' + Q: element (i, j) is row i of T dotted with row j of Ad (upper triangle, mirrored)
    for i in range(n):
        for j in range(i, n):
            dst = P[i, j]
            dst[:] = 0.5 * (Q[i, j] + Q[j, i])
            for c in range(ad_count[j]):
                _axpy(dst, ad_val[j, c], T[i, ad_col[j, c]])
            if j != i:
                P[j, i, :] = dst
    _ceiling(x, P, var_max, cross, carriers)


@jit
def _ceiling(x: A, P: A, var_max: A, cross: A, carriers: I) -> None:
    """:func:`predict_models`'s ceiling on every variance and estimate."""
    n, n_models = x.shape
    over = False
    for i in range(n):
        lim = math.sqrt(var_max[i])
        row = x[i]
        for m in range(n_models):
            row[m] = min(max(row[m], -lim), lim)
            if P[i, i, m] > var_max[i]:
                over = True
    if not over:
        return
    scale = np.ones((n, n_models))
    for i in range(n):
        for m in range(n_models):
            v = P[i, i, m]
            if v > var_max[i]:
                scale[i, m] = math.sqrt(var_max[i] / v)
    for i in range(n):
        for j in range(n):
            dst = P[i, j]
            for m in range(n_models):
                dst[m] *= scale[i, m] * scale[j, m]
    for m in carriers:
        for i in range(n):
            cross[i, :, m] *= scale[i, m]


@jit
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


@jit
def effective_inputs(u: A, act_first: int, act_log_mu: A, own_health: A, own_held: A, u_held: A, u_eff: A,
                     own_offset: A) -> None:
    """Each model's effective actuator input ``u_eff[:, m]``: actuator-bank model ``i`` applies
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
            u_eff[j, act_first + i] = v
            bar[j] += mu * v
    for j in range(n_act):
        u_eff[j, :act_first] = bar[j]


@jit_contract
def scalar_updates(
    x: A, P: A, lo: int, hi: int, C: A, c0: A, D: A, r: A, z: A, u_eff: A,
    health: A, offset: A, variance: A, extra: A, shared: bool, loglik: A, gate: float,
    bias: A, bias_cov: A, cross: A, bias_mask: A, carriers: I, ll_from: int = 0,
) -> None:
    """Sequential scalar Kalman updates of models ``lo..hi-1`` with every channel of one sample
    (layout: the model axis last, as :func:`predict`).

    Model ``m`` sees channel ``c`` as ``h (c0_c + C_c x + D_c u_eff_m) + o + v``,
    ``v ~ N(0, f r_c + e)``, with ``(h, o, f, e) = (health, offset, variance, extra)[row, c]`` and
    ``row = 0`` if ``shared`` else ``m - lo``. ``o`` is a frozen channel's previous reading, or (shared:
    the bank's expected model) the expected offset, ``e`` its variance. Adds each model's log-likelihood
    to ``loglik[m]`` (for ``m >= ll_from``: the others' are not wanted).

    Bias models (``bias_mask[k, m] = 1``: model ``m`` estimates a constant bias ``b_k`` on channel ``k``
    of its own sensor) are augmented Kalman filters of ``(x, b)``: ``bias (channels, M)``, its covariance
    ``bias_cov (channels, channels, M)`` and the state-bias cross-covariance ``cross (n, channels, M)``;
    ``carriers`` lists them (the IMM derives it once from ``bias_mask``).
    When not ``shared`` (the sample is the model's own sensor's), channel ``c`` of a model biased on it
    reads ``h (c0 + C x + D u) + b_c + v``: the augmented row is ``(h C_c, e_c)``, so ``P c'`` gains
    ``K e_c`` and the bias part ``K' h C_c' + P_b e_c``; any other channel's row is ``(h C_c, 0)``, whose
    bias part ``K' h C_c'`` still moves the biases through their correlation with the state. Each update
    is the exact augmented one: ``s = a P_a a' + f r``, ``x, b += (P_a a') nu / s``,
    ``P_a -= (P_a a')(P_a a')' / s``. Without the cross-covariance (updating both from one innovation as
    if independent) the bias estimate stiffened on the residual the state had already absorbed
    (benchmarks/results/partial_failures.md, "The bias cascade").

    ``P <- P - (P c)(P c)' / s`` is computed element by element as ``P_ij - (pc_i pc_j) (1 / s)``: the
    product ``pc_i pc_j`` is the same number for ``(i, j)`` and ``(j, i)``, so a symmetric ``P`` stays
    exactly symmetric (``P_b`` likewise). Measurement rows are mostly unit vectors: only the nonzero
    entries of ``C`` and ``D`` enter the products. A channel with ``h = 0`` (dead or frozen) carries no
    information about the state (its ``P c`` is zero, so the update adds exactly nothing): only its
    likelihood is taken.

    Validation gate: an innovation beyond ``gate`` standard deviations does not update that model's
    state (a gross outlier would otherwise drag it anywhere), and its log-likelihood is that of an
    innovation at the gate, which still rules the model out against one that explains the reading.
    """
    if hi - lo <= 0:
        return
    c_count, c_col, c_val = _row_nonzeros(C)
    d_count, d_col, d_val = _row_nonzeros(D)
    work, iwork = _workspace(x.shape[0], hi - lo, bias.shape[0], carriers.shape[0])
    _scalar_updates(x, P, lo, hi, c_count, c_col, c_val, d_count, d_col, d_val, c0, r, z, u_eff, health, offset,
                    variance, extra, shared, loglik, gate, bias, bias_cov, cross, bias_mask, carriers, ll_from,
                    work, iwork, True)


@jit
def _workspace(n: int, n_models: int, nb: int, n_carriers: int) -> tuple[A, I]:
    """Scratch space for :func:`_scalar_updates` of up to ``n_models`` models (allocated once per sample)."""
    return np.empty((n + 8) * n_models + nb * n_carriers), np.empty(n_carriers, dtype=np.int64)


@jit_contract
def _scalar_updates(
    x: A, P: A, lo: int, hi: int, c_count: I, c_col: I, c_val: A, d_count: I, d_col: I, d_val: A,
    c0: A, r: A, z: A, u_eff: A, health: A, offset: A, variance: A, extra: A, shared: bool, loglik: A,
    gate: float, bias: A, bias_cov: A, cross: A, bias_mask: A, carriers: I, ll_from: int, work: A, iwork: I,
    mirror: bool,
) -> None:
    """:func:`scalar_updates` with the nonzero entries of ``C`` and ``D`` (:func:`_row_nonzeros`) and its
    scratch space (:func:`_workspace`) given. It reads and updates P's upper triangle; ``mirror``: and then
    copies it onto the lower one (False: :func:`update_step`'s, whose readers all take the upper triangle,
    and ``CoupledImm.P`` mirrors it when read)."""
    n = x.shape[0]
    n_ch = c_count.shape[0]
    nb = bias.shape[0]
    nm = hi - lo
    if nm <= 0:
        return
    # the models of lo..hi-1 that carry bias states (their index q = m - lo)
    mine = iwork
    n_carry = 0
    for m in carriers:
        if lo <= m < hi:
            mine[n_carry] = m - lo
            n_carry += 1
    pc = work[: n * nm].reshape((n, nm))
    o = n * nm
    nu, gain, inv_s, hv = work[o : o + nm], work[o + nm : o + 2 * nm], work[o + 2 * nm : o + 3 * nm], \
        work[o + 3 * nm : o + 4 * nm]
    bv, cpc, sv, nisv = work[o + 4 * nm : o + 5 * nm], work[o + 5 * nm : o + 6 * nm], \
        work[o + 6 * nm : o + 7 * nm], work[o + 7 * nm : o + 8 * nm]
    pcb = work[o + 8 * nm : o + 8 * nm + nb * n_carry].reshape((nb, n_carry))
    bv[:] = 0.0
    gate2 = gate * gate
    for ch in range(n_ch):
        for q in range(nm):
            row = 0 if shared else q
            hv[q] = health[row, ch]
        if not shared:
            for q in range(nm):
                bv[q] = bias_mask[ch, lo + q] if ch < nb else 0.0
        # the prediction of the reading: c0 + C x + D u (+ b), then the innovation
        nu[:] = c0[ch]
        for e in range(c_count[ch]):
            _axpy(nu, c_val[ch, e], x[c_col[ch, e], lo:hi])
        for e in range(d_count[ch]):
            _axpy(nu, d_val[ch, e], u_eff[d_col[ch, e], lo:hi])
        for q in range(nm):
            row = 0 if shared else q
            nu[q] = z[ch] - hv[q] * nu[q] - offset[row, ch]
        # P c from the rows of P that c picks (P is exactly symmetric: the upper triangle, the only one
        # kept up to date until the end of this call), times h
        for i in range(n):
            dst = pc[i]
            if c_count[ch] == 0:
                dst[:] = 0.0
                continue
            k0 = c_col[ch, 0]
            first_row = P[k0, i, lo:hi] if k0 <= i else P[i, k0, lo:hi]
            c_first = c_val[ch, 0]
            for q in range(nm):
                dst[q] = c_first * first_row[q]
            for e in range(1, c_count[ch]):
                k = c_col[ch, e]
                _axpy(dst, c_val[ch, e], P[k, i, lo:hi] if k <= i else P[i, k, lo:hi])
            for q in range(nm):
                dst[q] *= hv[q]
        # a bias model's augmented row: its bias on this channel (b and K e_c), and the bias part
        for t in range(n_carry):
            q = mine[t]
            m = lo + q
            if bv[q] != 0.0:
                nu[q] -= bias[ch, m]
                for i in range(n):
                    pc[i, q] += cross[i, ch, m]
            for k in range(nb):
                acc = 0.0
                for e in range(c_count[ch]):
                    acc += c_val[ch, e] * cross[c_col[ch, e], k, m]
                pcb[k, t] = hv[q] * acc + (bias_cov[k, ch, m] if bv[q] != 0.0 else 0.0)
        # c P c' (times h), the innovation variance, gain and 1 / s: straight sweeps over the models
        cpc[:] = 0.0
        for e in range(c_count[ch]):
            _axpy(cpc, c_val[ch, e], pc[c_col[ch, e]])
        if shared:
            base = variance[0, ch] * r[ch] + extra[0, ch]
            for q in range(nm):
                sv[q] = base + hv[q] * cpc[q]
        else:
            for q in range(nm):
                sv[q] = variance[q, ch] * r[ch] + extra[q, ch] + hv[q] * cpc[q]
        for t in range(n_carry):
            q = mine[t]
            if bv[q] != 0.0:
                sv[q] += pcb[ch, t]
        _gate(nu, sv, gate2, gain, inv_s, nisv)
        for q in range(max(ll_from - lo, 0), nm):
            loglik[lo + q] += -0.5 * (nisv[q] + math.log(sv[q]) + LOG_2PI)
        # the bias states: b += pcb g, K -= pc pcb' / s, P_b -= pcb pcb' / s (upper triangle mirrored)
        for t in range(n_carry):
            q = mine[t]
            m = lo + q
            if inv_s[q] == 0.0:
                continue
            g, iv = gain[q], inv_s[q]
            for k in range(nb):
                pk = pcb[k, t]
                if pk == 0.0:
                    continue
                bias[k, m] += pk * g
                for i in range(n):
                    cross[i, k, m] -= (pc[i, q] * pk) * iv
                for j in range(k, nb):
                    v = (pk * pcb[j, t]) * iv
                    bias_cov[k, j, m] -= v
                    if j != k:
                        bias_cov[j, k, m] -= v
        for i in range(n):
            dst = x[i, lo:hi]
            src = pc[i]
            for q in range(nm):
                dst[q] += src[q] * gain[q]
        # the upper triangle (P_ij and P_ji take the same product: mirrored at the end, exactly symmetric)
        for i in range(n):
            pci = pc[i]
            dii = P[i, i, lo:hi]
            for q in range(nm):
                dii[q] -= (pci[q] * pci[q]) * inv_s[q]
        _downdate_upper(P, pc, inv_s, lo, hi, cpc, mirror and ch == n_ch - 1)


@jit_ieee
def _gate(nu: A, sv: A, gate2: float, gain: A, inv_s: A, nisv: A) -> None:
    """The validation gate of :func:`scalar_updates` on every model (NIS ``nu^2 / s`` beyond ``gate2``:
    no update, and the likelihood of an innovation at the gate); branch-free, so it vectorises."""
    for q in range(nu.shape[0]):
        v, s = nu[q], sv[q]
        nis = v * v / s
        g = v / s
        iv = 1.0 / s
        gated = nis > gate2
        gain[q] = 0.0 if gated else g
        inv_s[q] = 0.0 if gated else iv
        nisv[q] = gate2 if gated else nis


@jit_contract
def _downdate_upper(P: A, pc: A, inv_s: A, lo: int, hi: int, spare: A, mirror: bool) -> None:
    """``P_ij -= (pc_i pc_j) (1 / s)`` above the diagonal, the product rounded before the difference (as
    when it also served ``P_ji``: its second use, ``spare``, keeps the compiler from fusing the two);
    ``mirror``: then ``P_ji = P_ij`` (the last channel of a sample: P exactly symmetric again)."""
    n = P.shape[0]
    nm = hi - lo
    for i in range(n):
        pci = pc[i]
        for j in range(i + 1, n):
            pcj = pc[j]
            dij = P[i, j, lo:hi]
            for q in range(nm):
                v = (pci[q] * pcj[q]) * inv_s[q]
                dij[q] -= v
                spare[q] = v
            if mirror:
                dji = P[j, i, lo:hi]
                for q in range(nm):
                    dji[q] = dij[q]


# ---------------------------------------------------------------------------- fused steps
# One compiled call per base tick and one per sample: the Python side of the IMM then costs a few
# microseconds of dispatch instead of one per kernel and per numpy temporary (the per-call overhead
# was most of the pipeline's time). They call the kernels above, so the algebra is theirs.


@jit
def predict_step(
    x: A, P: A, Ad: A, Bd: A, Q: A, var_max: A, u_eff: A, u: A,
    act_first: int, act_log_mu: A, act_pi: A, own_health: A, own_held: A, u_held: A, held_var: A, u_last: A,
    log_floor: float, w_self: A, alias: I, own_offset: A, cross: A, carriers: I,
) -> None:
    """One base tick of the coupled IMM: the actuator bank mixes with ``act_pi`` (and its stuck
    models' held positions with it: :func:`mix_fresh`, a stuck actuator starting now holds the
    command of the tick before, ``u_last``); every model's effective input
    (:func:`effective_inputs`); every model predicts, the bias models' cross-covariances with them
    (:func:`predict_models`); ``u_last <- u``."""
    mix_bank(x, P, act_first, act_log_mu, act_pi, log_floor, w_self, alias)
    mix_fresh(u_held, held_var, own_held, w_self, u_last, np.zeros(u.shape[0]))
    effective_inputs(u, act_first, act_log_mu, own_health, own_held, u_held, u_eff, own_offset)
    predict_models(x, P, Ad, Bd, Q, u_eff, var_max, cross, carriers)
    u_last[:] = u


@jit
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


@jit
def update_step(
    x: A, P: A, first: int, stop: int, act_first: int,
    C: A, c0: A, D: A, r: A, z: A, u_eff: A,
    channel_health: A, channel_variance: A, channel_held: A,
    bias: A, bias_cov: A, cross: A, bias_mask: A, carriers: I, bias_prior_var: A, z_prev: A, offset: A,
    extra: A, log_mu: A, act_log_mu: A,
    pi: A, do_mix: bool, learning: bool, log_floor: float, gate: float,
    expected_health: A, expected_variance: A, expected_offset: A, expected_extra: A, loglik: A, w_self: A,
    bias_allowed: bool, alias: I, log_mu_all: A, bank_first: I, listening: A,
) -> None:
    """One sample of the sensor whose bank is models ``first..stop-1`` (see
    :meth:`fdi_monitor.fdi.imm.CoupledImm.update` for the cycle): mix that bank (if ``do_mix``; its
    bias estimates with it, :func:`fdi_monitor.fdi.mixing.mix_fresh_bias`), update it model by model (a
    frozen channel predicts ``z_prev``, a biased one is an augmented filter of state and bias:
    :func:`scalar_updates`), update its probabilities (if ``learning``), write its posterior-expected
    channel health, variance, offset and extra variance, update every other model with them, give the
    actuator bank (models ``act_first..``) its likelihoods (and every other sensor bank ``b`` with
    ``listening[b] = 1``, without mixing: ``bank_first`` holds each bank's first model, the actuator
    bank's last, ``log_mu_all`` every bank's log-probabilities), and keep ``z`` as the next ``z_prev``.
    Without ``bias_allowed`` the bias hypotheses are held at the probability floor (their likelihood is
    taken as nil). A model without a state of its own (``alias[m] != m``: a frozen sensor's or
    channel's, whose twin is the dead sensor's or channel's model) holds a copy of its twin's state
    (:func:`mix` keeps the two slots equal, and every other step treats them alike: they read the same
    channels as their twin with the same health), so its likelihood, taken like any model's, is its
    twin's on the channels it reads and its own frozen one on the others."""
    size = stop - first
    n_ch = channel_health.shape[1]
    if do_mix:
        mix_bank(x, P, first, log_mu, pi, log_floor, w_self, alias)
        mix_fresh_bias(bias, bias_cov, cross, bias_mask, carriers, first, size, w_self, bias_prior_var)
    # a bias hypothesis on the floor is "a bias appearing now": the nominal model's estimate and a new
    # bias from the prior, uncorrelated with the state (left to itself it would keep a bias it learnt
    # from any old transient, the sensor banks' transitions being too rare to refresh it through mixing)
    fresh_below = log_floor + math.log(10.0)
    for m in carriers:
        if first <= m < stop and log_mu[m - first] <= fresh_below:
            fresh_bias(bias, bias_cov, cross, bias_mask, m, bias_prior_var)
            x[:, m] = x[:, first]
            P[:, :, m] = P[:, :, first]
    for i in range(size):
        for c in range(n_ch):
            offset[i, c] = channel_held[i, c] * z_prev[c]
    loglik[:] = 0.0
    # (``extra`` stays zero for the bank's own models: a bias model's uncertainty is in its augmented
    # covariance, not in an added measurement variance)
    c_count, c_col, c_val = _row_nonzeros(C)
    d_count, d_col, d_val = _row_nonzeros(D)
    n_models = x.shape[1]
    work, iwork = _workspace(x.shape[0], n_models, bias.shape[0], carriers.shape[0])
    _scalar_updates(x, P, first, stop, c_count, c_col, c_val, d_count, d_col, d_val, c0, r, z, u_eff, channel_health,
                    offset, channel_variance, extra, False, loglik, gate, bias, bias_cov, cross, bias_mask, carriers, 0,
                    work, iwork, False)
    if not bias_allowed:
        for m in carriers:
            if first <= m < stop:
                loglik[m] = -1e300
    if learning:
        _take_likelihoods(log_mu, loglik, first, log_floor)
    mu_bank = np.empty(size)
    for i in range(size):
        mu_bank[i] = math.exp(log_mu[i])
    for c in range(n_ch):
        h = 0.0
        f = 0.0
        o = 0.0
        e = 0.0
        for i in range(size):
            mu = mu_bank[i]
            beta = bias_mask[c, first + i]
            h += mu * channel_health[i, c]
            f += mu * channel_variance[i, c]
            o += mu * (channel_held[i, c] * z_prev[c] + beta * bias[c, first + i])
            e += mu * beta * bias_cov[c, c, first + i]
        expected_health[0, c] = h
        expected_variance[0, c] = f
        expected_offset[0, c] = o
        expected_extra[0, c] = e
    # every other model, with the bank's expected model (the actuator bank's likelihoods, and the
    # listening sensor banks'; a bias model of another sensor moves its biases through their correlation
    # with its state)
    cross_ll = False
    for b in range(listening.shape[0]):
        if listening[b] != 0.0 and bank_first[b] != first:
            cross_ll = True
    ll_from = 0 if cross_ll else act_first
    for lo, hi in ((0, first), (stop, n_models)):
        _scalar_updates(x, P, lo, hi, c_count, c_col, c_val, d_count, d_col, d_val, c0, r, z, u_eff,
                        expected_health, expected_offset, expected_variance, expected_extra, True, loglik, gate, bias,
                        bias_cov, cross, bias_mask, carriers, ll_from, work, iwork, False)
    if learning:
        _take_likelihoods(act_log_mu, loglik, act_first, log_floor)
        for b in range(listening.shape[0]):
            lo, hi = bank_first[b], bank_first[b + 1]
            if lo != first and listening[b] != 0.0:
                _take_likelihoods(log_mu_all[lo:hi], loglik, lo, log_floor)
    for c in range(n_ch):
        z_prev[c] = z[c]


@jit
def fresh_bias(bias: A, bias_cov: A, cross: A, bias_mask: A, m: int, prior_var: A) -> None:
    """Model ``m``'s biases back to their prior: zero, variance ``prior_var`` on its biased channels,
    uncorrelated with each other and with the state."""
    bias[:, m] = 0.0
    bias_cov[:, :, m] = 0.0
    cross[:, :, m] = 0.0
    for k in range(bias_mask.shape[0]):
        if bias_mask[k, m] != 0.0:
            bias_cov[k, k, m] = prior_var[k]

