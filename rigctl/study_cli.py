"""``rigctl study ...``, ``rigctl tune`` and ``rigctl analyse``: research on the simulated rig."""
from __future__ import annotations

import argparse

from rigctl import analyse_cli, study_paper, study_quality, tune_cli


def register(sub: argparse._SubParsersAction) -> None:
    st = sub.add_parser(
        "study",
        help="studies on the simulated rig: the paper's results, the quality index",
        description="Sweeps of recorded sessions on the simulated rig (virtual clock), run in parallel "
        "through local processes or a Dask cluster; each case is a run folder, so a study resumes "
        "where it stopped and its runs can be replayed.",
    )
    ssub = st.add_subparsers(dest="study_command", metavar="STUDY", required=True)
    study_paper.register(ssub)
    study_quality.register(ssub)
    tune_cli.register(sub)
    analyse_cli.register(sub)
