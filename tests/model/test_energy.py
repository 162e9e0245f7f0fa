"""Energy equation (2): closed-form temperature rise, global energy balance, well-posedness."""
import math

import numpy as np
import pytest

from model import ModelConfig, Problem, solve
from model.energy import dissipation, solve_energy
from model.fluid import dowson_uniform
from model.reynolds import assemble, face_fluxes, pressure_gradients, psor

MU, RHO, CP, TS = 0.933e-3, 997.5, 4181.0, 23.0


@pytest.mark.parametrize("kappa", [0.0, 0.5, 0.9])
def test_couette_ring_temperature_rise_with_carry_over(kappa):
    """Flat film, no pressure: each ring heats by 2 mu w r^2 Theta / (rho c h^2) per pad,
    and the carry-over mixing gives T_max - Ts = dT_pad / (1 - kappa) exactly."""
    h, w = 40e-6, 500.0
    cfg = ModelConfig(
        bearing=dict(taper_angle_deg=0.0),
        fluid=dict(viscosity_temperature_coeff_per_K=0.0),
        operating=dict(speed_rad_s=w, supply_pressure_Pa=0.0, film_thickness_m=h),
        solver=dict(cavitation="full_film", carry_over=kappa, tolerance=1e-10),
    )
    pr = Problem.from_config(cfg)
    res = solve(pr)
    theta_pad = 2 * math.pi / 6
    rise = 2 * MU * w * pr.r**2 * theta_pad / (RHO * CP * h**2)
    assert np.allclose(res.temperature_C.max(axis=1) - TS, rise / (1 - kappa), rtol=1e-6)
    # Upwind cells carry their outflow temperature: linear rise along the pad.
    n = pr.theta.size
    t_lead = TS + kappa * rise / (1 - kappa)
    expected = t_lead[:, None] + rise[:, None] * (np.arange(1, n + 1) / n)[None, :]
    assert np.allclose(res.temperature_C, expected, rtol=1e-9)


def _fields(cfg):
    pr = Problem.from_config(cfg)
    op = cfg.operating
    h = pr.gap(op.film_thickness_m)
    mu = np.full(h.shape, MU)
    f0, f1, f2 = dowson_uniform(h, mu)
    gth, cth, gr = assemble(f2, f1 / f0, pr.r, pr.dr, pr.dtheta, op.speed_rad_s, False)
    p = np.zeros(h.shape)
    psor(gth, cth, gr, pr.area, 0.0, op.supply_pressure_Pa, 0.0, False, 0.0, False, 0.0, pr.omega_sor, 1e-13, 100000, p)
    qth, qr = face_fluxes(gth, cth, gr, p, op.supply_pressure_Pa, 0.0, False, 0.0, np.ones(p.shape))
    dpr, dpt = pressure_gradients(f2, f1 / f0, pr.r, pr.dr, pr.dtheta, op.speed_rad_s, p, qth, qr)
    heat = dissipation(h, mu, pr.r, op.speed_rad_s, dpr, dpt, pr.area, np.ones(h.shape))
    return pr, qth, qr, heat


@pytest.mark.parametrize("ps", [0.0, 20e3])
def test_global_energy_balance_full_film(ps):
    """Heat generated = heat carried out at R_in/R_out + heat lost by mixing at the pad boundary."""
    kappa = 0.8
    cfg = ModelConfig(operating=dict(supply_pressure_Pa=ps), solver=dict(cavitation="full_film"))
    pr, qth, qr, heat = _fields(cfg)
    t = np.full(heat.shape, TS)
    _, ok = solve_energy(qth, qr, heat, RHO * CP, TS, kappa, 1e-12, 5000, t)
    assert ok
    out = np.sum(np.maximum(-qr[0], 0) * (t[0] - TS)) + np.sum(np.maximum(qr[-1], 0) * (t[-1] - TS))
    # Across the boundary face the upstream cell is the trailing one (flux > 0) or the leading one.
    q0 = qth[:, 0]
    t_up = np.where(q0 > 0, t[:, -1], t[:, 0])
    mixing = np.sum(np.abs(q0) * (1 - kappa) * (t_up - TS))
    assert RHO * CP * (out + mixing) == pytest.approx(heat.sum(), rel=1e-6)


def test_well_posed_without_supply_pressure_and_strict_periodicity_is_bounded():
    """At p_s = 0 streamlines can close around the ring; carry_over < 1 keeps T finite."""
    for kappa in (0.9, 0.99):
        cfg = ModelConfig(operating=dict(supply_pressure_Pa=0.0, film_thickness_m=20e-6), solver=dict(carry_over=kappa))
        res = solve(Problem.from_config(cfg))
        assert res.converged
        assert np.all(np.isfinite(res.temperature_C))
        assert res.temperature_C.min() >= TS - 1e-9
        assert res.max_temperature_C < 100.0
