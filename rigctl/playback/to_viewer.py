"""A recorded run to the rerun viewer or an ``.rrd``.

:func:`replay_to_viewer` sends a run's recording with its recorded timelines (``t`` = the
rig's acquisition time, ``tick``), its events and the live view's blueprint, so it can be
scrubbed. By default as fast as possible (big ``send_columns`` calls); ``speed=X`` paces
it like a live run at X times real time. ``t_from`` / ``t_to`` cut a window of rig time, s.
"""
from __future__ import annotations

import math
import os
import time
from typing import Any, Callable, Sequence

import numpy as np

from model.config import ModelConfig
from rigctl.control.frame import FIELD_NAMES, INDEX
from rigctl.data.runs import Run, open_run
from rigctl.playback.errors import ReplayError
from rigctl.view.blueprint import default_blueprint
from rigctl.view.encoding import send_events, send_film, send_frame_columns, send_static_names
from rigctl.view.film_map import PadGeometry
from rigctl.view.film_worker import solve_film
from rigctl.view.readouts import Readouts
from rigctl.view.sinks import open_stream


def _window(t: np.ndarray, t_from: float | None, t_to: float | None) -> tuple[int, int]:
    for name, v in (("t_from", t_from), ("t_to", t_to)):
        if v is not None and not math.isfinite(float(v)):
            raise ReplayError(f"{name}={v!r} s; allowed: a finite rig time in s")
    if t_from is not None and t_to is not None and not float(t_from) < float(t_to):
        raise ReplayError(f"--from {t_from} s must be before --to {t_to} s")
    i0 = 0 if t_from is None else int(np.searchsorted(t, float(t_from), side="left"))
    i1 = len(t) if t_to is None else int(np.searchsorted(t, float(t_to), side="right"))
    return i0, i1


def model_config_of(run: Run) -> Any:
    """The film model's configuration recorded with a run (None if it has none)."""
    parts = {k: run.config[k] for k in ("bearing", "fluid", "operating", "solver") if k in run.config}
    if not parts:
        return None
    try:
        return ModelConfig.model_validate(parts)
    except Exception:
        return None


def replay_to_viewer(run_path: str | os.PathLike, sinks: Sequence[Any], speed: float | None = None,
                     t_from: float | None = None, t_to: float | None = None, *,
                     application_id: str = "rigctl", film_images_hz: float = 1.0,
                     batch_rows: int = 200_000, hold: Callable[[list[str]], Any] | None = None) -> dict[str, Any]:
    """Send a recorded run to the viewer / an ``.rrd``; return what was sent.

    Args:
        run_path: run folder.
        sinks: live-view sink specs (``"rrd:FILE"``, ``"spawn"``, ``"connect:URL"``, ``"serve"``).
        speed: None: as fast as possible; X > 0: paced at X times real time.
        t_from, t_to: window of rig time, s (inclusive).
        film_images_hz: film field images per second of rig time for runs of the
            simulated rig (0: none).
        batch_rows: rows per ``send_columns`` call when not paced.
        hold: called with the sinks' descriptions once everything is sent and flushed,
            before the stream closes: a ``serve`` sink serves as long as it does not return
            (``rigctl replay --viewer serve`` waits for Ctrl-C there).

    Returns:
        ``rows``, ``t_first_s``, ``t_last_s``, ``events``, ``film_images``, ``wall_s``,
        ``sinks``, ``messages``.
    """
    if speed is not None:
        speed = float(speed)
        if not (speed > 0 and math.isfinite(speed)):
            raise ReplayError(f"speed={speed!r}; allowed: a positive number (1 = real time, 10 = ten times faster)")
    film_images_hz = float(film_images_hz)
    if not film_images_hz >= 0:
        raise ReplayError(f"film_images_hz={film_images_hz!r}; allowed: >= 0")
    wall0 = time.perf_counter()
    run = open_run(run_path)
    table = run.table
    t_all = table.column("t_s").to_numpy()
    i0, i1 = _window(t_all, t_from, t_to)
    n = i1 - i0
    sub = table.slice(i0, n)
    cols = [np.asarray(sub.column(name).to_numpy()) if name in sub.column_names
            else np.full(n, math.nan) for name in FIELD_NAMES]
    t = cols[INDEX["t_s"]]
    has_truth = bool(n and np.isfinite(cols[INDEX["true_gap_m"]]).any())
    mc = model_config_of(run) if (has_truth and film_images_hz > 0) else None
    rate = float(run.config.get("loop", {}).get("rate_hz") or 0) or _rate_of(t)
    geometry = PadGeometry(mc) if mc is not None else None
    bp = default_blueprint(sim=has_truth, film=mc is not None, live_window_s=None if speed is None else 10.0,
                           film_bounds_mm=geometry.bounds_mm() if geometry is not None else None)
    rec, described, messages = open_stream(sinks, application_id, bp)
    out: dict[str, Any] = {"rows": 0, "t_first_s": float(t[0]) if n else None,
                           "t_last_s": float(t[-1]) if n else None, "events": 0, "film_images": 0,
                           "sinks": described, "messages": messages}
    if rec is None:
        out["wall_s"] = time.perf_counter() - wall0
        return out
    try:
        rec.send_recording_name(run.name)
        send_static_names(rec, sim=has_truth)
        lo = -math.inf if t_from is None else float(t_from)
        hi = math.inf if t_to is None else float(t_to)
        events = [(float(e["t_s"]), e["kind"], e.get("detail") or {}) for e in run.events
                  if lo <= float(e.get("t_s", 0.0)) <= hi]
        events.sort(key=lambda e: e[0])
        readouts = Readouts()
        readouts.events(events)
        if speed is None:
            for a in range(0, n, batch_rows):
                b = min(n, a + batch_rows)
                send_frame_columns(rec, lambda i, a=a, b=b: cols[i][a:b], b - a, include_sim=has_truth,
                                   readouts=readouts)
            send_events(rec, events, rate, readouts)
        else:
            _paced(rec, cols, t, n, speed, events, rate, has_truth, readouts)
        out["rows"] = n
        out["events"] = len(events)
        if mc is not None and n:
            out["film_images"] = _film_images(rec, mc.model_dump(mode="json"), cols, t, film_images_hz, geometry)
        rec.flush(timeout_sec=60.0)
        if hold is not None:
            hold(described)  # a server goes on serving what was sent (until the caller returns)
    finally:
        try:
            rec.disconnect()
        except Exception:
            pass
    out["wall_s"] = time.perf_counter() - wall0
    return out


def _rate_of(t: np.ndarray) -> float:
    if len(t) < 2:
        return 1.0
    d = float(np.median(np.diff(t)))
    return 1.0 / d if d > 0 else 1.0


def _paced(rec: Any, cols: list, t: np.ndarray, n: int, speed: float, events: list, rate: float,
           has_truth: bool, readouts: Readouts) -> None:
    # Send what is due every 50 ms of wall time: X times real time.
    step_wall = 0.05
    wall0 = time.perf_counter()
    t0 = float(t[0]) if n else 0.0
    a = 0
    ev_i = 0
    while a < n:
        due_t = t0 + (time.perf_counter() - wall0 + step_wall) * speed
        b = int(np.searchsorted(t, due_t, side="right"))
        b = min(n, max(b, a + 1))
        send_frame_columns(rec, lambda i: cols[i][a:b], b - a, include_sim=has_truth, readouts=readouts)
        t_end = float(t[b - 1])
        j = ev_i
        while j < len(events) and events[j][0] <= t_end:
            j += 1
        if j > ev_i:
            send_events(rec, events[ev_i:j], rate, readouts)
            ev_i = j
        a = b
        wake = wall0 + (t_end - t0) / speed
        delay = wake - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    if ev_i < len(events):
        send_events(rec, events[ev_i:], rate, readouts)


def _film_images(rec: Any, model_dict: dict, cols: list, t: np.ndarray, hz: float,
                 geometry: PadGeometry | None = None) -> int:
    # In this process: a replay has no loop whose GIL time it could steal.
    gap = cols[INDEX["true_gap_m"]]
    ps = cols[INDEX["supply_pressure_Pa"]]
    tick = cols[INDEX["tick"]]
    count = 0
    for target in np.arange(float(t[0]), float(t[-1]) + 1e-12, 1.0 / hz):
        k = min(len(t) - 1, int(np.searchsorted(t, target)))
        h, p = float(gap[k]), float(ps[k])
        if not (math.isfinite(h) and h > 0 and math.isfinite(p)):
            continue
        pressure, temperature = solve_film(model_dict, h, max(0.0, p))
        send_film(rec, float(t[k]), int(tick[k]), pressure, temperature, geometry)
        count += 1
    return count
