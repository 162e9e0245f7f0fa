"""The interlocks' compiled arithmetic: ok / warning / tripped, latched until reset.

Evaluated every tick after the estimate, before the control law (see
:mod:`rigctl.control.safety` for the Python view and docs/safety.md for the model).
A trip latches the state and records its cause, the value and the limit
(``S_CAUSE``, ``S_CAUSE_VALUE``, ``S_CAUSE_LIMIT``) and an ``EV_SAFETY`` event; while
tripped the limiter drives the safe state. Trip causes, in the order they are checked
(the first one found is the one recorded):

* ``OPERATOR`` / ``RECORDING`` / ``OSCILLATION``: asked from outside (``S_EXT_CAUSE``, the
  last by :mod:`rigctl.control.oscillation` with its value and limit in ``S_EXT_VALUE`` and
  ``S_EXT_LIMIT``), at once;
* ``STALL``: this tick started more than ``P_MAX_STALL_S`` later than one period after
  the previous one (the loop stood still: a frozen process, a machine that did not
  schedule it), at once; its value is that time beyond the period. Not after a tick whose
  read failed: that time went to the device's timeout, and ``READ_FAILED`` counts it;
* ``READ_FAILED``: ``P_MAX_FAILED_READS`` failed reads in a row, in every state (armed too:
  a device that does not answer is a fault whether or not anything is driven);
* ``NO_GAP``: no gap estimate (no healthy probe), at once;
* ``FEW_PROBES``: fewer than ``P_MIN_HEALTHY`` healthy probes, at once;
* ``GAP_LOW`` / ``GAP_HIGH``: the gap beyond ``P_MIN_GAP`` / ``P_MAX_GAP``;
* ``PRESSURE_SENSOR``: the pressure transducer NaN, out of range or at a rail (its
  reading then says nothing about over-pressure);
* ``PRESSURE_HIGH``: above ``P_MAX_P``;
* ``TEMPERATURE_SENSOR``, ``TEMPERATURE_HIGH``: the same for the inflow temperature
  (``P_MAX_TEMP``);
* ``PUMP_LOST``: the pump is on and the valve asks for at least twice
  ``P_MIN_P_RUN`` (its target ``K_sv u``), but the measured pressure has stayed below
  ``P_MIN_P_RUN`` for ``P_PUMP_GRACE_S``;
* ``LATE``: ``P_MAX_LATE`` deadlines missed in a row (a tick after k skipped deadlines
  counts k; a tick later than ``P_LATE_THR`` but in its own slot counts 1).

Every limit but the immediate ones must hold for ``P_LIMIT_TICKS`` ticks in a row
(one noisy sample does not trip the rig). Warnings (not latched, bits of ``S_WARN``):
the gap within ``P_WARN_GAP`` of a limit, the pressure above ``P_WARN_P_FRAC`` of its
limit, a probe lost with enough left, a late tick, a limit pending its debounce.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from rigctl.control.estimate_kernel import _event
from rigctl.control.frame import SafetyState, TripCause, WarningFlag
from rigctl.control.layout import (
    EV_SAFETY, P_DT, P_LATE_THR, P_LIMIT_TICKS, P_MAX_FAILED_READS, P_MAX_GAP, P_MAX_LATE, P_MAX_P, P_MAX_STALL_S,
    P_MAX_TEMP, P_MIN_GAP, P_MIN_HEALTHY, P_MIN_P_RUN, P_OBS_KSV, P_PUMP_GRACE_S, P_WARN_GAP,
    P_WARN_P_FRAC, S_CAUSE, S_CAUSE_LIMIT, S_CAUSE_VALUE, S_EXT_CAUSE, S_EXT_LIMIT, S_EXT_VALUE, S_FAILED_READS,
    S_GAP_BAD, S_LATE_COUNT, S_OSC_FALLBACK, S_P_BAD, S_PUMP_ON_T, S_STATE, S_T_BAD, S_WARN,
)

# The kernels' codes, from the enums the frames and the event log name them by (numba reads
# module-level ints as constants).
OK, WARNING, TRIPPED = int(SafetyState.OK), int(SafetyState.WARNING), int(SafetyState.TRIPPED)
NONE, GAP_LOW, GAP_HIGH = int(TripCause.NONE), int(TripCause.GAP_LOW), int(TripCause.GAP_HIGH)
NO_GAP, FEW_PROBES = int(TripCause.NO_GAP), int(TripCause.FEW_PROBES)
PRESSURE_HIGH, PRESSURE_SENSOR = int(TripCause.PRESSURE_HIGH), int(TripCause.PRESSURE_SENSOR)
TEMPERATURE_HIGH, TEMPERATURE_SENSOR = int(TripCause.TEMPERATURE_HIGH), int(TripCause.TEMPERATURE_SENSOR)
READ_FAILED, LATE, PUMP_LOST = int(TripCause.READ_FAILED), int(TripCause.LATE), int(TripCause.PUMP_LOST)
OPERATOR, RECORDING = int(TripCause.OPERATOR), int(TripCause.RECORDING)
OSCILLATION, STALL = int(TripCause.OSCILLATION), int(TripCause.STALL)
W_GAP, W_PRESSURE, W_PROBES = int(WarningFlag.GAP), int(WarningFlag.PRESSURE), int(WarningFlag.PROBES)
W_LATE, W_TEMPERATURE = int(WarningFlag.LATE), int(WarningFlag.TEMPERATURE)


@njit(cache=True, error_model="numpy")
def _count(S: np.ndarray, slot: int, bad: bool) -> float:
    if bad:
        S[slot] += 1.0
    else:
        S[slot] = 0.0
    return S[slot]


@njit(cache=True, error_model="numpy")
def interlocks(P: np.ndarray, S: np.ndarray, t: float, gap: float, n_healthy: float, p: float,
               p_ok: bool, temp: float, temp_ok: bool, lateness: float, missed: float, read_ok: bool,
               pump_on: bool, valve_V: float, ev: np.ndarray, watch: bool = True, elapsed: float = 0.0) -> int:
    """One tick of the interlocks; returns the SafetyState code.

    Args:
        t: tick start, s. gap: gap estimate, m (NaN: none). n_healthy: healthy probes.
        p: measured supply pressure, Pa; p_ok: its raw signal in range and off the rails.
        temp: inflow temperature, degC; temp_ok likewise.
        lateness: tick start minus deadline, s; missed: deadlines skipped before this tick.
        read_ok: this tick's read succeeded. pump_on: the pump output being applied.
        valve_V: the valve voltage being applied, V (for the pump check's target pressure).
        watch: False while nothing is driven (an armed session): only a trip asked from
            outside and the failed reads latch; the limits are not evaluated.
        elapsed: time since the previous tick's start, s (0: none, the first tick).
    """
    thr = P[P_LATE_THR]
    late = missed > 0.0 or (thr > 0.0 and lateness > thr)
    # Deadlines, not ticks: a loop frozen for a second is one late tick but 2000 missed deadlines.
    if late:
        S[S_LATE_COUNT] += missed if missed > 0.0 else 1.0
    else:
        S[S_LATE_COUNT] = 0.0
    n_late = S[S_LATE_COUNT]
    # A read that failed on the previous tick waited for the device's timeout: the time
    # since then is the device's, which the failed reads count, not a loop standing still.
    prev_failed = S[S_FAILED_READS] > 0.0
    n_fail = _count(S, S_FAILED_READS, not read_ok)
    lim_n = P[P_LIMIT_TICKS]
    if read_ok:
        gap_bad = gap == gap and (gap < P[P_MIN_GAP] or gap > P[P_MAX_GAP])
        n_gap = _count(S, S_GAP_BAD, gap_bad)
        p_bad = (not p_ok) or p != p or p > P[P_MAX_P]
        n_p = _count(S, S_P_BAD, p_bad)
        t_bad = (not temp_ok) or temp != temp or temp > P[P_MAX_TEMP]
        n_t = _count(S, S_T_BAD, t_bad)
    else:
        # No reading: the sensor checks wait for the next one; the failed reads are counted.
        n_gap, n_p, n_t = S[S_GAP_BAD], S[S_P_BAD], S[S_T_BAD]
    # Pump lost: the valve asks for pressure the supply does not deliver.
    p_min = P[P_MIN_P_RUN]
    if read_ok and (S[S_PUMP_ON_T] != S[S_PUMP_ON_T] or not pump_on or p_min <= 0.0
                    or P[P_OBS_KSV] * valve_V < 2.0 * p_min or p >= p_min):
        S[S_PUMP_ON_T] = t  # the last time the supply gave what the valve asked for
    pump_lost = read_ok and p_min > 0.0 and t - S[S_PUMP_ON_T] >= P[P_PUMP_GRACE_S]

    old = S[S_STATE]
    if old == TRIPPED:
        return TRIPPED
    if not watch:
        ext = S[S_EXT_CAUSE]
        if ext != NONE:
            S[S_EXT_CAUSE] = NONE
            S[S_STATE] = TRIPPED
            S[S_CAUSE] = ext
            S[S_CAUSE_VALUE] = np.nan
            S[S_CAUSE_LIMIT] = np.nan
            _event(ev, S, EV_SAFETY, old, TRIPPED, ext, np.nan, np.nan)
            return TRIPPED
        if n_fail >= P[P_MAX_FAILED_READS]:
            S[S_STATE] = TRIPPED
            S[S_CAUSE] = READ_FAILED
            S[S_CAUSE_VALUE] = n_fail
            S[S_CAUSE_LIMIT] = P[P_MAX_FAILED_READS]
            S[S_WARN] = 0.0
            _event(ev, S, EV_SAFETY, old, TRIPPED, READ_FAILED, n_fail, P[P_MAX_FAILED_READS])
            return TRIPPED
        return int(old)
    cause = NONE
    value = np.nan
    limit = np.nan
    ext = S[S_EXT_CAUSE]
    stall = P[P_MAX_STALL_S]
    if ext != NONE:
        cause = int(ext)
        value, limit = S[S_EXT_VALUE], S[S_EXT_LIMIT]
        S[S_EXT_CAUSE] = NONE
        S[S_EXT_VALUE] = np.nan
        S[S_EXT_LIMIT] = np.nan
    elif stall > 0.0 and elapsed - P[P_DT] > stall and not prev_failed:
        cause, value, limit = STALL, elapsed - P[P_DT], stall
    elif n_fail >= P[P_MAX_FAILED_READS]:
        cause, value, limit = READ_FAILED, n_fail, P[P_MAX_FAILED_READS]
    elif not read_ok:
        pass  # the sensor checks wait for the next reading
    elif gap != gap:
        cause = NO_GAP
    elif n_healthy < P[P_MIN_HEALTHY]:
        cause, value, limit = FEW_PROBES, n_healthy, P[P_MIN_HEALTHY]
    elif n_gap >= lim_n:
        if gap < P[P_MIN_GAP]:
            cause, value, limit = GAP_LOW, gap, P[P_MIN_GAP]
        else:
            cause, value, limit = GAP_HIGH, gap, P[P_MAX_GAP]
    elif n_p >= lim_n:
        if p_ok and p == p:
            cause, value, limit = PRESSURE_HIGH, p, P[P_MAX_P]
        else:
            cause, value = PRESSURE_SENSOR, p
    elif n_t >= lim_n:
        if temp_ok and temp == temp:
            cause, value, limit = TEMPERATURE_HIGH, temp, P[P_MAX_TEMP]
        else:
            cause, value = TEMPERATURE_SENSOR, temp
    elif pump_lost:
        cause, value, limit = PUMP_LOST, p, p_min
    elif P[P_MAX_LATE] > 0.0 and n_late >= P[P_MAX_LATE]:
        cause, value, limit = LATE, n_late, P[P_MAX_LATE]

    if cause != NONE:
        S[S_STATE] = TRIPPED
        S[S_CAUSE] = cause
        S[S_CAUSE_VALUE] = value
        S[S_CAUSE_LIMIT] = limit
        S[S_WARN] = 0.0
        _event(ev, S, EV_SAFETY, old, TRIPPED, cause, value, limit)
        return TRIPPED

    warn = 0
    margin = P[P_WARN_GAP]
    if gap < P[P_MIN_GAP] + margin or gap > P[P_MAX_GAP] - margin or n_gap > 0.0:
        warn |= W_GAP
    if p > P[P_WARN_P_FRAC] * P[P_MAX_P] or n_p > 0.0:
        warn |= W_PRESSURE
    if n_t > 0.0:
        warn |= W_TEMPERATURE
    if n_healthy < 4.0:
        warn |= W_PROBES
    if late:
        warn |= W_LATE
    state = WARNING if warn else OK
    if state != old:
        _event(ev, S, EV_SAFETY, old, state, NONE, float(warn), 0.0)
    S[S_WARN] = warn
    S[S_STATE] = state
    return state


@njit(cache=True, error_model="numpy")
def clear_trip(S: np.ndarray) -> None:
    """Clear a latched trip; the next tick evaluates every condition afresh."""
    S[S_STATE] = OK
    S[S_CAUSE] = NONE
    S[S_CAUSE_VALUE] = np.nan
    S[S_CAUSE_LIMIT] = np.nan
    S[S_WARN] = 0.0
    S[S_LATE_COUNT] = 0.0
    S[S_GAP_BAD] = 0.0
    S[S_P_BAD] = 0.0
    S[S_T_BAD] = 0.0
    S[S_FAILED_READS] = 0.0
    S[S_EXT_CAUSE] = NONE
    S[S_EXT_VALUE] = np.nan
    S[S_EXT_LIMIT] = np.nan
    S[S_OSC_FALLBACK] = 0.0
