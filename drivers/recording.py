"""Reading a recording: the Arrow IPC stream a run writes, checked batch by batch.

The recorder (:mod:`rigctl.data.recorder`) appends one record batch at a time to
``recording.arrow``, each with its index, row count and CRC-32
(:mod:`drivers.recording_checksum`), and ends the stream with the end-of-stream
marker when it closes. This is the one reader of that format: the ``replay`` backend
plays recordings through it and :mod:`rigctl.data` opens runs with it (``drivers``
cannot import ``rigctl``, so the lowest layer that reads owns it). It walks the
stream's framing (:mod:`drivers.ipc_framing`) before it decodes, so it tells:

``complete``
    every batch verifies and the stream ends with its end-of-stream marker;
``truncated``
    every batch present verifies, and the file stops at or inside a message without
    the marker (a SIGKILL, a power loss, a writer stopped by a full disk). A tail of at
    least 512 zero bytes counts as a cut: file systems zero-fill blocks a crash left
    unwritten;
``corrupt``
    a message's framing is broken, a batch does not decode, or a batch's checksum,
    index or row count does not match.

The table holds the good frames: every batch before the first damaged one; a corrupt
recording also says how many frames sit in intact batches after the damage. Limits: a
damaged length in the last message of a recording that has no end marker reads as a
cut, and a changed byte in padding changes no value and is not reported.
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import pyarrow as pa
import pyarrow.ipc as ipc

from drivers.ipc_framing import END_OF_STREAM, Framing, batch_rows, frame, zero_filled
from drivers.recording_checksum import CRC_KEY, SCHEMA_CRC_KEY, check_batch, schema_crc32

log = logging.getLogger(__name__)

#: The recording's file name in a run folder.
RECORDING_NAME = "recording.arrow"

COMPLETE, TRUNCATED, CORRUPT = "complete", "truncated", "corrupt"

__all__ = ["RECORDING_NAME", "END_OF_STREAM", "COMPLETE", "TRUNCATED", "CORRUPT", "StreamRead",
           "QuickCheck", "recording_path", "read_stream", "quick_check"]


@dataclass(frozen=True)
class StreamRead:
    """A recording read back and checked.

    Attributes:
        table: the good frames (every batch before the first damaged one), or None
            when not even the schema could be read.
        batches: good record batches in the table.
        complete: the stream ended with its end-of-stream marker and every batch verifies.
        problem: what is wrong and where ("" when complete).
        integrity: ``complete``, ``truncated`` or ``corrupt``.
        frames_after_damage: frames in intact batches after a corrupt one (not in the table).
        checksummed: every good batch carried a checksum (recordings before checksums
            decode but cannot be verified).
    """

    table: pa.Table | None
    batches: int
    complete: bool
    problem: str = ""
    integrity: str = COMPLETE
    frames_after_damage: int = 0
    checksummed: bool = True

    @property
    def frames_good(self) -> int:
        """Frames that verify (rows of the table)."""
        return 0 if self.table is None else self.table.num_rows

    def describe(self) -> str:
        """One line: the verdict, the good frames and, when damaged, what and where."""
        n = self.frames_good
        text = (f"{self.integrity}: {n} good frame{'s' if n != 1 else ''} in {self.batches} "
                f"batch{'es' if self.batches != 1 else ''}")
        if self.problem:
            text += f"; {self.problem}"
        if self.frames_after_damage:
            text += f"; {self.frames_after_damage} more frames in intact batches after the damage are not read"
        if not self.checksummed and self.batches:
            text += " (recorded without checksums: decoded, not verified)"
        return text


def _verdict(table: pa.Table | None, batches: int, integrity: str, problem: Optional[str],
             after: int = 0, checksummed: bool = True) -> StreamRead:
    return StreamRead(table, batches, integrity == COMPLETE, problem or "", integrity, after, checksummed)


def recording_path(path: str | os.PathLike) -> Path:
    """The recording file of ``path`` (a run folder or the file itself)."""
    p = Path(path)
    return p / RECORDING_NAME if p.is_dir() else p


def _decode_one(data: pa.Buffer, schema_span: tuple[int, int], span: tuple[int, int]):
    """Decode one batch message on its own (schema + batch + marker): (batch, metadata) or None."""
    s0, s1 = schema_span
    a, z = span
    buf = pa.py_buffer(data[s0:s1].to_pybytes() + data[a:z].to_pybytes() + END_OF_STREAM)
    try:
        batch, meta = ipc.open_stream(pa.BufferReader(buf)).read_next_batch_with_custom_metadata()
        return batch, dict(meta) if meta is not None else None
    except Exception:  # noqa: BLE001 (damaged bytes fail in any way)
        return None


def _intact_after(data: pa.Buffer, spans: list[tuple[int, int]], first: int) -> int:
    """Frames in batches ``first``.. that decode and verify on their own."""
    n = 0
    for j in range(first, len(spans) - 1):
        got = _decode_one(data, spans[0], spans[j + 1])
        try:
            if got is not None and check_batch(got[0], got[1], j) is None:
                n += got[0].num_rows
        except Exception:  # noqa: BLE001 (damaged bytes fail in any way)
            continue
    return n


def read_stream(path: str | os.PathLike) -> StreamRead:
    """Read and check the recording at ``path`` (a file or a run folder).

    Raises FileNotFoundError naming the path when there is no recording there.
    """
    p = recording_path(path)
    if not p.is_file():
        where = f"{Path(path)} has no {RECORDING_NAME}" if Path(path).is_dir() else f"{p} does not exist"
        raise FileNotFoundError(f"recording not found: {where}")
    if p.stat().st_size == 0:
        # Killed before the first batch: the schema is written with it.
        return _verdict(None, 0, TRUNCATED, "the file is empty (the run died before its first batch)")
    with pa.memory_map(str(p), "r") as mm:
        data = mm.read_buffer()
    view = memoryview(data)
    framing: Framing = frame(view)
    spans = framing.spans
    if not spans:
        if framing.tail == "bad":
            return _verdict(None, 0, CORRUPT, f"not an Arrow IPC stream recording ({framing.problem})")
        return _verdict(None, 0, TRUNCATED, f"cut before its first batch ({framing.problem})")
    # Damaged bytes can fail in any way while they decode (bad UTF-8 in a name, a length
    # past the buffer, ...): every failure of a decode is damage, not a reader error.
    try:
        schema = ipc.read_schema(pa.py_buffer(data[spans[0][0]:spans[0][1]]))
        meta = schema.metadata or {}
        checksummed = SCHEMA_CRC_KEY in meta
        if checksummed and meta[SCHEMA_CRC_KEY] != f"{schema_crc32(schema):08x}".encode():
            return _verdict(None, 0, CORRUPT, "the schema's checksum does not match")
    except Exception as exc:  # noqa: BLE001
        return _verdict(None, 0, CORRUPT, f"the schema does not decode ({exc})")

    batches: list[pa.RecordBatch] = []
    damage: Optional[str] = None
    bad_at: Optional[int] = None
    try:
        # One reader over the whole file, zero-copy: it reads one message per batch and
        # is never asked past the last whole one.
        reader = ipc.open_stream(pa.BufferReader(data))
        for i in range(len(spans) - 1):
            at = spans[i + 1][0]
            try:
                batch, bmeta = reader.read_next_batch_with_custom_metadata()
                bmeta = dict(bmeta) if bmeta is not None else None
                problem = check_batch(batch, bmeta, i)
            except Exception as exc:  # noqa: BLE001 (see above)
                damage, bad_at = f"batch {i} at byte {at} does not decode ({exc})", i
                break
            if problem is not None:
                damage, bad_at = f"batch {i} at byte {at}: {problem}", i
                break
            checksummed = checksummed and bmeta is not None and CRC_KEY in bmeta
            batches.append(batch)
    except Exception as exc:  # noqa: BLE001 (see above)
        damage, bad_at = f"the stream does not decode ({exc})", 0
    table = pa.Table.from_batches(batches, schema=schema) if batches else schema.empty_table()
    n = len(batches)
    if damage is not None:
        last = bad_at == len(spans) - 2
        if last and framing.tail != "eos" and zero_filled(len(view), framing.zeros_from, *spans[bad_at + 1]):
            return _verdict(table, n, TRUNCATED, f"the file ends in {len(view) - framing.zeros_from} zero bytes "
                            f"from byte {framing.zeros_from} (unwritten blocks)", 0, checksummed)
        return _verdict(table, n, CORRUPT, damage, _intact_after(data, spans, bad_at + 1), checksummed)
    if framing.tail == "bad":
        return _verdict(table, n, CORRUPT, framing.problem, 0, checksummed)
    if framing.tail == "cut":
        return _verdict(table, n, TRUNCATED, framing.problem, 0, checksummed)
    return _verdict(table, n, COMPLETE, None, 0, checksummed)


@dataclass(frozen=True)
class QuickCheck:
    """What a recording's framing says without decoding it (see :func:`quick_check`):
    ``integrity`` (``complete`` / ``truncated`` / ``corrupt``), whole ``batches``, their
    ``frames`` from the batch headers, and ``problem`` ("" when complete)."""

    integrity: str
    batches: int
    frames: int
    problem: str = ""


def quick_check(path: str | os.PathLike) -> QuickCheck:
    """Check a recording's framing and count its frames from the batch headers, reading
    only the headers: fast enough for every run of a listing. It finds a cut, a missing
    end marker and broken framing; only :func:`read_stream` verifies the checksums."""
    p = recording_path(path)
    if not p.is_file():
        raise FileNotFoundError(f"recording not found: {p}")
    if p.stat().st_size == 0:
        return QuickCheck(TRUNCATED, 0, 0, "the file is empty")
    with pa.memory_map(str(p), "r") as mm:
        view = memoryview(mm.read_buffer())
        framing = frame(view)
        frames = 0
        batches = 0
        for span in framing.spans[1:]:
            rows = batch_rows(view, span)
            if rows is None or rows < 0:
                return QuickCheck(CORRUPT, batches, frames, f"batch {batches} at byte {span[0]}: unreadable header")
            frames += rows
            batches += 1
        del view
    if not framing.spans and framing.tail == "bad":
        return QuickCheck(CORRUPT, 0, 0, f"not an Arrow IPC stream recording ({framing.problem})")
    integrity = {"eos": COMPLETE, "cut": TRUNCATED, "bad": CORRUPT}[framing.tail]
    return QuickCheck(integrity, batches, frames, framing.problem or "")
