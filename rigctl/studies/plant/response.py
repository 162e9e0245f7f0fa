"""The frequency response of a recorded run excited by a multisine, at each excited line.

For each period of each realization but the first of a realization (the plant's transient),
every recorded signal ``y`` (the valve command, the gap estimate, the supply pressure) is
fitted by linear least squares with a constant, a ramp and a cosine and a sine at each
excited frequency and at each harmonic of the shaft's tenth order up to the highest line
(``w / 10``: the paper's load and its harmonics, the runout at ``w``): the phasor
``Y = a - i b`` of ``y = a cos(2 pi f t) + b sin(2 pi f t)`` at each line. A window need not
hold a whole number of ticks (the period is set by the load, not the loop), and a load
line near an excited one is taken out, not leaked into it.

Per realization the phasors are averaged over its periods and taken against the
excitation's own, ``Y / R`` and ``U / R``; the responses are the ratios of their means over
the realizations, ``H = mean(Y / R) / mean(U / R)`` (gap and pressure per volt of command;
the indirect, two-stage estimate: under feedback the command carries the measurement noise
the law feeds back, and a ratio taken per realization would be biased towards the law's
inverse by it), and ``U / R`` itself (the loop's input sensitivity). Their variances are
the spread of the per-realization ratios over the realizations (noise and what the plant's
nonlinearity adds at the lines, both), divided by their number.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.errors import RigctlError
from rigctl.control.excitation import Multisine


class ResponseError(RigctlError, ValueError):
    """A recording that does not hold the excitation it should (too short, tripped, none)."""


@dataclass(frozen=True)
class Response:
    """Measured responses at the excited lines (complex, SI per V; variances of the means).

    Attributes:
        frequencies_Hz: the excited lines.
        gap: gap per volt of command, m/V (realizations x lines before averaging: ``gap_each``).
        pressure: supply pressure per volt, Pa/V.
        command: command per volt of excitation (the input sensitivity ``U / R``).
        *_var: variance of each mean over the realizations (NaN with one realization).
        realizations: how many were averaged.
        windows: how many periods in all.
    """

    frequencies_Hz: np.ndarray
    gap: np.ndarray
    pressure: np.ndarray
    command: np.ndarray
    gap_var: np.ndarray
    pressure_var: np.ndarray
    command_var: np.ndarray
    gap_each: np.ndarray
    pressure_each: np.ndarray
    command_each: np.ndarray
    realizations: int
    windows: int
    period_s: float


def _regressors(t: np.ndarray, freqs: np.ndarray) -> np.ndarray:
    """Columns: 1, t, then cos and sin at each frequency."""
    w = 2 * math.pi * freqs[None, :] * t[:, None]
    return np.hstack([np.ones((t.size, 1)), (t - t.mean())[:, None], np.cos(w), np.sin(w)])


def phasors(t: np.ndarray, ys: np.ndarray, lines_Hz: np.ndarray, nuisance_Hz: np.ndarray) -> np.ndarray:
    """Phasors (complex) of the signals ``ys`` (samples x signals) at ``lines_Hz`` over the
    window of times ``t`` (s), with the ``nuisance_Hz`` lines fitted alongside; (lines x signals)."""
    freqs = np.r_[lines_Hz, nuisance_Hz]
    a = _regressors(t, freqs)
    coef, *_ = np.linalg.lstsq(a, ys, rcond=None)
    n, nl = freqs.size, lines_Hz.size
    return coef[2:2 + nl] - 1j * coef[2 + n:2 + n + nl]


def load_lines(speed_rad_s: float, f_max_Hz: float, lines_Hz: np.ndarray, period_s: float) -> np.ndarray:
    """The shaft's tenth order and its harmonics up to ``f_max_Hz``, less any within a quarter
    bin of an excited line (those the excitation's grid keeps apart)."""
    f0 = speed_rad_s / (20.0 * math.pi)
    if f0 <= 0:
        return np.zeros(0)
    h = f0 * np.arange(1, int(f_max_Hz / f0) + 2)
    far = np.min(np.abs(h[:, None] - lines_Hz[None, :]), axis=1) > 0.25 / period_s
    return h[far]


def measured_response(frames: Any, ms: Multisine, speed_rad_s: float) -> Response:
    """The responses of a recorded run (frames with ``t_s``, ``valve_voltage_V``, ``gap_m``,
    ``supply_pressure_Pa``) to its multisine ``ms``.

    Raises:
        ResponseError: the recording ends before the excitation's first full period, or a
            window holds a tick that was tripped or had no gap estimate.
    """
    t = np.asarray(frames["t_s"], dtype=float)
    cols = np.column_stack([frames["valve_voltage_V"], frames["gap_m"], frames["supply_pressure_Pa"]]).astype(float)
    r = ms.at(t)
    lines = ms.frequencies_Hz
    nuisance = load_lines(speed_rad_s, lines[-1] * 1.05, lines, ms.period_s)
    each = {"u": [], "x": [], "p": [], "r": []}
    windows = 0
    for m in range(ms.realizations):
        acc = []
        for j in range(1, ms.periods):
            t0 = ms.start_s + m * ms.segment_s + j * ms.period_s
            w = (t >= t0) & (t < t0 + ms.period_s)
            if t.size == 0 or t[-1] < t0 + ms.period_s - 1.5 * np.median(np.diff(t[:50])):
                break
            if not np.all(np.isfinite(cols[w])):
                raise ResponseError(f"the window from {t0:.3f} s holds ticks without a gap estimate or a reading")
            if "safety" in getattr(frames, "dtype", np.dtype([])).names and np.any(frames["safety"][w] == 2):
                raise ResponseError(f"the rig was tripped in the window from {t0:.3f} s")
            acc.append(phasors(t[w], np.column_stack([cols[w], r[w]]), lines, nuisance))
            windows += 1
        if not acc:
            break
        mean = np.mean(acc, axis=0)  # (lines, 4): u, x, p, r
        each["u"].append(mean[:, 0])
        each["x"].append(mean[:, 1])
        each["p"].append(mean[:, 2])
        each["r"].append(mean[:, 3])
    if not each["u"]:
        raise ResponseError(f"the recording ends at {t[-1] if t.size else 0:.3f} s, before the excitation's first "
                            f"full period (from {ms.start_s + ms.period_s:.3f} s)")
    u, x, p, rr = (np.array(each[k]) for k in ("u", "x", "p", "r"))
    gx, gp, gu = x / u, p / u, u / rr
    k = gx.shape[0]

    def spread(h: np.ndarray) -> np.ndarray:
        return (np.var(h, axis=0, ddof=1) / k) if k > 1 else np.full(h.shape[1], math.nan)

    ur = np.mean(u / rr, axis=0)
    mx, mp, mu = np.mean(x / rr, axis=0) / ur, np.mean(p / rr, axis=0) / ur, ur
    vx, vp, vu = spread(gx), spread(gp), spread(gu)
    return Response(frequencies_Hz=lines, gap=mx, pressure=mp, command=mu, gap_var=vx, pressure_var=vp,
                    command_var=vu, gap_each=gx, pressure_each=gp, command_each=gu, realizations=k,
                    windows=windows, period_s=ms.period_s)
