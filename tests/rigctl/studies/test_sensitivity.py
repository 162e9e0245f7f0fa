"""The loop's sensitivity: measured on the simulated rig against its prediction, the ISO 14839-3
zones, and ``rigctl analyse --plant`` / ``--measure`` from the command line."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.control.observer_loop import MARGIN_THRESHOLDS, iso_zone, margin_shortfalls
from rigctl.studies.plant.sensitivity import run_measurement


def test_iso_zones_and_the_thresholds():
    assert [iso_zone(v) for v in (1.2, 2.99, 3.0, 3.99, 4.5, 5.0, math.inf)] == ["A", "A", "B", "B", "C", "D", "D"]
    good = {"stable": True, "gain_margin_dB": 10.0, "lower_gain_margin_dB": math.nan, "phase_margin_deg": 40.0,
            "delay_margin_s": 4e-4, "sensitivity_peak": 2.0}
    assert margin_shortfalls(good, 5e-4) == []
    bad = dict(good, gain_margin_dB=5.0, phase_margin_deg=29.0, delay_margin_s=1e-4, sensitivity_peak=3.5,
               lower_gain_margin_dB=-3.0)
    short = margin_shortfalls(bad, 5e-4)
    assert len(short) == 5 and "zone B" in short[-1] and "100 us < 0.5 loop period (250 us)" in short[3]
    assert margin_shortfalls(dict(good, stable=False), 5e-4) == ["the loop is unstable"]
    assert MARGIN_THRESHOLDS["sensitivity_peak"] == 3.0


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    out = tmp_path_factory.mktemp("sensitivity")
    return out, run_measurement(None, ['loop.clock="virtual"'], out, quick=True, seed=1, progress=False)


def test_the_measured_sensitivity_is_the_predicted_one(measured):
    _, r = measured
    meas, pred, sd = (np.asarray(r[k]) for k in ("measured", "predicted", "measured_sd"))
    # Where |S| is above 0.3 (from 90 Hz up: the loop's crossover and its peak) line by line
    # within 20 % (the quick measurement's two realizations leave 7 % of noise there); below, where |S| is a few per cent and the noise of its size, the median of
    # the lines' ratios within 10 %; the peak within 10 %: the law's model is the plant here.
    high = pred > 0.3
    assert np.all(np.abs(meas - pred)[high] <= 0.2 * pred[high])
    assert np.median(meas[~high] / pred[~high]) == pytest.approx(1.0, abs=0.1)
    assert r["peak"] == pytest.approx(r["predicted_at_lines_peak"], rel=0.1)
    assert r["zone"] == "A" and 1.5 < r["peak"] < 2.5 and 150 < r["peak_Hz"] < 400
    assert r["model"] == "nominal"


def test_analyse_measure_from_a_recorded_run_and_plant(measured, quick_plant, capsys, tmp_path):
    out, r = measured
    assert main(["analyse", "--measure", "--from", r["run"], "--out", str(tmp_path), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["peak"] == pytest.approx(r["peak"], rel=1e-12)
    assert (tmp_path / "sensitivity.png").stat().st_size > 10_000
    assert main(["analyse", "--quick", "--plant", str(quick_plant[0] / "plant.toml")]) == 0
    text = capsys.readouterr().out
    assert "the law designed from it" in text and "sensitivity peak" in text and "ISO 14839-3 zone" in text
    assert "phase margin" in text and "delay margin" in text and "the law of the nominal model" in text
    assert main(["analyse", "--quick", "--plant", str(quick_plant[0] / "plant.toml"), "--json"]) == 0
    j = json.loads(capsys.readouterr().out)
    assert j["law"]["zone"] in "ABCD" and j["plant_file_sha256"] == quick_plant[1].sha256
    # The identified law is better placed than the nominal one around the identified plant.
    assert j["law"]["sensitivity_peak"] < j["nominal"]["sensitivity_peak"]


def test_analyse_from_needs_measure(capsys):
    assert main(["analyse", "--from", "somewhere"]) == 2
    assert "give --measure with it" in capsys.readouterr().err
