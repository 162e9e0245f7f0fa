"""One tick's arithmetic, compiled: calibrate, estimate, interlocks, control law, limit, frame.

:func:`tick` is the one implementation the loop runs on every clock: the Python loop
calls it between ``rig.read`` and ``rig.write`` on the real clock, the compiled batch
loop (:mod:`rigctl.session.sim_batch`) calls it between the simulated rig's compiled read
and write, replay and studies call it the same way. Its arrays (:class:`TickArrays`)
are allocated once; a tick allocates nothing.

Order inside a tick (ARCHITECTURE.md, "One tick"):

1. calibrate: raw volts -> SI by each channel's polynomial; a reading is usable when it
   is a number inside its channel's raw range and, for the gap probes at either end and
   for pressure and temperature at the top, not within ``P_RAIL_V`` of a rail (a
   saturated sensor says only that the value is beyond it);
2. estimate (:mod:`rigctl.control.estimate_kernel`);
3. interlocks (:mod:`rigctl.control.interlocks`);
4. set-point ramp, then the control law of active mode (:mod:`rigctl.control.pid_kernel`,
   :mod:`rigctl.control.observer`), both tracking in every mode so that entering active
   mode is bumpless; passive and manual modes drive their fixed voltages;
5. limit: clamp, slew, and the safe state while tripped or while outputs are held;
6. the valve channel's output calibration (valve voltage -> DAQ volts);
7. the frame row (schema: :mod:`rigctl.control.frame`).
"""
from __future__ import annotations

import math
import numpy as np
from numba import njit

from drivers.base import INPUT_CHANNELS
from rigctl.control import layout as L
from rigctl.control.estimate_kernel import (
    N_OUT, OUT_GAP, OUT_MASK, OUT_N, OUT_RUNOUT, OUT_TILT_X, OUT_TILT_Y, estimate, new_event_buffer,
)
from rigctl.control.frame import FIELD_NAMES, INDEX, Law, Mode
from rigctl.control.interlocks import TRIPPED, interlocks
from rigctl.control.layout import (
    OBS_MAX, P_DT, P_HANDOVER_S, P_LAW, P_MANUAL_V, P_MODE, P_OBS_H, P_OUTPUTS, P_PASSIVE_V, P_PUMP,
    P_RAIL_V, P_RAMP, P_SAFE_PUMP, P_SAFE_V, P_SCALE, P_SLEW, P_SP_TARGET, P_VMAX, P_VMIN, S_CAUSE,
    S_DFILT, S_DT, S_HANDOVER, S_I, S_LAST_PUMP, S_LAST_V, S_OBS_STARTED, S_OBS_Z, S_OFFSET, S_PT, S_SP,
    S_T_PREV, S_TICK, S_WARN,
)
from rigctl.control.observer import (observer_command, observer_correct, observer_integrate, observer_predict,
                                     observer_start)
from rigctl.control.pid_kernel import pid_output, pid_take_over, pid_terms, ramp

N_FIELDS = len(FIELD_NAMES)
_I_P = INPUT_CHANNELS.index("supply_pressure")
_I_T = INPUT_CHANNELS.index("inflow_temperature")
# Frame columns (module-level ints: constants in the compiled code).
F_T = INDEX["t_s"]
F_TICK = INDEX["tick"]
F_PERIOD = INDEX["period_s"]
F_COMPUTE = INDEX["compute_s"]
F_LATE = INDEX["lateness_s"]
F_MISSED = INDEX["missed_ticks"]
F_RAW = INDEX["raw_gap_1_V"]
F_SI = INDEX["gap_1_m"]
F_GAP = INDEX["gap_m"]
F_TILT_X = INDEX["tilt_x_rad"]
F_TILT_Y = INDEX["tilt_y_rad"]
F_RUNOUT = INDEX["runout_m"]
F_OK = INDEX["sensor_ok"]
F_SP = INDEX["set_point_m"]
F_ERR = INDEX["error_m"]
F_P = INDEX["p_term_V"]
F_I = INDEX["i_term_V"]
F_D = INDEX["d_term_V"]
F_RATE = INDEX["gap_rate_m_s"]
F_LOAD = INDEX["load_estimate_N"]
F_VALVE = INDEX["valve_voltage_V"]
F_VALVE_OUT = INDEX["valve_output_V"]
F_PUMP = INDEX["pump_on"]
F_MODE = INDEX["mode"]
F_SAFETY = INDEX["safety"]
F_CAUSE = INDEX["trip_cause"]
F_WARN = INDEX["warnings"]
F_TRUTH = INDEX["true_gap_m"]
N_TRUTH = 5  # true gap, external force, film force, power loss, contact
if (FIELD_NAMES[F_TRUTH:F_TRUTH + N_TRUTH] != ("true_gap_m", "external_force_N", "film_force_N", "power_loss_W",
                                               "contact")
        or FIELD_NAMES[F_RAW:F_RAW + 6] != tuple(f"raw_{c}_V" for c in INPUT_CHANNELS)
        or FIELD_NAMES[F_SI:F_SI + 6] != ("gap_1_m", "gap_2_m", "gap_3_m", "gap_4_m", "supply_pressure_Pa",
                                          "inflow_temperature_C")):
    raise ImportError("rigctl.control.tick writes runs of frame fields by position and is out of step with "
                      "rigctl.control.frame.FIELDS")

_ACTIVE = int(Mode.ACTIVE)
_OBSERVER = int(Law.OBSERVER)
#: A tick this many periods late restarts the observer's estimate from its reading.
_OBS_RESTART_PERIODS = 5.0


#: Most coefficients of a channel's calibration polynomial (degree 7).
MAX_COEFS = 8

# The tick's arrays live in one float64 arena (fewer arguments: each costs ~60 ns per call
# to cross into compiled code). Name, shape; offsets follow in this order.
_ARENA = (
    ("P", (L.N_P,)),
    ("S", (L.N_S,)),
    ("cal", (6, MAX_COEFS)),       # input polynomials, ascending powers, zero padded
    ("lim", (6, 2)),               # raw range (min_V, max_V) per input
    ("vcal", (MAX_COEFS,)),        # valve: DAQ volts -> valve volts, ascending powers
    ("vlim", (2,)),                # DAQ output range of the valve channel, V
    ("pinv", (16, 3, 4)),          # plane fits per health mask
    ("valid", (16,)),
    ("xy", (4, 2)),                # probe positions, m
    ("xi", (2 * OBS_MAX,)),        # observer estimate + scratch
    ("ao", (OBS_MAX, OBS_MAX)),
    ("bo", (OBS_MAX,)),
    ("lo", (OBS_MAX, 2)),
    ("kc", (OBS_MAX,)),
    ("ev", (L.EV_CAPACITY, L.EV_COLS)),
    ("est", (N_OUT,)),
    ("si", (6,)),
    ("ok", (6,)),
    ("terms", (3,)),
)
_OFF = {}
_o = 0
for _name, _shape in _ARENA:
    _OFF[_name] = _o
    _o += int(np.prod(_shape))
ARENA_SIZE = _o
(O_P, O_S, O_CAL, O_LIM, O_VCAL, O_VLIM, O_PINV, O_VALID, O_XY, O_XI, O_AO, O_BO, O_LO, O_KC, O_EV, O_EST,
 O_SI, O_OK, O_TERMS) = (_OFF[n] for n, _ in _ARENA)


class TickArrays:
    """Every array the tick reads and writes: views into one arena, allocated once.

    Attributes are numpy views (``P``, ``S``, ``cal``, ...) that Python code reads and
    writes between ticks; :attr:`arena` is what the compiled code receives.
    """

    def __init__(self) -> None:
        self.arena = np.zeros(ARENA_SIZE)
        for name, shape in _ARENA:
            o = _OFF[name]
            setattr(self, name, self.arena[o:o + int(np.prod(shape))].reshape(shape))
        self.vcal[1] = 1.0
        self.vlim[:] = (-10.0, 10.0)


@njit(cache=True, error_model="numpy")
def _horner(c: np.ndarray, v: float) -> float:
    acc = c[c.size - 1]
    for k in range(c.size - 2, -1, -1):
        acc = acc * v + c[k]
    return acc


@njit(cache=True, error_model="numpy")
def valve_output(vcal: np.ndarray, vlim: np.ndarray, u: float) -> float:
    """DAQ volts that command valve voltage ``u`` (V) through the valve channel's calibration.

    Linear calibrations invert exactly; polynomials (monotonic on ``vlim``) by a
    safeguarded Newton iteration. The result is clamped to the channel's range.
    """
    linear = True
    for k in range(2, vcal.size):
        if vcal[k] != 0.0:
            linear = False
    if linear:
        v = (u - vcal[0]) / vcal[1]
    else:
        a, b = vlim[0], vlim[1]
        fa = _horner(vcal, a) - u
        fb = _horner(vcal, b) - u
        if fa * fb > 0.0:
            v = a if abs(fa) < abs(fb) else b
        else:
            v = 0.5 * (a + b)
            for _ in range(60):
                f = _horner(vcal, v) - u
                if abs(f) <= 1e-12 * (1.0 + abs(u)):
                    break
                if (f < 0.0) == (fa < 0.0):
                    a, fa = v, f
                else:
                    b = v
                d = 0.0
                for k in range(vcal.size - 1, 0, -1):
                    d = d * v + k * vcal[k]
                nv = v - f / d if d != 0.0 else 0.5 * (a + b)
                v = nv if a < nv < b else 0.5 * (a + b)
    if v < vlim[0]:
        v = vlim[0]
    elif v > vlim[1]:
        v = vlim[1]
    return v


@njit(cache=True, error_model="numpy")
def tick(volts: np.ndarray, read_ok: bool, t: float, t_acq: float, lateness: float, missed: float,
         missed_total: float, truth: np.ndarray, arena: np.ndarray, frame: np.ndarray) -> float:
    """One tick; returns the DAQ volts for the valve (the pump output is ``S[S_LAST_PUMP]``).

    Args:
        volts: raw volts of the six inputs (rig.read). read_ok: the read succeeded.
        t: tick start, s (periods and filters). t_acq: acquisition time of ``volts``, s (the frame's).
        lateness: tick start minus its deadline, s.
        missed: deadlines skipped just before this tick; missed_total: so far.
        truth: true gap, external force, film force, power loss, contact (NaN off a simulation).
        arena: :attr:`TickArrays.arena`.
        frame: the frame row to fill (``compute_s`` is left for the caller).
    """
    P = arena[O_P:O_P + L.N_P]
    S = arena[O_S:O_S + L.N_S]
    cal = arena[O_CAL:O_CAL + 6 * MAX_COEFS].reshape((6, MAX_COEFS))
    lim = arena[O_LIM:O_LIM + 12].reshape((6, 2))
    vcal = arena[O_VCAL:O_VCAL + MAX_COEFS]
    vlim = arena[O_VLIM:O_VLIM + 2]
    pinv = arena[O_PINV:O_PINV + 192].reshape((16, 3, 4))
    valid = arena[O_VALID:O_VALID + 16]
    xy = arena[O_XY:O_XY + 8].reshape((4, 2))
    xi = arena[O_XI:O_XI + 2 * OBS_MAX]
    ao = arena[O_AO:O_AO + OBS_MAX * OBS_MAX].reshape((OBS_MAX, OBS_MAX))
    bo = arena[O_BO:O_BO + OBS_MAX]
    lo = arena[O_LO:O_LO + 2 * OBS_MAX].reshape((OBS_MAX, 2))
    kc = arena[O_KC:O_KC + OBS_MAX]
    ev = arena[O_EV:O_EV + L.EV_CAPACITY * L.EV_COLS].reshape((L.EV_CAPACITY, L.EV_COLS))
    est = arena[O_EST:O_EST + N_OUT]
    si = arena[O_SI:O_SI + 6]
    ok = arena[O_OK:O_OK + 6]
    terms = arena[O_TERMS:O_TERMS + 3]
    prev = S[S_T_PREV]
    dt = t - prev if prev == prev else P[P_DT]
    if not dt > 0.0:
        dt = P[P_DT]
    S[S_T_PREV] = t

    # 1. calibrate
    rail = P[P_RAIL_V]
    for i in range(6):
        v = volts[i]
        si[i] = _horner(cal[i], v)
        lo_v = lim[i, 0]
        hi_v = lim[i, 1]
        good = read_ok and v == v and lo_v <= v <= hi_v and v < hi_v - rail
        if i < 4 and v <= lo_v + rail:
            good = False
        ok[i] = 1.0 if good else 0.0

    # 2. estimate (a failed read keeps the last estimate: there is nothing new to estimate from)
    if read_ok:
        estimate(si[:4], ok[:4], P, S, pinv, valid, xy, est, ev)
    gap = est[OUT_GAP]

    # 3. interlocks (on the outputs being applied, from the previous tick)
    state = interlocks(P, S, t, gap, est[OUT_N], si[_I_P], ok[_I_P] != 0.0, si[_I_T], ok[_I_T] != 0.0,
                       lateness, missed, read_ok, S[S_LAST_PUMP] != 0.0, S[S_LAST_V], ev, P[P_OUTPUTS] != 0.0)

    # 4. set point and control law
    sp = ramp(S[S_SP], P[P_SP_TARGET], P[P_RAMP], dt)
    S[S_SP] = sp
    driving = state != TRIPPED and P[P_OUTPUTS] != 0.0
    mode = P[P_MODE]
    # Without a reading the law holds its command (the interlocks count the failed reads).
    active = driving and mode == _ACTIVE and read_ok
    law = P[P_LAW]
    last_v = S[S_LAST_V]
    rate = math.nan
    load = math.nan
    if law == _OBSERVER:
        # The estimate was predicted one period ahead; a late tick (a real clock that
        # missed deadlines) is further on: predict the rest of the way with the command
        # held, and after a long gap start afresh from the reading.
        behind = round(dt / P[P_DT]) - 1.0
        if behind > _OBS_RESTART_PERIODS:
            # ... and take over from the voltage being applied, as on entering active
            # mode: after a stall the law resumes gently instead of slamming the valve.
            S[S_OBS_STARTED] = 0.0
            S[S_HANDOVER] = 1.0
        if S[S_OBS_STARTED] == 0.0:
            observer_start(P, xi, gap, si[_I_P], last_v)
            S[S_OBS_STARTED] = 1.0
        else:
            for _ in range(int(behind)):
                observer_predict(P, xi, ao, bo, last_v, S[S_LAST_PUMP] != 0.0)
        if read_ok:
            observer_correct(P, xi, lo, gap, si[_I_P])
        u_law = observer_command(P, xi, kc, sp - P[P_OBS_H], terms, S[S_OBS_Z])
        rate = xi[1]
        load = xi[3]
        if active:
            if S[S_HANDOVER] != 0.0:
                S[S_OFFSET] = last_v - u_law
                S[S_HANDOVER] = 0.0
            else:
                S[S_OFFSET] *= math.exp(-dt / P[P_HANDOVER_S])
            u = u_law + S[S_OFFSET]
            terms[1] += S[S_OFFSET]
        else:
            u = last_v
    else:
        if gap == gap and read_ok:
            pid_terms(P, S, sp, gap, dt)
        terms[0] = S[S_PT]
        terms[2] = S[S_DT]
        rate = S[S_DFILT] / P[P_SCALE]
        if active:
            if S[S_HANDOVER] != 0.0:
                pid_take_over(S, last_v)
                S[S_HANDOVER] = 0.0
                u = last_v
            else:
                u = pid_output(P, S, dt, P[P_VMIN], P[P_VMAX])
        else:
            u = last_v
        terms[1] = S[S_I]
    if not read_ok and driving:
        u = last_v
    elif not active:
        S[S_HANDOVER] = 1.0
        if mode == 0.0:
            u = P[P_PASSIVE_V]
        elif mode == 1.0:
            u = P[P_MANUAL_V]

    # 5. limit
    if u != u:
        u = last_v
    if u > P[P_VMAX]:
        u = P[P_VMAX]
    elif u < P[P_VMIN]:
        u = P[P_VMIN]
    slew = P[P_SLEW]
    if slew > 0.0 and last_v == last_v:
        step = slew * dt
        if u > last_v + step:
            u = last_v + step
        elif u < last_v - step:
            u = last_v - step
    pump = P[P_PUMP]
    if not driving:
        u = P[P_SAFE_V]
        pump = P[P_SAFE_PUMP]
    S[S_LAST_V] = u
    S[S_LAST_PUMP] = pump
    if law == _OBSERVER:
        # The integral runs while the law drives the valve (held through a failed read),
        # and starts from zero each time it takes over.
        if not driving or mode != _ACTIVE:
            S[S_OBS_Z] = 0.0
        elif active:
            S[S_OBS_Z] = observer_integrate(P, xi, kc, sp - P[P_OBS_H], S[S_OBS_Z], dt, u, P[P_VMIN], P[P_VMAX])
        observer_predict(P, xi, ao, bo, u, pump != 0.0)

    # 6. valve output calibration
    u_daq = valve_output(vcal, vlim, u)

    # 7. frame
    frame[F_T] = t_acq
    frame[F_TICK] = S[S_TICK]
    frame[F_PERIOD] = dt if prev == prev else P[P_DT]
    frame[F_COMPUTE] = math.nan
    frame[F_LATE] = lateness
    frame[F_MISSED] = missed_total
    for i in range(6):
        frame[F_RAW + i] = volts[i]
        frame[F_SI + i] = si[i]
    frame[F_GAP] = gap
    frame[F_TILT_X] = est[OUT_TILT_X]
    frame[F_TILT_Y] = est[OUT_TILT_Y]
    frame[F_RUNOUT] = est[OUT_RUNOUT]
    frame[F_OK] = est[OUT_MASK]
    frame[F_SP] = sp
    frame[F_ERR] = sp - gap
    frame[F_P] = terms[0]
    frame[F_I] = terms[1]
    frame[F_D] = terms[2]
    frame[F_RATE] = rate
    frame[F_LOAD] = load
    frame[F_VALVE] = u
    frame[F_VALVE_OUT] = u_daq
    frame[F_PUMP] = pump
    frame[F_MODE] = mode
    frame[F_SAFETY] = state
    frame[F_CAUSE] = S[S_CAUSE]
    frame[F_WARN] = S[S_WARN]
    for i in range(N_TRUTH):
        frame[F_TRUTH + i] = truth[i]
    S[S_TICK] += 1.0
    return u_daq
