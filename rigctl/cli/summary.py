"""A run's summary as the command line prints it (``rigctl run`` at the end, ``rigctl runs RUN``)."""
from __future__ import annotations

import math
from typing import Any

from rigctl.data.judgement import describe_course
from rigctl.data.outcome import TRIPPED


def _safety_text(summary: dict[str, Any]) -> str:
    state = summary.get("safety") or summary.get("loop_safety") or "n/a"
    cause = summary.get("trip_cause")
    return f"{state} ({cause})" if state == TRIPPED and cause else str(state)


def truth_text(differences: dict[str, dict[str, Any]]) -> str:
    """Where a simulated rig's truth differs from its nominal configuration, in one line."""
    def v(x: Any) -> str:
        if isinstance(x, (list, tuple)):
            return "[" + ", ".join(v(e) for e in x) + "]"
        return f"{x:.4g}" if isinstance(x, float) else str(x)
    return "; ".join(f"sim.truth.{k} = {v(d['truth'])} (nominal {v(d['nominal'])})" for k, d in differences.items())


def format_summary(summary: dict[str, Any]) -> str:
    def um(k: str) -> str:
        v = summary.get(k)
        return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v * 1e6:.3f} um"

    def num(k: str, scale: float = 1.0, unit: str = "", fmt: str = ".3f") -> str:
        v = summary.get(k)
        return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v * scale:{fmt}} {unit}".rstrip()

    modes, set_points = describe_course(summary)
    rows = [
        ("mode", modes if modes.count("..") > 1 else str(summary.get("mode"))),
        ("set point", set_points if set_points.count("..") > 1 else um("set_point_m")),
        ("gap mean", um("gap_mean_m")),
        ("gap RMS error", um("gap_rms_error_m")),
        ("peak-to-peak oscillation", um("gap_peak_to_peak_m")),
        ("mean friction power loss (100 Hz)", num("power_loss_mean_W", 1, "W")),
        ("ticks / missed / late", f"{summary.get('frames', 0)} / {summary.get('missed_ticks', 0)} / {summary.get('late_ticks', 0)}"),
        ("lateness p99", num("lateness_p99_s", 1e6, "us", ".1f")),
        ("safety", _safety_text(summary)),
        ("state at the end", str(summary.get("state", "n/a"))),
        ("ended", str(summary.get("ended"))),
        ("gap", str(summary.get("gap_verdict", "n/a"))),
        ("timing", str(summary.get("timing_verdict", "n/a"))),
    ]
    fallback = summary.get("fell_back_to_passive")
    if fallback:
        rows.append(("fell back to passive", f"at t = {fallback['t_s']:.4f} s: {fallback['reason']}"))
    truth = summary.get("sim_truth")
    if truth:
        rows.append(("simulated truth differs", truth_text(truth)))
    missing = summary.get("gap_missing_frames")
    if isinstance(missing, int) and missing:
        rows.insert(3, ("ticks without a gap estimate", f"{missing} of {summary.get('steady_frames', '?')} judged"))
    w = max(len(k) for k, _ in rows)
    over = summary.get("gap_judged_over")
    note = (f"(the gap's figures: {over})" if isinstance(over, str)
            else f"(steady-state figures from t = {summary.get('settle_s', 0)} s)")
    return "\n".join(f"  {k:<{w}s}  {v}" for k, v in rows) + f"\n  {note}"
