"""The summary's verdicts: the gap held or not, missed ticks against a threshold, late versus missed."""
import math

from rigctl.data.verdict import judge

TOL = dict(gap_tolerance_m=5e-6, gap_peak_to_peak_max_m=20e-6, missed_ticks_warn_fraction=1e-3)


def test_held_when_mean_and_peak_to_peak_are_within_their_tolerances():
    v = judge({"gap_mean_error_m": 1e-6, "gap_peak_to_peak_m": 12e-6, "frames_seen": 10000}, **TOL)
    assert v["gap_held"] is True and v["gap_verdict"].startswith("held: mean error +1.00 um within +-5 um")
    v = judge({"gap_mean_error_m": -6e-6, "gap_peak_to_peak_m": 12e-6}, **TOL)
    assert v["gap_held"] is False and "mean error -6.00 um beyond" in v["gap_verdict"]
    v = judge({"gap_mean_error_m": 0.0, "gap_peak_to_peak_m": 25e-6}, **TOL)
    assert v["gap_held"] is False and "p-p 25.00 um above 20 um" in v["gap_verdict"]
    # Without the mean error (an older summary) the set point and the mean gap serve.
    v = judge({"set_point_m": 99e-6, "gap_mean_m": 97e-6, "gap_peak_to_peak_m": 5e-6}, **TOL)
    assert v["gap_held"] is True
    v = judge({"gap_mean_error_m": math.nan, "gap_peak_to_peak_m": math.nan}, **TOL)
    assert v["gap_held"] is None and "not judged" in v["gap_verdict"]


def test_missed_ticks_warn_above_the_threshold_and_late_is_explained_apart():
    v = judge({"frames_seen": 9990, "missed_ticks": 10, "late_ticks": 50, "late_threshold_s": 5e-5}, **TOL)
    assert v["missed_ticks_fraction"] == 1e-3 and not v["missed_ticks_warning"]
    assert "10 missed (0.100% of deadlines: skipped, no read and no command in their slot)" in v["timing_verdict"]
    assert "50 late (ran, but started more than 50 us after their deadline)" in v["timing_verdict"]
    v = judge({"frames_seen": 9989, "missed_ticks": 11, "late_ticks": 0}, **TOL)
    assert v["missed_ticks_warning"] and v["timing_verdict"].startswith("WARNING above 0.100%")
