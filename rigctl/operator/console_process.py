"""The console of ``rigctl run`` in a terminal: ``rigctl console RUN`` as a child process.

The session's process runs the loop and serves the control socket; it renders nothing.
Once the socket is up, :meth:`ConsoleProcess.attach` starts the console on the same
terminal and waits (at most :data:`CONSOLE_READY_S`) until it shows its first readouts,
before the loop's clock starts: the console's start (textual's import, the first screen)
is a burst of CPU that would otherwise fall on the first deadlines. Beside a loop that is
not at SCHED_FIFO it runs at nice +10 (it yields the CPU to the loop); beside one that is,
at the ordinary priority (the loop preempts it anyway, and the operator's keys should not
wait behind other work). When the loop is pinned to a CPU, it runs on the others (the
clock's ``other_cpus``, where the process's other threads go). :meth:`ConsoleProcess.foreground` then waits: when the operator quits the console,
the session stops (as it always has); when the session ends, the console sees it stop,
shows it and quits, and the summary is printed on a terminal given back. A console that
crashes ends the session the same way (its E-stop key is gone). Nothing here imports
textual: the session's process never loads it.
"""
from __future__ import annotations

import contextlib
import os
import select
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator, Sequence

from drivers.processes import child_env, module_command

#: How long the console is given to show the end and give the terminal back, s.
CONSOLE_EXIT_S = 5.0
#: How long the session waits for the console's first readouts before its clock starts, s.
CONSOLE_READY_S = 10.0
#: The console's niceness beside a loop that is not at SCHED_FIFO: it yields the CPU to it.
CONSOLE_NICE = 10


def has_terminal() -> bool:
    """True when both stdin and stdout are terminals (a console can take them)."""
    return sys.stdin.isatty() and sys.stdout.isatty()


class ConsoleProcess:
    """Both halves of a console for :func:`rigctl.session.run.run_session`: an attachment that
    starts ``rigctl console`` beside the loop, and the foreground that waits for it.

    Args:
        cpus: the CPUs the console may run on; default: those the loop's clock gives the
            process's other threads (``other_cpus``: the CPUs but the loop's, when it is
            pinned), else any.
    """

    def __init__(self, cpus: Sequence[int] | None = None) -> None:
        self.cpus = list(cpus) if cpus else None
        self.proc: subprocess.Popen | None = None
        self.returncode: int | None = None
        self.ready_s: float | None = None  # how long the console took to show its first readouts

    def command(self, run_path: Path, ready_fd: int, nice: int) -> list[str]:
        """The console's command line (the same interpreter, the same rigctl)."""
        return module_command("rigctl.cli", "console", str(run_path), "--owner", "--ready-fd", str(ready_fd),
                              "--nice", str(nice))

    @contextlib.contextmanager
    def attach(self, loop: Any, run: Any) -> Iterator[None]:
        clock = getattr(loop, "clock", None)
        # A loop at SCHED_FIFO on a CPU of its own needs nothing of the console: it keeps the
        # ordinary priority, so that on a busy host the operator's keys do not wait. Else it
        # yields the CPU to the loop.
        nice = 0 if getattr(clock, "rt_priority", None) else CONSOLE_NICE
        r, w = os.pipe()
        t0 = time.monotonic()
        try:
            self.proc = subprocess.Popen(self.command(Path(run.path), w, nice), env=child_env(), pass_fds=(w,))
        finally:
            os.close(w)
        try:
            cpus = self.cpus or getattr(clock, "other_cpus", None)
            if cpus and hasattr(os, "sched_setaffinity"):
                with contextlib.suppress(OSError):
                    os.sched_setaffinity(self.proc.pid, set(cpus))
            # A line when its first readouts are up; nothing (the pipe closed) if it ended.
            select.select([r], [], [], CONSOLE_READY_S)
            self.ready_s = time.monotonic() - t0
        finally:
            os.close(r)
        try:
            yield
        finally:
            self._end()

    def foreground(self, loop: Any, done: threading.Event) -> None:
        """Wait until the console quits, or until ``done`` (the loop has ended) and it has
        shown the end; on every exit path the child is gone when this returns."""
        proc = self.proc
        assert proc is not None, "attach first"
        try:
            while proc.poll() is None:
                if done.wait(0.1):
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        proc.wait(CONSOLE_EXIT_S)
                    break
        finally:
            self._end()

    def _end(self) -> None:
        proc = self.proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.returncode = proc.returncode
