"""Design of the observer law: a Kalman estimate of the rotor's state and load, and state feedback.

The plant, linearised at the design gap ``h_d`` (all SI)::

    m x'' = -K x - B x' + G p + d          rotor on the film, equation (3); x = h - h_d
    T p'  = -p + K_sv u                    the servovalve, equation (4) (u = 0 with the pump off)

``d`` is every force the linear film does not give: the rotor's weight, the film's
force at zero pressure, the external load F(t). The law never needs the operating
pressure: the estimate of ``d`` absorbs it.

* **Observer** (a steady-state Kalman filter in current-estimator form) on
  ``[x, x', p, d]`` (plus the previous command when one tick of output delay is
  modelled), sampled exactly (zero-order hold) at the loop period, measuring the gap
  and the supply pressure. After ticks without a reading (a failed read, deadlines
  the loop missed) the tick carries the filter's covariance through them and weighs
  the next readings by it, back to the steady gain as it settles
  (:mod:`rigctl.control.observer`). ``d`` is a random walk of intensity
  ``load_change_N_per_sqrt_s**2`` (N^2/s): the larger, the faster the estimate follows
  the load and the more probe noise it lets through. The supply pressure departs from the
  valve's model by a random walk of intensity ``pressure_change_Pa_per_sqrt_s**2``
  (Pa^2/s): the larger, the more the estimate follows the pressure transducer rather than
  the valve model. Its default (1500 Pa/sqrt(s)) is what makes the law robust to a valve
  unlike its model (docs/control.md, "Robustness to the plant"): a law that predicts the
  pressure from a valve 2.5x weaker than the real one and trusts that prediction runs into
  a limit cycle; one that trusts the transducer does not.
* **Feedforward**: the pressure that holds the set point against the estimated load,
  ``p_ss = (K x_t - d)/G``, and its voltage ``u_ss = p_ss / K_sv``.
* **Feedback**: LQR gains on the deviation from that steady state, with the cost
  ``sum (x - x_t)^2 + (delta p / effort)^2 * (1 um)^2`` — ``effort_Pa_per_um`` pascals of
  supply pressure cost as much as one micrometre of gap error (Bryson's rule). The gap
  error it acts on saturates at ``max_gap_error_m``: far from the set point (a start,
  a late tick) the law pushes back at a bounded rate instead of the linear law's full one.
* **Integral**: a slow integral of that gap error, ``-k0 / integral_time_s`` times the
  integral (a PI on the gap beside the state feedback), stopped while the command is at a
  limit it would push further into.

Because the load is estimated and cancelled, a law whose model is the plant has no
steady-state error without the integral; the integral is there for a plant unlike the
model (a valve 2.5x weaker than the model puts the gap 6 um below the set point without
it). The command never winds up: the observer is propagated with the command actually
applied (after the limiter).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from rigctl.control.layout import OBS_MAX

#: Where the integral's gain sits among the feedback gains ``ObserverDesign.k`` (after
#: the gains on x, x', p and the previous command).
K_INTEGRAL = OBS_MAX - 1


@dataclass(frozen=True)
class PlantModel:
    """What the observer law knows of the rig at its design point (SI)."""

    mass_kg: float
    stiffness_N_per_m: float
    damping_Ns_per_m: float
    force_per_Pa_m2: float
    valve_gain_Pa_per_V: float
    valve_time_constant_s: float
    gap_m: float
    #: Time from a command to the valve acting on it, s (an identified plant's; at most one
    #: loop period less the modelled output delay).
    valve_dead_time_s: float = 0.0


@dataclass(frozen=True)
class ObserverWeights:
    """Tuning of the observer law (configuration ``[control.observer]``)."""

    effort_Pa_per_um: float = 5e3
    load_change_N_per_sqrt_s: float = 45.0
    pressure_change_Pa_per_sqrt_s: float = 1500.0
    gap_noise_m: float = 0.05e-6
    pressure_noise_Pa: float = 20.0
    output_delay_ticks: int = 0
    max_gap_error_m: float = 5e-6
    integral_time_s: float = 0.5
    load_trend_s: float = 2e-3


@dataclass(frozen=True)
class ObserverDesign:
    """Matrices of the observer law for one loop period (state size ``n``, padded to OBS_MAX)."""

    a: np.ndarray       # (OBS_MAX, OBS_MAX) observer transition
    b: np.ndarray       # (OBS_MAX,) command input
    l: np.ndarray       # (OBS_MAX, 2) Kalman gain on (gap error, pressure)
    k: np.ndarray       # (OBS_MAX,) feedback gains on (x - x_t, x', p - p_ss, u_prev - u_ss), the
                        # integral's gain (V per m s) at K_INTEGRAL
    n: int
    delay: int          # 1 when the previous command is a state (a delay between command and valve)
    plant: PlantModel
    period_s: float
    max_gap_error_m: float = 5e-6
    output_delay_ticks: int = 0
    #: The filter's process noise (OBS_MAX, OBS_MAX), measurement noise variances (gap m^2,
    #: pressure Pa^2) and steady-state prior covariance (OBS_MAX, OBS_MAX): what the tick
    #: needs to weigh the readings after ticks without one (None: the steady gain always).
    q: np.ndarray | None = None
    r: np.ndarray | None = None
    p: np.ndarray | None = None
    #: Low-pass of the load's rate the tick carries through ticks without a reading, s (0: off).
    load_trend_s: float = 0.0

    @property
    def closed_loop_poles(self) -> np.ndarray:
        """Poles of the state feedback on the sampled plant (z-plane)."""
        a, b = _feedback_plant(self.plant, self.period_s, self.output_delay_ticks)
        m = a.shape[0]
        return np.linalg.eigvals(a - b @ self.k[:m][None, :])

    @property
    def observer_poles(self) -> np.ndarray:
        """Poles of the estimate's error (z-plane)."""
        n = self.n
        c = _measurement(n)
        a = self.a[:n, :n]
        return np.linalg.eigvals(a - a @ self.l[:n] @ c)


def continuous(pl: PlantModel) -> tuple[np.ndarray, np.ndarray]:
    """Continuous ``(A, B)`` of ``[x, x', p]`` with inputs ``(u, d)`` (SI)."""
    m, k, c, g = pl.mass_kg, pl.stiffness_N_per_m, pl.damping_Ns_per_m, pl.force_per_Pa_m2
    t, ksv = pl.valve_time_constant_s, pl.valve_gain_Pa_per_V
    a = np.array([[0.0, 1.0, 0.0], [-k / m, -c / m, g / m], [0.0, 0.0, -1.0 / t]])
    b = np.array([[0.0, 0.0], [0.0, 1.0 / m], [ksv / t, 0.0]])
    return a, b


def _sampled(pl: PlantModel, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold sampling of [x, x', p] with inputs (u, d)."""
    a, b = continuous(pl)
    e = sla.expm(np.block([[a, b], [np.zeros((2, 5))]]) * dt)
    return e[:3, :3], e[:3, 3:]


def held_input(a: np.ndarray, b: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{A tau}, int_0^tau e^{A s} ds B)`` of a continuous system (one input column ``b``)."""
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a * tau
    m[:n, n] = b * tau
    e = sla.expm(m)
    return e[:n, :n], e[:n, n]


def delayed_command(a: np.ndarray, b: np.ndarray, dt: float, delay_s: float) -> tuple[np.ndarray, np.ndarray, int]:
    """How a command held over each tick of ``dt`` reaches a continuous system ``(a, b)`` (one
    input column) through a delay of ``delay_s`` (s): ``(g0, g1, l)`` with

        x[k+1] = e^{A dt} x[k] + g0 u[k-l] + g1 u[k-l-1]

    ``l`` the whole ticks of the delay; over a tick the input is ``u[k-l-1]`` for the delay's
    fraction ``f`` of a tick and ``u[k-l]`` for the rest (the modified z-transform)."""
    l = int(math.floor(delay_s / dt + 1e-9))
    f = max(0.0, delay_s - l * dt)
    if f <= 1e-12 * dt:
        return held_input(a, b, dt)[1], np.zeros(a.shape[0]), l
    _, g0 = held_input(a, b, dt - f)
    e_rest, _ = held_input(a, b, dt - f)
    _, s_f = held_input(a, b, f)
    return g0, e_rest @ s_f, l


def _command_paths(pl: PlantModel, dt: float, output_delay_ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """The command's effect on [x, x', p] over one tick: ``(direct, via_previous)``, from
    ``u[k]`` and ``u[k-1]`` (the valve's dead time plus the modelled output delay, at most a tick).

    Raises:
        ValueError: the delay is longer than one loop period.
    """
    delay = pl.valve_dead_time_s + output_delay_ticks * dt
    if not 0.0 <= delay <= dt * (1.0 + 1e-9):
        raise ValueError(f"observer law: the valve's dead time {pl.valve_dead_time_s * 1e3:.4g} ms plus "
                         f"control.observer.output_delay_ticks = {output_delay_ticks} is {delay * 1e3:.4g} ms; "
                         f"allowed: 0 .. one loop period ({dt * 1e3:.4g} ms)")
    a, b = continuous(pl)
    g0, g1, l = delayed_command(a, b[:, 0], dt, min(delay, dt))
    return (g0, g1) if l == 0 else (np.zeros(3), g0)


def _feedback_plant(pl: PlantModel, dt: float, output_delay_ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """The sampled plant the state feedback is designed on: [x, x', p] (+ u_prev), input u."""
    ad, _ = _sampled(pl, dt)
    direct, prev = _command_paths(pl, dt, output_delay_ticks)
    if not np.any(prev):
        return ad, direct[:, None]
    a = np.zeros((4, 4))
    a[:3, :3] = ad
    a[:3, 3] = prev
    b = np.zeros((4, 1))
    b[:3, 0] = direct
    b[3, 0] = 1.0
    return a, b


def _measurement(n: int) -> np.ndarray:
    c = np.zeros((2, n))
    c[0, 0] = 1.0
    c[1, 2] = 1.0
    return c


def design_observer_law(plant: PlantModel, period_s: float, weights: ObserverWeights = ObserverWeights()
                        ) -> ObserverDesign:
    """Kalman gain and LQR gains of the observer law for ``plant`` sampled at ``period_s`` (s).

    Raises:
        ValueError: a parameter is not positive and finite, or a Riccati equation has no
            stabilising solution (the message names the parameters).
    """
    for name in ("mass_kg", "stiffness_N_per_m", "damping_Ns_per_m", "force_per_Pa_m2", "valve_gain_Pa_per_V",
                 "valve_time_constant_s", "gap_m"):
        v = getattr(plant, name)
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"observer law: plant {name} = {v!r}; allowed: a finite number > 0")
    w = weights
    for name in ("effort_Pa_per_um", "load_change_N_per_sqrt_s", "pressure_change_Pa_per_sqrt_s", "gap_noise_m",
                 "pressure_noise_Pa", "max_gap_error_m"):
        v = getattr(w, name)
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"control.observer.{name} = {v!r}; allowed: a finite number > 0")
    if not (math.isfinite(w.integral_time_s) and w.integral_time_s >= 0.0):
        raise ValueError(f"control.observer.integral_time_s = {w.integral_time_s!r}; allowed: a finite number >= 0 "
                         "(0: no integral)")
    if not (math.isfinite(w.load_trend_s) and 0.0 <= w.load_trend_s <= 0.1):
        raise ValueError(f"control.observer.load_trend_s = {w.load_trend_s!r}; allowed: 0 (off) to 0.1 s")
    if w.output_delay_ticks not in (0, 1):
        raise ValueError(f"control.observer.output_delay_ticks = {w.output_delay_ticks!r}; allowed: 0 or 1")
    dt = float(period_s)
    if not (math.isfinite(plant.valve_dead_time_s) and plant.valve_dead_time_s >= 0.0):
        raise ValueError(f"observer law: plant valve_dead_time_s = {plant.valve_dead_time_s!r}; allowed: a finite "
                         "number >= 0")
    ad, bd = _sampled(plant, dt)
    bdist = bd[:, 1]
    direct, prev = _command_paths(plant, dt, int(w.output_delay_ticks))
    delay = 1 if np.any(prev) else 0

    # State feedback on [x, x', p] (+ u_prev): LQR with the gap error in um and the
    # pressure in units of effort_Pa_per_um.
    ac, bc = _feedback_plant(plant, dt, int(w.output_delay_ticks))
    q = np.zeros((ac.shape[0], ac.shape[0]))
    q[0, 0] = 1e12  # per m^2: (x / 1 um)^2
    r = np.array([[(plant.valve_gain_Pa_per_V / w.effort_Pa_per_um) ** 2]])
    try:
        p = sla.solve_discrete_are(ac, bc, q * dt, r * dt)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"observer law: no stabilising state feedback for this plant and "
                         f"control.observer.effort_Pa_per_um = {w.effort_Pa_per_um!r} ({exc})") from None
    kc = np.linalg.solve(r * dt + bc.T @ p @ bc, bc.T @ p @ ac)[0]

    # Observer on [x, x', p, d] (+ u_prev).
    n = 4 + delay
    ao = np.zeros((n, n))
    ao[:3, :3] = ad
    ao[:3, 3] = bdist
    ao[3, 3] = 1.0
    bo = np.zeros(n)
    bo[:3] = direct
    if delay:
        ao[:3, 4] = prev
        bo[4] = 1.0
    c = _measurement(n)
    wq = np.zeros((n, n))
    # A little process noise on the rotor's states keeps the filter honest about the
    # linearisation; the load's random walk sets its speed, the pressure's how far it
    # trusts the valve model over the transducer.
    wq[0, 0] = 2e-15 * dt   # m^2/s
    wq[1, 1] = 2e-9 * dt    # (m/s)^2/s
    wq[2, 2] = w.pressure_change_Pa_per_sqrt_s ** 2 * dt
    wq[3, 3] = w.load_change_N_per_sqrt_s ** 2 * dt
    if delay:
        wq[4, 4] = 1e-12
    v = np.diag([w.gap_noise_m ** 2, w.pressure_noise_Pa ** 2])
    try:
        pk = sla.solve_discrete_are(ao.T, c.T, wq, v)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"observer law: no stabilising Kalman filter for these noise levels ({exc})") from None
    lk = pk @ c.T @ np.linalg.inv(c @ pk @ c.T + v)

    a_pad = np.zeros((OBS_MAX, OBS_MAX))
    a_pad[:n, :n] = ao
    b_pad = np.zeros(OBS_MAX)
    b_pad[:n] = bo
    l_pad = np.zeros((OBS_MAX, 2))
    l_pad[:n] = lk
    k_pad = np.zeros(OBS_MAX)
    k_pad[:kc.size] = kc
    if w.integral_time_s > 0.0:
        k_pad[K_INTEGRAL] = kc[0] / w.integral_time_s
    q_pad = np.zeros((OBS_MAX, OBS_MAX))
    q_pad[:n, :n] = wq
    p_pad = np.zeros((OBS_MAX, OBS_MAX))
    p_pad[:n, :n] = 0.5 * (pk + pk.T)
    return ObserverDesign(a_pad, b_pad, l_pad, k_pad, n, delay, plant, dt, w.max_gap_error_m,
                          int(w.output_delay_ticks), q_pad, np.diag(v).copy(), p_pad, w.load_trend_s)
