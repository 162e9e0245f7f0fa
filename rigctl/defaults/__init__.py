"""The packaged default configurations, read with :mod:`importlib.resources`.

``sim.toml`` is the default session (the simulated rig of the paper's bearing under the
paper's load, active control); ``paper-sim.toml`` the paper's simulation as the paper ran
it (the paper study's default; its open values identified by ``rigctl study identify``);
``paper.toml`` the paper's bearing for the film model. They ship in the wheel; in a
checkout ``config/*.toml`` are links to them, so ``--config config/sim.toml`` and the
defaults are the same file.
"""
