"""The checksums a recording carries, so a reader tells a damaged batch from a good one.

The recorder (:mod:`rigctl.data.recorder`) writes them and :mod:`drivers.recording`
checks them: both sides of the format live in the lowest layer that reads it.

Every record batch carries, in its own custom metadata (the IPC message's
``custom_metadata``, written with the batch and read back with it):

``rigctl.batch``
    the batch's index in the stream, from 0 (a missing or repeated batch shows as a gap);
``rigctl.rows``
    its number of frames;
``rigctl.crc32``
    CRC-32 (zlib's polynomial, 8 hex digits) of the values of every column, in schema
    order, as their native little-endian bytes (no padding, no validity bitmaps: the
    frame's columns have no nulls).

The schema carries ``rigctl.schema_crc32``, the CRC-32 of its fields (names, types,
descriptions), so a damaged schema is not taken for another frame layout.
"""
from __future__ import annotations

import zlib
from typing import Iterable, Mapping

import numpy as np
import pyarrow as pa

BATCH_KEY = b"rigctl.batch"
ROWS_KEY = b"rigctl.rows"
CRC_KEY = b"rigctl.crc32"
SCHEMA_CRC_KEY = b"rigctl.schema_crc32"


def column_crc32(column: np.ndarray, crc: int = 0) -> int:
    """CRC-32 of one column's values (continuing from ``crc``)."""
    a = np.ascontiguousarray(column)
    return zlib.crc32(memoryview(a).cast("B"), crc)


def batch_crc32(columns: Iterable[np.ndarray]) -> int:
    """CRC-32 of the values of ``columns``, in order."""
    crc = 0
    for c in columns:
        crc = column_crc32(c, crc)
    return crc


def record_batch_crc32(batch: pa.RecordBatch) -> int:
    """CRC-32 of a record batch read back (the same bytes :func:`batch_crc32` saw).

    A fixed-width column without nulls is its values buffer: the CRC runs over that
    buffer in place (no copy), over exactly ``rows * width`` bytes.
    """
    crc = 0
    n = batch.num_rows
    for col in batch.columns:
        width = col.type.bit_width // 8 if pa.types.is_primitive(col.type) and col.type.bit_width % 8 == 0 else 0
        if width and col.null_count == 0:
            buf = col.buffers()[1]
            start = col.offset * width
            crc = zlib.crc32(memoryview(buf)[start:start + n * width], crc)
        else:
            crc = column_crc32(col.to_numpy(zero_copy_only=False), crc)
    return crc


def batch_metadata(index: int, rows: int, crc: int) -> dict[bytes, bytes]:
    """The custom metadata of batch ``index``."""
    return {BATCH_KEY: str(index).encode(), ROWS_KEY: str(rows).encode(), CRC_KEY: f"{crc:08x}".encode()}


def schema_crc32(schema: pa.Schema) -> int:
    """CRC-32 of a schema's fields: names, types and each field's metadata (its
    description); the schema's own metadata, which holds this checksum, is left out."""
    crc = 0
    for f in schema:
        crc = zlib.crc32(f"{f.name}:{f.type}:".encode(), crc)
        for k, v in sorted((f.metadata or {}).items()):
            crc = zlib.crc32(k + b"=" + v + b";", crc)
    return crc


def check_batch(batch: pa.RecordBatch, metadata: Mapping[bytes, bytes] | None, index: int) -> str | None:
    """What is wrong with batch ``index`` read back with its ``metadata``; None when it
    verifies, or when it carries no checksum (a recording from before checksums)."""
    if not metadata or CRC_KEY not in metadata:
        return None
    try:
        want_index = int(metadata[BATCH_KEY])
        want_rows = int(metadata[ROWS_KEY])
        want_crc = int(metadata[CRC_KEY], 16)
    except (KeyError, ValueError):
        return "its checksum metadata is unreadable"
    if want_index != index:
        return f"it says it is batch {want_index} (a batch is missing or repeated)"
    if want_rows != batch.num_rows:
        return f"it holds {batch.num_rows} frames, its metadata says {want_rows}"
    got = record_batch_crc32(batch)
    if got != want_crc:
        return f"checksum mismatch (CRC-32 {got:08x}, recorded {want_crc:08x})"
    return None
