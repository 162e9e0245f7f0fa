"""Linear analysis of the active bearing's gap loop at an operating point.

The loop, linearised about an equilibrium (all SI):

    PID      C(s) = g (Kp + Ki/s + Kd s/(tau_d s + 1))        [V/m], g = error scale (1e6: gains per um)
    valve    V(s) = K_sv / (T_sv s + 1)                          [Pa/V]    equation (4)
    chamber  A    = dF/dp_s of the film + chamber                 [N/Pa]
    rotor    P(s) = 1 / (m s^2 + B s + K)                         [m/N]     equation (3), K, B of the film
    sampling D(s) = exp(-s T_d), T_d = 1.5 loop periods (zero-order hold + one tick of computation)

Open loop L(s) = C V A P D. Gain and phase margins from the frequency response; the
closed-loop poles from the rational part with a second-order Pade approximant of the
delay.

The operating point is a gap h (the set point by default) and the supply pressure p_s
that carries the rotor's mean load there: weight plus the mean of the configured
external load (``sim.load``; the paper's F(t) has mean -A_D, pressing the rotor).
The film table the simulated rig integrates gives, at (h, p_s, hdot = 0), the film's
stiffness K = -dF/dh, damping B = -dF/dhdot and dF/dp_s (with the chamber's share
taken off when ``sim.chamber_force = false``, as the rig does); with the valve
(K_sv, T_sv), the rotor mass, the loop's sampling delay (1.5 periods) and the PID
(gains per mm of gap error, 1 ms derivative filter by default) they make
:class:`LoopModel`, whose closed-loop poles, gain and phase margins and
sensitivity |S| = |1/(1+L)| at the paper's load frequencies (w/20pi and 3w/20pi Hz:
8.0 and 23.9 Hz at 500 rad/s) are printed, with a table of how the margins change with
the loop rate and T_sv.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from drivers.channels import ChannelMap
from drivers.loads import LoadProfile
from model.film_table import NoSupplyPressure
from model.operating_point import largest_supply_pressure_Pa, operating_point
from rigctl.config.loading import ConfigError
from rigctl.control.pid import ERROR_SCALE_PER_MM
from rigctl.session.run import build_rig
from rigctl.studies.loop.observer_analysis import (
    PREDICT_DURATION_S, PREDICT_WINDOW_S, LoadCase, analyse_observer, bounds, load_case, point_config, reduction,
    rig_plant,
)
from rigctl.studies.loop.passive_reference import passive_bearing
from rigctl.studies.simulated import film_table, sim_config


@dataclass(frozen=True)
class LoopModel:
    """Parameters of the linearised loop (SI; PID gains in the controller's units)."""

    mass_kg: float
    stiffness_N_per_m: float
    damping_Ns_per_m: float
    force_per_Pa_m2: float
    valve_gain_Pa_per_V: float
    valve_time_constant_s: float
    kp: float
    ki: float
    kd: float
    derivative_filter_s: float = 1e-3
    error_scale: float = 1e3  # gains per mm of gap error, as the rig's configuration
    loop_rate_hz: float = 2000.0

    @property
    def delay_s(self) -> float:
        return 1.5 / self.loop_rate_hz

    def open_loop(self, w: np.ndarray) -> np.ndarray:
        """L(j w) at angular frequencies ``w``, rad/s."""
        s = 1j * np.asarray(w, dtype=float)
        g = self.error_scale
        c = g * (self.kp + self.ki / s + self.kd * s / (self.derivative_filter_s * s + 1.0))
        v = self.valve_gain_Pa_per_V / (self.valve_time_constant_s * s + 1.0)
        p = 1.0 / (self.mass_kg * s**2 + self.damping_Ns_per_m * s + self.stiffness_N_per_m)
        return c * v * self.force_per_Pa_m2 * p * np.exp(-s * self.delay_s)

    def _polys(self) -> tuple[np.ndarray, np.ndarray]:
        """Numerator and denominator of L(s) (delay by Pade(2)), highest power first."""
        g, tf = self.error_scale, self.derivative_filter_s
        # C(s) = g [ (Kp s + Ki)(tf s + 1) + Kd s^2 ] / (s (tf s + 1))
        c_num = g * np.polyadd(np.polymul([self.kp, self.ki], [tf, 1.0]), [self.kd, 0.0, 0.0])
        c_den = np.polymul([1.0, 0.0], [tf, 1.0])
        v_num = [self.valve_gain_Pa_per_V * self.force_per_Pa_m2]
        v_den = [self.valve_time_constant_s, 1.0]
        p_den = [self.mass_kg, self.damping_Ns_per_m, self.stiffness_N_per_m]
        t = self.delay_s
        d_num = [t * t / 12.0, -t / 2.0, 1.0]
        d_den = [t * t / 12.0, t / 2.0, 1.0]
        num = np.polymul(np.polymul(c_num, v_num), d_num)
        den = np.polymul(np.polymul(np.polymul(c_den, v_den), p_den), d_den)
        return num, den

    def closed_loop_poles(self) -> np.ndarray:
        """Poles of L/(1+L), rad/s (Pade(2) for the delay)."""
        num, den = self._polys()
        return np.roots(np.polyadd(den, num))

    def margins(self) -> dict[str, float]:
        """Gain margin (dB), phase margin (deg), their frequencies (Hz), and stability."""
        w = np.logspace(-1, 6, 200_000)
        lw = self.open_loop(w)
        mag = np.abs(lw)
        phase = np.unwrap(np.angle(lw))
        out = {"gain_margin_dB": math.inf, "phase_crossover_Hz": math.nan,
               "phase_margin_deg": math.nan, "gain_crossover_Hz": math.nan}
        cross = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
        if cross.size:
            k = cross[-1]
            out["gain_crossover_Hz"] = float(w[k] / (2 * math.pi))
            # 180 deg plus the phase at crossover, wrapped to (-180, 180].
            out["phase_margin_deg"] = float((math.degrees(phase[k]) + 360.0) % 360.0 - 180.0)
        ph = np.degrees(phase)
        pc = np.nonzero(np.diff(np.floor((ph + 180.0) / 360.0)) != 0)[0]
        if pc.size:
            gms = [(-20 * math.log10(mag[k]), w[k]) for k in pc]
            gm, wk = min(gms, key=lambda x: x[0])
            out["gain_margin_dB"] = float(gm)
            out["phase_crossover_Hz"] = float(wk / (2 * math.pi))
        poles = self.closed_loop_poles()
        out["stable"] = bool(np.all(poles.real < 0))
        out["slowest_pole_Hz"] = float(np.min(np.abs(poles)) / (2 * math.pi))
        dominant = poles[np.argmax(poles.real)]
        out["dominant_pole_damping"] = float(-dominant.real / abs(dominant)) if abs(dominant) > 0 else math.nan
        return out


def design_point(table: Any, h_m: float, load_N: float, chamber_off_m2: float, p_max_Pa: float) -> dict[str, float]:
    """:func:`model.operating_point.operating_point` as the analysis's fields (SI), its
    :class:`~model.film_table.NoSupplyPressure` as the ``--gap-um`` / ``--load-N`` to change.

    Raises:
        ConfigError: no supply pressure in [0, p_max_Pa] carries the load at this gap.
    """
    try:
        return operating_point(table, h_m, load_N, chamber_off_m2, p_max_Pa).as_dict()
    except NoSupplyPressure as e:
        if e.too_much_at_zero:
            raise ConfigError(
                f"--gap-um {h_m * 1e6:g}: the film alone carries {e.force_at_zero_N:.4g} N there at zero supply "
                f"pressure, more than the load {load_N:.4g} N; no supply pressure holds this gap (choose a larger "
                "load, --load-N, or a larger gap)") from None
        raise ConfigError(
            f"--gap-um {h_m * 1e6:g}: even the valve's full {p_max_Pa / 1e3:g} kPa carries only "
            f"{e.force_at_max_N:.4g} N < the load {load_N:.4g} N there (choose a smaller gap or a smaller load)"
        ) from None


def film_loads(sim: Any, speed_rad_s: float) -> tuple[float, float, float]:
    """The force the film carries under ``sim.load``: (least, mean, largest), N.

    Weight minus the external load (negative presses the rotor), over 200 periods of the
    paper's slowest load component (w/10 rad/s), so its mean is the long-run mean.
    """
    t = np.linspace(0.0, 200.0 * 2 * math.pi * 10 / speed_rad_s, 200_001)
    f = sim.rotor_mass_kg * sim.gravity_m_s2 - LoadProfile(sim.load, speed_rad_s=speed_rad_s).evaluate(t)
    return float(f.min()), float(f.mean()), float(f.max())


def loop_model(op: dict[str, float], sim: Any, gains: Sequence[float], derivative_filter_s: float,
               rate_hz: float, valve_tau_s: float | None = None) -> Any:
    """:class:`rigctl.studies.loop.analysis.LoopModel` of an operating point (from :func:`design_point`)."""
    kp, ki, kd = (float(g) for g in gains)
    return LoopModel(mass_kg=sim.rotor_mass_kg, stiffness_N_per_m=op["stiffness_N_per_m"],
                     damping_Ns_per_m=op["damping_Ns_per_m"], force_per_Pa_m2=op["force_per_Pa_m2"],
                     valve_gain_Pa_per_V=sim.valve_gain_Pa_per_V,
                     valve_time_constant_s=sim.valve_time_constant_s if valve_tau_s is None else valve_tau_s,
                     kp=kp, ki=ki, kd=kd, derivative_filter_s=derivative_filter_s,
                     error_scale=ERROR_SCALE_PER_MM, loop_rate_hz=rate_hz)


def analyse(cfg: Any, *, gap_m: float | None = None, load_N: float | None = None,
            gains: Sequence[float] | None = None, rates_hz: Sequence[float] = (500, 1000, 2000, 5000),
            valve_tau_s: Sequence[float] = (2e-3, 5e-3, 10e-3), progress: bool = False) -> dict[str, Any]:
    """The linear analysis of a configuration's loop at an operating point (SI).

    The configured law's figures (``control.law``: the PID's of :class:`LoopModel`, the
    observer law's of :mod:`rigctl.studies.loop.observer_analysis`), and for every law the
    full-state-feedback bound and the passive bearing as the rig runs it, with the
    reductions of the gap's peak-to-peak against it.
    """
    sim = sim_config(cfg, needs="rigctl analyse linearises the simulated rig's film")
    table = film_table(cfg, sim, progress)
    h = float(cfg.control.set_point_m if gap_m is None else gap_m)
    h_lo, h_hi = float(table.h_m[0]), float(table.h_m[-1])
    if not (h_lo <= h <= h_hi):
        raise ConfigError(f"--gap-um {h * 1e6:g}: allowed {h_lo * 1e6:g} .. {h_hi * 1e6:g} um (the film table's range)")
    speed = cfg.operating.speed_rad_s
    weight = sim.rotor_mass_kg * sim.gravity_m_s2
    mean_film_load = film_loads(sim, speed)[1]
    load_given = load_N
    if load_N is None:
        load_N = mean_film_load
    if not (math.isfinite(load_N) and load_N > 0):
        raise ConfigError(f"--load-N {load_N:g}: must be a positive force in N (the film pushes, it cannot pull)")
    if gains is not None:
        if cfg.control.law != "pid":
            raise ConfigError(f"--gains: the PID's gains, but control.law = {cfg.control.law!r} "
                              "(analyse the PID with --set control.law=pid)")
        if min(gains) < 0 or not all(math.isfinite(g) for g in gains):
            raise ConfigError(f"--gains {' '.join(f'{g:g}' for g in gains)}: gains must be finite and >= 0")
    chamber_off = 0.0 if sim.chamber_force else cfg.bearing.chamber_area_m2
    p_max = largest_supply_pressure_Pa(sim.valve_gain_Pa_per_V, sim.valve_max_V, cfg.control.valve_max_V)
    op = design_point(table, h, float(load_N), chamber_off, p_max)
    load_hz = (speed / (20 * math.pi), 3 * speed / (20 * math.pi))
    rate0 = cfg.loop.rate_hz

    channel_map = ChannelMap(cfg.channels)
    rig = build_rig(cfg, channel_map)
    cases: dict[float, LoadCase] = {}

    def case_at(rate: float) -> LoadCase:
        if rate not in cases:
            cases[rate] = load_case(cfg, sim, 1.0 / rate, weight - mean_film_load)
        return cases[rate]

    passive = passive_bearing(rig, channel_map, cfg.control.passive_valve_voltage_V, sim.valve_gain_Pa_per_V,
                              1.0 / rate0, PREDICT_DURATION_S, PREDICT_WINDOW_S)
    bound = bounds(rig_plant(op, sim), case_at(rate0))
    c0 = case_at(rate0)
    k, b, m = op["stiffness_N_per_m"], op["damping_Ns_per_m"], sim.rotor_mass_kg
    out: dict[str, Any] = {
        "law": cfg.control.law,
        "operating_point": {**op, "valve_voltage_V": op["supply_pressure_Pa"] / sim.valve_gain_Pa_per_V,
                            "rotor_mass_kg": m, "weight_N": weight,
                            "natural_frequency_Hz": math.sqrt(k / m) / (2 * math.pi) if k > 0 else math.nan,
                            "damping_ratio": b / (2 * math.sqrt(k * m)) if k > 0 else math.nan},
        "valve": {"gain_Pa_per_V": sim.valve_gain_Pa_per_V, "time_constant_s": sim.valve_time_constant_s},
        "loop_rate_hz": rate0,
        "load_frequencies_Hz": list(load_hz),
        "prediction": {"seed": c0.seed, "duration_s": PREDICT_DURATION_S, "window_s": PREDICT_WINDOW_S,
                       "gap_noise_m": c0.gap_noise_m, "pressure_noise_Pa": c0.pressure_noise_Pa,
                       "load": sim.load.model_dump(mode="json")},
        "passive": passive,
        "bound": bound,
    }
    if cfg.control.law == "pid":
        out.update(_pid(cfg, sim, op, gains, rates_hz, valve_tau_s, load_hz))
    else:
        out["observer"] = {k: v for k, v in cfg.control.observer.model_dump().items() if v is not None}
        out.update(analyse_observer(point_config(cfg, gap_m, load_given), rig, op, sim, case_at, rates_hz,
                                    valve_tau_s, load_hz, passive["peak_to_peak_m"]))
    pp = passive["peak_to_peak_m"]
    out["reductions"] = {"bound_no_delay": reduction(bound["no_delay"]["peak_to_peak_m"], pp),
                         "bound_one_sample_delay": reduction(bound["one_sample_delay"]["peak_to_peak_m"], pp)}
    if "reduction" in out["margins"]:
        out["reductions"]["law"] = out["margins"]["reduction"]
    return out


def _pid(cfg: Any, sim: Any, op: dict[str, float], gains: Sequence[float] | None, rates_hz: Sequence[float],
         valve_tau_s: Sequence[float], load_hz: Sequence[float]) -> dict[str, Any]:
    """The PID's figures of :class:`LoopModel` at ``op``, and its table over rate x T_sv."""
    c = cfg.control
    kp, ki, kd = (c.kp_V_per_mm, c.ki_V_per_mm_s, c.kd_V_s_per_mm) if gains is None else (float(g) for g in gains)

    def model(rate: float, tau: float) -> Any:
        return loop_model(op, sim, (kp, ki, kd), c.derivative_filter_s, rate, tau)

    def figures(m: Any) -> dict[str, Any]:
        r = m.margins()
        s = 1.0 / (1.0 + m.open_loop(2 * math.pi * np.asarray(load_hz)))
        r["sensitivity"] = [float(abs(v)) for v in s]
        # The dominant pole is the integral's slow real one; the least damped is what rings.
        poles = m.closed_loop_poles()
        osc = poles[np.abs(poles.imag) > 1e-9 * np.abs(poles)]
        r["least_damping"] = float(np.min(-osc.real / np.abs(osc))) if osc.size else 1.0
        r["least_damped_Hz"] = float(np.abs(osc[np.argmin(-osc.real / np.abs(osc))]) / (2 * math.pi)) if osc.size else math.nan
        return r

    base = model(cfg.loop.rate_hz, sim.valve_time_constant_s)
    poles = base.closed_loop_poles()
    poles = poles[np.argsort(-poles.real)]
    rows = [{"rate_hz": float(rate), "valve_time_constant_s": float(tau), **figures(model(rate, tau))}
            for rate in rates_hz for tau in valve_tau_s]
    return {"gains": {"kp_V_per_mm": kp, "ki_V_per_mm_s": ki, "kd_V_s_per_mm": kd,
                      "derivative_filter_s": c.derivative_filter_s},
            "margins": figures(base),
            "poles_rad_s": [[float(p.real), float(p.imag)] for p in poles],
            "table": rows}
