"""The paper's claims as numbers, and the weighted least-squares objective over them.

Section III of the paper compares the passive bearing (THB) and the active one (ATHB)
under its load F(t) at A_D = 25, 35, 50, 75 N; section V sums it up. Each claim becomes
one measured quantity of the two bearings' figures over A_D (the magnitude of
oscillation, peak-to-peak of the gap, and the mean friction power loss; see
:mod:`rigctl.studies.paper.physics`), a target and a tolerance:

==========================  ==================================================  ==========  =========
claim                       measured                                            target      tolerance
==========================  ==================================================  ==========  =========
athb_stable                 largest fraction of the window the ATHB's valve     = 0         0.02
                            sits at a limit, over A_D
oscillation_up_to           best reduction of the peak-to-peak over A_D         = 0.85      0.025
oscillation_more_than       mean reduction of the peak-to-peak over A_D         >= 0.80     0.025
athb_oscillation_constant   ATHB's growth over A_D / THB's growth (p-p, m/m)    = 0         0.25
thb_oscillation_grows       THB's smallest step in p-p between A_D / its mean   >= 0        0.05
power_less                  mean reduction of the power loss over A_D           = 0.42      0.025
athb_power_constant         ATHB's power spread (max - min) / mean              = 0         0.05
thb_power_grows             THB's smallest step in power between A_D / mean     >= 0        0.05
==========================  ==================================================  ==========  =========

A residual is (measured - target) / tolerance for an equality and
min(0, (measured - target) / tolerance) for a lower bound (only a shortfall counts); the objective is the sum of the
squared residuals, J (weights 1 / tolerance^2). The tolerances are the resolution of the
paper's wording: its percentages are whole numbers quoted as headline figures (2.5
percentage points); "practically constant" magnitude is read as the ATHB growing by less
than a quarter of what the THB grows over the same amplitudes (the paper contrasts the
two: "with a practically constant magnitude in the case of an ATHB, magnitude ...
increases in the case of a passive THB"); "constant" power as a spread within 5 %; the
trajectories "considered stable" as an ATHB whose valve does not run into its limits (a loop
near its stability limit settles into a limit cycle, the valve bouncing between 0 V and
10 V, and its magnitude no longer follows the load).
Where the paper's 42 % sits over A_D it does not say: the mean over the four amplitudes
is used, as in ``rigctl study paper``.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, Mapping, Sequence

import numpy as np

from rigctl.studies.paper.plan import AMPLITUDES_N

__all__ = ["AMPLITUDES_N", "CLAIM_KEYS", "PAPER_CLAIMS", "Claim", "measured", "objective", "residuals", "with_targets"]


@dataclass(frozen=True)
class Claim:
    """One claim of the paper as a number.

    Attributes:
        key: short name.
        words: the paper's words.
        where: the paper's section.
        measured: what is computed from the figures, in words.
        kind: ``equal`` (target value) or ``at_least`` (a lower bound).
        target: the paper's value (a fraction for reductions).
        tolerance: the residual's unit (its weight is 1 / tolerance^2).
    """

    key: str
    words: str
    where: str
    measured: str
    kind: Literal["equal", "at_least"]
    target: float
    tolerance: float


PAPER_CLAIMS: tuple[Claim, ...] = (
    Claim("athb_stable", "the resulting trajectories are considered stable", "III",
          "largest fraction of the analysis window with the ATHB's valve at a limit, over A_D", "equal", 0.0, 0.02),
    Claim("oscillation_up_to", "decrease of magnitude by the ATHB in this case is up to 85 %", "III",
          "best reduction of the peak-to-peak over A_D", "equal", 0.85, 0.025),
    Claim("oscillation_more_than", "a more than 80 % decrease of amplitude of vibration", "V",
          "mean reduction of the peak-to-peak over A_D", "at_least", 0.80, 0.025),
    Claim("athb_oscillation_constant", "with a practically constant magnitude in the case of an ATHB", "III",
          "ATHB's growth of the peak-to-peak from the smallest to the largest over A_D, over the THB's",
          "equal", 0.0, 0.25),
    Claim("thb_oscillation_grows", "magnitude of oscillations ... increases in the case of a passive THB", "III",
          "THB's smallest step of the peak-to-peak between successive A_D, over its mean", "at_least", 0.0, 0.05),
    Claim("power_less", "a 42 % decrease in the case of the ATHB", "III",
          "mean reduction of the friction power loss over A_D", "equal", 0.42, 0.025),
    Claim("athb_power_constant", "the value of power loss remains constant in the whole range", "III",
          "ATHB's power loss spread (max - min) / mean over A_D", "equal", 0.0, 0.05),
    Claim("thb_power_grows", "in the THB the power loss increases with the increase of the amplitude", "III",
          "THB's smallest step of the power loss between successive A_D, over its mean", "at_least", 0.0, 0.05),
)

CLAIM_KEYS: tuple[str, ...] = tuple(c.key for c in PAPER_CLAIMS)


def with_targets(targets: Mapping[str, float], claims: Sequence[Claim] = PAPER_CLAIMS) -> tuple[Claim, ...]:
    """The claims with some targets replaced (e.g. values computed on a known configuration).

    Raises ``ValueError`` naming an unknown key.
    """
    known = {c.key for c in claims}
    for k in targets:
        if k not in known:
            raise ValueError(f"claim {k!r}: unknown; allowed: {', '.join(sorted(known))}")
    return tuple(replace(c, target=float(targets[c.key])) if c.key in targets else c for c in claims)


def _range(x: np.ndarray) -> np.ndarray:
    return x.max(axis=-1) - x.min(axis=-1)


def _min_step(x: np.ndarray) -> np.ndarray:
    return np.diff(x, axis=-1).min(axis=-1) / x.mean(axis=-1)


def measured(thb_pp_m: np.ndarray, thb_power_W: np.ndarray, athb_pp_m: np.ndarray,
             athb_power_W: np.ndarray, athb_saturated: np.ndarray | float = 0.0) -> dict[str, np.ndarray]:
    """Each claim's measured quantity from the two bearings' figures over A_D.

    Every argument is an array whose last axis runs over the amplitudes in increasing
    order (leading axes broadcast: one call evaluates a whole grid of parameters);
    ``athb_saturated`` is the fraction of each ATHB run's window with its valve at a
    limit. NaN (a tripped run) makes the quantities it enters NaN.
    """
    tp, tw = np.asarray(thb_pp_m, float), np.asarray(thb_power_W, float)
    ap, aw = np.asarray(athb_pp_m, float), np.asarray(athb_power_W, float)
    tp, tw, ap, aw, sat = np.broadcast_arrays(tp, tw, ap, aw, np.asarray(athb_saturated, float))
    osc = 1.0 - ap / tp
    with np.errstate(divide="ignore", invalid="ignore"):
        return {
            "athb_stable": np.where(np.isnan(ap).any(axis=-1), np.nan, sat.max(axis=-1)),
            "oscillation_up_to": osc.max(axis=-1),
            "oscillation_more_than": osc.mean(axis=-1),
            "athb_oscillation_constant": _range(ap) / _range(tp),
            "thb_oscillation_grows": _min_step(tp),
            "power_less": (1.0 - aw / tw).mean(axis=-1),
            "athb_power_constant": _range(aw) / aw.mean(axis=-1),
            "thb_power_grows": _min_step(tw),
        }


def residuals(values: Mapping[str, np.ndarray], claims: Sequence[Claim] = PAPER_CLAIMS) -> dict[str, np.ndarray]:
    """Weighted residuals, (measured - target) / tolerance (a lower bound: only a shortfall, negative)."""
    out = {}
    for c in claims:
        v = np.asarray(values[c.key], float)
        r = (v - c.target) / c.tolerance
        out[c.key] = r if c.kind == "equal" else np.where(np.isnan(v), np.nan, np.minimum(r, 0.0))
    return out


def objective(res: Mapping[str, np.ndarray]) -> np.ndarray:
    """J = sum of the squared residuals (NaN where any claim cannot be evaluated)."""
    return sum(np.square(np.asarray(r, float)) for r in res.values())
