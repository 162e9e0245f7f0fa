"""``rigctl study robustness``: the laws on simulated rigs unlike their model, the targets it
judges, its table and figure (the suite's quick study: the valve 2.5x stronger, 2x faster)."""
from __future__ import annotations

import json
import math

import pytest

from rigctl.cli import main
from rigctl.config.rig import load_rig_config
from rigctl.studies.robustness import QUICK_RIGS, RIGS, judge, slug, truth_sets


def test_each_rig_is_a_truth_against_the_nominal_configuration():
    cfg, _ = load_rig_config(None, [])
    sets = dict(s.split("=", 1) for s in truth_sets(cfg, dict(RIGS)["all at once, stiff"]))
    assert float(sets["sim.truth.valve_gain_Pa_per_V"]) == pytest.approx(2.0 * 100e3)
    assert float(sets["sim.truth.valve_time_constant_s"]) == pytest.approx(0.5 * 0.005)
    assert float(sets["sim.truth.rotor_mass_kg"]) == pytest.approx(1.25 * 5.5)
    assert float(sets["sim.truth.viscosity_Pa_s"]) == pytest.approx(1.2 * cfg.fluid.viscosity_Pa_s)
    assert sets["sim.truth.taper_fraction"] == "0.3" and sets["sim.truth.cavitation"] == '"jfo"'
    assert truth_sets(cfg, {}) == []
    # Every rig's truth is a configuration the simulated rig accepts.
    for _, truth in RIGS:
        load_rig_config(None, truth_sets(cfg, truth))


def _row(passive=50e-6, nominal=6e-6, identified=5e-6, oracle=4e-6, mean=99.5e-6, ident=0.05, dead=5e-6,
         nominal_ended="completed", watch=0.5, cause=None):
    law = {"ended": "completed", "trip_cause": None, "mean_gap_m": 99e-6}
    return {"set_point_m": 99e-6, "nominal_watch": {"ratio": watch},
            "identification_errors": {"largest": ident, "dead_time_s": dead},
            "laws": {"passive": {**law, "peak_to_peak_m": passive},
                     "nominal": {**law, "peak_to_peak_m": nominal, "ended": nominal_ended, "trip_cause": cause},
                     "identified": {**law, "peak_to_peak_m": identified, "mean_gap_m": mean},
                     "oracle": {**law, "peak_to_peak_m": oracle}}}


def test_the_targets_of_a_row():
    ok = judge(_row())
    assert ok["all"] and ok["ratio_to_oracle"] == pytest.approx(1.25) and ok["reduction_ok"] is True
    assert ok["identified_reduction"] == pytest.approx(0.9) and ok["mean_error_m"] == pytest.approx(0.5e-6)
    assert not judge(_row(identified=6.5e-6))["within_ratio"]           # 1.6x the oracle
    assert judge(_row(identified=11e-6, oracle=7.5e-6))["reduction_ok"] is False  # 78 % where the oracle gives 85 %
    # Where the oracle gives less than 85 % the 80 % does not apply (only the ratio does).
    weak = judge(_row(passive=20e-6, identified=5e-6, oracle=4e-6))
    assert weak["reduction_ok"] is None and weak["all"]
    assert not judge(_row(mean=97.5e-6))["all"]
    assert not judge(_row(ident=0.11))["identification_ok"] and not judge(_row(dead=30e-6))["identification_ok"]
    # The nominal law: held below the interlock's thresholds, or tripped on an oscillation;
    # completed with the watch above 1 (an interlock switched off), or tripped on another cause, is not.
    assert judge(_row(nominal_ended="tripped", cause="oscillation", nominal=math.nan))["nominal_detected"]
    assert not judge(_row(watch=1.3))["nominal_detected"]
    assert not judge(_row(nominal_ended="tripped", cause="gap_low"))["nominal_detected"]


def test_the_quick_study_meets_the_targets_on_the_strong_fast_valve(quick_robustness):
    out, result = quick_robustness
    (row,) = result["rigs"]
    assert row["rig"] == QUICK_RIGS[0] and row["truth"] == {"valve_gain": 2.5, "time_constant": 0.5}
    laws = row["laws"]
    assert all(laws[k]["ended"] == "completed" for k in ("passive", "identified", "oracle"))
    t = row["targets"]
    assert t["all"], t
    # The nominal law on this valve is held (the earlier law limit-cycled here) and far from the interlock.
    assert laws["nominal"]["ended"] == "completed" and row["nominal_watch"]["ratio"] < 1.0
    assert laws["nominal"]["peak_to_peak_m"] < 0.2 * laws["passive"]["peak_to_peak_m"]
    # The identified valve is the true one within 3 %, the film within 10 %.
    e = row["identification_errors"]
    assert abs(e["valve_gain"]) < 0.03 and abs(e["time_constant"]) < 0.03 and e["largest"] < 0.1
    assert (out / "robustness.png").stat().st_size > 10_000
    assert (out / slug(QUICK_RIGS[0]) / "identify" / "plant.toml").is_file() and (out / slug(QUICK_RIGS[0]) / "oracle.toml").is_file()
    assert "| valve x2.5 stronger, x2 faster |" in (out / "report.md").read_text()


def test_the_study_resumes_and_prints_its_table(quick_robustness, capsys):
    out, result = quick_robustness
    runs = sorted(p for p in (out / "runs").rglob("summary.json"))
    assert main(["study", "robustness", "--quick", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert sorted(p for p in (out / "runs").rglob("summary.json")) == runs  # nothing ran again
    assert "identified um (less)" in text and "targets met on 1" in text
    assert json.loads((out / "results.json").read_text())["rigs"][0]["laws"] == result["rigs"][0]["laws"]


def test_an_unknown_rig_is_refused_naming_the_allowed_ones(tmp_path, capsys):
    assert main(["study", "robustness", "--quick", "--rig", "valve x9", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--rig 'valve x9'" in err and "'mass x0.8'" in err and err.count("\n") == 1
