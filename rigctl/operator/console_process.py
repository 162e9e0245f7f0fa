"""The console of ``rigctl run`` in a terminal: ``rigctl console RUN`` as a child process.

The session's process runs the loop and serves the control socket; it renders nothing.
Once the socket is up, :meth:`ConsoleProcess.foreground` starts the console on the same
terminal and waits: when the operator quits it, the session stops (as it always has);
when the session ends, the console sees it stop, shows it and quits, and the session's
summary is printed on a terminal given back. A console that crashes ends the session
the same way (its E-stop key is gone); the loop's process is never stalled by it.
"""
from __future__ import annotations

import contextlib
import subprocess
import threading
from pathlib import Path
from typing import Any, Iterator

from drivers.processes import child_env, module_command

#: How long the console is given to show the end and give the terminal back, s.
CONSOLE_EXIT_S = 5.0


class ConsoleProcess:
    """Both halves of a console for :func:`rigctl.session.run.run_session`: an attachment that
    learns the run folder, and the foreground that runs ``rigctl console`` beside the loop."""

    def __init__(self) -> None:
        self.run_path: Path | None = None
        self.returncode: int | None = None

    @contextlib.contextmanager
    def attach(self, loop: Any, run: Any) -> Iterator[None]:
        self.run_path = Path(run.path)
        yield

    def command(self) -> list[str]:
        """The console's command line (the same interpreter, the same rigctl)."""
        assert self.run_path is not None, "attach first"
        return module_command("rigctl.cli", "console", str(self.run_path), "--owner")

    def foreground(self, loop: Any, done: threading.Event) -> None:
        """Run the console until it quits, or until ``done`` (the loop has ended) and it
        has shown the end; on every exit path the child is gone when this returns."""
        proc = subprocess.Popen(self.command(), env=child_env())
        try:
            while proc.poll() is None:
                if done.wait(0.1):
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        proc.wait(CONSOLE_EXIT_S)
                    break
        finally:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(2.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            self.returncode = proc.returncode
