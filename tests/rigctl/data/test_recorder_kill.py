"""A real SIGKILL of a real recording process, and its clean-close paths.

The producer (``recorder_producer.py``) publishes frames at RATE_HZ into a run. The
documented SIGKILL bound (see ``rigctl.data.recorder``) is::

    lost <= RATE_HZ * (batch_interval_s + w)

with ``w`` the writer's conversion + write time and wake-up latency. The test allows
``w`` = WRITER_SLACK_S (generous: this machine is shared) and accounts for the side
file being written only every EVERY_N frames.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.recording import END_OF_STREAM, RECORDING_NAME
from rigctl.data import frame_ring
from rigctl.data.reading import read_recording_stream
from rigctl.data.runs import open_run

HERE = Path(__file__).parent
PRODUCER = HERE / "recorder_producer.py"
RATE_HZ = 2000.0
EVERY_N = 10
BATCH_INTERVAL_S = 0.05          # the Recorder default the producer uses
WRITER_SLACK_S = 0.1


def _start(tmp_path: Path, end: str, end_after: int = -1,
           writer: str = "thread") -> tuple[subprocess.Popen, Path, Path]:
    count_file = tmp_path / "published.txt"
    args = [sys.executable, str(PRODUCER), str(tmp_path / "runs"), str(RATE_HZ),
            str(count_file), str(EVERY_N), end, str(end_after), writer]
    # A process group of its own, so a test can signal it as a terminal's Ctrl-C would.
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    line = proc.stdout.readline().strip()
    if not line:
        proc.kill()
        raise AssertionError(f"producer printed no run folder: {proc.stderr.read()}")
    return proc, Path(line), count_file


def _kill(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    proc.stdout.close()
    proc.stderr.close()


def _wait_for_batches(run_dir: Path, n: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if (run_dir / RECORDING_NAME).stat().st_size > 0 and \
                read_recording_stream(run_dir / RECORDING_NAME).batches >= n:
            return
        time.sleep(0.02)
    raise AssertionError(f"{run_dir}: fewer than {n} batches after {timeout_s} s")


@pytest.mark.parametrize("min_batches", [5, 12])
def test_sigkill_loses_at_most_one_batch_interval(tmp_path: Path, min_batches: int) -> None:
    proc, run_dir, count_file = _start(tmp_path, "forever")
    try:
        _wait_for_batches(run_dir, min_batches)
        # Land the kill at an arbitrary phase of the batch cycle.
        time.sleep(float(np.random.default_rng(min_batches).uniform(0, BATCH_INTERVAL_S)))
    finally:
        _kill(proc)
    assert proc.returncode == -signal.SIGKILL

    published_at_least = int(count_file.read_text())
    published_at_most = published_at_least + EVERY_N   # since the last side-file write
    run = open_run(run_dir)
    table = run.table                                  # must read without error
    n = table.num_rows
    assert n > 0
    assert run.summary is None                         # killed: never closed
    assert not run.complete                            # no end-of-stream marker
    ticks = table.column("tick").to_numpy()
    np.testing.assert_array_equal(ticks, np.arange(n))  # contiguous, no gap, no duplicate
    assert n <= published_at_most
    lost_at_most = published_at_most - n
    bound = RATE_HZ * (BATCH_INTERVAL_S + WRITER_SLACK_S)
    assert lost_at_most <= bound + EVERY_N, (
        f"lost up to {lost_at_most} frames of {published_at_most}: above the bound "
        f"{bound:.0f} (+{EVERY_N} side-file granularity)")
    # Every column came through intact (values derived from the tick).
    np.testing.assert_allclose(table.column("t_s").to_numpy(), ticks / RATE_HZ)
    np.testing.assert_allclose(table.column("gap_m").to_numpy(), ticks * 1e-6)


@pytest.mark.skipif(not frame_ring.supported(), reason="the writer process needs Linux on x86-64")
@pytest.mark.parametrize("min_batches", [3, 8])
def test_sigkill_with_a_writer_process_loses_nothing_handed_over(tmp_path: Path, min_batches: int) -> None:
    """The loop's process killed: its writer process writes every frame already handed over
    (the producer hands over each frame as it makes it), then leaves the stream unended."""
    proc, run_dir, count_file = _start(tmp_path, "forever", writer="process")
    try:
        _wait_for_batches(run_dir, min_batches)
        time.sleep(float(np.random.default_rng(min_batches).uniform(0, BATCH_INTERVAL_S)))
    finally:
        _kill(proc)
    published_at_least = int(count_file.read_text())
    # The writer outlives its parent by the time it takes to drain the ring.
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        run = open_run(run_dir)
        if run.table.num_rows >= published_at_least:
            break
        time.sleep(0.05)
    time.sleep(0.3)  # a last batch in flight
    run = open_run(run_dir)
    n = run.table.num_rows
    assert run.summary is None and not run.complete   # killed: no summary, no end-of-stream marker
    ticks = run.table.column("tick").to_numpy()
    np.testing.assert_array_equal(ticks, np.arange(n))
    # Every frame published before the last count-file write, and at most the few since.
    assert published_at_least <= n <= published_at_least + EVERY_N
    np.testing.assert_allclose(run.table.column("gap_m").to_numpy(), ticks * 1e-6)


@pytest.mark.parametrize("writer", ["thread", pytest.param("process", marks=pytest.mark.skipif(
    not frame_ring.supported(), reason="the writer process needs Linux on x86-64"))])
@pytest.mark.parametrize("end, exit_prefix", [("interrupt", "interrupted"),
                                              ("error", "error: RuntimeError")])
def test_producer_exception_closes_cleanly(tmp_path: Path, end: str, exit_prefix: str, writer: str) -> None:
    frames = 300
    proc, run_dir, _ = _start(tmp_path, end, end_after=frames, writer=writer)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode != 0                 # the exception propagated
    run = open_run(run_dir)
    assert run.summary is not None, err
    assert run.summary["clean_close"] is True
    assert run.summary["exit"].startswith(exit_prefix)
    assert run.summary["frames"] == frames
    assert run.summary["dropped_frames"] == 0
    assert run.complete
    assert (run_dir / RECORDING_NAME).read_bytes().endswith(END_OF_STREAM)
    np.testing.assert_array_equal(run.table.column("tick").to_numpy(), np.arange(frames))
    kinds = [e["kind"] for e in run.events]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    if end == "error":
        assert "fault" in kinds


@pytest.mark.parametrize("writer", ["thread", pytest.param("process", marks=pytest.mark.skipif(
    not frame_ring.supported(), reason="the writer process needs Linux on x86-64"))])
def test_sigint_closes_cleanly(tmp_path: Path, writer: str) -> None:
    """A real Ctrl-C (SIGINT to the producer's process group, as a terminal sends it): the
    run closes cleanly; a writer process is not cut short by it."""
    proc, run_dir, count_file = _start(tmp_path, "forever", writer=writer)
    _wait_for_batches(run_dir, 3)
    os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        _kill(proc)  # never left running past the test
        raise
    run = open_run(run_dir)
    assert run.summary is not None and run.summary["clean_close"] is True
    assert run.summary["exit"] == "interrupted"
    assert run.complete
    n = run.table.num_rows
    assert n == run.summary["frames"] >= int(count_file.read_text())
    np.testing.assert_array_equal(run.table.column("tick").to_numpy(), np.arange(n))
