"""`rigctl run` on the simulated rig: determinism, holding the set point, a real kill, clean stops, bad configuration."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.control.frame import FIELD_NAMES
from rigctl.config.rig import load_rig_config
from rigctl.data.runs import open_run
from rigctl.session.run import run_session
from quick_session import FAST, session


def test_two_virtual_runs_with_one_seed_record_identical_frames(tmp_path):
    a, _ = session(tmp_path / "a", "loop.duration_s=1.0")
    b, _ = session(tmp_path / "b", "loop.duration_s=1.0")
    c, _ = session(tmp_path / "c", "loop.duration_s=1.0", seed=4)
    ta, tb, tc = (open_run(r.run_dir).table for r in (a, b, c))
    assert ta.num_rows == tb.num_rows == 2001  # 1 s at 2 kHz and the safe-state frame at the end
    # compute_s is the loop's own wall-clock cost of each tick; everything else is determined.
    for name in FIELD_NAMES:
        if name != "compute_s":
            assert ta.column(name).equals(tb.column(name)), name
    assert not ta.column("raw_gap_1_V").equals(tc.column("raw_gap_1_V"))  # another seed, other noise


def test_a_virtual_run_faster_than_its_writer_records_every_tick(tmp_path, monkeypatch):
    # The virtual clock has no deadline: it waits for the writer instead of dropping frames.
    # A hand-off of 1024 frames against 20 000 ticks at 20 kHz makes the loop outrun it.
    import rigctl.session.run as session_module

    real_create_run = session_module.create_run
    monkeypatch.setattr(session_module, "create_run", lambda *a, **kw: real_create_run(*a, max_pending=1024, **kw))
    res, _ = session(tmp_path, "loop.duration_s=1.0", "loop.rate_hz=20000")
    run = open_run(res.run_dir)
    assert res.summary["dropped_frames"] == 0
    np.testing.assert_array_equal(run.table.column("tick").to_numpy(), np.arange(20001))


def test_active_loop_holds_its_set_point_under_the_paper_load_and_passive_does_not(tmp_path):
    active, cfg = session(tmp_path / "a", "loop.duration_s=12", 'control.mode="active"')
    passive, _ = session(tmp_path / "p", "loop.duration_s=12", 'control.mode="passive"')
    sp = cfg.control.set_point_m
    fa, fp = open_run(active.run_dir).frames, open_run(passive.run_dir).frames
    # Mean over the last 4 s: whole periods of the load (its slowest component is 8 Hz).
    la, lp = fa[fa["t_s"] >= 8.0], fp[fp["t_s"] >= 8.0]
    assert abs(la["true_gap_m"].mean() - sp) < 2e-6  # integral action: the mean gap is the set point
    assert sp - lp["true_gap_m"].mean() > 10e-6  # the passive bearing sinks under the mean load A_D
    assert la["power_loss_W"].mean() < lp["power_loss_W"].mean()  # a larger gap, less friction
    assert active.summary["loop_safety"] == "ok" and passive.summary["exit"] == "ok"
    assert not la["contact"].any()
    # The summary's figures are those of the recording (the session's ticks: the safe-state
    # frame of its end is not judged).
    fs = open_run(active.run_dir).session_frames
    steady = fs[fs["t_s"] >= cfg.loop.settle_s]
    assert len(fs) == len(fa) - 1
    assert active.summary["gap_mean_m"] == pytest.approx(steady["gap_m"].mean(), rel=1e-9)
    assert active.summary["gap_peak_to_peak_m"] == pytest.approx(np.ptp(steady["gap_m"]), rel=1e-9)


def _start_real_run(tmp_path, duration_s=60):
    env = dict(os.environ)
    cmd = [sys.executable, "-m", "rigctl.cli", "run", "--clock", "real", "--duration", str(duration_s),
           "--out", str(tmp_path), "--quiet"] + [a for s in FAST for a in ("--set", s)]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_batches(root: Path, proc, min_bytes=200_000, timeout_s=60.0) -> Path:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        runs = [p for p in root.glob("*/recording.arrow")]
        if runs and runs[0].stat().st_size > min_bytes:
            return runs[0].parent
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("the run never recorded enough")


def test_sigkill_of_a_real_run_leaves_a_recording_readable_to_its_last_batch(tmp_path):
    session(tmp_path / "warm", "loop.duration_s=0.01")  # build the table before the clock matters
    proc = _start_real_run(tmp_path / "runs")
    run_dir = _wait_for_batches(tmp_path / "runs", proc)
    size_at_kill = (run_dir / "recording.arrow").stat().st_size
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    run = open_run(run_dir)
    assert run.summary is None and not run.complete  # it died: no summary, no end-of-stream marker
    ticks = run.frames["tick"]
    assert len(ticks) > 100
    assert np.array_equal(ticks, np.arange(len(ticks)))  # contiguous up to the last complete batch
    # Loss bound (docs/recording.md): at most one batch interval (50 ms = 100 ticks at 2 kHz) of
    # frames beyond what the file held when it was killed; what is there is whole batches.
    assert run.batches >= 1
    assert (run_dir / "recording.arrow").stat().st_size >= size_at_kill
    assert run.config["rig"]["backend"] == "sim"


def test_sigterm_and_ctrl_c_close_the_recording_cleanly(tmp_path):
    session(tmp_path / "warm", "loop.duration_s=0.01")
    for sig in (signal.SIGTERM, signal.SIGINT):
        root = tmp_path / f"runs-{sig}"
        proc = _start_real_run(root)
        run_dir = _wait_for_batches(root, proc, min_bytes=50_000)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=20)
        assert proc.returncode == 130, err
        run = open_run(run_dir)
        assert run.complete and run.summary is not None
        assert run.summary["exit"] == "interrupted" and run.summary["clean_close"] is True
        assert run.summary["frames"] == run.table.num_rows > 0
        assert "run folder:" in out


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("sim.valve_gain_Pa_per_V=-5", "sim.valve_gain_Pa_per_V = -5"),
        ("sim.colour=1", "unknown key sim.colour"),
        ("control.kp_V_per_mm=-1", "control.kp_V_per_mm = -1"),
        ("control.passive_valve_voltage_V=12", "control.passive_valve_voltage_V = 12"),
        ("loop.rate_hz=1", "loop.rate_hz = 1"),
        ("safety.min_gap_m=5e-4", "safety.min_gap_m = 0.0005 must be below safety.max_gap_m"),
        ("rig.backend=\"warp\"", "warp"),
        ("loop.colour=1", "unknown key loop.colour"),
    ],
)
def test_bad_configuration_is_named(override, fragment, tmp_path, capsys):
    rc = main(["run", "--clock", "virtual", "--duration", "0.01", "--out", str(tmp_path), "--quiet", "--set", override,
               *[a for s in FAST for a in ("--set", s)]])
    assert rc == 2
    assert fragment in capsys.readouterr().err
    assert not any(tmp_path.glob("*/recording.arrow"))  # nothing half-started


def test_runs_lists_the_recorded_sessions(tmp_path, capsys):
    session(tmp_path, "loop.duration_s=0.2")
    assert main(["runs", "--root", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    row = out.splitlines()[2]
    assert "gap " in row and "loss " in row
    assert "active" in row and "virtual" in row and "completed" in row and "complete" in row
    assert "DAMAGED" not in out


def test_a_slow_start_does_not_freeze_the_simulated_rig(tmp_path, monkeypatch):
    # On a fresh install the simulated rig compiles its kernels as it opens, after the
    # loop's clock exists and before it starts (seconds); the paper's load must act from
    # the first tick anyway.
    from drivers.backends.sim import SimRig

    warm_up = SimRig._warm_up

    def slow_warm_up(self):
        warm_up(self)
        time.sleep(0.5)

    monkeypatch.setattr(SimRig, "_warm_up", slow_warm_up)
    cfg, raw = load_rig_config(None, ['loop.clock="real"', "loop.duration_s=0.4", f'recording.root="{tmp_path}"',
                                      *FAST])
    res = run_session(cfg, raw, seed=3, progress=False)
    cols = open_run(res.run_dir).columns(["t_s", "true_gap_m"])
    early = cols["true_gap_m"][cols["t_s"] < 0.35]
    # The load moves the rotor micrometres in a third of a second; a frozen plant not at all.
    assert np.ptp(early) > 0.5e-6
