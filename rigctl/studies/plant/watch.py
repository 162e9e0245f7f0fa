"""The oscillation interlock's figures over a recorded run: how close a run came to tripping it.

The compiled watch (:func:`rigctl.control.oscillation.oscillation_watch`) runs again over the
recorded gap estimates and commands, with the run's own limits, never acting: the largest
fraction of time at a valve limit (with its entry rate at that moment) and the largest band
rms (with its sign changes a second), each against its threshold. A run well inside both ran no undetected limit cycle.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from rigctl.control import layout as L
from rigctl.control.estimate_kernel import new_event_buffer
from rigctl.control.frame import Mode
from rigctl.control.oscillation import TRIP, configure_band, oscillation_watch
from rigctl.control.safety import configure


def oscillation_figures(frames: Any, cfg: Any) -> dict[str, float]:
    """The watch's largest figures over ``frames`` under ``cfg``'s limits (a RigConfig), each
    also as a fraction of its threshold (``*_ratio``; the larger of the two: ``ratio``)."""
    s = cfg.safety
    P = np.zeros(L.N_P)
    configure(P, **s.model_dump(), valve_gain_Pa_per_V=1.0)
    P[L.P_OSC_ACTION] = TRIP
    P[L.P_VMIN], P[L.P_VMAX] = cfg.control.valve_min_V, cfg.control.valve_max_V
    period = 1.0 / cfg.loop.rate_hz
    configure_band(P, period)
    S = np.zeros(L.N_S)
    ev = new_event_buffer(L.EV_CAPACITY)
    t, gap, u = (np.asarray(frames[k], dtype=float) for k in ("t_s", "gap_m", "valve_voltage_V"))
    active = (np.asarray(frames["mode"]) == Mode.ACTIVE) & (np.asarray(frames["safety"]) != 2)
    best = {"fraction": 0.0, "entries_per_s": 0.0, "band_rms_m": 0.0, "band_crossings_per_s": 0.0,
            "fraction_ratio": 0.0, "band_ratio": 0.0}
    last_u = u[0] if u.size else 0.0
    for k in range(t.size):
        dt = t[k] - t[k - 1] if k else period
        oscillation_watch(P, S, gap[k], last_u, bool(active[k]), dt if dt > 0 else period, ev)
        S[L.S_EXT_CAUSE] = 0.0
        S[L.S_OSC_ARMED] = 1.0 if active[k] else 0.0  # keep watching past a would-be trip
        last_u = u[k]
        frac, rate, rms, cross = S[L.S_OSC_SAT], S[L.S_OSC_RATE], math.sqrt(S[L.S_OSC_MS]), S[L.S_OSC_CROSS]
        # Each criterion needs both its figures: its ratio is the lesser of the two.
        fr = min(frac / P[L.P_OSC_FRACTION], rate / P[L.P_OSC_ENTRIES])
        if fr > best["fraction_ratio"]:
            best.update(fraction=frac, entries_per_s=rate, fraction_ratio=fr)
        br = min(rms / P[L.P_OSC_RMS], cross / P[L.P_OSC_BAND])
        if br > best["band_ratio"]:
            best.update(band_rms_m=rms, band_crossings_per_s=cross, band_ratio=br)
    best["ratio"] = max(best["fraction_ratio"], best["band_ratio"])
    return best
