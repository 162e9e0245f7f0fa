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
#: Trajectories written to the Fig. 7 CSV at this rate, Hz (the loop runs at 2 kHz).
TRAJECTORY_CSV_HZ = 1000.0
#: "Nearly constant over A_D": spread (max - min) / mean below this.
NEARLY_CONSTANT = 0.15
#: A reduction is "reproduced" within this many percentage points of the paper's.
REPRODUCED_WITHIN = 0.10


@dataclass(frozen=True)
class Plan:
    """Durations of a study, s.

    The PID's integral (Ki/Kp = 2 1/s) settles the mean gap in a few seconds; the
    load's slowest component is 8 Hz (its pattern repeats every 2 pi / (w/10) = 0.126 s
    at 500 rad/s), so a 4 s window holds about 32 periods.
    """

    duration_s: float
    window_s: float
    quick: bool
    skipped: tuple[str, ...] = ()


FULL = Plan(duration_s=12.0, window_s=4.0, quick=False)
QUICK = Plan(duration_s=8.0, window_s=2.0, quick=True, skipped=("taper", "cavitation"))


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
        passive_scale: the passive supply pressure relative to the one that floats the
            unloaded rotor at the set point.
        mean_load: size the passive pressure to float the rotor at the set point under
            its weight plus the mean load A_D (instead of its weight alone).
        new_table: needs its own film table (skipped by --quick).
    """

    key: str
    group: str
    label: str
    sets: tuple[str, ...] = ()
    modes: tuple[str, ...] = ("passive", "active")
    passive_scale: float = 1.0
    mean_load: bool = False
    new_table: bool = False


def variants(gains: tuple[float, float, float], set_point_m: float) -> list[Variant]:
    """The one-at-a-time sensitivity variants around the base configuration."""
    kp, ki, kd = gains

    def g(f: float) -> tuple[str, ...]:
        return (f"control.kp_V_per_mm={kp * f!r}", f"control.ki_V_per_mm_s={ki * f!r}",
                f"control.kd_V_s_per_mm={kd * f!r}")

    def sp(d: float) -> tuple[str, ...]:
        return (f"control.set_point_m={set_point_m + d!r}",)

    return [
        Variant("gains_x0.5", "gains", "gains x 0.5 (= valve gain x 0.5)", g(0.5), ("active",)),
        Variant("gains_x2", "gains", "gains x 2 (= valve gain x 2)", g(2.0), ("active",)),
        Variant("taper_0.3", "taper", "taper fraction 0.3", ("bearing.taper_fraction=0.3",), new_table=True),
        Variant("taper_0.7", "taper", "taper fraction 0.7", ("bearing.taper_fraction=0.7",), new_table=True),
        Variant("full_film", "cavitation", "cavitation: full film (negative pressures kept)",
                ('solver.cavitation="full_film"',), new_table=True),
        Variant("sp_-10um", "set_point", "set point - 10 um", sp(-10e-6)),
        Variant("sp_+10um", "set_point", "set point + 10 um", sp(+10e-6)),
        Variant("ps_-30pct", "passive_pressure", "passive supply pressure - 30 %", (), ("passive",), 0.7),
        Variant("ps_+30pct", "passive_pressure", "passive supply pressure + 30 %", (), ("passive",), 1.3),
        Variant("no_chamber", "chamber", "load capacity without the chamber's pi R_in^2 p_s",
                ("sim.chamber_force=false",)),
    ]
