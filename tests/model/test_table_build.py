"""The film table's build: independent of its thread count, the JFO path, the default
thread count."""
from __future__ import annotations

import os

import numpy as np
import pytest

import model.table_build as table_build
from model import ModelConfig, Problem
from model.film import solve
from model.film_table import FilmTableSpec
from model.table_build import build_table, default_workers

SPEED = 500.0


def test_table_does_not_depend_on_the_thread_count():
    cfg = ModelConfig(solver={"n_r": 21, "n_theta": 32})
    spec = FilmTableSpec.quick(n_h=5, n_p=4, n_v=7)
    a = build_table(cfg, spec, workers=1)
    b = build_table(cfg, spec, workers=3)
    np.testing.assert_array_equal(a.force_N, b.force_N)
    np.testing.assert_array_equal(a.power_loss_W, b.power_loss_W)
    np.testing.assert_array_equal(a.max_temperature_C, b.max_temperature_C)
    assert a.not_converged == b.not_converged == 0


def test_jfo_table_is_built_node_by_node():
    cfg = ModelConfig(solver={"n_r": 21, "n_theta": 32, "cavitation": "jfo"})
    spec = FilmTableSpec.quick(n_h=4, n_p=4, n_v=5)
    table = build_table(cfg, spec, workers=2)
    pr = Problem.from_config(cfg)
    i, j, k = 2, 1, 4  # a fast-opening node
    h, p_s = float(table.h_m[i]), float(table.supply_pressure_Pa[j])
    base = solve(pr, film_thickness_m=h, supply_pressure_Pa=p_s, speed_rad_s=SPEED)
    hdot = h * table.omega_s * np.sinh(table.z[k])
    ref = solve(pr, film_thickness_m=h, supply_pressure_Pa=p_s, squeeze_velocity_m_s=float(hdot), speed_rad_s=SPEED,
                viscosity_Pa_s=base.viscosity_Pa_s, initial=base)
    assert ref.film_fraction.min() < 0.1  # the film has ruptured there
    # The table's THD start came from the node below, the reference's from scratch: the
    # THD tolerance (1e-5 in load) bounds the difference; it is about 1e-8 here.
    assert table.force_N[i, j, k] == pytest.approx(ref.total_force_N, rel=1e-6)


def test_default_workers_are_the_idle_cpus(monkeypatch):
    monkeypatch.setattr(table_build.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    monkeypatch.setattr(table_build, "runnable_elsewhere", lambda: 8)
    monkeypatch.setattr(table_build.os, "getloadavg", lambda: (0.2, 0.1, 0.1))
    assert default_workers() == 4
    monkeypatch.setattr(table_build.os, "getloadavg", lambda: (2.5, 2.0, 1.0))
    assert default_workers() == 2
    monkeypatch.setattr(table_build.os, "getloadavg", lambda: (12.0, 9.0, 8.0))
    assert default_workers() == 1
    # Just after a heavy command the average still counts CPUs that are idle now.
    monkeypatch.setattr(table_build, "runnable_elsewhere", lambda: 0)
    assert default_workers() == 4
    monkeypatch.setattr(table_build, "runnable_elsewhere", lambda: 3)
    assert default_workers() == 2
    monkeypatch.setattr(table_build, "runnable_elsewhere", lambda: None)  # not known: the average
    assert default_workers() == 1


def test_runnable_elsewhere_reads_the_machine():
    n = table_build.runnable_elsewhere()
    if os.path.exists("/proc/loadavg"):
        assert n is not None and 0 <= n < 100_000
    else:
        assert n is None


def test_the_squeeze_tolerance_moves_the_table_by_less_than_its_stated_bound():
    # docs/sim.md: the squeeze solves stop at 1e-6, not the solver's 1e-8; the table's
    # values move by at most 5e-5 of max(|F|, 1 N) on the default table (bound 1e-4 here).
    cfg = ModelConfig(solver={"n_r": 21, "n_theta": 32})
    spec = FilmTableSpec.quick(n_h=5, n_p=4, n_v=7)
    assert spec.squeeze_pressure_tolerance == 1e-6
    loose = build_table(cfg, spec, workers=1)
    tight = build_table(cfg, spec.model_copy(update={"squeeze_pressure_tolerance": 1e-8}), workers=1)
    assert loose.key != tight.key
    mid = spec.n_v // 2
    np.testing.assert_array_equal(loose.force_N[:, :, mid], tight.force_N[:, :, mid])  # the THD solves at rest
    moved = np.abs(loose.force_N - tight.force_N) / np.maximum(np.abs(tight.force_N), 1.0)
    assert 0.0 < moved.max() < 1e-4, moved.max()
    moved_w = np.abs(loose.power_loss_W - tight.power_loss_W) / np.abs(tight.power_loss_W)
    assert moved_w.max() < 1e-4, moved_w.max()
