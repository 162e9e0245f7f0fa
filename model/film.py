"""Thermo-hydrodynamic solve of the film: Reynolds <-> energy <-> viscosity.

The outer iteration follows the paper: solve Reynolds (1) with the current viscosity
field, the energy equation (2) with the resulting flow, update the viscosity from the
temperature, and stop when the load capacity changes by less than ``tolerance``
(relative) between iterations. Then derive the outputs: load capacity (pads only,
as the paper defines it) and total axial force (with the central chamber), flows,
friction torque and power loss, extremes, stiffness and damping by perturbation, and
the equilibrium film thickness for a given load.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import brentq

from model.energy import dissipation, solve_energy
from model.fluid import dowson_uniform, viscosity
from model.problem import Problem
from model.reynolds import assemble, face_fluxes, jfo_sor, pressure_gradients, psor

#: Film parameter h_min / roughness below which the film is taken as mixed lubrication.
MIN_FILM_PARAMETER = 3.0
_ENERGY_TOL_K = 1e-7


class EquilibriumError(ValueError):
    """No film thickness carries the requested load at this supply pressure."""


class FilmSolutionError(ValueError):
    """The film has no solution at this operating point with this fluid (the THD iteration
    heats the film until its viscosity vanishes: a fluid far too thick for the speed)."""


@dataclass
class SolveResult:
    """Fields and integral quantities of one film solve (SI; temperatures in deg C).

    Fields are per pad, shape (n_r, n_theta) on the cell centres of :class:`Problem`.
    """

    pressure_Pa: np.ndarray
    temperature_C: np.ndarray
    film_fraction: np.ndarray
    viscosity_Pa_s: np.ndarray
    gap_m: np.ndarray
    film_thickness_m: float
    supply_pressure_Pa: float
    squeeze_velocity_m_s: float
    speed_rad_s: float
    load_N: float
    chamber_force_N: float
    total_force_N: float
    flow_in_m3_s: float
    flow_out_m3_s: float
    friction_torque_Nm: float
    power_loss_W: float
    max_pressure_Pa: float
    max_temperature_C: float
    min_film_m: float
    film_parameter: float
    mixed_lubrication: bool
    iterations: int
    sweeps: int
    converged: bool
    stiffness_N_per_m: float | None = None
    damping_Ns_per_m: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Scalar outputs as a JSON-ready dict."""
        keys = (
            "film_thickness_m supply_pressure_Pa squeeze_velocity_m_s speed_rad_s load_N "
            "chamber_force_N total_force_N flow_in_m3_s flow_out_m3_s friction_torque_Nm "
            "power_loss_W stiffness_N_per_m damping_Ns_per_m max_pressure_Pa max_temperature_C "
            "min_film_m film_parameter mixed_lubrication iterations sweeps converged"
        ).split()
        out: dict[str, Any] = {}
        for k in keys:
            v = getattr(self, k)
            out[k] = v if isinstance(v, (bool, type(None))) else (int(v) if isinstance(v, (int, np.integer)) else float(v))
        out.update(self.extra)
        return out


def _initial_pressure(problem: Problem, p_s: float, p_a: float) -> np.ndarray:
    """The flat hydrostatic annulus: p = p_a + (p_s - p_a) ln(R_out/r) / ln(R_out/R_in)."""
    b = problem.config.bearing
    prof = p_a + (p_s - p_a) * np.log(b.r_out_m / problem.r) / math.log(b.r_out_m / b.r_in_m)
    return np.repeat(prof[:, None], problem.theta.size, axis=1)


def solve(
    problem: Problem,
    *,
    film_thickness_m: float | None = None,
    supply_pressure_Pa: float | None = None,
    squeeze_velocity_m_s: float | None = None,
    speed_rad_s: float | None = None,
    thermal: bool | None = None,
    viscosity_Pa_s: np.ndarray | None = None,
    initial: SolveResult | None = None,
) -> SolveResult:
    """Solve the film at an operating point (defaults from ``problem.config.operating``).

    Args:
        problem: the discretised bearing.
        film_thickness_m: land film thickness h0, m.
        supply_pressure_Pa: chamber pressure (gauge), Pa.
        squeeze_velocity_m_s: dh0/dt, m/s.
        speed_rad_s: runner speed, rad/s.
        thermal: solve the energy equation (THD); default from ``solver.thermal``.
        viscosity_Pa_s: a frozen viscosity field (one Reynolds solve, no energy solve).
        initial: a previous result to start from (pressure, temperature).
    """
    cfg = problem.config
    op, fl, sv = cfg.operating, cfg.fluid, cfg.solver
    h0 = op.film_thickness_m if film_thickness_m is None else film_thickness_m
    p_s = op.supply_pressure_Pa if supply_pressure_Pa is None else supply_pressure_Pa
    hdot = op.squeeze_velocity_m_s if squeeze_velocity_m_s is None else squeeze_velocity_m_s
    omega = op.speed_rad_s if speed_rad_s is None else speed_rad_s
    thermal = sv.thermal if thermal is None else thermal
    if not h0 > 0:
        raise ValueError(f"operating.film_thickness_m = {h0}: must be > 0")
    p_a = op.ambient_pressure_Pa
    grooved = cfg.bearing.pad_boundary == "groove"
    p_g = p_s if cfg.bearing.groove_pressure == "supply" else p_a
    cav = sv.cavitation == "reynolds"
    jfo = sv.cavitation == "jfo"
    p_cav = sv.cavitation_pressure_Pa
    ts = fl.supply_temperature_C
    rho_c = fl.density_kg_m3 * fl.heat_capacity_J_per_kgK

    h = problem.gap(h0)
    if initial is not None:
        p = initial.pressure_Pa.copy()
        temp = initial.temperature_C.copy()
        theta = initial.film_fraction.copy()
    else:
        p = _initial_pressure(problem, p_s, p_a)
        temp = np.full(h.shape, ts)
        theta = np.ones(h.shape)
    frozen = viscosity_Pa_s is not None
    if frozen:
        mu = np.ascontiguousarray(viscosity_Pa_s, dtype=float)
        thermal = False
    elif thermal:
        mu = viscosity(temp, fl.viscosity_Pa_s, fl.viscosity_temperature_coeff_per_K, ts)
    else:
        mu = np.full(h.shape, fl.viscosity_Pa_s)
        temp = np.full(h.shape, ts)

    load_prev = math.nan
    dt_last = math.inf
    sweeps_total = 0
    iterations = 0
    converged = False
    reynolds_ok = True
    while True:
        iterations += 1
        f0, f1, f2 = dowson_uniform(h, mu)
        ratio = f1 / f0
        gth, cth, gr = assemble(f2, ratio, problem.r, problem.dr, problem.dtheta, omega, grooved)
        if jfo:
            n, ok = jfo_sor(
                gth, cth, gr, problem.area, hdot, p_s, p_a, grooved, p_g, p_cav,
                problem.omega_sor, sv.pressure_tolerance, sv.max_sweeps, p, theta,
            )
        else:
            n, ok = psor(
                gth, cth, gr, problem.area, hdot, p_s, p_a, grooved, p_g, cav, p_cav,
                problem.omega_sor, sv.pressure_tolerance, sv.max_sweeps, p,
            )
        sweeps_total += n
        reynolds_ok = ok
        load = problem.pads * float(np.sum(p * problem.area))
        qth, qr = face_fluxes(gth, cth, gr, p, p_s, p_a, grooved, p_g, theta)
        dpr, dpt = pressure_gradients(f2, ratio * theta, problem.r, problem.dr, problem.dtheta, omega, p, qth, qr)
        if not thermal:
            converged = ok
            break
        scale = max(abs(load), abs(load + problem.chamber_area_m2 * p_s), 1e-9)
        # The paper's criterion (change of load), and the temperature field settled too:
        # with under-relaxation the load can stall while the temperature still moves.
        t_tol = sv.tolerance * (1.0 + float(temp.max()) - ts)
        if iterations > 1 and abs(load - load_prev) <= sv.tolerance * scale and dt_last <= t_tol and ok:
            converged = True
            break
        if iterations >= sv.max_iterations:
            break
        load_prev = load
        heat = dissipation(h, mu, problem.r, omega, dpr, dpt, problem.area, theta)
        t_new = temp.copy()
        solve_energy(qth, qr, heat, rho_c, ts, sv.carry_over, _ENERGY_TOL_K, 2000, t_new)
        dt_last = float(np.max(np.abs(t_new - temp)))
        temp = temp + sv.thermal_relaxation * (t_new - temp)
        mu = viscosity(temp, fl.viscosity_Pa_s, fl.viscosity_temperature_coeff_per_K, ts)
        if not (np.all(np.isfinite(temp)) and float(mu.min()) > 0.0):
            raise FilmSolutionError(
                f"fluid.viscosity_Pa_s = {fl.viscosity_Pa_s:g}: the film heats without bound at h0 = {h0 * 1e6:.3g} um, "
                f"{omega:g} rad/s (its temperature past {float(np.nanmax(temp)):.3g} degC, its viscosity to 0): "
                "no thermal solution; allowed: a fluid the film can carry at this speed (a thinner one, a lower "
                "operating.speed_rad_s, or solver.thermal = false)")

    chamber = problem.chamber_area_m2 * p_s
    nr, nt = p.shape
    flow_in = problem.pads * float(qr[0].sum())
    flow_out = problem.pads * float(qr[nr].sum() + qth[:, nt].sum() - qth[:, 0].sum())
    # Shear on the runner (y = 0): tau = omega r / F0 + (F1/F0) dp/(r dtheta); a ruptured
    # film (JFO) shears only its liquid share theta.
    tau = theta * omega * problem.r[:, None] / f0 + ratio * dpt
    torque = problem.pads * float(np.sum(tau * problem.r[:, None] * problem.area))
    h_min = float(h.min())
    rough = cfg.bearing.roughness_m
    lam = h_min / rough if rough > 0 else math.inf
    return SolveResult(
        pressure_Pa=p,
        temperature_C=temp,
        film_fraction=theta,
        viscosity_Pa_s=mu,
        gap_m=h,
        film_thickness_m=h0,
        supply_pressure_Pa=p_s,
        squeeze_velocity_m_s=hdot,
        speed_rad_s=omega,
        load_N=load,
        chamber_force_N=chamber,
        total_force_N=load + chamber,
        flow_in_m3_s=flow_in,
        flow_out_m3_s=flow_out,
        friction_torque_Nm=torque,
        power_loss_W=torque * omega,
        max_pressure_Pa=float(p.max()),
        max_temperature_C=float(temp.max()),
        min_film_m=h_min,
        film_parameter=lam,
        mixed_lubrication=bool(lam < MIN_FILM_PARAMETER),
        iterations=iterations,
        sweeps=sweeps_total,
        converged=bool(converged and reynolds_ok),
    )


def stiffness_damping(problem: Problem, base: SolveResult, rel_step: float = 1e-3) -> tuple[float, float]:
    """Axial stiffness K = -dW/dh0 (N/m) and damping B = -dW/d(dh0/dt) (N s/m).

    Central differences of the total force about ``base`` with its viscosity field
    frozen (the film's temperature cannot follow a vibration). Steps: ``rel_step``
    times h0, and ``rel_step`` times h0 * max(omega, 1 rad/s) for the squeeze velocity.
    """
    h0 = base.film_thickness_m
    common = dict(
        supply_pressure_Pa=base.supply_pressure_Pa,
        speed_rad_s=base.speed_rad_s,
        viscosity_Pa_s=base.viscosity_Pa_s,
        initial=base,
    )
    dh = rel_step * h0
    wp = solve(problem, film_thickness_m=h0 + dh, squeeze_velocity_m_s=base.squeeze_velocity_m_s, **common)
    wm = solve(problem, film_thickness_m=h0 - dh, squeeze_velocity_m_s=base.squeeze_velocity_m_s, **common)
    k = -(wp.total_force_N - wm.total_force_N) / (2 * dh)
    dv = rel_step * h0 * max(base.speed_rad_s, 1.0)
    vp = solve(problem, film_thickness_m=h0, squeeze_velocity_m_s=base.squeeze_velocity_m_s + dv, **common)
    vm = solve(problem, film_thickness_m=h0, squeeze_velocity_m_s=base.squeeze_velocity_m_s - dv, **common)
    b = -(vp.total_force_N - vm.total_force_N) / (2 * dv)
    base.stiffness_N_per_m = k
    base.damping_Ns_per_m = b
    return k, b


def equilibrium(
    problem: Problem,
    load_N: float,
    *,
    supply_pressure_Pa: float | None = None,
    h_bounds_m: tuple[float, float] = (0.5e-6, 2e-3),
    xtol_rel: float = 1e-6,
) -> SolveResult:
    """The film thickness h0 at which the total axial force (pads + chamber) equals ``load_N``.

    The hydrodynamic part of the force grows without bound as h0 -> 0 and vanishes as
    h0 -> infinity, where only the hydrostatic part remains; so an equilibrium exists
    exactly when that hydrostatic force is below the load (and above it at the
    thinnest film considered). Raises :class:`EquilibriumError` otherwise.
    """
    p_s = problem.config.operating.supply_pressure_Pa if supply_pressure_Pa is None else supply_pressure_Pa
    lo, hi = h_bounds_m
    state: dict[str, SolveResult] = {}

    def residual(log_h: float) -> float:
        res = solve(problem, film_thickness_m=math.exp(log_h), supply_pressure_Pa=p_s, initial=state.get("last"))
        state["last"] = res
        return res.total_force_N - load_N

    g_hi = residual(math.log(hi))
    if g_hi >= 0:
        f_hs = g_hi + load_N
        hint = ""
        if p_s > 0 and f_hs > 0:
            hint = f"; lower operating.supply_pressure_Pa below about {p_s * load_N / f_hs:.4g} Pa"
        raise EquilibriumError(
            f"no equilibrium for a load of {load_N} N at operating.supply_pressure_Pa = {p_s}: "
            f"the hydrostatic force alone ({f_hs:.4g} N, at h0 = {hi} m) exceeds the load{hint}"
        )
    state.pop("last")
    g_lo = residual(math.log(lo))
    if g_lo <= 0:
        raise EquilibriumError(
            f"no equilibrium for a load of {load_N} N at operating.supply_pressure_Pa = {p_s}: "
            f"even at h0 = {lo} m the film carries only {g_lo + load_N:.4g} N"
        )
    log_h = brentq(residual, math.log(lo), math.log(hi), xtol=xtol_rel, rtol=1e-12, maxiter=200)
    res = solve(problem, film_thickness_m=math.exp(log_h), supply_pressure_Pa=p_s, initial=state.get("last"))
    return res
