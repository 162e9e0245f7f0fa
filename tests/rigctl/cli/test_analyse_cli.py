"""rigctl analyse: the operating point, margins consistent with LoopModel, the rate x T_sv table, errors."""
import json
import math

import numpy as np
import pytest

from rigctl.studies.analysis import LoopModel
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
    from rigctl.rig_config import load_rig_config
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
