"""`rigctl study paper --quick`: the paper's qualitative claims that the model reproduces, the
outputs, resuming, the command line.

The quick study (8 s runs, last 2 s analysed, coarse film grid and small table) runs once for
the module. Tolerances are stated with each check; the full study's numbers are in docs/study.md.
"""
from __future__ import annotations

import csv

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.config import ConfigError
from rigctl.studies.paper.plan import AMPLITUDES_N
from rigctl.studies.paper.study import run_paper_study

SP = 99e-6  # config/sim.toml's set point, m


@pytest.fixture(scope="module")
def study(quick_paper_study):
    return quick_paper_study


def col(res, mode, key):
    return np.array([r[key] for r in res["main"][mode]])


def test_no_main_case_trips_and_all_have_their_amplitude(study):
    _, res = study
    for mode in ("passive", "active"):
        assert [r["amplitude_N"] for r in res["main"][mode]] == list(AMPLITUDES_N)
        assert not any(r["tripped"] for r in res["main"][mode])
        assert all(r["contact_fraction"] == 0 for r in res["main"][mode])


def test_active_holds_its_set_point_while_passive_sinks(study):
    _, res = study
    # ATHB: mean gap within 2 um of the set point at every A_D (the integral has settled
    # to about 1 um by the quick run's window; the full run is within 0.1 um).
    assert np.all(np.abs(col(res, "active", "gap_mean_m") - SP) < 2e-6)
    # THB: sinks as A_D grows, strictly, by more than 10 um from 25 to 75 N, and below
    # the set point by at least 10 um everywhere (mean load -A_D, constant pressure).
    g = col(res, "passive", "gap_mean_m")
    assert np.all(np.diff(g) < 0) and g[0] - g[-1] > 10e-6
    assert np.all(g < SP - 10e-6)


def test_active_power_loss_is_lower_and_nearly_constant_passive_grows(study):
    _, res = study
    pa, pp = col(res, "active", "power_mean_W"), col(res, "passive", "power_mean_W")
    # Lower at every A_D, by at least 10 %.
    assert np.all(pa < 0.9 * pp)
    # ATHB nearly constant: spread (max - min) / mean under 10 %.
    assert (pa.max() - pa.min()) / pa.mean() < 0.10
    # THB grows with A_D, strictly, by more than 15 % from 25 to 75 N.
    assert np.all(np.diff(pp) > 0) and pp[-1] > 1.15 * pp[0]
    h = res["headline"]
    assert 0.10 < h["power_reduction_mean"] < 0.60  # the paper: 42 %


def test_oscillation_what_the_model_reproduces(study):
    _, res = study
    # The THB's oscillation (peak-to-peak of the gap) grows with A_D, strictly.
    assert np.all(np.diff(col(res, "passive", "pp_m")) > 0)
    # Against a THB sized for the mean load (about the same mean gap as the ATHB), the loop
    # reduces the oscillation: at least 30 % less peak-to-peak at A_D = 25 and 35 N.
    m = res["main"]["passive_mean_load"]
    a = res["main"]["active"]
    for i in (0, 1):
        assert not m[i]["tripped"]
        assert a[i]["pp_m"] < 0.7 * m[i]["pp_m"]
    # At 75 N that THB lifts off when the load releases and trips the gap limit; the
    # ATHB does not (it lowers the pressure as the gap opens).
    assert m[3]["tripped"] and not a[3]["tripped"]
    # Doubling the gains reduces the ATHB's oscillation (by at least 15 %).
    sens = {r["variant"]: r for r in res["sensitivity"]}
    assert sens["gains_x2"]["active_pp_um"] < 0.85 * sens["baseline"]["active_pp_um"]


def test_outputs_and_report(study):
    out, res = study
    for name in ("pressure.png", "temperature.png", "fig7_trajectories.png", "fig7_trajectories.csv",
                 "fig8_comparison.png", "fig8_comparison.csv", "sensitivity.csv", "results.json", "report.md"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    with open(out / "fig8_comparison.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * len(AMPLITUDES_N)
    assert {r["bearing"] for r in rows} == {"THB", "ATHB", "THB_mean_load"}
    with open(out / "fig7_trajectories.csv") as f:
        header = f.readline().strip().split(",")
    assert header[0] == "t_s" and len(header) == 1 + 2 * len(AMPLITUDES_N)
    report = (out / "report.md").read_text()
    assert "| oscillation (peak-to-peak), best over A_D | up to 85 % |" in report
    assert "| friction power loss, mean over A_D | 42 % |" in report
    assert "**The headline uses this one**" in report
    for assumption in ("Gain units and valve gain", "Taper fraction", "Cavitation model", "Set point",
                       "Passive supply pressure", "Chamber force"):
        assert assumption in report
    # --quick skips the sensitivities that need film tables of their own, and says so.
    assert res["plan"]["skipped"] == ["taper_0.3", "taper_0.7", "full_film"]
    assert "**Skipped in this run**" in report
    assert len(res["claims"]) == 7 and all(c["verdict"] for c in res["claims"])


def test_running_again_resumes_every_case(study):
    out, res = study
    again = run_paper_study(out, quick=True, executor="local:2", progress=False)
    assert again["resumed_cases"] == len(res["cases"]) > 0
    assert all(c["resumed"] for c in again["cases"].values())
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
    for phrase in ("--quick", "--executor", "dask://HOST:PORT", "magnitude of oscillation", "resumes", "--set"):
        assert phrase in text
