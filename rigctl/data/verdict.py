"""The summary's verdicts: was the gap held, were deadlines missed (and what "late" means).

Added to ``summary.json`` at close, after the statistics (:mod:`rigctl.data.stats`):

* ``gap_held``: True when, over the judged part of the run (:mod:`rigctl.data.judgement`:
  ``settle_s`` after the last change of mode or set point, or the part a plan marks
  steady), the mean gap error (set point minus gap, so a set-point ramp is judged against
  the ramp) is within ``gap_tolerance_m``, the gap's peak-to-peak oscillation is at most
  ``gap_peak_to_peak_max_m`` and every tick had a gap estimate (:data:`HELD_MEANING`, the
  one meaning of "held" for sessions and studies: :func:`held`); None when there is nothing
  to judge (no steady frames). ``gap_verdict`` says why in words.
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


#: What "held" means, for a session's verdict and for every study alike: the mean gap
#: error within ``session.gap_tolerance_m`` and the peak-to-peak oscillation at most
#: ``session.gap_peak_to_peak_max_m``, over the judged part of the run, with a gap estimate
#: on every tick of it.
HELD_MEANING = ("mean gap error within +-session.gap_tolerance_m and peak-to-peak at most "
                "session.gap_peak_to_peak_max_m, a gap estimate on every judged tick")


def held(mean_error_m: float, peak_to_peak_m: float, *, gap_tolerance_m: float, gap_peak_to_peak_max_m: float,
         missing_frames: int = 0, frames: int | None = None) -> tuple[bool, str]:
    """Whether the gap was held (:data:`HELD_MEANING`), and why in words."""
    held_mean = abs(mean_error_m) <= gap_tolerance_m
    held_pp = peak_to_peak_m <= gap_peak_to_peak_max_m
    words = [f"mean error {mean_error_m * 1e6:+.2f} um {'within' if held_mean else 'beyond'} "
             f"+-{gap_tolerance_m * 1e6:g} um",
             f"p-p {peak_to_peak_m * 1e6:.2f} um {'within' if held_pp else 'above'} {gap_peak_to_peak_max_m * 1e6:g} um"]
    if missing_frames:
        words.insert(0, f"{missing_frames} {'of ' + str(frames) + ' ' if frames else ''}judged ticks without a gap "
                        "estimate (no healthy probe)")
    ok = held_mean and held_pp and not missing_frames
    return ok, ("held: " if ok else "NOT held: ") + ", ".join(words)


def judge(summary: Mapping[str, Any], *, gap_tolerance_m: float, gap_peak_to_peak_max_m: float,
          missed_ticks_warn_fraction: float) -> dict[str, Any]:
    """The verdict figures of a summary that already holds the statistics (SI)."""
    out: dict[str, Any] = {"gap_tolerance_m": gap_tolerance_m,
                           "gap_peak_to_peak_max_m": gap_peak_to_peak_max_m,
                           "missed_ticks_warn_fraction": missed_ticks_warn_fraction,
                           "held_meaning": HELD_MEANING}
    sp, mean = summary.get("set_point_m"), summary.get("gap_mean_m")
    err, pp = summary.get("gap_mean_error_m"), summary.get("gap_peak_to_peak_m")
    if not _finite(err) and _finite(sp) and _finite(mean):
        err = sp - mean
    missing = summary.get("gap_missing_frames") if _finite(summary.get("gap_missing_frames")) else 0
    steady = summary.get("steady_frames") if _finite(summary.get("steady_frames")) else None
    over = summary.get("gap_judged_over")
    if _finite(err) and _finite(pp):
        out["gap_held"], out["gap_verdict"] = held(
            err, pp, gap_tolerance_m=gap_tolerance_m, gap_peak_to_peak_max_m=gap_peak_to_peak_max_m,
            missing_frames=int(missing), frames=steady)
    elif missing:
        out["gap_held"] = False
        out["gap_verdict"] = f"NOT held: no gap estimate on any of the {int(missing)} judged ticks (no healthy probe)"
    else:
        out["gap_held"] = None
        out["gap_verdict"] = ("not judged: " + (f"nothing to judge in {over}" if isinstance(over, str)
                                                else "no steady-state frames"))
    if isinstance(over, str) and out["gap_held"] is not None:
        out["gap_verdict"] += f"; over {over}"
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
