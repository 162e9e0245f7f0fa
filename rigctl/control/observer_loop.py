"""The observer law's loop, linear and sampled: the plant at an operating point, and the law
as a dynamic system from the measured gap and supply pressure to the valve command.

The law (:mod:`rigctl.control.observer`) at tick k, with the measured gap deviation and
supply pressure ``y[k] = C s[k] + noise`` (``C`` picks ``x`` and ``p``):

    correct    xc = xh + L (y - C xh)
    command    u  = F xc + (a constant: the set point's share)
    predict    xh' = a xc + b u

where ``F`` is the linear part of the command (feedforward of the pressure that holds the
set point against the estimated load ``d``, minus the LQR feedback on the deviation from
that steady state)::

    u = u_ss - k0 (x - x_t) - k1 x' - k2 (p - p_ss) [- k3 (u_prev - u_ss)]
    p_ss = (K x_t - d) / G,  u_ss = p_ss / K_sv
    F = [-k0, -k1, -k2, -(1 + k2 K_sv + k3) / (G K_sv) [, -k3]]

and, with the integral of the gap error ``z`` (gain ``kz``, ``u`` gets ``- kz z``), from ``y``
to ``u`` the law is the discrete system

    xh[k+1] = (a + b F)(I - L C) xh[k] - b kz z[k] + (a + b F) L y[k]
    z[k+1]  = z[k] + T e1 ((I - L C) xh[k] + L y[k])
    u[k]    = F (I - L C) xh[k] - kz z[k] + F L y[k]

(the current-estimator form: the command of tick k uses tick k's reading). The plant is
:func:`rigctl.control.sampled.sample` at the loop period, with one tick of output delay
(the command reaches the valve a tick later) when the law models one. The gap feedback's
saturation at ``max_gap_error_m`` is left out: the model holds while the gap error stays
inside it.

The loop broken at the plant input has ``L(z) = -C_law(z) P(z)`` (negative feedback,
one loop: the command), whose margins are those of ``rigctl analyse``. A loop gain ``g``
inserted at the plant input (``poles(gain=g)``) moves the closed-loop poles to where the
gain margin says they cross the unit circle.
"""
from __future__ import annotations

import math

import numpy as np

from rigctl.control.observer_design import K_INTEGRAL, ObserverDesign, PlantModel
from rigctl.control.sampled import delayed_plant, load_inputs, loop_margins, sample, simulate


class ObserverLoop:
    """The observer law ``design`` closed around the linear plant ``plant`` (SI).

    ``plant`` is the rig at the operating point (its film's K, B, dF/dp_s, the rotor
    mass, the valve); the law's own model is ``design.plant``, which may differ.
    """

    def __init__(self, plant: PlantModel, design: ObserverDesign) -> None:
        self.plant = plant
        self.design = design
        self.period_s = dt = design.period_s
        self.delay = design.delay
        sp = sample(plant, dt)
        # Plant states [x, x', p] (+ the commands on their way to the valve: the plant's dead
        # time and the output delay the law models).
        ap, bp, bd0, bd1 = delayed_plant(plant, dt, plant.valve_dead_time_s + design.output_delay_ticks * dt)
        self.sampled = sp
        self.ap, self.bp, self.bd0, self.bd1 = ap, bp, bd0, bd1
        self.cp = np.zeros((2, ap.shape[0]))
        self.cp[0, 0] = 1.0
        self.cp[1, 2] = 1.0
        # The law from y = [gap deviation, pressure] to u.
        n = design.n
        a, b, lk, k = design.a[:n, :n], design.b[:n], design.l[:n], design.k
        g, ksv = design.plant.force_per_Pa_m2, design.plant.valve_gain_Pa_per_V
        f = np.zeros(n)
        f[:3] = -k[:3]
        k3 = k[3] if self.delay else 0.0
        f[3] = -(1.0 + k[2] * ksv + k3) / (g * ksv)
        if self.delay:
            f[4] = -k3
        c = np.zeros((2, n))
        c[0, 0] = 1.0
        c[1, 2] = 1.0
        closed = a + np.outer(b, f)
        i_lc = np.eye(n) - lk @ c
        kz = float(design.k[K_INTEGRAL])
        if kz == 0.0:
            self.ac = closed @ i_lc
            self.bc = closed @ lk
            self.cc = f @ i_lc
        else:
            # One more state: the integral of the corrected estimate's gap error.
            self.ac = np.zeros((n + 1, n + 1))
            self.ac[:n, :n] = closed @ i_lc
            self.ac[:n, n] = -kz * b
            self.ac[n, :n] = dt * i_lc[0]
            self.ac[n, n] = 1.0
            self.bc = np.vstack([closed @ lk, dt * lk[0]])
            self.cc = np.r_[f @ i_lc, -kz]
        self.dc = f @ lk

    # --- the closed loop ----------------------------------------------------------
    def closed_loop(self, gain: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C)`` of the closed loop on [plant, law] with inputs ``(d[k], d[k+1],
        gap noise, pressure noise)`` (N, N, m, Pa) and outputs ``(x, p)`` (m, Pa);
        ``gain`` multiplies the command at the plant input."""
        ap, bp, cp = self.ap, self.bp * gain, self.cp
        npl, nc = ap.shape[0], self.ac.shape[0]
        a = np.block([[ap + np.outer(bp, self.dc @ cp), np.outer(bp, self.cc)],
                      [self.bc @ cp, self.ac]])
        b = np.zeros((npl + nc, 4))
        b[:npl, 0] = self.bd0
        b[:npl, 1] = self.bd1
        b[:npl, 2:] = np.outer(bp, self.dc)
        b[npl:, 2:] = self.bc
        c = np.zeros((2, npl + nc))
        c[0, 0] = 1.0
        c[1, 2] = 1.0
        return a, b, c

    def poles(self, gain: float = 1.0) -> np.ndarray:
        """Closed-loop poles (z-plane), with ``gain`` at the plant input."""
        return np.linalg.eigvals(self.closed_loop(gain)[0])

    def stable(self, gain: float = 1.0) -> bool:
        return bool(np.max(np.abs(self.poles(gain))) < 1.0)

    # --- the loop broken at the plant input -------------------------------------
    def plant_response(self, z: np.ndarray) -> np.ndarray:
        """P(z) from u to (x, p): shape (len(z), 2)."""
        return _response(self.ap, self.bp[:, None], self.cp, None, z)[:, :, 0]

    def law_response(self, z: np.ndarray) -> np.ndarray:
        """The law's C(z) from (x, p) to u: shape (len(z), 2)."""
        return _response(self.ac, self.bc, self.cc[None, :], self.dc[None, :], z)[:, 0, :]

    def open_loop(self, theta: np.ndarray) -> np.ndarray:
        """L(e^{j theta}) = -C(z) P(z) at angles ``theta = w T`` (rad)."""
        z = np.exp(1j * np.asarray(theta, dtype=float))
        return -np.sum(self.law_response(z) * self.plant_response(z), axis=1)

    def margins(self) -> dict[str, float]:
        """:func:`rigctl.control.sampled.loop_margins` of this loop, with its stability."""
        largest = float(np.max(np.abs(self.poles())))
        out = loop_margins(self.open_loop, self.period_s, largest < 1.0)
        out["stable"] = largest < 1.0
        out["largest_pole_magnitude"] = largest
        return out

    def load_sensitivity(self, frequencies_Hz: np.ndarray) -> np.ndarray:
        """|S|: the gap's response to the load with the law over the passive plant's
        (the command held), at ``frequencies_Hz``."""
        z = np.exp(2j * math.pi * np.asarray(frequencies_Hz, dtype=float) * self.period_s)
        a, b, c = self.closed_loop()
        closed = _response(a, b[:, :2], c[:1], None, z)[:, 0, :]
        opened = _response(self.ap, np.stack([self.bd0, self.bd1], axis=1), self.cp[:1], None, z)[:, 0, :]
        # First-order hold: d[k+1] is z d[k].
        return np.abs((closed[:, 0] + closed[:, 1] * z) / (opened[:, 0] + opened[:, 1] * z))

    # --- the gap under a load ------------------------------------------------------
    def simulate(self, load_N: np.ndarray, gap_noise_m: np.ndarray, pressure_noise_Pa: np.ndarray
                 ) -> np.ndarray:
        """The closed loop from rest: (x, p) at each of ``N`` ticks (m, Pa), under the
        load deviation ``load_N`` at ``N + 1`` ticks and the measurement errors at ``N``."""
        a, b, c = self.closed_loop()
        w = np.column_stack([load_inputs(load_N), gap_noise_m, pressure_noise_Pa])
        return simulate(a, b, np.ascontiguousarray(w), c)

    def passive(self, load_N: np.ndarray) -> np.ndarray:
        """The plant with the command held (the passive bearing at this point): x at N ticks, m."""
        sp = self.sampled
        return simulate(sp.a, np.stack([sp.bd0, sp.bd1], axis=1), load_inputs(load_N), np.eye(1, 3))[:, 0]


def _response(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray | None, z: np.ndarray) -> np.ndarray:
    """``c (zI - a)^-1 b + d`` at each ``z``: shape (len(z), outputs, inputs)."""
    n = a.shape[0]
    m = z[:, None, None] * np.eye(n)[None] - a[None]
    x = np.linalg.solve(m, np.broadcast_to(b.astype(complex), (z.size, *b.shape)))
    r = np.einsum("ij,kjl->kil", c, x)
    return r + d[None] if d is not None else r


#: What a law must keep, around the plant it is designed for, to be run (unless
#: ``control.observer.accept_low_margins``): gain margin (dB, both ways), phase margin (deg),
#: delay margin (loop periods) and the peak of the sensitivity function (ISO 14839-3's
#: zone A for magnetic bearings: below 3, 9.5 dB).
MARGIN_THRESHOLDS = {"gain_margin_dB": 6.0, "phase_margin_deg": 30.0, "delay_margin_periods": 0.5,
                     "sensitivity_peak": 3.0}


def iso_zone(peak: float) -> str:
    """ISO 14839-3's zone of a sensitivity peak: A below 3 (9.5 dB), B below 4, C below 5, else D."""
    if not math.isfinite(peak):
        return "D"
    return "A" if peak < 3.0 else "B" if peak < 4.0 else "C" if peak < 5.0 else "D"


def margin_shortfalls(m: dict[str, float], period_s: float) -> list[str]:
    """What falls short of :data:`MARGIN_THRESHOLDS` in the margins ``m`` (:meth:`ObserverLoop.margins`)."""
    t = MARGIN_THRESHOLDS
    out = []
    if not m.get("stable", False):
        return ["the loop is unstable"]
    if m["gain_margin_dB"] < t["gain_margin_dB"]:
        out.append(f"gain margin {m['gain_margin_dB']:.1f} dB < {t['gain_margin_dB']:g} dB")
    lower = m.get("lower_gain_margin_dB", math.nan)
    if math.isfinite(lower) and lower > -t["gain_margin_dB"]:
        out.append(f"lower gain margin {lower:.1f} dB > -{t['gain_margin_dB']:g} dB")
    if math.isfinite(m["phase_margin_deg"]) and m["phase_margin_deg"] < t["phase_margin_deg"]:
        out.append(f"phase margin {m['phase_margin_deg']:.1f} deg < {t['phase_margin_deg']:g} deg")
    dm = m.get("delay_margin_s", math.nan)
    if math.isfinite(dm) and dm < t["delay_margin_periods"] * period_s:
        out.append(f"delay margin {dm * 1e6:.0f} us < {t['delay_margin_periods']:g} loop period "
                   f"({t['delay_margin_periods'] * period_s * 1e6:.0f} us)")
    if m["sensitivity_peak"] > t["sensitivity_peak"]:
        out.append(f"sensitivity peak {m['sensitivity_peak']:.2f} ({20 * math.log10(m['sensitivity_peak']):.1f} dB) "
                   f"> {t['sensitivity_peak']:g} (ISO 14839-3 zone {iso_zone(m['sensitivity_peak'])})")
    return out
