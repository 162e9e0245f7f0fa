"""The recorder with its writer in a process of its own, fed through shared memory.

On the real clock the loop keeps deadlines of 200 us (5 kHz). A writer *thread* in the
loop's process turns frames into Arrow batches, checksums them and feeds the run
statistics while holding the GIL, and the loop, which needs the GIL back at each
deadline, waits for it: at 5 kHz that made 0.5 % of the deadlines late
(docs/benchmarks.md). :class:`ProcessRecorder` has :class:`rigctl.data.recorder.Recorder`'s
interface, but the loop only copies each block of frames into a ring in shared memory
(:mod:`rigctl.data.frame_ring`); the writing is done by :mod:`rigctl.data.recorder_child`,
another interpreter with its own GIL.

What stays the same as with the thread: the file and its per-batch checksums
(:class:`rigctl.data.batch_file.BatchFile`), the batch schedule, the hand-off's bound
(``max_pending`` frames; more are dropped, counted and reported as events), the failure
callback (a full disk, a failed or vanished writer), the health check (a stalled write, a
writer that makes no pass) and the statistics at close. What is better: if the loop's
process is killed, the writer still writes every frame already handed over, so a SIGKILL
loses only the loop's last unflushed block (10 ms of frames) instead of up to a batch
interval; the file then has no end-of-stream marker, as the session did not end it.
"""
from __future__ import annotations

import atexit
import collections
import json
import logging
import os
import subprocess
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Optional

import numpy as np

from drivers.recording import RECORDING_NAME
from drivers.processes import child_env, module_command
from rigctl.control.frame import FIELD_NAMES, EventKind
from rigctl.data import frame_ring as R
from rigctl.data.batch_file import ConsumerSpec
from rigctl.data.recorder import EventCallback, RecorderStats, check_settings, describe_failure, wait_patiently
from rigctl.data.recording_schema import block_to_columns

log = logging.getLogger(__name__)
_N_FIELDS = len(FIELD_NAMES)


def exception_from(detail: dict[str, Any]) -> BaseException:
    """The writer process's error as an exception of this one (an OSError keeps its errno)."""
    if detail.get("errno") is not None:
        return OSError(detail["errno"], detail.get("strerror") or detail.get("text", ""), detail.get("filename"))
    return RuntimeError(f"{detail.get('type', 'Error')}: {detail.get('text', '')}")


class ProcessRecorder:
    """:class:`~rigctl.data.recorder.Recorder` (same arguments and methods) with its
    writer in a child process; Linux on x86-64 only (:func:`rigctl.data.frame_ring.supported`).

    ``on_batch`` runs in this process, on a thread of its own fed with the blocks the loop
    publishes (the live view): it costs this process's GIL, as with the writer thread.
    ``start_timeout_s``: how long the writer process may take to start before the health
    check fails the recording, s. ``writer_cpus``: CPUs the writer process may run on
    (None: those of this process), so that it can be kept off the loop's CPU; a refusal
    by the OS is logged, not raised.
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
        on_batch: Optional[Callable[[np.ndarray], None]] = None,
        on_failure: Optional[Callable[[BaseException], None]] = None,
        consumer: Optional[ConsumerSpec] = None,
        start_timeout_s: float = 30.0,
        writer_cpus: Optional[Iterable[int]] = None,
    ) -> None:
        check_settings(batch_interval_s, max_batch_rows, max_pending, fsync_interval_s)
        if not R.supported():
            raise RuntimeError("the process writer needs Linux on x86-64 (rigctl.data.frame_ring); "
                               "use recording.writer = \"thread\"")
        run_dir = Path(run_dir)
        if not run_dir.is_dir():
            raise FileNotFoundError(f"run folder {run_dir} does not exist")
        self.path = run_dir / RECORDING_NAME
        self.batch_interval_s = float(batch_interval_s)
        self.max_batch_rows = int(max_batch_rows)
        self.fsync_interval_s = fsync_interval_s
        self.max_pending = int(max_pending)
        self.start_timeout_s = float(start_timeout_s)
        self._on_event = on_event
        self._on_failure = on_failure
        self._on_batch = on_batch
        self._limit = self.max_pending   # 0 once closing or failed: frames are counted, not kept
        self._dropped = 0
        self._error: Optional[BaseException] = None
        self._final: Optional[dict[str, Any]] = None
        self._closing = False
        self._closed = False
        self._close_lock = threading.RLock()
        self._done = threading.Event()   # the writer process has said its last word (or gone)

        # Made here, so a folder that cannot take the file fails create_run, as with the thread.
        file_fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        try:
            self._ring = R.FrameRing.create(self.max_pending, _N_FIELDS)
            try:
                args = {"ring_fd": self._ring.fd, "file_fd": file_fd, "capacity": self.max_pending,
                        "n_fields": _N_FIELDS, "batch_interval_s": self.batch_interval_s,
                        "max_batch_rows": self.max_batch_rows, "max_pending": self.max_pending,
                        "fsync_interval_s": fsync_interval_s, "consumer": list(consumer) if consumer else None}
                # A session of its own: a Ctrl-C at the terminal reaches the loop's process,
                # which closes the writer in order, not the writer mid-batch.
                self._proc = subprocess.Popen(
                    module_command("rigctl.data.recorder_child", json.dumps(args)),
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, pass_fds=(self._ring.fd, file_fd),
                    start_new_session=True, env=child_env())
            except BaseException:
                self._ring.close()
                raise
        finally:
            os.close(file_fd)
        self._ring.close_fd()
        self.writer_cpus = None if writer_cpus is None else sorted({int(c) for c in writer_cpus})
        if self.writer_cpus:
            try:
                os.sched_setaffinity(self._proc.pid, self.writer_cpus)
            except (OSError, AttributeError) as exc:
                log.warning("recorder: could not pin the writer process to CPUs %s: %s", self.writer_cpus, exc)
        self._started_s = time.monotonic()
        self._header = self._ring.header
        self._listener = threading.Thread(target=self._listen, name=f"recorder-listener:{run_dir.name}", daemon=True)
        self._listener.start()
        self._tap: Optional[collections.deque] = None
        self._tap_thread: Optional[threading.Thread] = None
        self._tap_stop = threading.Event()
        if on_batch is not None:
            self._tap = collections.deque()
            self._tap_thread = threading.Thread(target=self._run_tap, name=f"recorder-tap:{run_dir.name}", daemon=True)
            self._tap_thread.start()
        atexit.register(self.close)

    # ------------------------------------------------------------------ loop thread
    def publish_block(self, block: np.ndarray) -> None:
        """Copy a block of frames (float rows in FIELD_NAMES order) into the ring. O(rows),
        never blocks; a block that does not fit whole is dropped and counted."""
        if self._limit and self._ring.put(block):
            if self._tap is not None:
                self._tap.append(block)
            return
        self._drop(len(block))

    def _drop(self, n: int) -> None:
        # Counted here, read by the writer process, which reports the drops as events.
        self._dropped += n
        self._header[R.DROPPED] = self._dropped

    def publish(self, frame: tuple) -> None:
        """Hand one frame (a tuple in FIELD_NAMES order); see :meth:`publish_block`."""
        try:
            row = np.array(frame, dtype=float).reshape(1, _N_FIELDS)
        except (ValueError, TypeError):
            self._drop(1)
            return
        self.publish_block(row)

    def publish_block_waiting(self, block: np.ndarray, timeout_s: float = 60.0) -> None:
        """:meth:`publish_block` that waits (up to ``timeout_s`` s) for room in the ring."""
        n = len(block)
        give_up = time.monotonic() + timeout_s
        while (self._limit and self._error is None and self._ring.free() < n <= self.max_pending
               and time.monotonic() < give_up and self._proc.poll() is None):
            time.sleep(self.batch_interval_s / 10)
        self.publish_block(block)

    def wait_ready(self, timeout_s: float = 30.0) -> bool:
        """Wait (at most ``timeout_s``, s) until the writer process has started and written
        the schema; return whether it has. A real-clock session waits here before its
        clock starts, so the writer's start-up (its imports, half a second of CPU) does not
        compete with the first deadlines."""
        deadline = time.monotonic() + timeout_s
        while not self._header[R.READY]:
            if self._done.is_set() or self._error is not None or time.monotonic() > deadline:
                return False
            time.sleep(0.005)
        return True

    # ---------------------------------------------------------------- state
    @property
    def dropped(self) -> int:
        """Frames dropped so far (ring full, recorder closed or failed)."""
        return self._dropped

    @property
    def pending(self) -> int:
        """Frames in the ring, not yet taken by the writer."""
        return self._ring.pending if not self._closed else 0

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def error(self) -> Optional[BaseException]:
        """The error that stopped the writer, if any."""
        return self._error

    @property
    def writer_pid(self) -> int:
        """The writer process's id."""
        return self._proc.pid

    def health(self, stall_s: float = 2.0) -> Optional[str]:
        """None while the recording keeps up; else why it does not (see Recorder.health;
        also a writer process that has ended, or not started within ``start_timeout_s``)."""
        if self._error is not None:
            return describe_failure(self._error, self.path)
        if self._closing or self._closed:
            return None
        code = self._proc.poll()
        if code is not None:
            return f"the writer process of {self.path} stopped (exit status {code})"
        h, now = self._header, time.monotonic()
        if not h[R.READY]:
            if now - self._started_s > self.start_timeout_s:
                return f"the writer process of {self.path} has not started in {now - self._started_s:.1f} s"
            return None
        busy = h[R.WRITING_SINCE_S]
        if busy == busy and now - busy > stall_s:
            return f"a write to {self.path} has not returned for {now - busy:.1f} s (a stalled disk?)"
        idle = now - h[R.LAST_PASS_S]
        pending = self._ring.pending
        if pending and idle > stall_s + self.batch_interval_s:
            return f"the writer of {self.path} has finished no pass for {idle:.1f} s ({pending} frames waiting)"
        return None

    def stats(self) -> RecorderStats:
        """Snapshot of the counters (the writer's, through the ring's header)."""
        final = self._final["closed"] if self._final is not None else None
        h = self._header

        def get(key: str, slot: int) -> Any:
            if final and key in final:
                return final[key]
            return h[slot] if h is not None else float("nan")

        return RecorderStats(
            frames_written=int(get("frames_written", R.FRAMES_WRITTEN)),
            batches=int(get("batches", R.BATCHES)),
            dropped=self.dropped,
            pending=self.pending,
            bytes_written=int(get("bytes_written", R.BYTES_WRITTEN)),
            fsyncs=int(get("fsyncs", R.FSYNCS)),
            t_first_s=float(get("t_first_s", R.T_FIRST_S)),
            t_last_s=float(get("t_last_s", R.T_LAST_S)),
            clean_close=bool(final.get("clean_close", False)) if final else False,
            error=None if self._error is None else repr(self._error),
        )

    def consumer_result(self) -> dict[str, Any]:
        """The batch consumer's result, as the writer process reported it at its end."""
        return dict(self._final.get("consumer") or {}) if self._final is not None else {}

    # ---------------------------------------------------------------- the writer's words
    def _listen(self) -> None:
        try:
            for line in self._proc.stdout:  # type: ignore[union-attr]
                try:
                    msg = json.loads(line)
                except ValueError:
                    log.warning("recorder: unreadable line from the writer process: %r", line[:200])
                    continue
                if "event" in msg:
                    self._emit_label(msg["event"], msg.get("detail", {}))
                elif "failed" in msg:
                    self._fail(exception_from(msg["failed"]))
                elif "closed" in msg:
                    self._final = msg
        except Exception:  # noqa: BLE001  (a broken pipe is the process's end, below)
            log.exception("recorder: reading the writer process failed")
        finally:
            code = self._proc.wait()
            if self._final is None and self._error is None:
                self._fail(RuntimeError(f"the writer process of {self.path} stopped (exit status {code})"))
            self._done.set()

    def _fail(self, exc: BaseException) -> None:
        first = self._error is None
        self._error = exc
        self._limit = 0
        log.error("recorder: writer stopped: %r", exc)
        if first and self._on_failure is not None:
            try:
                self._on_failure(exc)
            except Exception:
                log.exception("recorder: on_failure callback failed")
        self._emit_label(EventKind.FAULT.label, {"source": "recorder", "error": repr(exc)})

    def _emit_label(self, kind: str, detail: dict) -> None:
        if kind == EventKind.DROPPED.label:
            log.warning("recorder: %s frame(s) dropped (%s in total): writer behind", detail.get("new"),
                        detail.get("total"))
        if self._on_event is None:
            return
        try:
            self._on_event(kind, detail)
        except Exception:
            log.exception("recorder: on_event callback failed")

    # ---------------------------------------------------------------- the tap (on_batch)
    def _run_tap(self) -> None:
        while not self._tap_stop.wait(self.batch_interval_s):
            self._drain_tap()
        self._drain_tap()

    def _drain_tap(self) -> None:
        q, blocks = self._tap, []
        while q:
            blocks.append(q.popleft())
        if not blocks or self._on_batch is None:
            return
        try:
            self._on_batch(block_to_columns(np.concatenate(blocks) if len(blocks) > 1 else blocks[0]))
        except Exception as exc:  # noqa: BLE001  (the recording goes on)
            self._on_batch = None
            self._emit_label(EventKind.FAULT.label, {"source": "recorder", "error": f"batch consumer failed: {exc}"})

    # ---------------------------------------------------------------- shutdown
    def close(self, timeout_s: float = 10.0) -> RecorderStats:
        """Drain the ring, end the stream and stop the writer process (see Recorder.close).
        Idempotent; never raises."""
        with self._close_lock:
            if self._closed or self._closing:
                return self.stats()
            self._closing = True
            self._limit = 0
            try:
                if self._tap_thread is not None:
                    self._tap_stop.set()
                    self._tap_thread.join(timeout_s)
                try:
                    self._proc.stdin.write(b"close\n")  # type: ignore[union-attr]
                    self._proc.stdin.flush()  # type: ignore[union-attr]
                except (BrokenPipeError, OSError, ValueError):
                    pass  # already gone: the listener has seen it
                wait_patiently(self._done.is_set, self._done.wait, timeout_s, self.path)
                if not self._done.is_set():
                    self._error = self._error or TimeoutError(
                        f"recorder writer process did not finish within {timeout_s} s")
                    log.error("recorder: %s; %s may lack its end-of-stream marker", self._error, self.path)
                    self._proc.kill()
                    self._done.wait(5.0)
            except BaseException as exc:  # noqa: BLE001
                self._fail(exc)
            finally:
                try:
                    self._proc.stdin.close()  # type: ignore[union-attr]
                except Exception:
                    pass
                self._closed = True
                atexit.unregister(self.close)
                if self._done.is_set():
                    # The writer is gone: the ring's memory goes too; its counters stay readable.
                    self._header = self._header.copy()
                    self._ring.close()
            return self.stats()

    def __enter__(self) -> "ProcessRecorder":
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        s = self.stats()
        return (f"ProcessRecorder({str(self.path)!r}, pid={self._proc.pid}, written={s.frames_written}, "
                f"batches={s.batches}, dropped={s.dropped}, pending={s.pending})")
