"""Session plans: checked whole before anything is driven, run on the loop's time, reproducible."""
import json
from pathlib import Path

import numpy as np

import pytest

from rigctl.cli import main
from rigctl.config.loading import ConfigError
from rigctl.control.frame import FIELD_NAMES, Mode
from rigctl.data.runs import open_run
from rigctl.control.command_limits import CommandLimits
from rigctl.operator.plan import load_plan
from rigctl.studies.sweep import QUICK_SETS

FAST = [a for s in QUICK_SETS for a in ("--set", s)]
PLANS = Path(__file__).resolve().parents[3] / "config" / "plans"
#: config/sim.toml's: gap limits 5..400 um, a 0..10 V valve of 100 kPa/V under a 90 kPa limit, the observer law.
LIMITS = CommandLimits(5e-6, 400e-6, 0.0, 10.0, law="observer").with_valve_gain(100e3, 90e3)


def run(tmp_path, *args):
    return main(["run", "--clock", "virtual", "--quiet", "--out", str(tmp_path), "--seed", "5", *FAST, *args])


def test_startup_then_shutdown_plans_drive_the_simulated_rig_and_replay_identically(tmp_path):
    args = ["--armed", "--plan", str(PLANS / "startup.toml"), "--plan", str(PLANS / "shutdown.toml"),
            "--duration", "12"]
    assert run(tmp_path / "a", *args) == 0
    assert run(tmp_path / "b", *args) == 0
    a, b = (open_run(next((tmp_path / x).iterdir())) for x in "ab")
    # Reproducible on the virtual clock: every frame field but the loop's own wall-clock cost.
    fa, fb = a.frames, b.frames
    for name in FIELD_NAMES:
        if name != "compute_s":  # NaN where the other run has NaN too
            np.testing.assert_array_equal(fa[name], fb[name], err_msg=name)
    ev = a.events
    plan = [e["detail"] for e in ev if e["kind"] == "plan"]
    assert [p["status"] for p in plan] == ["done"] * 19 and plan[-1]["do"] == "stop"
    # The summary judges the plans' steady part: from the start-up's mark to the shut-down's.
    steady = [e for e in ev if e["kind"] == "plan" and e["detail"]["do"] == "steady"]
    assert [e["detail"]["on"] for e in steady] == [True, False]
    t_on, t_off = (e["t_s"] for e in steady)
    assert a.summary["gap_judged_over"] == f"the plan's steady part ({t_on:.2f}..{t_off:.2f} s)"
    part = a.frames[(a.frames["t_s"] >= t_on) & (a.frames["t_s"] < t_off)]
    assert a.summary["steady_frames"] == len(part)
    assert a.summary["gap_peak_to_peak_m"] == pytest.approx(np.ptp(part["gap_m"]), rel=1e-12)
    assert a.summary["gap_held"] is True
    # ... and the summary lists the course: armed, then the plan's modes and set points.
    assert [m[1] for m in a.summary["modes"]] == ["active", "manual", "active", "passive", "manual"]
    assert [s[1] for s in a.summary["states"]] == ["armed", "running", "stopped"]
    assert a.summary["mode"] == "manual" and a.summary["set_point_m"] == pytest.approx(99e-6)
    states = [(e["detail"]["from"], e["detail"]["to"], e["detail"]["source"]) for e in ev if e["kind"] == "state"]
    assert states == [("idle", "armed", "loop"), ("armed", "running", "plan"), ("running", "stopped", "plan")]
    assert all(e["detail"]["source"] == "plan" for e in ev if e["kind"] in ("pump", "mode", "set_point"))
    f = a.frames
    t_active = next(e["t_s"] for e in ev if e["kind"] == "mode" and e["detail"]["to"] == "active")
    held = f[(f["t_s"] > t_active + 2.0) & (f["mode"] == Mode.ACTIVE)]
    assert len(held) > 1000 and not (f["safety"] == 2).any()
    assert held["set_point_m"][-1] == pytest.approx(99e-6)  # ramped to 99 um
    # ... and held under the paper load as the default session holds it (the slow integral
    # of the paper's gains leaves the mean some um short: docs/operator.md, the summary).
    assert 85e-6 < held["true_gap_m"].mean() < 100e-6
    assert f["pump_on"][-1] == 0 and f["valve_voltage_V"][-1] == 0.0  # shut down
    assert (f["valve_voltage_V"][f["t_s"] < 0.2] == 0.0).all()  # armed: outputs safe
    assert sorted(p.name for p in (a.path / "plan").iterdir()) == ["1_startup.toml", "2_shutdown.toml"]
    assert (a.path / "plan" / "1_startup.toml").read_bytes() == (PLANS / "startup.toml").read_bytes()
    names = [x["name"] for x in json.loads((a.path / "session.json").read_text())["files"]]
    assert names == ["plan/1_startup.toml", "plan/2_shutdown.toml"]


@pytest.mark.parametrize("text,message", [
    ('[[step]]\ndo = "ramp"\nto_m = 99e-6\nrate_m_per_s = -1\n', 'step 1 (do = "ramp"): rate_m_per_s = -1: must be greater than 0'),
    ('[[step]]\ndo = "mark"\nnote = "a"\n[[step]]\ndo = "jump"\n', "step 2: do = 'jump'; allowed: mode, pump"),
    ('[[step]]\ndo = "pump"\non = true\nspeed_rad_s = 3\n', 'step 1 (do = "pump"): unknown key speed_rad_s'),
    ('[[step]]\ndo = "valve"\nvalue_V = 12.0\n', 'step 1 (do = "valve"): value_V=12.0 V; allowed: 0.0 .. 10.0 V'),
    ('[[step]]\ndo = "valve"\nvalue_V = 1.5\n', 'value_V=1.5 V; allowed: 0.0 .. 0.9 V (0.9 V x 100000 Pa/V = '
                                                   'safety.max_supply_pressure_Pa 90000 Pa)'),
    ('[[step]]\ndo = "set_point"\nvalue_m = 1e-9\n', 'value_m=1e-09 m; allowed: between safety.min_gap_m = 5e-06 m'),
    ('[[step]]\ndo = "ramp"\nto_m = 4.9e-3\nrate_m_per_s = 1e-6\n', 'to_m=0.0049 m; allowed: between'),
    ('[[step]]\ndo = "gains"\nkp_V_per_mm = 1\n', 'gains refused: the control law is observer'),
    ('[[step]]\ndo = "mark"\nnote = "a"\nat_s = 2\n[[step]]\ndo = "mark"\nnote = "b"\nat_s = 1\n',
     'step 2 (do = "mark"): at_s = 1.0 is before an earlier step'),
    ('[[step]]\ndo = "wait"\ngap_above_m = 90e-6\n', 'step 1 (do = "wait"): gap_above_m needs timeout_s'),
    ('[[step]]\ndo = "stop"\nat_s = 1\nafter_s = 2\n', "give at_s or after_s, not both"),
    ('[[step]]\ndo = "load"\nkind = "paper"\namplitude_N = -3\n', 'step 1 (do = "load"): amplitude_N'),
    ('[[step]]\ndo = "fault"\nkind = "probe_stuck"\nchannel = "gap_5"\n', 'step 1 (do = "fault"): channel = \'gap_5\': must be'),
    ('[[step]]\ndo = "fault"\nkind = "stuck"\n', "kind = 'stuck'; allowed: probe_fail, probe_stuck,"),
    ('[[step]]\ndo = "fault"\nkind = "pump_stop"\nprobe = 2\n', "unknown key probe (value 2); allowed keys: kind, channel,"),
    ('[[step]]\ndo = "fault"\nkind = "load_spike"\nforce_N = 5.0\n', "kind = 'load_spike' needs duration_s"),
    ('[steps]\nx = 1\n', "unknown table or key 'steps'"),
])
def test_a_bad_plan_is_refused_naming_the_step_and_the_key(tmp_path, text, message):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_plan(p, backend="sim", limits=LIMITS)
    assert message in str(e.value) and str(p) in str(e.value)


def test_a_bad_plan_drives_nothing_and_exits_2(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text('[[step]]\ndo = "load"\nkind = "paper"\n')
    code = main(["run", "--clock", "virtual", "--quiet", "--out", str(tmp_path / "runs"), "--plan", str(p),
                 "--set", 'rig.backend="serial"'])
    assert code == 2 and not (tmp_path / "runs").exists()
    assert 'step 1 (do = "load"): acts on the simulated rig only' in capsys.readouterr().err


def test_a_refused_step_aborts_the_rest_of_the_plan(tmp_path):
    p = tmp_path / "early_pump.toml"
    p.write_text('[[step]]\ndo = "pump"\non = true\nat_s = 0.01\n[[step]]\ndo = "mode"\nmode = "active"\n')
    assert run(tmp_path / "r", "--armed", "--plan", str(p), "--duration", "0.1") == 0
    r = open_run(next((tmp_path / "r").iterdir()))
    plan = [e["detail"] for e in r.events if e["kind"] == "plan"]
    assert plan == [{"plan": "early_pump.toml", "step": 1, "do": "pump", "status": "aborted",
                     "reason": plan[0]["reason"]}]
    assert "armed: the outputs are held safe" in plan[0]["reason"]
    assert r.summary["state"] == "stopped" and not any(e["kind"] == "mode" for e in r.events)


def test_sim_load_and_fault_steps(tmp_path):
    p = tmp_path / "faults.toml"
    p.write_text('[[step]]\ndo = "fault"\nkind = "probe_dead"\nchannel = "gap_2"\nat_s = 0.1\n'
                 '[[step]]\ndo = "load"\nkind = "constant"\nforce_N = -20.0\nat_s = 0.2\n')
    assert run(tmp_path / "r", "--plan", str(p), "--duration", "0.4") == 0
    f = open_run(next((tmp_path / "r").iterdir())).frames
    assert (f["sensor_ok"][f["t_s"] < 0.1] == 15).all() and (f["sensor_ok"][f["t_s"] > 0.11] & 2 == 0).all()
    assert f["external_force_N"][f["t_s"] > 0.21][0] == -20.0


def test_runs_accepts_the_names_it_prints(tmp_path, capsys):
    assert run(tmp_path, "--duration", "0.6") == 0
    capsys.readouterr()
    assert main(["runs", "--root", str(tmp_path)]) == 0
    listing = capsys.readouterr().out
    name = listing.splitlines()[2].split()[0]
    assert "gap held" in listing.splitlines()[0]
    for given in (name, name[-6:], str(tmp_path / name)):
        assert main(["runs", "--root", str(tmp_path), given]) == 0
        out = capsys.readouterr().out
        assert f"run {name}" in out and "timing" in out and "gap  " in out
    assert main(["replay", name, "--rrd", str(tmp_path / "x.rrd")]) == 2  # default root runs/: not there
    assert "no run" in capsys.readouterr().err
    assert main(["runs", "--root", str(tmp_path), "nope"]) == 2
    assert "no run 'nope'" in capsys.readouterr().err
