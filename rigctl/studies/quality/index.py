"""The quality index of a run: friction power loss and stability of the rotor's motion in one number.

The paper (section III) judges an operating point of the bearing by a quality index that
combines minimum friction power loss with stability of the rotor's motion, over
combinations of surface roughness and axial gap, without giving its formula. rigctl
defines it as (lower is better, dimensionless)::

    Q = w_p * N / N_ref + w_s * A / A_ref + P_mixed + P_contact

over the analysis window (the last ``window_s`` seconds of the run):

* ``N``: mean friction power loss, W, sampled at 100 Hz (every ``rate/100``-th frame,
  as the paper samples it and as :mod:`rigctl.data.stats` does);
* ``A``: magnitude of oscillation of the rotor, m: by default (``amplitude="p2p"``) the
  peak-to-peak of the true gap over the window (the paper's "magnitude of
  oscillation"); ``amplitude="rms"`` is the RMS of the gap about the set point instead
  (it also counts a static offset). The true gap is used when the frames carry it (the
  simulated rig), the estimated gap otherwise (hardware);
* ``N_ref`` (W) and ``A_ref`` (m): fixed references, so that Q of different runs and
  studies compare directly. Defaults: 40 W (the paper's bearing near 100 um, 38.7 W
  from ``rigctl model solve``) and 10 um (a tenth of the operating gap);
* ``P_mixed = w_m * max(0, 1 - Lambda / Lambda_min)``: the film parameter
  ``Lambda = h_min / roughness`` (h_min the smallest gap in the window, roughness the
  composite RMS roughness ``bearing.roughness_m``) below ``Lambda_min = 3`` means mixed
  lubrication, where the smooth-film model behind N is optimistic and wear sets in;
  the penalty grows linearly from 0 at Lambda = 3 to ``w_m`` at Lambda = 0;
* ``P_contact = w_c``: once if the surfaces touched (frame ``contact``) or the safety
  monitor tripped anywhere in the run (a tripped run is not an operating point).

Q is a pure function of a run's frames and :class:`QualityParams`; it reads no files.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from rigctl.control.frame import SafetyState

#: Film parameter below which the film is taken as mixed lubrication (as model.film).
MIN_FILM_PARAMETER = 3.0


@dataclass(frozen=True)
class QualityParams:
    """Weights, references and window of the quality index (SI).

    Attributes:
        w_power: weight of the normalised power loss N/N_ref (dimensionless, >= 0).
        w_stability: weight of the normalised oscillation A/A_ref (dimensionless, >= 0).
        power_ref_W: N_ref, W (> 0).
        amplitude_ref_m: A_ref, m (> 0).
        amplitude: "p2p" (peak-to-peak of the gap) or "rms" (RMS of gap minus set point).
        window_s: analysis window, the last ``window_s`` seconds of the run, s (> 0).
        power_sample_hz: sampling rate of the power loss, Hz (the paper's 100 Hz).
        w_mixed: weight of the mixed-lubrication penalty (>= 0).
        min_film_parameter: Lambda below which the film is mixed (> 0).
        w_contact: penalty for contact or a safety trip (>= 0).
    """

    w_power: float = 0.5
    w_stability: float = 0.5
    power_ref_W: float = 40.0
    amplitude_ref_m: float = 10e-6
    amplitude: Literal["p2p", "rms"] = "p2p"
    window_s: float = 4.0
    power_sample_hz: float = 100.0
    w_mixed: float = 1.0
    min_film_parameter: float = MIN_FILM_PARAMETER
    w_contact: float = 10.0

    def __post_init__(self) -> None:
        for name in ("w_power", "w_stability", "w_mixed", "w_contact"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"quality {name} = {v!r}: must be a finite number >= 0")
        for name in ("power_ref_W", "amplitude_ref_m", "window_s", "power_sample_hz", "min_film_parameter"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"quality {name} = {v!r}: must be a finite number > 0")
        if self.amplitude not in ("p2p", "rms"):
            raise ValueError(f"quality amplitude = {self.amplitude!r}: allowed: 'p2p' or 'rms'")
        if self.w_power + self.w_stability <= 0:
            raise ValueError("quality weights w_power and w_stability are both 0: at least one must be > 0")


@dataclass
class QualityResult:
    """The index and its parts (SI; dimensionless terms)."""

    index: float
    power_term: float
    stability_term: float
    mixed_penalty: float
    contact_penalty: float
    power_loss_W: float
    amplitude_m: float
    min_gap_m: float
    film_parameter: float
    mixed_lubrication: bool
    contact: bool
    tripped: bool
    mean_error_m: float
    window_s: float
    params: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("params")
        return d


def quality_index(frames: np.ndarray, roughness_m: float, params: QualityParams | None = None) -> QualityResult:
    """The quality index of a run's frames (structured array of :data:`rigctl.control.frame.DTYPE`).

    Args:
        frames: the run's frames in time order (``open_run(path).frames``).
        roughness_m: composite RMS surface roughness, m (>= 0; 0 = smooth, no penalty).
        params: weights, references and window (default :class:`QualityParams`).

    Raises:
        ValueError: no frames in the window, or a bad roughness.
    """
    p = params or QualityParams()
    if not (math.isfinite(roughness_m) and roughness_m >= 0):
        raise ValueError(f"roughness_m = {roughness_m!r}: must be a finite number >= 0 m")
    if len(frames) == 0:
        raise ValueError("quality index: the run has no frames")
    t = frames["t_s"]
    t_end = float(t[-1])
    win = frames[t >= t_end - p.window_s + 1e-12]
    if len(win) < 2:
        raise ValueError(f"quality index: fewer than 2 frames in the last {p.window_s} s")

    gap = win["true_gap_m"]
    if not np.isfinite(gap).all():  # hardware: the estimate is all there is
        gap = win["gap_m"]
    # 100 Hz power samples: every k-th frame by its period, as rigctl.data.stats does by tick.
    dt = float(np.median(np.diff(win["t_s"])))
    step = max(1, int(round(1.0 / (p.power_sample_hz * dt)))) if dt > 0 else 1
    power = win["power_loss_W"][::step]
    power = power[np.isfinite(power)]
    n_w = float(power.mean()) if power.size else math.nan

    finite = gap[np.isfinite(gap)]
    if finite.size < len(gap):  # a NaN gap is a lost rotor: no amplitude can describe it
        amp = math.inf
    elif p.amplitude == "p2p":
        amp = float(finite.max() - finite.min())
    else:
        amp = float(np.sqrt(np.mean(np.square(finite - win["set_point_m"]))))
    h_min = float(finite.min()) if finite.size else math.nan
    lam = h_min / roughness_m if roughness_m > 0 else math.inf
    if not math.isfinite(h_min):
        lam = 0.0
    mixed = lam < p.min_film_parameter
    contact = bool(np.any(frames["contact"] != 0))
    tripped = bool(np.any(frames["safety"] == SafetyState.TRIPPED))

    power_term = p.w_power * n_w / p.power_ref_W
    stab_term = p.w_stability * amp / p.amplitude_ref_m
    mixed_pen = p.w_mixed * max(0.0, 1.0 - lam / p.min_film_parameter)
    contact_pen = p.w_contact if (contact or tripped) else 0.0
    q = power_term + stab_term + mixed_pen + contact_pen
    if not math.isfinite(q):
        q = math.inf
    return QualityResult(
        index=float(q), power_term=float(power_term), stability_term=float(stab_term),
        mixed_penalty=float(mixed_pen), contact_penalty=float(contact_pen), power_loss_W=n_w,
        amplitude_m=amp, min_gap_m=h_min, film_parameter=float(lam), mixed_lubrication=bool(mixed),
        contact=contact, tripped=tripped, mean_error_m=float(np.nanmean(win["error_m"])),
        window_s=float(win["t_s"][-1] - win["t_s"][0]), params=asdict(p),
    )
