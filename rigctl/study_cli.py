"""``rigctl study ...``, ``rigctl tune`` and ``rigctl analyse``: research on the simulated rig."""
from __future__ import annotations

import argparse
import importlib

# Each module adds its own subcommand with ``register(subparsers)``.
_STUDIES = ("rigctl.study_paper", "rigctl.study_quality")
_TOP = ("rigctl.tune_cli", "rigctl.analyse_cli")


def _modules(names: tuple[str, ...]):
    for name in names:
        try:
            yield importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:
                raise


def register(sub: argparse._SubParsersAction) -> None:
    st = sub.add_parser(
        "study",
        help="studies on the simulated rig: the paper's results, the quality index",
        description="Sweeps of recorded sessions on the simulated rig (virtual clock), run in parallel "
        "through local processes or a Dask cluster; each case is a run folder, so a study resumes "
        "where it stopped and its runs can be replayed.",
    )
    ssub = st.add_subparsers(dest="study_command", metavar="STUDY", required=True)
    for mod in _modules(_STUDIES):
        mod.register(ssub)
    for mod in _modules(_TOP):
        mod.register(sub)
