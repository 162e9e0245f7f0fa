"""The packaged default configurations, read with :mod:`importlib.resources`.

``sim.toml`` is the default session (the simulated rig of the paper's bearing under the
paper's load, active control); ``paper.toml`` the paper's bearing for the film model.
They ship in the wheel; in a checkout ``config/sim.toml`` and ``config/paper.toml`` are
links to them, so ``--config config/sim.toml`` and the defaults are the same file.
"""
