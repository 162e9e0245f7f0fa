"""The recording's format: the Arrow schema of a frame and its per-batch checksum.

A recording is an Arrow IPC stream with one column per frame field
(:data:`rigctl.control.frame.FIELDS`, each with its description); the schema carries the
format version and its own CRC-32, and every batch its index, row count and the CRC-32 of
its columns (:mod:`drivers.recording_checksum`), so a reader tells a complete recording
from a truncated or a corrupt one.
"""
from __future__ import annotations

import time

import numpy as np
import pyarrow as pa

from drivers.recording_checksum import SCHEMA_CRC_KEY, column_crc32, schema_crc32
from rigctl.control.frame import DTYPE, FIELD_NAMES, FIELDS, to_columns

#: Schema metadata written into every recording: the format version (2: every batch
#: carries its index, row count and CRC-32, see drivers.recording_checksum).
SCHEMA_METADATA = {b"rigctl.recording": b"2"}



def block_to_columns(block: np.ndarray) -> np.ndarray:
    """A block of frames (float rows in FIELD_NAMES order) as a structured array of DTYPE."""
    cols = np.empty(len(block), dtype=DTYPE)
    for j, name in enumerate(FIELD_NAMES):
        cols[name] = block[:, j]
    return cols


def frame_schema() -> pa.Schema:
    """Arrow schema of a recording: one column per frame field, with its description."""
    fields = [
        pa.field(name, pa.from_numpy_dtype(np.dtype(dt)), nullable=False,
                 metadata={b"description": desc.encode()})
        for name, dt, desc in FIELDS
    ]
    crc = schema_crc32(pa.schema(fields))
    return pa.schema(fields, metadata={**SCHEMA_METADATA, SCHEMA_CRC_KEY: f"{crc:08x}".encode()})


def items_to_columns(items: list) -> tuple[np.ndarray | None, int, BaseException | None]:
    """What the recorder's hand-off held (frame tuples and blocks of frames) as one
    structured array of DTYPE; with the count of malformed frames left out and the first
    error (None, 0, None: nothing to write)."""
    parts: list[np.ndarray] = []
    run: list[tuple] = []
    bad, error = 0, None

    def tuples() -> None:
        # Consecutive tuples convert together; one malformed frame costs only itself.
        nonlocal bad, error
        try:
            parts.append(to_columns(run))
        except (ValueError, TypeError, OverflowError) as exc:
            error = error or exc
            for f in run:
                try:
                    parts.append(to_columns([f]))
                except (ValueError, TypeError, OverflowError):
                    bad += 1
        run.clear()

    blocks: list[np.ndarray] = []

    def floats() -> None:
        # Consecutive blocks join as plain floats and convert once: joining structured
        # arrays costs numpy a field-by-field promotion each time.
        parts.append(block_to_columns(blocks[0] if len(blocks) == 1 else np.concatenate(blocks)))
        blocks.clear()

    for item in items:
        if isinstance(item, tuple):
            if blocks:
                floats()
            run.append(item)
            continue
        if run:
            tuples()
        blocks.append(item)
    if run:
        tuples()
    if blocks:
        floats()
    parts = [p for p in parts if len(p)]
    if not parts:
        return None, bad, error
    return (parts[0] if len(parts) == 1 else np.concatenate(parts)), bad, error


def batch_arrays(cols: np.ndarray) -> tuple[list[pa.Array], int]:
    """The columns of a structured array of DTYPE as Arrow arrays, and their CRC-32."""
    # Strided views of the structured array: contiguous copies convert fastest. The
    # conversion yields the GIL between columns: a batch holds it for a few microseconds
    # at a time, not the ~0.3 ms of the whole conversion, so a real-clock loop thread
    # waiting on it is not made late.
    arrays = []
    crc = 0
    for name in FIELD_NAMES:
        col = np.ascontiguousarray(cols[name])
        crc = column_crc32(col, crc)
        arrays.append(pa.array(col))
        time.sleep(0)
    return arrays, crc
