"""A recording tells complete, truncated and corrupt apart, and never returns a changed frame."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pytest

from drivers.recording import COMPLETE, CORRUPT, RECORDING_NAME, TRUNCATED
from rigctl.data.reading import read_recording_stream as read_stream
from rigctl.data.recorder import Recorder

from frames import FakeClock, frame

BATCHES, ROWS = 6, 37


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> tuple[bytes, list[int], pa.Table]:
    """A clean recording of 6 batches of 37 frames: its bytes, each batch's end offset, its table."""
    d = tmp_path_factory.mktemp("good")
    clock = FakeClock()
    rec = Recorder(d, clock=clock, start=False)
    ends = []
    for b in range(BATCHES):
        for i in range(ROWS):
            rec.publish(frame(b * ROWS + i))
        clock.t += 0.05
        rec.pump()
        ends.append(rec.stats().bytes_written)
    rec.close()
    data = (d / RECORDING_NAME).read_bytes()
    table = read_stream(d / RECORDING_NAME).table
    return data, ends, table


def _read(tmp_path: Path, data: bytes):
    p = tmp_path / RECORDING_NAME
    p.write_bytes(data)
    return read_stream(p)


def _is_prefix(table: pa.Table, of: pa.Table) -> bool:
    return table.equals(of.slice(0, table.num_rows))


def test_a_clean_recording_is_complete_and_checksummed(recording, tmp_path) -> None:
    data, _, table = recording
    r = _read(tmp_path, data)
    assert r.integrity == COMPLETE and r.complete and r.checksummed
    assert r.frames_good == BATCHES * ROWS and r.batches == BATCHES and r.problem == ""
    np.testing.assert_array_equal(table.column("tick").to_numpy(), np.arange(BATCHES * ROWS))
    assert r.describe().startswith(f"complete: {BATCHES * ROWS} good frames in {BATCHES} batches")


def test_a_cut_anywhere_is_truncated_with_every_whole_batch(recording, tmp_path) -> None:
    data, ends, table = recording
    near = {o for e in [0] + ends for o in range(e - 10, e + 30)}
    for off in sorted(o for o in near | set(range(0, len(data), 211)) if 0 <= o < len(data)):
        r = _read(tmp_path, data[:off])
        expected = ROWS * sum(1 for e in ends if e <= off)
        assert r.integrity == TRUNCATED, (off, r.problem)
        assert r.frames_good == expected, off
        assert _is_prefix(r.table, table)


def test_an_empty_file_is_truncated_and_garbage_is_corrupt(tmp_path) -> None:
    r = _read(tmp_path, b"")
    assert r.integrity == TRUNCATED and r.frames_good == 0 and "empty" in r.problem
    rng = np.random.default_rng(0)
    r = _read(tmp_path, rng.bytes(5000))
    assert r.integrity == CORRUPT and r.frames_good == 0


def test_a_zero_filled_tail_is_a_cut(recording, tmp_path) -> None:
    # After a power loss a file can keep its length with the unwritten blocks read as zeros.
    data, ends, _ = recording
    for keep in (0, 5, 100, 2000):
        r = _read(tmp_path, data[: ends[2] + keep] + bytes(len(data) - ends[2] - keep))
        assert r.integrity == TRUNCATED and r.frames_good == 3 * ROWS, keep


def test_400_overwritten_bytes_mid_file_are_corrupt_and_no_changed_frame_is_returned(recording, tmp_path) -> None:
    data, ends, table = recording
    rng = np.random.default_rng(1)
    mid = (ends[2] + ends[3]) // 2 - 200   # inside batch 3
    damaged = data[:mid] + rng.bytes(400) + data[mid + 400:]
    r = _read(tmp_path, damaged)
    assert r.integrity == CORRUPT
    assert r.frames_good == 3 * ROWS and _is_prefix(r.table, table)
    assert "batch 3" in r.problem
    assert r.frames_after_damage == 2 * ROWS          # batches 4 and 5 are intact


def test_any_single_changed_byte_is_found_or_changes_no_value(recording, tmp_path) -> None:
    data, ends, table = recording
    rng = np.random.default_rng(2)
    for off in sorted(rng.choice(len(data), size=300, replace=False)):
        b = bytearray(data)
        b[off] ^= 1 << int(rng.integers(8))
        r = _read(tmp_path, bytes(b))
        # Either the damage is reported, or the byte was padding and every frame is the same.
        assert _is_prefix(r.table, table), off
        assert r.integrity == CORRUPT or (r.integrity == COMPLETE and r.frames_good == len(table)), off


def test_a_missing_batch_is_corrupt(recording, tmp_path) -> None:
    data, ends, _ = recording
    r = _read(tmp_path, data[: ends[1]] + data[ends[2]:])   # batch 2 spliced out
    assert r.integrity == CORRUPT and r.frames_good == 2 * ROWS
    assert "batch 1" in r.problem or "batch 2" in r.problem


def test_a_recording_without_checksums_still_reads(tmp_path) -> None:
    t = pa.table({"t_s": np.arange(10) / 1e3, "tick": np.arange(10)})
    p = tmp_path / RECORDING_NAME
    with pa.OSFile(str(p), "wb") as f, ipc.new_stream(f, t.schema) as w:
        w.write_table(t)
    r = read_stream(p)
    assert r.integrity == COMPLETE and r.frames_good == 10 and not r.checksummed
    assert "without checksums" in r.describe()
