"""The film table against the full solver: error bound, slopes, extrapolation, spec checks.

Error bound (stated in docs/sim.md): on the coarse test table below, at 40 random
points of the envelope (seed 7; h log-uniform, p_s uniform, hdot asinh-spread over
+-0.05 m/s, so the squeeze term is in), the error relative to max(|F|, 1 N) has a
median below 0.2 %, is below 1 % at 90 % of the points and below 2 % at every point
(measured: 7.3e-4, 2.2e-3, 3.3e-3); the largest errors sit where a fast-opening film
has just fully cavitated (a kink of F(hdot)).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.film_cache import load_or_build
from model.film_table import FilmTableSpec
from model.table_build import reference_force
from model import ModelConfig, Problem

FLOOR_N = 1.0
MEDIAN_BOUND = 0.002
P90_BOUND = 0.01
MAX_BOUND = 0.02


@pytest.fixture(scope="module")
def coarse_model() -> ModelConfig:
    return ModelConfig(solver=dict(n_r=21, n_theta=32))


@pytest.fixture(scope="module")
def spec() -> FilmTableSpec:
    return FilmTableSpec(n_h=17, n_p=7, n_v=25, h_min_m=8e-6, h_max_m=1e-3)


@pytest.fixture(scope="module")
def table(tmp_path_factory, coarse_model, spec):
    return load_or_build(coarse_model, spec, cache_dir=tmp_path_factory.mktemp("cache"), progress=False)


def test_error_against_full_solver_with_squeeze(table, coarse_model, spec):
    pr = Problem.from_config(coarse_model)
    rng = np.random.default_rng(7)
    errs = []
    for _ in range(40):
        h = math.exp(rng.uniform(math.log(spec.h_min_m), math.log(spec.h_max_m)))
        p = rng.uniform(0.0, spec.supply_pressure_max_Pa)
        v = float(np.clip(2.5e-4 * math.sinh(rng.uniform(-1, 1) * math.asinh(0.05 / 2.5e-4)), -0.05, 0.05))
        f_ref, _ = reference_force(pr, h, p, v, 500.0)
        errs.append(abs(table.force(h, p, v) - f_ref) / max(abs(f_ref), FLOOR_N))
    errs = np.array(errs)
    assert np.median(errs) < MEDIAN_BOUND, errs
    assert np.percentile(errs, 90) < P90_BOUND, errs
    assert errs.max() < MAX_BOUND, errs


def test_slopes_match_finite_differences(table):
    h, p, v = 60e-6, 8000.0, 2e-3
    f, f_h, f_v = table.force_and_slopes(h, p, v)
    dh, dv = 1e-9, 1e-6
    assert f_h == pytest.approx((table.force(h + dh, p, v) - table.force(h - dh, p, v)) / (2 * dh), rel=1e-3)
    assert f_v == pytest.approx((table.force(h, p, v + dv) - table.force(h, p, v - dv)) / (2 * dv), rel=1e-3)
    assert f_h < 0 and f_v < 0  # stiffness and damping positive


def test_extrapolation_is_continuous_and_sensible(table, spec):
    p = 5000.0
    lo, hi = spec.h_min_m, spec.h_max_m
    assert table.force(lo * (1 - 1e-9), p) == pytest.approx(table.force(lo, p), rel=1e-6)
    assert table.force(hi * (1 + 1e-9), p) == pytest.approx(table.force(hi, p), rel=1e-6)
    assert table.force(0.5 * lo, p) > table.force(lo, p)  # keeps rising below the table
    f_hs = table.hydrostatic_N[0] + table.hydrostatic_N[1] * p
    assert table.force(1.0, p) == pytest.approx(f_hs, rel=1e-4)  # thick film: hydrostatic
    # Closing faster than tabulated: linear in hdot, the force keeps growing.
    assert table.force(20e-6, p, -5.0) > table.force(20e-6, p, -1.0) > table.force(20e-6, p, 0.0)


def test_progress_callback_and_bad_spec(tmp_path, coarse_model):
    calls = []
    load_or_build(coarse_model, FilmTableSpec.quick(n_h=5, n_p=4, n_v=5), use_cache=False,
                  progress=lambda done, total: calls.append((done, total)))
    assert calls[-1] == (20, 20)
    with pytest.raises(ValueError, match="n_v"):
        FilmTableSpec(n_v=10)
    with pytest.raises(ValueError, match="h_min_m"):
        FilmTableSpec(h_min_m=1e-3, h_max_m=1e-4)
