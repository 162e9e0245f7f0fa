"""Limits and watchdog: ok / warning / tripped, latched until reset.

Trip conditions (any one, on the tick it happens; gap and pressure limits after
``limit_ticks`` consecutive ticks beyond the limit, so one noisy sample need not
trip the rig):

* estimated gap below ``min_gap_m`` (the film is about to close: rubbing) or
  above ``max_gap_m`` (the rotor has lost the bearing or a sensor reads garbage);
  a NaN gap (no healthy sensor) trips at once;
* measured supply pressure above ``max_supply_pressure_Pa``;
* fewer than ``min_healthy_sensors`` healthy gap sensors;
* ``max_consecutive_late`` consecutive late ticks (a late tick has missed a
  deadline, or started later than ``late_threshold_s`` when that is set): the
  loop can no longer claim to control at its rate;
* an external trip (:meth:`SafetyMonitor.trip`: operator stop, rig fault).

Warnings (not latched; the state returns to ok when the cause goes): gap within
``warn_gap_margin_m`` of a limit, pressure above ``warn_pressure_fraction`` of its
maximum, some (but enough) sensors unhealthy, a late tick.

A trip latches: the state stays tripped, whatever the signals do, until
:meth:`SafetyMonitor.reset`. While tripped the loop commands the rig's safe state.
States are :class:`rigctl.control.frame.SafetyState`.
"""
from __future__ import annotations

from dataclasses import dataclass

from rigctl.control.checks import number
from rigctl.control.frame import SafetyState

# Module-level names: update() runs every tick and a global lookup is the cheapest.
_OK, _WARNING, _TRIPPED = SafetyState.OK, SafetyState.WARNING, SafetyState.TRIPPED


@dataclass(frozen=True)
class SafetyDefaults:
    """The default limits: of :class:`SafetyMonitor` and of the rig configuration's
    ``[safety]`` section alike (SI)."""

    min_gap_m: float = 5e-6
    max_gap_m: float = 400e-6
    max_supply_pressure_Pa: float = 200e3
    min_healthy_sensors: int = 2
    max_consecutive_late: int = 50
    limit_ticks: int = 3


DEFAULTS = SafetyDefaults()


def _positive(name: str, value: float, unit: str) -> float:
    return number(name, value, f"a finite number > 0 {unit}", positive=True)


class SafetyMonitor:
    """Limits and watchdog (defaults: :data:`DEFAULTS`).

    Args:
        min_gap_m: minimum estimated gap, m.
        max_gap_m: maximum estimated gap, m.
        max_supply_pressure_Pa: maximum supply pressure (gauge), Pa.
        min_healthy_sensors: fewest healthy gap sensors allowed (0..4).
        max_consecutive_late: consecutive late ticks that trip (0 = watchdog off).
        late_threshold_s: a tick starting later than this is late, s (None: only
            missed deadlines count).
        limit_ticks: consecutive ticks beyond a gap/pressure limit that trip (>= 1).
        warn_gap_margin_m: warning band inside the gap limits, m.
        warn_pressure_fraction: warning above this fraction of the maximum pressure.
    """

    def __init__(
        self,
        min_gap_m: float = DEFAULTS.min_gap_m,
        max_gap_m: float = DEFAULTS.max_gap_m,
        max_supply_pressure_Pa: float = DEFAULTS.max_supply_pressure_Pa,
        min_healthy_sensors: int = DEFAULTS.min_healthy_sensors,
        max_consecutive_late: int = DEFAULTS.max_consecutive_late,
        late_threshold_s: float | None = None,
        limit_ticks: int = DEFAULTS.limit_ticks,
        warn_gap_margin_m: float = 5e-6,
        warn_pressure_fraction: float = 0.9,
    ) -> None:
        self.min_gap_m = _positive("min_gap_m", min_gap_m, "m")
        self.max_gap_m = _positive("max_gap_m", max_gap_m, "m")
        if not self.min_gap_m < self.max_gap_m:
            raise ValueError(f"min_gap_m={min_gap_m!r} m, max_gap_m={max_gap_m!r} m; allowed: min_gap_m < max_gap_m")
        self.max_supply_pressure_Pa = _positive("max_supply_pressure_Pa", max_supply_pressure_Pa, "Pa")
        if not isinstance(min_healthy_sensors, int) or not 0 <= min_healthy_sensors <= 4:
            raise ValueError(f"min_healthy_sensors={min_healthy_sensors!r}; allowed: an integer 0..4")
        self.min_healthy_sensors = min_healthy_sensors
        if not isinstance(max_consecutive_late, int) or max_consecutive_late < 0:
            raise ValueError(f"max_consecutive_late={max_consecutive_late!r}; allowed: an integer >= 0 (0 = off)")
        self.max_consecutive_late = max_consecutive_late
        self.late_threshold_s = None if late_threshold_s is None else _positive(
            "late_threshold_s", late_threshold_s, "s")
        if not isinstance(limit_ticks, int) or limit_ticks < 1:
            raise ValueError(f"limit_ticks={limit_ticks!r}; allowed: an integer >= 1")
        self.limit_ticks = limit_ticks
        m = float(warn_gap_margin_m)
        if not 0.0 <= m < 0.5 * (self.max_gap_m - self.min_gap_m):
            raise ValueError(f"warn_gap_margin_m={warn_gap_margin_m!r} m; allowed: 0 <= margin < "
                             f"(max_gap_m - min_gap_m)/2")
        self.warn_gap_margin_m = m
        f = float(warn_pressure_fraction)
        if not 0.0 < f <= 1.0:
            raise ValueError(f"warn_pressure_fraction={warn_pressure_fraction!r}; allowed: 0 < f <= 1")
        self.warn_pressure_fraction = f
        self._warn_lo = self.min_gap_m + m
        self._warn_hi = self.max_gap_m - m
        self._warn_p = f * self.max_supply_pressure_Pa
        self.state = _OK
        #: Why the state is what it is ("" when ok).
        self.reason = ""
        self.late_count = 0
        self._gap_bad = 0
        self._p_bad = 0

    @property
    def tripped(self) -> bool:
        """True while latched tripped."""
        return self.state == _TRIPPED

    def trip(self, reason: str) -> None:
        """Trip from outside (operator stop, rig fault); latches."""
        if self.state != _TRIPPED:
            self.state = _TRIPPED
            self.reason = reason

    def reset(self) -> None:
        """Clear a trip (the next update re-evaluates every condition)."""
        self.state = _OK
        self.reason = ""
        self.late_count = 0
        self._gap_bad = 0
        self._p_bad = 0

    def update(self, gap_m: float, supply_pressure_Pa: float, n_healthy: int,
               lateness_s: float = 0.0, missed: int = 0) -> SafetyState:
        """Evaluate one tick; return the state.

        Args:
            gap_m: estimated gap, m (NaN when no sensor is healthy).
            supply_pressure_Pa: measured supply pressure, Pa.
            n_healthy: number of healthy gap sensors.
            lateness_s: this tick's start minus its deadline, s.
            missed: deadlines missed just before this tick.
        """
        thr = self.late_threshold_s
        if missed > 0 or (thr is not None and lateness_s > thr):
            self.late_count += 1
            late = True
        else:
            self.late_count = 0
            late = False
        if self.state == _TRIPPED:
            return _TRIPPED
        reason = ""
        if gap_m != gap_m:
            reason = "no gap estimate (no healthy sensor)"
        elif n_healthy < self.min_healthy_sensors:
            reason = f"{n_healthy} healthy gap sensors < min_healthy_sensors {self.min_healthy_sensors}"
        else:
            if gap_m < self.min_gap_m or gap_m > self.max_gap_m:
                self._gap_bad += 1
                if self._gap_bad >= self.limit_ticks:
                    which = "min_gap_m" if gap_m < self.min_gap_m else "max_gap_m"
                    lim = self.min_gap_m if gap_m < self.min_gap_m else self.max_gap_m
                    reason = f"gap {gap_m * 1e6:.2f} um beyond {which} {lim * 1e6:.2f} um"
            else:
                self._gap_bad = 0
            if supply_pressure_Pa > self.max_supply_pressure_Pa:
                self._p_bad += 1
                if self._p_bad >= self.limit_ticks and not reason:
                    reason = (f"supply pressure {supply_pressure_Pa:.0f} Pa above max_supply_pressure_Pa "
                              f"{self.max_supply_pressure_Pa:.0f} Pa")
            else:
                self._p_bad = 0
            if not reason and self.max_consecutive_late and self.late_count >= self.max_consecutive_late:
                reason = f"{self.late_count} consecutive late ticks (max_consecutive_late {self.max_consecutive_late})"
        if reason:
            self.state = _TRIPPED
            self.reason = reason
            return _TRIPPED
        if (gap_m < self._warn_lo or gap_m > self._warn_hi or supply_pressure_Pa > self._warn_p
                or n_healthy < 4 or late or self._gap_bad or self._p_bad):
            if self.state != _WARNING:
                self.reason = self._warn_reason(gap_m, supply_pressure_Pa, n_healthy, late)
            self.state = _WARNING
            return _WARNING
        self.state = _OK
        self.reason = ""
        return _OK

    def _warn_reason(self, gap_m: float, p: float, n_healthy: int, late: bool) -> str:
        # Only built on a transition into warning (string formatting is slow).
        out = []
        if gap_m < self._warn_lo or gap_m > self._warn_hi or self._gap_bad:
            out.append(f"gap {gap_m * 1e6:.2f} um near its limits")
        if p > self._warn_p or self._p_bad:
            out.append(f"supply pressure {p:.0f} Pa near max")
        if n_healthy < 4:
            out.append(f"{n_healthy}/4 gap sensors healthy")
        if late:
            out.append("late tick")
        return "; ".join(out)
