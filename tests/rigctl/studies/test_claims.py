"""The paper's claims as numbers: what each measures, residuals, the objective."""
from __future__ import annotations

import numpy as np
import pytest

from rigctl.studies.paper.claims import CLAIM_KEYS, PAPER_CLAIMS, measured, objective, residuals, with_targets

THB_PP = np.array([30e-6, 37e-6, 44e-6, 52e-6])
THB_W = np.array([48.0, 51.0, 55.0, 61.0])


def test_a_constant_athb_meets_the_constancy_claims_and_its_reduction_is_best_at_the_largest_amplitude():
    v = measured(THB_PP, THB_W, np.full(4, 6e-6), np.full(4, 31.0))
    assert v["athb_oscillation_constant"] == 0.0 and v["athb_power_constant"] == 0.0
    # "up to": the best over A_D, here at 75 N where the THB oscillates most.
    assert v["oscillation_up_to"] == pytest.approx(1 - 6 / 52)
    assert v["oscillation_more_than"] == pytest.approx(np.mean(1 - 6e-6 / THB_PP))
    assert v["power_less"] == pytest.approx(np.mean(1 - 31.0 / THB_W))
    assert v["thb_oscillation_grows"] == pytest.approx(7e-6 / THB_PP.mean())


def test_an_athb_growing_like_the_thb_has_a_growth_ratio_of_one_and_a_shrinking_thb_is_penalised():
    v = measured(THB_PP, THB_W, THB_PP / 2, np.full(4, 31.0))
    assert v["athb_oscillation_constant"] == pytest.approx(0.5)
    r = residuals(measured(THB_PP[::-1], THB_W, THB_PP / 2, np.full(4, 31.0)))
    assert r["thb_oscillation_grows"] < 0  # a shortfall of the lower bound
    r_ok = residuals(v)
    assert r_ok["thb_oscillation_grows"] == 0.0 and r_ok["thb_power_grows"] == 0.0


def test_residuals_are_scaled_by_the_tolerance_and_bounds_count_only_a_shortfall():
    c = {x.key: x for x in PAPER_CLAIMS}
    v = {k: np.array(0.0) for k in CLAIM_KEYS}
    v.update(oscillation_up_to=np.array(0.90), oscillation_more_than=np.array(0.95), power_less=np.array(0.37))
    r = residuals(v)
    assert r["oscillation_up_to"] == pytest.approx((0.90 - 0.85) / c["oscillation_up_to"].tolerance)
    assert r["oscillation_more_than"] == 0.0  # above its bound: no penalty
    assert r["power_less"] == pytest.approx(-0.05 / c["power_less"].tolerance)
    assert objective(r) == pytest.approx(sum(float(x) ** 2 for x in r.values()))


def test_grids_broadcast_and_a_tripped_run_makes_its_claims_not_evaluable():
    athb = np.array([[5e-6, 6e-6, 7e-6, 9e-6], [5e-6, np.nan, 7e-6, 9e-6]])
    j = objective(residuals(measured(THB_PP, THB_W, athb, np.full((2, 4), 31.0))))
    assert j.shape == (2,) and np.isfinite(j[0]) and np.isnan(j[1])


def test_targets_can_be_replaced_by_key_and_an_unknown_key_is_named():
    c = with_targets({"power_less": 0.3})
    assert {x.key: x.target for x in c}["power_less"] == 0.3
    with pytest.raises(ValueError, match="'power_lost'.*allowed"):
        with_targets({"power_lost": 0.3})
