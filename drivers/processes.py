"""How rigctl starts a Python process of its own, and the kernels it compiles ahead in one.

A child is the same interpreter running the same ``rigctl`` (the recording's writer, the
live view's film worker, the console, the processes that compile kernels ahead).
``python -m`` puts the current folder first on the child's import path, so a folder that
holds another checkout's ``rigctl/`` (or ``model/``) would give the child other code than
the parent's: with the writer that is another frame layout. ``-P`` (Python 3.11) leaves
the current folder out, and the folder that holds this ``drivers`` goes first on
``PYTHONPATH``, so installed or not the child imports what the parent did.

Compiling ahead: on a fresh install numba compiles every kernel on its first call, in one
thread at a time. :class:`CompileAhead` runs a module whose ``__main__`` compiles a set of
``@njit(cache=True)`` kernels into numba's on-disk cache in another process while this one
does other work; the caller waits for it (:meth:`CompileAhead.finish`) before its first
call of those kernels, which then load from the cache. It starts only when the cache has
none of them yet (:func:`is_cached`); if it fails or is killed, the kernels compile in
this process, as they would without it. Used for the tick
(:mod:`rigctl.control.compile_ahead`) and the film table's squeeze kernels
(:mod:`model.compile_ahead`, started by :mod:`drivers.film_cache`).
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

#: The folder holding ``rigctl/``, ``drivers/`` and ``model/``.
ROOT = Path(__file__).resolve().parents[1]


def module_command(module: str, *args: str) -> list[str]:
    """``python -P -m module args...`` with this interpreter."""
    return [sys.executable, "-P", "-m", module, *args]


def child_env() -> dict[str, str]:
    """This environment, with :data:`ROOT` first on ``PYTHONPATH``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return env


def is_cached(dispatcher: object) -> bool:
    """Whether numba's on-disk cache has an index for this ``@njit(cache=True)`` dispatcher
    (any signature); True if that cannot be told (another numba version's layout, or
    caching disabled), so that nothing is compiled ahead for it."""
    try:
        return Path(dispatcher._cache._cache_file._index_path).exists()  # type: ignore[attr-defined]
    except AttributeError:
        return True


class CompileAhead:
    """The process that runs ``python -P -m module`` to compile kernels into numba's cache.

    Safe to use from several threads: :meth:`start` starts at most one process at a time,
    :meth:`finish` waits for it once.
    """

    def __init__(self, module: str) -> None:
        self.module = module
        self._lock = threading.Lock()
        self._proc: subprocess.Popen | None = None
        #: The last process started (its ``returncode`` once finished), or None.
        self.started: subprocess.Popen | None = None

    def start(self, cached: bool) -> "CompileAhead":
        """Launch the process unless ``cached`` (the kernels are in the cache already) or one
        is running; returns self."""
        with self._lock:
            if self._proc is not None:
                return self
            if cached:
                self.started = None
                return self
            try:
                self._proc = subprocess.Popen(module_command(self.module), env=child_env(), stdin=subprocess.DEVNULL,
                                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            except OSError:  # no process can be started: the kernels compile here
                self._proc = None
            self.started = self._proc
        return self

    def ready(self) -> bool:
        """True when no process is compiling (none started, or it has ended)."""
        proc = self._proc
        return proc is None or proc.poll() is not None

    def finish(self, timeout_s: float = 120.0) -> None:
        """Wait for the process, if any (at most ``timeout_s``, s; then it is killed and the
        kernels compile here). Safe to call from several threads and more than once."""
        with self._lock:
            proc, self._proc = self._proc, None
        if proc is None:
            return
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
