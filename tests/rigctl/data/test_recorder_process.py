"""The recorder's writer process and its shared-memory frame ring.

The ring is checked alone (order across the wrap, refusal when full, the one-writer
counters); the process recorder against the thread recorder (the same frames make the
same file contents and the same statistics), and through the paths where it differs:
drops while its writer is held, a stalled writer, publishing after close.
"""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from rigctl.control.frame import DTYPE, FIELD_NAMES
from rigctl.data import frame_ring as R
from rigctl.data.reading import read_recording_stream
from rigctl.data.recorder import Recorder

pytestmark = pytest.mark.skipif(not R.supported(), reason="the writer process needs Linux on x86-64")

N = len(FIELD_NAMES)
STATS = ("rigctl.data.stats:RunStats", {"rate_hz": 2000.0, "settle_s": 0.01})


def _blocks(n_blocks: int, rows: int, seed: int = 3) -> list[np.ndarray]:
    """Blocks of frames with a running tick and time and noisy float fields."""
    rng = np.random.default_rng(seed)
    out, k = [], 0
    for _ in range(n_blocks):
        b = rng.normal(100e-6, 2e-6, (rows, N))
        b[:, FIELD_NAMES.index("tick")] = np.arange(k, k + rows)
        b[:, FIELD_NAMES.index("t_s")] = np.arange(k, k + rows) / 2000.0
        for j, name in enumerate(FIELD_NAMES):  # integer and flag fields carry 0/1
            if DTYPE[name].kind != "f" and name != "tick":
                b[:, j] = rng.integers(0, 2, rows)
        out.append(b)
        k += rows
    return out


# ------------------------------------------------------------------------- the ring
def test_the_ring_keeps_order_across_its_wrap_and_refuses_what_does_not_fit() -> None:
    ring = R.FrameRing.create(10, 3)
    try:
        rows = np.arange(60, dtype=float).reshape(20, 3)
        assert ring.put(rows[:7]) and ring.pending == 7
        assert not ring.put(rows[7:11])          # 4 more do not fit in the 3 left: refused whole
        assert ring.pending == 7
        np.testing.assert_array_equal(ring.take(5), rows[:5])
        assert ring.put(rows[7:15])              # 8 rows: wraps past the end
        assert ring.free() == 0
        np.testing.assert_array_equal(ring.take(100), rows[5:15])
        assert ring.pending == 0 and len(ring.take(4)) == 0
        assert ring.header[R.HEAD] == ring.header[R.TAIL] == 15
    finally:
        ring.close()


def test_a_ring_attached_by_descriptor_sees_what_the_producer_put() -> None:
    ring = R.FrameRing.create(8, 2)
    other = R.FrameRing.attach(os.dup(ring.fd), 8, 2)
    try:
        ring.put(np.ones((3, 2)) * 7.0)
        np.testing.assert_array_equal(other.take(8), np.full((3, 2), 7.0))
        assert ring.pending == 0                 # the consumer's tail is the producer's too
    finally:
        other.close()
        ring.close()


# ------------------------------------------------------------------- the recorder
def _record(writer: str, folder: Path, blocks: list[np.ndarray]):
    from rigctl.data.recorder_process import ProcessRecorder

    folder.mkdir()
    cls = ProcessRecorder if writer == "process" else Recorder
    rec = cls(folder, batch_interval_s=0.01, consumer=STATS)
    for b in blocks:
        rec.publish_block(b.copy())
        time.sleep(0.002)
    stats = rec.close()
    return rec, stats, read_recording_stream(folder / "recording.arrow")


def test_the_writer_process_writes_what_the_writer_thread_writes(tmp_path: Path) -> None:
    blocks = _blocks(60, 20)
    thread, t_stats, t_read = _record("thread", tmp_path / "thread", blocks)
    proc, p_stats, p_read = _record("process", tmp_path / "process", blocks)
    assert p_read.integrity == "complete" and p_stats.clean_close and p_stats.error is None
    assert p_stats.frames_written == t_stats.frames_written == 1200 and p_stats.dropped == 0
    assert p_stats.t_first_s == t_stats.t_first_s and p_stats.t_last_s == t_stats.t_last_s
    assert p_stats.bytes_written == (tmp_path / "process" / "recording.arrow").stat().st_size
    # The same columns, bit for bit (however the two cut their batches).
    assert p_read.table.equals(t_read.table)
    # The statistics made in the writer process are the ones made beside the thread.
    a, b = thread.consumer_result(), proc.consumer_result()
    assert a.keys() == b.keys() and a["frames_seen"] == 1200
    for k in a:
        assert a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]), k


def test_the_writer_process_runs_this_rigctl_whatever_the_current_folder_holds(tmp_path: Path,
                                                                              monkeypatch) -> None:
    # Started in a folder that holds another (broken) rigctl, the writer must still import
    # the loop's own: python -m would put the current folder first.
    decoy = tmp_path / "elsewhere" / "rigctl"
    decoy.mkdir(parents=True)
    (decoy / "__init__.py").write_text("raise ImportError('the other checkout')\n")
    monkeypatch.chdir(decoy.parent)
    blocks = _blocks(5, 20)
    _, stats, read = _record("process", tmp_path / "run", blocks)
    assert stats.error is None and stats.frames_written == 100 and read.integrity == "complete"


def test_a_held_writer_process_makes_drops_that_are_counted_and_reported(tmp_path: Path) -> None:
    from rigctl.data.recorder_process import ProcessRecorder

    events = []
    rec = ProcessRecorder(tmp_path, batch_interval_s=0.01, max_pending=100,
                          on_event=lambda kind, detail: events.append((kind, detail)))
    try:
        assert rec.wait_ready(10.0) and rec._header[R.READY] == 1.0
        os.kill(rec.writer_pid, signal.SIGSTOP)
        blocks = _blocks(8, 30)
        for b in blocks:
            rec.publish_block(b)
        assert rec.pending == 90 and rec.dropped == 5 * 30  # three fit; the others are refused whole
        assert rec.health(stall_s=5.0) is None             # held, not yet stalled
        time.sleep(0.25)
        reason = rec.health(stall_s=0.2)
        assert reason is not None and "finished no pass" in reason and "90 frames waiting" in reason
    finally:
        os.kill(rec.writer_pid, signal.SIGCONT)
    stats = rec.close()
    assert stats.clean_close and stats.frames_written == 90 and stats.dropped == 150
    dropped = [d for k, d in events if k == "dropped"]
    assert dropped and dropped[-1]["total"] == 150
    ticks = read_recording_stream(tmp_path / "recording.arrow").table.column("tick").to_numpy()
    np.testing.assert_array_equal(ticks, np.arange(90))


def test_frames_after_close_are_dropped_and_counted(tmp_path: Path) -> None:
    from rigctl.data.recorder_process import ProcessRecorder

    rec = ProcessRecorder(tmp_path)
    rec.publish_block(_blocks(1, 10)[0])
    first = rec.close()
    rec.publish_block(_blocks(1, 5)[0])
    rec.publish(tuple(range(N)))
    assert first.frames_written == 10 and rec.dropped == 6
    assert rec._ring._mm.closed                  # the shared memory is given back at close
    assert rec.close().frames_written == 10      # idempotent; the counters stay readable
    assert rec.health() is None


def test_a_recording_in_a_missing_folder_is_refused_before_any_process_starts(tmp_path: Path) -> None:
    from rigctl.data.recorder_process import ProcessRecorder

    with pytest.raises(FileNotFoundError, match="does not exist"):
        ProcessRecorder(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="batch_interval_s"):
        ProcessRecorder(tmp_path, batch_interval_s=0.5)


def test_an_in_process_batch_consumer_gets_every_frame_beside_the_writer_process(tmp_path: Path) -> None:
    """``on_batch`` (the live view) runs in the loop's process, fed from the blocks handed over."""
    from rigctl.data.recorder_process import ProcessRecorder

    seen = []
    rec = ProcessRecorder(tmp_path, batch_interval_s=0.01, on_batch=seen.append)
    blocks = _blocks(30, 10)
    for b in blocks:
        rec.publish_block(b)
        time.sleep(0.001)
    assert rec.close().frames_written == 300
    ticks = np.concatenate([c["tick"] for c in seen])
    np.testing.assert_array_equal(ticks, np.arange(300))
    assert len(seen) < 30  # gathered into batches, not one call per block


def test_auto_takes_the_writer_process_on_the_real_clock_only() -> None:
    from rigctl.data.run_folder import choose_writer
    from rigctl.session.run import writer_cpus

    assert choose_writer("auto", "real") == "process"
    assert choose_writer("auto", "virtual") == "thread"
    assert choose_writer("thread", "real") == "thread"
    with pytest.raises(ValueError, match="recording.writer"):
        choose_writer("disk", "real")
    cpus = sorted(os.sched_getaffinity(0))
    assert writer_cpus(None) is None and writer_cpus(cpus) is None   # nothing to keep apart
    if len(cpus) > 1:
        assert writer_cpus(cpus[:1]) == cpus[1:]


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_the_writer_process_is_kept_to_the_cpus_it_is_given(tmp_path: Path) -> None:
    from rigctl.data.recorder_process import ProcessRecorder

    cpu = max(os.sched_getaffinity(0))
    rec = ProcessRecorder(tmp_path, writer_cpus=[cpu])
    try:
        assert os.sched_getaffinity(rec.writer_pid) == {cpu}
    finally:
        rec.close()


def test_a_consumer_that_cannot_travel_to_the_writer_is_refused_at_once(tmp_path: Path) -> None:
    from rigctl.data.recorder_process import ProcessRecorder

    with pytest.raises(TypeError):
        ProcessRecorder(tmp_path, consumer=("rigctl.data.stats:RunStats", {"rate_hz": object()}))
