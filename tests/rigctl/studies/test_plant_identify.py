"""``rigctl identify``: the plant identified on a rig unlike its nominal model, its file, a refit,
the fit against a synthetic plant, and the law designed from the file."""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from truths import IDENTIFY_TRUTH
from drivers.channels import ChannelMap
from rigctl.cli import main
from rigctl.config.loading import ConfigError
from rigctl.data.metadata import sha256
from rigctl.data.runs import open_run
from rigctl.config.plant_file import read_plant_file
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_rig, run_session
from rigctl.studies.plant.fit import NAMES, fit_plant, model_response
from rigctl.studies.plant.response import Response
from rigctl.studies.plant.truth import true_plant
from rigctl.studies.sweep import QUICK_SETS


@pytest.fixture(scope="module")
def truth():
    cfg, _ = load_rig_config(None, list(QUICK_SETS) + list(IDENTIFY_TRUTH))
    rig = build_rig(cfg, ChannelMap(cfg.channels))
    return true_plant(cfg, rig)


def test_the_identified_plant_is_the_true_rigs_linearisation(quick_plant, truth):
    _, pf = quick_plant
    pl, per_kg = pf.plant, pf.identification["per_unit_mass"]
    # The valve, measured directly: within 3 %, and its dead time within 20 us of 150 us.
    assert pl.valve_gain_Pa_per_V == pytest.approx(truth.valve_gain_Pa_per_V, rel=0.03)
    assert pl.valve_time_constant_s == pytest.approx(truth.valve_time_constant_s, rel=0.03)
    assert pl.valve_dead_time_s == pytest.approx(150e-6, abs=20e-6)
    # The film per unit mass (what the excitation determines): within 5 % of the true film's
    # slopes at the set point under the true rotor's load.
    m = truth.mass_kg
    assert per_kg["stiffness_per_kg"] == pytest.approx(truth.stiffness_N_per_m / m, rel=0.05)
    assert per_kg["damping_per_kg"] == pytest.approx(truth.damping_Ns_per_m / m, rel=0.05)
    assert per_kg["force_per_Pa_per_kg"] == pytest.approx(truth.force_per_Pa_m2 / m, rel=0.05)
    # The mass is the nominal one, given, not the true 6 kg: K, B and G are per it.
    assert pl.mass_kg == 5.5 and pf.identification["mass_determined"] is False
    assert pl.stiffness_N_per_m == pytest.approx(per_kg["stiffness_per_kg"] * 5.5, rel=1e-12)
    # Each value carries a standard error of a few per cent at most, and the fit is sound.
    for key, err in pf.standard_error.items():
        value = getattr(pl, key if key != "rotor_mass_kg" else "mass_kg")
        assert 0 < err < (0.05 * value if key != "valve_dead_time_s" else 20e-6), key
    assert pf.identification["chi2_per_dof"] < 3.0
    assert pf.identification["rms_relative_residual_pressure"] < 0.1
    # The operating point: the set point, held within a few micrometres through the excitation.
    op = pf.operating_point
    assert op["gap_m"] == pytest.approx(99e-6, abs=0.5e-6) and op["gap_max_m"] - op["gap_min_m"] < 15e-6


def test_the_plant_file_names_its_run_and_its_figure_is_written(quick_plant):
    out, pf = quick_plant
    run = open_run(pf.source["run"])
    assert pf.source["recording_sha256"] == sha256((run.path / "recording.arrow").read_bytes())
    assert pf.source["backend"] == "sim" and pf.source["clock"] == "virtual"
    assert (out / "response.png").stat().st_size > 10_000
    rows = (out / "response.csv").read_text().splitlines()
    assert len(rows) == 1 + pf.identification["lines"]


def test_a_refit_of_the_recorded_run_gives_the_same_plant_and_another_mass_scales_the_film(tmp_path, quick_plant,
                                                                                           capsys):
    _, pf = quick_plant
    assert main(["identify", "--from", pf.source["run"], "--out", str(tmp_path / "a")]) == 0
    again = read_plant_file(tmp_path / "a" / "plant.toml").plant
    assert again == pf.plant
    assert main(["identify", "--from", pf.source["run"], "--out", str(tmp_path / "b"), "--mass-kg", "6"]) == 0
    heavy = read_plant_file(tmp_path / "b" / "plant.toml").plant
    assert heavy.stiffness_N_per_m == pytest.approx(pf.plant.stiffness_N_per_m * 6 / 5.5, rel=1e-9)
    assert heavy.valve_gain_Pa_per_V == pf.plant.valve_gain_Pa_per_V
    assert "given by --mass-kg" in capsys.readouterr().out


def test_the_fit_recovers_a_synthetic_plant_with_its_dead_time():
    values = {"valve_gain_Pa_per_V": 1.7e5, "valve_time_constant_s": 0.004, "valve_dead_time_s": 0.3e-3,
              "stiffness_per_kg": 1.3e5, "damping_per_kg": 600.0, "force_per_Pa_per_kg": 9e-4}
    f = np.geomspace(1.0, 400.0, 30)
    hx, hp = model_response(values, f, 5e-4)
    rng = np.random.default_rng(0)
    noisy = [h * (1 + 0.005 * (rng.standard_normal(h.size) + 1j * rng.standard_normal(h.size))) for h in (hx, hp)]
    var = [(0.005 * np.abs(h)) ** 2 for h in (hx, hp)]
    resp = Response(frequencies_Hz=f, gap=noisy[0], pressure=noisy[1], command=np.ones(f.size), gap_var=var[0],
                    pressure_var=var[1], command_var=var[1] * 0, gap_each=noisy[0][None], pressure_each=noisy[1][None],
                    command_each=np.ones((1, f.size)), realizations=4, windows=8, period_s=1.0)
    from rigctl.studies.plant.identify import initial_guess

    fit = fit_plant(resp, 5e-4, initial_guess(resp))
    for name in NAMES:
        tol = 3e-6 if name == "valve_dead_time_s" else 0.01 * values[name]
        assert fit.values[name] == pytest.approx(values[name], abs=tol), name
        # ... and within four of its own standard errors.
        assert abs(fit.values[name] - values[name]) < 4 * fit.standard_errors[name], name
    assert fit.chi2_per_dof == pytest.approx(1.0, abs=0.4)


def test_the_law_from_the_plant_file_runs_and_law_json_names_it(tmp_path, quick_plant):
    out, pf = quick_plant
    sets = [*QUICK_SETS, *IDENTIFY_TRUTH, 'loop.clock="virtual"', "loop.duration_s=3.0",
            f'recording.root="{tmp_path}"', f'control.observer.plant_file="{out / "plant.toml"}"']
    # The default effort's law around this faster valve, 150 us late, has a phase margin
    # just short of 30 deg: refused, with the effort that meets the thresholds.
    cfg, raw = load_rig_config(None, sets)
    with pytest.raises(ConfigError, match=r"phase margin 29\.\d deg < 30 deg.*effort_Pa_per_um = (\S+) meets them") as e:
        run_session(cfg, raw, seed=2, progress=False)
    effort = float(re.search(r"effort_Pa_per_um = (\S+) meets", str(e.value)).group(1))
    assert 3e3 < effort < 5e3
    cfg, raw = load_rig_config(None, sets + [f"control.observer.effort_Pa_per_um={effort}"])
    res = run_session(cfg, raw, seed=2, progress=False)
    law = json.loads((res.run_dir / "law.json").read_text())
    assert law["source"]["plant_file_sha256"] == pf.sha256
    assert law["plant"]["valve_gain_Pa_per_V"] == pf.plant.valve_gain_Pa_per_V
    assert law["output_delay_ticks"] == 0 and law["plant"]["valve_dead_time_s"] == pf.plant.valve_dead_time_s
    assert res.summary["gap_verdict"].startswith("held")


@pytest.mark.parametrize("argv, message", [
    (["--rms-V", "0"], "--rms-V 0: allowed 0 < rms <= 1 V"),
    (["--law", "pid"], "invalid choice"),
    (["--mass-kg", "-1"], "--mass-kg -1: must be a positive mass"),
])
def test_bad_identify_options_exit_2_naming_the_option(tmp_path, capsys, argv, message):
    try:
        code = main(["identify", "--quick", "--clock", "virtual", "--out", str(tmp_path), *argv])
    except SystemExit as e:  # argparse's own refusal
        code = e.code
    assert code == 2
    assert message in capsys.readouterr().err


def test_a_run_without_an_excitation_cannot_be_fitted(tmp_path, capsys):
    cfg, raw = load_rig_config(None, [*QUICK_SETS, 'loop.clock="virtual"', "loop.duration_s=0.2",
                                      f'recording.root="{tmp_path / "runs"}"'])
    res = run_session(cfg, raw, progress=False)
    assert main(["identify", "--from", str(res.run_dir), "--out", str(tmp_path / "x")]) == 2
    assert "carried no excitation" in capsys.readouterr().err
    assert main(["identify", "--from", str(res.run_dir), "--set", "loop.rate_hz=5000"]) == 2
    assert "--config and --set do not apply" in capsys.readouterr().err
