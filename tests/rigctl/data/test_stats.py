"""Run statistics: the same figures however the frames arrive in batches."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rigctl.control.frame import DTYPE
from rigctl.data.stats import RunStats

RATE_HZ = 2000.0


def _frames(n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cols = np.zeros(n, dtype=DTYPE)
    cols["tick"] = np.arange(n)
    cols["t_s"] = np.arange(n) / RATE_HZ
    cols["gap_m"] = 100e-6 + 3e-6 * np.sin(2 * np.pi * 8 * cols["t_s"]) + 1e-7 * rng.standard_normal(n)
    cols["error_m"] = cols["gap_m"] - 100e-6
    cols["true_gap_m"] = cols["gap_m"] - 2e-8
    cols["power_loss_W"] = 50.0 + rng.standard_normal(n)
    cols["lateness_s"] = np.abs(rng.standard_normal(n)) * 1e-5
    cols["compute_s"] = 1e-5 + np.abs(rng.standard_normal(n)) * 1e-6
    cols["missed_ticks"] = np.arange(n) // 1000
    return cols


def _result(cols: np.ndarray, batch_rows: int) -> dict:
    st = RunStats(RATE_HZ, settle_s=0.5)
    for i in range(0, len(cols), batch_rows):
        st.add(cols[i:i + batch_rows].copy())
    return st.result()


@pytest.mark.parametrize("batch_rows", [1, 37, 100, 2000, 7000])
def test_the_figures_do_not_depend_on_the_batching(batch_rows):
    cols = _frames(7001)  # 3.5 s at 2 kHz: several seconds gathered, and a part second
    whole = _result(cols, len(cols))
    got = _result(cols, batch_rows)
    assert set(got) == set(whole)
    for key, value in whole.items():
        if isinstance(value, float) and math.isfinite(value):
            # abs: the mean error is a sum of terms of both signs near zero (1e-11 m)
            assert got[key] == pytest.approx(value, rel=1e-12, abs=1e-20), key
        else:
            assert got[key] == value, key


def test_the_figures_against_the_frames_themselves():
    cols = _frames(5001)
    r = _result(cols, 250)
    judged = cols[:-1]  # the last frame is the session's safe-state frame: counted, not judged
    steady = judged[judged["t_s"] >= 0.5]
    assert r["frames_seen"] == 5001 and r["steady_frames"] == len(steady) and r["gap_missing_frames"] == 0
    assert r["gap_mean_m"] == pytest.approx(steady["gap_m"].mean(), rel=1e-12)
    assert r["gap_peak_to_peak_m"] == pytest.approx(np.ptp(steady["gap_m"]), rel=1e-12)
    assert r["gap_rms_error_m"] == pytest.approx(np.sqrt(np.mean(steady["error_m"] ** 2)), rel=1e-12)
    # power sampled at 100 Hz: every 20th tick at 2 kHz
    assert r["power_loss_mean_W"] == pytest.approx(steady["power_loss_W"][steady["tick"] % 20 == 0].mean(), rel=1e-12)
    assert r["missed_ticks"] == 5
    assert r["lateness_max_s"] == pytest.approx(judged["lateness_s"].max(), rel=1e-6)  # float32


def test_the_safe_state_frame_at_the_end_is_not_judged():
    cols = _frames(3001)
    cols["gap_m"][-1] = 1e-3  # the rotor at rest after the safe state: far from the set point
    cols["lateness_s"][-1] = 1.0
    r = _result(cols, 1000)
    steady = cols[:-1][cols[:-1]["t_s"] >= 0.5]
    assert r["gap_peak_to_peak_m"] == pytest.approx(np.ptp(steady["gap_m"]), rel=1e-12)
    assert r["lateness_max_s"] < 1e-3 and r["frames_seen"] == 3001


def test_ticks_without_a_gap_estimate_are_counted_and_the_gap_figures_are_the_others():
    cols = _frames(4001)
    lost = (cols["t_s"] > 1.0) & (cols["t_s"] < 1.2)  # no healthy probe for 0.2 s
    cols["gap_m"][lost] = np.nan
    cols["error_m"][lost] = np.nan
    r = _result(cols, 300)
    steady = cols[:-1][cols[:-1]["t_s"] >= 0.5]
    known = steady[np.isfinite(steady["gap_m"])]
    assert r["gap_missing_frames"] == int(lost.sum())
    assert r["gap_mean_m"] == pytest.approx(known["gap_m"].mean(), rel=1e-12)
    assert r["gap_peak_to_peak_m"] == pytest.approx(np.ptp(known["gap_m"]), rel=1e-12)
    assert math.isfinite(r["gap_rms_error_m"])


def test_frames_not_yet_gathered_into_a_second_are_in_the_result():
    st = RunStats(RATE_HZ, settle_s=0.0)
    cols = _frames(10)  # far less than the second's 2000 the figures gather
    st.add(cols)
    r = st.result()
    assert r["frames_seen"] == 10
    assert r["gap_mean_m"] == pytest.approx(cols["gap_m"][:-1].mean(), rel=1e-12)  # but the end's safe-state frame
