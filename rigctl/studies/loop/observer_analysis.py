"""``rigctl analyse`` of the observer law, and the figures it prints for every law: the gap's
predicted peak-to-peak under the load, the full-state-feedback bound, the passive bearing.

At the operating point of :func:`model.operating_point.operating_point` (a gap and the
supply pressure that carries the mean load there), the rig is the linear plant
:class:`rigctl.control.observer_design.PlantModel` of the film's K, B and dF/dp_s, the
rotor mass and the valve; the law is the one the rig would run there, designed by
:func:`rigctl.session.law.observer_for` (set point and, with ``--load-N``, design load
moved to the point), closed around that plant (:class:`rigctl.control.observer_loop.ObserverLoop`).

Predicted peak-to-peak: the linear closed loop from rest for :data:`PREDICT_DURATION_S`,
figures over the last :data:`PREDICT_WINDOW_S`, under the configured load less its
long-run mean (``sim.load``: the paper's F(t) by default) and the measurement errors
the simulated rig makes (its probe noise and runout through the gap estimate's weights
on the four probes, its pressure noise): Gaussian, of the configured rms, from numpy's
generator seeded with ``sim.seed`` (not the simulated rig's own sequence: the same
statistics, another draw). ADC quantisation is left out: its steps (8 nm, 1.5 Pa by
default) are well below the noise.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from drivers.base import Rig
from drivers.loads import LoadProfile
from rigctl.control.estimate import probe_xy
from rigctl.control.estimate_kernel import plane_fits
from rigctl.control.observer_design import PlantModel
from rigctl.session.law import observer_for, plant_model
from rigctl.control.observer_loop import ObserverLoop
from rigctl.control.sampled import pole_table
from rigctl.studies.loop.state_feedback_bound import EFFORTS_PA_PER_UM, INTEGRAL_TIME_S, bound

#: Length of the predicted run from rest, s, and the window of its figures (the last seconds), s.
PREDICT_DURATION_S = 4.0
PREDICT_WINDOW_S = 3.0


@dataclass(frozen=True)
class LoadCase:
    """What drives the linear loop on a tick grid of ``period_s``: the load deviation (N, at
    N + 1 ticks), the gap estimate's and the pressure reading's errors (m, Pa, at N ticks)."""

    period_s: float
    load_N: np.ndarray
    gap_error_m: np.ndarray
    pressure_error_Pa: np.ndarray
    settle_ticks: int
    seed: int
    gap_noise_m: float          # rms of the gap estimate's noise, m
    pressure_noise_Pa: float


def estimate_weights(cfg: Any) -> np.ndarray:
    """The gap estimate's weights on the four probes (all healthy): the plane fit's h0 row,
    or the chosen sensor."""
    e = cfg.estimator
    if e.mode == "sensor":
        w = np.zeros(4)
        w[e.sensor - 1] = 1.0
        return w
    pinv, _ = plane_fits(probe_xy(e.probe_angles_deg, e.probe_radius_m))
    return pinv[15, 0].copy()


def load_case(cfg: Any, sim: Any, period_s: float, mean_load_force_N: float,
              duration_s: float = PREDICT_DURATION_S, window_s: float = PREDICT_WINDOW_S) -> LoadCase:
    """The load and measurement errors of ``duration_s`` at ``period_s`` (see module docstring).

    ``mean_load_force_N``: the long-run mean of the external load (the operating point carries it).
    """
    n = int(round(duration_s / period_s))
    t = np.arange(n + 1) * period_s
    speed = cfg.operating.speed_rad_s
    d = LoadProfile(sim.load, speed_rad_s=speed).evaluate(t) - mean_load_force_N
    # A standard normal a tick for each probe and for the pressure sensor.
    z = np.random.default_rng(sim.seed).standard_normal((n, 5))
    weights = estimate_weights(cfg)
    phi = np.radians(np.asarray(sim.probe_angles_deg, dtype=float))
    tk = t[:-1, None]
    runout = sim.runout_m * np.cos(speed * tk - phi[None, :] - sim.runout_phase_rad)
    gap_error = (runout + sim.gap_noise_m * z[:, :4]) @ weights
    return LoadCase(period_s=float(period_s), load_N=d, gap_error_m=gap_error,
                    pressure_error_Pa=sim.pressure_noise_Pa * z[:, 4], settle_ticks=n - int(round(window_s / period_s)),
                    seed=int(sim.seed), gap_noise_m=float(sim.gap_noise_m * np.linalg.norm(weights)),
                    pressure_noise_Pa=float(sim.pressure_noise_Pa))


def rig_plant(op: dict[str, float], sim: Any, valve_tau_s: float | None = None) -> PlantModel:
    """The rig at the operating point ``op`` as the linear plant (SI)."""
    return PlantModel(mass_kg=sim.rotor_mass_kg, stiffness_N_per_m=op["stiffness_N_per_m"],
                      damping_Ns_per_m=op["damping_Ns_per_m"], force_per_Pa_m2=op["force_per_Pa_m2"],
                      valve_gain_Pa_per_V=sim.valve_gain_Pa_per_V,
                      valve_time_constant_s=sim.valve_time_constant_s if valve_tau_s is None else valve_tau_s,
                      gap_m=op["gap_m"])


def point_config(cfg: Any, gap_m: float | None, load_N: float | None) -> Any:
    """``cfg`` with the law designed at the analysed point: the set point moved to ``gap_m``
    and, unless the configuration fixes it, the design load to ``load_N`` (None: unchanged)."""
    c, o = cfg.control, cfg.control.observer
    if load_N is not None and o.design_load_N is None:
        o = o.model_copy(update={"design_load_N": float(load_N)})
    c = c.model_copy(update={"observer": o, **({"set_point_m": float(gap_m)} if gap_m is not None else {})})
    return cfg.model_copy(update={"control": c})


def law_loop(cfg: Any, rig: Rig, design_plant: PlantModel, plant: PlantModel, rate_hz: float) -> ObserverLoop:
    """The observer law the rig would run at ``rate_hz`` around ``plant``, designed from
    ``design_plant`` (:func:`rigctl.session.law.plant_model`), whose valve follows the plant's
    unless ``control.observer.valve_time_constant_s`` fixes it."""
    if cfg.control.observer.valve_time_constant_s is None:
        design_plant = dataclasses.replace(design_plant, valve_time_constant_s=plant.valve_time_constant_s)
    return ObserverLoop(plant, observer_for(cfg, rig, 1.0 / rate_hz, plant=design_plant))


def predicted(loop: ObserverLoop, case: LoadCase) -> dict[str, float]:
    """The law's gap under ``case``: peak-to-peak with and without the measurement errors,
    and the largest gap error (from the operating point, the set point), m, over the window."""
    noisy = loop.simulate(case.load_N, case.gap_error_m, case.pressure_error_Pa)[case.settle_ticks:, 0]
    clean = loop.simulate(case.load_N, 0.0 * case.gap_error_m, 0.0 * case.pressure_error_Pa)[case.settle_ticks:, 0]
    return {"peak_to_peak_m": float(np.ptp(noisy)), "peak_to_peak_noise_free_m": float(np.ptp(clean)),
            "largest_error_m": float(np.max(np.abs(noisy)))}


def bounds(plant: PlantModel, case: LoadCase, efforts: Sequence[float] = EFFORTS_PA_PER_UM) -> dict[str, Any]:
    """The full-state-feedback bound with no and with one sample of output delay."""
    return {"no_delay": bound(plant, case.period_s, 0, case.load_N, case.settle_ticks, efforts),
            "one_sample_delay": bound(plant, case.period_s, 1, case.load_N, case.settle_ticks, efforts),
            "integral_time_s": INTEGRAL_TIME_S}


def reduction(pp_m: float, passive_pp_m: float) -> float:
    """1 - p-p / passive p-p: positive when the active bearing oscillates less."""
    return 1.0 - pp_m / passive_pp_m if passive_pp_m > 0 else math.nan


def observer_figures(cfg: Any, rig: Rig, design_plant: PlantModel, plant: PlantModel, rate_hz: float,
                     case: LoadCase, load_hz: Sequence[float]) -> dict[str, Any]:
    """Margins, poles, |S| and predicted p-p of the observer law around ``plant`` at ``rate_hz``."""
    loop = law_loop(cfg, rig, design_plant, plant, rate_hz)
    out = loop.margins()
    out["sensitivity"] = [float(v) for v in loop.load_sensitivity(np.asarray(load_hz))]
    out.update(predicted(loop, case))
    out["passive_here_peak_to_peak_m"] = float(np.ptp(loop.passive(case.load_N)[case.settle_ticks:]))
    out["poles"] = pole_table(loop.poles(), loop.period_s)
    d = loop.design
    out["design"] = {"plant": dataclasses.asdict(d.plant), "output_delay_ticks": d.output_delay_ticks,
                     "feedback_gains": [float(v) for v in d.k[:3 + d.delay]],
                     "kalman_gains": d.l[:d.n].tolist(), "max_gap_error_m": d.max_gap_error_m,
                     "state_feedback_poles": [abs(complex(p)) for p in d.closed_loop_poles],
                     "observer_poles": [abs(complex(p)) for p in d.observer_poles]}
    return out


def analyse_observer(cfg: Any, rig: Rig, op: dict[str, float], sim: Any, case_at: Callable[[float], LoadCase],
                     rates_hz: Sequence[float], valve_tau_s: Sequence[float], load_hz: Sequence[float],
                     passive_pp_m: float) -> dict[str, Any]:
    """The observer law's figures at the configured rate and valve (``margins``), and its
    ``table`` over ``rates_hz`` x ``valve_tau_s`` (the law redesigned for each) with the
    bound's cheap-control limits beside each row. ``case_at(rate)``: the :class:`LoadCase`
    of a loop rate; ``passive_pp_m``: the passive bearing's p-p the reductions compare with."""
    rate0 = cfg.loop.rate_hz
    design_plant = plant_model(cfg, rig)
    main = observer_figures(cfg, rig, design_plant, rig_plant(op, sim), rate0, case_at(rate0), load_hz)
    main["reduction"] = reduction(main["peak_to_peak_m"], passive_pp_m)
    rows = []
    for rate in rates_hz:
        for tau in valve_tau_s:
            plant = rig_plant(op, sim, tau)
            r = observer_figures(cfg, rig, design_plant, plant, rate, case_at(rate), load_hz)
            del r["poles"], r["design"]
            b = bounds(plant, case_at(rate), efforts=EFFORTS_PA_PER_UM[-1:])
            rows.append({"rate_hz": float(rate), "valve_time_constant_s": float(tau), **r,
                         "reduction": reduction(r["peak_to_peak_m"], passive_pp_m),
                         "bound_no_delay_m": b["no_delay"]["limit_m"],
                         "bound_one_sample_delay_m": b["one_sample_delay"]["limit_m"]})
    return {"margins": main, "table": rows}
