"""The writer process of :class:`rigctl.data.recorder_process.ProcessRecorder`.

Started by it as ``python -m rigctl.data.recorder_child ARGS`` with the frame ring's and
the recording's descriptors inherited (ARGS: JSON, see :func:`main`). It takes the frames
off the ring on the recorder's batch schedule and writes them through
:class:`rigctl.data.batch_file.BatchFile`, exactly as the writer thread does, and feeds the
batch consumer (the run statistics). Its own interpreter holds its own GIL: none of this
work competes with the loop for the loop's.

Talk with the loop's process: its stdin carries ``close`` (drain, end the stream, report);
end of file on stdin without ``close`` means the loop's process has died, and the writer
then writes every frame already in the ring and closes the file *without* its
end-of-stream marker (the session did not end it: the recording reads as truncated).
Its stdout carries JSON lines: ``{"ready": pid}`` once the schema is on disk,
``{"event": kind, "detail": {...}}`` (dropped frames, a failed consumer), ``{"failed":
{...}}`` when a write fails (the error's type, errno, message), and last ``{"closed": {...}}``
with the file's counters and the consumer's result. SIGINT and SIGTERM are ignored: a
Ctrl-C reaches the loop's process, which closes the writer in order.
"""
from __future__ import annotations

import json
import math
import os
import select
import signal
import sys
import time
from typing import Any

import pyarrow as pa

from rigctl.control.frame import EventKind
from rigctl.data import frame_ring as R
from rigctl.data.batch_file import BatchFile, make_consumer
from rigctl.data.recording_schema import block_to_columns


def _send(msg: dict[str, Any]) -> None:
    try:
        os.write(1, (json.dumps(msg) + "\n").encode())
    except OSError:  # the loop's process is gone: nobody to tell
        pass


def failure_detail(exc: BaseException) -> dict[str, Any]:
    """What :func:`rigctl.data.recorder_process.exception_from` rebuilds the error from."""
    return {"type": type(exc).__name__, "errno": getattr(exc, "errno", None),
            "strerror": getattr(exc, "strerror", None), "filename": getattr(exc, "filename", None),
            "text": str(exc)}


class ChildWriter:
    """The writer's passes over the ring: the batching policy of the writer thread."""

    def __init__(self, ring: R.FrameRing, out: BatchFile, consumer: Any, batch_interval_s: float,
                 max_batch_rows: int, max_pending: int) -> None:
        self.ring, self.out, self.consumer = ring, out, consumer
        self.interval = batch_interval_s
        self.max_rows = max_batch_rows
        self.max_pending = max_pending
        self.next_cut = time.monotonic() + batch_interval_s
        self.reported = 0
        self.last_report = -math.inf

    def pump(self, force: bool = False) -> None:
        """Write the pending frames if a batch is due (see Recorder.pump)."""
        now = time.monotonic()
        ring, h = self.ring, self.ring.header
        due = force or now >= self.next_cut
        if not due and ring.pending < self.max_rows:
            return
        if due:
            self.next_cut += self.interval
            if self.next_cut <= now:
                self.next_cut = now + self.interval
        n = ring.pending  # a snapshot: a fast producer cannot keep this pass going
        if n:
            h[R.WRITING_SINCE_S] = now
        while n > 0:
            rows = ring.take(min(n, self.max_rows))
            if not len(rows):
                break
            n -= len(rows)
            cols = block_to_columns(rows)
            self.out.write(cols, now)
            h[R.FRAMES_WRITTEN], h[R.BATCHES] = self.out.frames_written, self.out.batches
            h[R.BYTES_WRITTEN], h[R.FSYNCS] = self.out.bytes_written, self.out.fsyncs
            h[R.T_FIRST_S], h[R.T_LAST_S] = self.out.t_first_s, self.out.t_last_s
            self._feed(cols)
        self._report_drops(now, force)
        h[R.WRITING_SINCE_S] = math.nan
        h[R.LAST_PASS_S] = time.monotonic()

    def _feed(self, cols: Any) -> None:
        if self.consumer is None:
            return
        try:
            self.consumer.add(cols)
        except Exception as exc:  # noqa: BLE001  (the recording goes on)
            self.consumer = None
            _send({"event": EventKind.FAULT.label,
                   "detail": {"source": "recorder", "error": f"batch consumer failed: {exc}"}})

    def _report_drops(self, now: float, final: bool) -> None:
        total = int(self.ring.header[R.DROPPED])
        new = total - self.reported
        if new <= 0 or (not final and now - self.last_report < 1.0):
            return
        self.reported, self.last_report = total, now
        _send({"event": EventKind.DROPPED.label, "detail": {"new": new, "total": total, "max_pending": self.max_pending}})

    def result(self) -> dict[str, Any]:
        if self.consumer is None:
            return {}
        try:
            return dict(self.consumer.result())
        except Exception as exc:  # noqa: BLE001
            _send({"event": EventKind.FAULT.label,
                   "detail": {"source": "recorder", "error": f"batch consumer failed: {exc}"}})
            return {}


def _serve(w: ChildWriter) -> bool:
    """Pass over the ring on schedule until told to close (True) or orphaned (False)."""
    stdin = 0
    while True:
        wait = max(0.0, w.next_cut - time.monotonic())
        ready, _, _ = select.select([stdin], [], [], wait)
        if ready:
            data = os.read(stdin, 4096)
            if not data:
                return False
            if b"close" in data:
                return True
        w.pump()


def main(argv: list[str]) -> int:
    """``argv[0]``: JSON with ``ring_fd``, ``file_fd``, ``capacity``, ``n_fields``,
    ``batch_interval_s``, ``max_batch_rows``, ``max_pending``, ``fsync_interval_s`` and
    ``consumer`` (a :data:`~rigctl.data.batch_file.ConsumerSpec` or null)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    a = json.loads(argv[0])
    ring = R.FrameRing.attach(a["ring_fd"], a["capacity"], a["n_fields"])
    ring.close_fd()
    out = None
    w = None
    try:
        consumer = make_consumer(tuple(a["consumer"]) if a["consumer"] else None)
        out = BatchFile(pa.PythonFile(os.fdopen(a["file_fd"], "wb", buffering=0), mode="w"), a["fsync_interval_s"],
                        fileno=a["file_fd"])
        ring.header[R.BYTES_WRITTEN] = out.bytes_written
        ring.header[R.LAST_PASS_S] = time.monotonic()
        ring.header[R.READY] = 1.0
        _send({"ready": os.getpid()})
        w = ChildWriter(ring, out, consumer, a["batch_interval_s"], a["max_batch_rows"], a["max_pending"])
        closing = _serve(w)
        w.pump(force=True)
        if closing:
            out.finish()
        else:
            out.abandon()
        code = 0
    except BaseException as exc:  # noqa: BLE001  (reported, then this process ends)
        _send({"failed": failure_detail(exc)})
        if out is not None:
            out.close_quietly()
        code = 1
    counters = out.counters() if out is not None else {}
    _send({"closed": counters, "consumer": w.result() if w is not None else {}})
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
