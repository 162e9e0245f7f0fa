"""Interrupts that cannot cut a close short: the first SIGINT or SIGTERM raises
:class:`KeyboardInterrupt`, the later ones are only noted.

A second Ctrl-C a few milliseconds after the first must not abandon a recording without
its end-of-stream marker or leave the rig outside its safe state. The standard library
alone, so that every command line can use it at no cost to its start.
"""
from __future__ import annotations

import logging
import signal
import threading
from contextlib import contextmanager
from typing import Any, Iterator

log = logging.getLogger(__name__)

# Signals are the process's: one state for every (nested) use.
_interrupts = {"depth": 0, "first": 0, "later": 0}


def _on_signal(signum: int, frame: Any) -> None:
    if _interrupts["first"]:
        _interrupts["later"] += 1
        log.warning("signal %d while stopping: the session is closing the recording and the rig", signum)
        return
    _interrupts["first"] = signum
    raise KeyboardInterrupt(f"signal {signum}")


@contextmanager
def interrupts_once(keep_after: bool = False) -> Iterator[dict[str, int]]:
    """SIGINT and SIGTERM: the first raises :class:`KeyboardInterrupt`, later ones are only
    counted (the yielded dict's ``"later"``) until the outermost block ends.

    Nested blocks share the outermost one's state. ``keep_after``: once interrupted, keep
    ignoring those signals after the block too (a command line that is about to exit:
    a Ctrl-C between the close and the exit must not kill it mid-message). Outside the
    main thread (signals go to the main thread only) it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield dict(_interrupts)
        return
    if _interrupts["depth"]:
        _interrupts["depth"] += 1
        try:
            yield _interrupts
        finally:
            _interrupts["depth"] -= 1
        return
    _interrupts.update(depth=1, first=0, later=0)
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield _interrupts
    finally:
        _interrupts["depth"] = 0
        for s, h in old.items():
            # Ignored by the kernel itself: a Python handler is gone during the
            # interpreter's shutdown, where a late signal would kill the process.
            signal.signal(s, signal.SIG_IGN if keep_after and _interrupts["first"] else h)
