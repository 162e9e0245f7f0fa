"""The gap estimator's compiled arithmetic: probe health, voting, plane fit, gap.

See :mod:`rigctl.control.estimate` for the geometry, the conventions and the Python
view of it (:class:`~rigctl.control.estimate.GapEstimator`). The kernel works on the
tick's parameter and state arrays (:mod:`rigctl.control.layout`) and writes its result
into ``out`` (:data:`OUT_*` slots), so a tick allocates nothing.

Health of probe i (bit i of the mask), in the order it is decided:

1. its reading is NaN or its raw signal is out of range or at a rail (``ok[i] == 0``,
   decided by the tick from the raw volts and the channel's range): ``RAILED``;
2. stuck: exactly the same value for ``P_STALE_TICKS`` ticks in a row: ``STUCK``;
3. drifting: voted out (latched until :func:`reset_votes`) when its deviation from
   the mean of the four, low-passed over ``P_DRIFT_TAU_S`` to remove the
   once-per-revolution runout and the noise, has moved more than ``P_DRIFT_M`` from
   its baseline (the filtered deviation over the first three time constants with four
   candidates, so static tilt is not a drift). Checked while all four are candidates. A
   rigid disk moves all probes alike; a drifting probe i moves its own deviation by
   3/4 of its drift and every other one by 1/4, so the probe with the largest move is
   the one voted out: ``DRIFT``;
4. disagreeing: farther than ``P_DISAGREE_M`` from the median of the other
   candidates (with four, the other three; with three, the middle of the three; no
   vote with fewer): ``DISAGREE``.

The gap then comes from the healthy probes (the chosen sensor, or the plane fit); when
they change, the difference between the old probes' gap on the last tick and the new ones'
is carried as an offset that decays over ``P_EST_BLEND_S`` (slots ``S_EST_*``), so the
estimate does not step.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from rigctl.control.frame import ProbeFault
from rigctl.control.layout import (
    EV_COLS, EV_FALLBACK, EV_PROBE, P_DISAGREE_M, P_DRIFT_M, P_DRIFT_TAU_S, P_DT, P_EST_BLEND_S, P_EST_MODE,
    P_SENSOR, P_STALE_TICKS, S_BASE, S_BASE_SET, S_DEV, S_EST_KEY, S_EST_OFFSET, S_EST_RAW, S_EV_LOST,
    S_FALLBACK, S_LAST_G, S_MASK, S_NEV, S_REASON, S_SAME, S_SCRATCH, S_VOTED,
)

N_PROBES = 4

# Slots of the estimator's output.
OUT_GAP = 0        # gap estimate, m
OUT_TILT_X = 1     # rad
OUT_TILT_Y = 2     # rad
OUT_RUNOUT = 3     # m
OUT_MASK = 4       # health mask
OUT_N = 5          # healthy probes
OUT_FALLBACK = 6   # 1 when sensor mode fell back to the mean
OUT_RESIDUAL = 7   # RMS of the plane-fit residuals, m
OUT_H0 = 8         # plane centre, m
N_OUT = 9

# ProbeFault codes, from the enum the event log names them by.
_OK, _RAILED, _STUCK = int(ProbeFault.OK), int(ProbeFault.RAILED), int(ProbeFault.STUCK)
_DRIFT, _DISAGREE = int(ProbeFault.DRIFT), int(ProbeFault.DISAGREE)


def plane_fits(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane fits for every health mask of four probes at ``xy`` (m).

    Returns ``pinv`` of shape (16, 3, 4) (rows h0, a, b of ``pinv(A)`` with zero columns
    for the probes a mask leaves out) and ``valid`` (16,) (1 where the mask holds three
    or more probes that span a plane).
    """
    pinv = np.zeros((16, 3, N_PROBES))
    valid = np.zeros(16)
    for mask in range(16):
        idx = [i for i in range(N_PROBES) if mask >> i & 1]
        if len(idx) < 3:
            continue
        a = np.array([[1.0, xy[i, 0], xy[i, 1]] for i in idx])
        if np.linalg.matrix_rank(a) < 3:
            continue
        p = np.linalg.pinv(a)
        for j, i in enumerate(idx):
            pinv[mask, :, i] = p[:, j]
        valid[mask] = 1.0
    return pinv, valid


@njit(cache=True, inline="always", error_model="numpy")
def _event(ev: np.ndarray, S: np.ndarray, kind: float, a: float, b: float, c: float, d: float, e: float) -> None:
    n = int(S[S_NEV])
    if n >= ev.shape[0]:
        S[S_EV_LOST] += 1.0
        return
    ev[n, 0] = kind
    ev[n, 1] = a
    ev[n, 2] = b
    ev[n, 3] = c
    ev[n, 4] = d
    ev[n, 5] = e
    S[S_NEV] = n + 1.0


@njit(cache=True, error_model="numpy")
def _median3(a: float, b: float, c: float) -> float:
    if a > b:
        a, b = b, a
    if b > c:
        b = c
    return a if a > b else b


@njit(cache=True, error_model="numpy")
def estimate(g: np.ndarray, ok: np.ndarray, P: np.ndarray, S: np.ndarray, pinv: np.ndarray,
             valid: np.ndarray, xy: np.ndarray, out: np.ndarray, ev: np.ndarray, dt: float) -> None:
    """One tick's estimate from the four probe gaps ``g`` (m) and their raw checks ``ok``;
    ``dt``: time since the previous reading, s (the drift detector's filter step)."""
    stale_n = P[P_STALE_TICKS]
    reason = S[S_SCRATCH:S_SCRATCH + N_PROBES]  # this tick's verdicts (a view: no allocation)
    cand = 0
    for i in range(N_PROBES):
        gi = g[i]
        if gi == S[S_LAST_G + i]:
            S[S_SAME + i] += 1.0
        else:
            S[S_SAME + i] = 0.0
            S[S_LAST_G + i] = gi
        if ok[i] == 0 or gi != gi:
            reason[i] = _RAILED
        elif stale_n > 0.0 and S[S_SAME + i] + 1.0 >= stale_n:
            reason[i] = _STUCK
        elif int(S[S_VOTED]) >> i & 1:
            reason[i] = _DRIFT
        else:
            reason[i] = _OK
            cand |= 1 << i

    # Drift: deviation of each candidate from their mean, low-passed, against its baseline.
    drift_m = P[P_DRIFT_M]
    if drift_m > 0.0:
        n_c = 0
        mean = 0.0
        for i in range(N_PROBES):
            if cand >> i & 1:
                n_c += 1
                mean += g[i]
        if n_c == N_PROBES:
            mean /= n_c
            alpha = 1.0 - math.exp(-dt / P[P_DRIFT_TAU_S])
            if S[S_BASE_SET] == 0.0:
                # Start the filter here; the baseline follows it for three time constants
                # (S_BASE_SET counts down to 1), so one sample's runout is not taken as the baseline.
                for i in range(N_PROBES):
                    S[S_DEV + i] = g[i] - mean
                S[S_BASE_SET] = 2.0 + math.ceil(3.0 * P[P_DRIFT_TAU_S] / P[P_DT])
            worst = -1
            worst_move = drift_m
            warming = S[S_BASE_SET] > 1.0
            for i in range(N_PROBES):
                S[S_DEV + i] += alpha * ((g[i] - mean) - S[S_DEV + i])
                if warming:
                    S[S_BASE + i] = S[S_DEV + i]
                move = abs(S[S_DEV + i] - S[S_BASE + i])
                if move > worst_move:
                    worst_move = move
                    worst = i
            if warming:
                S[S_BASE_SET] -= 1.0
            if worst >= 0:
                S[S_VOTED] = float(int(S[S_VOTED]) | (1 << worst))
                cand &= ~(1 << worst)
                reason[worst] = _DRIFT

    # Disagreement with the median of the others.
    thr = P[P_DISAGREE_M]
    mask = cand
    n_c = 0
    for i in range(N_PROBES):
        n_c += cand >> i & 1
    if thr > 0.0 and n_c == 4:
        g0, g1, g2, g3 = g[0], g[1], g[2], g[3]
        for i in range(N_PROBES):
            if i == 0:
                med = _median3(g1, g2, g3)
            elif i == 1:
                med = _median3(g0, g2, g3)
            elif i == 2:
                med = _median3(g0, g1, g3)
            else:
                med = _median3(g0, g1, g2)
            if abs(g[i] - med) > thr:
                mask &= ~(1 << i)
                reason[i] = _DISAGREE
    elif thr > 0.0 and n_c == 3:
        v0 = v1 = v2 = 0.0
        k = 0
        for i in range(N_PROBES):
            if cand >> i & 1:
                if k == 0:
                    v0 = g[i]
                elif k == 1:
                    v1 = g[i]
                else:
                    v2 = g[i]
                k += 1
        med = _median3(v0, v1, v2)
        for i in range(N_PROBES):
            if cand >> i & 1 and abs(g[i] - med) > thr:
                mask &= ~(1 << i)
                reason[i] = _DISAGREE

    # Health events: one per probe whose health changed.
    for i in range(N_PROBES):
        if reason[i] != S[S_REASON + i]:
            _event(ev, S, EV_PROBE, float(i), 1.0 if reason[i] == _OK else 0.0, reason[i], g[i], 0.0)
            S[S_REASON + i] = reason[i]
    S[S_MASK] = mask

    # Plane fit and gap.
    n = 0
    for i in range(N_PROBES):
        n += mask >> i & 1
    if valid[mask] != 0.0:
        h0 = 0.0
        a = 0.0
        b = 0.0
        for i in range(N_PROBES):
            if mask >> i & 1:
                gi = g[i]
                h0 += pinv[mask, 0, i] * gi
                a += pinv[mask, 1, i] * gi
                b += pinv[mask, 2, i] * gi
        ss = 0.0
        for i in range(N_PROBES):
            if mask >> i & 1:
                r = g[i] - (h0 + a * xy[i, 0] + b * xy[i, 1])
                ss += r * r
        out[OUT_TILT_X] = math.atan(b)
        out[OUT_TILT_Y] = -math.atan(a)
        out[OUT_RESIDUAL] = math.sqrt(ss / n)
        mean = h0
    else:
        h0 = math.nan
        out[OUT_TILT_X] = math.nan
        out[OUT_TILT_Y] = math.nan
        out[OUT_RESIDUAL] = math.nan
        if n:
            mean = 0.0
            for i in range(N_PROBES):
                if mask >> i & 1:
                    mean += g[i]
            mean /= n
        else:
            mean = math.nan
    out[OUT_H0] = h0
    s = int(P[P_SENSOR])
    chosen_ok = mask >> s & 1
    out[OUT_RUNOUT] = g[s] - h0 if chosen_ok else math.nan
    fallback = 0.0
    if P[P_EST_MODE] == 0.0:
        if chosen_ok:
            gap = g[s]
        else:
            gap = mean
            fallback = 1.0
    else:
        gap = mean
    if fallback != S[S_FALLBACK]:
        S[S_FALLBACK] = fallback
        _event(ev, S, EV_FALLBACK, fallback, float(mask), 0.0, 0.0, 0.0)

    # Bumpless change of probes: when the gap comes from other probes than on the last
    # tick, carry what the old ones said on the last tick (this tick's reading of a probe
    # that leaves may be the fault that voted it out: a jump, a rail) and let the
    # difference decay over P_EST_BLEND_S. The estimate holds for that one tick.
    key = -1.0
    if gap == gap:
        key = float(16 + s) if (P[P_EST_MODE] == 0.0 and chosen_ok) else float(mask)
    offset = S[S_EST_OFFSET]
    blend_s = P[P_EST_BLEND_S]
    if key < 0.0 or blend_s <= 0.0:
        offset = 0.0
    else:
        offset *= math.exp(-dt / blend_s)
        old_key = S[S_EST_KEY]
        old = S[S_EST_RAW]
        if old_key >= 0.0 and old_key != key and old == old:
            offset += old - gap
    S[S_EST_KEY] = key
    S[S_EST_RAW] = gap
    S[S_EST_OFFSET] = offset
    gap += offset
    out[OUT_GAP] = gap
    out[OUT_MASK] = mask
    out[OUT_N] = n
    out[OUT_FALLBACK] = fallback


@njit(cache=True, error_model="numpy")
def reset_votes(S: np.ndarray) -> None:
    """Forget the drift votes and baselines (an operator's reset)."""
    S[S_VOTED] = 0.0
    S[S_BASE_SET] = 0.0
    for i in range(N_PROBES):
        S[S_DEV + i] = 0.0
        S[S_BASE + i] = 0.0


def new_event_buffer(capacity: int) -> np.ndarray:
    """An empty event buffer of ``capacity`` rows."""
    return np.zeros((capacity, EV_COLS))
