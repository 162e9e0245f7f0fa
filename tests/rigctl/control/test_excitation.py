"""The excitation added to the valve command: its lines, the tick's arithmetic, a recorded session."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rigctl.config.loading import ConfigError
from rigctl.control import layout as L
from rigctl.control.excitation import EXC_LINES, EXC_REALIZATIONS, excitation_at, load_excitation, log_bins, multisine
from rigctl.config.rig import load_rig_config
from rigctl.session.run import run_session
from rigctl.data.runs import open_run
from rigctl.studies.sweep import QUICK_SETS


def test_the_lines_are_log_spaced_bins_off_the_loads():
    period = 8 * 20 * math.pi / 500.0  # eight periods of the paper's 8 Hz line: it falls on bin 8
    bins = log_bins(0.9, 400.0, 40, period, skip_every=8)
    assert bins.size == 40 and np.all(np.diff(bins) > 0)
    assert not np.any(bins % 8 == 0)
    assert bins[0] == 1 and bins[-1] / period <= 400.0 and bins[-1] / period > 380.0
    # Log-spaced: about as many lines in each decade above the dense low end.
    f = bins / period
    assert 8 <= np.sum(f < 10) <= 22 and 8 <= np.sum((f >= 10) & (f < 100)) <= 22 and 8 <= np.sum(f >= 100) <= 22
    # A narrow band holds fewer bins than asked for: all of them.
    assert list(log_bins(1.0, 5.0, 40, 1.0)) == [1, 2, 3, 4, 5]
    with pytest.raises(ValueError, match="no bin"):
        log_bins(0.1, 0.5, 10, 1.0)


def test_the_ticks_excitation_is_the_multisine():
    ms = multisine(0.02, 1.0, 400.0, 40, 1.0, 3, 4, start_s=0.5, seed=3)
    assert ms.end_s == pytest.approx(0.5 + 4 * 3 * 1.0)
    P = np.zeros(L.N_P)
    exc = np.zeros((EXC_LINES, 2 + EXC_REALIZATIONS))
    load_excitation(P, exc, ms)
    t = np.random.default_rng(1).uniform(0.0, 14.0, 500)
    kernel = np.array([excitation_at(P, exc, v) for v in t])
    np.testing.assert_allclose(kernel, ms.at(t), atol=1e-13)
    assert np.all(kernel[(t < 0.5) | (t >= ms.end_s)] == 0.0)
    # Each realization is periodic in its period; the next one has other phases.
    tt = np.linspace(1.5, 2.4, 91)
    np.testing.assert_allclose(ms.at(tt), ms.at(tt + 1.0), atol=1e-12)
    assert not np.allclose(ms.at(tt), ms.at(tt + 3.0))
    # Its rms is the one asked for (over whole periods).
    tr = 0.5 + np.arange(2000) / 2000.0
    assert np.sqrt(np.mean(ms.at(tr) ** 2)) == pytest.approx(0.02, rel=1e-9)
    load_excitation(P, exc, None)
    assert excitation_at(P, exc, 1.0) == 0.0


def test_a_session_adds_the_excitation_to_the_passive_voltage(tmp_path):
    cfg, raw = load_rig_config(None, [*QUICK_SETS, 'loop.clock="virtual"', f'recording.root="{tmp_path}"',
                                      "loop.duration_s=2.0", 'control.mode="passive"',
                                      "control.passive_valve_voltage_V=0.06", "sim.initial_valve_voltage_V=0.06",
                                      "sim.load.amplitude_N=1e-3",
                                      "control.excitation.rms_V=0.01", "control.excitation.start_s=0.5",
                                      "control.excitation.realizations=1"])
    res = run_session(cfg, raw, seed=1, progress=False)
    f = open_run(res.run_dir).session_frames
    ms = cfg.control.excitation.multisine(cfg.loop.rate_hz, cfg.operating.speed_rad_s)
    np.testing.assert_allclose(f["valve_voltage_V"] - 0.06, ms.at(f["t_s"]), atol=1e-12)
    assert np.ptp(f["valve_voltage_V"][f["t_s"] < 0.5]) == 0.0


@pytest.mark.parametrize("override, match", [
    ("control.excitation.f_max_Hz=1500", r"control\.excitation\.f_max_Hz = 1500: allowed below half the loop rate"),
    ("control.excitation.lines=65", r"control\.excitation\.lines"),
    ("control.excitation.periods=1", r"control\.excitation\.periods"),
])
def test_a_bad_excitation_names_its_key(tmp_path, override, match):
    with pytest.raises(ConfigError, match=match):
        cfg, raw = load_rig_config(None, [*QUICK_SETS, 'loop.clock="virtual"', f'recording.root="{tmp_path}"',
                                          "loop.duration_s=0.1", "control.excitation.rms_V=0.01", override])
        run_session(cfg, raw, progress=False)
