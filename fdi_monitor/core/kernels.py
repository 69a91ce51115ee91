"""Compiled inner loops of the batched IMM (numba): predict, scalar measurement updates, mixing.

The IMM's matrices are small (10 states, 1-3 channels, 5-8 models per bank) and numerous (36 models),
so numpy's per-call overhead dominates a vectorised formulation (about 1 ms per 100 Hz tick here).
These kernels run the same algebra as explicit loops over models, in place on the stacked arrays,
compiled once (``cache=True`` keeps the machine code next to this file between runs).

Every kernel is the textbook formula written out; :mod:`fdi_monitor.core.imm` documents the cycle.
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


def _jit(f: F) -> F:
    return cast(F, numba.njit(cache=True, nogil=True)(f))


def _jit_fast(f: F) -> F:
    """Reassociation and contraction allowed (vectorised sums); no assumptions about NaN or inf."""
    return cast(F, numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})(f))


@_jit_fast
def predict(x: A, P: A, Ad: A, Bd: A, Q: A, act_health: A, u: A) -> None:
    """``x_m <- Ad x_m + Bd (a_m * u)``, ``P_m <- Ad P_m Ad' + Q`` (upper triangle mirrored, so
    exactly symmetric) for every model ``m``."""
    n_models, n = x.shape
    n_act = u.shape[0]
    xn = np.empty(n)
    bu = np.empty(n_act)
    T = np.empty((n, n))
    for m in range(n_models):
        for j in range(n_act):
            bu[j] = act_health[m, j] * u[j]
        for i in range(n):
            acc = 0.0
            for k in range(n):
                acc += Ad[i, k] * x[m, k]
            for j in range(n_act):
                acc += Bd[i, j] * bu[j]
            xn[i] = acc
        x[m, :] = xn
        # T = Ad P (row i of T is a combination of rows of P: contiguous inner loop)
        T[:, :] = 0.0
        for i in range(n):
            for k in range(n):
                a = Ad[i, k]
                if a != 0.0:
                    for j in range(n):
                        T[i, j] += a * P[m, k, j]
        # P = T Ad' + Q: element (i, j) is the dot product of rows i of T and j of Ad
        for i in range(n):
            for j in range(i, n):
                acc = 0.0
                for k in range(n):
                    acc += T[i, k] * Ad[j, k]
                v = acc + 0.5 * (Q[i, j] + Q[j, i])
                P[m, i, j] = v
                P[m, j, i] = v


@_jit
def scalar_updates(
    x: A, P: A, lo: int, hi: int, C: A, c0: A, D: A, r: A, z: A, u: A,
    act_health: A, health: A, variance: A, shared: bool, loglik: A, gate: float,
) -> None:
    """Sequential scalar Kalman updates of models ``lo..hi-1`` with every channel of one sample.

    Model ``m`` sees channel ``c`` as ``h (c0_c + C_c x + D_c (a_m * u)) + v``, ``v ~ N(0, f r_c)``,
    with ``(h, f) = (health, variance)[row, c]`` and ``row = 0`` if ``shared`` else ``m - lo``.
    Adds each model's log-likelihood to ``loglik[m]``. ``P - (P c)(P c)' / s`` is exactly symmetric.

    Validation gate: an innovation beyond ``gate`` standard deviations does not update that model's
    state (a gross outlier would otherwise drag it anywhere), and its log-likelihood is that of an
    innovation at the gate, which still rules the model out against one that explains the reading.
    """
    n = x.shape[1]
    n_ch = C.shape[0]
    n_act = u.shape[0]
    pc = np.empty(n)
    for m in range(lo, hi):
        row = 0 if shared else m - lo
        for ch in range(n_ch):
            h = health[row, ch]
            var = variance[row, ch] * r[ch]
            pred = c0[ch]
            for k in range(n):
                pred += C[ch, k] * x[m, k]
            for j in range(n_act):
                pred += D[ch, j] * act_health[m, j] * u[j]
            nu = z[ch] - h * pred
            s = var
            # P c from the rows of P picked by c's nonzero entries (P is exactly symmetric): measurement
            # rows are mostly unit vectors, so this skips most of the products
            pc[:] = 0.0
            for k in range(n):
                c = C[ch, k]
                if c != 0.0:
                    for i in range(n):
                        pc[i] += P[m, k, i] * c
            for i in range(n):
                pc[i] *= h
            cpc = 0.0
            for i in range(n):
                cpc += C[ch, i] * pc[i]
            s += h * cpc
            nis = nu * nu / s
            if nis > gate * gate:
                loglik[m] += -0.5 * (gate * gate + math.log(s) + _LOG_2PI)
                continue
            g = nu / s
            for i in range(n):
                x[m, i] += pc[i] * g
            for i in range(n):
                pi_s = pc[i] / s
                for j in range(i, n):
                    v = P[m, i, j] - pi_s * pc[j]
                    P[m, i, j] = v
                    P[m, j, i] = v
            loglik[m] += -0.5 * (nis + math.log(s) + _LOG_2PI)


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
def mix_bank(x: A, P: A, first: int, log_mu: A, pi: A, log_floor: float) -> None:
    """The IMM interaction step of one bank with transition matrix ``pi``: mixed estimates in place and
    the predicted mode probabilities ``c_j = sum_i pi_ij mu_i`` written back to ``log_mu``."""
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
    log_normalise(log_mu, log_floor)
    mix(x, P, first, w, mu)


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


@_jit_fast
def mix(x: A, P: A, first: int, w: A, mu: A) -> None:
    """IMM interaction for one bank (models ``first..first+len(mu)-1``), in place.

    ``w[i, j] = mu_{i|j}`` are the mixing weights. ``x0_j = sum_i w_ij x_i`` and
    ``P0_j = sum_i w_ij (P_i + (x_i - x0_j)(x_i - x0_j)')`` (Bar-Shalom, Li, Kirubarajan 2001, 11.6.6).
    The upper triangle is accumulated and mirrored, so every ``P0_j`` is exactly symmetric.
    """
    size = mu.shape[0]
    n = x.shape[1]
    x0 = np.zeros((size, n))
    P0 = np.zeros((size, n, n))
    d = np.empty(n)
    for j in range(size):
        for i in range(size):
            wij = w[i, j]
            for k in range(n):
                x0[j, k] += wij * x[first + i, k]
        for i in range(size):
            wij = w[i, j]
            if wij < 1e-300:
                continue
            for k in range(n):
                d[k] = x[first + i, k] - x0[j, k]
            for a in range(n):
                wda = wij * d[a]
                for b in range(a, n):
                    P0[j, a, b] += wij * P[first + i, a, b] + wda * d[b]
    for j in range(size):
        for a in range(n):
            x[first + j, a] = x0[j, a]
            for b in range(a, n):
                P[first + j, a, b] = P0[j, a, b]
                P[first + j, b, a] = P0[j, a, b]


# ---------------------------------------------------------------------------- fused steps
# One compiled call per base tick and one per sample: the Python side of the IMM then costs a few
# microseconds of dispatch instead of one per kernel and per numpy temporary (the per-call overhead
# was most of the pipeline's time). They call the kernels above, so the algebra is theirs.


@_jit
def predict_step(
    x: A, P: A, Ad: A, Bd: A, Q: A, act_health: A, u: A,
    act_first: int, act_log_mu: A, act_pi: A, own_health: A, log_floor: float,
) -> None:
    """One base tick of the coupled IMM: the actuator bank mixes with ``act_pi``, every sensor-bank
    model (``0..act_first-1``) takes the actuator bank's posterior-expected health, then every model
    predicts (:func:`predict`)."""
    mix_bank(x, P, act_first, act_log_mu, act_pi, log_floor)
    size = act_log_mu.shape[0]
    n_act = own_health.shape[1]
    for j in range(n_act):
        a_bar = 0.0
        for i in range(size):
            a_bar += math.exp(act_log_mu[i]) * own_health[i, j]
        for m in range(act_first):
            act_health[m, j] = a_bar
    predict(x, P, Ad, Bd, Q, act_health, u)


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
    C: A, c0: A, D: A, r: A, z: A, u: A, act_health: A,
    channel_health: A, channel_variance: A, log_mu: A, act_log_mu: A,
    pi: A, do_mix: bool, learning: bool, log_floor: float, gate: float,
    expected_health: A, expected_variance: A, loglik: A,
) -> None:
    """One sample of the sensor whose bank is models ``first..stop-1`` (see
    :meth:`fdi_monitor.core.imm.CoupledImm.update` for the cycle): mix that bank (if ``do_mix``),
    update it model by model, update its probabilities (if ``learning``), write its
    posterior-expected channel health and variance, update every other model with them, and give the
    actuator bank (models ``act_first..``) its likelihoods."""
    if do_mix:
        mix_bank(x, P, first, log_mu, pi, log_floor)
    loglik[:] = 0.0
    scalar_updates(x, P, first, stop, C, c0, D, r, z, u, act_health, channel_health, channel_variance,
                   False, loglik, gate)
    size = stop - first
    if learning:
        _take_likelihoods(log_mu, loglik, first, log_floor)
    n_ch = channel_health.shape[1]
    for c in range(n_ch):
        h = 0.0
        f = 0.0
        for i in range(size):
            mu = math.exp(log_mu[i])
            h += mu * channel_health[i, c]
            f += mu * channel_variance[i, c]
        expected_health[0, c] = h
        expected_variance[0, c] = f
    n_models = x.shape[0]
    if first > 0:
        scalar_updates(x, P, 0, first, C, c0, D, r, z, u, act_health, expected_health, expected_variance,
                       True, loglik, gate)
    if stop < n_models:
        scalar_updates(x, P, stop, n_models, C, c0, D, r, z, u, act_health, expected_health, expected_variance,
                       True, loglik, gate)
    if learning:
        _take_likelihoods(act_log_mu, loglik, act_first, log_floor)
