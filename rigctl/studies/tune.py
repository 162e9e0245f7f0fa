"""PID gains tuned on the simulated rig: short virtual-clock sessions and a derivative-free search.

Each evaluation of a gain set (Kp, Ki, Kd in the controller's units: V/mm, V/(mm s),
V s/mm) is one session of the configured loop and simulated rig (the same
:func:`rigctl.session.run.build_loop` as ``rigctl run``) on the virtual clock, under the
configuration's own load profile (``sim.load``), from the rig's initial equilibrium,
with the same noise seed every time (common random numbers: two gain sets differ only
by their gains, and the search is deterministic). Nothing is recorded; frames are
collected in memory.

Objective (dimensionless, lower is better), over the whole session of T seconds::

    J = (1/T) int |e| dt / e_ref                    (or the RMS of e with error="squared")
      + lambda (1/T) int |du/dt| dt / (1 V/s)       control effort: valve activity
      + w_sat * (fraction of time the valve command sits at a limit)
      + w_gm * max(0, GM_min - GM)                  robustness: GM in dB

with e = set point - true gap (m, the rotor's motion, not the sensor's noise and runout),
``e_ref`` = 1 um, u the valve command (V). A session that trips the safety monitor, lets
the surfaces touch, or yields a non-finite value ends at once and scores
``FAIL_SCORE * (2 - t_fail/T)``: worse than any session that survives, and better the
longer it lasted, so the search is pushed back towards stable gains without crashing.

GM is the least linear gain margin of the loop (:class:`rigctl.studies.loop.analysis.LoopModel`, as
``rigctl analyse``) at the set point under the least, the mean and the largest force
the film carries during the load profile; an unstable linearisation counts as at least
GM_min short. Without this term the search runs to gains at the edge of stability,
where the nonlinear rotor sits in a bounded oscillation of some 80 Hz that the error
integral hardly sees (docs/tune.md); ``min_gain_margin_dB = None`` switches it off.

Search: (1) a coarse scan of the start gains scaled together by 0.01, 0.1, 0.32, 3.2, 10 and 100; (2)
Nelder-Mead (scipy) on log10 of the three gains from the best of the scan, initial
simplex steps of half a decade, gains clipped to :data:`LOG_BOUNDS`. The budget counts
sessions run (repeated points are served from a cache and are free).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from scipy.optimize import minimize

from drivers.backends.sim import SimRig
from drivers.channels import ChannelMap
from model.film_table import NoSupplyPressure
from model.operating_point import largest_supply_pressure_Pa, operating_point
from rigctl.config.loading import ConfigError
from rigctl.control.frame import DTYPE, INDEX, SafetyState
from rigctl.config.rig import RigConfig
from rigctl.session.run import build_loop
from rigctl.studies.loop.analysis import film_loads, loop_model
from rigctl.studies.simulated import film_table, sim_config

#: The paper's gains, read per millimetre of gap error (docs/control.md).
PAPER_GAINS = (7.5, 15.0, 0.05)
#: log10 bounds of (Kp V/mm, Ki V/(mm s), Kd V s/mm).
LOG_BOUNDS = ((-3.0, 3.0), (-3.0, 4.0), (-5.0, 1.0))
#: Score of a failed session (trip, contact, NaN), scaled by how early it failed.
FAIL_SCORE = 1e3
#: Scale factors of the coarse scan (applied to all three start gains together).
SCAN_FACTORS = (0.01, 0.1, 10 ** -0.5, 10 ** 0.5, 10.0, 100.0)


@dataclass(frozen=True)
class Objective:
    """The tuning objective's weights (see the module docstring).

    Attributes:
        effort_weight: lambda, per (V/s) of mean |du/dt| (>= 0).
        saturation_weight: w_sat, per unit fraction of time at a valve limit (>= 0).
        error: "abs" (mean |e|) or "squared" (RMS of e).
        error_ref_m: e_ref, m (> 0).
        min_gain_margin_dB: GM_min, dB (None: no robustness term).
        margin_weight: w_gm, per dB short of GM_min (>= 0).
    """

    effort_weight: float = 0.01
    saturation_weight: float = 5.0
    error: str = "abs"
    error_ref_m: float = 1e-6
    min_gain_margin_dB: float | None = 6.0
    margin_weight: float = 2.0

    def __post_init__(self) -> None:
        if self.min_gain_margin_dB is not None and not math.isfinite(self.min_gain_margin_dB):
            raise ConfigError(f"tune min_gain_margin_dB = {self.min_gain_margin_dB!r}: must be a finite number of dB")
        for name in ("effort_weight", "saturation_weight", "margin_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"tune {name} = {v!r}: must be a finite number >= 0")
        if self.error not in ("abs", "squared"):
            raise ConfigError(f"tune error = {self.error!r}: allowed: 'abs' or 'squared'")
        if not (math.isfinite(self.error_ref_m) and self.error_ref_m > 0):
            raise ConfigError(f"tune error_ref_m = {self.error_ref_m!r}: must be > 0 m")


@dataclass
class Evaluation:
    """One session's score and its parts (SI)."""

    gains: tuple[float, float, float]
    J: float
    error_term: float
    effort_term: float
    saturation_term: float
    mean_abs_error_m: float
    rms_error_m: float
    effort_V_per_s: float
    saturated_fraction: float
    peak_to_peak_m: float
    failed: str = ""
    t_end_s: float = 0.0
    gain_margin_dB: float = math.nan
    margin_term: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class TuneResult:
    """The search: the best gains, the start's and the paper's scores, every evaluation."""

    best: Evaluation
    start: Evaluation
    paper: Evaluation
    history: list[Evaluation] = field(default_factory=list)
    sessions: int = 0
    duration_s: float = 0.0
    objective: Objective = field(default_factory=Objective)

    def set_lines(self) -> list[str]:
        """The tuned gains as ``--set`` options, with the law they were tuned for: a session
        of a configuration whose law is the observer would otherwise run that law and
        ignore them."""
        kp, ki, kd = self.best.gains
        return ['--set control.law="pid"', f"--set control.kp_V_per_mm={kp:.4g}",
                f"--set control.ki_V_per_mm_s={ki:.4g}", f"--set control.kd_V_s_per_mm={kd:.4g}"]


def score_frames(cols: np.ndarray, duration_s: float, objective: Objective, failed: str = "",
                 valve_limits_V: tuple[float, float] = (0.0, 10.0), gains: Sequence[float] = (0, 0, 0)
                 ) -> Evaluation:
    """J of a session's frames (structured array of :data:`rigctl.control.frame.DTYPE`).

    Args:
        cols: the frames, in time order.
        duration_s: the session's intended length T, s (a failed one stopped early).
        objective: weights.
        failed: why the session failed ("" if it did not).
        valve_limits_V: the valve command's limits, V (saturation is counted at them).
        gains: recorded with the result.
    """
    g = tuple(float(v) for v in gains)
    nan = math.nan
    t_end = float(cols["t_s"][-1]) if len(cols) else 0.0
    if not failed and len(cols) < 2:
        failed = "no frames"
    gap = cols["true_gap_m"] if len(cols) else np.zeros(0)
    if len(cols) and not np.isfinite(gap).all():
        gap = cols["gap_m"]  # hardware frames carry no true gap
    if not failed and not np.isfinite(gap).all():
        failed = "non-finite gap"
    if failed:
        j = FAIL_SCORE * (2.0 - min(1.0, t_end / duration_s))
        return Evaluation(g, j, nan, nan, nan, nan, nan, nan, nan, nan, failed, t_end)
    e = cols["set_point_m"] - gap
    u = cols["valve_voltage_V"]
    span = float(cols["t_s"][-1] - cols["t_s"][0])
    mean_abs = float(np.mean(np.abs(e)))
    rms = float(np.sqrt(np.mean(e * e)))
    effort = float(np.sum(np.abs(np.diff(u))) / span) if span > 0 else 0.0
    lo, hi = valve_limits_V
    tol = 1e-9 * max(1.0, hi - lo)
    sat = float(np.mean((u <= lo + tol) | (u >= hi - tol)))
    err_term = (mean_abs if objective.error == "abs" else rms) / objective.error_ref_m
    eff_term = objective.effort_weight * effort
    sat_term = objective.saturation_weight * sat
    j = err_term + eff_term + sat_term
    if not math.isfinite(j):
        return Evaluation(g, FAIL_SCORE * 2.0, nan, nan, nan, nan, nan, nan, nan, nan, "non-finite score", t_end)
    return Evaluation(g, float(j), err_term, eff_term, sat_term, mean_abs, rms, effort, sat,
                      float(gap.max() - gap.min()), "", t_end)


class SimEvaluator:
    """Scores gain sets by short virtual-clock sessions of a configuration's simulated rig.

    The film table is loaded once; each evaluation builds a fresh rig around it (so it
    starts from the rig's initial equilibrium with the noise generator at ``seed``) and
    the configuration's own loop (estimator, safety, derivative filter, valve limits).
    """

    def __init__(self, cfg: RigConfig, duration_s: float, objective: Objective | None = None,
                 seed: int | None = None, progress: Any = True) -> None:
        sim = sim_config(cfg, needs="rigctl tune runs on the simulated rig only", seed=seed)
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ConfigError(f"--duration {duration_s!r}: must be a positive number of seconds")
        # rigctl tune tunes the PID: its sessions run it whatever law the configuration names.
        self.cfg = cfg.model_copy(update={
            "control": cfg.control.model_copy(update={"mode": "active", "law": "pid"}),
            "loop": cfg.loop.model_copy(update={"clock": "virtual", "duration_s": float(duration_s)}),
        })
        self.duration_s = float(duration_s)
        self.objective = objective or Objective()
        self.sim_config = sim
        self.table = film_table(cfg, sim, progress)
        self.sessions = 0
        self.operating_points = self._operating_points() if self.objective.min_gain_margin_dB is not None else []

    def _operating_points(self) -> list[dict[str, float]]:
        """Linearisations at the set point under the least, mean and largest film force of the load."""
        c = self.cfg.control
        chamber_off = 0.0 if self.sim_config.chamber_force else self.cfg.bearing.chamber_area_m2
        p_max = largest_supply_pressure_Pa(self.sim_config.valve_gain_Pa_per_V, self.sim_config.valve_max_V, c.valve_max_V)
        ops = []
        for load in sorted(set(film_loads(self.sim_config, self.cfg.operating.speed_rad_s))):
            try:
                ops.append(operating_point(self.table, c.set_point_m, load, chamber_off, p_max).as_dict())
            except NoSupplyPressure:
                pass  # no supply pressure holds the set point under this load: nothing to linearise
        return ops

    def gain_margin_dB(self, gains: Sequence[float]) -> tuple[float, bool]:
        """Least linear gain margin over the operating points, dB, and whether all are stable."""
        gm, stable = math.inf, True
        for op in self.operating_points:
            m = loop_model(op, self.sim_config, gains, self.cfg.control.derivative_filter_s, self.cfg.loop.rate_hz)
            r = m.margins()
            gm = min(gm, r["gain_margin_dB"])
            stable = stable and r["stable"]
        return gm, stable

    def frames(self, gains: Sequence[float]) -> tuple[np.ndarray, str]:
        """Run one session with ``gains``; its frames and why it failed ("" if it did not)."""
        kp, ki, kd = (float(v) for v in gains)
        cfg = self.cfg.model_copy(update={"control": self.cfg.control.model_copy(
            update={"kp_V_per_mm": kp, "ki_V_per_mm_s": ki, "kd_V_s_per_mm": kd})})
        channel_map = ChannelMap(cfg.channels)
        rig = SimRig(self.sim_config, channel_map, model_config=cfg.model_part(), table=self.table)
        rows: list[tuple] = []
        why = [""]
        i_s, i_c, i_g = INDEX["safety"], INDEX["contact"], INDEX["true_gap_m"]
        loop_ref: list[Any] = []

        def publish(frame: tuple) -> None:
            rows.append(frame)
            if why[0]:
                return
            if frame[i_s] == SafetyState.TRIPPED:
                why[0] = "safety trip"
            elif frame[i_c]:
                why[0] = "contact"
            elif not math.isfinite(frame[i_g]):
                why[0] = "non-finite gap"
            if why[0]:
                loop_ref[0].stop()  # an unstable gain set: no need to watch the safe state

        self.sessions += 1
        try:
            loop = build_loop(cfg, rig, channel_map, publish, None)
            loop_ref.append(loop)
            loop.run(self.duration_s)
        except Exception as e:  # a diverging plant must score badly, not end the search
            why[0] = why[0] or f"{type(e).__name__}: {e}"
        finally:
            rig.close()
        cols = np.array(rows, dtype=DTYPE) if rows else np.zeros(0, dtype=DTYPE)
        return cols, why[0]

    def __call__(self, gains: Sequence[float]) -> Evaluation:
        cols, why = self.frames(gains)
        c = self.cfg.control
        ev = score_frames(cols, self.duration_s, self.objective, why, (c.valve_min_V, c.valve_max_V), gains)
        o = self.objective
        if o.min_gain_margin_dB is not None and self.operating_points:
            gm, stable = self.gain_margin_dB(gains)
            short = max(0.0, o.min_gain_margin_dB - gm)
            if not stable:
                short = max(short, o.min_gain_margin_dB, 1.0)
            ev.gain_margin_dB = gm
            ev.margin_term = o.margin_weight * short
            ev.J += ev.margin_term
        return ev


class _BudgetSpent(Exception):
    pass


def _to_x(gains: Sequence[float]) -> np.ndarray:
    x = np.array([math.log10(max(float(g), 10 ** lo)) for g, (lo, _) in zip(gains, LOG_BOUNDS)])
    return _clip(x)


def _clip(x: np.ndarray) -> np.ndarray:
    return np.array([min(max(v, lo), hi) for v, (lo, hi) in zip(x, LOG_BOUNDS)])


def _gains(x: np.ndarray) -> tuple[float, float, float]:
    # 4 significant digits: the gains written as --set lines are the gains that were scored.
    return tuple(float(f"{10 ** v:.4g}") for v in _clip(np.asarray(x, float)))  # type: ignore[return-value]


def tune(evaluate: Callable[[Sequence[float]], Evaluation], start: Sequence[float], budget: int = 40,
         scan: bool = True, on_eval: Callable[[Evaluation, int], Any] | None = None) -> tuple[Evaluation, list[Evaluation], int]:
    """Minimise J over (Kp, Ki, Kd) from ``start`` with at most ``budget`` sessions.

    Returns the best evaluation, every evaluation in order, and the sessions run.
    """
    if not (isinstance(budget, int) and budget >= 1):
        raise ConfigError(f"--budget {budget!r}: must be a positive integer (sessions)")
    for name, g in zip(("Kp", "Ki", "Kd"), start):
        if not (math.isfinite(g) and g >= 0):
            raise ConfigError(f"--start {name} = {g!r}: gains must be finite and >= 0")
    cache: dict[tuple[float, float, float], Evaluation] = {}
    history: list[Evaluation] = []

    def ev(gains: tuple[float, float, float]) -> Evaluation:
        if gains in cache:
            return cache[gains]
        if len(cache) >= budget:
            raise _BudgetSpent
        r = evaluate(gains)
        cache[gains] = r
        history.append(r)
        if on_eval is not None:
            on_eval(r, len(cache))
        return r

    x0 = _to_x(start)
    start_ev = ev(_gains(x0))
    best = start_ev
    try:
        if scan:
            for f in SCAN_FACTORS:
                r = ev(_gains(x0 + math.log10(f)))
                if r.J < best.J:
                    best = r
        xb = _to_x(best.gains)
        simplex = np.vstack([xb] + [xb + 0.5 * np.eye(3)[i] for i in range(3)])
        minimize(lambda x: ev(_gains(x)).J, xb, method="Nelder-Mead",
                 options={"initial_simplex": simplex, "maxfev": 10 * budget, "xatol": 0.01, "fatol": 1e-3})
    except _BudgetSpent:
        pass
    best = min(history, key=lambda r: r.J)
    return best, history, len(cache)


def run_tune(cfg: RigConfig, *, start: Sequence[float] | None = None, duration_s: float = 4.0, budget: int = 40,
             objective: Objective | None = None, seed: int | None = None, scan: bool = True,
             progress: Any = True, on_eval: Callable[[Evaluation, int], Any] | None = None) -> TuneResult:
    """Tune the PID of ``cfg`` on its simulated rig under its load profile.

    Args:
        cfg: the configuration (its gains are the default start).
        start: the starting gains (Kp V/mm, Ki V/(mm s), Kd V s/mm).
        duration_s: length of each session, s.
        budget: sessions for the search (the paper's gains are scored once more, outside it).
        objective: the objective's weights.
        seed: noise seed of every session (default the configuration's).
        scan: run the coarse scan before Nelder-Mead.
        progress: the film table build's progress.
        on_eval: called with each new evaluation and the count so far.
    """
    c = cfg.control
    start = tuple(start) if start is not None else (c.kp_V_per_mm, c.ki_V_per_mm_s, c.kd_V_s_per_mm)
    if len(start) != 3:
        raise ConfigError(f"--start {start}: give three gains KP KI KD")
    evaluator = SimEvaluator(cfg, duration_s, objective, seed, progress)
    best, history, n = tune(evaluator, start, budget, scan, on_eval)
    start_ev = history[0]
    paper = next((h for h in history if h.gains == PAPER_GAINS), None) or evaluator(PAPER_GAINS)
    return TuneResult(best, start_ev, paper, history, n, float(duration_s), evaluator.objective)
