"""Linear loop analysis: the margins (exact delay) and the poles (Pade delay) agree."""
import math

import numpy as np
import pytest

from rigctl.studies.loop.analysis import LoopModel

PAPER = dict(mass_kg=5.5, stiffness_N_per_m=0.9e6, damping_Ns_per_m=2.6e3, force_per_Pa_m2=4.6e-3,
             valve_gain_Pa_per_V=1e4, valve_time_constant_s=5e-3, kp=7.5, ki=15.0, kd=0.05, error_scale=1e3)


def test_gain_margin_is_where_the_poles_reach_the_imaginary_axis():
    m = LoopModel(**PAPER)
    r = m.margins()
    assert r["stable"] and 10 < r["gain_margin_dB"] < 16 and r["phase_margin_deg"] > 60
    k = 10 ** (r["gain_margin_dB"] / 20)
    edge = LoopModel(**{**PAPER, "kp": 7.5 * k, "ki": 15 * k, "kd": 0.05 * k})
    poles = edge.closed_loop_poles()
    crit = poles[np.argmax(poles.real)]
    # Pade(2) of a 0.75 ms delay is accurate to well under 1% in phase up to ~100 Hz.
    assert abs(crit.real) < 0.02 * abs(crit)
    assert abs(crit.imag) / (2 * math.pi) == pytest.approx(r["phase_crossover_Hz"], rel=0.03)
    for f in (0.9, 1.1):
        poles = LoopModel(**{**PAPER, "kp": 7.5 * k * f, "ki": 15 * k * f, "kd": 0.05 * k * f}).closed_loop_poles()
        assert (poles.real.max() < 0) == (f < 1)


def test_gains_per_micrometre_are_unstable_and_a_slower_valve_rejects_less():
    assert not LoopModel(**{**PAPER, "error_scale": 1e6}).margins()["stable"]
    w = 2 * math.pi * 24.0  # the paper's fast load component
    sens = [abs(1 / (1 + LoopModel(**{**PAPER, "valve_time_constant_s": t}).open_loop(np.array([w]))[0]))
            for t in (2e-3, 5e-3, 10e-3)]
    assert sens[0] < sens[1] < sens[2] < 1
    # The valve also filters the derivative's high-frequency gain: a slower valve gains margin.
    gm = [LoopModel(**{**PAPER, "valve_time_constant_s": t}).margins()["gain_margin_dB"] for t in (2e-3, 5e-3, 10e-3)]
    assert gm[0] < gm[1] < gm[2]
    assert LoopModel(**{**PAPER, "loop_rate_hz": 500}).margins()["gain_margin_dB"] < LoopModel(**PAPER).margins()["gain_margin_dB"]
