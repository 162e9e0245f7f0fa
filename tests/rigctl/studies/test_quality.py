"""The quality index on synthetic frames (normalisation, weights, penalties, window) and the quick study."""
import csv
import math

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.control.frame import DTYPE, SafetyState
from rigctl.studies.quality.index import QualityParams, quality_index


def frames(duration_s=6.0, rate_hz=2000.0, set_point=100e-6, amp=5e-6, freq=8.0, power=40.0):
    """Synthetic frames: the gap oscillating about the set point, constant power loss."""
    n = int(round(duration_s * rate_hz))
    f = np.zeros(n, dtype=DTYPE)
    f["t_s"] = np.arange(n) / rate_hz
    f["tick"] = np.arange(n)
    f["set_point_m"] = set_point
    f["true_gap_m"] = set_point + amp * np.sin(2 * math.pi * freq * f["t_s"])
    f["gap_m"] = f["true_gap_m"]
    f["error_m"] = f["set_point_m"] - f["gap_m"]
    f["power_loss_W"] = power
    return f


def test_normalisation_and_amplitude_definitions():
    p = QualityParams(window_s=4.0)
    q = quality_index(frames(amp=5e-6, power=60.0), 0.0, p)
    # N/N_ref = 60/40, A/A_ref = 10 um p-p / 10 um; default weights 0.5 each.
    assert q.power_loss_W == pytest.approx(60.0)
    assert q.amplitude_m == pytest.approx(10e-6, rel=1e-3)
    assert q.power_term == pytest.approx(0.5 * 1.5)
    assert q.stability_term == pytest.approx(0.5 * 1.0, rel=1e-3)
    assert q.index == pytest.approx(1.25, rel=1e-3)
    assert q.mixed_penalty == 0 and q.contact_penalty == 0 and math.isinf(q.film_parameter)
    rms = quality_index(frames(amp=5e-6), 0.0, QualityParams(amplitude="rms"))
    assert rms.amplitude_m == pytest.approx(5e-6 / math.sqrt(2), rel=1e-3)
    # References scale their terms exactly.
    q2 = quality_index(frames(amp=5e-6, power=60.0), 0.0, QualityParams(power_ref_W=120.0, amplitude_ref_m=20e-6))
    assert q2.power_term == pytest.approx(0.25) and q2.stability_term == pytest.approx(0.25, rel=1e-3)


def test_weights_select_and_scale_the_terms():
    f = frames(amp=3e-6, power=50.0)
    only_p = quality_index(f, 0.0, QualityParams(w_power=1.0, w_stability=0.0))
    only_s = quality_index(f, 0.0, QualityParams(w_power=0.0, w_stability=1.0))
    both = quality_index(f, 0.0, QualityParams(w_power=2.0, w_stability=3.0))
    assert only_p.index == pytest.approx(50.0 / 40.0)
    assert only_s.index == pytest.approx(6e-6 / 10e-6, rel=1e-3)
    assert both.index == pytest.approx(2 * only_p.index + 3 * only_s.index)
    with pytest.raises(ValueError, match="w_power"):
        QualityParams(w_power=-1.0)
    with pytest.raises(ValueError, match="both 0"):
        QualityParams(w_power=0.0, w_stability=0.0)
    with pytest.raises(ValueError, match="amplitude_ref_m"):
        QualityParams(amplitude_ref_m=0.0)
    with pytest.raises(ValueError, match="roughness_m"):
        quality_index(f, -1e-6)


def test_power_is_sampled_at_100_hz_and_only_the_window_counts():
    f = frames(amp=2e-6)
    # Power 40 W on every 20th tick (the 100 Hz samples at 2 kHz), 1000 W in between.
    f["power_loss_W"] = np.where(f["tick"] % 20 == 0, 40.0, 1000.0)
    # A wild start outside the 4 s window must not count.
    f["true_gap_m"][f["t_s"] < 1.0] = 300e-6
    q = quality_index(f, 0.0, QualityParams(window_s=4.0))
    assert q.power_loss_W == pytest.approx(40.0)
    assert q.amplitude_m == pytest.approx(4e-6, rel=1e-3)
    assert q.window_s == pytest.approx(4.0, abs=1e-3)


def test_mixed_lubrication_contact_and_trip_penalties():
    f = frames(set_point=30e-6, amp=0.0)  # h_min = 30 um
    smooth = quality_index(f, 5e-6)  # Lambda = 6
    assert smooth.film_parameter == pytest.approx(6.0) and smooth.mixed_penalty == 0 and not smooth.mixed_lubrication
    rough = quality_index(f, 20e-6)  # Lambda = 1.5: half way to 0
    assert rough.mixed_lubrication and rough.mixed_penalty == pytest.approx(0.5)
    assert rough.index == pytest.approx(smooth.index + 0.5)
    heavy = quality_index(f, 20e-6, QualityParams(w_mixed=4.0))
    assert heavy.mixed_penalty == pytest.approx(2.0)
    touched = f.copy()
    touched["contact"][100] = 1  # before the window: a touch anywhere counts
    q = quality_index(touched, 5e-6)
    assert q.contact and q.contact_penalty == 10.0 and q.index == pytest.approx(smooth.index + 10.0)
    tripped = f.copy()
    tripped["safety"][-5:] = SafetyState.TRIPPED
    assert quality_index(tripped, 5e-6).contact_penalty == 10.0
    lost = f.copy()
    lost["true_gap_m"][-3] = np.nan
    lost["gap_m"][-3] = np.nan
    assert math.isinf(quality_index(lost, 5e-6).index)


def test_quick_quality_study_finds_a_minimising_set_point_per_case(quick_quality_study):
    from rigctl.studies.quality.study import run_quality_study

    out, st = quick_quality_study
    assert len(st.rows) == 3 * 2 * 2
    assert st.csv_path.is_file() and st.report_path.is_file()
    assert sorted(p.name for p in st.plots) == ["quality_AD25.png", "quality_AD75.png"]
    assert all(p.stat().st_size > 5000 for p in st.plots)
    with st.csv_path.open() as f:
        assert len(list(csv.DictReader(f))) == 12
    assert len(st.best) == 4  # one per (roughness, A_D)
    for b in st.best:
        group = [r for r in st.rows if r["roughness_um"] == b["roughness_um"] and r["amplitude_N"] == b["amplitude_N"]]
        pool = [r for r in group if r["reached"]] or group
        assert b["index"] == min(r["index"] for r in pool)
        assert b["set_point_um"] in (60.0, 99.0, 140.0)
        assert f"**{b['set_point_um']:g}**" in st.report_path.read_text()
    by = {(r["set_point_um"], r["roughness_um"], r["amplitude_N"]): r for r in st.rows}
    for ad in (25.0, 75.0):
        # Roughness enters only through the film parameter: same runs, same power and motion.
        assert by[(60.0, 0.4, ad)]["power_loss_W"] == by[(60.0, 20.0, ad)]["power_loss_W"]
        assert by[(60.0, 0.4, ad)]["amplitude_um"] == by[(60.0, 20.0, ad)]["amplitude_um"]
        # A thicker film shears less: the power loss falls with the set point gap.
        assert by[(140.0, 0.4, ad)]["power_loss_W"] < 0.8 * by[(60.0, 0.4, ad)]["power_loss_W"]
        # ... and the softer film lets the rotor move more.
        assert by[(140.0, 0.4, ad)]["amplitude_um"] > by[(99.0, 0.4, ad)]["amplitude_um"]
    # 20 um roughness at a 60 um set point under 75 N: the film parameter falls below 3.
    r = by[(60.0, 20.0, 75.0)]
    assert r["film_parameter"] < 3 and r["mixed_penalty"] > 0
    assert by[(60.0, 0.4, 75.0)]["mixed_penalty"] == 0
    # A second call resumes every case from its run folder and gives the same map.
    again = run_quality_study(out, quick=True, executor="local:2", progress=False)
    assert [r["index"] for r in again.rows] == [r["index"] for r in st.rows]


def test_cli_bad_options_name_the_option(capsys):
    assert main(["study", "quality", "--quick", "--set-points-um", "-5", "60"]) == 2
    assert "--set-points-um -5" in capsys.readouterr().err
    assert main(["study", "quality", "--quick", "--weights", "0", "0"]) == 2
    assert "--weights" in capsys.readouterr().err
    assert main(["study", "quality", "--quick", "--duration", "1"]) == 2
    assert "--duration 1" in capsys.readouterr().err
