"""A run's event log: ``events.jsonl``, one JSON object per line, flushed per event."""
from __future__ import annotations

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
        # Line buffering is not enough across threads; flush explicitly under the lock.
        self._file = open(self.path, "a", encoding="utf-8")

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
        line = json.dumps(record, default=json_default) + "\n"
        with self._lock:
            if self._file.closed:
                raise ValueError(f"event log {self.path} is closed")
            self._file.write(line)
            self._file.flush()
        return record

    def close(self) -> None:
        """Close the file (idempotent)."""
        with self._lock:
            if not self._file.closed:
                self._file.close()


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
