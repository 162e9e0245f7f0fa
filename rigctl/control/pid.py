"""A PID controller with an explicit time step on every call.

In the spirit of ``simple-pid`` (one small class, plain floats, the last P/I/D
terms exposed), but the caller passes ``dt`` on every update: the loop knows the
real spacing of its ticks (virtual or real clock), the controller never reads a
clock of its own.

Law and units
-------------
The paper gives the gains Kp 7.5, Ki 15, Kd 0.05 without units. The rig reads them
per millimetre of gap error (docs/control.md) and outputs the servovalve voltage in
volts::

    e_mm   = (set_point_m - gap_m) * error_scale          # error_scale = 1e3 (1/m -> mm)
    p_V    = Kp * e_mm                                     # Kp in V/mm
    i_V   += Ki * e_mm * dt                                # Ki in V/(mm s)
    d_V    = -Kd * LPF(d(gap_m * error_scale)/dt)          # Kd in V s/mm
    u_V    = clamp(p_V + i_V + d_V, output_limits)

The arithmetic is compiled (:mod:`rigctl.control.pid_kernel`) and shared with the tick;
this class is its Python view.

Sign: more gap wanted -> more supply pressure -> more valve voltage, so the output
is ``+Kp * error``.

Choices (see docs/control.md)
-----------------------------
* **Anti-windup**: conditional integration (default ``anti_windup="clamp"``):
  the integrator does not integrate on a tick where the unclamped output is beyond
  a limit *and* the error pushes further into that limit (it integrates exactly
  up to the limit, never past it). Back-calculation
  (``anti_windup="back_calculation"``, tracking time ``tracking_time_s``) is
  offered too: the integrator is bled by ``(u_clamped - u_unclamped)/T_t``.
  Conditional integration is the default because it has no extra tuning knob and
  recovers from saturation as soon as the error changes sign.
* **Derivative on measurement**: a set-point step gives no derivative kick. The
  raw derivative goes through a first-order low-pass filter with time constant
  ``derivative_filter_s``, discretised exactly for a piecewise-constant input
  (``alpha = 1 - exp(-dt/tau)``), so the filter's step response at the sample
  instants is ``1 - exp(-t/tau)`` for any dt.
* **Integral form**: the integral term is stored in volts (``Ki`` is applied as
  it is accumulated), so a change of ``Ki`` alone does not change the output.
* **Bumpless manual -> auto**: ``set_auto(True, last_output)`` sets the integral
  term to ``last_output - P - D`` of the latest update, so the next output
  continues from ``last_output``. While in manual the controller keeps tracking
  the measurement (derivative filter, set-point ramp) but does not integrate.
* **Bumpless gain change**: ``set_gains`` shifts the integral term by the change
  of ``P + D`` at the latest error and derivative, so the output is continuous.
* **Set-point ramps**: with ``ramp_rate`` (set-point units per second, m/s for a
  gap) the internal set point moves towards the requested one by at most
  ``ramp_rate * dt`` per update.
"""
from __future__ import annotations

import math

import numpy as np

from rigctl.control import layout as L
from rigctl.control.checks import number
from rigctl.control.pid_kernel import pid_output, pid_retune, pid_take_over, pid_terms, ramp

_ANTI_WINDUP = ("clamp", "back_calculation")
#: Gains per millimetre of gap error, as the rig configuration's keys say.
ERROR_SCALE_PER_MM = 1e3


def _check_finite(name: str, value: float, allowed: str = "a finite number") -> float:
    return number(name, value, allowed)


def tracking_time(kp: float, ki: float, kd: float) -> float:
    """Default back-calculation tracking time, s: sqrt(Ti Td), else Ti, else 0.01 s."""
    if ki > 0 and kp > 0 and kd > 0:
        return math.sqrt((kp / ki) * (kd / kp))
    if ki > 0 and kp > 0:
        return kp / ki
    return 0.01


class PID:
    """PID on a scaled error with explicit ``dt``.

    Args:
        kp: proportional gain, output units per error unit (V/mm by default).
        ki: integral gain, output units per (error unit s) (V/(mm s)).
        kd: derivative gain, output units s per error unit (V s/mm).
        output_limits: ``(lo, hi)`` clamp of the output (V); either may be None.
        derivative_filter_s: time constant of the derivative low-pass filter, s
            (0 = no filter; default 1 ms: a 160 Hz corner, above the valve's
            32 Hz and below the 1 kHz Nyquist frequency of the 2 kHz loop).
        error_scale: multiplies set point and measurement before the law
            (default 1e3: metres -> millimetres).
        ramp_rate: maximum rate of the internal set point, set-point units per s
            (m/s); None = steps.
        anti_windup: ``"clamp"`` (conditional integration) or ``"back_calculation"``.
        tracking_time_s: back-calculation tracking time constant, s (default
            ``sqrt(Ti*Td)`` when both exist, else ``Ti``, else 0.01 s).
        auto: start in automatic mode.
        set_point: initial set point (measurement units, m); None = the first
            update's request.
    """

    def __init__(
        self,
        kp: float = 7.5,
        ki: float = 15.0,
        kd: float = 0.05,
        output_limits: tuple[float | None, float | None] = (None, None),
        derivative_filter_s: float = 1e-3,
        error_scale: float = ERROR_SCALE_PER_MM,
        ramp_rate: float | None = None,
        anti_windup: str = "clamp",
        tracking_time_s: float | None = None,
        auto: bool = True,
        set_point: float | None = None,
    ) -> None:
        self.P = np.zeros(L.N_P)
        self.S = np.zeros(L.N_S)
        P = self.P
        P[L.P_KP] = _check_finite("kp", kp)
        P[L.P_KI] = _check_finite("ki", ki)
        P[L.P_KD] = _check_finite("kd", kd)
        self.lo = -math.inf
        self.hi = math.inf
        self.set_output_limits(output_limits)
        tau = _check_finite("derivative_filter_s", derivative_filter_s, ">= 0 s")
        if tau < 0:
            raise ValueError(f"derivative_filter_s={derivative_filter_s!r} s; allowed: >= 0 s")
        P[L.P_TAU_D] = tau
        scale = _check_finite("error_scale", error_scale, "a finite number > 0")
        if scale <= 0:
            raise ValueError(f"error_scale={error_scale!r}; allowed: > 0")
        P[L.P_SCALE] = scale
        self.ramp_rate: float | None = None
        self.set_ramp_rate(ramp_rate)
        if anti_windup not in _ANTI_WINDUP:
            raise ValueError(f"anti_windup={anti_windup!r}; allowed: {', '.join(_ANTI_WINDUP)}")
        self.anti_windup = anti_windup
        P[L.P_AW] = _ANTI_WINDUP.index(anti_windup)
        if tracking_time_s is None:
            tracking_time_s = tracking_time(self.kp, self.ki, self.kd)
        tt = _check_finite("tracking_time_s", tracking_time_s, "> 0 s")
        if tt <= 0:
            raise ValueError(f"tracking_time_s={tracking_time_s!r} s; allowed: > 0 s")
        P[L.P_TT] = tt
        self.tracking_time_s = tt
        self.auto = bool(auto)
        #: Last output, output units (V).
        self.output = 0.0
        #: Internal (ramped) set point, measurement units (m); None until known.
        self.set_point: float | None = None if set_point is None else float(set_point)
        #: Requested set point (the ramp's target), measurement units (m).
        self.target: float | None = self.set_point

    # ------------------------------------------------------------------ views
    kp = property(lambda self: float(self.P[L.P_KP]), doc="proportional gain")
    ki = property(lambda self: float(self.P[L.P_KI]), doc="integral gain")
    kd = property(lambda self: float(self.P[L.P_KD]), doc="derivative gain")
    tau = property(lambda self: float(self.P[L.P_TAU_D]), doc="derivative filter time constant, s")
    scale = property(lambda self: float(self.P[L.P_SCALE]), doc="error scale, 1/m")
    p = property(lambda self: float(self.S[L.S_PT]), doc="last proportional term, V")
    d = property(lambda self: float(self.S[L.S_DT]), doc="last derivative term, V")
    error = property(lambda self: float(self.S[L.S_E]), doc="last scaled error")

    @property
    def i(self) -> float:
        """Integral term, V."""
        return float(self.S[L.S_I])

    @i.setter
    def i(self, value: float) -> None:
        self.S[L.S_I] = value

    # ------------------------------------------------------------------ config
    def set_output_limits(self, limits: tuple[float | None, float | None]) -> None:
        """Set ``(lo, hi)`` output limits (V); None means unbounded on that side."""
        try:
            lo, hi = limits
        except (TypeError, ValueError):
            raise ValueError(f"output_limits={limits!r}; allowed: a pair (lo, hi)") from None
        lo = -math.inf if lo is None else float(lo)
        hi = math.inf if hi is None else float(hi)
        if not lo < hi:
            raise ValueError(f"output_limits={limits!r}; allowed: lo < hi")
        self.lo, self.hi = lo, hi

    def set_ramp_rate(self, ramp_rate: float | None) -> None:
        """Set the set-point ramp rate, set-point units per s (m/s); None = no ramp."""
        if ramp_rate is not None:
            r = _check_finite("ramp_rate", ramp_rate, "> 0 (units/s) or None")
            if r <= 0:
                raise ValueError(f"ramp_rate={ramp_rate!r}; allowed: > 0 (units/s) or None")
            ramp_rate = r
        self.ramp_rate = ramp_rate

    def set_gains(self, kp: float | None = None, ki: float | None = None,
                  kd: float | None = None) -> None:
        """Change gains without a bump in the output.

        The integral term is shifted by the change of ``P + D`` evaluated at the
        latest error and filtered derivative, so the output the controller would
        give for the same inputs is unchanged.
        """
        kp_new = self.kp if kp is None else _check_finite("kp", kp)
        ki_new = self.ki if ki is None else _check_finite("ki", ki)
        kd_new = self.kd if kd is None else _check_finite("kd", kd)
        pid_retune(self.P, self.S, kp_new, ki_new, kd_new)

    @property
    def tunings(self) -> tuple[float, float, float]:
        """``(kp, ki, kd)``."""
        return (self.kp, self.ki, self.kd)

    def set_auto(self, on: bool, last_output: float | None = None) -> None:
        """Switch automatic (``True``) or manual (``False``) mode, bumplessly.

        Args:
            on: automatic mode wanted.
            last_output: the output actually applied while in manual (V); on the
                switch to automatic the integral term becomes
                ``last_output - P - D`` of the latest update, so the output
                continues from it. None keeps the integral as it is.
        """
        on = bool(on)
        if on and not self.auto and last_output is not None:
            u = _check_finite("last_output", last_output)
            pid_take_over(self.S, u)
            self.output = min(max(u, self.lo), self.hi)
        self.auto = on

    def reset(self, integral: float = 0.0) -> None:
        """Forget history: integral term (V), derivative filter, last measurement."""
        S = self.S
        S[L.S_I] = float(integral)
        S[L.S_PT] = S[L.S_DT] = S[L.S_E] = 0.0
        S[L.S_HAS_MEAS] = 0.0
        S[L.S_DFILT] = 0.0

    def reset_ramp(self, value: float | None = None) -> None:
        """Jump the internal set point to ``value`` (m) or to the target (end the ramp)."""
        self.set_point = self.target if value is None else float(value)

    # ------------------------------------------------------------------ law
    def update(self, set_point: float, measurement: float, dt: float) -> float:
        """One controller step.

        Args:
            set_point: requested set point, measurement units (m). With a ramp
                rate the internal set point moves towards it.
            measurement: measured value (m).
            dt: time since the previous update, s (> 0).

        Returns:
            The output (V), clamped to the output limits. In manual mode the
            terms are still computed (no integration) and the last output is
            returned unchanged.
        """
        if not dt > 0.0:
            raise ValueError(f"dt={dt!r} s; allowed: > 0 s")
        self.target = set_point
        sp = math.nan if self.set_point is None else self.set_point
        sp = ramp(sp, set_point, self.ramp_rate or 0.0, dt)
        self.set_point = sp
        pid_terms(self.P, self.S, sp, measurement, dt)
        if not self.auto:
            return self.output
        u = pid_output(self.P, self.S, dt, self.lo, self.hi)
        self.output = u
        return u

    __call__ = update

    @property
    def components(self) -> tuple[float, float, float]:
        """Last ``(p, i, d)`` terms, output units (V)."""
        return (self.p, self.i, self.d)

    def __repr__(self) -> str:
        return (f"PID(kp={self.kp}, ki={self.ki}, kd={self.kd}, "
                f"output_limits=({self.lo}, {self.hi}), derivative_filter_s={self.tau}, "
                f"error_scale={self.scale}, ramp_rate={self.ramp_rate}, auto={self.auto})")
