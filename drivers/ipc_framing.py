"""The framing of an Arrow IPC stream, walked without decoding it.

Each message of a stream is ``0xFFFFFFFF``, a 32-bit metadata length, the flatbuffer
metadata (which holds the body length) and the body; a length of 0 is the
end-of-stream marker. :func:`frame` splits a file into whole messages and says how it
ends: with the marker, cut (the file stops inside a message, or on a boundary without
the marker), or broken (bytes where a message should start that are not one). A
reader that knows this tells a crash from damage before it decodes anything.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Optional

import numpy as np

#: The end-of-stream marker of the Arrow IPC stream format: continuation token + length 0.
END_OF_STREAM = b"\xff\xff\xff\xff\x00\x00\x00\x00"
_CONTINUATION = 0xFFFFFFFF
# Far above any message a recording holds (a schema of a few dozen fields is ~5 kB).
_MAX_METADATA_BYTES = 1 << 20
_MAX_BODY_BYTES = 1 << 34
# A zero-filled tail shorter than a disk sector is more likely data (zero values, padding).
_MIN_ZERO_FILL = 512


@dataclass(frozen=True)
class Framing:
    """Whole messages of a stream and how it ends.

    ``spans``: ``(start, end)`` byte offsets of each whole message, the schema first.
    ``tail``: ``"eos"`` (the marker, then the end of the file), ``"cut"`` or ``"bad"``.
    ``problem``: what is wrong at the tail and where (None after the marker).
    ``zeros_from``: offset where the run of zero bytes that ends the file starts.
    """

    spans: list[tuple[int, int]]
    tail: str
    problem: Optional[str]
    zeros_from: int


class _Flat:
    """Bounds-checked reads of one flatbuffer (a message's metadata); any read outside it
    raises IndexError. Flatbuffers: a table starts with the signed offset back to its
    vtable; the vtable holds its own size, the table's size, then each field's offset in
    the table (0 = absent); a reference to a table or vector is an unsigned offset from
    where it is stored."""

    def __init__(self, b: memoryview, start: int, length: int) -> None:
        self.b, self.lo, self.hi = b, start, start + length

    def _at(self, fmt: str, at: int) -> int:
        if not self.lo <= at <= self.hi - struct.calcsize(fmt):
            raise IndexError(at)
        return struct.unpack_from(fmt, self.b, at)[0]

    def root(self) -> int:
        return self.lo + self._at("<I", self.lo)

    def field(self, table: int, index: int) -> Optional[int]:
        """Position of field ``index`` of ``table``, or None when absent."""
        vtable = table - self._at("<i", table)
        size = self._at("<H", vtable)
        slot = 4 + 2 * index
        if slot + 2 > size:
            return None
        off = self._at("<H", vtable + slot)
        return table + off if off else None

    def scalar(self, table: int, index: int, fmt: str, default: int = 0) -> int:
        at = self.field(table, index)
        return default if at is None else self._at(fmt, at)

    def ref(self, table: int, index: int) -> Optional[int]:
        at = self.field(table, index)
        return None if at is None else at + self._at("<I", at)

    def buffers_end(self, record_batch: int) -> int:
        """End of the last buffer in a ``RecordBatch`` table's ``buffers`` (field 2):
        a vector of ``{offset: long, length: long}`` structs."""
        vec = self.ref(record_batch, 2)
        if vec is None:
            return 0
        count = self._at("<I", vec)
        if vec + 4 + 16 * count > self.hi:
            raise IndexError(vec)
        if count == 0:
            return 0
        pairs = np.frombuffer(self.b, dtype="<i8", count=2 * count, offset=vec + 4).reshape(count, 2)
        if (pairs < 0).any():
            raise IndexError(vec)
        return int((pairs[:, 0] + pairs[:, 1]).max())


# Message header types (Arrow's MessageHeader union).
_HEADER_SCHEMA, _HEADER_RECORD_BATCH = 1, 3
# Buffers in a body are padded to 8 bytes, or 64 by writers that align for SIMD.
_MAX_BODY_PADDING = 64


def _body_length(b: memoryview, start: int, length: int) -> Optional[int]:
    """``Message.bodyLength`` from a message's flatbuffer metadata, checked against what
    the header says the body holds; None when unreadable or inconsistent.

    ``Message`` fields: 0 version, 1 header type, 2 header, 3 bodyLength. A schema has
    no body; a record batch's body ends with its last buffer (plus padding), so a
    damaged length does not pass for a message that runs past the end of the file.
    """
    fb = _Flat(b, start, length)
    try:
        msg = fb.root()
        body = fb.scalar(msg, 3, "<q")
        kind = fb.scalar(msg, 1, "<B")
        if kind == _HEADER_SCHEMA:
            return body if body == 0 else None
        if kind == _HEADER_RECORD_BATCH:
            header = fb.ref(msg, 2)
            if header is None:
                return None
            used = fb.buffers_end(header)
            return body if used <= body <= used + _MAX_BODY_PADDING else None
        return body
    except (IndexError, struct.error):
        return None


def batch_rows(b: memoryview, span: tuple[int, int]) -> Optional[int]:
    """Rows of the record batch message at ``span`` from its header (``RecordBatch.length``,
    field 0), without decoding its body; None when it is not a readable batch header."""
    start, _ = span
    mlen = struct.unpack_from("<i", b, start + 4)[0]
    fb = _Flat(b, start + 8, mlen)
    try:
        msg = fb.root()
        if fb.scalar(msg, 1, "<B") != _HEADER_RECORD_BATCH:
            return None
        header = fb.ref(msg, 2)
        return None if header is None else fb.scalar(header, 0, "<q")
    except (IndexError, struct.error):
        return None


def _zeros_from(b: memoryview) -> int:
    """Offset where the run of zero bytes that ends the file starts (its length if none)."""
    arr = np.frombuffer(b, np.uint8)
    end = len(arr)
    while end > 0:
        start = max(0, end - 65536)
        nz = np.flatnonzero(arr[start:end])
        if nz.size:
            return start + int(nz[-1]) + 1
        end = start
    return 0


def zero_filled(n: int, zeros_from: int, start: int, end: int) -> bool:
    """Whether the message at ``start..end`` is where a zero-filled tail begins: blocks a
    crash left unwritten read as zeros (at least a sector of them, to the end of the file)."""
    return zeros_from < end and n - max(zeros_from, start) >= _MIN_ZERO_FILL


def _frame(b: memoryview, zeros_from: int) -> Framing:
    """Split the stream into whole messages and say how it ends."""
    n = len(b)
    pos = 0
    spans: list[tuple[int, int]] = []

    def cut(why: str) -> Framing:
        return Framing(spans, "cut", why, zeros_from)

    def bad(why: str) -> Framing:
        if zero_filled(n, zeros_from, pos, n):
            return cut(f"the file ends in {n - zeros_from} zero bytes from byte {zeros_from} (unwritten blocks)")
        return Framing(spans, "bad", f"byte {pos}: {why}", zeros_from)

    while True:
        if pos == n:
            return cut(f"the file stops after {len(spans)} whole messages, without its end-of-stream marker")
        if n - pos < 8:
            return cut(f"the file stops {n - pos} bytes into a message header at byte {pos}")
        cont, mlen = struct.unpack_from("<Ii", b, pos)
        if cont != _CONTINUATION:
            return bad("no message marker where a message should start")
        if mlen == 0:
            if pos + 8 == n:
                return Framing(spans, "eos", None, zeros_from)
            pos += 8
            return bad(f"{n - pos} bytes after the end-of-stream marker")
        if not 0 < mlen <= _MAX_METADATA_BYTES:
            return bad(f"message metadata length {mlen} is impossible")
        if pos + 8 + mlen > n:
            return cut(f"the file stops inside the message at byte {pos}")
        body = _body_length(b, pos + 8, mlen)
        if body is None or not 0 <= body <= _MAX_BODY_BYTES:
            return bad("message metadata unreadable")
        end = pos + 8 + mlen + body
        if end > n and bytes(b[n - 8:]) == END_OF_STREAM and pos + 8 < n - 8:
            # The file ends with its end-of-stream marker: it was closed, not cut.
            return bad(f"the message's length runs {end - n} bytes past the end of the file")
        if end > n:
            return cut(f"the file stops inside the message at byte {pos} ({end - n} of its bytes missing)")
        spans.append((pos, end))
        pos = end


def frame(b: memoryview) -> Framing:
    """Split the stream in ``b`` into whole messages and say how it ends."""
    return _frame(b, _zeros_from(b))
