"""Sampled linear models of the gap loop, for the analyses of ``rigctl analyse`` (SI throughout).

* the plant every control law drives, linearised at an operating point, as continuous
  matrices on ``[x, x', p]`` (m, m/s, Pa) with inputs (valve voltage u in V, load force d
  in N; :func:`rigctl.control.observer_design.continuous`)::

      m x'' = -K x - B x' + G p + d          rotor on the film, equation (3)
      T p'  = -p + K_sv u                    servovalve, equation (4)

* :func:`sample`: its exact sampling at the loop period, with a zero-order hold on the
  command (the DAQ holds the valve voltage until the next write) and a first-order hold
  on the load (the load is a smooth function of time: linear between ticks, the hold is
  exact to O(dt^2), where a zero-order hold would delay the load by half a tick);
* :func:`delayed_plant`: the same with the command delayed (the valve's dead time);
* :func:`simulate`: a discrete linear system driven by an input sequence, compiled;
* :func:`loop_margins`: gain and phase margins of a discrete loop from its frequency
  response on the unit circle;
* :func:`pole_table`: z-plane poles as magnitude, equivalent frequency and damping.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit
from scipy.optimize import brentq

from rigctl.control.observer_design import PlantModel, continuous, delayed_command


@dataclass(frozen=True)
class SampledPlant:
    """``x[k+1] = a x[k] + bu u[k] + bd0 d[k] + bd1 d[k+1]`` on ``[x, x', p]`` (SI)."""

    a: np.ndarray    # (3, 3)
    bu: np.ndarray   # (3,)  per V, held over the tick
    bd0: np.ndarray  # (3,)  per N of load at the tick's start
    bd1: np.ndarray  # (3,)  per N of load at the tick's end
    period_s: float


def expm(m: np.ndarray) -> np.ndarray:
    """The matrix exponential of a small matrix, by scaling and squaring a Taylor series.

    numpy's small products only: scipy's ``expm`` calls BLAS routines that, where BLAS
    runs several threads (``OPENBLAS_NUM_THREADS`` above 1; rigctl sets 1), cost milliseconds each
    for a 6 x 6 matrix on a loaded machine. The series runs to order 18 after scaling
    to a norm of at most 1/2 (truncation below 1e-22 relative), then squares back.
    """
    m = np.asarray(m, dtype=float)
    norm = float(np.max(np.sum(np.abs(m), axis=1))) if m.size else 0.0
    squarings = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    a = m / 2.0 ** squarings
    term = np.eye(m.shape[0])
    e = term.copy()
    for k in range(1, 19):
        term = term @ a / k
        e = e + term
    for _ in range(squarings):
        e = e @ e
    return e


def sample(plant: PlantModel, period_s: float) -> SampledPlant:
    """Exact sampling at ``period_s`` (s): zero-order hold on u, first-order hold on d."""
    a, b = continuous(plant)
    dt = float(period_s)
    # One matrix exponential of the plant augmented with the held command, the load and
    # the load's change over the tick (a ramp): its blocks are the sampled matrices.
    m = np.zeros((6, 6))
    m[:3, :3] = a * dt
    m[:3, 3] = b[:, 0] * dt
    m[:3, 4] = b[:, 1] * dt
    m[4, 5] = 1.0
    e = expm(m)
    ramp = e[:3, 5]
    return SampledPlant(a=e[:3, :3], bu=e[:3, 3], bd0=e[:3, 4] - ramp, bd1=ramp, period_s=dt)


def delayed_plant(plant: PlantModel, period_s: float, delay_s: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`sample` with the command delayed by ``delay_s`` (s: the valve's dead time and any
    output delay): ``(a, bu, bd0, bd1)`` on ``[x, x', p, u[k-1], ..., u[k-q]]``, the past
    commands the delay needs (none without one)."""
    sp = sample(plant, period_s)
    if delay_s <= 0.0:
        return sp.a, sp.bu, sp.bd0, sp.bd1
    a_c, b_c = continuous(plant)
    g0, g1, l = delayed_command(a_c, b_c[:, 0], period_s, delay_s)
    q = l + (1 if np.any(g1) else 0)
    n = 3 + q
    a = np.zeros((n, n))
    a[:3, :3] = sp.a
    bu = np.zeros(n)
    # u[k-l] through g0 and u[k-l-1] through g1; u[k-j] is state 3 + j - 1.
    if l == 0:
        bu[:3] = g0
    else:
        a[:3, 2 + l] = g0
    if np.any(g1):
        a[:3, 3 + l] = g1
    if q:
        bu[3] = 1.0
    for j in range(1, q):
        a[3 + j, 2 + j] = 1.0  # the command a tick older
    bd0 = np.r_[sp.bd0, np.zeros(q)]
    bd1 = np.r_[sp.bd1, np.zeros(q)]
    return a, bu, bd0, bd1


@njit(cache=True)
def simulate(a: np.ndarray, b: np.ndarray, w: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``y[k] = c x[k]``, ``x[k+1] = a x[k] + b w[k]`` from ``x[0] = 0``; ``w`` is (N, inputs), y (N, outputs)."""
    n = a.shape[0]
    steps = w.shape[0]
    y = np.empty((steps, c.shape[0]))
    x = np.zeros(n)
    xn = np.zeros(n)
    for k in range(steps):
        for r in range(c.shape[0]):
            acc = 0.0
            for j in range(n):
                acc += c[r, j] * x[j]
            y[k, r] = acc
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += a[i, j] * x[j]
            for j in range(w.shape[1]):
                acc += b[i, j] * w[k, j]
            xn[i] = acc
        for i in range(n):
            x[i] = xn[i]
    return y


def load_inputs(d: np.ndarray) -> np.ndarray:
    """The first-order hold's inputs ``(d[k], d[k+1])`` of a load sampled at ``N + 1`` ticks: (N, 2)."""
    d = np.asarray(d, dtype=float)
    return np.stack([d[:-1], d[1:]], axis=1)


def loop_margins(open_loop: Callable[[np.ndarray], np.ndarray], period_s: float, stable: bool) -> dict[str, float]:
    """Gain and phase margins of a discrete loop ``L(e^{j w T})`` (negative feedback: 1 + L).

    ``open_loop`` maps angles ``theta = w T`` (rad, 0 < theta <= pi) to L; ``stable``:
    whether the loop closed as it is is stable. The gain margin is the smallest factor
    above 1 that puts L through -1 (dB; inf when none); a loop that is only conditionally
    stable also has a *lower* gain margin, the largest factor below 1 that does (dB,
    negative; NaN when none). The phase margin is the least phase change, lag or lead,
    that puts L through -1 at one of its gain crossovers (deg; negative when the loop is
    unstable, NaN when |L| never crosses 1): with several crossovers a loop can be stable
    with L above the negative real axis at one of them, where a lead, not a lag,
    destabilises it. The delay margin is the least added delay that does (s: at each gain
    crossover the lag that takes L to -1 over its frequency; NaN without a crossover, 0
    when unstable). The sensitivity's peak is the largest ``|1 / (1 + L)|`` on the grid, with
    its frequency. Frequencies in Hz.
    """
    dt = float(period_s)
    # From 1e-6 of the Nyquist angle (a fraction of a hertz at any loop rate) to pi, log-spaced
    # (about 500 a decade: crossings closer than that would be a loop no law here makes);
    # each crossing is then refined to machine precision.
    theta = np.logspace(-6, math.log10(math.pi), 3_500)
    theta[-1] = math.pi
    lw = open_loop(theta)
    out = {"gain_margin_dB": math.inf, "phase_crossover_Hz": math.nan,
           "lower_gain_margin_dB": math.nan, "lower_phase_crossover_Hz": math.nan,
           "phase_margin_deg": math.nan, "gain_crossover_Hz": math.nan, "delay_margin_s": math.nan}
    sens = 1.0 / np.abs(1.0 + lw)
    i_peak = int(np.argmax(sens))
    out["sensitivity_peak"] = float(sens[i_peak])
    out["sensitivity_peak_Hz"] = float(theta[i_peak] / (2 * math.pi * dt))

    def at(th: float) -> complex:
        return complex(open_loop(np.array([th]))[0])

    mag = np.abs(lw)
    phase_crossings: list[float] = []
    im = lw.imag
    for i in np.nonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)[0]:
        th = brentq(lambda t: at(t).imag, theta[i], theta[i + 1], xtol=1e-14)
        if at(th).real < 0:
            phase_crossings.append(th)
    if lw[-1].real < 0 and abs(lw[-1].imag) <= 1e-9 * mag[-1]:
        phase_crossings.append(math.pi)  # the Nyquist frequency, where L is real
    upper = [(1.0 / abs(at(th)), th) for th in phase_crossings if abs(at(th)) < 1.0]
    lower = [(1.0 / abs(at(th)), th) for th in phase_crossings if abs(at(th)) > 1.0]
    if upper:
        k, th = min(upper)
        out["gain_margin_dB"] = 20.0 * math.log10(k)
        out["phase_crossover_Hz"] = th / (2 * math.pi * dt)
    if lower:
        k, th = max(lower)
        out["lower_gain_margin_dB"] = 20.0 * math.log10(k)
        out["lower_phase_crossover_Hz"] = th / (2 * math.pi * dt)
    logmag = np.log(mag)
    gaps, delays = [], []
    for i in np.nonzero(np.sign(logmag[:-1]) * np.sign(logmag[1:]) < 0)[0]:
        th = brentq(lambda t: math.log(abs(at(t))), theta[i], theta[i + 1], xtol=1e-14)
        angle = math.degrees(np.angle(at(th)))
        # Angle from L to -1 along the unit circle, deg (0 .. 180).
        gaps.append((180.0 - abs(angle), th))
        # The lag (clockwise) that takes L to -1, over the crossover's angular frequency.
        delays.append(math.radians((angle + 180.0) % 360.0) / (th / dt))
    if gaps:
        gap, th = min(gaps)
        out["phase_margin_deg"] = gap if stable else -gap
        out["gain_crossover_Hz"] = th / (2 * math.pi * dt)
        out["delay_margin_s"] = min(delays) if stable else 0.0
    return out


def pole_table(z: np.ndarray, period_s: float) -> list[dict[str, float]]:
    """Each pole (upper half plane and real ones), largest magnitude first: z, |z|, the
    equivalent continuous pole's frequency (Hz, |ln z| / 2 pi T) and damping (-Re s / |s|).
    A pole at the origin (a tick of delay, a state known exactly) has no continuous
    equivalent: frequency inf, damping 1 (it is gone after one tick)."""
    rows = []
    for p in sorted((complex(v) for v in z if v.imag >= -1e-12 * max(abs(v), 1.0)), key=abs, reverse=True):
        if abs(p) < 1e-9:
            rows.append({"re": 0.0, "im": 0.0, "magnitude": abs(p), "frequency_Hz": math.inf, "damping": 1.0})
            continue
        s = complex(np.log(p)) / period_s
        rows.append({"re": p.real, "im": p.imag, "magnitude": abs(p), "frequency_Hz": abs(s) / (2 * math.pi),
                     "damping": -s.real / abs(s) if abs(s) > 0 else math.nan})
    return rows
