"""Figures the documentation quotes, checked against a fresh run.

A figure in README.md or docs/*.md that a test checks is marked in the Markdown right after
it (number and unit), invisible when rendered::

    the rotor oscillates about 6 um<!-- figure: active_pp_um --> peak to peak

:data:`FIGURES` says how each is measured (short sessions of the documented configuration
on the virtual clock with the suite's quick film table, or the bring-up check) and how close
the quoted figure must be: the tolerance is the difference the quick table and the shorter
session make (measured against the default table and the documented length), so a quoted
figure that drifts by more than that fails here. Every marker must name a figure and every
figure must be quoted somewhere. Real-clock figures are not checked here: they belong in
docs/benchmarks.md with the command that measured them.
"""
from __future__ import annotations

import re
import tempfile
from pathlib import Path
from typing import Any, Callable

import pytest

from drivers.channels import ChannelMap
from rigctl.operator.check import check_rig
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_rig, run_session
from rigctl.studies.sweep import QUICK_SETS

ROOT = Path(__file__).resolve().parents[1]
DOCS = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))
MARKER = re.compile(r"(?P<num>\d+(?:\.\d+)?)\s*(?:µm|um|kPa|V|%|W|N|kHz|Hz|s)?\s*<!-- figure: (?P<name>[\w.-]+) -->")
#: Rig time of each checked session, s (the summaries judge from loop.settle_s, 0.5 s).
SECONDS = 3.0


class Sessions:
    """Short virtual-clock sessions of config/sim.toml (the quick film table), run once each."""

    def __init__(self) -> None:
        self._cache: dict[tuple[str, ...], dict[str, Any]] = {}

    def summary(self, *sets: str) -> dict[str, Any]:
        key = tuple(sets)
        if key not in self._cache:
            with tempfile.TemporaryDirectory() as d:
                cfg, raw = load_rig_config(None, [*QUICK_SETS, 'loop.clock="virtual"', f"loop.duration_s={SECONDS}",
                                                  f'recording.root="{d}"', *sets])
                self._cache[key] = run_session(cfg, raw, seed=0, progress=False).summary
        return self._cache[key]

    def pp_um(self, *sets: str) -> float:
        return self.summary(*sets)["gap_peak_to_peak_m"] * 1e6

    def true_pp_um(self, amplitude_N: float, *sets: str) -> float:
        """The true gap's peak-to-peak under the paper's load of this amplitude, um."""
        return self.summary(f"sim.load.amplitude_N={amplitude_N}", *sets)["true_gap_peak_to_peak_m"] * 1e6

    def reduction_pct(self, amplitude_N: float, *sets: str) -> float:
        """How much less the active bearing's true gap oscillates than the passive one's, %."""
        load = f"sim.load.amplitude_N={amplitude_N}"
        a = self.summary(load, *sets)["true_gap_peak_to_peak_m"]
        p = self.summary(load, 'control.mode="passive"', *sets)["true_gap_peak_to_peak_m"]
        return 100.0 * (1.0 - a / p)


def _check_gap_um(s: Sessions) -> float:
    """The gap ``rigctl check`` reads on the simulated rig (outputs safe), um."""
    cfg, _ = load_rig_config(None, list(QUICK_SETS))
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, 0)
    try:
        report = check_rig(rig, cm, rate_hz=cfg.loop.rate_hz, seconds=1.0, virtual=True,
                           disagreement_m=cfg.estimator.disagreement_m)
    finally:
        rig.close()
    return sum(p["mean_m"] for p in report["probes"].values()) / 4 * 1e6


#: name -> (measure, tolerance in the figure's unit).
FIGURES: dict[str, tuple[Callable[[Sessions], float], float]] = {
    "active_pp_um": (lambda s: s.pp_um(), 0.5),
    "passive_pp_um": (lambda s: s.pp_um('control.mode="passive"'), 1.0),
    "active_5kHz_pp_um": (lambda s: s.pp_um("loop.rate_hz=5000"), 0.5),
    "reduction_50N_pct": (lambda s: s.reduction_pct(50.0), 1.5),
    "reduction_min_pct": (lambda s: min(s.reduction_pct(a) for a in (25.0, 50.0, 75.0)), 1.5),
    "reduction_max_pct": (lambda s: max(s.reduction_pct(a) for a in (25.0, 50.0, 75.0)), 1.5),
    "reduction_5kHz_pct": (lambda s: s.reduction_pct(50.0, "loop.rate_hz=5000"), 1.5),
    "passive_mean_gap_um": (lambda s: s.summary('control.mode="passive"')["gap_mean_m"] * 1e6, 1.0),
    # docs/control.md's table of the observer law's default weights (the true gap's p-p).
    **{f"active_true_pp_{a:g}N_um": ((lambda s, a=a: s.true_pp_um(a)), 0.3) for a in (25.0, 50.0, 75.0)},
    **{f"passive_true_pp_{a:g}N_um": ((lambda s, a=a: s.true_pp_um(a, 'control.mode="passive"')), 1.0)
       for a in (25.0, 50.0, 75.0)},
    "active_true_pp_5kHz_um": (lambda s: s.true_pp_um(50.0, "loop.rate_hz=5000"), 0.3),
    "reduction_25N_pct": (lambda s: s.reduction_pct(25.0), 1.5),
    "reduction_75N_pct": (lambda s: s.reduction_pct(75.0), 1.5),
    "active_mean_error_um": (lambda s: abs(s.summary()["gap_mean_error_m"]) * 1e6, 0.5),
    "check_gap_um": (_check_gap_um, 1.0),
}


def quoted() -> list[tuple[str, str, float]]:
    """(where, figure name, the number quoted) of every marker in the documentation."""
    out = []
    for path in DOCS:
        for n, line in enumerate(path.read_text().splitlines(), start=1):
            for m in MARKER.finditer(line):
                out.append((f"{path.relative_to(ROOT)}:{n}", m["name"], float(m["num"])))
    return out


QUOTED = quoted()


def test_every_marker_names_a_figure_and_every_figure_is_quoted():
    names = {name for _, name, _ in QUOTED}
    unknown = sorted((where, name) for where, name, _ in QUOTED if name not in FIGURES)
    assert not unknown, f"markers without a measured figure: {unknown}"
    assert names == set(FIGURES), f"figures quoted nowhere: {sorted(set(FIGURES) - names)}"
    for path in DOCS:  # a marker the pattern did not take (no number right before it) is an error too
        text = path.read_text()
        assert text.count("<!-- figure:") == len(MARKER.findall(text)), path


@pytest.fixture(scope="module")
def sessions() -> Sessions:
    return Sessions()


@pytest.mark.parametrize("where, name, value", QUOTED, ids=[f"{w}: {n}" for w, n, _ in QUOTED])
def test_a_quoted_figure_is_what_a_fresh_run_gives(sessions, where, name, value):
    measure, tolerance = FIGURES[name]
    fresh = measure(sessions)
    assert abs(fresh - value) <= tolerance, (f"{where} quotes {name} = {value:g}; a fresh run gives {fresh:.3g} "
                                             f"(tolerance {tolerance:g}): update the documentation")
