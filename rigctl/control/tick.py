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
3. the oscillation interlock (:mod:`rigctl.control.oscillation`), then the interlocks
   (:mod:`rigctl.control.interlocks`);
4. set-point ramp, then the control law of active mode (:mod:`rigctl.control.pid_kernel`,
   :mod:`rigctl.control.observer`), both tracking in every mode so that entering active
   mode is bumpless; passive and manual modes drive their fixed voltages;
5. limit: clamp, slew, and the safe state while tripped or while outputs are held; an
   excitation (:mod:`rigctl.control.excitation`) is added to the command of every mode
   here, unknown to the law;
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
from rigctl.control.excitation import EXC_LINES, EXC_REALIZATIONS, excitation_at
from rigctl.control.interlocks import TRIPPED, interlocks
from rigctl.control.layout import (
    OBS_MAX, P_DT, P_HANDOVER_S, P_LAW, P_MANUAL_V, P_MODE, P_OBS_COV, P_OBS_H, P_OUTPUTS, P_PASSIVE_V, P_PUMP,
    P_RAIL_V, P_RAMP, P_SAFE_PUMP, P_SAFE_V, P_SCALE, P_SLEW, P_SP_TARGET, P_VMAX, P_VMIN, S_CAUSE,
    S_DFILT, S_DT, S_HANDOVER, S_I, S_LAST_PUMP, S_LAST_V, S_OBS_COV, S_OBS_STARTED, S_OBS_Z, S_OFFSET, S_PT, S_SP,
    S_LOAD_RATE, S_T_PREV, S_T_READ, S_TICK, S_WARN,
)
from rigctl.control.observer import (covariance_predict, covariance_settled, load_trend, observer_command,
                                     observer_correct, observer_correct_cov, observer_integrate, observer_predict,
                                     observer_start)
from rigctl.control.oscillation import oscillation_watch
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
#: Deadlines missed in a row that the observer law still predicts through (2 s at 2 kHz: far
#: beyond the stall trip, safety.max_stall_s); after more it starts afresh from the reading.
_MAX_PREDICTED = 4096.0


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
    ("exc", (EXC_LINES, 2 + EXC_REALIZATIONS)),  # the excitation's lines: frequency, amplitude, phases
    ("pk", (OBS_MAX, OBS_MAX)),    # observer law: its covariance after ticks without a reading
    ("pss", (OBS_MAX, OBS_MAX)),   # ... the steady one
    ("qo", (OBS_MAX, OBS_MAX)),    # ... its process noise
    ("ro", (2,)),                  # ... its measurement noise variances (gap m^2, pressure Pa^2)
    ("ow", (OBS_MAX, OBS_MAX)),    # ... scratch
)
_OFF = {}
_o = 0
for _name, _shape in _ARENA:
    _OFF[_name] = _o
    _o += int(np.prod(_shape))
ARENA_SIZE = _o
(O_P, O_S, O_CAL, O_LIM, O_VCAL, O_VLIM, O_PINV, O_VALID, O_XY, O_XI, O_AO, O_BO, O_LO, O_KC, O_EV, O_EST,
 O_SI, O_OK, O_TERMS, O_EXC, O_PK, O_PSS, O_QO, O_RO, O_OW) = (_OFF[n] for n, _ in _ARENA)
_EXC_COLS = 2 + EXC_REALIZATIONS
_OBS2 = OBS_MAX * OBS_MAX
#: Covariance within this of the steady one (relative to its standard deviations): settled.
_COV_SETTLED = 1e-3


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
def _limit(u: float, last_v: float, P: np.ndarray, dt: float) -> float:
    """The limiter: a NaN command holds the last, then the clamp and the slew limit."""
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
    return u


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
    exc = arena[O_EXC:O_EXC + EXC_LINES * _EXC_COLS].reshape((EXC_LINES, _EXC_COLS))
    pk = arena[O_PK:O_PK + _OBS2].reshape((OBS_MAX, OBS_MAX))
    pss = arena[O_PSS:O_PSS + _OBS2].reshape((OBS_MAX, OBS_MAX))
    qo = arena[O_QO:O_QO + _OBS2].reshape((OBS_MAX, OBS_MAX))
    ro = arena[O_RO:O_RO + 2]
    ow = arena[O_OW:O_OW + _OBS2].reshape((OBS_MAX, OBS_MAX))
    prev = S[S_T_PREV]
    dt = t - prev if prev == prev else P[P_DT]
    if not dt > 0.0:
        dt = P[P_DT]
    S[S_T_PREV] = t
    # What filters a measurement steps by: the time since the last reading (a tick with a
    # failed read, or deadlines missed in between, make it longer than one period).
    t_read = S[S_T_READ]
    dt_read = t - t_read if t_read == t_read and t > t_read else dt
    if read_ok:
        S[S_T_READ] = t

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
        estimate(si[:4], ok[:4], P, S, pinv, valid, xy, est, ev, dt_read)
    gap = est[OUT_GAP]

    # 3. interlocks (on the outputs being applied, from the previous tick); the oscillation
    # watch first, so that a trip it asks for latches on this tick.
    watching = (P[P_OUTPUTS] != 0.0 and P[P_MODE] == _ACTIVE and S[L.S_STATE] != TRIPPED
                and S[L.S_OSC_FALLBACK] == 0.0)
    oscillation_watch(P, S, gap, S[S_LAST_V], watching, dt, ev)
    state = interlocks(P, S, t, gap, est[OUT_N], si[_I_P], ok[_I_P] != 0.0, si[_I_T], ok[_I_T] != 0.0,
                       lateness, missed, read_ok, S[S_LAST_PUMP] != 0.0, S[S_LAST_V], ev, P[P_OUTPUTS] != 0.0,
                       dt if prev == prev else 0.0)

    # 4. set point and control law
    sp = ramp(S[S_SP], P[P_SP_TARGET], P[P_RAMP], dt)
    S[S_SP] = sp
    driving = state != TRIPPED and P[P_OUTPUTS] != 0.0
    # An oscillation with the passive fallback hands the rig to the passive bearing at once
    # (the loop then switches its mode).
    mode = P[P_MODE] if S[L.S_OSC_FALLBACK] == 0.0 else 0.0
    # Without a reading the law goes on from its prediction (the interlocks count the failed reads).
    active = driving and mode == _ACTIVE
    law = P[P_LAW]
    last_v = S[S_LAST_V]
    rate = math.nan
    load = math.nan
    u = last_v
    if law == _OBSERVER:
        # The estimate was predicted one slot ahead at the end of the last tick. Deadlines
        # missed since (the loop stood still) held its command: predict through them with
        # it. A tick without a reading is a prediction alone, and the law commands from it.
        if S[S_OBS_STARTED] != 0.0 and missed > _MAX_PREDICTED:
            # ... but after a gap longer than any ride-through, start afresh from the reading
            # and take over from the voltage being applied, as on entering active mode.
            S[S_OBS_STARTED] = 0.0
            S[S_HANDOVER] = 1.0
        if S[S_OBS_STARTED] == 0.0:
            if read_ok:
                observer_start(P, xi, gap, si[_I_P], last_v)
                S[S_OBS_STARTED] = 1.0
                S[S_OBS_COV] = 0.0
                S[S_OBS_Z] = 0.0
        else:
            # Ticks without a reading: carry the covariance through them (from the steady
            # one, where it had settled), so that the next reading is weighed by it.
            cov = S[S_OBS_COV] != 0.0
            if P[P_OBS_COV] != 0.0 and not cov and (missed > 0.0 or not read_ok):
                pk[:, :] = pss
                cov = True
            pump_held = S[S_LAST_PUMP] != 0.0
            trend = S[S_LOAD_RATE] * P[P_DT]
            for _ in range(int(missed)):
                observer_predict(P, xi, ao, bo, last_v, pump_held)
                xi[3] += trend
                if cov:
                    covariance_predict(P, pk, ao, qo, ow)
            if read_ok:
                if cov:
                    observer_correct_cov(P, xi, pk, ro, gap, si[_I_P], ow)
                else:
                    observer_correct(P, xi, lo, gap, si[_I_P])
                load_trend(P, S, xi[3], dt_read)
            S[S_OBS_COV] = 1.0 if cov else 0.0
        started = S[S_OBS_STARTED] != 0.0
        if started:
            u_law = observer_command(P, xi, kc, sp - P[P_OBS_H], terms, S[S_OBS_Z])
            rate = xi[1]
            load = xi[3]
        else:
            terms[0] = terms[1] = terms[2] = math.nan
        if active and started:
            if S[S_HANDOVER] != 0.0:
                S[S_OFFSET] = last_v - u_law
                S[S_HANDOVER] = 0.0
            else:
                S[S_OFFSET] *= math.exp(-dt / P[P_HANDOVER_S])
            u = u_law + S[S_OFFSET]
            terms[1] += S[S_OFFSET]
    else:
        if gap == gap and read_ok:
            pid_terms(P, S, sp, gap, dt_read)
        terms[0] = S[S_PT]
        terms[2] = S[S_DT]
        rate = S[S_DFILT] / P[P_SCALE]
        # Without a reading the PID holds its command (it has no model to predict with).
        if active and read_ok:
            if S[S_HANDOVER] != 0.0:
                pid_take_over(S, last_v)
                S[S_HANDOVER] = 0.0
            else:
                u = pid_output(P, S, dt_read, P[P_VMIN], P[P_VMAX])
        terms[1] = S[S_I]
    if not active and (read_ok or not driving):
        S[S_HANDOVER] = 1.0
        if mode == 0.0:
            u = P[P_PASSIVE_V]
        elif mode == 1.0:
            u = P[P_MANUAL_V]

    # 5. limit. An excitation (identification, a sensitivity measurement) rides on every
    # mode's command between the law and the valve: the law does not know it (its estimate
    # is predicted with its own command as limited), so that the command's response to it
    # is the loop's sensitivity at the valve input, as ISO 14839-3 measures it.
    u_own = _limit(u, last_v, P, dt)
    if driving and P[L.P_EXC_N] != 0.0:
        u = _limit(u + excitation_at(P, exc, t_acq), last_v, P, dt)
    else:
        u = u_own
    pump = P[P_PUMP]
    if not driving:
        u = P[P_SAFE_V]
        u_own = u
        pump = P[P_SAFE_PUMP]
    S[S_LAST_V] = u
    S[S_LAST_PUMP] = pump
    if law == _OBSERVER and S[S_OBS_STARTED] != 0.0:
        # The integral runs while the law drives the valve (through ticks without a reading
        # too: the law commands from its prediction), over the time since the last tick, and
        # starts from zero each time it takes over.
        if not driving or mode != _ACTIVE:
            S[S_OBS_Z] = 0.0
        elif active:
            S[S_OBS_Z] = observer_integrate(P, xi, kc, sp - P[P_OBS_H], S[S_OBS_Z], dt, u_own, P[P_VMIN],
                                            P[P_VMAX])
        observer_predict(P, xi, ao, bo, u_own, pump != 0.0)
        if not read_ok:
            xi[3] += S[S_LOAD_RATE] * P[P_DT]  # a tick without a reading: the load goes on as it went
        if S[S_OBS_COV] != 0.0:
            covariance_predict(P, pk, ao, qo, ow)
            if covariance_settled(P, pk, pss, _COV_SETTLED):
                S[S_OBS_COV] = 0.0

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
