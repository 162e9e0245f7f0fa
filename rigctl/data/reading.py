"""A run's recording read back as an Arrow table or as numpy frames.

The checked reading itself is :func:`drivers.recording.read_stream` (complete,
truncated or corrupt, and the good frames); a file that holds no good batch reads here
as an empty table with the frame schema.
"""
from __future__ import annotations

import dataclasses
import logging
import os

import numpy as np
import pyarrow as pa

from drivers.recording import StreamRead, read_stream
from rigctl.control.frame import DTYPE, FIELD_NAMES
from rigctl.data.recording_schema import frame_schema

log = logging.getLogger(__name__)


def read_recording_stream(path: str | os.PathLike) -> StreamRead:
    """The recording at ``path`` (file or run folder) read and checked: its good frames,
    their batches, its integrity and what is wrong; with no good batch, an empty table
    with the frame schema."""
    read = read_stream(path)
    if read.table is None:
        log.warning("%s: %s; no good batch", path, read.problem)
        return dataclasses.replace(read, table=frame_schema().empty_table())
    return read


def read_recording(path: str | os.PathLike) -> pa.Table:
    """Read ``recording.arrow`` (or the run folder holding it) as a :class:`pyarrow.Table`.

    The good frames only: a stream cut by a crash reads up to its last complete batch, a
    damaged one up to the batch before the damage; a file with no good batch gives an
    empty table with the frame schema (:func:`read_recording_stream` says which and why).
    """
    return read_recording_stream(path).table


def table_to_frames(table: pa.Table) -> np.ndarray:
    """Arrow table of a recording -> numpy structured array (:data:`DTYPE` when the
    columns are the current frame fields, else a dtype built from the table's schema)."""
    names = table.column_names
    if tuple(names) == FIELD_NAMES:
        dtype = DTYPE
    else:
        dtype = np.dtype([(f.name, f.type.to_pandas_dtype()) for f in table.schema])
    out = np.empty(table.num_rows, dtype=dtype)
    for name in dtype.names:
        out[name] = table.column(name).to_numpy()
    return out
