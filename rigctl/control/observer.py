"""The observer law's compiled arithmetic (design: :mod:`rigctl.control.observer_design`).

Each tick, in active mode or not (so a switch into active mode finds a settled estimate):

1. :func:`observer_correct` — the Kalman correction with the measured gap error and
   supply pressure (the gap part is skipped when the gap estimate is NaN);
2. :func:`observer_command` — the command for the set point ``x_t``: the feedforward
   ``u_ss`` that holds it against the estimated load, minus the state feedback on the
   deviation from that steady state and the integral of the gap error (``S_OBS_Z``,
   advanced by :func:`observer_integrate`); the frame's terms split it into gap feedback,
   rate feedback and the rest;
3. :func:`observer_predict` — the estimate one tick ahead with the command actually
   applied (0 into the valve model when the pump is off).

After ticks without a reading the tick carries the filter's covariance
(:func:`covariance_predict`) and corrects with its gain (:func:`observer_correct_cov`)
until it has settled back to the steady one (:func:`covariance_settled`); through those
ticks the load goes on at the rate it had (:func:`load_trend`).

``xi`` (length ``2 * OBS_MAX``) holds ``[x, x', p, d, u_prev]`` (m, m/s, Pa, N, V) and
scratch; ``x`` is the gap minus the design gap ``P_OBS_H``.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from rigctl.control.layout import (OBS_MAX, P_OBS_DELAY, P_OBS_G, P_OBS_H, P_OBS_K, P_OBS_KSV, P_OBS_N, P_OBS_TREND_S,
                                   P_OBS_XMAX, S_LOAD_PREV, S_LOAD_RATE)

#: The integral's gain in ``kc`` (rigctl.control.observer_design.K_INTEGRAL).
_KZ = OBS_MAX - 1


@njit(cache=True, error_model="numpy")
def observer_start(P: np.ndarray, xi: np.ndarray, gap: float, p: float, u_last: float) -> None:
    """A static estimate from one reading: at rest, the load balances the film's linear force."""
    x = gap - P[P_OBS_H] if gap == gap else 0.0
    xi[:] = 0.0
    xi[0] = x
    xi[2] = p
    xi[3] = P[P_OBS_K] * x - P[P_OBS_G] * p
    if P[P_OBS_DELAY] != 0.0:
        xi[4] = u_last


@njit(cache=True, error_model="numpy")
def observer_correct(P: np.ndarray, xi: np.ndarray, lk: np.ndarray, gap: float, p: float) -> None:
    """Kalman correction with the gap (m; NaN: pressure only) and the supply pressure (Pa)."""
    n = int(P[P_OBS_N])
    ex = gap - P[P_OBS_H] - xi[0] if gap == gap else 0.0
    ep = p - xi[2] if p == p else 0.0
    for i in range(n):
        xi[i] += lk[i, 0] * ex + lk[i, 1] * ep


@njit(cache=True, error_model="numpy")
def _gap_error(P: np.ndarray, xi: np.ndarray, x_t: float) -> float:
    """The estimated gap's error from ``x_t`` (m), saturated at ``P_OBS_XMAX``."""
    e = xi[0] - x_t
    xmax = P[P_OBS_XMAX]
    if e > xmax:
        e = xmax
    elif e < -xmax:
        e = -xmax
    return e


@njit(cache=True, error_model="numpy")
def observer_command(P: np.ndarray, xi: np.ndarray, kc: np.ndarray, x_t: float, terms: np.ndarray,
                     z: float = 0.0) -> float:
    """Command (V) holding the gap error ``x_t`` (set point minus design gap, m); ``z`` is the
    integral of the gap error (m s).

    ``terms`` receives (gap feedback, offset term, rate feedback) in V; they sum to the command
    (the integral's share is in the offset term).
    """
    g = P[P_OBS_G]
    p_ss = (P[P_OBS_K] * x_t - xi[3]) / g
    u_ss = p_ss / P[P_OBS_KSV]
    # Beyond P_OBS_XMAX the gap feedback saturates: a gap far off (a late tick, a start
    # from rest) is brought back at a bounded push instead of the linear law's full one.
    fb_x = -kc[0] * _gap_error(P, xi, x_t)
    fb_v = -kc[1] * xi[1]
    rest = u_ss - kc[2] * (xi[2] - p_ss) - kc[_KZ] * z
    if P[P_OBS_DELAY] != 0.0:
        rest -= kc[3] * (xi[4] - u_ss)
    terms[0] = fb_x
    terms[1] = rest
    terms[2] = fb_v
    return fb_x + rest + fb_v


@njit(cache=True, error_model="numpy")
def observer_integrate(P: np.ndarray, xi: np.ndarray, kc: np.ndarray, x_t: float, z: float, dt: float,
                       u: float, u_min: float, u_max: float) -> float:
    """The integral of the gap error ``z`` (m s) after one tick of ``dt`` (s) under the applied
    command ``u`` (V): held while ``u`` is at a limit the integral would push it further into."""
    if kc[_KZ] == 0.0:
        return 0.0
    e = _gap_error(P, xi, x_t)
    push = -kc[_KZ] * e  # the integral's push on the command: up when the gap is short
    if (push > 0.0 and u >= u_max) or (push < 0.0 and u <= u_min):
        return z
    return z + e * dt


@njit(cache=True, error_model="numpy")
def observer_predict(P: np.ndarray, xi: np.ndarray, ao: np.ndarray, bo: np.ndarray, u_applied: float,
                     pump_on: bool) -> None:
    """The estimate one tick ahead with the applied command (V)."""
    n = int(P[P_OBS_N])
    u = u_applied if pump_on else 0.0
    # xi's second half is scratch, so the product needs no temporary array.
    for i in range(n):
        acc = bo[i] * u
        for j in range(n):
            acc += ao[i, j] * xi[j]
        xi[OBS_MAX + i] = acc
    for i in range(n):
        xi[i] = xi[OBS_MAX + i]


# ----------------------------------------------------------------- after ticks without a reading
# The steady gain weighs a reading as if the last one came a period ago. After ticks without
# one (failed reads, deadlines the loop missed) the estimate is less certain than that, in a
# way its covariance says: carried through those ticks, the covariance gives the gain that
# weighs the next readings rightly (gap and rate and load corrected in the right proportions
# at once), and then settles back to the steady one, where the steady gain takes over again.

@njit(cache=True, error_model="numpy")
def covariance_predict(P: np.ndarray, pk: np.ndarray, ao: np.ndarray, qo: np.ndarray, work: np.ndarray) -> None:
    """The covariance ``pk`` one tick ahead: ``A pk A' + Q`` (``work``: OBS_MAX x OBS_MAX scratch)."""
    n = int(P[P_OBS_N])
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += ao[i, k] * pk[k, j]
            work[i, j] = acc
    for i in range(n):
        for j in range(i, n):
            acc = qo[i, j]
            for k in range(n):
                acc += work[i, k] * ao[j, k]
            pk[i, j] = acc
            pk[j, i] = acc


@njit(cache=True, error_model="numpy")
def observer_correct_cov(P: np.ndarray, xi: np.ndarray, pk: np.ndarray, ro: np.ndarray, gap: float, p: float,
                         work: np.ndarray) -> None:
    """Kalman correction with the gain of the covariance ``pk`` (prior in, posterior out):
    the gap (m; NaN: not measured) and the supply pressure (Pa; NaN: not measured)."""
    n = int(P[P_OBS_N])
    has_g = gap == gap
    has_p = p == p
    if not (has_g or has_p):
        return
    ex = gap - P[P_OBS_H] - xi[0] if has_g else 0.0
    ep = p - xi[2] if has_p else 0.0
    # Innovation covariance C pk C' + R over the measured rows (gap: state 0, pressure: 2).
    s00 = pk[0, 0] + ro[0]
    s11 = pk[2, 2] + ro[1]
    s01 = pk[0, 2]
    if has_g and has_p:
        det = s00 * s11 - s01 * s01
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
    elif has_g:
        i00, i01, i11 = 1.0 / s00, 0.0, 0.0
    else:
        i00, i01, i11 = 0.0, 0.0, 1.0 / s11
    for i in range(n):
        work[i, 2] = pk[i, 0]  # the columns of pk C' (pk is symmetric: its rows 0 and 2 too)
        work[i, 3] = pk[i, 2]
    for i in range(n):
        k0 = work[i, 2] * i00 + work[i, 3] * i01
        k1 = work[i, 2] * i01 + work[i, 3] * i11
        xi[i] += k0 * ex + k1 * ep
        work[i, 0] = k0
        work[i, 1] = k1
    for i in range(n):
        for j in range(i, n):
            v = pk[i, j] - work[i, 0] * work[j, 2] - work[i, 1] * work[j, 3]
            pk[i, j] = v
            pk[j, i] = v


@njit(cache=True, error_model="numpy")
def covariance_settled(P: np.ndarray, pk: np.ndarray, pss: np.ndarray, tol: float) -> bool:
    """Whether ``pk`` is within ``tol`` of the steady covariance ``pss``, element by element
    relative to the steady standard deviations (the units of the states differ)."""
    n = int(P[P_OBS_N])
    for i in range(n):
        for j in range(n):
            scale = np.sqrt(pss[i, i] * pss[j, j])
            if abs(pk[i, j] - pss[i, j]) > tol * scale:
                return False
    return True


@njit(cache=True, error_model="numpy")
def load_trend(P: np.ndarray, S: np.ndarray, load: float, dt: float) -> None:
    """Follow the rate of the load estimate (N/s), low-passed over ``P_OBS_TREND_S``, from a
    corrected estimate ``load`` (N) ``dt`` (s) after the previous one. Through ticks without a
    reading the load is carried on at that rate: the model's load is a random walk, which
    predicts it constant, but the rig's load is smooth and over a few milliseconds goes on
    as it went (docs/control.md, "Riding through missed slots"). ``P_OBS_TREND_S`` <= 0: off."""
    tau = P[P_OBS_TREND_S]
    prev = S[S_LOAD_PREV]
    if tau > 0.0 and prev == prev and dt > 0.0:
        S[S_LOAD_RATE] += (1.0 - np.exp(-dt / tau)) * ((load - prev) / dt - S[S_LOAD_RATE])
    S[S_LOAD_PREV] = load
