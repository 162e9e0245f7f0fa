"""The plant fitted to its measured frequency response: the valve and the rotor on its film.

The model is the law's (:class:`rigctl.control.observer_design.PlantModel`), per unit of
rotor mass, with the command delayed by the valve's dead time (SI)::

    x'' = -(K/m) x - (B/m) x' + (G/m) p          the rotor on the film at the operating point
    T p' = -p + K_sv u(t - tau_d)                 the servovalve

sampled exactly as the loop drives it: the command held over each tick (a zero-order
hold), its delay the modified z-transform (:func:`rigctl.control.observer_design.delayed_command`).
Its six parameters are fitted by weighted nonlinear least squares, each measured point
weighted by the inverse of its variance over the realizations, from several starts, in two
stages: the valve's ``K_sv, T, tau_d`` to the pressure's response per volt of command alone
(the transducer measures it directly), then the film's ``K/m, B/m, G/m`` to the gap's with
the valve held. Fitted together, whatever the gap's response does not fit (its probe noise
fed back, the film's nonlinearity under the load) would pull the valve's parameters too.
An excitation of the valve moves the rotor only through the film's force, so the response
fixes the film's stiffness, damping and force per pascal per unit mass: ``K``, ``B`` and
``G`` follow from a mass given, not measured (``mass_determined = false`` in plant.toml).

Standard errors: the covariance ``s^2 (J^T J)^-1`` at the solution, ``s^2`` the weighted
residual's chi-square per degree of freedom (at least 1), on log parameters (a relative
error) but for the dead time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
from scipy.optimize import least_squares

from rigctl.control.observer_design import PlantModel, delayed_command
from rigctl.studies.plant.response import Response

#: The fitted parameters, in the order of the fit's vector.
NAMES = ("valve_gain_Pa_per_V", "valve_time_constant_s", "valve_dead_time_s", "stiffness_per_kg", "damping_per_kg",
         "force_per_Pa_per_kg")
#: The longest dead time the fit considers, s.
MAX_DEAD_TIME_S = 0.01


@dataclass(frozen=True)
class PlantFit:
    """The fitted plant: values and standard errors by :data:`NAMES`, and the fit's quality."""

    values: dict[str, float]
    standard_errors: dict[str, float]
    chi2_per_dof: float
    rms_relative_residual: dict[str, float]   # "gap", "pressure": rms |H - model| / |model|
    dof: int
    model_gap: np.ndarray                     # the fitted model's responses at the lines
    model_pressure: np.ndarray

    def plant(self, mass_kg: float, gap_m: float) -> PlantModel:
        """The law's plant model: the fit with the mass ``mass_kg`` (kg) at the gap ``gap_m`` (m)."""
        v = self.values
        return PlantModel(mass_kg=mass_kg, stiffness_N_per_m=v["stiffness_per_kg"] * mass_kg,
                          damping_Ns_per_m=v["damping_per_kg"] * mass_kg,
                          force_per_Pa_m2=v["force_per_Pa_per_kg"] * mass_kg,
                          valve_gain_Pa_per_V=v["valve_gain_Pa_per_V"], valve_time_constant_s=v["valve_time_constant_s"],
                          gap_m=gap_m, valve_dead_time_s=v["valve_dead_time_s"])


def model_response(values: dict[str, float] | np.ndarray, frequencies_Hz: np.ndarray, period_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The model's sampled responses at ``frequencies_Hz``: gap per volt (m/V), pressure per volt (Pa/V)."""
    ksv, tsv, dead, a0, a1, b0 = (values[n] for n in NAMES) if isinstance(values, dict) else values
    a = np.array([[0.0, 1.0, 0.0], [-a0, -a1, b0], [0.0, 0.0, -1.0 / tsv]])
    b = np.array([0.0, 0.0, ksv / tsv])
    phi = sla.expm(a * period_s)
    g0, g1, l = delayed_command(a, b, period_s, dead)
    z = np.exp(2j * math.pi * np.asarray(frequencies_Hz, dtype=float) * period_s)
    m = z[:, None, None] * np.eye(3)[None] - phi[None]
    rhs = (g0[None, :] + g1[None, :] / z[:, None]) * (z ** -l)[:, None]
    x = np.linalg.solve(m, rhs[..., None])[..., 0]
    return x[:, 0], x[:, 2]


def _sigma(h: np.ndarray, var: np.ndarray) -> np.ndarray:
    """Standard deviation of each measured point: its variance over the realizations, floored
    at 0.1 % of its size (a single realization, or a point of no measured spread: 2 %)."""
    s = np.sqrt(np.where(np.isfinite(var), var, (0.02 * np.abs(h)) ** 2))
    return np.maximum(s, 1e-3 * np.abs(h) + 1e-300)


def fit_plant(resp: Response, period_s: float, start: PlantModel) -> PlantFit:
    """Fit the model to ``resp`` (sampled at ``period_s``), starting from the plant ``start``.

    Raises:
        ValueError: fewer measured lines than parameters.
    """
    f = resp.frequencies_Hz
    if 2 * f.size < len(NAMES) + 1:
        raise ValueError(f"the response has {f.size} lines: too few to fit {len(NAMES)} parameters")
    sx, sp = _sigma(resp.gap, resp.gap_var), _sigma(resp.pressure, resp.pressure_var)
    m = start.mass_kg
    film0 = np.array([math.log(start.stiffness_N_per_m / m), math.log(start.damping_Ns_per_m / m),
                      math.log(start.force_per_Pa_m2 / m)])

    def values(valve: np.ndarray, film: np.ndarray) -> np.ndarray:
        return np.array([math.exp(valve[0]), math.exp(valve[1]), valve[2], *np.exp(film)])

    def stage(res: Any, starts: list[np.ndarray], lo: np.ndarray, hi: np.ndarray, scale: np.ndarray) -> Any:
        best = None
        for q0 in starts:
            r = least_squares(res, q0, bounds=(lo, hi), x_scale=scale, xtol=1e-12, ftol=1e-12, gtol=1e-12,
                              max_nfev=2000)
            if best is None or r.cost < best.cost:
                best = r
        return best

    # 1. The valve, from the pressure's response: its gain from the lowest line, where its lag
    # is least; its time constant and dead time from several starts.
    def valve_res(q: np.ndarray) -> np.ndarray:
        _, hp = model_response(values(q, film0), f, period_s)
        e = (resp.pressure - hp) / sp
        return np.concatenate([e.real, e.imag])

    k0 = math.log(max(abs(resp.pressure[0]), 1e-12))
    t0 = math.log(start.valve_time_constant_s)
    starts = [np.array([k0, t0 + math.log(tf), dead]) for tf in (0.5, 1.0, 2.0)
              for dead in (0.0, 0.5 * period_s, 2.0 * period_s)]
    rv = stage(valve_res, starts, np.array([-np.inf, -np.inf, 0.0]), np.array([np.inf, np.inf, MAX_DEAD_TIME_S]),
               np.array([1.0, 1.0, period_s]))

    # 2. The film per unit mass, from the gap's response through that valve.
    def film_res(q: np.ndarray) -> np.ndarray:
        hx, _ = model_response(values(rv.x, q), f, period_s)
        e = (resp.gap - hx) / sx
        return np.concatenate([e.real, e.imag])

    starts = [film0 + np.array([math.log(kf), math.log(bf), 0.0]) for kf in (0.5, 1.0, 2.0) for bf in (0.5, 1.0, 2.0)]
    rf = stage(film_res, starts, np.full(3, -np.inf), np.full(3, np.inf), np.ones(3))

    def standard_errors(r: Any) -> tuple[np.ndarray, float, int]:
        dof = max(1, r.fun.size - r.x.size)
        chi2 = 2.0 * r.cost / dof
        try:
            cov = np.linalg.inv(r.jac.T @ r.jac) * max(chi2, 1.0)
        except np.linalg.LinAlgError:
            cov = np.full((r.x.size, r.x.size), math.inf)
        return np.sqrt(np.clip(np.diag(cov), 0.0, math.inf)), chi2, dof

    se_v, chi2_v, dof_v = standard_errors(rv)
    se_f, chi2_f, dof_f = standard_errors(rf)
    vals = values(rv.x, rf.x)
    se = vals * np.r_[se_v, se_f]
    se[2] = se_v[2]
    dof = dof_v + dof_f
    chi2 = (chi2_v * dof_v + chi2_f * dof_f) / dof
    hx, hp = model_response(vals, f, period_s)
    rel = {"gap": float(np.sqrt(np.mean(np.abs(resp.gap - hx) ** 2 / np.abs(hx) ** 2))),
           "pressure": float(np.sqrt(np.mean(np.abs(resp.pressure - hp) ** 2 / np.abs(hp) ** 2)))}
    return PlantFit(values=dict(zip(NAMES, map(float, vals))), standard_errors=dict(zip(NAMES, map(float, se))),
                    chi2_per_dof=float(chi2), rms_relative_residual=rel, dof=int(dof), model_gap=hx,
                    model_pressure=hp)
