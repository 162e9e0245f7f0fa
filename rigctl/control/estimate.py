"""Axial gap, disk tilt, runout and sensor health from the four gap sensors.

Geometry and conventions (SI)
-----------------------------
Probe i (i = 1..4) sits at angle ``theta_i`` (``probe_angles_deg``, measured from
the x axis towards the y axis) on a circle of radius ``probe_radius_m`` around
the bearing axis z, at ``(x_i, y_i) = r (cos theta_i, sin theta_i)``. It measures
the axial gap ``h_i`` (m) between the bearing and the thrust disk there.

**Plane fit.** The disk face seen by the probes is fitted, by least squares, with
the plane ``h(x, y) = h0 + a x + b y`` through the healthy probes (exact with
three, least squares with four). ``h0`` is the gap on the axis; for probes
evenly spaced on the circle it equals the arithmetic mean of the four.

**Tilt.** A right-hand rotation of the disk by ``tilt_x_rad`` about x raises the
face at +y, a rotation by ``tilt_y_rad`` about y lowers it at +x, so
``b = tan(tilt_x)`` and ``a = -tan(tilt_y)``: ``tilt_x_rad = atan(b)``,
``tilt_y_rad = -atan(a)``. NaN with fewer than three healthy probes.

**Runout.** ``runout_m = h_chosen - h0``: how far the chosen sensor's reading is
from the axial gap of the fitted plane, i.e. what that sensor sees that is not
axial motion of the rotor (disk wobble, i.e. tilt at that probe, plus the face's
non-planar shape there). On a rotating disk with face runout it oscillates at
shaft speed. In ``"mean"`` mode the chosen sensor is still ``sensor``. NaN when
the chosen sensor is unhealthy or fewer than three probes are healthy.
:attr:`GapEstimator.residual_m` holds the RMS of the plane-fit residuals
(non-planar face shape; zero with three probes).

**Gap.** ``mode="sensor"``: the chosen sensor, as on the paper's rig.
``mode="mean"``: ``h0`` of the plane fit through the healthy probes (three or
four; this removes the tilt bias a plain mean of three would have), or the plain
mean of the healthy ones when only one or two are left. In ``"sensor"`` mode an
unhealthy chosen sensor falls back to the ``"mean"`` estimate and
:attr:`GapEstimate.fallback` is True. No healthy sensor: gap NaN.

**Bumpless change of probes.** When the probes the gap comes from change (a probe voted
out or back, the fallback from the chosen sensor), the two estimates differ by what the
probe that left saw differently: a drift, runout, tilt. Stepping from one to the other
would step the control law's error; instead the estimate carries the difference on the
tick of the change (what the old probes gave on the tick before, minus what the new ones
give: the reading of a probe that leaves may be the fault that voted it out) and lets it decay with the time constant ``blend_s``, so the estimate does not jump and
the rotor is brought to the new estimate gradually (docs/control.md#gap-estimator).

**Health** (bit i of the mask set = sensor i+1 healthy). A sensor is unhealthy
when: its raw signal is out of range (mask from the channel map); its value has
been exactly identical for ``stale_ticks`` consecutive ticks (a frozen ADC or a
disconnected channel; real signals carry noise); or it is farther than
``disagreement_m`` from a robust reference among the in-range, non-stale
sensors: with four, the median of the other three; with three, the median of
the three (the median of the other two would be their mean, which one outlier
drags); with one or two there is no vote. The disagreement threshold must
exceed the spread that tilt legitimately causes, ``2 r tan(tilt_max)``. A probe that
drifts against the others (its deviation from the mean of the four, low-passed, moves
more than ``drift_m`` from its baseline) is voted out until :meth:`GapEstimator.reset`.

The arithmetic is compiled (:mod:`rigctl.control.estimate_kernel`); this module is its
Python view, with the same numbers as the tick uses.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple, Sequence

import numpy as np

from rigctl.control import layout as L
from rigctl.control.checks import number
from rigctl.control.estimate_kernel import (
    N_OUT, OUT_FALLBACK, OUT_GAP, OUT_H0, OUT_MASK, OUT_N, OUT_RESIDUAL, OUT_RUNOUT, OUT_TILT_X,
    OUT_TILT_Y, estimate, new_event_buffer, plane_fits, reset_votes,
)
from rigctl.control.settings import EstimatorSettings

N_SENSORS = 4
_MODES = ("sensor", "mean")


#: The defaults, of :class:`GapEstimator` and of the rig configuration's ``[estimator]`` alike.
DEFAULTS = EstimatorSettings()


class GapEstimate(NamedTuple):
    """One tick's estimate. Lengths m, angles rad."""

    gap_m: float
    tilt_x_rad: float
    tilt_y_rad: float
    runout_m: float
    sensor_ok: int  # bit i set = sensor i+1 healthy
    n_healthy: int
    fallback: bool  # "sensor" mode fell back to the mean of the healthy sensors


def probe_xy(probe_angles_deg: Sequence[float], probe_radius_m: float) -> np.ndarray:
    """Probe positions (4, 2), m, from their angles (deg) on a circle of ``probe_radius_m`` (m)."""
    a = np.radians(np.asarray(probe_angles_deg, dtype=float))
    return np.column_stack((probe_radius_m * np.cos(a), probe_radius_m * np.sin(a)))


class GapEstimator:
    """Gap, tilt, runout and health from four gap sensors.

    Args:
        settings: the estimator's settings (:class:`~rigctl.control.settings.EstimatorSettings`,
            the rig configuration's ``[estimator]``); without them, ``**values`` are its
            fields (``mode``, ``sensor``, ``probe_angles_deg``, ``probe_radius_m``,
            ``stale_ticks``, ``disagreement_m``, ``drift_m``, ``drift_tau_s``; units in
            their names) and the rest its defaults.
        period_s: time between two updates, s (the drift filter's step).

    Raises:
        ValueError: a value out of its range (``pydantic.ValidationError`` names the key),
            or four collinear probes.
    """

    def __init__(self, settings: EstimatorSettings | None = None, *, period_s: float = 5e-4,
                 **values: Any) -> None:
        if settings is None:
            settings = EstimatorSettings(**values)
        elif values:
            raise TypeError(f"GapEstimator: settings or values ({', '.join(values)}), not both")
        period_s = number("period_s", period_s, "a finite number > 0 s", positive=True)
        self.settings = settings
        self.mode = settings.mode
        self.sensor = settings.sensor
        self.probe_angles_deg = angles = settings.probe_angles_deg
        self.probe_radius_m = r = settings.probe_radius_m
        self.stale_ticks = settings.stale_ticks
        self.disagreement_m = settings.disagreement_m
        self.drift_m = settings.drift_m
        self.drift_tau_s = settings.drift_tau_s
        self.blend_s = settings.blend_s
        self.xy = probe_xy(angles, r)
        self.pinv, self.valid = plane_fits(self.xy)
        if not self.valid[(1 << N_SENSORS) - 1]:
            raise ValueError(f"estimator.probe_angles_deg = {angles!r}: the four probes are collinear; "
                             "allowed: angles that span a plane")
        self.P = np.zeros(L.N_P)
        self.configure(self.P, float(period_s))
        self.S = np.zeros(L.N_S)
        init_state(self.S)
        self._out = np.zeros(N_OUT)
        self._ev = new_event_buffer(L.EV_CAPACITY)
        #: RMS of the plane-fit residuals at the last update, m (NaN without a fit).
        self.residual_m = math.nan
        #: Plane centre h0 at the last update, m (NaN without a fit).
        self.h0_m = math.nan
        self.last: GapEstimate | None = None

    def configure(self, P: np.ndarray, period_s: float) -> None:
        """Write this estimator's parameters into a tick parameter array ``P``."""
        P[L.P_DT] = period_s
        P[L.P_EST_MODE] = _MODES.index(self.mode)
        P[L.P_SENSOR] = self.sensor - 1
        P[L.P_STALE_TICKS] = self.stale_ticks
        P[L.P_DISAGREE_M] = self.disagreement_m or 0.0
        P[L.P_DRIFT_M] = self.drift_m or 0.0
        P[L.P_DRIFT_TAU_S] = self.drift_tau_s
        P[L.P_EST_BLEND_S] = self.blend_s

    def reset(self) -> None:
        """Forget the stale-detection history and the drift votes."""
        init_state(self.S)

    def update(self, gaps_m: Sequence[float], in_range: Sequence[bool]) -> GapEstimate:
        """Estimate from one tick's four gaps (m) and their in-range flags."""
        g = np.asarray(gaps_m, dtype=float)[:N_SENSORS]
        ok = np.asarray(in_range, dtype=float)[:N_SENSORS]
        out = self._out
        self.S[L.S_NEV] = 0.0
        estimate(g, ok, self.P, self.S, self.pinv, self.valid, self.xy, out, self._ev, self.P[L.P_DT])
        self.residual_m = float(out[OUT_RESIDUAL])
        self.h0_m = float(out[OUT_H0])
        est = GapEstimate(float(out[OUT_GAP]), float(out[OUT_TILT_X]), float(out[OUT_TILT_Y]),
                          float(out[OUT_RUNOUT]), int(out[OUT_MASK]), int(out[OUT_N]),
                          bool(out[OUT_FALLBACK]))
        self.last = est
        return est


def init_state(S: np.ndarray) -> None:
    """The estimator's part of a fresh tick state: no readings seen, no votes."""
    S[L.S_LAST_G:L.S_LAST_G + N_SENSORS] = math.nan
    S[L.S_SAME:L.S_SAME + N_SENSORS] = 0.0
    S[L.S_REASON:L.S_REASON + N_SENSORS] = 0.0
    S[L.S_MASK] = 0.0
    S[L.S_FALLBACK] = 0.0
    S[L.S_EST_KEY] = -1.0
    S[L.S_EST_OFFSET] = 0.0
    S[L.S_EST_RAW] = math.nan
    reset_votes(S)
