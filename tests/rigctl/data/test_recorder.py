"""Recorder: round trip of every field, batching policy in virtual time, bounded hand-off."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from rigctl.control.frame import DTYPE, FIELD_NAMES, to_columns
from drivers.recording import END_OF_STREAM, RECORDING_NAME
from rigctl.data.reading import read_recording, read_recording_stream, table_to_frames
from rigctl.data.recorder import Recorder
from rigctl.data.recording_schema import frame_schema

from frames import FakeClock, frame


def test_round_trip_every_field_and_dtype(tmp_path: Path) -> None:
    frames = [frame(i) for i in range(500)]
    # Extremes of every type must survive too.
    extreme = list(frame(500))
    for name in FIELD_NAMES:
        if name in ("t_s", "tick"):
            continue
        k = FIELD_NAMES.index(name)
        if DTYPE[name].kind == "f":
            extreme[k] = float("nan") if k % 3 == 0 else (-np.inf if k % 3 == 1 else 1e-308)
        else:
            extreme[k] = int(np.iinfo(DTYPE[name]).min if k % 2 else np.iinfo(DTYPE[name]).max)
    frames.append(tuple(extreme))
    with Recorder(tmp_path) as rec:
        for f in frames:
            rec.publish(f)
    table = read_recording(tmp_path)
    assert table.schema.equals(frame_schema(), check_metadata=True)
    assert table.num_rows == len(frames)
    expected = to_columns(frames)
    got = table_to_frames(table)
    assert got.dtype == DTYPE
    for name in FIELD_NAMES:
        assert table.schema.field(name).type == pa.from_numpy_dtype(DTYPE[name])
        np.testing.assert_array_equal(got[name], expected[name], err_msg=name)
    # Units travel with the data as field metadata.
    assert table.schema.field("gap_m").metadata[b"description"] == b"estimated axial gap, m"


def test_batches_follow_the_interval_in_virtual_time(tmp_path: Path) -> None:
    clock = FakeClock()
    rate_hz, duration_s, interval_s = 1000, 10.0, 0.05
    rec = Recorder(tmp_path, batch_interval_s=interval_s, clock=clock, start=False)
    n = int(rate_hz * duration_s)
    for i in range(n):
        clock.t = i / rate_hz
        rec.publish(frame(i, rate_hz))
        rec.pump()
    stats = rec.close()
    assert stats.frames_written == n and stats.dropped == 0 and stats.clean_close
    read = read_recording_stream(tmp_path / RECORDING_NAME)
    assert read.complete and read.table.num_rows == n
    expected_batches = duration_s / interval_s
    assert abs(read.batches - expected_batches) <= 1
    # Each batch spans one interval of rig time: never more than 100 ms.
    sizes = [b.num_rows for b in read.table.to_batches()]
    assert max(sizes) <= interval_s * rate_hz + 1
    assert sorted(set(sizes[1:-1])) == [interval_s * rate_hz]
    starts = np.cumsum([0] + sizes[:-1])
    t = read.table.column("t_s").to_numpy()
    assert np.diff(t[starts]).max() <= 0.1


def test_max_batch_rows_caps_a_batch(tmp_path: Path) -> None:
    clock = FakeClock()
    rec = Recorder(tmp_path, max_batch_rows=16, clock=clock, start=False)
    for i in range(100):
        rec.publish(frame(i))
        rec.pump()                   # clock never moves: only the row cap cuts batches
    rec.close()
    sizes = [b.num_rows for b in read_recording(tmp_path).to_batches()]
    assert sizes == [16] * 6 + [4]


def test_full_hand_off_drops_and_reports_without_raising(tmp_path: Path) -> None:
    events: list[tuple[str, dict]] = []
    clock = FakeClock()
    rec = Recorder(tmp_path, max_pending=10, clock=clock, start=False,
                   on_event=lambda k, d: events.append((k, d)))
    for i in range(25):
        rec.publish(frame(i))        # must not block or raise when full
    assert rec.pending == 10 and rec.dropped == 15
    clock.t = 1.0
    rec.pump()
    assert events == [("dropped", {"new": 15, "total": 15, "max_pending": 10})]
    stats = rec.close()
    assert stats.frames_written == 10 and stats.dropped == 15
    rec.publish(frame(99))           # after close: counted, not kept, no exception
    assert rec.dropped == 16
    np.testing.assert_array_equal(read_recording(tmp_path).column("tick"), np.arange(10))


def block(i0: int, n: int) -> np.ndarray:
    """Frames i0 .. i0 + n - 1 as a float block (what the loop hands over in batches)."""
    return np.array([frame(i) for i in range(i0, i0 + n)], dtype=float)


def test_waiting_publisher_loses_nothing_where_the_plain_one_drops(tmp_path: Path) -> None:
    # A producer far faster than the writer (every batch takes 5 ms, the hand-off holds
    # 64 frames): publish_block drops what does not fit; publish_block_waiting waits for
    # room and every frame reaches the disk in order.
    for waiting, folder in ((False, tmp_path / "plain"), (True, tmp_path / "waiting")):
        folder.mkdir()
        rec = Recorder(folder, max_pending=64, batch_interval_s=0.002, on_batch=lambda cols: time.sleep(0.005))
        put = rec.publish_block_waiting if waiting else rec.publish_block
        for k in range(50):
            put(block(32 * k, 32))
        stats = rec.close()
        if waiting:
            assert stats.dropped == 0 and stats.frames_written == 1600
            np.testing.assert_array_equal(read_recording(folder).column("tick"), np.arange(1600))
        else:
            assert stats.dropped > 0 and stats.frames_written + stats.dropped == 1600


def test_waiting_publisher_without_a_writer_thread_writes_itself(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, max_pending=16, clock=FakeClock(), start=False)
    for k in range(10):
        rec.publish_block_waiting(block(8 * k, 8))
    assert rec.dropped == 0
    assert rec.close().frames_written == 80


def test_malformed_frame_is_rejected_not_fatal(tmp_path: Path) -> None:
    events: list[str] = []
    rec = Recorder(tmp_path, start=False, on_event=lambda k, d: events.append(k))
    rec.publish(frame(0))
    rec.publish((1.0, 2))            # wrong length
    rec.publish(frame(1))
    stats = rec.close()
    assert stats.frames_written == 2 and stats.dropped == 1 and stats.clean_close
    assert events == ["fault"]
    np.testing.assert_array_equal(read_recording(tmp_path).column("tick"), [0, 1])


def test_writer_thread_writes_before_close(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, batch_interval_s=0.01)
    for i in range(100):
        rec.publish(frame(i))
    deadline = time.monotonic() + 5.0
    while rec.stats().frames_written < 100 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert rec.stats().frames_written == 100      # the thread drained it on its own
    assert read_recording(tmp_path).num_rows == 100   # readable while still open
    rec.close()


def test_close_is_idempotent_and_writes_end_of_stream(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    for i in range(10):
        rec.publish(frame(i))
    s1 = rec.close()
    s2 = rec.close()
    assert s1 == s2 and s1.clean_close and rec.closed
    data = (tmp_path / RECORDING_NAME).read_bytes()
    assert data.endswith(END_OF_STREAM)
    assert s1.bytes_written == len(data)


def test_close_from_another_thread_while_publishing(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, batch_interval_s=0.01)
    stop = threading.Event()

    def loop() -> None:
        i = 0
        while not stop.is_set():
            rec.publish(frame(i))
            i += 1
            time.sleep(0)

    t = threading.Thread(target=loop)
    t.start()
    time.sleep(0.05)
    stats = rec.close()
    stop.set()
    t.join()
    ticks = read_recording(tmp_path).column("tick").to_numpy()
    assert stats.clean_close
    np.testing.assert_array_equal(ticks, np.arange(len(ticks)))


def test_empty_recording_reads_as_empty_table(tmp_path: Path) -> None:
    Recorder(tmp_path).close()
    table = read_recording(tmp_path)
    assert table.num_rows == 0 and table.column_names == list(FIELD_NAMES)


def test_fsync_policy(tmp_path: Path) -> None:
    clock = FakeClock()
    a = tmp_path / "a"
    b = tmp_path / "b"
    a.mkdir()
    b.mkdir()
    every = Recorder(a, clock=clock, start=False)
    never = Recorder(b, clock=clock, start=False, fsync_interval_s=None)
    for i in range(5):
        clock.t = i * 0.05
        for rec in (every, never):
            rec.publish(frame(i))
            rec.pump()
    s_every, s_never = every.close(), never.close()
    assert s_every.fsyncs == s_every.batches + 1      # each batch, and at close
    assert s_never.fsyncs == 0


@pytest.mark.parametrize("bad", [0.0, 0.2, -1.0])
def test_batch_interval_must_be_at_most_100_ms(tmp_path: Path, bad: float) -> None:
    with pytest.raises(ValueError, match="batch_interval_s"):
        Recorder(tmp_path, batch_interval_s=bad)


def test_missing_run_folder_is_named(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nowhere"):
        Recorder(tmp_path / "nowhere")
