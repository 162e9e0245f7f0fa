"""A run's event log: ``events.jsonl``, one JSON object per line, flushed per event."""
from __future__ import annotations

import errno
import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable, Optional

from rigctl.control.frame import EventKind
from rigctl.data.files import iso_utc, json_default, utc_now

log = logging.getLogger(__name__)

#: The event log's file name in a run folder.
EVENTS_NAME = "events.jsonl"


class EventLog:
    """Append-only ``events.jsonl``: one JSON object per line, flushed per event.

    Each line is ``{"t_s": ..., "wall_utc": ..., "kind": ..., "detail": {...}}`` where
    ``t_s`` is the rig time of the event, s (the caller's loop time when given, else
    seconds on ``clock`` since the log was opened). Thread-safe: the loop thread and
    the recorder's writer thread both log.
    """

    def __init__(self, path: str | os.PathLike, clock: Callable[[], float] = time.monotonic):
        self.path = Path(path)
        self._clock = clock
        self._t0 = clock()
        self._lock = threading.Lock()
        # One write(2) per event on an unbuffered descriptor: no user-space buffer holds
        # a line back, and a failed write leaves nothing behind to be written later.
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self._size = os.fstat(self._fd).st_size

    def log(self, kind: EventKind | str, t_s: Optional[float] = None, **detail: Any) -> dict:
        """Append one event of ``kind`` (an :class:`EventKind` or its label) and flush it."""
        try:
            label = EventKind.parse(kind).label
        except ValueError:
            raise ValueError(f"event kind {kind!r} is not one of {sorted(k.label for k in EventKind)}") from None
        if t_s is None:
            t_s = self._clock() - self._t0
        record = {"t_s": float(t_s), "wall_utc": iso_utc(utc_now()), "kind": label,
                  "detail": detail}
        line = (json.dumps(record, default=json_default) + "\n").encode("utf-8")
        with self._lock:
            if self._fd is None:
                raise ValueError(f"event log {self.path} is closed")
            self._append(line)
        return record

    def _append(self, line: bytes) -> None:
        """Write one whole line or nothing: a full disk must not leave half a line that
        the next event would follow (the log would no longer read)."""
        try:
            n = os.write(self._fd, line)
            if n != len(line):
                raise OSError(errno.ENOSPC, f"short write to {self.path} ({n} of {len(line)} bytes)")
        except OSError:
            try:
                os.ftruncate(self._fd, self._size)
            except OSError:
                pass
            raise
        self._size += len(line)

    def close(self) -> None:
        """Close the file (idempotent)."""
        with self._lock:
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None


def read_events(path: str | os.PathLike) -> list[dict]:
    """Events of an ``events.jsonl``; a line cut by a crash (the last one) is skipped."""
    events = []
    with open(path, encoding="utf-8") as f:
        lines = f.read().split("\n")
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            if i < len(lines) - 1 and any(s.strip() for s in lines[i + 1:]):
                raise ValueError(f"{path}: line {i + 1} is not JSON: {line[:80]!r}")
            log.warning("%s: last line cut (crash during write), skipped", path)
    return events
