"""A PID controller with an explicit time step on every call.

In the spirit of ``simple-pid`` (one small class, plain floats, the last P/I/D
terms exposed), but the caller passes ``dt`` on every update: the loop knows the
real spacing of its ticks (virtual or real clock), the controller never reads a
clock of its own.

Law and units
-------------
The paper gives the gains Kp 7.5, Ki 15, Kd 0.05 without units. Here the
controller works on the gap error in micrometres and outputs the servovalve
voltage in volts::

    e_um   = (set_point_m - gap_m) * error_scale          # error_scale = 1e6 (1/m -> um)
    p_V    = Kp * e_um                                     # Kp in V/um
    i_V   += Ki * e_um * dt                                # Ki in V/(um s)
    d_V    = -Kd * LPF(d(gap_m * error_scale)/dt)          # Kd in V s/um
    u_V    = clamp(p_V + i_V + d_V, output_limits)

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

from rigctl.control.checks import number

_ANTI_WINDUP = ("clamp", "back_calculation")


def _check_finite(name: str, value: float, allowed: str = "a finite number") -> float:
    return number(name, value, allowed)


class PID:
    """PID on a scaled error with explicit ``dt``.

    Args:
        kp: proportional gain, output units per error unit (V/um by default).
        ki: integral gain, output units per (error unit s) (V/(um s)).
        kd: derivative gain, output units s per error unit (V s/um).
        output_limits: ``(lo, hi)`` clamp of the output (V); either may be None.
        derivative_filter_s: time constant of the derivative low-pass filter, s
            (0 = no filter; default 1 ms: a 160 Hz corner, above the valve's
            32 Hz and below the 1 kHz Nyquist frequency of the 2 kHz loop).
        error_scale: multiplies set point and measurement before the law
            (default 1e6: metres -> micrometres).
        ramp_rate: maximum rate of the internal set point, set-point units per s
            (m/s); None = steps.
        anti_windup: ``"clamp"`` (conditional integration) or ``"back_calculation"``.
        tracking_time_s: back-calculation tracking time constant, s (default
            ``sqrt(Ti*Td)`` when both exist, else ``Ti``, else 0.01 s).
        auto: start in automatic mode.
        set_point: initial set point (measurement units, m); None = the first
            update's request.
    """

    __slots__ = (
        "kp", "ki", "kd", "lo", "hi", "tau", "scale", "ramp_rate", "anti_windup",
        "tracking_time_s", "auto", "p", "i", "d", "output", "error", "set_point",
        "target", "_last_meas", "_dfilt", "_alpha_dt", "_alpha",
    )

    def __init__(
        self,
        kp: float = 7.5,
        ki: float = 15.0,
        kd: float = 0.05,
        output_limits: tuple[float | None, float | None] = (None, None),
        derivative_filter_s: float = 1e-3,
        error_scale: float = 1e6,
        ramp_rate: float | None = None,
        anti_windup: str = "clamp",
        tracking_time_s: float | None = None,
        auto: bool = True,
        set_point: float | None = None,
    ) -> None:
        self.kp = _check_finite("kp", kp)
        self.ki = _check_finite("ki", ki)
        self.kd = _check_finite("kd", kd)
        self.lo = -math.inf
        self.hi = math.inf
        self.i = 0.0
        self.set_output_limits(output_limits)
        tau = _check_finite("derivative_filter_s", derivative_filter_s, ">= 0 s")
        if tau < 0:
            raise ValueError(f"derivative_filter_s={derivative_filter_s!r} s; allowed: >= 0 s")
        self.tau = tau
        scale = _check_finite("error_scale", error_scale, "a finite number > 0")
        if scale <= 0:
            raise ValueError(f"error_scale={error_scale!r}; allowed: > 0")
        self.scale = scale
        self.ramp_rate: float | None = None
        self.set_ramp_rate(ramp_rate)
        if anti_windup not in _ANTI_WINDUP:
            raise ValueError(f"anti_windup={anti_windup!r}; allowed: {', '.join(_ANTI_WINDUP)}")
        self.anti_windup = anti_windup
        if tracking_time_s is None:
            if self.ki > 0 and self.kp > 0 and self.kd > 0:
                tracking_time_s = math.sqrt((self.kp / self.ki) * (self.kd / self.kp))
            elif self.ki > 0 and self.kp > 0:
                tracking_time_s = self.kp / self.ki
            else:
                tracking_time_s = 0.01
        tt = _check_finite("tracking_time_s", tracking_time_s, "> 0 s")
        if tt <= 0:
            raise ValueError(f"tracking_time_s={tracking_time_s!r} s; allowed: > 0 s")
        self.tracking_time_s = tt
        self.auto = bool(auto)
        #: Last terms and output, output units (V).
        self.p = 0.0
        self.i = 0.0
        self.d = 0.0
        self.output = 0.0
        #: Last error in scaled units (um).
        self.error = 0.0
        #: Internal (ramped) set point, measurement units (m); None until known.
        self.set_point: float | None = None if set_point is None else float(set_point)
        #: Requested set point (the ramp's target), measurement units (m).
        self.target: float | None = self.set_point
        self._last_meas: float | None = None  # scaled units
        self._dfilt = 0.0  # filtered d(measurement)/dt, scaled units per s
        self._alpha_dt = -1.0  # dt for which _alpha was computed (cache)
        self._alpha = 1.0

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
        give for the same inputs is unchanged. The integral term is then kept
        unclamped, like everywhere else (see :meth:`update`).
        """
        kp_new = self.kp if kp is None else _check_finite("kp", kp)
        ki_new = self.ki if ki is None else _check_finite("ki", ki)
        kd_new = self.kd if kd is None else _check_finite("kd", kd)
        old_pd = self.kp * self.error - self.kd * self._dfilt
        new_pd = kp_new * self.error - kd_new * self._dfilt
        self.kp, self.ki, self.kd = kp_new, ki_new, kd_new
        self.p = kp_new * self.error
        self.d = -kd_new * self._dfilt
        self.i = self.i + old_pd - new_pd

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
                continues from it. None keeps the
                integral as it is.
        """
        on = bool(on)
        if on and not self.auto and last_output is not None:
            u = _check_finite("last_output", last_output)
            self.i = u - self.p - self.d
            self.output = min(max(u, self.lo), self.hi)
        self.auto = on

    def reset(self, integral: float = 0.0) -> None:
        """Forget history: integral term (V), derivative filter, last measurement."""
        self.i = float(integral)
        self.p = self.d = 0.0
        self.error = 0.0
        self._last_meas = None
        self._dfilt = 0.0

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
        scale = self.scale
        # Set point ramp (in measurement units).
        self.target = set_point
        sp = self.set_point
        if sp is None or self.ramp_rate is None:
            sp = set_point
        else:
            step = self.ramp_rate * dt
            delta = set_point - sp
            if delta > step:
                sp += step
            elif delta < -step:
                sp -= step
            else:
                sp = set_point
        self.set_point = sp
        m = measurement * scale
        e = sp * scale - m
        self.error = e
        # Derivative on measurement, first-order filter, exact for a held input.
        last = self._last_meas
        if last is not None:
            raw = (m - last) / dt
            tau = self.tau
            if tau > 0.0:
                if dt != self._alpha_dt:
                    self._alpha = 1.0 - math.exp(-dt / tau)
                    self._alpha_dt = dt
                self._dfilt += self._alpha * (raw - self._dfilt)
            else:
                self._dfilt = raw
        self._last_meas = m
        p = self.kp * e
        d = -self.kd * self._dfilt
        self.p = p
        self.d = d
        if not self.auto:
            return self.output
        lo, hi = self.lo, self.hi
        i_old = self.i
        i_new = i_old + self.ki * e * dt
        u_raw = p + i_new + d
        if self.anti_windup == "clamp":
            # Conditional integration: while saturated in the direction the
            # error pushes, integrate at most up to the limit and never further.
            if u_raw > hi and e > 0.0:
                room = hi - p - d
                i_new = i_old if i_old > room else room
            elif u_raw < lo and e < 0.0:
                room = lo - p - d
                i_new = i_old if i_old < room else room
        else:
            # Back-calculation: bleed the integral by the saturation excess.
            u_sat = hi if u_raw > hi else (lo if u_raw < lo else u_raw)
            i_new += (u_sat - u_raw) * dt / self.tracking_time_s
        # The integral is not clamped to the output range on its own: with a
        # large P term that would break bumpless transfer; the scheme above is
        # what bounds it.
        self.i = i_new
        u = p + i_new + d
        if u > hi:
            u = hi
        elif u < lo:
            u = lo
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
