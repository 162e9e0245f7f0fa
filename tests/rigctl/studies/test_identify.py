"""``rigctl study identify``: the quick identification on the simulated rig, its outputs, the
recovery of a known valve gain, resuming and the command line.

The quick identification (3 s runs, last 1 s analysed, coarse film grid and small table, 4
valve gains x 2 loop rates, 3 set points, 3 passive pressures, taper held) runs once for the
module. Tolerances are stated with each check; the full identification is in docs/study.md.
"""
from __future__ import annotations

import csv

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.config.loading import ConfigError
from rigctl.studies.paper.claims import AMPLITUDES_N, PAPER_CLAIMS, with_targets
from rigctl.studies.identify.study import QUICK, run_identify
from rigctl.studies.identify.fit import mesh
from rigctl.studies.identify.space import Grid, Point
from rigctl.cli import build_parser
from rigctl.cli.identify import default_out


@pytest.fixture(scope="module")
def quick(quick_identification):
    return quick_identification


def claim(res, key):
    return next(c for c in res["claims"] if c["key"] == key)


def test_the_estimate_meets_the_papers_headline_figures_in_its_own_runs(quick):
    _, res = quick
    # Within 10 percentage points of up to 85 % less oscillation and 42 % less power loss
    # (the paper study's "reproduced"), measured by the runs at the estimate.
    assert abs(claim(res, "oscillation_up_to")["value"] - 0.85) < 0.10
    assert abs(claim(res, "power_less")["value"] - 0.42) < 0.10
    assert not any(res["check"]["tripped"])
    # The ATHB holds its set point: mean gap within 1 um at every A_D (3 s runs).
    sp = res["estimate"]["set_point_m"]
    assert np.all(np.abs(np.array(res["check"]["athb_gap_mean_m"]) - sp) < 1e-6)
    # The surface the estimate was found on agrees with the runs: J within 2 of theirs.
    assert abs(res["J_check"] - res["J_min"]) < 2.0


def test_the_slow_loop_cannot_meet_the_claims_and_the_set_point_is_pinned_by_the_power_claim(quick):
    _, res = quick
    # At 2 kHz the paper's PID without a derivative filter trips (or falls far short) at the
    # gains that would give 85 %: only the faster rate is consistent with the claims.
    assert 2000.0 not in res["intervals"]["rate_hz"]["consistent"]
    # The power claim pins the set point inside the range tried (99..140 um).
    iv = res["intervals"]["set_point_m"]
    assert not iv["open_low"] and iv["lo"] > 100e-6


def test_outputs_have_their_rows_and_columns(quick):
    out, res = quick
    for name in ("report.md", "results.json", "map_oscillation.png", "map_oscillation.csv", "map_power.png",
                 "map_power.csv", "profiles.png", "profiles.csv"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    m = mesh(Grid(**res["grid"]), Point(**res["nominal"]), with_taper=False)
    with open(out / "map_oscillation.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == m["valve_gain_Pa_per_V"].size * len(QUICK.grid.rate_hz)
    assert {"valve_gain_Pa_per_V", "rate_hz", "oscillation_reduction_up_to", "simulated", "tripped"} <= set(rows[0])
    assert all(f"athb_pp_um_A{a:g}" in rows[0] for a in AMPLITUDES_N)
    assert sum(int(r["simulated"]) for r in rows) == len(QUICK.grid.valve_gain_Pa_per_V) * len(QUICK.grid.rate_hz)
    with open(out / "map_power.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == m["set_point_m"].size * m["passive_supply_pressure_Pa"].size
    assert {"set_point_m", "passive_supply_pressure_Pa", "power_reduction_mean"} <= set(rows[0])
    with open(out / "profiles.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["parameter"] for r in rows} == set(res["intervals"])
    report = (out / "report.md").read_text()
    for phrase in ("## Estimate", "| valve gain K_sv |", "## The claims, the objective and the residuals",
                   "Which claim constrains which parameter", "## The runs at the estimate", "map_power.png"):
        assert phrase in report, phrase
    assert len(res["claims"]) == len(PAPER_CLAIMS)


def test_running_again_resumes_every_case(quick):
    out, res = quick
    again = run_identify(out, quick=True, executor="local:1", progress=False)
    assert again["resumed_cases"] == again["cases"] == res["cases"]
    assert again["estimate"] == res["estimate"]


def test_a_folder_with_other_settings_is_refused(quick):
    out, _ = quick
    with pytest.raises(ConfigError, match="--out .*other settings"):
        run_identify(out, quick=True, grid=QUICK.grid.replace(rate_hz=[10000.0]), progress=False)


def test_the_identifier_recovers_a_known_valve_gain(tmp_path):
    # Claims computed on a configuration with K_sv = 250 kPa/V (between the grid's 200 and
    # 300 kPa/V), everything else held at that configuration's values.
    truth = QUICK.grid.replace(valve_gain_Pa_per_V=[2.5e5], rate_hz=[10000.0], set_point_m=[120e-6],
                               passive_supply_pressure_Pa=[3000.0])
    t = run_identify(tmp_path / "truth", quick=True, executor="local:2", grid=truth, progress=False)
    targets = {c["key"]: c["value"] for c in t["claims"]}
    grid = truth.replace(valve_gain_Pa_per_V=[1e5, 2e5, 3e5, 4e5])
    r = run_identify(tmp_path / "fit", quick=True, executor="local:2", grid=grid,
                     claims=with_targets(targets), progress=False)
    # Within 10 % (the mesh's step is 2 %; between nodes the surface interpolates in log K).
    assert r["estimate"]["valve_gain_Pa_per_V"] == pytest.approx(2.5e5, rel=0.10)
    assert r["intervals"]["valve_gain_Pa_per_V"]["verdict"] == "pinned down"
    assert r["J_check"] < 1.0


def test_help_teaches(capsys):
    with pytest.raises(SystemExit) as e:
        main(["study", "identify", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for phrase in ("--quick", "--executor", "--claim", "valve gain", "loop rate", "85 %", "42 %", "J = sum",
                   "map_oscillation.png", "resumable"):
        assert phrase in text, phrase


@pytest.mark.parametrize("args, message", [
    (["--rates-kHz", "50"], "--rates-kHz 50: must be 0.01..20 kHz"),
    (["--claim", "power_lost=0.4"], "--claim: claim 'power_lost': unknown"),
    (["--claim", "power_less"], "--claim 'power_less': expected KEY=NUMBER"),
    (["--taper-fractions", "1.2"], "--taper-fractions 1.2: must be between 0 and 1"),
])
def test_bad_options_are_one_line_errors(tmp_path, capsys, args, message):
    assert main(["study", "identify", "--quick", "--out", str(tmp_path / "x"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_an_identification_of_other_settings_gets_a_folder_of_its_own():
    # Without --out every grid, claim and override has its own folder: the help's examples
    # run in any order, none finding the folder of another.
    parse = build_parser().parse_args
    assert default_out(parse(["study", "identify"])) == "studies/identify"
    assert default_out(parse(["study", "identify", "--quick"])) == "studies/identify-quick"
    a = default_out(parse(["study", "identify", "--valve-gains-kPa-per-V", "100", "200", "--rates-kHz", "20"]))
    b = default_out(parse(["study", "identify", "--taper-fractions", "0.5"]))
    c = default_out(parse(["study", "identify", "--claim", "oscillation_up_to=0.80"]))
    assert len({a, b, c}) == 3 and all(x.startswith("studies/identify-") for x in (a, b, c))
    assert default_out(parse(["study", "identify", "--taper-fractions", "0.5"])) == b  # the same: resumes
