"""Reading a recording: the Arrow IPC stream a run writes, tolerant of a crash.

The recorder (:mod:`rigctl.data.recorder`) appends one record batch at a time to
``recording.arrow`` and ends the stream with the end-of-stream marker when it closes.
A process killed mid-write leaves a batch cut mid-message, or no marker: the stream
still reads up to its last complete batch. This is the one reader of that format: the
``replay`` backend plays recordings through it and :mod:`rigctl.data` opens runs with
it (``drivers`` cannot import ``rigctl``, so the lowest layer that reads owns it).
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.ipc as ipc

log = logging.getLogger(__name__)

#: The recording's file name in a run folder.
RECORDING_NAME = "recording.arrow"

#: The end-of-stream marker of the Arrow IPC stream format: continuation token + length 0.
END_OF_STREAM = b"\xff\xff\xff\xff\x00\x00\x00\x00"


@dataclass(frozen=True)
class StreamRead:
    """A recording read back.

    Attributes:
        table: every complete record batch, or None when not even the schema could be
            read (``problem`` says why: an empty file, or not an Arrow IPC stream).
        batches: complete record batches read.
        complete: the stream ended with its end-of-stream marker (closed cleanly).
        problem: why there is no table ("" when there is one).
    """

    table: pa.Table | None
    batches: int
    complete: bool
    problem: str = ""


def recording_path(path: str | os.PathLike) -> Path:
    """The recording file of ``path`` (a run folder or the file itself)."""
    p = Path(path)
    return p / RECORDING_NAME if p.is_dir() else p


def read_stream(path: str | os.PathLike) -> StreamRead:
    """Every complete record batch of the recording at ``path`` (a file or a run folder).

    Raises FileNotFoundError naming the path when there is no recording there.
    """
    p = recording_path(path)
    if not p.is_file():
        where = f"{Path(path)} has no {RECORDING_NAME}" if Path(path).is_dir() else f"{p} does not exist"
        raise FileNotFoundError(f"recording not found: {where}")
    batches: list[pa.RecordBatch] = []
    complete = False
    with pa.OSFile(str(p), "rb") as f:
        size = f.size()
        if size == 0:
            # Killed before the first batch: the schema is written with it.
            return StreamRead(None, 0, False, "empty (the run died before its first batch)")
        try:
            reader = ipc.open_stream(f)
        except (pa.ArrowInvalid, OSError) as exc:
            return StreamRead(None, 0, False, f"not an Arrow IPC stream recording, or its schema is cut ({exc})")
        schema = reader.schema
        while True:
            try:
                batches.append(reader.read_next_batch())
            except StopIteration:
                # End of stream: either the marker, or the file ends on a boundary.
                complete = f.tell() == size and _ends_with_marker(p)
                break
            except (pa.ArrowInvalid, OSError) as exc:
                # A batch cut mid-message by a crash: keep what was read so far.
                log.info("%s: cut after %d complete batches (%s)", p, len(batches), exc)
                break
    return StreamRead(pa.Table.from_batches(batches, schema=schema), len(batches), complete)


def _ends_with_marker(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() < len(END_OF_STREAM):
            return False
        f.seek(-len(END_OF_STREAM), os.SEEK_END)
        return f.read() == END_OF_STREAM
