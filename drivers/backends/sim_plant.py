"""The simulated rig's plant: the rotor on the film (equation 3) and the servovalve (equation 4), by RK4.

State ``[h m, h' m/s, p_s Pa]``; see :mod:`drivers.backends.sim` for the model and the
step rule.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from drivers.loads import load_at
from model.film_table import film_eval, film_value

#: RK4 substep limit relative to the fastest rate of the linearised plant: 1/rate
#: keeps |lambda dt| <= 1, well inside RK4's stability region (|lambda dt| < 2.78
#: on the real axis, 2.83 on the imaginary axis) and accurate to ~1e-3 per step.
_STABILITY = 1.0
#: Smallest substep, s (a floor so that a pathological state cannot hang a tick).
_MIN_STEP_S = 1e-8
#: Largest gap change of one substep, as a fraction of the gap.
_MOTION = 0.1


@njit(cache=True, inline="always")
def _accel(f_film: float, f_load: float, h: float, v: float, m: float, g: float, h_c: float, k_c: float,
           c_c: float) -> float:
    """Rotor acceleration, m/s^2, from the film force and the load (N) and the contact."""
    f = f_film + f_load
    if h < h_c:
        fcon = k_c * (h_c - h) - c_c * v
        if fcon > 0.0:
            f += fcon
    return (f - m * g) / m


@njit(cache=True)
def advance(state: np.ndarray, t0: float, t1: float, p_target: float, dt_max: float, m: float, g: float,
            t_sv: float, h_c: float, k_c: float, c_c: float, fc: np.ndarray, fpar: np.ndarray, lcode: int,
            lpar: np.ndarray, lt: np.ndarray, lf: np.ndarray, a_off: float = 0.0, f_extra: float = 0.0) -> int:
    """Integrate the plant ``state = [h m, h' m/s, p_s Pa]`` from t0 to t1 (s) in place by RK4.

    The valve's target pressure ``p_target`` (Pa) is held over the interval. ``a_off``
    (m^2) is an area whose force ``a_off * p_s`` is taken off the tabulated film force
    (the central chamber's pi R_in^2 when ``chamber_force`` is off; 0 otherwise);
    ``f_extra`` (N) is a force added to the load over the interval (an injected load
    spike). Returns the number of substeps taken.
    """
    h = state[0]
    v = state[1]
    p = state[2]
    t = t0
    n = 0
    f_load_t = load_at(lcode, lpar, lt, lf, t) + f_extra
    while t1 - t > 1e-13:
        remaining = t1 - t
        # Stage 1 also gives the stiffness of the linearised plant: squeeze damping
        # rate B/m and film natural frequency sqrt(K/m) (+ contact); they set the step.
        f1, f_h, f_v = film_eval(fc, fpar, h, p, v)
        f1 -= a_off * p
        rate = math.sqrt(max(-f_h, 0.0) / m) + max(-f_v, 0.0) / m
        if h < h_c:
            rate += math.sqrt(k_c / m) + c_c / m
        lim = dt_max
        if rate * lim > _STABILITY:
            lim = max(_STABILITY / rate, _MIN_STEP_S)
        # ... and the motion: a substep may move the gap by at most a tenth of itself (a
        # sudden large load would otherwise carry the rotor through the film in one step,
        # before its stiffness could limit the step).
        a1 = _accel(f1, f_load_t, h, v, m, g, h_c, k_c, c_c)
        room = _MOTION * max(h, h_c)
        if abs(v) * lim + 0.5 * abs(a1) * lim * lim > room:
            lim_v = room / abs(v) if v != 0.0 else math.inf
            lim_a = math.sqrt(2.0 * room / abs(a1)) if a1 != 0.0 else math.inf
            lim = max(min(lim, 0.5 * min(lim_v, lim_a)), _MIN_STEP_S)
        k = math.ceil(remaining / lim - 1e-9)
        dt = remaining / max(k, 1)
        hd = 0.5 * dt
        f_load_mid = load_at(lcode, lpar, lt, lf, t + hd) + f_extra
        f_load_end = load_at(lcode, lpar, lt, lf, t + dt) + f_extra
        q1 = (p_target - p) / t_sv
        h2 = h + hd * v
        v2 = v + hd * a1
        p2 = p + hd * q1
        a2 = _accel(film_value(fc, fpar, h2, p2, v2) - a_off * p2, f_load_mid, h2, v2, m, g, h_c, k_c, c_c)
        q2 = (p_target - p2) / t_sv
        h3 = h + hd * v2
        v3 = v + hd * a2
        p3 = p + hd * q2
        a3 = _accel(film_value(fc, fpar, h3, p3, v3) - a_off * p3, f_load_mid, h3, v3, m, g, h_c, k_c, c_c)
        q3 = (p_target - p3) / t_sv
        h4 = h + dt * v3
        v4 = v + dt * a3
        p4 = p + dt * q3
        a4 = _accel(film_value(fc, fpar, h4, p4, v4) - a_off * p4, f_load_end, h4, v4, m, g, h_c, k_c, c_c)
        q4 = (p_target - p4) / t_sv
        h += dt / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
        v += dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        p += dt / 6.0 * (q1 + 2.0 * q2 + 2.0 * q3 + q4)
        t = t1 if k <= 1 else t + dt
        f_load_t = f_load_end
        n += 1
    state[0] = h
    state[1] = v
    state[2] = p
    return n
