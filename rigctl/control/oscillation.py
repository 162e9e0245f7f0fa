"""The oscillation interlock's compiled arithmetic: a law that limit-cycles or oscillates trips
(or hands the rig to the passive bearing) with cause ``oscillation``.

A law on a plant unlike its model goes unstable, and a valve's range caps the instability
into a limit cycle: the valve banging on its 0 V stop a few hundred times a second, the gap
swinging within its limits, never tripping them (the earlier observer law on a valve 2x
stronger and faster than its model: 196 um peak to peak, the valve at 0 V three quarters of
the time). While the law drives the valve in active mode, two figures are averaged over
``P_OSC_TAU`` (exponentially, 0.1 s by default) and either one trips:

1. **limit cycle**: the command at a valve limit at least ``P_OSC_FRACTION`` of the time
   (30 %) *and* entering it at least ``P_OSC_ENTRIES`` times a second (40/s): a law that
   only saturates (the film alone lifting the rotor past the set point) sits at the limit
   without coming and going, and does not trip;
2. **gap band oscillation**: the gap estimate's rms above ``P_OSC_BAND`` (100 Hz, four times
   the paper's highest load line at 500 rad/s; a second-order Butterworth high-pass) at least
   ``P_OSC_RMS`` (2 um) *and* that band changing sign (past half that rms either way) at least
   ``P_OSC_BAND`` times a second: an oscillation that never reaches a valve limit. A shock
   (a load spike, a step) rings the band once or twice and does not trip it.

Measured (docs/safety.md): the default session at A_D = 25..75 N stays at most 0.14 of
either threshold (the command at a limit at most 4 % of a window at 75 N),
and a valve 0.4-2.5x as strong and 0.5-2x as slow as the law's model below a half; each
limit cycle measured trips within a tenth of a second of its start.

``P_OSC_ACTION`` says what an oscillation does: 1 trips (``S_EXT_CAUSE``, latched by the
interlocks with the value and limit in ``S_EXT_VALUE``/``S_EXT_LIMIT``), 2 hands the rig to
the passive bearing (``S_OSC_FALLBACK``: the tick drives the passive voltage at once, an
``EV_OSCILLATION`` event asks the loop to switch its mode), 0 watches nothing.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from rigctl.control.estimate_kernel import _event
from rigctl.control.interlocks import OSCILLATION
from rigctl.control.layout import (
    EV_OSCILLATION, P_OSC_ACTION, P_OSC_BAND, P_OSC_ENTRIES, P_OSC_FRACTION, P_OSC_HP, P_OSC_RMS, P_OSC_TAU,
    P_VMAX, P_VMIN, S_EXT_CAUSE, S_EXT_LIMIT, S_EXT_VALUE, S_OSC_ARMED, S_OSC_CROSS, S_OSC_FALLBACK, S_OSC_MS,
    S_OSC_RATE, S_OSC_SAT, S_OSC_SIGN, S_OSC_WAS, S_OSC_Z,
)

OFF, TRIP, PASSIVE = 0, 1, 2
ACTIONS = {"off": OFF, "trip": TRIP, "passive": PASSIVE}
LIMIT_CYCLE, GAP_BAND = 1, 2


def configure_band(P: np.ndarray, period_s: float) -> None:
    """The gap band's second-order Butterworth high-pass at ``P_OSC_BAND`` for the loop
    period ``period_s`` (s), by the bilinear transform, into ``P_OSC_HP``."""
    fc = min(float(P[P_OSC_BAND]), 0.45 / period_s)
    k = math.tan(math.pi * fc * period_s)
    q = 1.0 / math.sqrt(2.0)
    norm = 1.0 / (1.0 + k / q + k * k)
    P[P_OSC_HP:P_OSC_HP + 5] = (norm, -2.0 * norm, norm, 2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm)


@njit(cache=True, error_model="numpy")
def _arm(S: np.ndarray, P: np.ndarray, gap: float) -> None:
    """Start watching: figures at zero, the band filter settled on ``gap`` (its output 0)."""
    S[S_OSC_SAT] = 0.0
    S[S_OSC_RATE] = 0.0
    S[S_OSC_MS] = 0.0
    S[S_OSC_WAS] = 0.0
    S[S_OSC_SIGN] = 0.0
    S[S_OSC_CROSS] = 0.0
    x = gap if gap == gap else 0.0
    S[S_OSC_Z] = -P[P_OSC_HP] * x
    S[S_OSC_Z + 1] = -(P[P_OSC_HP] + P[P_OSC_HP + 1]) * x
    S[S_OSC_ARMED] = 1.0


@njit(cache=True, error_model="numpy")
def oscillation_watch(P: np.ndarray, S: np.ndarray, gap: float, u: float, watch: bool, dt: float,
                      ev: np.ndarray) -> int:
    """One tick of the oscillation interlock, on the gap estimate ``gap`` (m; NaN: none) and
    the command being applied ``u`` (V), over ``dt`` (s); ``watch``: the law drives the valve.

    Returns the criterion that fired (:data:`LIMIT_CYCLE`, :data:`GAP_BAND`) or 0, having
    asked for the trip or set the passive fallback as ``P_OSC_ACTION`` says.
    """
    action = P[P_OSC_ACTION]
    if action == OFF or not watch:
        S[S_OSC_ARMED] = 0.0
        return 0
    if S[S_OSC_ARMED] == 0.0:
        _arm(S, P, gap)
    w = 1.0 - math.exp(-dt / P[P_OSC_TAU])
    at_limit = u <= P[P_VMIN] or u >= P[P_VMAX]
    entered = at_limit and S[S_OSC_WAS] == 0.0
    S[S_OSC_WAS] = 1.0 if at_limit else 0.0
    S[S_OSC_SAT] += w * ((1.0 if at_limit else 0.0) - S[S_OSC_SAT])
    S[S_OSC_RATE] += w * ((1.0 / dt if entered else 0.0) - S[S_OSC_RATE])
    crossed = False
    if gap == gap:
        y = P[P_OSC_HP] * gap + S[S_OSC_Z]
        S[S_OSC_Z] = P[P_OSC_HP + 1] * gap - P[P_OSC_HP + 3] * y + S[S_OSC_Z + 1]
        S[S_OSC_Z + 1] = P[P_OSC_HP + 2] * gap - P[P_OSC_HP + 4] * y
        S[S_OSC_MS] += w * (y * y - S[S_OSC_MS])
        level = 0.5 * P[P_OSC_RMS]
        sign = 1.0 if y > level else -1.0 if y < -level else S[S_OSC_SIGN]
        crossed = sign != S[S_OSC_SIGN] and S[S_OSC_SIGN] != 0.0
        S[S_OSC_SIGN] = sign
    S[S_OSC_CROSS] += w * ((1.0 / dt if crossed else 0.0) - S[S_OSC_CROSS])
    fired = 0
    value = 0.0
    limit = 0.0
    if S[S_OSC_SAT] >= P[P_OSC_FRACTION] and S[S_OSC_RATE] >= P[P_OSC_ENTRIES]:
        fired, value, limit = LIMIT_CYCLE, S[S_OSC_SAT], P[P_OSC_FRACTION]
    elif math.sqrt(S[S_OSC_MS]) >= P[P_OSC_RMS] and S[S_OSC_CROSS] >= P[P_OSC_BAND]:
        fired, value, limit = GAP_BAND, math.sqrt(S[S_OSC_MS]), P[P_OSC_RMS]
    if fired == 0:
        return 0
    S[S_OSC_ARMED] = 0.0
    if action == TRIP:
        S[S_EXT_CAUSE] = OSCILLATION
        S[S_EXT_VALUE] = value
        S[S_EXT_LIMIT] = limit
    elif S[S_OSC_FALLBACK] == 0.0:
        S[S_OSC_FALLBACK] = 1.0
        _event(ev, S, EV_OSCILLATION, float(fired), value, limit, 0.0, 0.0)
    return fired
