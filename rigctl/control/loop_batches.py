"""The virtual clock's run in compiled batches: :class:`ControlLoop`'s other way to run.

On the virtual clock nothing waits between ticks, so a run goes in batches of up to
:data:`BATCH_TICKS` ticks through the compiled batch (:mod:`rigctl.session.sim_batch`), the
same tick and plant arithmetic as the tick-by-tick loop, frame for frame. Between batches
the loop does what it does at the start of a tick: plan steps, operator commands, events.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from rigctl.control import layout as L
from rigctl.control.tick import F_COMPUTE

__all__ = ["BATCH_TICKS", "BatchRuns"]

#: Most ticks of one compiled batch (the block of frames it fills).
BATCH_TICKS = 1024


class BatchRuns:
    """The batch run of :class:`rigctl.control.loop.ControlLoop` (a mixin over its state)."""

    def _batch_plant(self) -> Callable[..., int] | None:
        """The compiled batch when this run can go in batches, else None.

        Batches need the virtual clock (nothing to wait for), a compiled batch for the rig,
        and frames consumed in blocks: a per-frame ``publish`` may act on each frame before
        the next tick, which only the tick-by-tick loop honours.
        """
        if self.publish is not None or getattr(self.clock, "kind", "") != "virtual":
            return None
        return self.batch

    def _run_batches(self, runner: Callable[..., int], n_ticks: int | None, end_deadline: float,
                     progress: Callable[[int, float], Any] | None, every: int) -> int:
        """The virtual-clock run in compiled batches; the ticks run.

        A batch ends at the next plan step (``due_s``), progress call, tick budget or the
        end of the run, and after a tick that raised an event; commands queued meanwhile
        are applied at the start of the next batch, as at the start of a tick.
        """
        clock = self.clock
        period = self._period
        block = self._block
        arena = self.arrays.arena
        volts = np.zeros(6)
        truth = self._truth
        S = self.arrays.S
        done = 0
        end_ticks = math.inf if end_deadline == math.inf else math.floor(end_deadline / period) + 1
        while not self._stop and (n_ticks is None or done < n_ticks):
            k0 = clock.ticks
            t0 = k0 * period
            if t0 >= self.due_s:
                self.due_s = self.on_due(t0)
            if self._cmds:
                self._drain(t0)
                if self._stop:
                    break
            n = BATCH_TICKS
            if n_ticks is not None:
                n = min(n, n_ticks - done)
            n = int(min(n, end_ticks - k0))
            if self.due_s != math.inf:
                n = min(n, max(1, math.ceil((self.due_s - t0) / period - 1e-9)))
            if progress is not None:
                n = min(n, every - done % every)
            if n <= 0:
                break
            c0 = time.perf_counter_ns()
            data = self.rig.compiled_plant().data  # this batch's: a new load replaces it
            k = runner(data, arena, block, n, k0, period, float(clock.missed_total), volts, truth)
            block[:k, F_COMPUTE] = (time.perf_counter_ns() - c0) * 1e-9 / k  # per tick, on average
            clock.skip(k)
            done += k
            self.tick += k
            self._last[:] = block[k - 1]
            self._row = self._last
            if S[L.S_NEV]:
                self._kernel_events((k0 + k - 1) * period)
            if self.publish_block is not None:
                self.publish_block(block[:k].copy())
            if progress is not None and done % every == 0:
                progress(done, float(self._row[0]))
            if clock.ticks >= end_ticks:
                break
        return done
