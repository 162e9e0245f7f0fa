"""The simulated rig: determinism, RK4 against closed forms, valve, pump, contact,
sensors through the channel map, load profiles, configuration errors, the central
chamber's force in or out (``chamber_force``)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.base import Command
from drivers.channels import ChannelMap
from drivers.film_cache import load_or_build
from model.film_table import FilmTableSpec
from drivers.loads import LoadFileError, LoadProfile
from drivers.registry import create_rig
from drivers.backends.sim import SimConfig, SimRig
from model import ModelConfig, Problem, solve, stiffness_damping

DT = 5e-4  # 2 kHz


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


def make(table, model_cfg, **cfg):
    # These tests were written against a 10 kPa/V valve (0.5 V = 5 kPa): pin it. They hold a
    # command for many periods on purpose: no device watchdog (its own tests below).
    cfg.setdefault("valve_gain_Pa_per_V", 1e4)
    cfg.setdefault("watchdog_s", None)
    return SimRig(cfg, model_config=model_cfg, table=table)


def run(rig, n, u=None, pump=True):
    clock = Clock()
    rig.open(clock)
    out = []
    for k in range(n):
        clock.t = k * DT
        out.append(rig.read().volts.copy())
        if u is not None:
            rig.write(Command(u, pump))
    return np.array(out)


def test_deterministic_for_a_seed(table, model_cfg):
    a = run(make(table, model_cfg, seed=3), 300, 1.5)
    b = run(make(table, model_cfg, seed=3), 300, 1.5)
    c = run(make(table, model_cfg, seed=4), 300, 1.5)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # Reopening restarts the same sequence.
    rig = make(table, model_cfg, seed=3)
    run(rig, 10, 1.5)
    np.testing.assert_array_equal(run(rig, 300, 1.5), a)


def test_registry_builds_the_sim(table, model_cfg):
    rig = create_rig("sim", {"seed": 1}, model_config=model_cfg, table=table)
    assert isinstance(rig, SimRig) and rig.name == "sim"


def test_initial_state_is_the_equilibrium_at_rest(table, model_cfg):
    rig = make(table, model_cfg, load={"kind": "constant", "force_N": 0.0})
    tr = rig.truth()
    assert tr.gap_rate_m_s == 0.0
    assert tr.film_force_N == pytest.approx(5.5 * 9.81, rel=1e-6)
    run(rig, 400, rig.config.initial_valve_voltage_V)
    assert abs(rig.truth().gap_m - tr.gap_m) < 1e-9  # stays put


def _step_response(t: np.ndarray, df: float, k: float, b: float, m: float) -> np.ndarray:
    """Closed form: deflection of m x'' + b x' + k x = df from rest (underdamped)."""
    sigma = b / (2 * m)
    wd = math.sqrt(k / m - sigma**2)
    return df / k * (1 - np.exp(-sigma * t) * (np.cos(wd * t) + sigma / wd * np.sin(wd * t)))


def test_small_oscillation_matches_film_stiffness_and_damping(table, model_cfg):
    """RK4 on the nonlinear plant vs the closed form of the linearised one.

    A 0.2 N load step at the equilibrium. With the table's own slopes K, B the
    simulated deflection follows the closed-form step response of m x'' + B x' + K x
    to 0.5% of the static deflection (integration error); with K and B from the
    full solver (model.stiffness_damping) to 5% (table error of the coarse test
    table), and the damped frequency sqrt(K/m - (B/2m)^2) within 3%.
    """
    df = -0.2
    rig = make(table, model_cfg, load={"kind": "step", "step_time_s": 1e-12, "amplitude_N": df})
    h0, p0 = rig.truth().gap_m, rig.truth().supply_pressure_Pa
    m = 5.5
    _, f_h, f_v = table.force_and_slopes(h0, p0, 0.0)
    k_t, b_t = -f_h, -f_v
    pr = Problem.from_config(model_cfg)
    k, b = stiffness_damping(pr, solve(pr, film_thickness_m=h0, supply_pressure_Pa=p0))
    clock = Clock()
    rig.open(clock)
    t = np.arange(1, 2001) * 2e-5
    y = []
    for ti in t:
        rig.advance_to(ti)
        y.append(rig.truth().gap_m)
    x = np.array(y) - h0
    static = abs(df) / k_t
    assert np.max(np.abs(x - _step_response(t, df, k_t, b_t, m))) < 5e-3 * static
    assert np.max(np.abs(x - _step_response(t, df, k, b, m))) < 5e-2 * static
    wd_t = math.sqrt(k_t / m - (b_t / (2 * m)) ** 2)
    wd = math.sqrt(k / m - (b / (2 * m)) ** 2)
    assert wd_t == pytest.approx(wd, rel=0.03)


def test_valve_first_order_step(table, model_cfg):
    rig = make(table, model_cfg, initial_valve_voltage_V=0.3)
    clock = Clock()
    rig.open(clock)
    p0 = rig.truth().supply_pressure_Pa
    rig.write(Command(0.6, True))
    target = 0.6 * rig.config.valve_gain_Pa_per_V
    tsv = rig.config.valve_time_constant_s
    clock.t = tsv
    rig.read()
    frac = (rig.truth().supply_pressure_Pa - p0) / (target - p0)
    assert frac == pytest.approx(1 - math.exp(-1), abs=1e-4)
    clock.t = 10 * tsv
    rig.read()
    assert rig.truth().supply_pressure_Pa == pytest.approx(target, rel=1e-3)
    # Voltage limits clamp; NaN goes to the safe voltage.
    rig.write(Command(50.0, True))
    assert rig.truth().extra["valve_voltage_V"] == rig.config.valve_max_V
    rig.write(Command(float("nan"), True))
    assert rig.truth().extra["valve_voltage_V"] == rig.config.safe_valve_voltage_V


def test_pump_off_pressure_decays_to_zero(table, model_cfg):
    rig = make(table, model_cfg)
    clock = Clock()
    rig.open(clock)
    rig.write(Command(5.0, False))
    clock.t = 0.1  # 20 T_sv
    rig.read()
    assert rig.truth().supply_pressure_Pa < 1e-6 * 3000 * 5
    assert not rig.truth().extra["pump_on"]
    rig.safe_state()
    assert rig.truth().extra["valve_voltage_V"] == 0.0


def test_contact_under_a_huge_load_without_blow_up(table, model_cfg):
    rig = make(table, model_cfg, load={"kind": "step", "step_time_s": 0.01, "amplitude_N": -3e4})
    clock = Clock()
    rig.open(clock)
    contact = False
    for k in range(1, 201):
        clock.t = k * DT
        volts = rig.read().volts
        tr = rig.truth()
        assert np.all(np.isfinite(volts)) and math.isfinite(tr.gap_m)
        contact |= tr.contact
    tr = rig.truth()
    assert contact and tr.contact
    # Pressed into the penalty spring: bounded penetration (30 kN on 1e10 N/m is ~3 um).
    assert -rig.config.contact_gap_m < tr.gap_m < rig.config.contact_gap_m
    assert abs(tr.gap_rate_m_s) < 1e-3  # settled on the asperities, not bouncing
    assert tr.extra["contact_force_N"] > 0


def test_sensors_recover_gap_and_tilt(table, model_cfg):
    cm = ChannelMap.default()
    tx, ty, r = 2e-5, -1e-5, 0.05
    noise = 0.2e-6
    rig = SimRig(dict(tilt_x_rad=tx, tilt_y_rad=ty, probe_radius_m=r, runout_m=0.0, gap_noise_m=noise,
                      load={"kind": "constant", "force_N": 0.0}),
                 channel_map=cm, model_config=model_cfg, table=table)
    volts = run(rig, 200, rig.config.initial_valve_voltage_V)
    si = np.array([cm.to_si(v) for v in volts])
    h = rig.truth().gap_m
    phi = np.radians([0, 90, 180, 270])
    expect = h - math.tan(ty) * r * np.cos(phi) + math.tan(tx) * r * np.sin(phi)
    lsb = 10.0 / (2**16 - 1) * 50e-6
    err = si[:, :4] - expect
    assert np.all(np.abs(err) < 5 * noise + lsb)
    assert np.abs(err.mean(axis=0)).max() < 4 * noise / math.sqrt(len(err)) + lsb  # unbiased (4 sigma)
    assert err.std() == pytest.approx(noise, rel=0.15)
    # Pressure and inflow temperature.
    assert np.mean(si[:, 4]) == pytest.approx(rig.truth().supply_pressure_Pa, abs=10)
    assert np.mean(si[:, 5]) == pytest.approx(model_cfg.fluid.supply_temperature_C, abs=0.01)


def test_runout_is_once_per_revolution_and_quantisation(table, model_cfg):
    cm = ChannelMap.default()
    rig = SimRig(dict(runout_m=5e-6, gap_noise_m=0.0, pressure_noise_Pa=0.0, temperature_noise_K=0.0,
                      adc_bits=8, load={"kind": "constant", "force_N": 0.0}),
                 channel_map=cm, model_config=model_cfg, table=table)
    volts = run(rig, 400, rig.config.initial_valve_voltage_V)
    lsb = 10.0 / 255
    codes = volts / lsb
    np.testing.assert_allclose(codes, np.round(codes), atol=1e-9)
    si = np.array([cm.to_si(v) for v in volts])
    g1 = si[:, 0] - si[:, 0].mean()
    assert (g1.max() - g1.min()) == pytest.approx(10e-6, abs=2 * lsb * 50e-6)
    # Opposite probes see opposite runout: their mean is the gap.
    mean13 = 0.5 * (si[:, 0] + si[:, 2])
    assert np.ptp(mean13) <= 2 * lsb * 50e-6


def test_paper_load_formula_and_profiles(tmp_path):
    lp = LoadProfile({"kind": "paper", "amplitude_N": 50.0}, speed_rad_s=500.0)
    for t in (0.0, 0.01, 0.0314, 0.2):
        expect = 50 * math.sin(500 * t / 10 + math.pi / 2) * math.sin(500 * t / 5 + math.pi / 2) - 50
        assert lp(t) == pytest.approx(expect, abs=1e-12)
    assert lp(0.0) == 0.0
    t = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(lp.evaluate(t), [lp(x) for x in t], atol=1e-12)
    assert lp.evaluate(t).min() >= -100.0 - 1e-9
    st = LoadProfile({"kind": "step", "step_time_s": 0.5, "amplitude_N": -20.0, "offset_N": 1.0})
    assert st(0.49) == 1.0 and st(0.5) == -19.0
    sn = LoadProfile({"kind": "sine", "amplitude_N": 3.0, "frequency_Hz": 2.0, "offset_N": -1.0})
    assert sn(0.125) == pytest.approx(-1.0 + 3.0)
    f = tmp_path / "load.csv"
    f.write_text("t_s,force_N\n0,0\n1,10\n3,-10\n")
    cs = LoadProfile({"kind": "csv", "path": str(f)})
    assert cs(0.5) == pytest.approx(5.0) and cs(2.0) == pytest.approx(0.0)
    assert cs(-1) == 0.0 and cs(9) == -10.0
    np.testing.assert_allclose(cs.evaluate(np.array([0.5, 2.0])), [5.0, 0.0])


@pytest.mark.parametrize("text,match", [
    ("time,force\n0,1\n", "must name the columns"),
    ("t_s,force_N\n0,1\n1,abc\n", "line 3: not a number"),
    ("t_s,force_N\n0,1\n0,2\n", "must increase strictly"),
    ("t_s,force_N\n", "no data rows"),
])
def test_bad_csv_load_file(tmp_path, text, match):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(LoadFileError, match=match):
        LoadProfile({"kind": "csv", "path": str(f)})


def test_bad_configuration_names_key_value_and_range(table, model_cfg):
    with pytest.raises(ValidationError) as ei:
        SimRig({"rotor_mass_kg": -1.0}, model_config=model_cfg, table=table)
    msg = str(ei.value)
    assert "rotor_mass_kg" in msg and "-1.0" in msg and "greater than 0" in msg
    with pytest.raises(ValidationError, match="initial_valve_voltage_V = 12.0 V is outside"):
        SimRig({"initial_valve_voltage_V": 12.0}, model_config=model_cfg, table=table)
    with pytest.raises(ValidationError, match="valve_min_V"):
        SimRig({"valve_min_V": 5.0, "valve_max_V": 1.0}, model_config=model_cfg, table=table)
    with pytest.raises(ValidationError, match="extra_forbidden|Extra inputs"):
        SimRig({"rotor_mass": 5.5}, model_config=model_cfg, table=table)
    with pytest.raises(ValidationError, match="load.csv.path"):
        SimRig({"load": {"kind": "csv", "path": "/nonexistent.csv"}}, model_config=model_cfg, table=table)
    with pytest.raises(ValidationError, match="amplitude_N"):
        SimRig({"load": {"kind": "paper", "amplitude_N": -5}}, model_config=model_cfg, table=table)


# --- chamber_force: the central chamber's pi R_in^2 p_s in or out ---

MG = 5.5 * 9.81  # N


def still(table, model_cfg, **cfg) -> SimRig:
    """A rig under its weight alone (no external load)."""
    cfg.setdefault("load", {"kind": "constant", "force_N": 0.0})
    return make(table, model_cfg, **cfg)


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
    with_c = still(table, model_cfg, initial_valve_voltage_V=0.5)
    without = still(table, model_cfg, initial_valve_voltage_V=0.5, chamber_force=False)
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
    rig = still(table, model_cfg, initial_valve_voltage_V=0.8, chamber_force=chamber)
    h0 = rig.truth().gap_m
    hold(rig, 400)  # 0.2 s: an equilibrium of another force would move by micrometres
    assert abs(rig.truth().gap_m - h0) < 1e-9
    assert abs(rig.truth().gap_rate_m_s) < 1e-6


def test_without_supply_pressure_the_option_changes_nothing(table, model_cfg):
    a = still(table, model_cfg, initial_valve_voltage_V=0.0)
    b = still(table, model_cfg, initial_valve_voltage_V=0.0, chamber_force=False)
    assert a.truth().gap_m == b.truth().gap_m


def test_a_clock_started_after_open_does_not_freeze_the_plant(table, model_cfg):
    # A loop opens the rig, compiles its kernels (seconds on a fresh install), then starts
    # its clock, whose time zero moves: the plant must not wait out those seconds frozen.
    clock = Clock()
    rig = make(table, model_cfg)
    clock.t = 7.5  # the clock's time at open, before the loop's clock.start()
    rig.open(clock)
    for k in range(200):  # the clock restarted at 0
        clock.t = k * DT
        rig.read()
        rig.write(Command(rig.config.initial_valve_voltage_V, True))
    assert rig._t == pytest.approx(199 * DT, abs=1e-9)  # plant time, s


def test_integrating_ahead_in_the_wait_keeps_the_trajectory_and_the_noise(table, model_cfg):
    # The real-clock loop lets the plant integrate to the next deadline after its write
    # (idle_until); its reads, a little after each deadline, then integrate only the rest.
    # The step is cut in two, so the trajectory agrees to the integration's own rounding,
    # and nothing is drawn, so the sensor noise is the same draw for draw.
    def trajectory(ahead: bool):
        rig = make(table, model_cfg, seed=5)
        clock = Clock()
        rig.open(clock)
        gaps, volts = [], []
        for k in range(400):
            clock.t = k * DT + 3e-6 * (k % 7)  # reads a few us late, as on the real clock
            volts.append(rig.read().volts.copy())
            gaps.append(rig.truth().gap_m)
            rig.write(Command(0.4 + 0.3 * math.sin(k / 25), True))
            if ahead:
                rig.idle_until((k + 1) * DT)
        return np.array(gaps), np.array(volts)

    g0, v0 = trajectory(False)
    g1, v1 = trajectory(True)
    assert np.ptp(g0) > 1e-6                        # the valve moves the rotor: a real test
    # The RK4 step cut in two moves the gap by picometres (the 250 us step itself is good to
    # 13 nm, docs/sim.md): 0.1 nm, a millionth of the gap, bounds it with room.
    err = np.max(np.abs(g1 - g0))
    assert err < 1e-10, err
    # The quantised volts are the same draws of the same noise (the ADC rounds away the pm).
    assert np.mean(np.all(v1 == v0, axis=1)) > 0.99


def test_integrating_ahead_before_the_first_read_does_nothing(table, model_cfg):
    rig = make(table, model_cfg)
    clock = Clock()
    rig.open(clock)
    rig.idle_until(1.0)                              # the plant starts at the first read
    clock.t = 0.0
    rig.read()
    assert rig._t == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------- the device's watchdog
def _watched(table, model_cfg, **cfg):
    """A rig with the device's watchdog (20 ms by default), driven at 0.5 V with the pump on."""
    rig = make(table, model_cfg, watchdog_s=cfg.pop("watchdog_s", 0.02), **cfg)
    clock = Clock()
    rig.open(clock)
    rig.read()
    rig.write(Command(0.5, True))
    return rig, clock


def _outputs(rig) -> tuple[float, bool]:
    x = rig.truth().extra
    return x["valve_voltage_V"], x["pump_on"]


def test_a_host_that_stops_commanding_finds_the_device_in_its_safe_state(table, model_cfg):
    rig, clock = _watched(table, model_cfg)
    clock.t = 0.019
    rig.read()
    assert _outputs(rig) == (0.5, True) and rig.truth().extra["watchdog_trips"] == 0
    clock.t = 0.2
    rig.read()
    safe = rig.safe_command
    assert _outputs(rig) == (safe.valve_voltage_V, safe.pump_on)
    assert rig.truth().extra["watchdog_trips"] == 1
    # From 20 ms on the pump was off: the supply pressure decays with T_sv from there.
    held, _ = _watched(table, model_cfg, watchdog_s=None)
    clock2 = Clock()
    held.open(clock2)
    held.read()
    held.write(Command(0.5, True))
    clock2.t = 0.02
    held.read()
    p_at_watchdog = held.truth().supply_pressure_Pa
    tsv = rig.config.valve_time_constant_s
    assert rig.truth().supply_pressure_Pa == pytest.approx(p_at_watchdog * math.exp(-0.18 / tsv), rel=1e-3, abs=1e-6)
    # The next command drives again and re-arms the watchdog.
    rig.write(Command(0.5, True))
    clock.t = 0.21
    rig.read()
    assert _outputs(rig) == (0.5, True) and rig.truth().extra["watchdog_trips"] == 1


def test_a_host_that_commands_every_tick_or_holds_the_safe_state_keeps_the_watchdog_quiet(table, model_cfg):
    rig, clock = _watched(table, model_cfg)
    for k in range(1, 1000):  # 0.5 s
        clock.t = k * DT
        rig.read()
        if k < 500:
            rig.write(Command(0.5, True))
        else:
            rig.safe_state()  # a tripped or armed loop: the safe state is a command too
    assert rig.truth().extra["watchdog_trips"] == 0


def test_the_watchdog_is_armed_by_the_first_command(table, model_cfg):
    # Opened and read for a second before the loop's first tick: the initial outputs stay.
    rig = make(table, model_cfg, watchdog_s=0.02)
    clock = Clock()
    rig.open(clock)
    for k in range(0, 2000, 100):
        clock.t = k * DT
        rig.read()
    assert _outputs(rig) == (rig.config.initial_valve_voltage_V, True)
    assert rig.truth().extra["watchdog_trips"] == 0
