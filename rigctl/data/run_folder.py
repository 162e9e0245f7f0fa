"""Making a run folder and recording into it (:func:`create_run`, :class:`RunFolder`).

Folder names start with the UTC creation time to the millisecond, so they sort in time
order; a random 6-hex-digit id makes them collision-safe (the folder is created with an
exclusive ``mkdir`` and a new id is drawn if it exists).

A run that cannot record says so: the recorder's failure (a full disk, a read-only
folder, the writer thread stopped or stalled) and an event that cannot be written make
the run *failed*; :meth:`RunFolder.add_failure_callback` lets the owner stop the rig.
So that even a full disk gets its ``stop`` event and ``summary.json``, the folder holds
a reserve file from its creation, deleted just before they are written.
"""
from __future__ import annotations

import datetime as _dt
import logging
import math
import os
import re
import secrets
import shutil
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional

from drivers.errors import RigctlError
from rigctl.control.frame import EventKind
from rigctl.data.config_toml import dumps_toml
from rigctl.data.events import EVENTS_NAME, EventLog, EventPoster
from drivers.recording import RECORDING_NAME
from rigctl.data.files import iso_utc, utc_now, write_json_atomic
from rigctl.data.outcome import ERROR, EXIT_STATUS, INTERRUPTED, ending, exit_text
from rigctl.data import frame_ring
from rigctl.data.batch_file import ConsumerSpec
from rigctl.data.recorder import Recorder, describe_failure
from rigctl.data.recorder_process import ProcessRecorder
from rigctl.data.runs import CONFIG_NAME, SUMMARY_KEYS, SUMMARY_NAME

log = logging.getLogger(__name__)

#: Space held from a run's creation for its last event and summary.json, freed at close.
RESERVE_NAME = "close.reserve"
RESERVE_BYTES = 64 * 1024
#: Where a recording's writer runs (create_run's ``writer``).
WRITERS = ("thread", "process")


def choose_writer(setting: str, clock: str) -> str:
    """The writer (:data:`WRITERS`) for ``recording.writer = setting`` on a ``clock`` loop:
    ``auto`` takes the process on the real clock where it can run
    (:func:`rigctl.data.frame_ring.supported`), else the thread. Raises ValueError for a
    setting this machine cannot honour."""
    if setting == "auto":
        return "process" if clock == "real" and frame_ring.supported() else "thread"
    if setting not in WRITERS:
        raise ValueError(f"recording.writer = {setting!r}; allowed: auto, {', '.join(WRITERS)}")
    if setting == "process" and not frame_ring.supported():
        raise ValueError("recording.writer = \"process\" needs Linux on x86-64 (shared-memory frame ring); "
                         "allowed here: auto, thread")
    return setting


class RunFolderError(RigctlError, OSError):
    """A run folder cannot be made or started (read-only or full file system, a file
    where the root folder should be); the message names the path and the reason."""

    exit_status = 2


def run_name_slug(name: str) -> str:
    """The part of a run folder's name a run name gives: its letters, digits, ``_ . -``
    (others become ``-``), at most 64; ValueError when nothing is left."""
    s = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-.")
    if not s:
        raise ValueError(f"run name {name!r} has no usable characters "
                         "(allowed: letters, digits, _ . -)")
    return s[:64]


_slug = run_name_slug


def _folder_name(now: _dt.datetime, name: Optional[str]) -> str:
    stamp = now.strftime("%Y%m%dT%H%M%S.") + f"{now.microsecond // 1000:03d}Z"
    base = f"{stamp}_{secrets.token_hex(3)}"
    return f"{base}_{_slug(name)}" if name else base


class RunFolder:
    """A run being recorded. Made by :func:`create_run`; use as a context manager.

    ``publish(frame)`` hands a frame to the recorder (never blocks; ``publish_block`` a
    block of frames, ``publish_block_waiting`` one that waits for room); ``event(kind,
    t_s=None, **detail)`` appends to the event log (``post_event`` hands it to a thread
    that does, for the loop's thread); ``summary`` is a dict the caller
    fills with its figures (e.g. ``gap_mean_m``) before :meth:`close` writes it.
    Leaving the ``with`` block by an exception (Ctrl-C included) logs a ``fault`` (or
    an interrupted ``stop``) event and still closes the recording cleanly.
    """

    def __init__(self, path: Path, config: Mapping[str, Any], recorder: Recorder | ProcessRecorder,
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
        #: Why the run cannot record (None while it can): see :meth:`recording_failed`.
        self.failure: Optional[str] = None
        self._failure_callbacks: list[Callable[[str], None]] = []
        self._failure_lock = threading.Lock()
        self._poster = EventPoster(lambda kind, t_s, detail: self.event(kind, t_s, **detail))
        # Bound once: the loop calls these every tick or batch.
        self.publish: Callable[[tuple], None] = recorder.publish
        self.publish_block: Callable[[Any], None] = recorder.publish_block
        self.publish_block_waiting: Callable[[Any], None] = recorder.publish_block_waiting

    # ------------------------------------------------------------------ failure
    def add_failure_callback(self, callback: Callable[[str], None]) -> None:
        """Call ``callback(reason)`` once when the run cannot record any more (at once if
        it already cannot), from the thread that found out: keep it quick (e.g. request
        a trip and a stop of the loop)."""
        with self._failure_lock:
            self._failure_callbacks.append(callback)
            failed = self.failure
        if failed is not None:
            self._call(callback, failed)

    def recording_failed(self, reason: str) -> None:
        """Mark the run as one that cannot record (the first reason is kept) and call the
        failure callbacks. Safe from any thread."""
        with self._failure_lock:
            if self.failure is not None:
                return
            self.failure = reason
            callbacks = list(self._failure_callbacks)
        log.info("run %s: recording failed: %s", self.path, reason)
        for cb in callbacks:
            self._call(cb, reason)

    @staticmethod
    def _call(callback: Callable[[str], None], reason: str) -> None:
        try:
            callback(reason)
        except Exception:  # the failure must stay reported even if a reaction fails
            log.exception("a recording-failure callback failed")

    def health(self, stall_s: float = 2.0) -> Optional[str]:
        """None while the run records; else why it cannot (also a writer that has finished
        no write for ``stall_s`` s while frames wait), which fails the run."""
        if self.failure is None:
            reason = self.recorder.health(stall_s)
            if reason is not None:
                self.recording_failed(reason)
        return self.failure

    # ------------------------------------------------------------------- events
    def event(self, kind: EventKind | str, t_s: Optional[float] = None, **detail: Any) -> dict:
        """Log one event (see :class:`EventLog`); ``t_s`` is rig time, s.

        An event that cannot be written (a full disk) fails the run instead of raising
        into the caller (the loop): the failure callbacks stop the rig.
        """
        try:
            return self.events.log(kind, t_s, **detail)
        except OSError as exc:
            self.recording_failed(describe_failure(exc, self.events.path))
            return {}

    def post_event(self, kind: EventKind | str, t_s: Optional[float], detail: dict) -> None:
        """Log one event soon, from a thread of the run's own (:class:`EventPoster`): the
        caller, the loop's thread, does not wait for its JSON nor its write. The events
        posted are written in order, and all of them before the run's ``stop``."""
        self._poster.post(kind, t_s, detail)

    def _recorder_event(self, kind: str, detail: dict) -> None:
        try:
            self.events.log(kind, None, **detail)
        except ValueError:  # log already closed at the very end of close()
            pass
        except OSError as exc:
            self.recording_failed(describe_failure(exc, self.events.path))

    def _free_reserve(self) -> None:
        try:
            (self.path / RESERVE_NAME).unlink()
        except FileNotFoundError:
            pass
        except OSError:
            log.exception("run %s: could not free %s", self.path, RESERVE_NAME)

    def close(self, summary: Optional[Mapping[str, Any]] = None, *,
              t_s: Optional[float] = None, exit: str = "ok") -> dict:
        """Stop: log ``stop``, close the recording, write ``summary.json``; return it.

        ``summary`` is merged into :attr:`summary`. ``exit`` says how the caller's part
        ended (``"ok"``, ``"interrupted"``, ``"error: <type>: <message>"``); with the
        recording's own state and the caller's ``safety`` figure (``"tripped"``) it gives
        ``ended`` and ``exit_status`` (:mod:`rigctl.data.outcome`). Idempotent; never
        raises for a recorder failure (it shows as ``ended: recording failed``,
        ``clean_close: false`` and ``recording_failure``).
        """
        with self._close_lock:
            if self._closed:
                return dict(self.summary)
            self._closed = True
            self._poster.close()  # the events posted so far, before everything the close logs
            if summary:
                self.summary.update(summary)
            stats = self.recorder.close()
            if stats.error is not None and self.failure is None:
                self.recording_failed(self.recorder.health() or stats.error)
            for source in self.summary_sources:
                try:
                    self.summary.update(source())
                except Exception:
                    log.exception("run %s: a summary source failed", self.path)
            self.summary.setdefault("safety", None)
            self.summary.setdefault("trip_cause", None)
            is_error = exit.startswith(ERROR)
            ended = ending(recording_failed=self.failure is not None, error=is_error,
                           tripped=self.summary.get("safety") == "tripped", interrupted=exit == INTERRUPTED)
            exit_str = exit_text(ended, exit.partition(": ")[2] if is_error else None)
            # The space held since creation: the stop event and the summary fit on a full disk.
            self._free_reserve()
            stop_utc = utc_now()
            if t_s is None and stats.frames_written and not math.isnan(stats.t_last_s):
                t_s = stats.t_last_s  # rig time, as every other event: the last frame's
            try:
                self.events.log(EventKind.STOP, t_s, exit=exit_str, ended=ended, frames=stats.frames_written,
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
                "exit": exit_str,
                "ended": ended,
                "exit_status": EXIT_STATUS[ended],
                "recording_failure": self.failure,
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
    consumer: Optional[ConsumerSpec] = None,
    writer: str = "thread",
    writer_cpus: Optional[Iterable[int]] = None,
) -> RunFolder:
    """Create a run folder under ``root`` and start recording into it.

    Writes ``config.toml`` from ``config`` (the exact configuration used; a nested
    dict, see :func:`dumps_toml`), opens ``events.jsonl`` with a ``start`` event
    (``start_detail`` as its detail) and starts a :class:`~rigctl.data.recorder.Recorder`
    (``batch_interval_s`` s, ``fsync_interval_s`` s, ``max_batch_rows`` and
    ``max_pending`` frames; see there). ``name`` is appended to the folder name.

    ``writer``: ``"thread"`` (a writer thread in this process) or ``"process"`` (a writer
    process fed through shared memory, :class:`~rigctl.data.recorder_process.ProcessRecorder`:
    what a real-clock loop wants, as the writing then takes none of its GIL). ``consumer``
    names a batch consumer (:data:`~rigctl.data.batch_file.ConsumerSpec`, e.g. the run
    statistics) run on the writer's side; its result joins the summary at close.
    ``writer_cpus``: the CPUs a writer process may use (None: this process's).
    """
    if writer not in WRITERS:
        raise ValueError(f"writer={writer!r}; allowed: {', '.join(WRITERS)}")
    config = dict(config) if config is not None else {}
    text = dumps_toml(config)                     # fail before creating anything
    root = Path(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunFolderError(f"cannot make run folders under {str(root)!r}: "
                             f"{exc.strerror or exc}") from None
    for _ in range(100):
        now = utc_now()
        path = root / _folder_name(now, name)
        try:
            path.mkdir()                          # exclusive: the collision check
            break
        except FileExistsError:
            continue
        except OSError as exc:
            raise RunFolderError(f"cannot make a run folder under {str(root)!r}: "
                                 f"{exc.strerror or exc}") from None
    else:
        raise RunFolderError(f"could not make a unique run folder under {root}")
    holder: dict[str, RunFolder] = {}

    def on_event(kind: str, detail: dict) -> None:
        if "run" in holder:
            holder["run"]._recorder_event(kind, detail)

    def on_failure(exc: BaseException) -> None:
        if "run" in holder:
            holder["run"].recording_failed(describe_failure(exc, path / RECORDING_NAME))

    events: Optional[EventLog] = None
    try:
        with open(path / CONFIG_NAME, "w", encoding="utf-8") as f:
            f.write(f"# configuration of run {path.name}\n")
            f.write(text)
        with open(path / RESERVE_NAME, "wb") as f:
            f.write(bytes(RESERVE_BYTES))
            f.flush()
            os.fsync(f.fileno())
        events = EventLog(path / EVENTS_NAME, clock=clock)
        events.log(EventKind.START, 0.0, run=path.name, **dict(start_detail or {}))
        if writer == "process":
            recorder: Recorder | ProcessRecorder = ProcessRecorder(
                path, batch_interval_s, max_batch_rows, fsync_interval_s=fsync_interval_s, max_pending=max_pending,
                on_event=on_event, on_batch=on_batch, on_failure=on_failure, consumer=consumer,
                writer_cpus=writer_cpus)
        else:
            recorder = Recorder(path, batch_interval_s, max_batch_rows,
                                fsync_interval_s=fsync_interval_s, max_pending=max_pending, on_event=on_event,
                                clock=clock, on_batch=on_batch, on_failure=on_failure, consumer=consumer)
    except BaseException as exc:
        # Nothing was recorded: leave no half-made folder behind.
        if events is not None:
            events.close()
        shutil.rmtree(path, ignore_errors=True)
        if isinstance(exc, OSError):
            raise RunFolderError(f"cannot start a run folder under {str(root)!r}: "
                                 f"{exc.strerror or exc}") from None
        raise
    run = RunFolder(path, config, recorder, events, now, clock)
    if consumer is not None:
        run.summary_sources.append(recorder.consumer_result)
    holder["run"] = run
    return run
