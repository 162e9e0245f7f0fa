"""How a session ends: a recording that fails stops the rig, a trip has its own status, the
summary always says how it ended, and a second Ctrl-C cannot cut the close short."""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rigctl.cli import main
from rigctl.control.frame import FIELD_NAMES
from rigctl.data.outcome import EXIT_STATUS, INTERRUPTED, RECORDING_FAILED, TRIPPED
from rigctl.data import frame_ring
from rigctl.data.recorder import Recorder
from rigctl.data.runs import open_run
from rigctl.studies.sweep import QUICK_SETS

from scratch_fs import tmpfs

FAST = [a for s in QUICK_SETS for a in ("--set", s)]
BATCH_INTERVAL_S = 0.05


def _run(out: Path, *args: str) -> int:
    return main(["run", "--out", str(out), "--quiet", *FAST, *args])


def _only_run(root: Path) -> Path:
    runs = [p for p in root.iterdir() if p.is_dir()]
    assert len(runs) == 1, runs
    return runs[0]


def _summary(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


@pytest.fixture(scope="module", autouse=True)
def warm(tmp_path_factory):
    """Build the quick film table and compile the sim before any clock matters."""
    assert _run(tmp_path_factory.mktemp("warm"), "--clock", "virtual", "--duration", "0.01") == 0


def test_a_full_disk_stops_the_rig_within_a_batch_and_exits_4(tmp_path, capsys) -> None:
    with tmpfs(tmp_path / "small", size="256k") as out:
        rc = _run(out, "--clock", "real", "--duration", "5")
        err = capsys.readouterr().err
        run_dir = _only_run(out)
        s = _summary(run_dir)                        # written although the disk is full
        run = open_run(run_dir)
        assert rc == EXIT_STATUS[RECORDING_FAILED] == 4
        assert s["ended"] == RECORDING_FAILED and s["exit_status"] == 4
        assert "No space left on device" in s["recording_failure"]
        last = err.strip().splitlines()[-1]
        assert last.startswith("error: recording failed:") and "safe state" in last
        assert "Traceback" not in err
        # Stopped at once, not after the 5 s: the loop ended within a batch interval (plus the
        # writer's own latency on this shared machine) of the last frame that reached the disk.
        # Tripped by the failure (or, on a machine too loaded for the real clock, by an
        # interlock first): either way the loop stopped at once.
        assert s["safety"] == TRIPPED and s["trip_cause"]
        assert s["loop_t_end_s"] < 4.0
        assert s["loop_t_end_s"] - s["t_last_s"] <= 2 * BATCH_INTERVAL_S + 0.2
        # What the recording holds is whole, verified batches; it says it was cut.
        assert run.integrity == "truncated" and run.table.num_rows == s["frames"] > 0
        assert [e["kind"] for e in run.events][-1] == "stop"
        assert not (run_dir / "close.reserve").exists()


def test_a_writer_that_dies_stops_the_rig(tmp_path, capsys, monkeypatch) -> None:
    calls = {"n": 0}
    real = Recorder._write_frames

    def dies_on_the_second_batch(self, frames, now_s):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("writer thread killed")
        return real(self, frames, now_s)

    monkeypatch.setattr(Recorder, "_write_frames", dies_on_the_second_batch)
    rc = _run(tmp_path, "--clock", "real", "--duration", "3", "--set", 'recording.writer="thread"')
    err = capsys.readouterr().err
    s = _summary(_only_run(tmp_path))
    assert rc == 4 and s["ended"] == RECORDING_FAILED
    assert "RuntimeError: writer thread killed" in s["recording_failure"]
    assert s["safety"] == TRIPPED and s["loop_t_end_s"] < 1.0
    assert "error: recording failed" in err and "Traceback" not in err


@pytest.mark.skipif(not frame_ring.supported(), reason="the writer process needs Linux on x86-64")
def test_a_writer_process_that_is_killed_stops_the_rig(tmp_path) -> None:
    def kill_when_running(loop, run):
        # An attachment runs beside the loop: kill the writer once the loop is under way.
        @contextlib.contextmanager
        def attach():
            def kill():
                while loop.tick < 500:
                    time.sleep(0.01)
                os.kill(run.recorder.writer_pid, signal.SIGKILL)
            t = threading.Thread(target=kill, daemon=True)
            t.start()
            yield
        return attach()

    from rigctl.config.rig import load_rig_config
    from rigctl.session.run import run_session

    cfg, raw = load_rig_config(None, [*QUICK_SETS, 'loop.clock="real"', "loop.duration_s=3",
                                      f'recording.root="{tmp_path}"', 'recording.writer="process"'])
    result = run_session(cfg, raw, seed=1, progress=False, attachments=[kill_when_running])
    s = result.summary
    assert s["ended"] == RECORDING_FAILED and s["exit_status"] == 4
    assert "writer process" in s["recording_failure"] and "stopped" in s["recording_failure"]
    assert s["safety"] == TRIPPED and s["loop_t_end_s"] < 1.5
    # What was written before the kill is whole, verified batches.
    run = open_run(result.run_dir)
    assert run.integrity == "truncated" and run.table.num_rows == s["frames"] > 0


def test_a_stalled_writer_is_a_failed_recording(tmp_path, monkeypatch) -> None:
    import threading

    hold = threading.Event()
    monkeypatch.setattr(Recorder, "_write_frames", lambda self, frames, now_s: hold.wait(5) or True)
    rec = Recorder(tmp_path)
    try:
        rec.publish(tuple(range(len(FIELD_NAMES))))
        time.sleep(0.1)
        assert rec.health(stall_s=1.0) is None           # slow, not yet stalled
        rec.publish(tuple(range(len(FIELD_NAMES))))
        time.sleep(0.35)
        reason = rec.health(stall_s=0.3)
        assert reason is not None and "has not returned" in reason
    finally:
        hold.set()
        rec.close()


def test_a_tripped_session_exits_3_and_says_why(tmp_path, capsys) -> None:
    # The passive bearing under 40 times the paper's load: the gap closes and the minimum gap trips.
    rc = _run(tmp_path, "--clock", "virtual", "--duration", "1", "--mode", "passive",
              "--set", "sim.load.amplitude_N=2000")
    err = capsys.readouterr().err
    s = _summary(_only_run(tmp_path))
    assert rc == EXIT_STATUS[TRIPPED] == 3
    assert s["ended"] == TRIPPED and s["exit_status"] == 3
    assert s["safety"] == TRIPPED and s["trip_cause"] and s["trip_t_s"] > 0
    line = err.strip().splitlines()[-1]
    assert line.startswith("tripped at t = ") and s["trip_reason"] in line


def test_runs_outside_a_session_still_say_how_they_ended(tmp_path) -> None:
    from rigctl.data.run_folder import create_run

    with create_run(tmp_path) as run:
        pass
    s = open_run(run.path).summary
    assert s["ended"] == "completed" and s["exit"] == "ok" and s["exit_status"] == 0
    assert "safety" in s and "trip_cause" in s


def _real_run(out: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "rigctl.cli", "run", "--clock", "real", "--duration", "60", "--out", str(out),
           "--quiet", *FAST]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_recording(root: Path, proc: subprocess.Popen, min_bytes: int = 50_000) -> Path:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        runs = list(root.glob("*/recording.arrow"))
        if runs and runs[0].stat().st_size > min_bytes:
            return runs[0].parent
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    raise AssertionError("the run never recorded")


@pytest.mark.parametrize("gap_s", [0.0, 0.005, 0.05])
def test_two_ctrl_c_close_the_recording_and_never_claim_a_clean_close_falsely(tmp_path, gap_s) -> None:
    proc = _real_run(tmp_path)
    run_dir = _wait_recording(tmp_path, proc)
    proc.send_signal(signal.SIGINT)
    time.sleep(gap_s)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == EXIT_STATUS[INTERRUPTED], err
    run = open_run(run_dir)
    s = run.summary
    assert s["ended"] == INTERRUPTED and "safety" in s and "trip_cause" in s
    # The second interrupt is noted, not obeyed: the close runs to its end-of-stream marker.
    assert run.complete and s["clean_close"] and s["frames"] == run.table.num_rows
    assert "closed cleanly" in err and "Traceback" not in err
