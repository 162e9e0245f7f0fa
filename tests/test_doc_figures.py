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

Whole tables and command outputs are marked on the line before them (``<!-- figures: NAME
-->``, tests/helpers/doc_blocks.py) and :data:`BLOCKS` renders each fresh: a quoted
``$ rigctl ...`` output is that command's output on the quick film table (``--quick``); a
study's table is the same table of the quick study's ``report.md`` (the suite's one quick
paper study, identification and quality study, run once for every test that reads them);
the observer law's table of efforts is measured on short sessions as the figures above.
Every number of a marked block must be within the block's relative tolerance (plus one unit
of its last quoted digit) of the fresh one, and every word the same.
"""
from __future__ import annotations

import contextlib
import io
import re
import shlex
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import pytest

from drivers.channels import ChannelMap
from doc_blocks import Block, differences, marked_blocks, section_table
from rigctl.cli import main
from rigctl.operator.check import check_rig
from rigctl.studies.loop.analysis import analyse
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


def _command_output(request: pytest.FixtureRequest, block: Block) -> str:
    """The quoted ``$ rigctl ...`` command's output on the quick film table, from the line the
    quoted output starts with (a block may quote a part of the output)."""
    first, *quoted = block.text.splitlines()
    assert first.startswith("$ rigctl "), f"{block.where}: an output block starts with '$ rigctl ...'"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main([*shlex.split(first[len("$ rigctl "):]), "--quick"]) == 0
    lines = out.getvalue().splitlines()
    start = next((i for i, ln in enumerate(lines) if ln.split()[:2] == quoted[0].split()[:2]), 0)
    return "\n".join([first, *lines[start:]])


def _report_table(fixture: str, heading: str, nth: int = 0) -> Callable[[pytest.FixtureRequest, Block], str]:
    """The ``nth`` table under ``heading`` of a quick study's report.md (a session fixture)."""
    def render(request: pytest.FixtureRequest, block: Block) -> str:
        out, _ = request.getfixturevalue(fixture)
        return section_table((out / "report.md").read_text(), heading, nth)
    return render


def _efforts_table(request: pytest.FixtureRequest, block: Block) -> str:
    """docs/control.md's observer law over its effort weight: margins at 2 kHz (the linear loop)
    and the true gap's p-p with its reduction (short sessions as :data:`FIGURES`)."""
    s: Sessions = request.getfixturevalue("sessions")
    head, sep, passive_row, *rows = block.text.splitlines()
    passive = 'control.mode="passive"'
    out = [head, sep, "| passive bearing (p-p) | | "
           + " | ".join(f"{s.true_pp_um(a, passive):.1f} um" for a in (25.0, 50.0, 75.0)) + " | |"]
    default = load_rig_config(None, list(QUICK_SETS))[0].control.observer.effort_Pa_per_um
    for row in rows:
        e = row.split("|")[1].replace("*", "").split()[0]
        # The default row's sessions are those of FIGURES (no override: the same cache key).
        sets = () if float(e) == default else (f"control.observer.effort_Pa_per_um={e}",)
        cfg, _ = load_rig_config(None, [*QUICK_SETS, *sets])
        mg = analyse(cfg, rates_hz=[2000.0], valve_tau_s=[5e-3])["margins"]  # the configured 2 kHz and T_sv
        cells = [f"{s.true_pp_um(a, *sets):.1f} um ({s.reduction_pct(a, *sets):.0f} %)" for a in (25.0, 50.0, 75.0)]
        cells.append(f"{s.true_pp_um(50.0, 'loop.rate_hz=5000', *sets):.1f} um "
                     f"({s.reduction_pct(50.0, 'loop.rate_hz=5000', *sets):.0f} %)")
        out.append(f"| {row.split('|')[1].strip()} | {mg['gain_margin_dB']:.1f} dB / {mg['phase_margin_deg']:.0f} deg | "
                   + " | ".join(cells) + " |")
    return "\n".join(out)


@dataclass(frozen=True)
class BlockCheck:
    render: Callable[[pytest.FixtureRequest, Block], str]
    rel: float               #: relative tolerance of every number (plus a unit of its last digit)
    prefix: bool = False     #: the quoted lines may be a part of a longer output
    why: str = ""


#: name -> how a marked table or output is rendered fresh, and how close it must be.
BLOCKS: dict[str, BlockCheck] = {
    # The quick film table moves rigctl analyse's figures by up to 1.9 % (the passive open loop's
    # 124.31 / 126.70 um; everything else within 1 %) against the default table the page quotes.
    "analyse_observer": BlockCheck(_command_output, 0.03, prefix=True),
    "analyse_pid": BlockCheck(_command_output, 0.03, prefix=True),
    "analyse_pid_tuned": BlockCheck(_command_output, 0.03, prefix=True),
    "analyse_pid_default_valve": BlockCheck(_command_output, 0.03, prefix=True),
    # At the weight alone (3 kPa) the quick table's operating point is 4.3 % off (2.989 / 3.117 kPa).
    "analyse_pid_weight": BlockCheck(_command_output, 0.05, prefix=True),
    # Quick studies: the page quotes the quick report's own tables (the same code and sizes).
    "paper_quick_headline": BlockCheck(_report_table("quick_paper_study", "Headline"), 0.01),
    "paper_quick_bearings": BlockCheck(_report_table("quick_paper_study", "Per bearing, paper profile (analysis window; true gap)"), 0.01),
    "identify_quick_estimate": BlockCheck(_report_table("quick_identification", "Estimate"), 0.01),
    "identify_quick_runs": BlockCheck(_report_table("quick_identification", "The runs at the estimate"), 0.01),
    "quality_quick_best": BlockCheck(_report_table("quick_quality_study", "Least Q per (roughness, A_D)"), 0.01),
    # 3 s sessions on the quick table against the page's 6 s full-table runs (seed 2).
    "control_efforts": BlockCheck(_efforts_table, 0.05),
}

BLOCKS_QUOTED = marked_blocks(list(DOCS), ROOT)


def test_every_block_marker_names_a_check_and_every_check_is_quoted():
    names = [b.name for b in BLOCKS_QUOTED]
    assert not sorted(set(names) - set(BLOCKS)), f"block markers without a check: {sorted(set(names) - set(BLOCKS))}"
    assert set(names) == set(BLOCKS), f"block checks quoted nowhere: {sorted(set(BLOCKS) - set(names))}"


@pytest.mark.parametrize("block", BLOCKS_QUOTED, ids=[f"{b.where}: {b.name}" for b in BLOCKS_QUOTED])
def test_a_quoted_table_or_output_is_what_a_fresh_run_gives(request, block):
    check = BLOCKS[block.name]
    problems = differences(block, check.render(request, block), check.rel, check.prefix)
    assert not problems, (f"{block.where} ({block.name}) differs from a fresh run beyond {check.rel:.0%} "
                          "(plus a unit of the last digit): update the documentation\n" + "\n".join(problems))


def test_the_block_comparison_catches_a_changed_figure_or_word_and_not_a_rounded_one():
    quoted = Block("docs/x.md:3", "x", "| gain margin | **16.3 dB** | 86 % less | 3.2e+06 | -0.06 |", 3)
    assert not differences(quoted, "| gain margin | 16.34 dB | 86 % less | 3.24e+06 | -0.06 |", 0.0)
    assert differences(quoted, "| gain margin | 5.1 dB | 86 % less | 3.2e+06 | -0.06 |", 0.03) == [
        "docs/x.md:3: quoted 16.3, a fresh run gives 5.1 (tolerance 0.589)"]
    assert differences(quoted, "| gain margin | 16.3 dB | 86 % more | 3.2e+06 | -0.06 |", 0.03)
    assert differences(quoted, "| gain margin | 16.3 dB | 86 % less | 3.2e+06 | +0.06 |", 0.03)
    assert differences(quoted, "| gain margin | 16.3 dB | 86 % less | 3.2e+06 | -0.06 |\n| one more row |", 0.03)
