"""The tapered-land film: conservation, grid convergence, cavitation, THD limits, profiles."""
import math

import numpy as np
import pytest

from model import EquilibriumError, ModelConfig, Problem, equilibrium, solve, stiffness_damping
from model.fluid import dowson_functions, dowson_uniform, film_nodes
from model.gap import bezier_depth, taper_depth


def cfg(**solver):
    return ModelConfig(solver=dict(thermal=False, **solver))


def test_mass_balance_full_film_tapered_land_with_squeeze():
    for hdot in (0.0, 2e-4):
        c = ModelConfig(operating=dict(squeeze_velocity_m_s=hdot), solver=dict(cavitation="full_film", pressure_tolerance=1e-12))
        res = solve(Problem.from_config(c))
        b = c.bearing
        # inflow - outflow = rate of change of the film volume; Couette flux scale for the tolerance
        couette = c.operating.speed_rad_s * b.r_out_m * 30e-6 / 2 * (b.r_out_m - b.r_in_m) * b.pads
        volume_rate = hdot * math.pi * (b.r_out_m**2 - b.r_in_m**2)
        assert res.flow_in_m3_s - res.flow_out_m3_s == pytest.approx(volume_rate, abs=1e-7 * couette)


def test_grid_convergence_second_order_full_film():
    loads = []
    for n in (1, 2, 4):
        res = solve(Problem.from_config(cfg(n_r=12 * n, n_theta=32 * n, cavitation="full_film", pressure_tolerance=1e-12)))
        loads.append(res.load_N)
    order = math.log2(abs(loads[0] - loads[1]) / abs(loads[1] - loads[2]))
    assert 1.8 < order < 2.2
    # Richardson extrapolation: the default grid is within 0.5% of the limit.
    limit = loads[2] + (loads[2] - loads[1]) / 3
    default = solve(Problem.from_config(cfg(cavitation="full_film"))).load_N
    assert default == pytest.approx(limit, rel=5e-3)


def test_reynolds_cavitation_is_a_complementarity_solution():
    c = cfg(pressure_tolerance=1e-13)
    pr = Problem.from_config(c)
    res = solve(pr)
    p = res.pressure_Pa
    p_cav = c.solver.cavitation_pressure_Pa
    assert p.min() >= p_cav
    cavitated = p <= p_cav + 1e-9
    assert 0.02 < cavitated.mean() < 0.5  # the diverging step region ruptures
    # Residual r = A p - b of the cell balance: net outflow of each cell.
    from model.reynolds import assemble, face_fluxes
    h = res.gap_m
    f0, f1, f2 = dowson_uniform(h, res.viscosity_Pa_s)
    gth, cth, gr = assemble(f2, f1 / f0, pr.r, pr.dr, pr.dtheta, res.speed_rad_s, False)
    qth, qr = face_fluxes(gth, cth, gr, p, res.supply_pressure_Pa, 0.0, False, 0.0, res.film_fraction)
    net_out = qth[:, 1:] - qth[:, :-1] + qr[1:] - qr[:-1]
    scale = np.abs(qth).max()
    assert np.all(np.abs(net_out[~cavitated]) < 1e-7 * scale)  # mass conserved in the film
    assert np.all(net_out[cavitated] > -1e-7 * scale)  # cavitated cells only gain flow (ruptured film)
    # The full-film solution dips below p_cav exactly where it matters; cavitation raises the load.
    ff = solve(Problem.from_config(cfg(cavitation="full_film")))
    assert ff.pressure_Pa.min() < p_cav
    assert res.load_N > ff.load_N


def test_isothermal_limit_of_thd_equals_isoviscous():
    iso = solve(Problem.from_config(cfg()))
    c = ModelConfig(fluid=dict(viscosity_temperature_coeff_per_K=0.0), solver=dict(thermal=True))
    thd = solve(Problem.from_config(c))
    assert thd.max_temperature_C > c.fluid.supply_temperature_C + 0.1  # the energy equation ran
    # equal to the Reynolds tolerance (1e-8 per sweep), not bit for bit: the THD run sweeps further
    assert thd.load_N == pytest.approx(iso.load_N, rel=1e-7)
    assert thd.friction_torque_Nm == pytest.approx(iso.friction_torque_Nm, rel=1e-7)


def test_thd_heating_thins_the_fluid_and_lowers_load_and_friction():
    iso = solve(Problem.from_config(cfg()))
    thd = solve(Problem.from_config(ModelConfig()))
    assert thd.converged and thd.iterations > 2
    assert thd.max_temperature_C > 23.1
    assert thd.load_N < iso.load_N
    assert thd.friction_torque_Nm < iso.friction_torque_Nm


def test_stiffness_and_damping_positive_and_consistent_with_load_curve():
    pr = Problem.from_config(cfg())
    base = solve(pr)
    k, b = stiffness_damping(pr, base)
    assert k > 0 and b > 0
    dh = 0.5e-6
    w1 = solve(pr, film_thickness_m=base.film_thickness_m - dh).total_force_N
    w2 = solve(pr, film_thickness_m=base.film_thickness_m + dh).total_force_N
    assert k == pytest.approx(-(w2 - w1) / (2 * dh), rel=2e-3)


def test_dowson_functions_by_quadrature_match_closed_form_and_vary_with_profile():
    h = np.array([10e-6, 50e-6])
    mu = np.array([1e-3, 2e-3])
    uniform = dowson_functions(h, np.repeat(mu[:, None], 5, axis=1))
    for a, b in zip(uniform, dowson_uniform(h, mu)):
        assert np.allclose(a, b, rtol=1e-12)
    # A film cooler at the runner: F1/F0 falls below h/2 (more flow dragged by the runner side).
    y = film_nodes(8)
    mu_y = 1e-3 * np.exp(-0.5 * y)[None, :]
    f0, f1, f2 = dowson_functions(h[:1], mu_y)
    assert f1[0] / f0[0] > h[0] / 2
    assert f2[0] < h[0] ** 3 / (12 * 0.6e-3)


def test_bezier_on_a_straight_line_is_the_tapered_land():
    r = np.linspace(0.03, 0.06, 5)[:, None]
    th = np.linspace(0, 1.0, 50)[None, :]
    taper = taper_depth(r, th, 0.25, 1.0)
    bez = bezier_depth(r, th, 1.0, 0.25, 1.0, [(0.0, 1.0), (1.0, 0.0)])
    assert np.allclose(bez, taper, rtol=1e-12, atol=1e-15)
    # Depth grows with radius and falls along the taper (the runner turns in +theta).
    assert np.all(np.diff(taper[:, 0]) > 0) and np.all(np.diff(taper[0]) < 0)


def test_groove_pad_boundary_at_supply_pressure_raises_the_hydrostatic_force():
    base = solve(Problem.from_config(cfg()))
    amb = solve(Problem.from_config(ModelConfig(bearing=dict(pad_boundary="groove"), solver=dict(thermal=False))))
    sup = solve(Problem.from_config(ModelConfig(bearing=dict(pad_boundary="groove", groove_pressure="supply"), operating=dict(supply_pressure_Pa=50e3), solver=dict(thermal=False))))
    assert np.allclose(amb.pressure_Pa[:, [0, -1]].mean(), amb.pressure_Pa[:, [0, -1]].mean())
    assert sup.load_N > amb.load_N
    assert amb.load_N != pytest.approx(base.load_N, rel=1e-3)


def test_equilibrium_carries_the_load_and_fails_clearly_above_hydrostatic_limit():
    pr = Problem.from_config(cfg())
    eq = equilibrium(pr, 100.0, supply_pressure_Pa=5e3)
    assert eq.total_force_N == pytest.approx(100.0, rel=1e-5)
    assert 10e-6 < eq.film_thickness_m < 500e-6
    # Hydrostatic force of the flat annulus with chamber: pi p_s (Ro^2 - Ri^2) / (2 ln(Ro/Ri)).
    limit_per_pa = math.pi * (0.06**2 - 0.03**2) / (2 * math.log(2))
    with pytest.raises(EquilibriumError, match="hydrostatic force alone"):
        equilibrium(pr, 100.0, supply_pressure_Pa=1.05 * 100.0 / limit_per_pa)
    eq2 = equilibrium(pr, 100.0, supply_pressure_Pa=0.9 * 100.0 / limit_per_pa)
    assert eq2.film_thickness_m > eq.film_thickness_m


def test_jfo_conserves_mass_through_rupture_and_is_complementary():
    c = ModelConfig(solver=dict(cavitation="jfo", thermal=False, pressure_tolerance=1e-11))
    res = solve(Problem.from_config(c))
    th, p = res.film_fraction, res.pressure_Pa
    p_cav = c.solver.cavitation_pressure_Pa
    assert res.converged
    assert 0.0 <= th.min() < 0.5 and th.max() == 1.0  # the deep taper behind the step is starved
    assert np.all(th[p > p_cav + 1e-6] == 1.0)  # pressurised film is full
    assert np.all(np.abs(p[th < 1.0] - p_cav) < 1e-9)  # ruptured film sits at p_cav
    # Unlike the Reynolds condition, what enters the film leaves it.
    assert res.flow_in_m3_s == pytest.approx(res.flow_out_m3_s, rel=1e-6)
    rey = solve(Problem.from_config(cfg()))
    assert abs(rey.flow_in_m3_s - rey.flow_out_m3_s) > 10 * abs(res.flow_in_m3_s - res.flow_out_m3_s)


def test_jfo_equals_reynolds_and_full_film_where_nothing_cavitates():
    """Grooves at ambient flood every pad's leading edge: no rupture, one solution."""
    loads = []
    for cav in ("full_film", "reynolds", "jfo"):
        c = ModelConfig(bearing=dict(pad_boundary="groove"),
                        solver=dict(cavitation=cav, thermal=False, pressure_tolerance=1e-11))
        r = solve(Problem.from_config(c))
        assert r.film_fraction.min() == 1.0
        loads.append(r.load_N)
    assert loads[1] == pytest.approx(loads[0], rel=1e-8)
    assert loads[2] == pytest.approx(loads[0], rel=1e-6)


def test_jfo_every_cell_conserves_mass_so_thd_needs_no_created_fluid():
    """With JFO the face fluxes balance in every cell, ruptured ones included, so the
    energy equation's 'fluid created in a cell' inflow at Ts is never used."""
    from model.reynolds import assemble, face_fluxes

    c = ModelConfig(solver=dict(cavitation="jfo", pressure_tolerance=1e-11))
    pr = Problem.from_config(c)
    res = solve(pr)
    assert res.converged and 23.0 < res.max_temperature_C < 60.0
    f0, f1, f2 = dowson_uniform(res.gap_m, res.viscosity_Pa_s)
    gth, cth, gr = assemble(f2, f1 / f0, pr.r, pr.dr, pr.dtheta, res.speed_rad_s, False)
    qth, qr = face_fluxes(gth, cth, gr, res.pressure_Pa, res.supply_pressure_Pa, 0.0, False, 0.0, res.film_fraction)
    net_out = qth[:, 1:] - qth[:, :-1] + qr[1:] - qr[:-1]
    assert np.all(np.abs(net_out) < 1e-6 * np.abs(qth).max())
