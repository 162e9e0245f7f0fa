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

``xi`` (length ``2 * OBS_MAX``) holds ``[x, x', p, d, u_prev]`` (m, m/s, Pa, N, V) and
scratch; ``x`` is the gap minus the design gap ``P_OBS_H``.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from rigctl.control.layout import OBS_MAX, P_OBS_DELAY, P_OBS_XMAX, P_OBS_G, P_OBS_H, P_OBS_K, P_OBS_KSV, P_OBS_N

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
