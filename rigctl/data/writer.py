"""Making a run folder and recording into it (:func:`create_run`, :class:`RunFolder`).

Folder names start with the UTC creation time to the millisecond, so they sort in time
order; a random 6-hex-digit id makes them collision-safe (the folder is created with an
exclusive ``mkdir`` and a new id is drawn if it exists).
"""
from __future__ import annotations

import datetime as _dt
import logging
import math
import os
import re
import secrets
import threading
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

from rigctl.control.frame import EventKind
from rigctl.data.config_toml import dumps_toml
from rigctl.data.events import EVENTS_NAME, EventLog
from rigctl.data.files import iso_utc, utc_now, write_json_atomic
from rigctl.data.recorder import Recorder
from rigctl.data.runs import CONFIG_NAME, SUMMARY_KEYS, SUMMARY_NAME

log = logging.getLogger(__name__)


def _slug(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-.")
    if not s:
        raise ValueError(f"run name {name!r} has no usable characters "
                         "(letters, digits, _ . -)")
    return s[:64]


def _folder_name(now: _dt.datetime, name: Optional[str]) -> str:
    stamp = now.strftime("%Y%m%dT%H%M%S.") + f"{now.microsecond // 1000:03d}Z"
    base = f"{stamp}_{secrets.token_hex(3)}"
    return f"{base}_{_slug(name)}" if name else base


class RunFolder:
    """A run being recorded. Made by :func:`create_run`; use as a context manager.

    ``publish(frame)`` hands a frame to the recorder (never blocks); ``event(kind,
    t_s=None, **detail)`` appends to the event log; ``summary`` is a dict the caller
    fills with its figures (e.g. ``gap_mean_m``) before :meth:`close` writes it.
    Leaving the ``with`` block by an exception (Ctrl-C included) logs a ``fault`` (or
    an interrupted ``stop``) event and still closes the recording cleanly.
    """

    def __init__(self, path: Path, config: Mapping[str, Any], recorder: Recorder,
                 events: EventLog, start_utc: _dt.datetime, clock: Callable[[], float]):
        self.path = path
        self.name = path.name
        self.config = config
        self.recorder = recorder
        self.events = events
        self.summary: dict[str, Any] = {}
        #: Called at close, after the recording is drained, to add summary figures
        #: computed from the frames (e.g. :class:`rigctl.data.stats.RunStats`).
        self.summary_sources: list[Callable[[], Mapping[str, Any]]] = []
        self.start_utc = start_utc
        self._clock = clock
        self._t0 = clock()
        self._closed = False
        self._close_lock = threading.RLock()
        # Bound once: the loop calls these every tick or batch.
        self.publish: Callable[[tuple], None] = recorder.publish
        self.publish_block: Callable[[Any], None] = recorder.publish_block

    def event(self, kind: EventKind | str, t_s: Optional[float] = None, **detail: Any) -> dict:
        """Log one event (see :class:`EventLog`); ``t_s`` is rig time, s."""
        return self.events.log(kind, t_s, **detail)

    def _recorder_event(self, kind: str, detail: dict) -> None:
        try:
            self.events.log(kind, None, **detail)
        except ValueError:  # log already closed at the very end of close()
            pass

    def close(self, summary: Optional[Mapping[str, Any]] = None, *,
              t_s: Optional[float] = None, exit: str = "ok") -> dict:
        """Stop: log ``stop``, close the recording, write ``summary.json``; return it.

        ``summary`` is merged into :attr:`summary`. ``exit`` says how the run ended
        (``"ok"``, ``"interrupted"``, ``"error: ..."``). Idempotent; never raises for a
        recorder failure (it shows as ``clean_close: false`` and ``recorder_error``).
        """
        with self._close_lock:
            if self._closed:
                return dict(self.summary)
            self._closed = True
            if summary:
                self.summary.update(summary)
            stats = self.recorder.close()
            for source in self.summary_sources:
                try:
                    self.summary.update(source())
                except Exception:
                    log.exception("run %s: a summary source failed", self.path)
            stop_utc = utc_now()
            try:
                self.events.log(EventKind.STOP, t_s, exit=exit, frames=stats.frames_written,
                                dropped=stats.dropped)
            except Exception:
                log.exception("run %s: could not log the stop event", self.path)
            clash = [k for k in SUMMARY_KEYS if k in self.summary]
            if clash:
                log.warning("run %s: summary keys %s are the run's own; caller values "
                            "replaced", self.path, clash)
            span = (stats.t_last_s - stats.t_first_s) if stats.frames_written else 0.0
            self.summary.update({
                "frames": stats.frames_written,
                "batches": stats.batches,
                "duration_s": span,
                "wall_duration_s": self._clock() - self._t0,
                "t_first_s": None if math.isnan(stats.t_first_s) else stats.t_first_s,
                "t_last_s": None if math.isnan(stats.t_last_s) else stats.t_last_s,
                "dropped_frames": stats.dropped,
                "clean_close": bool(stats.clean_close),
                "start_utc": iso_utc(self.start_utc),
                "stop_utc": iso_utc(stop_utc),
                "exit": exit,
                "recorder_error": stats.error,
            })
            try:
                write_json_atomic(self.path / SUMMARY_NAME, self.summary)
            except Exception:
                log.exception("run %s: could not write %s", self.path, SUMMARY_NAME)
            self.events.close()
            return dict(self.summary)

    def __enter__(self) -> "RunFolder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close(exit="interrupted")
        else:
            try:
                self.event(EventKind.FAULT, None, source="exception", error=repr(exc))
            except Exception:
                pass
            self.close(exit=f"error: {exc_type.__name__}: {exc}")

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"


def create_run(
    root: str | os.PathLike = "runs",
    name: Optional[str] = None,
    config: Optional[Mapping[str, Any]] = None,
    *,
    batch_interval_s: float = 0.05,
    max_batch_rows: int = 8192,
    fsync_interval_s: Optional[float] = 0.0,
    max_pending: int = 131_072,
    start_detail: Optional[Mapping[str, Any]] = None,
    clock: Callable[[], float] = time.monotonic,
    on_batch: Optional[Callable[[Any], None]] = None,
) -> RunFolder:
    """Create a run folder under ``root`` and start recording into it.

    Writes ``config.toml`` from ``config`` (the exact configuration used; a nested
    dict, see :func:`dumps_toml`), opens ``events.jsonl`` with a ``start`` event
    (``start_detail`` as its detail) and starts a :class:`~rigctl.data.recorder.Recorder`
    (``batch_interval_s`` s, ``fsync_interval_s`` s, ``max_batch_rows`` and
    ``max_pending`` frames; see there). ``name`` is appended to the folder name.
    """
    config = dict(config) if config is not None else {}
    text = dumps_toml(config)                     # fail before creating anything
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        now = utc_now()
        path = root / _folder_name(now, name)
        try:
            path.mkdir()                          # exclusive: the collision check
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(f"could not make a unique run folder under {root}")
    with open(path / CONFIG_NAME, "w", encoding="utf-8") as f:
        f.write(f"# configuration of run {path.name}\n")
        f.write(text)
    events = EventLog(path / EVENTS_NAME, clock=clock)
    events.log(EventKind.START, 0.0, run=path.name, **dict(start_detail or {}))
    holder: dict[str, RunFolder] = {}

    def on_event(kind: str, detail: dict) -> None:
        if "run" in holder:
            holder["run"]._recorder_event(kind, detail)

    try:
        recorder = Recorder(path, batch_interval_s, max_batch_rows,
                            fsync_interval_s=fsync_interval_s, max_pending=max_pending,
                            on_event=on_event, clock=clock, on_batch=on_batch)
    except BaseException:
        events.close()
        raise
    run = RunFolder(path, config, recorder, events, now, clock)
    holder["run"] = run
    return run
