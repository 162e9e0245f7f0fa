"""The garbage collector off the real-clock loop's path.

A full collection of CPython's cyclic garbage collector walks every tracked object and
holds the GIL while it does: in a session process (numba, scipy, pyarrow, the rig's
configuration) some 236,000 objects and 54-97 ms on a 2-vCPU machine
(docs/benchmarks.md), that is 54-97 missed ticks at 1 kHz and 270-480 at 5 kHz, whenever
the allocations of any thread (the recorder's, the console's) happen to trigger one.

:func:`freeze_heap` collects once before the clock starts and moves what survives to the
permanent generation (:func:`gc.freeze`), so the collections during the run walk only the
objects made since; :func:`thaw_heap` returns them to the collector when the run ends.
Nothing is leaked: garbage made during the run is collected as before.
"""
from __future__ import annotations

import gc

__all__ = ["freeze_heap", "thaw_heap"]


def freeze_heap() -> int:
    """Collect, then freeze what is left; return the number of objects frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


def thaw_heap() -> None:
    """Undo :func:`freeze_heap`: the frozen objects are the collector's again."""
    gc.unfreeze()
