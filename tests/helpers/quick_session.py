"""A quick session on the simulated rig in virtual time: the session tests' builder, shared with
the operator's tests that warm the film table before their clock matters."""
from __future__ import annotations

from rigctl.config.rig import load_rig_config
from rigctl.session.run import run_session
from rigctl.studies.sweep import QUICK_SETS

FAST = list(QUICK_SETS)


def session(tmp_path, *sets, seed=3):
    """Run one virtual-clock session recorded under tmp_path; (its result, its configuration)."""
    cfg, raw = load_rig_config(None, ['loop.clock="virtual"', f'recording.root="{tmp_path}"', *FAST, *sets])
    return run_session(cfg, raw, seed=seed, progress=False), cfg
