"""The observer law's linear loop and the full-state-feedback bound, against independent computations:
the tick's own arithmetic, the Nyquist count, a direct simulation of the continuous plant, scipy's
Riccati solver and matrix exponential, and the simulated rig."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla

from drivers.channels import ChannelMap
from drivers.loads import LoadProfile, PaperLoad
from rigctl.control import layout as L
from rigctl.control.frame import to_columns
from rigctl.control.observer import observer_command, observer_correct, observer_integrate, observer_predict
from rigctl.control.observer_design import ObserverWeights, PlantModel, design_observer_law
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_loop, build_rig
from rigctl.studies.loop.analysis import analyse
from rigctl.control.observer_loop import ObserverLoop
from rigctl.control.sampled import expm, sample
from rigctl.studies.loop.state_feedback_bound import augmented_plant, bound, solve_dare
from rigctl.studies.sweep import QUICK_SETS

# The paper's bearing at 99 um under its weight plus A_D = 50 N (rigctl analyse on the default table).
PLANT = PlantModel(mass_kg=5.5, stiffness_N_per_m=0.8037e6, damping_Ns_per_m=2879.3, force_per_Pa_m2=5.181e-3,
                   valve_gain_Pa_per_V=1e5, valve_time_constant_s=5e-3, gap_m=99e-6)


def paper_load(rate_hz, seconds):
    """The paper's load less its mean (-A_D) at seconds * rate + 1 ticks, N."""
    t = np.arange(int(round(seconds * rate_hz)) + 1) / rate_hz
    return LoadProfile(PaperLoad(amplitude_N=50.0), speed_rad_s=500.0).evaluate(t) + 50.0


def loop(rate_hz=2000.0, delay=0, plant=PLANT, **weights):
    w = ObserverWeights(output_delay_ticks=delay, **weights)
    return ObserverLoop(plant, design_observer_law(plant, 1.0 / rate_hz, w))


@pytest.mark.parametrize("delay", [0, 1])
def test_the_linear_law_is_the_ticks_arithmetic(delay):
    # The law as a discrete system (A_c, B_c, C_c, D_c) gives the commands the tick's own
    # kernels give for the same readings (set point at the design gap, inside the saturation).
    lp = loop(delay=delay)
    d = lp.design
    P = np.zeros(L.N_P)
    P[L.P_OBS_H], P[L.P_OBS_K], P[L.P_OBS_G] = 0.0, PLANT.stiffness_N_per_m, PLANT.force_per_Pa_m2
    P[L.P_OBS_KSV], P[L.P_OBS_N], P[L.P_OBS_DELAY], P[L.P_OBS_XMAX] = PLANT.valve_gain_Pa_per_V, d.n, d.delay, 1.0
    xi, terms = np.zeros(2 * L.OBS_MAX), np.zeros(3)
    rng = np.random.default_rng(5)
    y = np.column_stack([1e-6 * rng.standard_normal(300), 50.0 * rng.standard_normal(300)])
    xc = np.zeros(lp.ac.shape[0])
    z = 0.0
    assert lp.ac.shape[0] == d.n + 1  # the integral of the gap error is one more state of the law
    for gap, p in y:
        observer_correct(P, xi, d.l, gap, p)
        u_tick = observer_command(P, xi, d.k, 0.0, terms, z)
        z = observer_integrate(P, xi, d.k, 0.0, z, d.period_s, u_tick, -math.inf, math.inf)
        observer_predict(P, xi, d.a, d.b, u_tick, True)
        u_lin = lp.cc @ xc + lp.dc @ (gap, p)
        xc = lp.ac @ xc + lp.bc @ (gap, p)
        assert u_lin == pytest.approx(u_tick, rel=1e-9, abs=1e-12)


def winding(f):
    """Counter-clockwise turns of f(z) round 0 as z goes once round the unit circle (f real:
    the lower half circle turns as much as the upper)."""
    theta = np.linspace(0.0, math.pi, 20_001)
    return int(round(2 * np.sum(np.diff(np.unwrap(np.angle(f(theta))))) / (2 * math.pi)))


@pytest.mark.parametrize("rate_hz, delay", [(2000.0, 0), (1000.0, 1), (500.0, 0)])
def test_margins_agree_with_the_poles_and_the_nyquist_count(rate_hz, delay):
    lp = loop(rate_hz, delay)
    m = lp.margins()
    assert m["stable"] and m["gain_margin_dB"] > 0 and m["phase_margin_deg"] > 0
    # The closed loop's poles move through the unit circle where the gain margin says.
    k = 10 ** (m["gain_margin_dB"] / 20)
    assert lp.stable(k * 0.999) and not lp.stable(k * 1.001)
    # Nyquist: unstable closed-loop poles = unstable open-loop poles - turns of 1 + L round 0.
    open_unstable = int(np.sum(np.abs(np.linalg.eigvals(lp.ap)) > 1) + np.sum(np.abs(np.linalg.eigvals(lp.ac)) > 1))
    for gain in (1.0, 0.5 * k, 1.5 * k, 3.0 * k):
        predicted = open_unstable - winding(lambda th: 1.0 + gain * lp.open_loop(th))
        assert predicted == int(np.sum(np.abs(lp.poles(gain)) > 1.0)), gain


def test_the_closed_loop_poles_are_the_designs_when_the_model_is_the_plant():
    # Separation: the state feedback's poles and the observer's, nothing else (without the
    # gap error's integral, which couples the two).
    for delay in (0, 1):
        lp = loop(delay=delay, integral_time_s=0.0)
        want = np.sort(np.abs(np.r_[lp.design.closed_loop_poles, lp.design.observer_poles]))
        assert np.sort(np.abs(lp.poles())) == pytest.approx(want, rel=1e-6)
        # The integral adds one slow real pole (about its 0.5 s integral time; the load's
        # estimate takes part) and leaves the rest within a few per cent.
        poles = np.sort(np.abs(loop(delay=delay).poles()))
        assert 0.997 < poles[-1] < 0.9995
        assert poles[:-1] == pytest.approx(want, rel=0.05, abs=1e-3)


def direct_simulation(lp, rate_hz, seconds, gap_noise, p_noise, substeps=8):
    """The continuous plant (RK4, the load evaluated between ticks) under the tick's kernels: gap deviation, m."""
    m, k, c, g = PLANT.mass_kg, PLANT.stiffness_N_per_m, PLANT.damping_Ns_per_m, PLANT.force_per_Pa_m2
    t_sv, ksv = PLANT.valve_time_constant_s, PLANT.valve_gain_Pa_per_V
    load = LoadProfile(PaperLoad(amplitude_N=50.0), speed_rad_s=500.0)
    d = lp.design
    P = np.zeros(L.N_P)
    P[L.P_OBS_K], P[L.P_OBS_G], P[L.P_OBS_KSV], P[L.P_OBS_N], P[L.P_OBS_XMAX] = k, g, ksv, d.n, 1.0
    xi, terms = np.zeros(2 * L.OBS_MAX), np.zeros(3)
    dt = 1.0 / rate_hz
    h = dt / substeps
    s = np.zeros(3)

    def f(t, s, u):
        x, v, p = s
        return np.array([v, (-k * x - c * v + g * p + load(t) + 50.0) / m, (ksv * u - p) / t_sv])

    out = []
    z = 0.0
    for i in range(int(round(seconds * rate_hz))):
        t = i * dt
        out.append(s[0])
        observer_correct(P, xi, d.l, s[0] + gap_noise[i], s[2] + p_noise[i])
        u = observer_command(P, xi, d.k, 0.0, terms, z)
        z = observer_integrate(P, xi, d.k, 0.0, z, dt, u, -math.inf, math.inf)
        observer_predict(P, xi, d.a, d.b, u, True)
        for j in range(substeps):
            tj = t + j * h
            k1 = f(tj, s, u)
            k2 = f(tj + h / 2, s + h / 2 * k1, u)
            k3 = f(tj + h / 2, s + h / 2 * k2, u)
            k4 = f(tj + h, s + h * k3, u)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(out)


def test_the_predicted_peak_to_peak_is_a_direct_simulations():
    # The sampled loop with its first-order hold on the load against the continuous plant
    # integrated between ticks under the tick's kernels: the same p-p to 1 %, with noise.
    rate, seconds, settle = 2000.0, 1.5, 1000
    lp = loop(rate)
    rng = np.random.default_rng(0)
    gap_noise, p_noise = 0.05e-6 * rng.standard_normal(3000), 20.0 * rng.standard_normal(3000)
    predicted = lp.simulate(paper_load(rate, seconds), gap_noise, p_noise)[settle:, 0]
    direct = direct_simulation(lp, rate, seconds, gap_noise, p_noise)[settle:]
    assert np.ptp(predicted) == pytest.approx(np.ptp(direct), rel=0.01)
    assert 2e-6 < np.ptp(predicted) < 8e-6  # docs/benchmarks.md: about 4 um at 2 kHz


def test_expm_and_the_riccati_solution_are_scipys():
    rng = np.random.default_rng(1)
    for scale in (0.01, 1.0, 80.0):
        m = scale * rng.standard_normal((6, 6))
        assert np.allclose(expm(m), sla.expm(m), rtol=1e-11, atol=1e-12 * np.abs(sla.expm(m)).max())
    sp = sample(PLANT, 5e-4)
    assert sp.a == pytest.approx(sla.expm(np.array([[0, 1, 0], [-0.8037e6 / 5.5, -2879.3 / 5.5, 5.181e-3 / 5.5],
                                                    [0, 0, -200.0]]) * 5e-4), rel=1e-10, abs=1e-14)
    a, b, _ = augmented_plant(PLANT, 5e-4, 1)
    s = np.array([1e-6, 1e-3, 1e3, 1e-6, 1.0])
    a_s, b_s = a / s[:, None] * s[None, :], (b / s)[:, None]
    q = np.diag([1.0, 0.0, 0.0, 1.0, 0.0]) * 5e-4
    for r in (1e-2, 1e-8):
        x = solve_dare(a_s, b_s, q, np.array([[r]]))
        assert x == pytest.approx(sla.solve_discrete_are(a_s, b_s, q, np.array([[r]])), rel=1e-6, abs=1e-9)


def test_the_bound_with_a_delay_is_worse_and_the_sweep_reaches_its_limit():
    bounds = {}
    for rate in (1000.0, 2000.0):
        d = paper_load(rate, 2.0)
        settle = int(rate)
        for delay in (0, 1):
            b = bound(PLANT, 1.0 / rate, delay, d, settle)
            pps = [pp for _, pp in b["sweep"]]
            # Cheaper control never oscillates more (1 % slack), and the limit is reached.
            assert all(p1 <= p0 * 1.01 for p0, p1 in zip(pps, pps[1:]))
            assert b["limit_m"] == pytest.approx(pps[-1]) and b["limit_effort_Pa_per_um"] < 1e9
            bounds[rate, delay] = b["peak_to_peak_m"]
        assert bounds[rate, 1] > bounds[rate, 0]
    # The references: about 4 um without and about 10-12 um with one sample of delay at 2 kHz.
    assert 3.5e-6 < bounds[2000.0, 0] < 6e-6 and 9e-6 < bounds[2000.0, 1] < 14e-6
    assert bounds[1000.0, 0] > bounds[2000.0, 0]  # a slower loop does worse


def rig_session(overrides, seconds):
    """A virtual-clock session of the quick default configuration; its frames."""
    cfg, _ = load_rig_config(None, list(QUICK_SETS) + ['loop.clock="virtual"'] + list(overrides))
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm)
    frames = []
    lp = build_loop(cfg, rig, cm, frames.append, None)
    try:
        lp.run(seconds)
    finally:
        rig.close()
    cols = to_columns(frames)
    t = cols["t_s"]
    return float(np.ptp(cols["true_gap_m"][t >= t[-1] - 1.5]))


def test_the_predicted_reduction_is_the_simulated_rigs():
    # The analysis on the quick table predicts, for the default law at 2 kHz, the
    # reduction of the gap's peak-to-peak against the passive bearing that the simulated
    # rig gives (same seed, its nonlinear film, its ADC): within 10 points.
    cfg, _ = load_rig_config(None, list(QUICK_SETS))
    r = analyse(cfg, rates_hz=(2000.0,), valve_tau_s=(5e-3,))
    active, passive = rig_session([], 2.5), rig_session(['control.mode="passive"'], 2.5)
    measured = 1.0 - active / passive
    assert r["reductions"]["law"] == pytest.approx(measured, abs=0.10)
    assert r["passive"]["peak_to_peak_m"] == pytest.approx(passive, rel=0.05)
    assert r["margins"]["peak_to_peak_m"] == pytest.approx(active, rel=0.10)
    # The bound's figures are in the same analysis, the one with a delay the worse.
    assert r["reductions"]["bound_one_sample_delay"] < r["reductions"]["bound_no_delay"]


@pytest.mark.parametrize("dead_s, delay", [(0.2e-3, 0), (0.5e-3, 0), (0.3e-3, 0), (0.0, 1)])
def test_a_dead_time_the_law_models_keeps_the_separation(dead_s, delay):
    # The valve's dead time (a fraction of a tick, or a whole one as the output delay) in the
    # plant and in the law's model: the loop's poles are again the state feedback's and the
    # observer's, and the delayed plant's response is the continuous one's sampled.
    from dataclasses import replace

    plant = replace(PLANT, valve_dead_time_s=dead_s)
    lp = loop(delay=delay, plant=plant, integral_time_s=0.0)
    assert lp.design.delay == 1
    want = np.sort(np.abs(np.r_[lp.design.closed_loop_poles, lp.design.observer_poles]))
    assert np.sort(np.abs(lp.poles())) == pytest.approx(want, rel=1e-6, abs=1e-9)
    # The delayed plant's u -> p response is the modified z-transform of the valve's lag:
    # p[k+1] = a p[k] + K (1 - e^{-(T-f)/tau}) u[k-l] + K (e^{-(T-f)/tau} - a) u[k-l-1].
    T, tau, ksv = lp.period_s, PLANT.valve_time_constant_s, PLANT.valve_gain_Pa_per_V
    total = dead_s + delay * T
    whole = int(math.floor(total / T + 1e-9))
    frac = total - whole * T
    a = math.exp(-T / tau)
    z = np.exp(2j * math.pi * np.array([3.0, 40.0, 400.0, 990.0]) * T)
    closed_form = (ksv * (1 - math.exp(-(T - frac) / tau)) + ksv * (math.exp(-(T - frac) / tau) - a) / z) / (z - a)
    np.testing.assert_allclose(lp.plant_response(z)[:, 1], closed_form * z ** -whole, rtol=1e-9)


def test_the_law_refuses_a_delay_beyond_one_period():
    from dataclasses import replace

    with pytest.raises(ValueError, match=r"dead time 0\.4 ms plus control\.observer\.output_delay_ticks = 1.*"
                                         r"allowed: 0 \.\. one loop period \(0\.5 ms\)"):
        design_observer_law(replace(PLANT, valve_dead_time_s=0.4e-3), 5e-4, ObserverWeights(output_delay_ticks=1))
