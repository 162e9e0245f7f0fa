"""The PID's compiled arithmetic over the tick's parameter and state arrays.

The law (see :mod:`rigctl.control.pid` for the choices behind it), with the error
scaled by ``P_SCALE`` (1e3: gains per millimetre of gap error)::

    e     = (set_point - gap) * scale
    P     = Kp e
    D     = -Kd LPF(d(gap * scale)/dt)          derivative on measurement, filter tau_d
    I    += Ki e dt                              with anti-windup (conditional or back-calculation)
    u     = clamp(P + I + D, lo, hi)

:func:`pid_terms` computes e, P and D (also while the law is not driving, so the filter
tracks the measurement and the handover is bumpless); :func:`pid_output` integrates and
returns the output. The set-point ramp is the tick's (:func:`ramp`), shared by every law.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from rigctl.control.layout import (
    P_AW, P_KD, P_KI, P_KP, P_SCALE, P_TAU_D, P_TT, S_ALPHA, S_ALPHA_DT, S_DFILT, S_DT, S_E,
    S_HAS_MEAS, S_I, S_MEAS, S_PT,
)


@njit(cache=True, error_model="numpy")
def ramp(sp: float, target: float, rate: float, dt: float) -> float:
    """The set point one step of ``dt`` (s) further towards ``target`` at ``rate`` (units/s; <= 0: jump)."""
    if sp != sp or rate <= 0.0:
        return target
    step = rate * dt
    delta = target - sp
    if delta > step:
        return sp + step
    if delta < -step:
        return sp - step
    return target


@njit(cache=True, error_model="numpy")
def pid_terms(P: np.ndarray, S: np.ndarray, sp: float, meas: float, dt: float) -> None:
    """Error, proportional and derivative terms at set point ``sp`` and measurement ``meas``."""
    scale = P[P_SCALE]
    m = meas * scale
    e = sp * scale - m
    S[S_E] = e
    if S[S_HAS_MEAS] != 0.0:
        raw = (m - S[S_MEAS]) / dt
        tau = P[P_TAU_D]
        if tau > 0.0:
            if dt != S[S_ALPHA_DT]:
                S[S_ALPHA] = 1.0 - math.exp(-dt / tau)
                S[S_ALPHA_DT] = dt
            S[S_DFILT] += S[S_ALPHA] * (raw - S[S_DFILT])
        else:
            S[S_DFILT] = raw
    S[S_MEAS] = m
    S[S_HAS_MEAS] = 1.0
    S[S_PT] = P[P_KP] * e
    S[S_DT] = -P[P_KD] * S[S_DFILT]


@njit(cache=True, error_model="numpy")
def pid_output(P: np.ndarray, S: np.ndarray, dt: float, lo: float, hi: float) -> float:
    """Integrate (with anti-windup) after :func:`pid_terms` and return the clamped output."""
    e = S[S_E]
    p = S[S_PT]
    d = S[S_DT]
    i_old = S[S_I]
    i_new = i_old + P[P_KI] * e * dt
    u_raw = p + i_new + d
    if P[P_AW] == 0.0:
        # Conditional integration: while saturated in the direction the error pushes,
        # integrate at most up to the limit and never further.
        if u_raw > hi and e > 0.0:
            room = hi - p - d
            i_new = i_old if i_old > room else room
        elif u_raw < lo and e < 0.0:
            room = lo - p - d
            i_new = i_old if i_old < room else room
    else:
        # Back-calculation: bleed the integral by the saturation excess.
        u_sat = hi if u_raw > hi else (lo if u_raw < lo else u_raw)
        i_new += (u_sat - u_raw) * dt / P[P_TT]
    # The integral is not clamped on its own: with a large P term that would break
    # bumpless transfer; the scheme above is what bounds it.
    S[S_I] = i_new
    u = p + i_new + d
    if u > hi:
        u = hi
    elif u < lo:
        u = lo
    return u


@njit(cache=True, error_model="numpy")
def pid_take_over(S: np.ndarray, applied: float) -> None:
    """Bumpless start from the voltage being applied: I = applied - P - D of the latest terms."""
    S[S_I] = applied - S[S_PT] - S[S_DT]


@njit(cache=True, error_model="numpy")
def pid_retune(P: np.ndarray, S: np.ndarray, kp: float, ki: float, kd: float) -> None:
    """New gains without a bump: I shifts by the change of P + D at the latest error and derivative."""
    old = P[P_KP] * S[S_E] - P[P_KD] * S[S_DFILT]
    new = kp * S[S_E] - kd * S[S_DFILT]
    P[P_KP] = kp
    P[P_KI] = ki
    P[P_KD] = kd
    S[S_PT] = kp * S[S_E]
    S[S_DT] = -kd * S[S_DFILT]
    S[S_I] += old - new
