"""The simulated rig's truth (``[sim.truth]``): only the plant reads it; the rig's own account
of itself (plant facts) and its recorded configuration say what each is."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.backends.sim import SimRig
from drivers.base import Command
from drivers.errors import DriverError
from drivers.film_cache import load_or_build
from model import ModelConfig
from model.film_table import FilmTableSpec

DT = 5e-4


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def model_cfg() -> ModelConfig:
    return ModelConfig(solver=dict(n_r=21, n_theta=32))


@pytest.fixture(scope="module")
def table(model_cfg):
    return load_or_build(model_cfg, FilmTableSpec.quick(), progress=False)


def make(table, model_cfg, truth=None, **cfg):
    cfg.setdefault("table", FilmTableSpec.quick().model_dump())
    return SimRig({**cfg, "truth": truth or {}}, model_config=model_cfg, table=table, progress=False)


def volts(rig, n, u=0.05):
    clock = Clock()
    rig.open(clock)
    out = []
    for k in range(n):
        clock.t = k * DT
        out.append(rig.read().volts.copy())
        rig.write(Command(u, True))
    return np.array(out)


def test_an_unset_truth_is_the_nominal_rig_and_is_recorded_in_full(table, model_cfg):
    plain = make(table, model_cfg, seed=5)
    assert plain.truth_differences() == {}
    t = plain.config.truth
    assert (t.valve_gain_Pa_per_V, t.valve_time_constant_s, t.valve_dead_time_s, t.rotor_mass_kg) == (
        1e5, 0.005, 0.0, 5.5)
    assert (t.taper_fraction, t.taper_angle_deg, t.viscosity_Pa_s, t.cavitation) == (
        model_cfg.bearing.taper_fraction, model_cfg.bearing.taper_angle_deg, model_cfg.fluid.viscosity_Pa_s,
        model_cfg.solver.cavitation)
    assert t.probe_offsets_m == (0.0, 0.0, 0.0, 0.0)
    # The truth written out as the nominal values is the same plant, to the last bit.
    spelled = make(table, model_cfg, truth=plain.config.truth.model_dump(), seed=5)
    np.testing.assert_array_equal(volts(plain, 200), volts(spelled, 200))
    assert spelled.table is spelled.nominal_table is table


def test_the_plant_runs_the_true_valve_while_the_rig_reports_the_nominal(table, model_cfg):
    rig = make(table, model_cfg, truth={"valve_gain_Pa_per_V": 2.5e5, "valve_time_constant_s": 0.002},
               initial_valve_voltage_V=0.03)
    facts = rig.plant_facts()
    assert (facts.valve_gain_Pa_per_V, facts.valve_time_constant_s) == (1e5, 0.005)
    assert rig.truth_differences() == {"valve_gain_Pa_per_V": {"nominal": 1e5, "truth": 2.5e5},
                                       "valve_time_constant_s": {"nominal": 0.005, "truth": 0.002}}
    clock = Clock()
    rig.open(clock)
    p0 = rig.truth().supply_pressure_Pa
    assert p0 == pytest.approx(0.03 * 2.5e5)
    rig.write(Command(0.06, True))
    clock.t = 0.002
    rig.read()
    frac = (rig.truth().supply_pressure_Pa - p0) / (0.06 * 2.5e5 - p0)
    assert frac == pytest.approx(1 - math.exp(-1), abs=1e-4)


def test_a_dead_time_holds_each_command_back_then_the_lag_follows(table, model_cfg):
    dead, tsv = 1.3e-3, 0.005
    rig = make(table, model_cfg, truth={"valve_dead_time_s": dead}, initial_valve_voltage_V=0.03)
    clock = Clock()
    rig.open(clock)
    p0 = rig.truth().supply_pressure_Pa
    target = 0.06 * 1e5
    p = []
    for k in range(40):
        clock.t = k * DT
        rig.read()
        p.append(rig.truth().supply_pressure_Pa)
        rig.write(Command(0.06, True))  # the step, written at t = 0 and held
    t = np.arange(40) * DT
    expected = np.where(t <= dead, p0, target - (target - p0) * np.exp(-(t - dead) / tsv))
    np.testing.assert_allclose(p, expected, rtol=0, atol=1e-6 * target)
    # The safe state goes through the same line, and a later command overtakes nothing.
    rig.safe_state()
    assert rig.truth().extra["valve_voltage_V"] == pytest.approx(0.06)
    clock.t += dead + DT
    rig.read()
    assert rig.truth().extra["valve_voltage_V"] == 0.0


def test_probe_offsets_move_each_probe_reading(table, model_cfg):
    offsets = (3e-6, -2e-6, 0.0, 1e-6)
    quiet = {"gap_noise_m": 0.0, "runout_m": 0.0, "adc_bits": 0, "seed": 1}
    a = make(table, model_cfg, **quiet)
    b = make(table, model_cfg, truth={"probe_offsets_m": list(offsets)}, **quiet)
    cm = a.channel_map
    ga = np.array([cm.to_si(v)[:4] for v in volts(a, 20)])
    gb = np.array([cm.to_si(v)[:4] for v in volts(b, 20)])
    np.testing.assert_allclose(gb - ga, np.tile(offsets, (20, 1)), atol=1e-12)


def test_a_heavier_rotor_sits_lower_on_the_same_film(table, model_cfg):
    light = make(table, model_cfg, load={"kind": "constant", "force_N": 0.0})
    heavy = make(table, model_cfg, truth={"rotor_mass_kg": 6.6}, load={"kind": "constant", "force_N": 0.0})
    assert heavy.plant_facts().rotor_mass_kg == 5.5
    p0 = 0.0299 * 1e5
    assert light.truth().gap_m == pytest.approx(table.equilibrium_gap(5.5 * 9.81, p0), rel=1e-9)
    assert heavy.truth().gap_m == pytest.approx(table.equilibrium_gap(6.6 * 9.81, p0), rel=1e-9)
    assert heavy.truth().gap_m < light.truth().gap_m


def test_a_film_truth_gets_a_table_of_its_own_and_the_law_keeps_the_nominal(table, model_cfg):
    rig = make(table, model_cfg, truth={"taper_fraction": 0.7})
    assert rig.plant_facts().film is rig.nominal_table is table
    assert rig.table is not table and rig.table.key != table.key
    h, p = 99e-6, 20e3
    assert rig.table.force(h, p) != pytest.approx(table.force(h, p), rel=1e-3)
    assert rig.true.model.bearing.taper_fraction == 0.7
    assert rig.truth_differences() == {"taper_fraction": {"nominal": 0.5, "truth": 0.7}}


def test_a_true_film_the_grid_cannot_resolve_is_an_error_naming_the_truth(table, model_cfg):
    with pytest.raises(DriverError, match=r"sim\.truth.*n_theta = 32.*taper_fraction = 0\.05"):
        make(table, model_cfg, truth={"taper_fraction": 0.05})


def test_the_device_watchdog_acts_through_the_valve_dead_time(table, model_cfg):
    # A host that stops commanding: at 20 ms the device drives its safe outputs, and the
    # valve takes the safe voltage a dead time later, as it takes every command.
    dead = 2e-3
    rig = make(table, model_cfg, truth={"valve_dead_time_s": dead}, watchdog_s=0.02, initial_valve_voltage_V=0.03)
    clock = Clock()
    rig.open(clock)
    rig.read()
    rig.write(Command(0.06, True))
    clock.t = 0.02 + dead / 2  # the watchdog fired, its safe voltage still on the line
    rig.read()
    x = rig.truth().extra
    assert x["watchdog_trips"] == 1 and not x["pump_on"] and x["valve_voltage_V"] == pytest.approx(0.06)
    clock.t = 0.02 + 1.5 * dead
    rig.read()
    assert rig.truth().extra["valve_voltage_V"] == rig.safe_command.valve_voltage_V


@pytest.mark.parametrize("key,value", [("valve_gain_Pa_per_V", -1.0), ("valve_dead_time_s", 0.5),
                                       ("cavitation", "none"), ("probe_offsets_m", [0.0, 1e-6])])
def test_bad_truth_values_are_refused(table, model_cfg, key, value):
    with pytest.raises(ValueError, match=key):
        make(table, model_cfg, truth={key: value})
