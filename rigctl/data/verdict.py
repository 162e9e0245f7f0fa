"""The summary's verdicts: was the gap held, were deadlines missed (and what "late" means).

Added to ``summary.json`` at close, after the statistics (:mod:`rigctl.data.stats`):

* ``gap_held``: True when, after ``settle_s``, the mean gap error (set point minus gap,
  so a set-point ramp is judged against the ramp) is within ``gap_tolerance_m`` and the
  gap's peak-to-peak oscillation is at most ``gap_peak_to_peak_max_m``; None when there
  is nothing to judge (no steady frames). ``gap_verdict`` says why in words.
* ``missed_ticks_warning``: True when more than ``missed_ticks_warn_fraction`` of the
  deadlines were missed. A *missed* tick is a deadline the real clock skipped: no read,
  no command in its slot. A *late* tick ran, but started more than ``late_threshold_s``
  after its deadline. ``timing_verdict`` says which happened.
"""
from __future__ import annotations

import math
from typing import Any, Mapping


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def judge(summary: Mapping[str, Any], *, gap_tolerance_m: float, gap_peak_to_peak_max_m: float,
          missed_ticks_warn_fraction: float) -> dict[str, Any]:
    """The verdict figures of a summary that already holds the statistics (SI)."""
    out: dict[str, Any] = {"gap_tolerance_m": gap_tolerance_m,
                           "gap_peak_to_peak_max_m": gap_peak_to_peak_max_m,
                           "missed_ticks_warn_fraction": missed_ticks_warn_fraction}
    sp, mean = summary.get("set_point_m"), summary.get("gap_mean_m")
    err, pp = summary.get("gap_mean_error_m"), summary.get("gap_peak_to_peak_m")
    if not _finite(err) and _finite(sp) and _finite(mean):
        err = sp - mean
    if _finite(err) and _finite(pp):
        held_mean = abs(err) <= gap_tolerance_m
        held_pp = pp <= gap_peak_to_peak_max_m
        out["gap_held"] = held_mean and held_pp
        words = [f"mean error {err * 1e6:+.2f} um {'within' if held_mean else 'beyond'} "
                 f"+-{gap_tolerance_m * 1e6:g} um",
                 f"p-p {pp * 1e6:.2f} um {'within' if held_pp else 'above'} {gap_peak_to_peak_max_m * 1e6:g} um"]
        out["gap_verdict"] = ("held: " if out["gap_held"] else "NOT held: ") + ", ".join(words)
    else:
        out["gap_held"] = None
        out["gap_verdict"] = "not judged: no steady-state frames"
    frames = summary.get("frames_seen") or summary.get("frames") or 0
    missed = int(summary.get("missed_ticks") or 0)
    late = int(summary.get("late_ticks") or 0)
    deadlines = frames + missed
    frac = missed / deadlines if deadlines else 0.0
    out["missed_ticks_fraction"] = frac
    out["missed_ticks_warning"] = frac > missed_ticks_warn_fraction
    thr = summary.get("late_threshold_s")
    thr_txt = f"{thr * 1e6:.0f} us" if _finite(thr) else "the late threshold"
    text = (f"{missed} missed ({frac:.3%} of deadlines: skipped, no read and no command in their slot); "
            f"{late} late (ran, but started more than {thr_txt} after their deadline)")
    if out["missed_ticks_warning"]:
        text = f"WARNING above {missed_ticks_warn_fraction:.3%}: " + text
    out["timing_verdict"] = text
    return out
