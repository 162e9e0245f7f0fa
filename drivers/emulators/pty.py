"""A device served on the master side of a pseudo-terminal, in a thread of its own.

The host opens :attr:`PtyServer.port` (the slave side, e.g. ``/dev/pts/7``) as it would a
USB-serial box; the device reads what the host writes on the master side, takes the whole
messages it holds (:meth:`PtyServer._take`, the subclass's framing) and writes its answers
back (:meth:`PtyServer._send`). While the host is silent the device's watchdog gets its turn
(:meth:`PtyServer._idle`) every 50 ms. The serving thread asks for real-time priority where
the system allows it (:func:`~drivers.emulators.pacing.device_priority`).
"""
from __future__ import annotations

import os
import select
import threading
import time
import tty

from drivers.emulators.pacing import device_priority

#: How long the serving thread waits for the host before the watchdog's turn, s.
IDLE_S = 0.05


def open_raw_pty() -> tuple[int, int]:
    """A pseudo-terminal pair ``(master, slave)``, raw on both sides: no echo, no line
    editing, no CR/LF translation."""
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    return master, slave


class PtyServer:
    """Serves the master side ``master_fd`` of a pty pair in a daemon thread (started by
    :meth:`serve_in_thread`) until :meth:`stop`, which closes both sides.

    Args:
        master_fd, slave_fd: the pair (:func:`open_raw_pty`).
        priority: the serving thread's SCHED_FIFO priority where the system allows it;
            None: the system's default.
    """

    #: The serving thread's name.
    name = "pty-device"

    def __init__(self, master_fd: int, slave_fd: int, priority: int | None = None) -> None:
        self._master = master_fd
        self._slave = slave_fd
        #: The terminal the host opens.
        self.port = os.ttyname(slave_fd)
        self.priority = priority
        #: Why the serving thread did not get its real-time priority, or None.
        self.priority_problem: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=self.name, daemon=True)

    def serve_in_thread(self) -> None:
        """Start serving."""
        self._thread.start()

    def _serve(self) -> None:
        self.priority_problem = device_priority(self.priority)
        buf = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], IDLE_S)
            if not ready:
                self._idle()
                continue
            try:
                chunk = os.read(self._master, 4096)
            except OSError:  # the other side went away
                return
            buf = self._take(buf + chunk, time.perf_counter())

    def _idle(self) -> None:
        """The host has been silent for IDLE_S (the device's watchdog goes here)."""

    def _take(self, buf: bytes, seen_s: float) -> bytes:
        """Serve the whole messages at the start of ``buf`` (its last bytes seen at ``seen_s``
        on the perf counter); the rest, an incomplete message."""
        raise NotImplementedError

    def _send(self, data: bytes) -> None:
        os.write(self._master, data)

    def stop(self) -> None:
        """Stop serving and close both sides of the pty."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> "PtyServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
