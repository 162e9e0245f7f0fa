"""rigctl: the application that runs the active thrust hybrid bearing test rig.

It composes the film model (:mod:`model`) and the hardware abstraction layer
(:mod:`drivers`) into the control loop, recording, live view, replay, studies and
the command line. Imports run ``rigctl -> drivers -> model``, never back up.
"""

import os

# The linear algebra here is small (the observer law's Riccati equations, 5 x 5): a
# multi-threaded BLAS only spins up threads that, on a loaded machine, make a 5 ms
# design take 200 ms. One thread, unless the environment says otherwise; this must be
# set before numpy loads its BLAS.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

__version__ = "0.1.0"

from pathlib import Path as _Path  # noqa: E402

from drivers.kernel_cache import forget_stale_kernels as _forget  # noqa: E402
from drivers.kernel_cache import package_dir as _package_dir  # noqa: E402

# The tick and the compiled batch are compiled with the drivers' and the model's kernels.
_forget(_Path(__file__).resolve().parent, [_Path(__file__).resolve().parent, _package_dir("drivers"),
                                           _package_dir("model")])
