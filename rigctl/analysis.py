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
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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
