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

**Health** (bit i of the mask set = sensor i+1 healthy). A sensor is unhealthy
when: its raw signal is out of range (mask from the channel map); its value has
been exactly identical for ``stale_ticks`` consecutive ticks (a frozen ADC or a
disconnected channel; real signals carry noise); or it is farther than
``disagreement_m`` from a robust reference among the in-range, non-stale
sensors: with four, the median of the other three; with three, the median of
the three (the median of the other two would be their mean, which one outlier
drags); with one or two there is no vote. The disagreement threshold must
exceed the spread that tilt legitimately causes, ``2 r tan(tilt_max)``.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

N_SENSORS = 4
_MODES = ("sensor", "mean")
#: popcount of a 4-bit mask.
POPCOUNT = tuple(bin(m).count("1") for m in range(1 << N_SENSORS))


class GapEstimate(NamedTuple):
    """One tick's estimate. Lengths m, angles rad."""

    gap_m: float
    tilt_x_rad: float
    tilt_y_rad: float
    runout_m: float
    sensor_ok: int  # bit i set = sensor i+1 healthy
    n_healthy: int
    fallback: bool  # "sensor" mode fell back to the mean of the healthy sensors


class GapEstimator:
    """Gap, tilt, runout and health from four gap sensors.

    Args:
        mode: ``"sensor"`` (one chosen sensor) or ``"mean"`` (plane centre / mean
            of the healthy sensors).
        sensor: the chosen sensor, 1..4.
        probe_angles_deg: angular positions of sensors 1..4, deg.
        probe_radius_m: radius of the probe circle, m.
        stale_ticks: consecutive identical values that make a sensor stale (0 = off).
        disagreement_m: distance from the median of the others that makes a sensor
            unhealthy, m (None = off).
    """

    def __init__(
        self,
        mode: str = "sensor",
        sensor: int = 1,
        probe_angles_deg: Sequence[float] = (0.0, 90.0, 180.0, 270.0),
        probe_radius_m: float = 0.05,
        stale_ticks: int = 200,
        disagreement_m: float | None = 50e-6,
    ) -> None:
        if mode not in _MODES:
            raise ValueError(f"mode={mode!r}; allowed: {', '.join(_MODES)}")
        if not isinstance(sensor, int) or not 1 <= sensor <= N_SENSORS:
            raise ValueError(f"sensor={sensor!r}; allowed: an integer 1..{N_SENSORS}")
        angles = tuple(float(a) for a in probe_angles_deg)
        if len(angles) != N_SENSORS:
            raise ValueError(f"probe_angles_deg={probe_angles_deg!r}; allowed: {N_SENSORS} angles in deg")
        r = float(probe_radius_m)
        if not (r > 0.0 and r < 10.0):
            raise ValueError(f"probe_radius_m={probe_radius_m!r} m; allowed: 0 < r < 10 m")
        if not isinstance(stale_ticks, int) or stale_ticks < 0 or stale_ticks == 1:
            raise ValueError(f"stale_ticks={stale_ticks!r}; allowed: an integer >= 2, or 0 = off")
        if disagreement_m is not None and not float(disagreement_m) > 0.0:
            raise ValueError(f"disagreement_m={disagreement_m!r} m; allowed: > 0 m or None")
        self.mode = mode
        self.sensor = sensor
        self.probe_angles_deg = angles
        self.probe_radius_m = r
        self.stale_ticks = stale_ticks
        self.disagreement_m = None if disagreement_m is None else float(disagreement_m)
        self._xy = [(r * math.cos(math.radians(a)), r * math.sin(math.radians(a))) for a in angles]
        # Precomputed least-squares solutions, one per mask with >= 3 healthy
        # probes: rows of pinv(A) as plain floats, so a tick costs ~12 multiplies.
        self._fit: dict[int, tuple[tuple[int, ...], tuple[tuple[float, ...], ...]]] = {}
        for mask in range(1 << N_SENSORS):
            idx = tuple(i for i in range(N_SENSORS) if mask >> i & 1)
            if len(idx) < 3:
                continue
            A = np.array([[1.0, self._xy[i][0], self._xy[i][1]] for i in idx])
            if np.linalg.matrix_rank(A) < 3:
                continue  # collinear probes: no plane
            pinv = np.linalg.pinv(A)
            self._fit[mask] = (idx, tuple(tuple(float(v) for v in row) for row in pinv))
        if (1 << N_SENSORS) - 1 not in self._fit:
            raise ValueError(f"probe_angles_deg={probe_angles_deg!r}: the four probes are collinear; "
                             "allowed: angles that span a plane")
        self._last = [math.nan] * N_SENSORS
        self._same = [0] * N_SENSORS
        #: RMS of the plane-fit residuals at the last update, m (NaN without a fit).
        self.residual_m = math.nan
        #: Plane centre h0 at the last update, m (NaN without a fit).
        self.h0_m = math.nan
        self.last: GapEstimate | None = None

    def reset(self) -> None:
        """Forget the stale-detection history."""
        self._last = [math.nan] * N_SENSORS
        self._same = [0] * N_SENSORS

    def health(self, gaps_m: Sequence[float], in_range: Sequence[bool]) -> int:
        """Update the stale counters and return the health mask (bit i = sensor i+1 healthy)."""
        last = self._last
        same = self._same
        stale_n = self.stale_ticks
        cand = 0
        for i in range(N_SENSORS):
            g = gaps_m[i]
            if g == last[i]:
                same[i] += 1
            else:
                same[i] = 0
                last[i] = g
            if in_range[i] and g == g and (stale_n == 0 or same[i] + 1 < stale_n):
                cand |= 1 << i
        thr = self.disagreement_m
        if thr is None or POPCOUNT[cand] < 3:
            return cand
        mask = cand
        if cand == 15:
            # Common case, all four candidates: the median of the other three is
            # the upper middle value for the two lowest, the lower middle for the
            # two highest (one sort instead of four).
            g0, g1, g2, g3 = gaps_m[0], gaps_m[1], gaps_m[2], gaps_m[3]
            srt = sorted((g0, g1, g2, g3))
            m_lo, m_hi = srt[1], srt[2]
            for i, g in ((0, g0), (1, g1), (2, g2), (3, g3)):
                med = m_hi if g <= m_lo else m_lo
                if abs(g - med) > thr:
                    mask &= ~(1 << i)
            return mask
        # Three candidates: the median of the other two would be their mean, which
        # one outlier drags; the middle value of the three is the robust reference.
        idx = [i for i in range(N_SENSORS) if cand >> i & 1]
        med = sorted(gaps_m[i] for i in idx)[1]
        for i in idx:
            if abs(gaps_m[i] - med) > thr:
                mask &= ~(1 << i)
        return mask

    def update(self, gaps_m: Sequence[float], in_range: Sequence[bool]) -> GapEstimate:
        """Estimate from one tick's four gaps (m) and their in-range flags."""
        mask = self.health(gaps_m, in_range)
        n = POPCOUNT[mask]
        fit = self._fit.get(mask)
        if fit is not None:
            idx, (r0, r1, r2) = fit
            h0 = a = b = 0.0
            for j, i in enumerate(idx):
                g = gaps_m[i]
                h0 += r0[j] * g
                a += r1[j] * g
                b += r2[j] * g
            tilt_x = math.atan(b)
            tilt_y = -math.atan(a)
            xy = self._xy
            ss = 0.0
            for i in idx:
                res = gaps_m[i] - (h0 + a * xy[i][0] + b * xy[i][1])
                ss += res * res
            self.residual_m = math.sqrt(ss / len(idx))
            self.h0_m = h0
            mean = h0
        else:
            tilt_x = tilt_y = math.nan
            self.residual_m = math.nan
            self.h0_m = h0 = math.nan
            if n:
                mean = sum(gaps_m[i] for i in range(N_SENSORS) if mask >> i & 1) / n
            else:
                mean = math.nan
        s = self.sensor - 1
        chosen_ok = bool(mask >> s & 1)
        runout = gaps_m[s] - h0 if chosen_ok else math.nan
        fallback = False
        if self.mode == "sensor":
            if chosen_ok:
                gap = gaps_m[s]
            else:
                gap = mean
                fallback = True
        else:
            gap = mean
        est = GapEstimate(gap, tilt_x, tilt_y, runout, mask, n, fallback)
        self.last = est
        return est
