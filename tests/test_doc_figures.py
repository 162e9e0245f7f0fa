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
import functools
import io
import math
import re
import shlex
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from drivers.backends.can import CanConfig, can_budget
from drivers.backends.serial import SerialConfig, serial_budget
from drivers.channels import ChannelMap
from doc_blocks import NUM, Block, differences, marked_blocks, section_table
from model import ModelConfig, Problem, equilibrium as model_equilibrium, solve as model_solve, stiffness_damping
from rigctl.cli import main
from rigctl.data.runs import open_run
from rigctl.operator.check import check_rig
from rigctl.studies.loop.analysis import analyse
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_rig, run_session
from rigctl.studies.sweep import QUICK_SETS

ROOT = Path(__file__).resolve().parents[1]
DOCS = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))
MARKER = re.compile(r"(?P<num>\d+(?:\.\d+)?(?:e[-+]?\d+)?)\s*(?:µm|um|us|kPa|V|%|W|N/um|kN s/m|N|kHz|Hz|1/s|K|ms|s)?\s*"
                    r"<!-- figure: (?P<name>[\w.-]+) -->")
#: Rig time of each checked session, s (the summaries judge from loop.settle_s, 0.5 s).
SECONDS = 3.0
#: The recorded columns whose range over the settled session :meth:`Sessions.range` gives.
RANGE_COLUMNS = ("supply_pressure_Pa", "error_m")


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
                res = run_session(cfg, raw, seed=0, progress=False)
                frames = open_run(res.run_dir).session_frames
                steady = frames[frames["t_s"] >= cfg.loop.settle_s]
                self._cache[key] = {**res.summary, "_range": {c: (float(np.nanmin(steady[c])), float(np.nanmax(steady[c])))
                                                            for c in RANGE_COLUMNS}}
        return self._cache[key]

    def range(self, column: str, *sets: str) -> tuple[float, float]:
        """(least, largest) of a recorded column over the session from loop.settle_s on."""
        return self.summary(*sets)["_range"][column]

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


class Film:
    """The full film model (``model``) at the paper's case (config/paper.toml's defaults): the
    figures docs/model.md and docs/sim.md quote from ``rigctl model solve`` / ``equilibrium``.
    Deterministic, about 0.1-1 s a solve, each run once."""

    ROTOR_KG = 5.5

    @staticmethod
    @functools.lru_cache(maxsize=None)
    def solve(h_um: float = 100.0, p_s_Pa: float = 5000.0, **solver: Any) -> tuple[Any, float, float]:
        """(result, K in N/m, B in N s/m) at land film thickness ``h_um`` and supply pressure ``p_s_Pa``."""
        pr = Problem.from_config(ModelConfig(operating=dict(film_thickness_m=h_um * 1e-6, supply_pressure_Pa=p_s_Pa),
                                             solver=solver))
        res = model_solve(pr)
        k, b = stiffness_damping(pr, res) if not solver else (float("nan"), float("nan"))
        return res, k, b

    @staticmethod
    @functools.lru_cache(maxsize=None)
    def equilibrium_um(load_N: float, p_s_Pa: float = 5000.0) -> float:
        pr = Problem.from_config(ModelConfig(operating=dict(supply_pressure_Pa=p_s_Pa)))
        return model_equilibrium(pr, load_N=load_N).film_thickness_m * 1e6

    @classmethod
    def mode_hz(cls, h_um: float) -> float:
        _, k, _ = cls.solve(h_um)
        return math.sqrt(k / cls.ROTOR_KG) / (2 * math.pi)

    @staticmethod
    def taper_depth_um(r_m: float) -> float:
        b = ModelConfig().bearing
        return r_m * math.tan(math.radians(b.taper_angle_deg)) * b.taper_fraction * 2 * math.pi / b.pads * 1e6


_FILM_FIGURES: dict[str, tuple[Callable[[Sessions], float], float]] = {
    # docs/model.md, "The paper's case" and the geometry; docs/sim.md, "Integration step".
    "paper_pad_load_N": (lambda s: Film.solve()[0].load_N, 0.05),
    "paper_chamber_force_N": (lambda s: Film.solve()[0].chamber_force_N, 0.05),
    "paper_power_loss_W": (lambda s: Film.solve()[0].power_loss_W, 0.05),
    "paper_stiffness_N_per_um": (lambda s: Film.solve()[1] * 1e-6, 0.005),
    "paper_damping_kNs_per_m": (lambda s: Film.solve()[2] * 1e-3, 0.05),
    "paper_max_pressure_kPa": (lambda s: Film.solve()[0].max_pressure_Pa * 1e-3, 0.05),
    "paper_temperature_rise_K": (lambda s: Film.solve()[0].max_temperature_C - ModelConfig().fluid.supply_temperature_C, 0.005),
    "paper_rotor_gap_um": (lambda s: Film.equilibrium_um(54.0), 0.5),
    "taper_depth_r_in_um": (lambda s: Film.taper_depth_um(ModelConfig().bearing.r_in_m), 0.5),
    "taper_depth_r_out_um": (lambda s: Film.taper_depth_um(ModelConfig().bearing.r_out_m), 0.5),
    "paper_mode_hz": (lambda s: Film.mode_hz(100.0), 0.5),
    "paper_damping_ratio": (lambda s: Film.solve()[2] / (2 * math.sqrt(Film.solve()[1] * Film.ROTOR_KG)), 0.05),
    "mode_50um_hz": (lambda s: Film.mode_hz(50.0), 5.0),
    "squeeze_rate_30um_per_s": (lambda s: Film.solve(30.0)[2] / Film.ROTOR_KG, 500.0),
    # The hydrostatic force per Pa of supply pressure: a 2 mm film lifts nothing hydrodynamically.
    "hydrostatic_N_per_Pa": (lambda s: Film.solve(2000.0)[0].total_force_N / 5000.0, 0.05e-3),
    # The unloaded rotor (5.5 kg) at the default initial valve voltage's 2.99 kPa.
    "float_gap_2.99kPa_um": (lambda s: Film.equilibrium_um(Film.ROTOR_KG * 9.81, 2990.0), 0.5),
    # JFO on the paper's bearing at h0 = 30 um: the starved taper against the Reynolds condition.
    "jfo_30um_min_film_fraction": (lambda s: float(Film.solve(30.0, cavitation="jfo")[0].film_fraction.min()), 0.005),
    "jfo_30um_pad_load_N": (lambda s: Film.solve(30.0, cavitation="jfo")[0].load_N, 0.5),
    "reynolds_30um_pad_load_N": (lambda s: Film.solve(30.0)[0].load_N, 0.5),
    "carry_over_0.99_load_change_pct": (lambda s: 100 * abs(Film.solve(carry_over=0.99)[0].load_N / Film.solve()[0].load_N - 1), 0.005),
}


def _drift_vote_s(rate_m_s: float) -> float:
    """docs/safety.md: when a probe drifting at ``rate_m_s`` is voted out, s after the drift
    starts: its filtered deviation (3/4) r (t - tau (1 - exp(-t / tau))) reaches drift_m (the
    configured estimator; tests/rigctl/session/test_faults.py holds a session to it)."""
    est = load_rig_config(None, [])[0].estimator
    move = lambda t: 0.75 * rate_m_s * (t - est.drift_tau_s * (1.0 - math.exp(-t / est.drift_tau_s)))  # noqa: E731
    lo, hi = 0.0, 100.0
    for _ in range(60):
        lo, hi = (lo, (lo + hi) / 2) if move((lo + hi) / 2) >= est.drift_m else ((lo + hi) / 2, hi)
    return hi


def _fault_trip_ms(s: Sessions, fault: str) -> float:
    """ms from the fault's start (0.3 s) to the trip, in tests/rigctl/session/test_faults.py's session."""
    summary = s.summary("loop.duration_s=0.6", f"sim.faults=[{{{fault}, start_s = 0.3}}]")
    return (summary["trip_t_s"] - 0.3) * 1e3


_SAFETY_FIGURES: dict[str, tuple[Callable[[Sessions], float], float]] = {
    "drift_vote_20um_s_s": (lambda s: _drift_vote_s(20e-6), 0.005),
    "drift_vote_100um_s_s": (lambda s: _drift_vote_s(100e-6), 0.005),
    # The estimate carries a quarter of the drift until the vote (quoted as a bound: "under").
    "drift_carried_20um_s_um": (lambda s: 0.25 * 20.0 * _drift_vote_s(20e-6), 0.5),
    "fault_valve_stuck_trip_ms": (lambda s: _fault_trip_ms(s, 'kind = "valve_stuck"'), 1.0),
    "fault_pump_stop_trip_ms": (lambda s: _fault_trip_ms(s, 'kind = "pump_stop"'), 1.5),
}


def _serial(protocol: str, baudrate: float = 2e6, latency_s: float = 0.0) -> Any:
    return serial_budget(SerialConfig(port="loop://", protocol=protocol, baudrate=int(baudrate), reply_latency_s=latency_s))


def _can(bitrate: float = 1e6) -> Any:
    return can_budget(CanConfig(bitrate=int(bitrate)))


def _bytes(budget: Any, name: str | None = None) -> float:
    """A tick's bytes on a serial line (of one message, ``name`` its first word)."""
    msgs = [b for n, b in budget.messages if name is None or n.split()[0] == name]
    return sum(msgs) / 10


#: docs/drivers.md, "Line budgets": closed form, from drivers/line_budget.py and the backends.
_LINE_FIGURES: dict[str, tuple[Callable[[Sessions], float], float]] = {
    "binary_tick_bytes": (lambda s: _bytes(_serial("binary")), 0.0),
    "ascii_tick_bytes": (lambda s: _bytes(_serial("ascii")), 0.0),
    **{f"binary_{n}_bytes": ((lambda s, n=n: _bytes(_serial("binary"), n)), 0.0) for n in ("R", "v", "O", "k")},
    **{f"ascii_{n}_bytes": ((lambda s, n=n: _bytes(_serial("ascii"), n)), 0.0) for n in ("READ", "V", "OUT", "OK")},
    **{f"can_{n}_bits": ((lambda s, n=n: dict(_can().messages)[n]), 0.0) for n in ("SYNC", "GAPS", "AUX", "CMD")},
    "can_tick_bits": (lambda s: _can().bits_per_tick, 0.0),
    "binary_2M_2kHz_pct": (lambda s: 100 * _serial("binary").fraction(2000.0), 0.5),
    "can_1M_2kHz_pct": (lambda s: 100 * _can().fraction(2000.0), 0.5),
    "binary_2M_125us_tick_us": (lambda s: _serial("binary", latency_s=125e-6).tick_time_s * 1e6, 0.5),
    "binary_2M_125us_hz": (lambda s: math.floor(_serial("binary", latency_s=125e-6).highest_rate_hz), 0.0),
    "binary_2M_1ms_hz": (lambda s: math.floor(_serial("binary", latency_s=1e-3).highest_rate_hz), 0.0),
}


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
    # docs/tune.md: the paper's PID gains on config/sim.toml's valve trip the oscillation
    # interlock (0.281 s on the default table, 0.299 s on the quick one).
    "pid_paper_trip_s": (lambda s: s.summary('control.law="pid"')["trip_t_s"], 0.03),
    **_FILM_FIGURES,
    **_SAFETY_FIGURES,
    **_LINE_FIGURES,
    # docs/liveview.md: the default session's ranges that set the viewer's axis labels.
    "supply_pressure_min_kPa": (lambda s: s.range("supply_pressure_Pa")[0] * 1e-3, 1.5),
    "supply_pressure_max_kPa": (lambda s: s.range("supply_pressure_Pa")[1] * 1e-3, 1.5),
    "gap_error_extreme_um": (lambda s: max(abs(v) for v in s.range("error_m")) * 1e6, 1.0),
}


def _headline(row: str, column: int, pick: Callable[[list[float]], float] = min
               ) -> Callable[[pytest.FixtureRequest], float]:
    """A figure of the quick paper study's headline table (the suite's one quick study): the
    numbers of the first row that starts with ``row``, in ``column`` (1 the paper, 2 the paper
    profile, 3 the realizable rig), reduced by ``pick``."""
    def measure(request: pytest.FixtureRequest) -> float:
        out, _ = request.getfixturevalue("quick_paper_study")
        table = section_table((out / "report.md").read_text(), "Headline")
        line = next(ln for ln in table.splitlines() if ln.split("|")[1].strip().startswith(row))  # the first
        return pick([float(x) for x in NUM.findall(line.split("|")[column + 1])])
    return measure


#: Figures of the quick studies the prose quotes (the full study agrees within a point on
#: every reduction, docs/study.md): name -> (measure, tolerance in the figure's unit).
STUDY_FIGURES: dict[str, tuple[Callable[[pytest.FixtureRequest], float], float]] = {
    "paper_profile_best_reduction_pct": (_headline("oscillation (peak-to-peak), best", 2), 1.5),
    "paper_profile_power_reduction_pct": (_headline("friction power loss, mean", 2), 1.5),
    "rig_reduction_min_pct": (_headline("the same at A_D = 25 / 35 / 50 / 75 N", 3, min), 1.5),
    "rig_reduction_max_pct": (_headline("the same at A_D = 25 / 35 / 50 / 75 N", 3, max), 1.5),
    "rig_power_reduction_pct": (_headline("friction power loss, mean", 3), 1.5),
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
    known = set(FIGURES) | set(STUDY_FIGURES)
    unknown = sorted((where, name) for where, name, _ in QUOTED if name not in known)
    assert not unknown, f"markers without a measured figure: {unknown}"
    assert names == known, f"figures quoted nowhere: {sorted(known - names)}"
    for path in DOCS:  # a marker the pattern did not take (no number right before it) is an error too
        text = path.read_text()
        assert text.count("<!-- figure:") == len(MARKER.findall(text)), path


@pytest.fixture(scope="module")
def sessions() -> Sessions:
    return Sessions()


@pytest.mark.parametrize("where, name, value", QUOTED, ids=[f"{w}: {n}" for w, n, _ in QUOTED])
def test_a_quoted_figure_is_what_a_fresh_run_gives(request, where, name, value):
    if name in STUDY_FIGURES:
        measure, tolerance = STUDY_FIGURES[name]
        fresh = measure(request)
    else:
        measure, tolerance = FIGURES[name]
        fresh = measure(request.getfixturevalue("sessions"))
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
        # A row whose margins fall short of the session's thresholds (1e4: 28 deg of phase)
        # runs as the page's command says, with the shortfall accepted.
        sets = () if float(e) == default else (f"control.observer.effort_Pa_per_um={e}",
                                               "control.observer.accept_low_margins=true")
        cfg, _ = load_rig_config(None, [*QUICK_SETS, *sets])
        mg = analyse(cfg, rates_hz=[2000.0], valve_tau_s=[5e-3])["margins"]  # the configured 2 kHz and T_sv
        cells = [f"{s.true_pp_um(a, *sets):.1f} um ({s.reduction_pct(a, *sets):.0f} %)" for a in (25.0, 50.0, 75.0)]
        cells.append(f"{s.true_pp_um(50.0, 'loop.rate_hz=5000', *sets):.1f} um "
                     f"({s.reduction_pct(50.0, 'loop.rate_hz=5000', *sets):.0f} %)")
        out.append(f"| {row.split('|')[1].strip()} | {mg['gain_margin_dB']:.1f} dB / {mg['phase_margin_deg']:.0f} deg | "
                   + " | ".join(cells) + " |")
    return "\n".join(out)


#: docs/control.md's robustness table: A_D = 50 N, 2 kHz, 6 s, seed 2, judged over the last 3 s.
ROBUST_S, ROBUST_LAST_S, ROBUST_SEED = 6.0, 3.0, 2


def _robustness_table(request: pytest.FixtureRequest, block: Block) -> str:
    """docs/control.md's observer law on rigs whose valve differs from the model: each row's
    valve factors from its label ("gain x2.5, time constant x0.5"; "as the model"), a
    virtual-clock session on the quick table as the page's command; the true gap's p-p, the
    mean gap and the share of ticks with the valve command at 0 V over the last 3 s."""
    head, sep, *rows = block.text.splitlines()
    cfg0, _ = load_rig_config(None, [])
    nominal = (float(cfg0.sim["valve_gain_Pa_per_V"]), float(cfg0.sim["valve_time_constant_s"]))
    out = [head, sep]
    for row in rows:
        label = row.split("|")[1].strip()
        m = re.search(r"gain x([\d.]+), time constant x([\d.]+)", label)
        gain, tau = (float(m[1]), float(m[2])) if m else (1.0, 1.0)
        with tempfile.TemporaryDirectory() as d:
            cfg, raw = load_rig_config(None, [*QUICK_SETS, 'loop.clock="virtual"', f"loop.duration_s={ROBUST_S}",
                                              f'recording.root="{d}"', "sim.load.amplitude_N=50",
                                              f"sim.truth.valve_gain_Pa_per_V={nominal[0] * gain!r}",
                                              f"sim.truth.valve_time_constant_s={nominal[1] * tau!r}"])
            res = run_session(cfg, raw, seed=ROBUST_SEED, progress=False)
            frames = open_run(res.run_dir).session_frames
        last = frames[frames["t_s"] >= ROBUST_S - ROBUST_LAST_S]
        true_gap, u = last["true_gap_m"], last["valve_voltage_V"]
        out.append(f"| {label} | {np.ptp(true_gap) * 1e6:.2f} um | {np.mean(true_gap) * 1e6:.2f} um | "
                   f"{100 * np.mean(u <= 1e-9):.1f} % |")
    return "\n".join(out)


def _line_rates_table(request: pytest.FixtureRequest, block: Block) -> str:
    """docs/drivers.md's highest loop rate per protocol and line rate (rounded down, as a
    refusal prints it), from the backends' budgets: a cell the page leaves empty stays empty."""
    head, sep, *rows = block.text.splitlines()
    out = [head, sep]
    for row in rows:
        cells = [c.strip() for c in row.split("|")[1:-1]]
        rate = float(cells[0].replace(" ", ""))
        fresh = [lambda: _serial("binary", rate), lambda: _serial("ascii", rate), lambda: _can(rate)]
        out.append("| " + " | ".join([cells[0], *(f"{math.floor(b().highest_rate_hz)} Hz" if c else ""
                                                  for c, b in zip(cells[1:], fresh))]) + " |")
    return "\n".join(out)


def _ascii_refusal(request: pytest.FixtureRequest, block: Block) -> str:
    """The refusal docs/drivers.md quotes: the ASCII protocol at 115200 bit/s and 2 kHz."""
    first = block.text.splitlines()[0]
    return first + "\nerror: " + _serial("ascii", 115200).refusal(2000.0)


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
    # The same sessions as the page's rows (the quick table, seed 2): deterministic, so tight.
    "control_robustness": BlockCheck(_robustness_table, 0.005),
    # Closed form (drivers/line_budget.py): exact but for the rounding.
    "drivers_line_rates": BlockCheck(_line_rates_table, 0.0),
    "drivers_ascii_refusal": BlockCheck(_ascii_refusal, 0.0),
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
