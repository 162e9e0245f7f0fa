"""Synthetic frames for the live view, replay and recorder tests, and a clock the test advances."""
from __future__ import annotations

import math

from rigctl.control.frame import DTYPE, FIELD_NAMES, INDEX

_INTS = {i for i, name in enumerate(FIELD_NAMES) if DTYPE[name].kind == "i"}


def synthetic_frame(k: int, sim: bool = True, rate_hz: float = 1000.0) -> tuple:
    """A plausible frame for tick k (gap around 40 um, 30 kPa, 3 V)."""
    f = [0.0] * len(FIELD_NAMES)
    for i in _INTS:
        f[i] = 0
    f[INDEX["t_s"]] = k / rate_hz
    f[INDEX["tick"]] = k
    f[INDEX["period_s"]] = 1.0 / rate_hz
    for s in range(1, 5):
        f[INDEX[f"gap_{s}_m"]] = 40e-6 + 1e-7 * s + 1e-8 * math.sin(k / 10)
    f[INDEX["gap_m"]] = 40e-6 + 1e-8 * math.sin(k / 10)
    f[INDEX["set_point_m"]] = 40e-6
    f[INDEX["supply_pressure_Pa"]] = 30e3
    f[INDEX["valve_voltage_V"]] = 3.0
    f[INDEX["mode"]] = 2
    f[INDEX["sensor_ok"]] = 15
    for name in ("true_gap_m", "external_force_N", "film_force_N", "power_loss_W"):
        f[INDEX[name]] = (40e-6 if name == "true_gap_m" else 10.0) if sim else math.nan
    return tuple(f)


def frame(i: int, rate_hz: float = 1000.0) -> tuple:
    """A frame whose fields all differ, and differ from tick to tick."""
    out = []
    for j, name in enumerate(FIELD_NAMES):
        if name == "t_s":
            out.append(i / rate_hz)
        elif name == "tick":
            out.append(i)
        elif DTYPE[name].kind == "f":
            out.append((i + 1) * 10.0 ** -(j % 7) + j)
        elif DTYPE[name].itemsize == 1:
            out.append((i + j) % 3)
        else:
            out.append(i * 1000 + j)
    return tuple(out)


class FakeClock:
    """Virtual time, s: advanced by the test, never by the wall."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t
