"""The full-state-feedback bound: the best gap peak-to-peak an LQR state feedback reaches
against the load on the sampled linear plant, knowing the state exactly but not the load.

The state feedback acts on ``[x, x', p, z]`` (gap deviation, gap rate, supply pressure,
``z`` the integral of the gap deviation; plus the command on its way to the valve with one
sample of output delay), sampled exactly at the loop period
(:func:`rigctl.control.sampled.sample`), with the cost per unit time

    (x / 1 um)^2 + (z / (1 um x integral_time_s))^2 + (K_sv u / effort_Pa_per_um)^2

(``effort_Pa_per_um``: the supply pressure that costs as much as a micrometre of gap
error, as the observer law's weight). The load is the configured profile less its
long-run mean (the operating point carries the mean; the integral holds it, slowly:
``integral_time_s`` = 1 s is far slower than the paper's 8 Hz, so it does not act on
the oscillation). Sweeping the effort weight up to the cheap-control limit gives the
bound for (a) no and (b) one sample of output delay.

It bounds **static** state feedback that does not know the load: a law that estimates
the load (the observer law) and cancels it can do better, and so can a feedback with
an integral weighted to act at the load's own frequencies (a dynamic law too).
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from rigctl.control.observer_design import PlantModel
from rigctl.control.sampled import load_inputs, sample, simulate

#: Effort weights of the sweep, Pa of supply pressure per um of gap error: from a
#: sluggish loop to the cheap-control limit (half decades).
EFFORTS_PA_PER_UM: tuple[float, ...] = tuple(float(v) for v in np.logspace(3.0, 9.0, 13))
#: Integral time of the integral state's weight, s (slow: it holds the mean, nothing else).
INTEGRAL_TIME_S = 1.0
#: The sweep's limit is reached where the p-p is within this fraction of its last value.
LIMIT_TOLERANCE = 0.01

# Scales of the states in the Riccati equation (um, mm/s, kPa, um s, V): in SI the
# weights span twenty decades at the cheap-control end.
_SCALE = np.array([1e-6, 1e-3, 1e3, 1e-6, 1.0])


def solve_dare(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, tol: float = 1e-13,
               max_iterations: int = 200) -> np.ndarray:
    """The stabilising solution X of ``X = A'XA - A'XB (R + B'XB)^-1 B'XA + Q`` by the
    structure-preserving doubling algorithm (quadratic convergence).

    numpy's small products and solves only: scipy's ``solve_discrete_are`` calls BLAS
    routines that, where BLAS runs several threads (``OPENBLAS_NUM_THREADS`` above 1; rigctl sets 1),
    cost milliseconds each on a loaded machine, and the bound solves one equation per
    effort weight.

    Raises:
        ValueError: no convergence (no stabilising solution).
    """
    n = a.shape[0]
    eye = np.eye(n)
    ak, gk, hk = a, b @ np.linalg.solve(r, b.T), q
    for _ in range(max_iterations):
        w = eye + gk @ hk
        wa = np.linalg.solve(w, ak)
        wg = np.linalg.solve(w, gk)
        h1 = hk + ak.T @ hk @ wa
        gk = gk + ak @ wg @ ak.T
        ak = ak @ wa
        done = np.linalg.norm(h1 - hk) <= tol * np.linalg.norm(h1)
        hk = h1
        if done:
            return 0.5 * (hk + hk.T)
    raise ValueError(f"the Riccati iteration did not converge in {max_iterations} steps")


def augmented_plant(plant: PlantModel, period_s: float, delay: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, Bw)`` of the sampled plant on ``s = [x, x', p, z (, u_prev)]`` (SI):
    ``s[k+1] = A s[k] + B u[k] + Bw (d[k], d[k+1])``."""
    dt = float(period_s)
    sp = sample(plant, dt)
    n = 4 + delay
    a = np.zeros((n, n))
    a[:3, :3] = sp.a
    a[3, 0] = dt       # z[k+1] = z[k] + dt x[k]
    a[3, 3] = 1.0
    b = np.zeros(n)
    if delay:
        a[:3, 4] = sp.bu
        b[4] = 1.0
    else:
        b[:3] = sp.bu
    bw = np.zeros((n, 2))
    bw[:3, 0] = sp.bd0
    bw[:3, 1] = sp.bd1
    return a, b, bw


def feedback_gains(a: np.ndarray, b: np.ndarray, period_s: float, valve_gain_Pa_per_V: float, effort_Pa_per_um: float,
                   integral_time_s: float = INTEGRAL_TIME_S) -> np.ndarray:
    """LQR gains ``K`` (``u = -K s``, SI) on the plant of :func:`augmented_plant` for this effort weight.

    Raises:
        ValueError: the Riccati equation has no stabilising solution.
    """
    dt = float(period_s)
    n = a.shape[0]
    s = _SCALE[:n]
    a_s = a * (1.0 / s)[:, None] * s[None, :]
    b_s = b / s
    q = np.zeros((n, n))
    q[0, 0] = 1.0
    q[3, 3] = 1.0 / integral_time_s ** 2
    r = np.array([[(valve_gain_Pa_per_V / effort_Pa_per_um) ** 2]])
    try:
        p = solve_dare(a_s, b_s[:, None], q * dt, r * dt)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"state-feedback bound: no stabilising LQR at effort {effort_Pa_per_um:g} Pa/um ({exc})") \
            from None
    k_s = np.linalg.solve(r * dt + b_s[None, :] @ p @ b_s[:, None], b_s[None, :] @ p @ a_s)[0]
    return k_s / s


def bound(plant: PlantModel, period_s: float, delay: int, load_N: np.ndarray, settle_ticks: int,
          efforts_Pa_per_um: Sequence[float] = EFFORTS_PA_PER_UM, integral_time_s: float = INTEGRAL_TIME_S
          ) -> dict[str, Any]:
    """The bound with ``delay`` (0 or 1) samples of output delay, over the effort sweep,
    under the load deviation ``load_N`` (N, at N + 1 ticks), the p-p taken after ``settle_ticks``.

    Returns ``peak_to_peak_m`` (the least over the sweep) and its ``effort_Pa_per_um``;
    ``limit_m``, the cheap-control limit (the p-p at the largest weight), and
    ``limit_effort_Pa_per_um``, the least weight within :data:`LIMIT_TOLERANCE` of it;
    the ``sweep`` as (effort, p-p) pairs (p-p NaN where no stabilising feedback exists).
    """
    a, b, bw = augmented_plant(plant, period_s, delay)
    w = load_inputs(load_N)
    out_row = np.eye(1, a.shape[0])
    sweep = []
    for e in efforts_Pa_per_um:
        pp = math.nan
        try:
            k = feedback_gains(a, b, period_s, plant.valve_gain_Pa_per_V, e, integral_time_s)
        except ValueError:
            k = None
        if k is not None:
            acl = a - np.outer(b, k)
            if np.max(np.abs(np.linalg.eigvals(acl))) < 1.0:
                pp = float(np.ptp(simulate(acl, bw, w, out_row)[settle_ticks:, 0]))
        sweep.append((float(e), pp))
    finite = [(e, pp) for e, pp in sweep if math.isfinite(pp)]
    out: dict[str, Any] = {"delay_ticks": delay, "peak_to_peak_m": math.nan, "effort_Pa_per_um": math.nan,
                           "limit_m": math.nan, "limit_effort_Pa_per_um": math.nan, "sweep": sweep}
    if finite:
        best_e, best = min(finite, key=lambda r: r[1])
        limit = finite[-1][1]
        out.update(peak_to_peak_m=best, effort_Pa_per_um=best_e, limit_m=limit,
                   limit_effort_Pa_per_um=next(e for e, pp in finite if pp <= limit * (1.0 + LIMIT_TOLERANCE)))
    return out
