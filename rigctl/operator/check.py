"""``rigctl check``: the rig's channels read for a while with nothing driven, and a valve step.

For every input channel: raw volts (mean, min, max), the calibrated SI mean, the noise
(standard deviation in SI), and the range check (the fraction of samples inside the
channel's raw span); for the four gap probes their agreement (each probe's distance
from the median of the four, against the estimator's ``disagreement_m``). The outputs are
held in the rig's safe state throughout, except for the optional valve step: from the safe
voltage to ``step_V`` (with the pump as asked, off by default), fitting the supply
pressure's response with a first-order lag: gain (Pa/V) and time constant (time to 63 %
of the change, s).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from drivers.base import INPUT_CHANNELS, Command, Rig
from rigctl.control.clock import RealClock, VirtualClock

_I_P = INPUT_CHANNELS.index("supply_pressure")
UNITS = {"gap_1": ("um", 1e6), "gap_2": ("um", 1e6), "gap_3": ("um", 1e6), "gap_4": ("um", 1e6),
         "supply_pressure": ("kPa", 1e-3), "inflow_temperature": ("degC", 1.0)}


def _record(rig: Rig, clock: Any, n: int, command: Command | None) -> tuple[np.ndarray, np.ndarray]:
    """``n`` samples at the clock's rate: times (s) and volts (n x 6); ``command`` written each tick."""
    t = np.empty(n)
    v = np.empty((n, len(INPUT_CHANNELS)))
    for k in range(n):
        clock.wait_next()
        s = rig.read()
        t[k], v[k] = s.t, s.volts
        if command is None:
            rig.safe_state()
        else:
            rig.write(command)
    return t, v


def first_order(t: np.ndarray, p: np.ndarray, t_step: float, du_V: float, noise_Pa: float) -> dict[str, Any]:
    """Gain (Pa/V) and time constant (s) of a step response ``p(t)`` starting at ``t_step``."""
    before, after = p[t < t_step], p[t >= t_step]
    ta = t[t >= t_step] - t_step
    p0 = float(before[-max(1, len(before) // 2):].mean())
    p1 = float(after[-max(1, len(after) // 5):].mean())
    change = p1 - p0
    out: dict[str, Any] = {"step_V": du_V, "pressure_before_Pa": p0, "pressure_after_Pa": p1,
                           "gain_Pa_per_V": change / du_V if du_V else math.nan, "time_constant_s": math.nan}
    if abs(change) < max(3.0 * noise_Pa, 1e-9):
        out["note"] = "no pressure response (is the pump off, or the valve not connected?)"
        return out
    crossed = np.nonzero((after - p0) / change >= 1.0 - math.exp(-1.0))[0]
    if crossed.size:
        out["time_constant_s"] = float(ta[crossed[0]])
    out["note"] = ""
    return out


def check_rig(rig: Rig, channel_map: Any, *, rate_hz: float, seconds: float, virtual: bool,
              disagreement_m: float, step_V: float | None = None, pump_on: bool = False,
              clock: Any = None) -> dict[str, Any]:
    """Read every channel for ``seconds`` with the outputs safe, then the optional valve step.

    ``clock``: the loop's clock when the session's choice is to be used (a rig that paces the
    loop by its own sample clock); default a virtual or a real clock at ``rate_hz``. The
    report carries the rig's line budget at ``rate_hz`` when it has one (``line``). The rig
    is opened here and left in its safe state (closing it is the caller's)."""
    if clock is None:
        clock = VirtualClock(1.0 / rate_hz) if virtual else RealClock(1.0 / rate_hz, wait="hybrid")
    rig.open(clock)
    clock.start()
    try:
        return _check(rig, channel_map, clock, rate_hz, seconds, disagreement_m, step_V, pump_on)
    finally:
        getattr(clock, "finish", lambda: None)()  # the real clock's switch interval given back


def _check(rig: Rig, channel_map: Any, clock: Any, rate_hz: float, seconds: float, disagreement_m: float,
           step_V: float | None, pump_on: bool) -> dict[str, Any]:
    n = max(10, int(round(seconds * rate_hz)))
    t, volts = _record(rig, clock, n, None)
    si = np.array([channel_map.to_si(row) for row in volts])
    ok = np.array([channel_map.in_range(row) for row in volts])
    channels = {}
    for i, name in enumerate(INPUT_CHANNELS):
        unit, scale = UNITS[name]
        channels[name] = {
            "volts_mean_V": float(volts[:, i].mean()), "volts_min_V": float(volts[:, i].min()),
            "volts_max_V": float(volts[:, i].max()), "si_mean": float(si[:, i].mean()),
            # Noise from successive differences (std / sqrt 2): blind to a slow drift, such as
            # the rotor settling when the safe state takes the pressure away.
            "noise_si": float(np.diff(si[:, i]).std() / math.sqrt(2.0)),
            "drift_si": float(si[-max(1, n // 10):, i].mean() - si[:max(1, n // 10), i].mean()),
            "in_range_fraction": float(ok[:, i].mean()),
            "display_unit": unit, "display_scale": scale}
    gaps = si[:, :4].mean(axis=0)
    median = float(np.median(gaps))
    probes = {f"gap_{i + 1}": {"mean_m": float(g), "from_median_m": float(g - median),
                               "agrees": bool(abs(g - median) <= disagreement_m)} for i, g in enumerate(gaps)}
    report: dict[str, Any] = {"backend": rig.name, "samples": n, "rate_hz": rate_hz, "channels": channels,
                              "probes": probes, "disagreement_m": disagreement_m,
                              "missed_deadlines": int(clock.missed_total)}
    budget = rig.line_budget()
    if budget is not None:
        report["line"] = {"text": budget.describe(rate_hz), "bits_per_tick": budget.bits_per_tick,
                          "line_rate_bps": budget.line_rate_bps, "fraction": budget.fraction(rate_hz),
                          "utilisation": budget.utilisation, "highest_rate_hz": budget.highest_rate_hz}
    if step_V is not None:
        safe = rig.safe_command
        pre = max(5, n // 4)
        t0, v0 = _record(rig, clock, pre, Command(safe.valve_voltage_V, pump_on))
        t1, v1 = _record(rig, clock, n, Command(step_V, pump_on))
        rig.safe_state()
        tt = np.concatenate([t0, t1])
        p = np.array([channel_map.to_si(row)[_I_P] for row in np.vstack([v0, v1])])
        report["valve_step"] = {"pump_on": pump_on, **first_order(
            tt, p, float(t1[0]), step_V - safe.valve_voltage_V, channels["supply_pressure"]["noise_si"])}
    report["ok"] = all(c["in_range_fraction"] == 1.0 for c in channels.values()) and \
        all(p["agrees"] for p in probes.values())
    return report


def format_check(report: dict[str, Any]) -> str:
    """The check as a table."""
    rows = [f"{report['backend']}: {report['samples']} samples at {report['rate_hz']:g} Hz, outputs safe"
            + (f", {report['missed_deadlines']} deadlines missed" if report.get("missed_deadlines") else "")]
    if report.get("line"):
        rows.append(f"  line: {report['line']['text']}")
    rows.append(f"  {'channel':<19s} {'volts mean':>10s} {'min':>7s} {'max':>7s}   {'SI mean':>12s} {'noise':>10s} "
                f"{'drift':>10s}  range")
    for name, c in report["channels"].items():
        u, k = c["display_unit"], c["display_scale"]
        rng = "ok" if c["in_range_fraction"] == 1.0 else f"OUT {1 - c['in_range_fraction']:.1%}"
        rows.append(f"  {name:<19s} {c['volts_mean_V']:9.4f}V {c['volts_min_V']:7.3f} {c['volts_max_V']:7.3f}   "
                    f"{c['si_mean'] * k:9.3f} {u:<4s}{c['noise_si'] * k:8.3f} {u:<4s}{c['drift_si'] * k:+8.3f} {u:<4s} {rng}")
    rows.append(f"  probe agreement (within {report['disagreement_m'] * 1e6:g} um of the median):")
    for name, p in report["probes"].items():
        rows.append(f"    {name}  {p['mean_m'] * 1e6:8.3f} um  {p['from_median_m'] * 1e6:+7.3f} um  "
                    f"{'ok' if p['agrees'] else 'DISAGREES'}")
    step = report.get("valve_step")
    if step:
        rows.append(f"  valve step {step['step_V']:+g} V, pump {'on' if step['pump_on'] else 'off'}: "
                    f"{step['pressure_before_Pa'] / 1e3:.3f} -> {step['pressure_after_Pa'] / 1e3:.3f} kPa, "
                    f"gain {step['gain_Pa_per_V'] / 1e3:.3f} kPa/V, time constant "
                    + ("n/a" if math.isnan(step["time_constant_s"]) else f"{step['time_constant_s'] * 1e3:.1f} ms")
                    + (f"  ({step['note']})" if step.get("note") else ""))
    rows.append("result: " + ("ok" if report["ok"] else "PROBLEMS (see above)"))
    return "\n".join(rows)
