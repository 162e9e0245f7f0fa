"""`rigctl study paper --quick`: the paper profile reproduces the paper's headline figures, the
realizable rig stands beside it, the outputs, the wording, resuming, the command line.

The quick study (paper profile 4 s runs, realizable rig 8 s runs, the last 2 s analysed, coarse
film grid and small table) runs once for the module. Tolerances are stated with each check; the
full study's numbers are in docs/study.md.
"""
from __future__ import annotations

import csv
import re

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.config.loading import ConfigError
from rigctl.studies.paper.plan import AMPLITUDES_N
from rigctl.studies.paper.study import run_paper_study


@pytest.fixture(scope="module")
def study(quick_paper_study):
    return quick_paper_study


def col(main, mode, key):
    return np.array([r[key] for r in main[mode]])


def test_the_paper_profile_reproduces_the_papers_headline(study):
    _, res = study
    h = res["headline"]
    # config/paper-sim.toml holds the values identified from the claims: up to 85 % less
    # oscillation and 42 % less power loss, each within 5 percentage points (the
    # identification puts them within 2; the quick film grid and runs move them by about 1).
    assert abs(h["oscillation_reduction_max"] - 0.85) < 0.05
    assert abs(h["power_reduction_mean"] - 0.42) < 0.05
    assert res["claims"][0]["verdict"] == "reproduced" and res["claims"][3]["verdict"] == "reproduced"
    # Every claim together: the identification's objective stays small (it is 2.7 at the
    # identified values; each tolerance is one unit of a residual).
    assert res["objective"]["J"] < 5.0
    for mode in ("passive", "active"):
        assert [r["amplitude_N"] for r in res["main"][mode]] == list(AMPLITUDES_N)
        assert not any(r["tripped"] for r in res["main"][mode])
        assert all(r["valve_saturated_fraction"] == 0 for r in res["main"]["active"])


def test_the_paper_profile_shows_the_papers_trends(study):
    _, res = study
    m, sp = res["main"], res["operating_point"]["set_point_m"]
    # The ATHB holds its set point (mean gap within 1 um); the THB sinks strictly with A_D.
    assert np.all(np.abs(col(m, "active", "gap_mean_m") - sp) < 1e-6)
    assert np.all(np.diff(col(m, "passive", "gap_mean_m")) < 0)
    # Power: the ATHB's nearly constant (spread under 5 %), the THB's grows strictly.
    pa, pp = col(m, "active", "power_mean_W"), col(m, "passive", "power_mean_W")
    assert (pa.max() - pa.min()) / pa.mean() < 0.05 and np.all(np.diff(pp) > 0)
    # Oscillation: the THB's grows strictly; the ATHB's grows by less than half as much.
    ta, tp = col(m, "active", "pp_m"), col(m, "passive", "pp_m")
    assert np.all(np.diff(tp) > 0)
    assert ta[-1] - ta[0] < 0.5 * (tp[-1] - tp[0])
    # Doubling the gains (= the valve gain) cuts the ATHB's peak-to-peak by at least 30 %.
    sens = {r["variant"]: r for r in res["sensitivity"]}
    assert sens["gains_x2"]["active_pp_um"] < 0.7 * sens["baseline"]["active_pp_um"]


def test_the_realizable_rig_runs_beside_it(study):
    _, res = study
    rig = res["rig"]
    for mode in ("passive", "active", "passive_mean_load"):
        assert [r["amplitude_N"] for r in rig["main"][mode]] == list(AMPLITUDES_N)
    assert res["rig_operating_point"]["rate_hz"] == 2000.0 and res["operating_point"]["rate_hz"] == 20000.0
    assert len(rig["claims"]) == len(res["claims"]) and np.isfinite(rig["objective"]["J"])


def test_outputs_figures_and_wording(study):
    out, res = study
    for name in ("pressure.png", "temperature.png", "fig7_trajectories.png", "fig7_trajectories.csv",
                 "fig7_trajectories_rig.png", "fig7_trajectories_rig.csv", "fig8_comparison.png",
                 "fig8_comparison_rig.png", "fig8_comparison.csv", "sensitivity.csv", "results.json", "report.md"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    with open(out / "fig8_comparison.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 3 * len(AMPLITUDES_N)
    assert {(r["profile"], r["bearing"]) for r in rows} == {
        (p, b) for p in ("paper", "rig") for b in ("THB", "ATHB", "THB_mean_load")}
    for name in ("fig7_trajectories.csv", "fig7_trajectories_rig.csv"):
        with open(out / name) as f:
            header = f.readline().strip().split(",")
        assert header[0] == "t_s" and len(header) == 1 + 2 * len(AMPLITUDES_N)
    report = (out / "report.md").read_text()
    assert "| oscillation (peak-to-peak), best over A_D | up to 85 % less |" in report
    assert "| friction power loss, mean over A_D | 42 % less |" in report
    # A reduction is worded "x % less" or "x % more": never a negative percentage.
    assert not re.search(r"-\d+(\.\d+)? %", report)
    for heading in ("## Headline", "### Per bearing, realizable rig", "## The paper's claims", "### Why the two differ",
                    "## Assumptions the paper leaves open", "**Skipped in this run**"):
        assert heading in report, heading
    # --quick runs the gains x 2 and passive pressure variants only, and says what it skipped.
    assert res["plan"]["skipped"] == ["gains_x0.5", "taper_0.3", "taper_0.7", "full_film", "sp_-10um", "sp_+10um",
                                      "no_chamber"]


def test_running_again_resumes_every_case(study):
    out, res = study
    again = run_paper_study(out, quick=True, executor="local:2", progress=False)
    assert again["resumed_cases"] == len(res["cases"]) > 0
    assert again["headline"] == res["headline"]


def test_a_folder_with_other_settings_is_refused(study):
    out, _ = study
    with pytest.raises(ConfigError, match="--out .*other settings"):
        run_paper_study(out, quick=True, overrides=["sim.rotor_mass_kg=6"], progress=False)


def test_help_teaches(capsys):
    with pytest.raises(SystemExit) as e:
        main(["study", "paper", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for phrase in ("--quick", "--executor", "dask://HOST:PORT", "--rig", "config/paper-sim.toml", "config/sim.toml",
                   "magnitude of oscillation", "resumes", "--set", "% less"):
        assert phrase in text, phrase
