"""Frames and events as rerun data: the entity paths, their units, and the senders.

Entity paths carry the display unit (the recording stays SI); both timelines are set
on everything: ``t`` the rig's acquisition time (a duration in s), ``tick`` the tick.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Sequence

import numpy as np
import rerun as rr

from rigctl.control.frame import FIELD_NAMES, INDEX, EventKind
from rigctl.view.film_map import PRESSURE_MAP, TEMPERATURE_MAP, PadGeometry, send_map
from rigctl.view.readouts import Readouts, send_event_rows

N_FIELDS = len(FIELD_NAMES)

#: (entity path, ((frame field, scale to the display unit, series name), ...), sim only)
SERIES: tuple[tuple[str, tuple[tuple[str, float, str], ...], bool], ...] = (
    ("gap/sensors_um", tuple((f"gap_{i}_m", 1e6, f"probe {i} (µm)") for i in range(1, 5)), False),
    ("gap/estimate_um", (("gap_m", 1e6, "gap estimate (µm)"), ("set_point_m", 1e6, "set point (µm)")), False),
    ("gap/true_um", (("true_gap_m", 1e6, "true gap, sim (µm)"),), True),
    ("error/gap_error_um", (("error_m", 1e6, "set point − gap (µm)"),), False),
    ("supply/pressure_kPa", (("supply_pressure_Pa", 1e-3, "supply pressure (kPa)"),), False),
    ("valve/voltage_V", (("valve_voltage_V", 1.0, "valve voltage (V)"),), False),
    ("pid/terms_V", (("p_term_V", 1.0, "gap term, PID's P (V)"), ("i_term_V", 1.0, "offset term, PID's I (V)"),
                     ("d_term_V", 1.0, "rate term, PID's D (V)")), False),
    ("disk/tilt_urad", (("tilt_x_rad", 1e6, "tilt x (µrad)"), ("tilt_y_rad", 1e6, "tilt y (µrad)")), False),
    ("disk/runout_um", (("runout_m", 1e6, "runout (µm)"),), False),
    ("timing/lateness_us", (("lateness_s", 1e6, "lateness (µs)"),), False),
    ("timing/compute_us", (("compute_s", 1e6, "compute (µs)"),), False),
    ("timing/period_us", (("period_s", 1e6, "period (µs)"),), False),
    ("timing/missed_ticks", (("missed_ticks", 1.0, "missed ticks"),), False),
    ("state/codes", (("mode", 1.0, "mode (0 passive, 1 manual, 2 active)"),
                     ("safety", 1.0, "safety (0 ok, 1 warning, 2 tripped)")), False),
    ("sim/force_N", (("external_force_N", 1.0, "external load (N)"), ("film_force_N", 1.0, "film force (N)")), True),
    ("sim/power_loss_W", (("power_loss_W", 1.0, "friction power loss (W)"),), True),
)
#: Colours of the gap panel's series, told apart at a glance: the probes in muted blues
#: behind, the estimate white, the set point yellow, the simulated rig's true gap orange.
#: Every panel with several series has its colours set here, and its title names them
#: (rigctl.view.blueprint): no legend over the traces.
COLORS: dict[str, list[tuple[int, int, int]]] = {
    "gap/sensors_um": [(70, 110, 170), (90, 140, 200), (110, 165, 220), (140, 190, 235)],
    "gap/estimate_um": [(240, 240, 240), (250, 210, 60)],
    "gap/true_um": [(240, 130, 50)],
    "pid/terms_V": [(80, 150, 240), (240, 150, 50), (90, 200, 120)],
    "disk/tilt_urad": [(80, 150, 240), (240, 150, 50)],
    "sim/force_N": [(230, 80, 70), (90, 200, 120)],
}
#: Entity paths of the scalar series, and of the sim-only ones.
SCALAR_PATHS: tuple[str, ...] = tuple(p for p, _, _ in SERIES)
SIM_PATHS: tuple[str, ...] = tuple(p for p, _, sim in SERIES if sim)
FILM_PRESSURE_PATH = "film/pressure_kPa"
FILM_TEMPERATURE_PATH = "film/temperature_C"
EVENTS_PATH = "events"
STATUS_PATH = "liveview/status"
DROPPED_PATH = "liveview/dropped_frames"

_I_T = INDEX["t_s"]
_I_TICK = INDEX["tick"]
_I_TRUE = INDEX["true_gap_m"]
_I_PS = INDEX["supply_pressure_Pa"]
_SERIES_IDX = tuple((path, np.array([INDEX[f] for f, _, _ in s]), np.array([k for _, k, _ in s]), sim)
                    for path, s, sim in SERIES)

# Event kinds shown as warnings / errors in the text log.
_ERROR_KINDS = {EventKind.FAULT.label, EventKind.ERROR.label, EventKind.TRIP.label}
_WARN_KINDS = {EventKind.SAFETY.label, EventKind.FALLBACK.label, EventKind.DROPPED.label}


def send_static_names(rec: Any, sim: bool = True) -> None:
    """Series names (with units) for every scalar entity, as static data."""
    for path, series, is_sim in SERIES:
        if is_sim and not sim:
            continue
        colors = COLORS.get(path)
        rec.log(path, rr.SeriesLines(names=[name for _, _, name in series],
                                     **({"colors": colors} if colors else {})), static=True)


def send_frame_columns(rec: Any, column: Callable[[int], np.ndarray], n: int,
                       *, include_sim: bool | None = None, readouts: Readouts | None = None) -> list[str]:
    """Log ``n`` frames given column-wise: ``column(field_index) -> float array (n,)``.

    One ``send_columns`` per entity. Sim-only entities are sent when ``include_sim`` is
    True, or (None) when any true gap in the batch is finite. With ``readouts`` the big
    readouts follow the frames (:mod:`rigctl.view.readouts`). Returns the paths sent.
    """
    if n == 0:
        return []
    t = np.asarray(column(_I_T), dtype=np.float64)
    tick = np.asarray(column(_I_TICK)).astype(np.int64)
    indexes = [rr.TimeColumn("t", duration=t), rr.TimeColumn("tick", sequence=tick)]
    if include_sim is None:
        include_sim = bool(np.isfinite(np.asarray(column(_I_TRUE), dtype=np.float64)).any())
    sent = []
    for path, idx, scale, sim in _SERIES_IDX:
        if sim and not include_sim:
            continue
        if len(idx) == 1:
            values = np.asarray(column(int(idx[0])), dtype=np.float64) * scale[0]
        else:
            values = np.column_stack([np.asarray(column(int(i)), dtype=np.float64) for i in idx]) * scale
        rec.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=values))
        sent.append(path)
        # Yield the GIL between entities: a batch holds it for a tenth of a millisecond at a
        # time instead of the ~5 ms of all of them, which a real-clock loop waiting for the
        # GIL at its deadline would lose (ticks missed, a tripped rig at 2 kHz).
        time.sleep(0)
    if readouts is not None:
        readouts.frames(rec, column, n)
    return sent


def event_text(kind: str, detail: dict) -> tuple[str, str]:
    """An event as one text-log line and its level (INFO, WARN, ERROR)."""
    level = "INFO"
    if kind in _ERROR_KINDS:
        level = "ERROR"
    elif kind in _WARN_KINDS:
        level = "WARN"
        if kind == EventKind.SAFETY.label and detail.get("to") == "tripped":
            level = "ERROR"
    if kind == EventKind.MODE.label and "to" in detail:
        text = f"mode {detail.get('from')} -> {detail['to']}"
    elif kind == EventKind.SAFETY.label:
        text = f"safety {detail.get('from')} -> {detail.get('to')}: {detail.get('reason') or ''}".rstrip(": ")
    elif kind == EventKind.SET_POINT.label and "set_point_m" in detail:
        text = f"set point {float(detail['set_point_m']) * 1e6:.3f} um"
        if detail.get("ramp_rate_m_s"):
            text += f" (ramp {float(detail['ramp_rate_m_s']) * 1e6:g} um/s)"
    else:
        parts = ", ".join(f"{k}={v}" for k, v in detail.items() if k not in ("wall_utc",))
        text = f"{kind}: {parts}" if parts else kind
    return text, level


def send_events(rec: Any, events: Sequence[tuple[float, str, dict]], rate_hz: float,
                readouts: Readouts | None = None) -> None:
    """Log ``(t_s, kind, detail)`` events as TextLog rows on both timelines, and in the
    events table (``readouts``: the stream's, whose table keeps the rows so far).

    The ``tick`` of an event is ``round(t_s * rate_hz)`` (exact on the virtual clock,
    the nearest tick on the real one).
    """
    if not events:
        return
    t = np.array([float(e[0]) for e in events])
    texts, levels = zip(*(event_text(k, d) for _, k, d in events))
    tick = np.round(t * rate_hz).astype(np.int64)
    rec.send_columns(EVENTS_PATH,
                     indexes=[rr.TimeColumn("t", duration=t), rr.TimeColumn("tick", sequence=tick)],
                     columns=rr.TextLog.columns(text=list(texts), level=list(levels)))
    send_event_rows(rec, events, rate_hz, readouts.table if readouts is not None else None)


def send_film(rec: Any, t_s: float, tick: int, pressure_Pa: np.ndarray, temperature_C: np.ndarray,
              geometry: PadGeometry | None = None) -> None:
    """Log one pad's pressure (as kPa) and temperature (deg C) fields at rig time ``t_s``;
    with the pad's ``geometry`` also as maps at their physical size (:mod:`rigctl.view.film_map`)."""
    rec.set_time("t", duration=float(t_s))
    rec.set_time("tick", sequence=int(tick))
    names = ["radius", "angle"]
    rec.log(FILM_PRESSURE_PATH, rr.Tensor(np.asarray(pressure_Pa, dtype=np.float32) * 1e-3, dim_names=names))
    time.sleep(0)  # the GIL to a real-clock loop between entities (see send_frame_columns)
    rec.log(FILM_TEMPERATURE_PATH, rr.Tensor(np.asarray(temperature_C, dtype=np.float32), dim_names=names))
    time.sleep(0)
    if geometry is not None:
        send_map(rec, PRESSURE_MAP, geometry, np.asarray(pressure_Pa) * 1e-3, "kPa")
        send_map(rec, TEMPERATURE_MAP, geometry, np.asarray(temperature_C), "°C")
