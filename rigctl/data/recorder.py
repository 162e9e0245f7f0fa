"""Crash-safe recording of frames to an Apache Arrow IPC stream.

The loop thread hands every frame (a plain tuple in :data:`rigctl.control.frame.FIELD_NAMES`
order) to :meth:`Recorder.publish`, which only appends to a :class:`collections.deque`:
no lock, no I/O, no allocation beyond the deque node, so it never blocks the loop and
never raises. A background writer thread wakes every ``batch_interval_s``, drains the
hand-off, converts the frames to columns with :func:`rigctl.control.frame.to_columns` and
appends them as one record batch to ``recording.arrow`` (an Arrow IPC *stream*: it has
no footer, so every prefix that ends on a message boundary is a valid recording).

Durability, the crash-loss bound and the bounded hand-off: docs/recording.md ("Batching and
fsync policy"). The format and the per-batch checksums: :mod:`rigctl.data.recording_schema`.
"""
from __future__ import annotations

import atexit
import collections
import logging
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from drivers.recording import RECORDING_NAME
from rigctl.control.frame import EventKind
from rigctl.data.batch_file import BatchFile, ConsumerSpec, make_consumer
from rigctl.data.recording_schema import items_to_columns

log = logging.getLogger(__name__)


EventCallback = Callable[[str, dict], None]


def describe_failure(exc: BaseException, path: os.PathLike | str) -> str:
    """One line for an exception that stopped the recording of ``path``."""
    errno = getattr(exc, "errno", None)
    if errno is not None:
        return f"cannot write {path}: {os.strerror(errno)} (errno {errno})"
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"writing {path} failed: {type(exc).__name__}" + (f": {text}" if text else "")


def check_settings(batch_interval_s: float, max_batch_rows: int, max_pending: int,
                   fsync_interval_s: Optional[float]) -> None:
    """Raise ValueError naming the first recorder setting out of its range."""
    if not (0.0 < batch_interval_s <= 0.1):
        raise ValueError(f"batch_interval_s={batch_interval_s!r}: must be in (0, 0.1] s "
                         "(a batch at least every 100 ms bounds what a crash can lose)")
    for key, value in (("max_batch_rows", max_batch_rows), ("max_pending", max_pending)):
        if value < 1:
            raise ValueError(f"{key}={value!r}: must be >= 1")
    if fsync_interval_s is not None and fsync_interval_s < 0:
        raise ValueError(f"fsync_interval_s={fsync_interval_s!r}: must be >= 0 or None")


def wait_patiently(finished: Callable[[], bool], wait: Callable[[float], Any], timeout_s: float,
                   path: os.PathLike | str) -> None:
    """Wait until ``finished()``, calling ``wait(s)`` a tenth of a second at a time, for at
    most ``timeout_s`` (s). A Ctrl-C meanwhile is logged and the wait goes on: a second
    interrupt while a writer drains must not leave ``path`` without its end-of-stream marker."""
    deadline = time.monotonic() + timeout_s
    while not finished():
        left = deadline - time.monotonic()
        if left <= 0:
            return
        try:
            wait(min(left, 0.1))
        except KeyboardInterrupt:
            log.warning("recorder: interrupt while closing; finishing %s first", path)


@dataclass(frozen=True)
class RecorderStats:
    """Counters of a recorder at one instant.

    ``frames_written``: frames in complete batches on disk. ``dropped``: frames refused by
    :meth:`Recorder.publish` because the hand-off was full or the recorder closed, plus
    malformed frames the writer could not convert. ``t_first_s``/``t_last_s``: ``t_s``
    of the first and last written frame, s (NaN before the first batch).
    """

    frames_written: int
    batches: int
    dropped: int
    pending: int
    bytes_written: int
    fsyncs: int
    t_first_s: float
    t_last_s: float
    clean_close: bool
    error: Optional[str]


class Recorder:
    """Background writer of frames to ``<run_dir>/recording.arrow``.

    Args:
        run_dir: folder of the run (must exist); the recording is created inside it.
        batch_interval_s: time between batches, s. Must be in (0, 0.1] so that a batch
            lands at least every 100 ms.
        max_batch_rows: most frames in one record batch; a larger backlog is written as
            several batches in the same pass (bounds the memory of one conversion).
        fsync_interval_s: least time between two ``os.fsync`` calls, s; 0 fsyncs after
            every batch, ``None`` never (the OS flush alone survives SIGKILL).
        max_pending: most frames held in the hand-off before new ones are dropped.
        on_event: called from the writer thread as ``on_event(kind, detail)`` for
            ``"dropped"`` and ``"fault"``; exceptions it raises are logged and ignored.
        clock: monotonic clock, s (injectable for tests).
        on_batch: called on the writer thread with each batch's structured array
            (:data:`rigctl.control.frame.DTYPE`) after it is written.
        consumer: a batch consumer by name (:data:`rigctl.data.batch_file.ConsumerSpec`),
            made here and fed each batch after it is written, like ``on_batch``; its
            ``result()`` is :meth:`consumer_result` after :meth:`close`.
        on_failure: called once, on the thread that found it, with the exception
            that stopped the writer (a full disk, a read-only folder, any error of
            the writer thread): the owner stops the rig, since nothing is recorded
            from then on. Exceptions it raises are logged and ignored.
        start: start the writer thread now. With ``start=False`` the owner drives the
            writer by calling :meth:`pump` (deterministic, virtual-time tests).

    The recorder is a context manager; :meth:`close` is idempotent and is also
    registered with :mod:`atexit`.
    """

    def __init__(
        self,
        run_dir: str | os.PathLike,
        batch_interval_s: float = 0.05,
        max_batch_rows: int = 8192,
        *,
        fsync_interval_s: Optional[float] = 0.0,
        max_pending: int = 131_072,
        on_event: Optional[EventCallback] = None,
        clock: Callable[[], float] = time.monotonic,
        start: bool = True,
        on_batch: Optional[Callable[[np.ndarray], None]] = None,
        on_failure: Optional[Callable[[BaseException], None]] = None,
        consumer: Optional[ConsumerSpec] = None,
    ) -> None:
        check_settings(batch_interval_s, max_batch_rows, max_pending, fsync_interval_s)
        run_dir = Path(run_dir)
        if not run_dir.is_dir():
            raise FileNotFoundError(f"run folder {run_dir} does not exist")

        self.path = run_dir / RECORDING_NAME
        self.batch_interval_s = float(batch_interval_s)
        self.max_batch_rows = int(max_batch_rows)
        self.fsync_interval_s = fsync_interval_s
        self.max_pending = int(max_pending)
        self._on_event = on_event
        self._on_batch = on_batch
        self._on_failure = on_failure
        self._clock = clock

        # The hand-off: frame tuples and blocks of frames. deque.append and popleft are
        # atomic under the GIL, so the loop thread and the writer need no lock between
        # them; the rows in it are counted by two counters, each written by one side.
        self._queue: collections.deque = collections.deque()
        self._rows_in = 0            # incremented by the producer only
        self._rows_out = 0           # incremented by the writer only
        # Read by publish(); set to 0 at close so late frames are counted, not kept.
        self._limit = self.max_pending
        self._dropped = 0            # incremented by the producer only
        self._rejected = 0           # malformed frames, incremented by the writer only
        self._dropped_reported = 0
        self._last_drop_report_s = -float("inf")

        self._consumer = make_consumer(consumer)
        self._out = BatchFile.create(self.path, fsync_interval_s)
        self._consumer_result: dict[str, Any] = {}
        # Batch cuts follow a fixed schedule (not "interval after the last cut") so
        # that late wake-ups do not accumulate into fewer, longer batches.
        self._next_cut_s = clock() + self.batch_interval_s
        self._error: Optional[BaseException] = None
        # End of the writer's last pass, on the recorder's clock: a writer blocked in a
        # write (a stalled disk) shows as a pass that does not end.
        self._last_pass_s = clock()
        self._writing_since: Optional[float] = None   # start of the write in progress

        self._close_lock = threading.RLock()
        self._closing = False
        self._closed = False
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        atexit.register(self.close)
        if start:
            # Daemon, because interpreter shutdown joins non-daemon threads *before*
            # atexit handlers run: a forgotten close() would hang the exit. The atexit
            # hook above still drains and closes the stream cleanly.
            self._thread = threading.Thread(
                target=self._run, name=f"recorder:{run_dir.name}", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ loop thread
    def publish(self, frame: tuple) -> None:
        """Hand one frame to the writer. O(1), never blocks, never raises.

        When the hand-off already holds ``max_pending`` frames (or the recorder is
        closed) the frame is dropped and counted in :attr:`dropped`. Call from one
        producer thread (the drop counter is not atomic across producers).
        """
        if self._rows_in - self._rows_out < self._limit:
            self._queue.append(frame)
            self._rows_in += 1
        else:
            self._dropped += 1

    def publish_block(self, block: np.ndarray) -> None:
        """Hand a block of frames to the writer: a float array, one row per frame in
        FIELD_NAMES order (integer fields as floats); the recorder keeps it as given, so
        pass a copy. O(1), never blocks; a block that does not fit the hand-off is dropped
        whole and counted."""
        n = len(block)
        if self._rows_in - self._rows_out + n <= self._limit:
            self._queue.append(block)
            self._rows_in += n
        else:
            self._dropped += n

    def publish_block_waiting(self, block: np.ndarray, timeout_s: float = 60.0) -> None:
        """:meth:`publish_block` for a producer with no deadline (the virtual clock): wait
        until the hand-off has room for the block, so a loop that runs faster than the
        disk takes loses nothing. Without a writer thread (``start=False``) the wait
        writes the pending batches itself. Gives up (and drops, counted) only when the
        writer has stopped or made no room for ``timeout_s`` s."""
        n = len(block)
        give_up = self._clock() + timeout_s
        while (self._rows_in - self._rows_out + n > self._limit and n <= self._limit
               and self._error is None and not self._closing and self._clock() < give_up):
            if self._thread is None:
                if not self.pump(force=True):
                    break
            else:
                time.sleep(self.batch_interval_s / 10)
        self.publish_block(block)

    def wait_ready(self, timeout_s: float = 30.0) -> bool:
        """True: a writer thread is ready from its start (the writer process's counterpart
        waits for its process)."""
        return self._error is None

    # ---------------------------------------------------------------- writer side
    @property
    def dropped(self) -> int:
        """Frames dropped so far (hand-off full, recorder closed, or malformed)."""
        return self._dropped + self._rejected

    @property
    def pending(self) -> int:
        """Frames in the hand-off, not yet written."""
        return self._rows_in - self._rows_out

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has finished."""
        return self._closed

    @property
    def error(self) -> Optional[BaseException]:
        """The exception that stopped the writer, if any."""
        return self._error

    def health(self, stall_s: float = 2.0) -> Optional[str]:
        """None while the recording keeps up; else why it does not, in one line.

        Failing: the writer stopped on an error, its thread is gone, a write has not
        returned for ``stall_s`` (s, on the recorder's clock: a stalled disk), or frames
        have waited that long past the batch interval with no writer pass.
        """
        if self._error is not None:
            return describe_failure(self._error, self.path)
        if self._closing or self._closed:
            return None
        t = self._thread
        if t is not None and not t.is_alive():
            return f"the writer thread of {self.path} stopped"
        now = self._clock()
        busy = self._writing_since
        if busy is not None and now - busy > stall_s:
            return f"a write to {self.path} has not returned for {now - busy:.1f} s (a stalled disk?)"
        idle = now - self._last_pass_s
        if t is not None and self.pending and idle > stall_s + self.batch_interval_s:
            return f"the writer of {self.path} has finished no pass for {idle:.1f} s ({self.pending} frames waiting)"
        return None

    def stats(self) -> RecorderStats:
        """Snapshot of the counters."""
        out = self._out
        return RecorderStats(
            frames_written=out.frames_written,
            batches=out.batches,
            dropped=self.dropped,
            pending=self.pending,
            bytes_written=out.bytes_written,
            fsyncs=out.fsyncs,
            t_first_s=out.t_first_s,
            t_last_s=out.t_last_s,
            clean_close=out.clean_close,
            error=None if self._error is None else repr(self._error),
        )

    def consumer_result(self) -> dict[str, Any]:
        """The batch consumer's ``result()`` once the recorder is closed ({} before, or
        without a consumer, or when it failed)."""
        return dict(self._consumer_result)

    def pump(self, now_s: Optional[float] = None, *, force: bool = False) -> int:
        """Write the pending frames as batches if a batch is due; return batches written.

        A batch is due at each multiple of ``batch_interval_s`` after the start (``now_s``
        on the recorder's clock, s; a writer late by more than one interval restarts the
        schedule from ``now_s``), when the hand-off holds ``max_batch_rows`` frames, or
        when ``force`` is true. The writer thread calls this; with ``start=False`` the
        owner calls it (e.g. once per virtual tick) and gets the same batching policy.
        """
        if now_s is None:
            now_s = self._clock()
        q = self._queue
        # The tolerance absorbs float rounding of virtual clocks (i / rate).
        due = force or now_s >= self._next_cut_s - 1e-9
        if not due and self.pending < self.max_batch_rows:
            return 0
        if due:
            self._next_cut_s += self.batch_interval_s
            if self._next_cut_s <= now_s:
                self._next_cut_s = now_s + self.batch_interval_s
        # Snapshot the rows so a fast producer cannot keep this pass going forever.
        n = self.pending
        written = 0
        if n:
            self._writing_since = now_s
        while n > 0 and q:
            items, rows = [], 0
            while q and rows < self.max_batch_rows and rows < n:
                item = q.popleft()
                items.append(item)
                rows += 1 if isinstance(item, tuple) else len(item)
            self._rows_out += rows
            n -= rows
            if self._write_items(items, now_s):
                written += 1
        self._report_drops(now_s, final=force)
        self._writing_since = None
        self._last_pass_s = self._clock()
        return written

    def _write_items(self, items: list, now_s: float) -> bool:
        cols, bad, error = items_to_columns(items)
        if bad:
            self._rejected += bad
            self._emit(EventKind.FAULT, {"source": "recorder", "rejected_frames": bad,
                                         "error": f"malformed frame: {error}"})
            log.error("recorder: %d malformed frame(s) rejected: %s", bad, error)
        return cols is not None and self._write_frames(cols, now_s)

    def _write_frames(self, cols: np.ndarray, now_s: float) -> bool:
        self._out.write(cols, now_s)
        # Off the loop thread: consumers such as run statistics see every batch once it
        # is safely on disk; their failure must not stop the recording.
        for name in ("_on_batch", "_consumer"):
            target = getattr(self, name)
            if target is None:
                continue
            try:
                target(cols) if name == "_on_batch" else target.add(cols)
            except Exception as exc:  # noqa: BLE001
                setattr(self, name, None)
                self._emit(EventKind.FAULT, {"source": "recorder", "error": f"batch consumer failed: {exc}"})
        return True

    def _report_drops(self, now_s: float, final: bool) -> None:
        # Only hand-off drops: malformed frames were reported as a fault already.
        total = self._dropped
        new = total - self._dropped_reported
        if new <= 0:
            return
        if not final and now_s - self._last_drop_report_s < 1.0:
            return
        self._dropped_reported = total
        self._last_drop_report_s = now_s
        log.warning("recorder: %d frame(s) dropped (%d in total): writer behind", new, total)
        self._emit(EventKind.DROPPED, {"new": new, "total": total,
                                       "max_pending": self.max_pending})

    def _emit(self, kind: EventKind, detail: dict) -> None:
        if self._on_event is None:
            return
        try:
            self._on_event(kind.label, detail)
        except Exception:  # the recorder must outlive a faulty observer
            log.exception("recorder: on_event callback failed")

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                wait = self._next_cut_s - self._clock()
                if wait > 0:
                    self._stop.wait(wait)
                if self._stop.is_set():
                    break
                self.pump(self._clock())
            self._finish()
        except BaseException as exc:  # keep the error for close() and the summary
            self._fail(exc)

    def _finish(self) -> None:
        """Drain everything, write the end-of-stream marker, close the file."""
        self.pump(self._clock(), force=True)
        self._out.finish()
        self._take_consumer_result()

    def _take_consumer_result(self) -> None:
        if self._consumer is not None:
            try:
                self._consumer_result = dict(self._consumer.result())
            except Exception as exc:  # noqa: BLE001  (the recording itself is fine)
                log.exception("recorder: batch consumer's result failed")
                self._emit(EventKind.FAULT, {"source": "recorder", "error": f"batch consumer failed: {exc}"})

    def _fail(self, exc: BaseException) -> None:
        first = self._error is None
        self._error = exc
        self._limit = 0  # nothing will drain the hand-off any more: count, do not keep
        log.error("recorder: writer stopped: %r", exc)
        if first and self._on_failure is not None:
            try:
                self._on_failure(exc)
            except Exception:  # the owner's reaction must not hide the failure itself
                log.exception("recorder: on_failure callback failed")
        self._emit(EventKind.FAULT, {"source": "recorder", "error": repr(exc)})
        self._out.close_quietly()
        self._take_consumer_result()  # the figures of what was written

    # ----------------------------------------------------------------- shutdown
    def close(self, timeout_s: float = 10.0) -> RecorderStats:
        """Drain every pending frame, write the end-of-stream marker and close the file.

        Idempotent and safe from ``finally``, :mod:`atexit` and signal handlers (a
        re-entrant call while a close is running returns at once). Never raises:
        a writer failure is logged and reported in :attr:`RecorderStats.error`, with
        ``clean_close`` false. ``timeout_s`` bounds the wait for the writer thread, s.
        """
        with self._close_lock:
            if self._closed or self._closing:
                return self.stats()
            self._closing = True
            self._limit = 0  # frames published from now on are counted as dropped
            try:
                t = self._thread
                if t is threading.current_thread():
                    # Called from on_event on the writer itself: it finishes after
                    # the current pass; joining here would deadlock.
                    self._stop.set()
                elif t is not None:
                    self._stop.set()
                    wait_patiently(lambda: not t.is_alive(), t.join, timeout_s, self.path)
                    if t.is_alive():
                        self._error = TimeoutError(
                            f"recorder writer did not finish within {timeout_s} s")
                        log.error("recorder: %s; %s may lack its end-of-stream marker",
                                  self._error, self.path)
                elif self._error is None and not self._out.clean_close:
                    self._finish()
            except BaseException as exc:
                self._fail(exc)
            finally:
                self._closed = True
                atexit.unregister(self.close)
            return self.stats()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        s = self.stats()
        return (f"Recorder({str(self.path)!r}, written={s.frames_written}, "
                f"batches={s.batches}, dropped={s.dropped}, pending={s.pending})")
