"""What the paper study runs: the load amplitudes, the durations and the sensitivity variants."""
from __future__ import annotations

from dataclasses import dataclass

#: The paper's load amplitudes A_D, N.
AMPLITUDES_N: tuple[float, ...] = (25.0, 35.0, 50.0, 75.0)
#: The amplitude of the sensitivity sweeps, N.
SENSITIVITY_AMPLITUDE_N = 50.0
#: The paper's headline figures: up to 85 % less oscillation, 42 % less friction power loss.
PAPER_OSCILLATION_REDUCTION = 0.85
PAPER_POWER_REDUCTION = 0.42
#: Power loss sampling rate, Hz (the paper's 100 Hz).
POWER_SAMPLE_HZ = 100.0
#: Trajectories written to the Fig. 7 CSV at this rate, Hz.
TRAJECTORY_CSV_HZ = 1000.0
#: Length of Fig. 7's zoom panel, s: about four periods of the load's 0.126 s pattern.
ZOOM_S = 0.5
#: The paper's ATHB: its PID on one probe (the paper profile's cases and the identification's;
#: the realizable rig beside the paper profile runs its own law).
PAPER_PID: tuple[str, ...] = ('control.law="pid"', 'estimator.mode="sensor"')
#: Loop rate of the passive bearing's cases, Hz: its valve voltage is constant, so the loop
#: rate only sets where the plant's substeps end (at 2 and 20 kHz its peak-to-peak and power
#: agree to 0.001 um and 0.1 mW; docs/study.md).
THB_RATE_HZ = 2000.0
#: "Nearly constant over A_D": spread (max - min) / mean below this.
NEARLY_CONSTANT = 0.15
#: A reduction is "reproduced" within this many percentage points of the paper's.
REPRODUCED_WITHIN = 0.10


@dataclass(frozen=True)
class Plan:
    """Durations of a study, s: the paper profile's and the realizable rig's.

    The paper profile's loop gain is high: its mean gap settles with the PID's zero at
    Ki/Kp = 2 1/s, a 0.5 s time constant, within 2 s. The realizable rig's weak loop
    takes a few seconds more. The load's slowest component is 8 Hz (its pattern repeats
    every 2 pi / (w/10) = 0.126 s at 500 rad/s): a 2 s window holds 16 periods, 4 s 32.
    """

    duration_s: float
    window_s: float
    rig_duration_s: float
    rig_window_s: float
    quick: bool


FULL = Plan(duration_s=12.0, window_s=4.0, rig_duration_s=12.0, rig_window_s=4.0, quick=False)
QUICK = Plan(duration_s=4.0, window_s=2.0, rig_duration_s=8.0, rig_window_s=2.0, quick=True)


@dataclass(frozen=True)
class Variant:
    """One assumption changed (or the baseline) at the sensitivity amplitude.

    Attributes:
        key: short name (case folder prefix).
        group: the assumption it probes (``gains``, ``taper``, ``cavitation``,
            ``set_point``, ``passive_pressure``, ``chamber``), or ``baseline``.
        label: what changed, for the report.
        sets: ``--set`` overrides (besides the passive voltage, computed per variant).
        modes: which bearings it changes (the other is the baseline's).
        passive_scale: the THB's supply pressure relative to the configured one.
        quick: runs with --quick too (the others are skipped: a film table of their own, or
            a 20 kHz ATHB case each, and nothing the quick tests need).
    """

    key: str
    group: str
    label: str
    sets: tuple[str, ...] = ()
    modes: tuple[str, ...] = ("passive", "active")
    passive_scale: float = 1.0
    quick: bool = False


def variants(gains: tuple[float, float, float], set_point_m: float) -> list[Variant]:
    """The one-at-a-time sensitivity variants around the paper profile (a set point moves
    only the ATHB: the THB's pressure is the configured one)."""
    kp, ki, kd = gains

    def g(f: float) -> tuple[str, ...]:
        return (f"control.kp_V_per_mm={kp * f!r}", f"control.ki_V_per_mm_s={ki * f!r}",
                f"control.kd_V_s_per_mm={kd * f!r}")

    def sp(d: float) -> tuple[str, ...]:
        return (f"control.set_point_m={set_point_m + d!r}",)

    return [
        Variant("gains_x0.5", "gains", "gains x 0.5 (= valve gain x 0.5)", g(0.5), ("active",)),
        Variant("gains_x2", "gains", "gains x 2 (= valve gain x 2)", g(2.0), ("active",), quick=True),
        Variant("taper_0.3", "taper", "taper fraction 0.3", ("bearing.taper_fraction=0.3",)),
        Variant("taper_0.7", "taper", "taper fraction 0.7", ("bearing.taper_fraction=0.7",)),
        Variant("full_film", "cavitation", "cavitation: full film (negative pressures kept)",
                ('solver.cavitation="full_film"',)),
        Variant("sp_-10um", "set_point", "set point - 10 um", sp(-10e-6), ("active",)),
        Variant("sp_+10um", "set_point", "set point + 10 um", sp(+10e-6), ("active",)),
        Variant("ps_-30pct", "passive_pressure", "passive supply pressure - 30 %", (), ("passive",), 0.7, quick=True),
        Variant("ps_+30pct", "passive_pressure", "passive supply pressure + 30 %", (), ("passive",), 1.3, quick=True),
        Variant("no_chamber", "chamber", "load capacity without the chamber's pi R_in^2 p_s",
                ("sim.chamber_force=false",)),
    ]
