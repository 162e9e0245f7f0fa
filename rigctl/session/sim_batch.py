"""The loop compiled: batches of virtual-clock ticks of the simulated rig.

On the virtual clock nothing waits, so a session of the simulated rig runs whole
stretches of ticks without returning to Python: per tick :func:`run_sim_batch` calls
the simulated rig's compiled read (:func:`drivers.backends.sim_kernel.plant_read`),
:func:`rigctl.control.tick.tick` (the same arithmetic as every clock) and the rig's
compiled write or safe state, exactly as :meth:`rigctl.control.loop.ControlLoop.step`
does. A batch stops early after a tick whose kernels raised an event (a trip, a probe's
health, a fallback), so the Python loop handles it at that tick; operator commands and
plan steps are applied between batches. ``tests/rigctl/control/test_batch.py`` holds
the two paths to identical frames for one seed.

The rig's kernels are imported here, not passed in: numba caches a compiled function
that takes another as an argument under that function object's identity, so it would
compile again in every process.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from numba import njit

from drivers.backends.sim_kernel import plant_command, plant_hold_safe, plant_read, plant_read_arrays, plant_write, unpack
from drivers.base import CompiledPlant
from rigctl.control.layout import N_P, N_S, P_OUTPUTS, S_LAST_PUMP, S_NEV
from rigctl.control.tick import F_SAFETY, O_P, O_S, tick

_TRIPPED = 2.0

#: A batch runner: ``(data, arena, block, n, first_tick, period_s, missed_total, volts, truth) -> ticks run``.
BatchRunner = Callable[..., int]


@njit(cache=True)
def run_sim_batch(data: tuple, arena: np.ndarray, block: np.ndarray, n: int, first_tick: int, period_s: float,
                  missed_total: float, volts: np.ndarray, truth: np.ndarray) -> int:
    """Run up to ``n`` ticks of the simulated rig from tick ``first_tick`` (tick k starts at k * period_s, s).

    Frames go to the rows of ``block``; returns the number of ticks run (fewer than ``n``
    when a tick raised an event: its frame is the last one written).
    """
    P = arena[O_P:O_P + N_P]
    S = arena[O_S:O_S + N_S]
    d = unpack(data)  # once per batch: the views cost more than the plant's arithmetic
    ps, pp, vcal, faults = d[0], d[1], d[12], d[13]
    for k in range(n):
        t = (first_tick + k) * period_s
        ok = plant_read_arrays(d, t, volts, truth)
        if not ok:
            volts[:] = np.nan  # no reading, as the tick-by-tick loop records a failed read
        frame = block[k]
        u = tick(volts, ok, t, t, 0.0, 0.0, missed_total, truth, arena, frame)
        if frame[F_SAFETY] == _TRIPPED or P[P_OUTPUTS] == 0.0:
            plant_hold_safe(ps, pp, faults)
        else:
            plant_command(ps, pp, vcal, faults, u, S[S_LAST_PUMP] != 0.0)
        if S[S_NEV] != 0.0:
            return k + 1
    return n


def batch_for(plant: CompiledPlant | None) -> BatchRunner | None:
    """The compiled batch for a rig's compiled plant; None when there is none.

    The runner takes the plant's data at each call (``rig.compiled_plant().data``): a rig
    may replace it while running (a new load profile)."""
    if plant is not None and plant.read is plant_read and plant.write is plant_write:
        return run_sim_batch
    return None
