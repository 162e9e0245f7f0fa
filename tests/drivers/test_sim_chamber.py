"""The simulated rig's ``chamber_force`` option: the central chamber's pi R_in^2 p_s in or out."""
from __future__ import annotations

import math

import pytest

from drivers.base import Command
from drivers.film_table import FilmTableSpec, load_or_build
from drivers.sim import SimConfig, SimRig
from model import ModelConfig

DT = 5e-4  # 2 kHz
MG = 5.5 * 9.81  # N


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def model_cfg() -> ModelConfig:
    return ModelConfig(solver=dict(n_r=21, n_theta=32))


@pytest.fixture(scope="module")
def table(tmp_path_factory, model_cfg):
    return load_or_build(model_cfg, FilmTableSpec.quick(), cache_dir=tmp_path_factory.mktemp("c"), progress=False)


def make(table, model_cfg, **cfg) -> SimRig:
    cfg.setdefault("load", {"kind": "constant", "force_N": 0.0})
    return SimRig(cfg, model_config=model_cfg, table=table)


def hold(rig: SimRig, n: int) -> None:
    """n ticks at the initial valve voltage."""
    clock = Clock()
    rig.open(clock)
    for k in range(n):
        clock.t = k * DT
        rig.read()
        rig.write(Command(rig.config.initial_valve_voltage_V, True))


def test_default_includes_the_chamber():
    assert SimConfig().chamber_force is True


def test_without_the_chamber_the_film_force_loses_pi_rin2_ps(table, model_cfg):
    area = math.pi * model_cfg.bearing.r_in_m ** 2
    with_c = make(table, model_cfg, initial_valve_voltage_V=0.5)
    without = make(table, model_cfg, initial_valve_voltage_V=0.5, chamber_force=False)
    a, b = with_c.truth(), without.truth()
    assert a.supply_pressure_Pa == b.supply_pressure_Pa == pytest.approx(5000.0)
    # Both start in their own equilibrium: the force the plant integrates carries m g.
    assert a.film_force_N == pytest.approx(MG, rel=1e-6)
    assert b.film_force_N == pytest.approx(MG, rel=1e-6)
    # At one gap the difference is exactly the chamber's force.
    h = b.gap_m
    assert b.film_force_N == pytest.approx(table.force(h, 5000.0, 0.0) - area * 5000.0, rel=1e-9)
    # Less hydrostatic lift: the rotor sits lower.
    assert b.gap_m < a.gap_m - 5e-6


@pytest.mark.parametrize("chamber", [True, False])
def test_the_initial_equilibrium_is_at_rest(table, model_cfg, chamber):
    rig = make(table, model_cfg, initial_valve_voltage_V=0.8, chamber_force=chamber)
    h0 = rig.truth().gap_m
    hold(rig, 400)  # 0.2 s: an equilibrium of another force would move by micrometres
    assert abs(rig.truth().gap_m - h0) < 1e-9
    assert abs(rig.truth().gap_rate_m_s) < 1e-6


def test_without_supply_pressure_the_option_changes_nothing(table, model_cfg):
    a = make(table, model_cfg, initial_valve_voltage_V=0.0)
    b = make(table, model_cfg, initial_valve_voltage_V=0.0, chamber_force=False)
    assert a.truth().gap_m == b.truth().gap_m
