"""Reynolds and friction against closed-form solutions (flat films, Rayleigh step, squeeze)."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from model import ModelConfig, Problem, solve, stiffness_damping
from model.fluid import dowson_uniform
from model.reynolds import assemble, psor

RI, RO, MU = 0.03, 0.06, 0.933e-3


def flat(**op):
    """A flat film (no taper), isoviscous, full film."""
    return ModelConfig(
        bearing=dict(taper_angle_deg=0.0),
        operating=op,
        solver=dict(thermal=False, cavitation="full_film", pressure_tolerance=1e-12),
    )


def test_hydrostatic_annulus_pressure_load_and_flow():
    ps, h = 20e3, 50e-6
    pr = Problem.from_config(flat(speed_rad_s=0.0, supply_pressure_Pa=ps, film_thickness_m=h))
    res = solve(pr)
    exact = ps * np.log(RO / pr.r) / math.log(RO / RI)
    # Cell-centre values of the log profile: second-order, 41 cells -> below 1e-3 of p_s.
    assert np.max(np.abs(res.pressure_Pa - exact[:, None])) < 1e-3 * ps
    load = math.pi * ps * ((RO**2 - RI**2) / (2 * math.log(RO / RI)) - RI**2)
    assert res.load_N == pytest.approx(load, rel=1e-4)
    assert res.total_force_N == pytest.approx(load + math.pi * RI**2 * ps, rel=1e-4)
    flow = 2 * math.pi * h**3 * ps / (12 * MU * math.log(RO / RI))
    assert res.flow_in_m3_s == pytest.approx(flow, rel=2e-4)  # second order, 41 cells
    assert res.flow_out_m3_s == pytest.approx(res.flow_in_m3_s, rel=1e-9)  # mass balance


def test_couette_friction_torque_of_flat_film():
    h, w = 40e-6, 500.0
    res = solve(Problem.from_config(flat(speed_rad_s=w, supply_pressure_Pa=0.0, film_thickness_m=h)))
    torque = MU * w * 2 * math.pi * (RO**4 - RI**4) / (4 * h)
    # Midpoint rule of r^3 on 41 cells: relative error ~ (dr/r)^2 / 8 < 1e-4.
    assert res.friction_torque_Nm == pytest.approx(torque, rel=2e-4)
    assert res.power_loss_W == pytest.approx(torque * w, rel=2e-4)
    assert np.max(np.abs(res.pressure_Pa)) < 1e-6  # a flat film in pure shear carries no pressure


def test_squeeze_film_damping_of_flat_annulus():
    h = 50e-6
    pr = Problem.from_config(flat(speed_rad_s=0.0, supply_pressure_Pa=0.0, film_thickness_m=h))
    base = solve(pr)
    k, b = stiffness_damping(pr, base)
    # p = c r^2/4 + A ln(r/RO) - c RO^2/4, c = 12 mu hdot / h^3, p(RI) = p(RO) = 0.
    c = 12 * MU / h**3  # per unit squeeze velocity
    a = -c * (RO**2 - RI**2) / (4 * math.log(RO / RI))
    w, _ = quad(lambda r: (c * (r**2 - RO**2) / 4 + a * math.log(r / RO)) * 2 * math.pi * r, RI, RO)
    assert b == pytest.approx(-w, rel=3e-3)  # second-order error on 41 radial cells
    assert abs(k) < 1e-6 * b * 1e3  # flat hydrostatic film with no speed: no stiffness


def test_rayleigh_step_on_a_cell_face_is_exact():
    """1-D step (radial faces switched off, grooves at p=0): exact on 8 cells."""
    n, length_rad, r0, u_over_r = 8, 0.4, 0.05, 500.0
    h1, h2 = 90e-6, 30e-6
    h = np.where(np.arange(n) < 3, h1, h2)[None, :]
    f0, f1, f2 = dowson_uniform(h, np.full(h.shape, MU))
    dth = length_rad / n
    gth, cth, gr = assemble(f2, f1 / f0, np.array([r0]), 1.0, dth, u_over_r, True)
    gr[:] = 0.0
    p = np.zeros((1, n))
    psor(gth, cth, gr, np.ones((1, n)), 0.0, 0.0, 0.0, True, 0.0, False, 0.0, 1.5, 1e-15, 100000, p)
    l1, l2 = 3 * dth * r0, 5 * dth * r0
    u = u_over_r * r0
    p_step = 6 * MU * u * (h1 - h2) * l1 * l2 / (h1**3 * l2 + h2**3 * l1)
    x = (np.arange(n) + 0.5) * dth * r0
    exact = np.where(x < l1, p_step * x / l1, p_step * (l1 + l2 - x) / l2)
    assert np.allclose(p[0], exact, rtol=1e-10, atol=1e-9 * p_step)
