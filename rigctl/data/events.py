"""A run's event log: ``events.jsonl``, one JSON object per line, flushed per event; and
:class:`EventPoster`, which takes events from the loop's thread without making it wait."""
from __future__ import annotations

import errno
import json
import logging
import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field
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


class EventPoster:
    """Events handed over at the cost of a ``deque.append``; a thread of its own writes them,
    in the order they came, within ``interval_s``.

    The loop's events go this way (:meth:`rigctl.data.run_folder.RunFolder.post_event`): an
    event's JSON and its ``write(2)`` take tens of microseconds, and a write the file system
    holds up (a journal commit) milliseconds, which the loop's thread would spend in a tick.

    Args:
        write: ``write(kind, t_s, detail)``, called on the poster's thread.
        interval_s: how often the thread writes what has come, s.
    """

    def __init__(self, write: Callable[[Any, Optional[float], dict], Any], interval_s: float = 0.02) -> None:
        self._write = write
        self.interval_s = float(interval_s)
        self._q: deque = deque()
        self._stop = threading.Event()
        self._lock = threading.Lock()  # one drain at a time: the thread's, or close's
        self._thread = threading.Thread(target=self._run, name="event-poster", daemon=True)
        self._thread.start()

    def post(self, kind: Any, t_s: Optional[float], detail: dict) -> None:
        """Hand one event over (any thread; never waits)."""
        self._q.append((kind, t_s, detail))

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.drain()

    def drain(self) -> None:
        """Write every event handed over so far (in order)."""
        with self._lock:
            q = self._q
            while q:
                kind, t_s, detail = q.popleft()
                try:
                    self._write(kind, t_s, detail)
                except Exception:  # noqa: BLE001 (one bad event must not lose the others)
                    log.exception("an event could not be written: %s %s", kind, detail)

    def close(self) -> None:
        """Write what is left and stop the thread (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self.drain()


@dataclass
class EventsRead:
    """An ``events.jsonl`` read back line by line and checked.

    ``events``: the good lines, in file order. ``problems``: one sentence per bad line
    (not UTF-8, not JSON, not an event: an object with a finite ``t_s``, a known ``kind``
    and an object ``detail``), each skipped, so one damaged byte loses one event, not the
    log. ``cut``: the last line was cut by a crash (no newline, not JSON; skipped, and not
    a problem of a run that did not close).
    """

    events: list[dict] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    cut: bool = False


_KINDS = frozenset(k.label for k in EventKind)


def _event_problem(e: Any) -> Optional[str]:
    if not isinstance(e, dict):
        return f"is not an event object (a JSON {type(e).__name__})"
    t = e.get("t_s")
    if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t):
        return f"t_s = {t!r} is not a finite number of seconds"
    if e.get("kind") not in _KINDS:
        return f"kind = {e.get('kind')!r} is not an event kind"
    if not isinstance(e.get("detail", {}), dict):
        return "detail is not an object"
    return None


def read_event_log(path: str | os.PathLike) -> EventsRead:
    """The events of an ``events.jsonl``, line by line (see :class:`EventsRead`)."""
    out = EventsRead()
    name = Path(path).name
    with open(path, "rb") as f:
        data = f.read()
    lines = data.split(b"\n")
    for i, raw in enumerate(lines):
        if not raw.strip():
            continue
        last = i == len(lines) - 1  # no newline after it
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            out.problems.append(f"{name} line {i + 1}: not UTF-8 (byte 0x{raw[exc.start]:02x} at {exc.start + 1}); skipped")
            continue
        try:
            e = json.loads(text)
        except json.JSONDecodeError:
            if last:
                out.cut = True
                log.warning("%s: last line cut (crash during write), skipped", path)
            else:
                out.problems.append(f"{name} line {i + 1}: not JSON ({text[:60]!r}); skipped")
            continue
        why = _event_problem(e)
        if why is not None:
            out.problems.append(f"{name} line {i + 1}: {why}; skipped")
            continue
        out.events.append(e)
    return out


def read_events(path: str | os.PathLike) -> list[dict]:
    """Events of an ``events.jsonl``; a line cut by a crash (the last one) is skipped;
    ValueError naming the first bad line of any other kind (:func:`read_event_log` reads
    past them and lists them)."""
    read = read_event_log(path)
    if read.problems:
        raise ValueError(f"{path}: {read.problems[0]}")
    return read.events
