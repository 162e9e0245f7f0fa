"""Honest summaries: the run's course with its times, the judgement over its steady part, a
gap estimate that went missing counted, a rotor past the probes said as such."""
from __future__ import annotations

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.cli.summary import format_summary
from rigctl.control.safety import SafetyMonitor
from rigctl.data.judgement import Course, describe_course
from rigctl.data.runs import open_run
from rigctl.studies.sweep import QUICK_SETS
from stand_in_loop import UM, make_loop

FAST = [a for s in QUICK_SETS for a in ("--set", s)]


def test_a_mid_run_change_is_listed_and_the_judgement_starts_after_it(tmp_path, capsys):
    plan = tmp_path / "step.toml"
    plan.write_text('[[step]]\ndo = "set_point"\nvalue_m = 95e-6\nat_s = 1.0\n'
                    '[[step]]\ndo = "mode"\nmode = "manual"\nvalue_V = 0.0299\nat_s = 1.2\n'
                    '[[step]]\ndo = "mode"\nmode = "active"\nat_s = 1.4\n')
    assert main(["run", "--clock", "virtual", "--quiet", "--duration", "2.4", "--out", str(tmp_path / "r"),
                 *FAST, "--plan", str(plan)]) == 0
    out = capsys.readouterr().out
    run = open_run(next((tmp_path / "r").iterdir()))
    s = run.summary
    assert [m[1] for m in s["modes"]] == ["active", "manual", "active"]
    assert [p[1] for p in s["set_points_m"]] == pytest.approx([99e-6, 95e-6])
    assert s["set_point_m"] == pytest.approx(95e-6) and s["mode"] == "active"  # what it ended with
    # No steady marks: judged from loop.settle_s (0.5 s) after the last change (active at 1.4 s).
    assert s["gap_judged_over"].startswith("the frames from 1.90 s (loop.settle_s after the last change")
    f = run.session_frames
    judged = f[f["t_s"] >= 1.9]
    assert s["steady_frames"] == len(judged)
    assert s["gap_mean_m"] == pytest.approx(judged["gap_m"].mean(), rel=1e-12)
    assert "active 0.00..1.20 s, manual 1.20..1.40 s, active 1.40..the end" in out
    assert "99.000 um 0.00..1.00 s, 95.000 um 1.00..the end" in out


def test_an_armed_start_is_in_the_course_not_a_mode():
    c = Course()
    c.on_event(0.0, "start", {"mode": "active", "set_point_m": 99e-6})
    c.on_event(0.0, "state", {"from": "idle", "to": "armed"})
    c.on_event(0.2, "state", {"from": "armed", "to": "running"})
    c.on_event(0.2, "mode", {"from": "active", "to": "manual"})
    c.on_event(0.6, "mode", {"from": "manual", "to": "active"})
    c.on_event(0.7, "state", {"from": "running", "to": "tripped"})
    c.on_event(0.8, "mode", {"from": "active", "to": "manual", "applies_at": "reset"})  # not driven
    modes, _ = describe_course(c.figures())
    assert modes == "armed 0.00..0.20 s, manual 0.20..0.60 s, active 0.60..0.70 s, tripped 0.70..the end"
    windows, words = c.windows(0.5)
    # The trip at 0.7 s is inside the judged part, not the start of another: from the last
    # change of what the loop drives (active at 0.6 s).
    assert windows == [(1.1, np.inf)] and "after the last change of mode, set point or running, at 0.60 s" in words


def test_a_rotor_past_the_probes_is_said_as_such():
    # The stand-in's probes span 0..200 um (0..10 V): the rotor pushed to 300 um rails all four.
    loop, rig, frames, ev = make_loop(safety=SafetyMonitor(min_gap_m=5 * UM, max_gap_m=195 * UM,
                                                           max_supply_pressure_Pa=1e6))
    loop.run(n_ticks=50)
    rig.force = 300 * UM
    loop.run(n_ticks=200)
    trip = next(d for _, k, d in ev if k == "safety" and d["to"] == "tripped")
    assert trip["cause"] == "no_gap"
    assert trip["reason"] == ("the rotor is past the probes' range: probes 1, 2, 3, 4 at the far end of their "
                              "span (gap above 200 um)")
    assert loop.safety.reason == trip["reason"]


def test_no_n_a_beside_a_figure_of_the_same_frames():
    # A run whose gap estimate went missing for a while: the gap's figures are those of the
    # ticks that had one, the missing ones counted; never "n/a" beside a peak-to-peak.
    s = {"mode": "active", "set_point_m": 99e-6, "gap_mean_m": 98e-6, "gap_rms_error_m": 2e-6,
         "gap_peak_to_peak_m": 81.7e-6, "gap_mean_error_m": 1e-6, "gap_missing_frames": 40, "steady_frames": 9000,
         "gap_verdict": "x"}
    text = format_summary(s)
    assert "n/a" not in text.split("mean friction")[0]
    row = next(line for line in text.splitlines() if "ticks without a gap estimate" in line)
    assert row.split()[-4:] == ["40", "of", "9000", "judged"]
