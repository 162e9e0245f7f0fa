"""The batched frozen-viscosity solves of the film table against the node-by-node solver.

Tolerances: the batched and the single solves stop at the same SOR test (largest update
below 1e-8 of the pressure scale) from the same start, so their forces agree to the
solver's own convergence error, about 1e-7 relative; 2e-6 is asserted.
"""
from __future__ import annotations

import numpy as np
import pytest

from model import ModelConfig, Problem
from model.film import solve
from model.reynolds import assemble, psor
from model.squeeze_nodes import friction_torque, psor_batch, squeeze_nodes

REL = 2e-6
SPEED = 500.0


def _nodes(cfg: ModelConfig, h: float, p_s: float, hdot: np.ndarray):
    pr = Problem.from_config(cfg)
    b, sv = cfg.bearing, cfg.solver
    base = solve(pr, film_thickness_m=h, supply_pressure_Pa=p_s, speed_rad_s=SPEED)
    p_g = p_s if b.groove_pressure == "supply" else 0.0
    out = squeeze_nodes(pr.gap(h), base.viscosity_Pa_s, pr.r, pr.dr, pr.dtheta, pr.area, SPEED,
                        b.pad_boundary == "groove", hdot, p_s, 0.0, p_g, sv.cavitation == "reynolds",
                        sv.cavitation_pressure_Pa, pr.omega_sor, sv.pressure_tolerance, sv.max_sweeps,
                        base.pressure_Pa, pr.pads, pr.chamber_area_m2)
    return pr, base, out


@pytest.mark.parametrize("sets", [
    {},
    {"bearing": {"pad_boundary": "groove", "groove_pressure": "supply"}},
    {"solver": {"cavitation": "full_film"}},
])
@pytest.mark.parametrize("h, p_s", [(12e-6, 3000.0), (300e-6, 40e3)])
def test_batched_solves_match_the_solver(sets, h, p_s):
    cfg = ModelConfig(solver={"n_r": 21, "n_theta": 32, **sets.get("solver", {})},
                      bearing=sets.get("bearing", {}))
    # Closing and opening, slow and fast (cavitating) relative to h omega.
    hdot = h * SPEED * np.array([-2.0, -0.3, -0.02, 0.01, 0.1, 0.5, 3.0])
    pr, base, (force, power, sweeps, ok) = _nodes(cfg, h, p_s, hdot)
    assert ok.all() and (sweeps > 0).all()
    for k, v in enumerate(hdot):
        ref = solve(pr, film_thickness_m=h, supply_pressure_Pa=p_s, squeeze_velocity_m_s=float(v), speed_rad_s=SPEED,
                    viscosity_Pa_s=base.viscosity_Pa_s, initial=base)
        assert force[k] == pytest.approx(ref.total_force_N, rel=REL, abs=1e-6)
        assert power[k] == pytest.approx(ref.power_loss_W, rel=REL)
    assert np.all(np.diff(force) < 0)  # opening faster always lowers the force (positive damping)


def test_friction_torque_is_the_solvers():
    cfg = ModelConfig(solver={"n_r": 21, "n_theta": 32})
    pr = Problem.from_config(cfg)
    res = solve(pr, film_thickness_m=40e-6, supply_pressure_Pa=5000.0, speed_rad_s=SPEED)
    gap, mu = pr.gap(40e-6), res.viscosity_Pa_s
    f0, f1, f2 = gap / mu, gap * gap / (2 * mu), gap ** 3 / (12 * mu)
    gth, cth, _ = assemble(f2, f1 / f0, pr.r, pr.dr, pr.dtheta, SPEED, False)
    torque = friction_torque(res.pressure_Pa, gth, cth, f0, f1, f2, pr.r, pr.dtheta, pr.dr, SPEED, False, 0.0,
                             pr.pads)
    assert torque == pytest.approx(res.friction_torque_Nm, rel=1e-12)


def test_a_right_hand_side_does_not_depend_on_its_batch():
    cfg = ModelConfig(solver={"n_r": 21, "n_theta": 32})
    pr = Problem.from_config(cfg)
    res = solve(pr, film_thickness_m=30e-6, supply_pressure_Pa=5000.0, speed_rad_s=SPEED)
    gap, mu = pr.gap(30e-6), res.viscosity_Pa_s
    f0, f1, f2 = gap / mu, gap * gap / (2 * mu), gap ** 3 / (12 * mu)
    gth, cth, gr = assemble(f2, f1 / f0, pr.r, pr.dr, pr.dtheta, SPEED, False)
    hdot = np.array([-0.01, 2e-4, 0.003, 0.04])
    args = (pr.area, 5000.0, 0.0, False, 0.0, True, 0.0, pr.omega_sor, 1e-8, 50000)
    many = np.repeat(res.pressure_Pa[None], hdot.size, axis=0)
    psor_batch(gth, cth, gr, pr.area, hdot, *args[1:], many)
    one = res.pressure_Pa[None].copy()
    psor_batch(gth, cth, gr, pr.area, hdot[2:3], *args[1:], one)
    np.testing.assert_array_equal(one[0], many[2])
    # ... and it is the single solver's solution to within the convergence tolerance.
    single = res.pressure_Pa.copy()
    psor(gth, cth, gr, pr.area, float(hdot[2]), 5000.0, 0.0, False, 0.0, True, 0.0, pr.omega_sor, 1e-8, 50000,
         single)
    assert np.abs(single - one[0]).max() < 1e-6 * np.abs(single).max()
