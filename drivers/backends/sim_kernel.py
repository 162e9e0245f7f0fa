"""The simulated rig's hot path, compiled: one call advances the plant and samples every sensor.

:func:`plant_read` integrates the plant to a time (RK4, :func:`drivers.backends.sim_plant.advance`),
applies the injected faults, draws the sensor noise, turns SI readings into the volts a
real rig's channels would carry (the inverse of each channel's calibration) and
quantises them like the ADC; it also writes the truth (true gap, load, film force,
power loss, contact). :func:`plant_write` holds a command until the next read.
:class:`drivers.backends.sim.SimRig` calls both from Python on the real clock; the
compiled batch loop (:mod:`rigctl.session.sim_batch`) calls them directly, so both clocks run
the same arithmetic and, for one seed, the same noise.

Every array the two functions use travels in one tuple, ``(arena, force_coef, power_coef,
rng)`` (:func:`pack`): the small arrays of :data:`DATA` are views into the one float
arena, at offsets its parameters hold, because each array crossing from Python into
compiled code costs some 35 ns (the fifteen arrays of the tuple they once were, half a
microsecond of every read).

Noise: xoshiro256** (Blackman and Vigna) seeded by splitmix64 from the configuration's
seed, normal deviates by the polar Box-Muller method; deterministic for a seed, and the
same draws in the same order on either clock.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from drivers.backends.sim_plant import advance
from drivers.loads import load_at
from model.film_table import film_value

# --- plant state (ps) -------------------------------------------------------------
H, V, PS = 0, 1, 2         # gap m, gap rate m/s, supply pressure Pa (advance's state)
T = 3                      # plant time since open, s
VALVE = 4                  # valve voltage held, V
PUMP = 5                   # pump output held (1/0)
SUBSTEPS = 6               # RK4 substeps of the last advance
SPARE = 7                  # the second normal deviate of the last Box-Muller pair
HAS_SPARE = 8
SI = 9                     # 6 slots: this read's SI readings (scratch: a read allocates nothing)
# The valve's dead time: commands on their way to the valve, a ring of (plant time it
# acts from s, voltage V) pairs.
Q_HEAD = 15                # ring index of the oldest command in flight
Q_COUNT = 16               # commands in flight
Q_RING = 17                # 2 * Q_MAX slots
#: Most commands in flight (a dead time of 10 ms at a 20 kHz loop is 200); a fuller ring
#: hands its oldest command to the valve early.
Q_MAX = 256
LAST_CMD = Q_RING + 2 * Q_MAX  # plant time of the host's last command or safe state, s (NaN: none yet,
                               # or the watchdog drove the safe state since; a command arms the watchdog)
WATCHDOG_TRIPS = LAST_CMD + 1  # times the device's watchdog drove the safe outputs
N_PS = LAST_CMD + 2

# --- parameters (pp) -----------------------------------------------------------------
(MASS, GRAVITY, T_SV, K_SV, DT_MAX, H_C, K_C, C_C, A_OFF, OMEGA, RADIUS, TAN_TX, TAN_TY, RUNOUT,
 RUNOUT_PHASE, GAP_NOISE, P_NOISE, T_SUPPLY, T_NOISE, LEVELS, VMIN, VMAX, SAFE_V, SAFE_PUMP, LOAD_CODE,
 T0,
 DEAD_TIME,                 # the valve's dead time, s ([sim.truth]; 0: a command acts at once)
 TRUE_OFFSET, _O2, _O3, _O4,  # static offsets of the four gap probes, m ([sim.truth])
 # where the arena's arrays start (pack): each ends where the next starts
 O_PHI, O_FPAR, O_PPAR, O_LPAR, O_LT, O_LF, O_CAL, O_LIM, O_VCAL, O_FAULTS, O_END,
 WATCHDOG_S,   # the device's watchdog: no command for this long drives the safe outputs, s (<= 0: none)
 N_PP) = range(44)

# --- faults: one row each (kind, channel, start s, end s, a, b, held, -) ---------------
F_KIND, F_CHANNEL, F_START, F_END, F_A, F_B, F_HELD, N_FCOLS = 0, 1, 2, 3, 4, 5, 6, 8
MAX_FAULTS = 32
# kinds (drivers.backends.sim_faults.FAULT_KINDS names them)
(NO_FAULT, PROBE_FAIL, PROBE_STUCK, PROBE_DRIFT, PROBE_NOISE, PROBE_OFFSET, PROBE_DEAD, VALVE_STUCK,
 PUMP_STOP, LOAD_SPIKE, READ_TIMEOUT) = range(11)

#: The plant's arrays, in the order :func:`unpack` gives them.
DATA = ("ps", "pp", "phi", "force_coef", "force_par", "power_coef", "power_par", "load_par", "load_t",
        "load_f", "cal", "lim", "valve_cal", "faults", "rng")
#: The arena's arrays (all but the table's coefficients and the noise state), in their order there.
_PACKED = ("ps", "pp", "phi", "force_par", "power_par", "load_par", "load_t", "load_f", "cal", "lim", "valve_cal",
           "faults")


def pack(arrays: dict[str, np.ndarray]) -> tuple[tuple, dict[str, np.ndarray]]:
    """The compiled plant's data from its arrays (by the names of :data:`DATA`), and views
    into its arena of the packed ones, shaped as given (what the rig reads and writes
    between calls). ``pp``'s offset slots are filled in."""
    sizes = [np.asarray(arrays[n]).size for n in _PACKED]
    arena = np.zeros(sum(sizes))
    views, o = {}, 0
    for name, n in zip(_PACKED, sizes):
        a = np.asarray(arrays[name], dtype=float)
        v = arena[o:o + n].reshape(a.shape)
        v[...] = a
        views[name] = v
        o += n
    pp = views["pp"]
    if pp.size != N_PP or views["ps"].size != N_PS or views["faults"].shape != (MAX_FAULTS, N_FCOLS):
        raise ValueError("sim_kernel.pack: ps, pp or faults of the wrong size")
    o = N_PS + N_PP
    for slot, name in zip(range(O_PHI, O_END + 1), _PACKED[2:] + ("end",)):
        pp[slot] = o
        o += views[name].size if name != "end" else 0
    data = (arena, np.ascontiguousarray(arrays["force_coef"], dtype=float),
            np.ascontiguousarray(arrays["power_coef"], dtype=float), arrays["rng"])
    return data, views


@njit(cache=True)
def unpack(data: tuple) -> tuple:
    """The plant's arrays (:data:`DATA` order) as views into the data's arena."""
    arena, fc, pc, rng = data
    ps = arena[:N_PS]
    pp = arena[N_PS:N_PS + N_PP]
    o_cal = int(pp[O_CAL])
    o_lim = int(pp[O_LIM])
    o_faults = int(pp[O_FAULTS])
    cal = arena[o_cal:o_lim].reshape((6, (o_lim - o_cal) // 6))
    lim = arena[o_lim:o_lim + 12].reshape((6, 2))
    faults = arena[o_faults:o_faults + MAX_FAULTS * N_FCOLS].reshape((MAX_FAULTS, N_FCOLS))
    return (ps, pp, arena[int(pp[O_PHI]):int(pp[O_FPAR])], fc, arena[int(pp[O_FPAR]):int(pp[O_PPAR])], pc,
            arena[int(pp[O_PPAR]):int(pp[O_LPAR])], arena[int(pp[O_LPAR]):int(pp[O_LT])],
            arena[int(pp[O_LT]):int(pp[O_LF])], arena[int(pp[O_LF]):o_cal], cal, lim,
            arena[int(pp[O_VCAL]):o_faults], faults, rng)


@njit(cache=True, inline="always")
def _rotl(x: np.uint64, k: int) -> np.uint64:
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit(cache=True)
def next_u64(s: np.ndarray) -> np.uint64:
    """xoshiro256** on the state ``s`` (4 uint64)."""
    result = _rotl(s[1] * np.uint64(5), 7) * np.uint64(9)
    t = s[1] << np.uint64(17)
    s[2] ^= s[0]
    s[3] ^= s[1]
    s[1] ^= s[2]
    s[0] ^= s[3]
    s[2] ^= t
    s[3] = _rotl(s[3], 45)
    return result


@njit(cache=True)
def uniform(s: np.ndarray) -> float:
    """A uniform deviate in [0, 1) with 53 random bits."""
    return float(next_u64(s) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def normal(ps: np.ndarray, s: np.ndarray) -> float:
    """A standard normal deviate (polar Box-Muller; the pair's second is kept in ``ps``)."""
    if ps[HAS_SPARE] != 0.0:
        ps[HAS_SPARE] = 0.0
        return ps[SPARE]
    while True:
        u = 2.0 * uniform(s) - 1.0
        v = 2.0 * uniform(s) - 1.0
        q = u * u + v * v
        if 0.0 < q < 1.0:
            f = math.sqrt(-2.0 * math.log(q) / q)
            ps[SPARE] = v * f
            ps[HAS_SPARE] = 1.0
            return u * f


def seed_state(seed: int) -> np.ndarray:
    """xoshiro256** state from a seed by splitmix64 (never all zero)."""
    out = np.zeros(4, dtype=np.uint64)
    x = int(seed) & 0xFFFFFFFFFFFFFFFF
    mask = 0xFFFFFFFFFFFFFFFF
    for i in range(4):
        x = (x + 0x9E3779B97F4A7C15) & mask
        z = x
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
        out[i] = z ^ (z >> 31)
    return out


@njit(cache=True, inline="always")
def _horner(c: np.ndarray, v: float) -> float:
    acc = c[c.size - 1]
    for k in range(c.size - 2, -1, -1):
        acc = acc * v + c[k]
    return acc


@njit(cache=True)
def _to_volts(c: np.ndarray, lo: float, hi: float, si: float) -> float:
    """Raw volts whose calibration ``c`` (ascending powers) gives ``si``: exact for a line,
    bisection-safeguarded Newton on ``[lo, hi]`` for a polynomial, linear beyond it."""
    linear = True
    for k in range(2, c.size):
        if c[k] != 0.0:
            linear = False
    if linear:
        return (si - c[0]) / c[1]
    f_lo = _horner(c, lo)
    f_hi = _horner(c, hi)
    up = f_hi > f_lo
    if (si < f_lo) == up and si != f_lo:
        d = 0.0
        for k in range(c.size - 1, 0, -1):
            d = d * lo + k * c[k]
        return lo + (si - f_lo) / d
    if (si > f_hi) == up and si != f_hi:
        d = 0.0
        for k in range(c.size - 1, 0, -1):
            d = d * hi + k * c[k]
        return hi + (si - f_hi) / d
    a, b = lo, hi
    v = lo + (si - f_lo) / (f_hi - f_lo) * (hi - lo)
    for _ in range(60):
        f = _horner(c, v) - si
        if abs(f) <= 1e-13 * abs(f_hi - f_lo):
            break
        if (f < 0.0) == up:
            a = v
        else:
            b = v
        d = 0.0
        for k in range(c.size - 1, 0, -1):
            d = d * v + k * c[k]
        nv = v - f / d if d != 0.0 else 0.5 * (a + b)
        v = nv if a < nv < b else 0.5 * (a + b)
    return v


@njit(cache=True, inline="always")
def _active(faults: np.ndarray, i: int, t: float) -> bool:
    return faults[i, F_KIND] != NO_FAULT and faults[i, F_START] <= t < faults[i, F_END]


@njit(cache=True)
def fault_active(faults: np.ndarray, kind: int, t: float) -> int:
    """The row of the first active fault of ``kind`` at plant time ``t`` (s), or -1."""
    for i in range(faults.shape[0]):
        if faults[i, F_KIND] == kind and _active(faults, i, t):
            return i
    return -1


@njit(cache=True)
def plant_read(data: tuple, t_clock: float, volts: np.ndarray, truth: np.ndarray) -> bool:
    """Advance the plant to the clock time ``t_clock`` (s) and sample every input channel.

    Writes the raw volts (6) and the truth (true gap m, external force N, film force N,
    power loss W, contact 1/0). Returns False when an injected read timeout is active
    (``volts`` then holds the last reading; the caller treats the read as failed).
    """
    return plant_read_arrays(unpack(data), t_clock, volts, truth)


@njit(cache=True)
def _spike_force(faults: np.ndarray, t: float) -> float:
    """The extra axial force of a load spike active at plant time ``t``, N (0 without one)."""
    spike = fault_active(faults, LOAD_SPIKE, t)
    return faults[spike, F_A] if spike >= 0 else 0.0


@njit(cache=True)
def _advance_segment(arrays: tuple, t0: float, t1: float, extra: float) -> float:
    """Integrate from plant time ``t0`` to ``t1`` (s) under the valve voltage the plant holds;
    returns the RK4 substeps taken."""
    ps, pp, phi, fc, fpar, pc, ppar, lpar, lt, lf, cal, lim, vcal, faults, rng = arrays
    pump = ps[PUMP] != 0.0 and fault_active(faults, PUMP_STOP, t0) < 0
    p_target = pp[K_SV] * ps[VALVE] if pump else 0.0
    return advance(ps, t0, t1, p_target, pp[DT_MAX], pp[MASS], pp[GRAVITY], pp[T_SV], pp[H_C], pp[K_C],
                   pp[C_C], fc, fpar, int(pp[LOAD_CODE]), lpar, lt, lf, pp[A_OFF], extra)


@njit(cache=True)
def _advance_span(arrays: tuple, t0: float, t1: float, extra: float) -> float:
    """Integrate from plant time ``t0`` to ``t1`` (s), a command in flight (the valve's dead
    time) reaching the valve at its time on the way; returns the RK4 substeps taken."""
    ps = arrays[0]
    n = 0.0
    while ps[Q_COUNT] > 0.0:
        i = Q_RING + 2 * int(ps[Q_HEAD])
        t_act = ps[i]
        if t_act > t1:
            break
        if t_act > t0:
            n += _advance_segment(arrays, t0, t_act, extra)
            t0 = t_act
        ps[VALVE] = ps[i + 1]
        ps[Q_HEAD] = (ps[Q_HEAD] + 1.0) % Q_MAX
        ps[Q_COUNT] -= 1.0
    if t1 > t0:
        n += _advance_segment(arrays, t0, t1, extra)
    ps[T] = t1
    return n


@njit(cache=True)
def _advance_to(arrays: tuple, t_clock: float, extra: float) -> None:
    """Integrate to the clock time ``t_clock`` (s) with the load spike's ``extra`` force (N).

    The device's watchdog acts on the way: when the host's last command is older than
    ``WATCHDOG_S`` the outputs go to their safe state at that moment (as the serial and CAN
    devices do), and stay there until the next command."""
    ps, pp, faults = arrays[0], arrays[1], arrays[13]
    t1 = t_clock - pp[T0]
    t0 = ps[T]
    if t1 > t0:
        n = 0.0
        wd = pp[WATCHDOG_S]
        last = ps[LAST_CMD]
        if wd > 0.0 and last == last and t1 > last + wd:
            t_w = last + wd
            if t_w > t0:
                n += _advance_span(arrays, t0, t_w, extra)
                t0 = t_w
            _hold_safe(ps, pp, faults)
            ps[LAST_CMD] = np.nan  # disarmed until the host commands again
            ps[WATCHDOG_TRIPS] += 1.0
        n += _advance_span(arrays, t0, t1, extra)
        ps[SUBSTEPS] = n


@njit(cache=True)
def _to_valve(ps: np.ndarray, pp: np.ndarray, u: float) -> None:
    """Send the valve voltage ``u`` (V): at once, or after the dead time (queued)."""
    dead = pp[DEAD_TIME]
    if dead <= 0.0:
        ps[VALVE] = u
        return
    if ps[Q_COUNT] >= Q_MAX:
        # The ring is full: its oldest command reaches the valve now.
        ps[VALVE] = ps[Q_RING + 2 * int(ps[Q_HEAD]) + 1]
        ps[Q_HEAD] = (ps[Q_HEAD] + 1.0) % Q_MAX
        ps[Q_COUNT] -= 1.0
    i = Q_RING + 2 * int((ps[Q_HEAD] + ps[Q_COUNT]) % Q_MAX)
    ps[i] = ps[T] + dead
    ps[i + 1] = u
    ps[Q_COUNT] += 1.0


@njit(cache=True)
def plant_advance_arrays(arrays: tuple, t_clock: float) -> None:
    """Integrate the plant to the clock time ``t_clock`` (s) under the command it holds,
    sampling nothing (earlier times are ignored). The pump, a pump stop and a load spike
    are taken at the plant's time before the step."""
    _advance_to(arrays, t_clock, _spike_force(arrays[13], arrays[0][T]))


@njit(cache=True)
def plant_advance(data: tuple, t_clock: float) -> None:
    """:func:`plant_advance_arrays` over the plant's data (what the rig calls from Python
    while the loop waits for its next deadline)."""
    plant_advance_arrays(unpack(data), t_clock)


@njit(cache=True)
def plant_read_arrays(arrays: tuple, t_clock: float, volts: np.ndarray, truth: np.ndarray) -> bool:
    """:func:`plant_read` over the data's arrays as :func:`unpack` gives them (what a
    compiled loop calls, unpacking once per batch rather than once per tick)."""
    ps, pp, phi, fc, fpar, pc, ppar, lpar, lt, lf, cal, lim, vcal, faults, rng = arrays
    # The spike at the plant's time before the step: the step's force and the truth's.
    extra = _spike_force(faults, ps[T])
    lcode = int(pp[LOAD_CODE])
    _advance_to(arrays, t_clock, extra)
    t = ps[T]
    h, hv, p = ps[H], ps[V], ps[PS]
    f_load = load_at(lcode, lpar, lt, lf, t) + extra
    truth[0] = h
    truth[1] = f_load
    truth[2] = film_value(fc, fpar, h, p, hv) - pp[A_OFF] * p
    truth[3] = film_value(pc, ppar, h, p, hv)
    truth[4] = 1.0 if h < pp[H_C] else 0.0
    if fault_active(faults, READ_TIMEOUT, t) >= 0:
        return False

    # The SI readings the sensors see (the order of drivers.base.INPUT_CHANNELS).
    si = ps[SI:SI + 6]
    wt = pp[OMEGA] * t
    for k in range(4):
        x = pp[RADIUS] * math.cos(phi[k])
        y = pp[RADIUS] * math.sin(phi[k])
        si[k] = (h - pp[TAN_TY] * x + pp[TAN_TX] * y + pp[RUNOUT] * math.cos(wt - phi[k] - pp[RUNOUT_PHASE])
                 + pp[TRUE_OFFSET + k] + pp[GAP_NOISE] * normal(ps, rng))
    si[4] = p + pp[P_NOISE] * normal(ps, rng)
    si[5] = pp[T_SUPPLY] + pp[T_NOISE] * normal(ps, rng)
    for i in range(faults.shape[0]):
        kind = faults[i, F_KIND]
        if kind == NO_FAULT or not _active(faults, i, t):
            continue
        ch = int(faults[i, F_CHANNEL])
        if kind == PROBE_STUCK:
            if faults[i, F_HELD] != faults[i, F_HELD]:
                faults[i, F_HELD] = si[ch]
            si[ch] = faults[i, F_HELD]
        elif kind == PROBE_DRIFT:
            si[ch] += faults[i, F_A] * (t - faults[i, F_START])
        elif kind == PROBE_NOISE:
            si[ch] += faults[i, F_A] * normal(ps, rng)
        elif kind == PROBE_OFFSET:
            si[ch] += faults[i, F_A]
    levels = pp[LEVELS]
    for k in range(6):
        lo = lim[k, 0]
        hi = lim[k, 1]
        v = _to_volts(cal[k], lo, hi, si[k])
        if levels > 0.0:
            # The ADC: clip to the channel's span, round to one of `levels` steps.
            q = (hi - lo) / levels
            c = math.floor((v - lo) / q + 0.5)
            if c < 0.0:
                c = 0.0
            elif c > levels:
                c = levels
            v = lo + c * q
        volts[k] = v
    for i in range(faults.shape[0]):
        kind = faults[i, F_KIND]
        if kind == NO_FAULT or not _active(faults, i, t):
            continue
        ch = int(faults[i, F_CHANNEL])
        if kind == PROBE_FAIL:
            volts[ch] = faults[i, F_A]
        elif kind == PROBE_DEAD:
            volts[ch] = lim[ch, 0] - 1.0  # below the channel's span: out of range
    return True


@njit(cache=True)
def plant_command(ps: np.ndarray, pp: np.ndarray, vcal: np.ndarray, faults: np.ndarray, u_daq: float,
                  pump_on: bool) -> None:
    """:func:`plant_write` over the four arrays it uses (what the rig's ``write`` calls from
    Python: each array argument costs some 30 ns to cross into compiled code, the whole
    data tuple 0.5 us)."""
    if fault_active(faults, VALVE_STUCK, ps[T]) < 0:
        u = pp[SAFE_V] if u_daq != u_daq else _horner(vcal, u_daq)
        if u < pp[VMIN]:
            u = pp[VMIN]
        elif u > pp[VMAX]:
            u = pp[VMAX]
        _to_valve(ps, pp, u)
    ps[PUMP] = 1.0 if pump_on else 0.0
    ps[LAST_CMD] = ps[T]


@njit(cache=True)
def plant_write(data: tuple, u_daq: float, pump_on: bool) -> None:
    """Hold a command until the next read: the DAQ's valve output ``u_daq`` (V) through the
    valve channel's calibration (NaN: the safe voltage), clamped to the valve's range, and
    the pump. A stuck valve keeps its voltage."""
    d = unpack(data)
    plant_command(d[0], d[1], d[12], d[13], u_daq, pump_on)


@njit(cache=True)
def _hold_safe(ps: np.ndarray, pp: np.ndarray, faults: np.ndarray) -> None:
    if fault_active(faults, VALVE_STUCK, ps[T]) < 0:
        _to_valve(ps, pp, pp[SAFE_V])
    ps[PUMP] = pp[SAFE_PUMP]


@njit(cache=True)
def plant_hold_safe(ps: np.ndarray, pp: np.ndarray, faults: np.ndarray) -> None:
    """:func:`plant_safe` over the three arrays it uses (the host's command: it feeds the watchdog)."""
    _hold_safe(ps, pp, faults)
    ps[LAST_CMD] = ps[T]


@njit(cache=True)
def plant_safe(data: tuple) -> None:
    """The safe state: valve at the safe voltage, pump to its safe state (a stuck valve stays)."""
    d = unpack(data)
    plant_hold_safe(d[0], d[1], d[13])
