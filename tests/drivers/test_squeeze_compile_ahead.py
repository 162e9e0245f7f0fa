"""A first build's squeeze kernels, compiled by another process into numba's cache
(:func:`drivers.film_cache.squeeze_kernels_ahead`).

In a fresh interpreter with an empty numba cache: the cache has no squeeze kernels, a
build starts the compiling process, holds its squeeze batches until it has finished and
then loads the kernels from the cache instead of compiling them (no cache miss: the
child compiled them for the argument types a build passes), and the table is the one a
build with the kernels already cached makes, bit for bit.
"""
from __future__ import annotations

from tests.helpers.fresh_numba import run_fresh

SCRIPT = """
import numpy as np
from drivers import film_cache
from drivers.processes import is_cached
from model import ModelConfig
from model.compile_ahead import SQUEEZE_KERNELS
from model.film_table import FilmTableSpec

assert not any(is_cached(k) for k in SQUEEZE_KERNELS)
started = []
ahead = film_cache.squeeze_kernels_ahead
film_cache.squeeze_kernels_ahead = lambda cfg: started.append(ahead(cfg)) or started[-1]
cfg = ModelConfig(solver={"n_r": 21, "n_theta": 32})
spec = FilmTableSpec.quick(n_h=5, n_p=4, n_v=7)
first = film_cache._build(cfg, spec, None, None, 2)
proc = started[0].started
assert proc is not None and proc.returncode == 0, proc
assert all(is_cached(k) for k in SQUEEZE_KERNELS)
for k in SQUEEZE_KERNELS:
    assert sum(k.stats.cache_misses.values()) == 0, (k, k.stats)
    assert sum(k.stats.cache_hits.values()) >= 1, (k, k.stats)
again = film_cache._build(cfg, spec, None, None, 1)
assert started[1].started is None  # cached now: no process
np.testing.assert_array_equal(first.force_N, again.force_N)
np.testing.assert_array_equal(first.power_loss_W, again.power_loss_W)
print("ok")
"""


def test_first_build_loads_the_squeeze_kernels_another_process_compiled(tmp_path):
    # From a folder holding another (broken) model/: the compiling process must compile
    # this checkout's kernels all the same (python -c would put the current folder first).
    run_fresh(SCRIPT, tmp_path, "model")
