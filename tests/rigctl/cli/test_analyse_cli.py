"""rigctl analyse: the operating point, margins consistent with LoopModel, the rate x T_sv table, errors."""
import json
import math

import numpy as np
import pytest

from rigctl.studies.loop.analysis import LoopModel
from rigctl.cli import main

# The PID's loop as the paper's gains make it with a 10 kPa/V valve (the figures docs/tune.md quotes).
QUICK = ["--quick", "--set", "control.law=pid", "--set", "sim.valve_gain_Pa_per_V=1e4"]


def run_json(capsys, *args):
    assert main(["analyse", *QUICK, "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_operating_point_carries_the_load_and_margins_match_loop_model(capsys):
    r = run_json(capsys)
    op, mg = r["operating_point"], r["margins"]
    # Mean load: the 5.5 kg rotor's weight plus the paper's mean load A_D = 50 N.
    assert op["load_N"] == pytest.approx(5.5 * 9.81 + 50.0, rel=1e-3)
    assert op["gap_m"] == pytest.approx(99e-6)
    assert 0 < op["supply_pressure_Pa"] < 100e3
    assert op["stiffness_N_per_m"] > 0 and op["damping_Ns_per_m"] > 0 and op["force_per_Pa_m2"] > 0
    from drivers.film_cache import load_or_build
    from drivers.backends.sim import SimConfig
    from rigctl.config.rig import load_rig_config
    from rigctl.cli.tune import QUICK_SETS

    cfg, _ = load_rig_config(None, list(QUICK_SETS) + ["sim.valve_gain_Pa_per_V=1e4"])
    table = load_or_build(cfg.model_part(), SimConfig.model_validate(cfg.sim).table, progress=False)
    assert table.force(op["gap_m"], op["supply_pressure_Pa"]) == pytest.approx(op["load_N"], rel=1e-6)
    m = LoopModel(mass_kg=5.5, stiffness_N_per_m=op["stiffness_N_per_m"], damping_Ns_per_m=op["damping_Ns_per_m"],
                  force_per_Pa_m2=op["force_per_Pa_m2"], valve_gain_Pa_per_V=1e4, valve_time_constant_s=5e-3,
                  kp=7.5, ki=15.0, kd=0.05, error_scale=1e3, loop_rate_hz=2000.0)
    ref = m.margins()
    assert mg["gain_margin_dB"] == pytest.approx(ref["gain_margin_dB"], rel=1e-9)
    assert mg["phase_margin_deg"] == pytest.approx(ref["phase_margin_deg"], rel=1e-9)
    assert mg["stable"] and 8 < mg["gain_margin_dB"] < 20  # docs/control.md: about 13 dB
    f1, f2 = r["load_frequencies_Hz"]
    assert f1 == pytest.approx(500 / (20 * math.pi)) and f2 == pytest.approx(3 * f1)
    s = abs(1 / (1 + m.open_loop(np.array([2 * math.pi * f1]))[0]))
    assert mg["sensitivity"][0] == pytest.approx(s, rel=1e-9) and 0 < s < 1
    poles = np.array([complex(a, b) for a, b in r["poles_rad_s"]])
    assert np.all(poles.real < 0)


def test_rate_and_valve_table(capsys):
    r = run_json(capsys, "--rates-hz", "500", "2000", "--valve-tau-ms", "2", "10")
    t = {(row["rate_hz"], row["valve_time_constant_s"]): row for row in r["table"]}
    assert len(t) == 4
    # A slower loop (more delay) loses gain margin; a slower valve rejects the 24 Hz load less.
    assert t[(500.0, 2e-3)]["gain_margin_dB"] < t[(2000.0, 2e-3)]["gain_margin_dB"]
    assert t[(2000.0, 10e-3)]["sensitivity"][1] > t[(2000.0, 2e-3)]["sensitivity"][1]
    # Ten times the paper's gains: unstable at this point, and the table says so.
    hot = run_json(capsys, "--gains", "75", "150", "0.5", "--rates-hz", "2000", "--valve-tau-ms", "5")
    assert not hot["margins"]["stable"] and hot["margins"]["gain_margin_dB"] < 0
    assert hot["table"][0]["stable"] is False


def test_weight_only_matches_the_documented_point_and_text_output(capsys):
    r = run_json(capsys, "--load-N", str(5.5 * 9.81))
    # docs/control.md: p_s = 3 kPa floats the 5.5 kg rotor at 99 um.
    assert r["operating_point"]["supply_pressure_Pa"] == pytest.approx(3e3, rel=0.1)
    assert main(["analyse", *QUICK, "--rates-hz", "1000", "2000", "--valve-tau-ms", "5"]) == 0
    out = capsys.readouterr().out
    for word in ("film stiffness K", "film damping B", "dF/dp_s", "gain margin", "phase margin",
                 "closed-loop poles", "|S| at 8.0 / 23.9 Hz"):
        assert word in out
    rows = [ln for ln in out.splitlines() if ln.strip().startswith(("1000 ", "2000 "))]
    assert len(rows) == 2


@pytest.mark.parametrize("args, message", [
    (["--rates-hz", "5"], "--rates-hz 5: allowed 10 .. 20000 Hz"),
    (["--valve-tau-ms", "0"], "--valve-tau-ms 0: allowed"),
    (["--gap-um", "-3"], "--gap-um -3: must be a positive gap"),
    (["--gap-um", "5000"], "--gap-um 5000: allowed"),
    (["--gap-um", "20", "--load-N", "54"], "no supply pressure holds this gap"),
    (["--load-N", "5000"], "carries only"),
    (["--gains", "1", "-1", "0"], "--gains 1 -1 0"),
    (["--set", "control.kp_V_per_mm=-1"], "kp_V_per_mm"),
])
def test_bad_options_give_clear_errors(capsys, args, message):
    assert main(["analyse", *QUICK, *args]) == 2
    assert message in capsys.readouterr().err


# The default configuration's loop: the observer law, one row of the table (the configured rate and valve).
OBSERVER = ["--quick", "--rates-hz", "2000", "--valve-tau-ms", "5"]


def observer_json(capsys, *args):
    assert main(["analyse", *OBSERVER, "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_the_observer_law_is_analysed_by_default(capsys):
    r = observer_json(capsys)
    mg, red, b = r["margins"], r["reductions"], r["bound"]
    assert r["law"] == "observer" and r["observer"]["output_delay_ticks"] == 0
    assert mg["stable"] and mg["gain_margin_dB"] > 1 and mg["phase_margin_deg"] > 10
    assert all(p["magnitude"] < 1 for p in mg["poles"]) and mg["largest_pole_magnitude"] < 1
    # The law rejects the load at the paper's frequencies, less at 24 Hz than at 8 Hz.
    s8, s24 = mg["sensitivity"]
    assert 0 < s8 < s24 < 0.2
    # Predicted: a few um with the rig's noise (more than without it), far below the passive bearing's.
    assert 1e-6 < mg["peak_to_peak_noise_free_m"] < mg["peak_to_peak_m"] < 8e-6
    assert mg["largest_error_m"] < r["observer"]["max_gap_error_m"]  # the linear model holds
    pa = r["passive"]
    assert 30e-6 < pa["peak_to_peak_m"] < 60e-6 and not pa["contact"]
    assert pa["mean_gap_m"] < r["operating_point"]["gap_m"] - 20e-6  # the passive bearing sinks
    assert red["law"] == pytest.approx(1 - mg["peak_to_peak_m"] / pa["peak_to_peak_m"])
    assert red["law"] > 0.8
    # The bound: a sample of delay costs; the observer law, tuned for margin (docs/control.md),
    # is within 10 points of the bound without delay (the goal) and beats the one
    # with a sample of delay; both reductions are printed.
    assert b["one_sample_delay"]["peak_to_peak_m"] > b["no_delay"]["peak_to_peak_m"]
    assert red["bound_one_sample_delay"] < red["bound_no_delay"]
    assert red["bound_one_sample_delay"] < red["law"] and red["law"] > red["bound_no_delay"] - 0.10
    assert r["prediction"]["seed"] == 0 and r["prediction"]["duration_s"] == 4.0
    (row,) = r["table"]
    assert row["gain_margin_dB"] == pytest.approx(mg["gain_margin_dB"], rel=1e-9)
    assert row["peak_to_peak_m"] == pytest.approx(mg["peak_to_peak_m"], rel=1e-9)
    assert row["bound_no_delay_m"] == pytest.approx(b["no_delay"]["limit_m"], rel=1e-9)


def test_a_modelled_tick_of_delay_and_a_faster_loop(capsys):
    base = observer_json(capsys)
    late = observer_json(capsys, "--set", "control.observer.output_delay_ticks=1")
    fast = observer_json(capsys, "--set", "loop.rate_hz=5000", "--rates-hz", "5000")
    assert late["observer"]["output_delay_ticks"] == 1 and late["margins"]["stable"]
    # A tick of delay costs margin and oscillation; a faster loop gains both.
    assert late["margins"]["gain_margin_dB"] < base["margins"]["gain_margin_dB"]
    assert late["margins"]["peak_to_peak_m"] > base["margins"]["peak_to_peak_m"]
    assert fast["margins"]["peak_to_peak_m"] < base["margins"]["peak_to_peak_m"]
    assert fast["bound"]["no_delay"]["peak_to_peak_m"] < base["bound"]["no_delay"]["peak_to_peak_m"]


def test_the_observer_laws_text_output(capsys):
    assert main(["analyse", *OBSERVER]) == 0
    out = capsys.readouterr().out
    for words in ("observer law: effort", "gain margin", "phase margin", "closed-loop poles (z-plane",
                  "|S| load -> gap at 8.0 / 23.9 Hz", "noise seed 0", "passive bearing as the rig runs it",
                  "full-state-feedback bound", "one sample of output delay", 'can beat this "bound"',
                  "reduction of the gap's peak-to-peak", "observer law (predicted)", "bound+1 um"):
        assert words in out, words
    assert len([ln for ln in out.splitlines() if ln.strip().startswith("2000 ")]) == 1


def test_gains_belong_to_the_pid(capsys):
    assert main(["analyse", *OBSERVER, "--gains", "1", "2", "0.1"]) == 2
    assert "--gains: the PID's gains, but control.law = 'observer'" in capsys.readouterr().err
