"""The recording file itself: checksummed record batches appended to an Arrow IPC stream.

:class:`BatchFile` is what both recorders write through (the writer thread of
:class:`rigctl.data.recorder.Recorder` and the writer process of
:mod:`rigctl.data.recorder_process`): one record batch per :meth:`BatchFile.write`, with its
index, row count and CRC-32 in the batch's metadata, flushed to the OS at once and fsynced
by the policy of ``fsync_interval_s``. :meth:`BatchFile.finish` writes the end-of-stream
marker (a recording closed by its session); :meth:`BatchFile.abandon` closes without it
(the session died: the file reads as truncated, as it is).

A *batch consumer* (:data:`ConsumerSpec`) sees every batch once it is on disk, on the
writer's side: the run statistics are one. It is named by ``"module:Class"`` and keyword
arguments, so that a writer process can make its own.
"""
from __future__ import annotations

import importlib
import os
from typing import Any, Mapping, Optional, Protocol

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc

from drivers.recording_checksum import batch_metadata
from rigctl.data.recording_schema import batch_arrays, frame_schema

#: A batch consumer by name: ``("package.module:Class", {keyword: value})``; the class takes
#: the keywords, has ``add(cols)`` (a structured array of rigctl.control.frame.DTYPE) and
#: ``result() -> dict`` (JSON-able figures, merged into the run's summary).
ConsumerSpec = tuple[str, Mapping[str, Any]]


class BatchConsumer(Protocol):
    def add(self, cols: np.ndarray) -> None: ...

    def result(self) -> dict[str, Any]: ...


def consumer_spec(cls: type, **kwargs: Any) -> ConsumerSpec:
    """The :data:`ConsumerSpec` that makes ``cls(**kwargs)`` (the keywords JSON-able)."""
    return f"{cls.__module__}:{cls.__qualname__}", kwargs


def make_consumer(spec: Optional[ConsumerSpec]) -> Optional[BatchConsumer]:
    """The consumer ``spec`` names (None for None)."""
    if spec is None:
        return None
    where, kwargs = spec
    module, _, name = where.partition(":")
    if not name:
        raise ValueError(f"batch consumer {where!r}: expected 'package.module:Class'")
    return getattr(importlib.import_module(module), name)(**dict(kwargs))


class BatchFile:
    """An open recording stream and its counters.

    Args:
        file: the open output (``pa.OSFile`` of the path, or a file over an inherited fd).
        fsync_interval_s: least time between two ``os.fsync`` calls, s; 0 after every
            batch, None never (the OS flush alone survives a killed process).
        fileno: the descriptor to fsync (default ``file.fileno()``; a ``pa.PythonFile``
            has none of its own).
    """

    def __init__(self, file: pa.NativeFile, fsync_interval_s: Optional[float], fileno: Optional[int] = None) -> None:
        self._file = file
        self._fileno = file.fileno() if fileno is None else fileno
        self._schema = frame_schema()
        self._writer = ipc.new_stream(file, self._schema)
        self._file.flush()  # the schema is on disk before the first batch
        self.fsync_interval_s = fsync_interval_s
        self.frames_written = 0
        self.batches = 0
        self.bytes_written = self._file.tell()
        self.fsyncs = 0
        self._last_fsync_s = -float("inf")
        self.t_first_s = float("nan")
        self.t_last_s = float("nan")
        self.clean_close = False
        self.closed = False

    @classmethod
    def create(cls, path: os.PathLike | str, fsync_interval_s: Optional[float]) -> "BatchFile":
        """Create (or truncate) ``path`` and write the stream's schema into it."""
        return cls(pa.OSFile(str(path), "wb"), fsync_interval_s)

    def write(self, cols: np.ndarray, now_s: float) -> None:
        """Append one batch (structured array of DTYPE) at writer time ``now_s`` (s, for the
        fsync policy). Raises what the file raises (a full disk: OSError)."""
        arrays, crc = batch_arrays(cols)
        batch = pa.RecordBatch.from_arrays(arrays, schema=self._schema)
        self._writer.write_batch(batch, custom_metadata=batch_metadata(self.batches, len(cols), crc))
        # OSFile has no user-space buffer; flush() is kept so a buffered file could be
        # swapped in without losing the guarantee.
        self._file.flush()
        if self.fsync_interval_s is not None and now_s - self._last_fsync_s >= self.fsync_interval_s:
            self._fsync()
            self._last_fsync_s = now_s
        if self.frames_written == 0:
            self.t_first_s = float(cols["t_s"][0])
        self.t_last_s = float(cols["t_s"][-1])
        self.frames_written += len(cols)
        self.batches += 1
        self.bytes_written = self._file.tell()

    def _fsync(self) -> None:
        os.fsync(self._fileno)
        self.fsyncs += 1

    def finish(self) -> None:
        """Write the end-of-stream marker, fsync (unless the policy never does) and close."""
        self._writer.close()
        if self.fsync_interval_s is not None:
            self._fsync()
        self.bytes_written = self._file.tell()
        self._file.close()
        self.closed = True
        self.clean_close = True

    def abandon(self) -> None:
        """Close without the end-of-stream marker (the session that owned the recording
        ended without closing it), after an fsync of what is there."""
        try:
            if self.fsync_interval_s is not None:
                self._fsync()
            self.bytes_written = self._file.tell()
        finally:
            self.close_quietly()

    def close_quietly(self) -> None:
        """Close the file, ignoring errors (after a failure)."""
        self.closed = True
        try:
            self._file.close()
        except Exception:
            pass

    def counters(self) -> dict[str, Any]:
        """The counters, JSON-able."""
        return {"frames_written": self.frames_written, "batches": self.batches, "bytes_written": self.bytes_written,
                "fsyncs": self.fsyncs, "t_first_s": self.t_first_s, "t_last_s": self.t_last_s,
                "clean_close": self.clean_close}
