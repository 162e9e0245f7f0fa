"""The tick's kernel compiled by another process while this one gets the rig ready.

On a fresh install numba compiles every kernel on its first call. A session's loop
needs two large sets before its clock starts: the simulated rig's
(:mod:`drivers.backends.sim_kernel`, about 5 s of CPU, compiled when the rig opens) and
the tick's (:func:`rigctl.control.tick.tick` with the estimator, interlocks, PID and
observer it calls, about 4 s, compiled at the loop's warm-up), one after the other in
one process, while the second CPU idles. :func:`start` launches a process that compiles
the tick into numba's on-disk cache (``@njit(cache=True)``) meanwhile; the warm-up waits
for it (:func:`finish`) and then loads the tick from the cache instead of compiling it.

The session starts it as soon as its rig is built, so after the simulated rig's film
table (whose build has both CPUs busy already). The process starts only when the cache
has no tick yet; if it fails or is killed, the loop compiles the tick itself, as
before. It writes nothing but numba's own cache files. The same scheme, for the film
table's kernels, is :mod:`model.compile_ahead`.
"""
from __future__ import annotations

import numpy as np
from numba import typeof

from drivers.processes import CompileAhead, is_cached
from rigctl.control.tick import N_FIELDS, N_TRUTH, tick as tick_kernel

_AHEAD = CompileAhead(__name__)


def tick_args(arena: np.ndarray) -> tuple:
    """Arguments of the loop's warm-up call of the tick (``arena``: a copy of the loop's
    state arrays); their types are the ones every tick is called with."""
    return (np.zeros(6), False, 0.0, 0.0, 0.0, 0.0, 0.0, np.zeros(N_TRUTH), arena, np.zeros(N_FIELDS))


def start() -> None:
    """Launch the compiling process unless the tick is cached or one is already running."""
    _AHEAD.start(is_cached(tick_kernel))


def finish(timeout_s: float = 120.0) -> None:
    """Wait for the compiling process, if any (at most ``timeout_s``, s; then it is killed
    and the tick compiles here). Safe to call from several threads and more than once."""
    _AHEAD.finish(timeout_s)


def warm_up() -> None:
    """Compile the tick for the loop's argument types, without running it (what the child
    process runs)."""
    tick_kernel.compile(tuple(typeof(a) for a in tick_args(np.zeros(1))))


if __name__ == "__main__":
    warm_up()
