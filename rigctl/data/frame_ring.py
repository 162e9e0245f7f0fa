"""A ring of frames in memory shared between the loop's process and its writer process.

One producer (the loop, :meth:`FrameRing.put`) and one consumer (the writer process,
:meth:`FrameRing.take`) share an anonymous memory file (``memfd_create``: it has no name
in any file system, so nothing is left behind whichever process dies). The file holds a
header of float64 counters and ``capacity`` rows of ``n_fields`` float64s, the frames in
:data:`rigctl.control.frame.FIELD_NAMES` order.

The header's counters each have one writer: the producer advances :data:`HEAD` after
the rows are in place, the consumer advances :data:`TAIL` once it has copied them out;
``HEAD - TAIL`` rows are pending and the producer never writes over them. Aligned 8-byte
stores are single stores on 64-bit CPUs, and on x86-64 stores become visible in program
order, so a consumer that sees a new ``HEAD`` sees the rows before it. That ordering is
what the ring relies on: :func:`supported` is false on other CPUs, where the recorder
keeps its writer thread.

The other counters carry the writer's state to the loop's process: what is on disk, when
the writer's last pass ended and whether a write is in progress (the health check), and
the drops the producer counted (the writer reports them as events).
"""
from __future__ import annotations

import mmap
import os
import platform
import sys

import numpy as np

#: Header slots (float64 each).
(HEAD, TAIL, DROPPED, READY, LAST_PASS_S, WRITING_SINCE_S, FRAMES_WRITTEN, BATCHES, BYTES_WRITTEN, FSYNCS,
 T_FIRST_S, T_LAST_S) = range(12)
N_HEADER = 16
#: Bytes before the rows (a page, so the rows start aligned).
_ROWS_OFFSET = 4096


def supported() -> bool:
    """True where the ring works: Linux (``memfd_create``) on x86-64 (ordered stores)."""
    return sys.platform.startswith("linux") and hasattr(os, "memfd_create") and \
        platform.machine().lower() in ("x86_64", "amd64")


class FrameRing:
    """The shared ring; :meth:`create` in the producer, :meth:`attach` in the writer process.

    ``fd`` is the memory file's descriptor (pass it to the writer process, then
    :meth:`close_fd` in the producer).
    """

    def __init__(self, fd: int, capacity: int, n_fields: int, *, create: bool) -> None:
        if capacity < 1 or n_fields < 1:
            raise ValueError(f"frame ring of {capacity} x {n_fields}: both must be >= 1")
        self.fd = fd
        self.capacity = int(capacity)
        self.n_fields = int(n_fields)
        size = _ROWS_OFFSET + self.capacity * self.n_fields * 8
        if create:
            os.ftruncate(fd, size)
        self._mm = mmap.mmap(fd, size)
        self.header = np.frombuffer(self._mm, dtype=np.float64, count=N_HEADER)
        self.rows = np.frombuffer(self._mm, dtype=np.float64, offset=_ROWS_OFFSET,
                                  count=self.capacity * self.n_fields).reshape(self.capacity, self.n_fields)
        if create:
            self.header[:] = 0.0
            self.header[WRITING_SINCE_S] = np.nan
            self.header[T_FIRST_S] = self.header[T_LAST_S] = np.nan

    @classmethod
    def create(cls, capacity: int, n_fields: int) -> "FrameRing":
        """A new ring of ``capacity`` rows of ``n_fields`` floats (Linux)."""
        fd = os.memfd_create("rigctl-frames")
        try:
            return cls(fd, capacity, n_fields, create=True)
        except BaseException:
            os.close(fd)
            raise

    @classmethod
    def attach(cls, fd: int, capacity: int, n_fields: int) -> "FrameRing":
        """The ring made by :meth:`create`, from its inherited descriptor."""
        return cls(fd, capacity, n_fields, create=False)

    def close_fd(self) -> None:
        """Close the descriptor (the mapping stays)."""
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    # ------------------------------------------------------------------ producer
    @property
    def pending(self) -> int:
        """Rows published and not yet taken."""
        h = self.header
        return int(h[HEAD] - h[TAIL])

    def free(self) -> int:
        """Rows the producer can put now."""
        return self.capacity - self.pending

    def put(self, block: np.ndarray) -> bool:
        """Append ``block`` (rows x n_fields floats) if it fits whole; return whether it did."""
        n = len(block)
        h = self.header
        head = int(h[HEAD])
        if n > self.capacity - (head - int(h[TAIL])):
            return False
        start = head % self.capacity
        first = min(n, self.capacity - start)
        self.rows[start:start + first] = block[:first]
        if first < n:
            self.rows[:n - first] = block[first:]
        h[HEAD] = head + n  # last: the rows are in place before the consumer can see them
        return True

    # ------------------------------------------------------------------ consumer
    def take(self, max_rows: int) -> np.ndarray:
        """Copy out up to ``max_rows`` pending rows (oldest first) and free their slots."""
        h = self.header
        tail = int(h[TAIL])
        n = min(int(h[HEAD]) - tail, int(max_rows))
        if n <= 0:
            return np.empty((0, self.n_fields))
        start = tail % self.capacity
        first = min(n, self.capacity - start)
        out = np.empty((n, self.n_fields))
        out[:first] = self.rows[start:start + first]
        if first < n:
            out[first:] = self.rows[:n - first]
        h[TAIL] = tail + n  # after the copy: only now may the producer reuse the slots
        return out

    def close(self) -> None:
        """Unmap (drop the views first: a mapping with live views cannot close)."""
        self.close_fd()
        if self._mm.closed:
            return
        self.header = self.rows = None  # type: ignore[assignment]
        try:
            self._mm.close()
        except BufferError:  # a caller still holds a view; the mapping goes with it
            pass
