"""An excitation added to the valve command: a random-phase multisine, for identification
and for measuring the closed loop's sensitivity on the rig.

The signal (V) is a sum of cosines on a grid of ``df = 1 / period_s``::

    r(t) = sum_l a_l cos(2 pi f_l (t - t0) + phi_lm)      t0 <= t < t0 + M * segment_s

where the realization ``m = floor((t - t0) / segment_s)`` (each ``segment_s`` long, a whole
number of periods) draws its own phases ``phi_lm``: the average over realizations turns what
the plant's nonlinearity adds at the excited lines into a variance one can see, instead of a
bias one cannot (Pintelon & Schoukens, *System Identification*, the robust method). The
lines are log-spaced bins of the grid, none on a multiple of ``skip_every`` (with the period
a whole number of the load's periods, its lines and their harmonics fall on those bins,
and are not mistaken for the response to the excitation).

The tick adds ``r`` to the command of every mode while it drives the valve, before the
limiter (:func:`excitation_at`, over the arena's ``exc`` table and the ``P_EXC_*`` slots of
:mod:`rigctl.control.layout`); the recorded ``valve_voltage_V`` holds the sum, and
:meth:`Multisine.at` gives ``r`` again from the recorded times.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from rigctl.control import layout as L

#: Most lines and realizations the tick's table holds.
EXC_LINES = 64
EXC_REALIZATIONS = 8


@dataclass(frozen=True)
class Multisine:
    """A random-phase multisine (SI: s, Hz, V).

    Attributes:
        bins: the excited bins of the grid ``1 / period_s`` (ascending).
        amplitude_V: each line's amplitude, V.
        phases_rad: (realizations, lines) phases.
        period_s: the grid's period, s.
        periods: periods in one realization (the first is the plant's transient).
        start_s: when the first realization starts, s (loop time).
    """

    bins: np.ndarray
    amplitude_V: np.ndarray
    phases_rad: np.ndarray
    period_s: float
    periods: int
    start_s: float

    @property
    def frequencies_Hz(self) -> np.ndarray:
        return self.bins / self.period_s

    @property
    def realizations(self) -> int:
        return int(self.phases_rad.shape[0])

    @property
    def segment_s(self) -> float:
        return self.periods * self.period_s

    @property
    def end_s(self) -> float:
        return self.start_s + self.realizations * self.segment_s

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """``r(t)`` at the times ``t_s`` (s), V (0 outside the excitation)."""
        t = np.asarray(t_s, dtype=float)
        tau = t - self.start_s
        m = np.floor(tau / self.segment_s).astype(int)
        on = (tau >= 0.0) & (m < self.realizations)
        out = np.zeros_like(t)
        if np.any(on):
            ph = self.phases_rad[m[on]]  # (n, lines)
            out[on] = np.sum(self.amplitude_V * np.cos(2 * math.pi * self.frequencies_Hz * tau[on, None] + ph), axis=1)
        return out


def log_bins(f_min_Hz: float, f_max_Hz: float, lines: int, period_s: float, skip_every: int = 0) -> np.ndarray:
    """About ``lines`` distinct bins of the grid ``1 / period_s``, log-spaced from ``f_min_Hz`` to
    ``f_max_Hz``, none a multiple of ``skip_every`` (0: none skipped); ascending."""
    lo = max(1, math.ceil(f_min_Hz * period_s - 1e-9))
    hi = math.floor(f_max_Hz * period_s + 1e-9)
    if hi < lo:
        raise ValueError(f"no bin of the {1 / period_s:.4g} Hz grid between {f_min_Hz:g} and {f_max_Hz:g} Hz")
    allowed = np.array([b for b in range(lo, hi + 1) if not (skip_every and b % skip_every == 0)])
    if allowed.size <= lines:
        return allowed
    want = np.geomspace(allowed[0], allowed[-1], lines)
    picked: list[int] = []
    for w in want:
        # The nearest allowed bin not taken yet (low frequencies are dense in a log grid).
        order = np.argsort(np.abs(allowed - w))
        for i in order:
            if int(allowed[i]) not in picked:
                picked.append(int(allowed[i]))
                break
    return np.array(sorted(picked))


def multisine(rms_V: float, f_min_Hz: float, f_max_Hz: float, lines: int, period_s: float, periods: int,
              realizations: int, start_s: float, seed: int = 0, skip_every: int = 0) -> Multisine:
    """A random-phase multisine of total rms ``rms_V`` (V) spread evenly over its lines.

    Raises:
        ValueError: a parameter out of range (the message names it).
    """
    for name, v in (("rms_V", rms_V), ("period_s", period_s), ("f_min_Hz", f_min_Hz), ("f_max_Hz", f_max_Hz)):
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"excitation {name} = {v!r}; allowed: a finite number > 0")
    if not 1 <= lines <= EXC_LINES:
        raise ValueError(f"excitation lines = {lines}; allowed: 1 .. {EXC_LINES}")
    if not 1 <= realizations <= EXC_REALIZATIONS:
        raise ValueError(f"excitation realizations = {realizations}; allowed: 1 .. {EXC_REALIZATIONS}")
    if periods < 2:
        raise ValueError(f"excitation periods = {periods}; allowed: >= 2 (the first is the plant's transient)")
    bins = log_bins(f_min_Hz, f_max_Hz, lines, period_s, skip_every)
    rng = np.random.default_rng(seed)
    phases = rng.uniform(0.0, 2 * math.pi, (realizations, bins.size))
    amp = np.full(bins.size, rms_V * math.sqrt(2.0 / bins.size))
    return Multisine(bins=bins, amplitude_V=amp, phases_rad=phases, period_s=float(period_s), periods=int(periods),
                     start_s=float(start_s))


def load_excitation(P: np.ndarray, exc: np.ndarray, ms: Multisine | None) -> None:
    """Write a multisine into the tick's parameters and table (None: no excitation)."""
    exc[:] = 0.0
    if ms is None:
        P[L.P_EXC_N] = 0.0
        return
    n = ms.bins.size
    exc[:n, 0] = ms.frequencies_Hz
    exc[:n, 1] = ms.amplitude_V
    exc[:n, 2:2 + ms.realizations] = ms.phases_rad.T
    P[L.P_EXC_T0] = ms.start_s
    P[L.P_EXC_SEG] = ms.segment_s
    P[L.P_EXC_REAL] = ms.realizations
    P[L.P_EXC_N] = n


@njit(cache=True, error_model="numpy")
def excitation_at(P: np.ndarray, exc: np.ndarray, t: float) -> float:
    """The excitation at loop time ``t`` (s), V: 0 without one, before its start and after its end."""
    n = int(P[L.P_EXC_N])
    if n == 0:
        return 0.0
    tau = t - P[L.P_EXC_T0]
    seg = P[L.P_EXC_SEG]
    if tau < 0.0 or tau >= seg * P[L.P_EXC_REAL]:
        return 0.0
    m = int(tau / seg)
    acc = 0.0
    for i in range(n):
        acc += exc[i, 1] * math.cos(2.0 * math.pi * exc[i, 0] * tau + exc[i, 2 + m])
    return acc
