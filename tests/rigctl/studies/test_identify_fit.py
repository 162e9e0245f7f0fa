"""The response surface and the fit of ``rigctl study identify`` on synthetic figures.

The figures follow simple laws with a known answer: the ATHB's peak-to-peak falls as 1/K
and grows with A_D, its power loss goes as 1/h with the set point; the THB's figures grow
with A_D and with its supply pressure. The fit must find the valve gain and the set
point those laws put at the targets, and say that a parameter nothing depends on is not
pinned down.
"""
from __future__ import annotations

import numpy as np
import pytest

from rigctl.studies.paper.claims import AMPLITUDES_N, measured, with_targets
from rigctl.studies.identify.fit import Design, Surface, fit, interp
from rigctl.studies.identify.space import Grid, Point

A = np.asarray(AMPLITUDES_N)
K = (1e5, 2e5, 4e5, 8e5)
RATES = (5000.0, 20000.0)
SP = (90e-6, 110e-6, 130e-6, 150e-6)
P = (1000.0, 3000.0, 5000.0)


def athb_pp(k, sp):
    return 4e-6 * (3e5 / k) * (A / 25.0) * (1 + 0.1 * (sp - 110e-6) / 110e-6)


def athb_W(sp):
    return 40.0 * 100e-6 / sp * (1 + 0.002 * A / 25)


def thb_pp(p):
    return (20e-6 + 0.45e-6 * A) * (1 + p / 20e3)


def thb_W(p):
    return (40.0 + 0.3 * A) * (1 - p / 50e3)


def design(nominal=Point(2e5, 20000.0, 110e-6, 3000.0, 0.5)) -> Design:
    g = Grid(K, RATES, SP, P, (0.5,))
    sp0 = nominal.set_point_m
    cpp = np.array([[athb_pp(k, sp0) for _ in RATES] for k in K])
    cW = np.array([[athb_W(sp0) for _ in RATES] for _ in K])
    # The slower loop is unstable at the two largest gains: holes in the surface.
    cpp[2:, 0] = np.nan
    cW[2:, 0] = np.nan
    return Design(g, nominal, cpp, cW, np.array([athb_pp(nominal.valve_gain_Pa_per_V, s) for s in SP]),
                  np.array([athb_W(s) for s in SP]), np.array([thb_pp(p) for p in P]), np.array([thb_W(p) for p in P]))


def test_interp_keeps_a_node_next_to_a_hole_and_does_not_bridge_it():
    fp = np.array([[1.0], [np.nan], [3.0]])
    y = interp(np.array([0.0, 0.5, 1.0, 2.0]), [0.0, 1.0, 2.0], fp)[:, 0]
    assert y[0] == 1.0 and np.isnan(y[1]) and np.isnan(y[2]) and y[3] == 3.0


def test_the_surface_reproduces_its_nodes_and_the_separable_law_between_them():
    s = Surface(design())
    at = s.at(Point(3e5, 20000.0, 130e-6, 3000.0, 0.5))
    # K = 3e5 lies between nodes: log-log interpolation of a 1/K law is exact.
    assert at["athb_pp_m"] == pytest.approx(athb_pp(3e5, 130e-6), rel=1e-9)
    assert at["thb_W"] == pytest.approx(thb_W(3000.0))
    assert at["athb_W"] == pytest.approx(athb_W(130e-6), rel=1e-9)


def targets_at(truth: Point) -> dict[str, float]:
    v = measured(thb_pp(truth.passive_supply_pressure_Pa), thb_W(truth.passive_supply_pressure_Pa),
                 athb_pp(truth.valve_gain_Pa_per_V, truth.set_point_m), athb_W(truth.set_point_m))
    return {k: float(x) for k, x in v.items()}


def test_the_fit_recovers_the_valve_gain_and_set_point_that_meet_the_targets():
    truth = Point(2.8e5, 20000.0, 122e-6, 3000.0, 0.5)
    f = fit(design(), with_targets(targets_at(truth)))
    # Mesh steps: 6 % in K, 1.5 um in set point; the laws are exact on the surface.
    assert f.estimate.valve_gain_Pa_per_V == pytest.approx(truth.valve_gain_Pa_per_V, rel=0.07)
    assert f.estimate.set_point_m == pytest.approx(truth.set_point_m, abs=2e-6)
    assert f.J_min < 0.1
    assert f.intervals["valve_gain_Pa_per_V"]["verdict"] == "pinned down"
    assert f.intervals["set_point_m"]["verdict"] == "pinned down"


def test_a_rate_that_changes_nothing_is_bounded_only_by_stability_and_the_fastest_is_kept():
    truth = Point(5e5, 20000.0, 122e-6, 3000.0, 0.5)
    f = fit(design(), with_targets(targets_at(truth)))
    # At 5 kHz the gains that meet the targets tripped: only 20 kHz is consistent.
    assert f.intervals["rate_hz"]["consistent"] == [20000.0]
    truth = Point(1.5e5, 20000.0, 122e-6, 3000.0, 0.5)
    f = fit(design(), with_targets(targets_at(truth)))
    assert f.intervals["rate_hz"]["consistent"] == [5000.0, 20000.0]
    assert f.estimate.rate_hz == 20000.0


def test_a_parameter_nothing_depends_on_is_not_pinned_down_and_kept_at_its_nominal_value():
    d = design(Point(2e5, 20000.0, 110e-6, 1000.0, 0.5))
    # A THB whose figures do not change with its supply pressure.
    d.thb_pp = np.array([thb_pp(3000.0)] * len(P))
    d.thb_W = np.array([thb_W(3000.0)] * len(P))
    f = fit(d, with_targets(targets_at(Point(2.8e5, 20000.0, 122e-6, 3000.0, 0.5))))
    iv = f.intervals["passive_supply_pressure_Pa"]
    assert iv["open_low"] and iv["open_high"] and iv["verdict"].startswith("not pinned down")
    assert "passive_supply_pressure_Pa" in f.held and f.estimate.passive_supply_pressure_Pa == 1000.0
    # The others are still found.
    assert f.estimate.valve_gain_Pa_per_V == pytest.approx(2.8e5, rel=0.07)
