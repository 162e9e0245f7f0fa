"""rigctl tune: the objective on synthetic frames, and the search improving deliberately bad gains."""
import math

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.control.frame import DTYPE
from rigctl.config.rig import load_rig_config
from rigctl.studies.tune import FAIL_SCORE, PAPER_GAINS, Objective, SimEvaluator, run_tune, score_frames
from rigctl.studies.sweep import QUICK_SETS

# The paper's gains with a 10 kPa/V valve: the loop these tests were sized for.
FAST = list(QUICK_SETS) + ["sim.valve_gain_Pa_per_V=1e4", "sim.initial_valve_voltage_V=0.299",
                           "control.passive_valve_voltage_V=0.299"]


def synthetic(n=2001, rate=2000.0):
    f = np.zeros(n, dtype=DTYPE)
    f["t_s"] = np.arange(n) / rate
    f["set_point_m"] = 100e-6
    f["true_gap_m"] = 98e-6  # 2 um below the set point throughout
    f["valve_voltage_V"] = 1.0 + 0.5 * f["t_s"]  # 0.5 V/s ramp
    return f


def test_objective_terms_on_synthetic_frames():
    f = synthetic()
    o = Objective(effort_weight=0.1, saturation_weight=5.0)
    e = score_frames(f, 1.0, o)
    assert e.error_term == pytest.approx(2.0) and e.mean_abs_error_m == pytest.approx(2e-6)
    assert e.effort_V_per_s == pytest.approx(0.5) and e.effort_term == pytest.approx(0.05)
    assert e.saturated_fraction == 0 and e.J == pytest.approx(2.05)
    f["valve_voltage_V"][:500] = 0.0  # a quarter of the time at the lower limit
    s = score_frames(f, 1.0, o)
    assert s.saturated_fraction == pytest.approx(500 / 2001) and s.saturation_term == pytest.approx(5 * 500 / 2001)
    sq = score_frames(synthetic(), 1.0, Objective(error="squared"))
    assert sq.error_term == pytest.approx(2.0)
    # A failure scores worse than any survivor and worse the earlier it happened.
    early, late = score_frames(f[:100], 1.0, o, "safety trip"), score_frames(f[:1500], 1.0, o, "safety trip")
    assert early.J > late.J >= FAIL_SCORE > s.J
    nan = synthetic()
    nan["true_gap_m"][7] = np.nan
    nan["gap_m"][7] = np.nan
    assert score_frames(nan, 1.0, o).failed == "non-finite gap"


def test_unstable_gains_score_badly_without_crashing_and_sessions_are_deterministic():
    cfg, _ = load_rig_config(None, FAST)
    ev = SimEvaluator(cfg, 1.0, progress=False)
    a, b = ev(PAPER_GAINS), ev(PAPER_GAINS)
    assert not a.failed and a.J == b.J  # same seed, same gains: the same session
    wild = ev((7.5, 15.0, 5.0))  # Kd 100 times the paper's: the loop goes unstable at once
    assert wild.failed and wild.J > FAIL_SCORE and wild.t_end_s < 0.5
    assert wild.margin_term > 0 and a.margin_term == 0  # the paper's gains keep > 6 dB


def test_tune_improves_a_deliberately_bad_start_by_half():
    cfg, _ = load_rig_config(None, FAST)
    bad = tuple(0.05 * g for g in PAPER_GAINS)  # 20 times too weak
    res = run_tune(cfg, start=bad, duration_s=1.5, budget=24, progress=False)
    assert res.sessions <= 24
    assert res.start.gains == pytest.approx(bad, rel=1e-3)
    assert not res.best.failed
    # Stated factor: at least halve the objective within 24 sessions of 1.5 s.
    assert res.best.J <= 0.5 * res.start.J
    assert res.best.mean_abs_error_m < 0.5 * res.start.mean_abs_error_m
    assert res.best.gain_margin_dB >= 6.0 - 0.5  # the robustness term keeps it off the stability edge
    assert not res.paper.failed and math.isfinite(res.paper.J)
    assert res.set_lines()[0] == '--set control.law="pid"' and len(res.set_lines()) == 4


def test_cli_writes_set_lines_that_load(tmp_path, capsys):
    rc = main(["tune", "--quick", "--start", "7.5", "15", "5", "--budget", "6", "--duration", "1",
               "--out", str(tmp_path), "--quiet"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "tuned" in out and "paper" in out and "failed: safety trip" in out  # the start is unstable
    lines = (tmp_path / "gains.txt").read_text().split()
    sets = [lines[i + 1] for i in range(0, len(lines), 2)]
    assert lines[0::2] == ["--set"] * 4
    cfg, _ = load_rig_config(None, sets)
    assert cfg.control.kd_V_s_per_mm < 5.0  # moved away from the unstable start
    assert cfg.control.law == "pid"  # the law the gains are for, not config/sim.toml's observer
    assert (tmp_path / "tune.json").is_file() and (tmp_path / "history.csv").is_file()
    assert main(["tune", "--quick", "--budget", "0"]) == 2
    assert "--budget 0" in capsys.readouterr().err
    assert main(["tune", "--quick", "--start", "1", "-2", "0"]) == 2
    assert "Ki = -2" in capsys.readouterr().err
