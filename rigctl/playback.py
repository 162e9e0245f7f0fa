"""Recorded runs again: to the viewer, and through the controller.

``replay_to_viewer``
    Sends a run's recording to the rerun viewer or an ``.rrd`` with its recorded
    timelines (``t`` = the rig's acquisition time, ``tick``), its events and the live
    view's blueprint, so it can be scrubbed. By default as fast as possible (big
    ``send_columns`` calls); ``speed=X`` paces it like a live run at X times real time.
    ``t_from`` / ``t_to`` cut a window of rig time, s.

``replay_through_controller``
    Feeds the recorded measurements (the raw volts, through the ``replay`` backend) to
    the controller again: the run's own ``config.toml`` with ``--set`` overrides, the
    loop of :func:`rigctl.session.build_loop`, a virtual clock at the recorded rate, one
    tick per recorded row, and the recorded operator commands (set point, mode, gains,
    manual voltage, pump, trip, reset, mark) applied at the ticks they were applied. The
    result is a new run folder whose ``recording.arrow`` holds the replayed loop's frames
    (same schema as any run, so every tool reads it), plus ``compare.arrow`` (Arrow IPC
    file, one row per tick: ``tick``, ``t_s``, ``recorded_valve_voltage_V``,
    ``replayed_valve_voltage_V``, ``difference_V``, ``recorded_pump_on``,
    ``replayed_pump_on``) and the comparison figures in ``summary.json``
    (``replay_commands_identical``, ``replay_max_abs_difference_V``, ...).

    With the recorded configuration and a recording made on the virtual clock the
    commands come out bit-identical. A recording made on the real clock replays with
    the nominal period as the PID's ``dt`` (the recorded jitter is not reproduced), so
    its commands come out close, not identical. The plant does not respond to the new
    commands (the measurements are the recorded ones): a what-if shows what the
    controller would have commanded, not how the bearing would have moved.
"""
from __future__ import annotations

import copy
import math
import os
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc

from drivers.channels import ChannelMap
from drivers.registry import create_rig
from model.config import ModelConfig
from rigctl.config import apply_overrides, validate
from rigctl.control.frame import FIELD_NAMES, INDEX, OPERATOR_EVENTS, EventKind, Mode, SafetyState
from rigctl.data.runs import Run, open_run
from rigctl.data.writer import create_run
from rigctl.rig_config import SAFE_STATE_KEYS, SECTIONS, RigConfig
from rigctl.law_design import observer_for, read_plant
from rigctl.session import build_loop
from rigctl.view.blueprint import default_blueprint
from rigctl.view.encoding import send_events, send_film, send_frame_columns, send_static_names
from rigctl.view.film_map import PadGeometry
from rigctl.view.readouts import Readouts
from rigctl.view.film_worker import solve_film
from rigctl.view.sinks import open_stream

COMPARE_NAME = "compare.arrow"


class ReplayError(ValueError):
    """A replay argument is not valid; the message names it and what is allowed."""


# ====================================================================== to the viewer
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
                     batch_rows: int = 200_000) -> dict[str, Any]:
    """Send a recorded run to the viewer / an ``.rrd``; return what was sent.

    Args:
        run_path: run folder.
        sinks: live-view sink specs (``"rrd:FILE"``, ``"spawn"``, ``"connect:URL"``, ``"serve"``).
        speed: None: as fast as possible; X > 0: paced at X times real time.
        t_from, t_to: window of rig time, s (inclusive).
        film_images_hz: film field images per second of rig time for runs of the
            simulated rig (0: none).
        batch_rows: rows per ``send_columns`` call when not paced.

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
            send_events(rec, events, rate)
        else:
            _paced(rec, cols, t, n, speed, events, rate, has_truth, readouts)
        out["rows"] = n
        out["events"] = len(events)
        if mc is not None and n:
            out["film_images"] = _film_images(rec, mc.model_dump(mode="json"), cols, t, film_images_hz, geometry)
        rec.flush(timeout_sec=60.0)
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
            send_events(rec, events[ev_i:j], rate)
            ev_i = j
        a = b
        wake = wall0 + (t_end - t0) / speed
        delay = wake - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    if ev_i < len(events):
        send_events(rec, events[ev_i:], rate)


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


# ====================================================================== through the controller
def _operator_events(run: Run, rate_hz: float) -> list[tuple[int, EventKind, dict]]:
    out = []
    operator = {k.label: k for k in OPERATOR_EVENTS}
    for e in run.events:
        kind = operator.get(e.get("kind"))
        if kind is not None:
            out.append((int(round(float(e["t_s"]) * rate_hz)), kind, e.get("detail") or {}))
    out.sort(key=lambda x: x[0])
    return out


def _apply(loop: Any, kind: EventKind, d: dict, applied_V: float | None = None) -> None:
    if kind == EventKind.SET_POINT:
        loop.set_set_point(d["set_point_m"], d.get("ramp_rate_m_s", "keep"), source="replay")
    elif kind == EventKind.MODE:
        # The mode event carries the requested manual voltage (None: hold the applied
        # one, as set_mode does). A recording without the key falls back to the voltage
        # applied on that tick (``applied_V``), exact without a slew limit.
        v = d.get("manual_valve_voltage_V")
        if v is None and d["to"] == Mode.MANUAL.label:
            v = applied_V
        loop.set_mode(d["to"], v, source="replay")
    elif kind == EventKind.MANUAL_VOLTAGE:
        loop.set_manual_voltage(d["valve_voltage_V"], source="replay")
    elif kind == EventKind.GAINS:
        loop.set_gains(d.get("kp"), d.get("ki"), d.get("kd"), source="replay")
    elif kind == EventKind.PUMP:
        loop.set_pump(d["pump_on"], source="replay")
    elif kind == EventKind.RESET:
        loop.reset_safety(source="replay")
    elif kind == EventKind.TRIP:
        loop.trip(d.get("reason", "operator trip"), source="replay")
    elif kind == EventKind.MARK:
        loop.mark(d.get("text", ""), source="replay")
    elif kind == EventKind.DISARM:
        loop.disarm(source="replay")


def replay_config(run: Run, overrides: Sequence[str] = (), out_root: str | os.PathLike | None = None
                  ) -> tuple[Any, dict]:
    """The configuration of a controller replay of ``run``: its recorded configuration
    with ``overrides``, then the replay backend on the run, a virtual clock, and the
    output root. Returns ``(RigConfig, plain dict)``."""
    data = copy.deepcopy(dict(run.config))
    # What the recorded rig's safe state drove: runs recorded before the safe state moved
    # into the backend's section have it in [control] (and their frames record that).
    legacy = {k: data.get("control", {}).pop(k) for k in SAFE_STATE_KEYS if k in data.get("control", {})}
    data = apply_overrides(data, overrides, SECTIONS)
    backend = data.setdefault("rig", {}).get("backend", "sim")
    section = data.get(backend) if isinstance(data.get(backend), dict) else {}
    safe = {**{k: section[k] for k in SAFE_STATE_KEYS if k in section}, **legacy}
    data["rig"]["backend"] = "replay"
    data["replay"] = {"path": str(run.path), **safe}
    data.setdefault("loop", {})["clock"] = "virtual"
    rec = data.setdefault("recording", {})
    rec["root"] = str(out_root if out_root is not None else run.path.parent)
    rec["name"] = "replay"
    cfg = validate(RigConfig, data)
    return cfg, cfg.model_dump(mode="json", exclude_none=True)


def replay_through_controller(run_path: str | os.PathLike, overrides: Sequence[str] = (),
                              out_root: str | os.PathLike | None = None) -> Path:
    """Run the controller again on a run's recorded measurements; return the new run folder.

    ``overrides`` are ``section.key=value`` strings (as ``--set``) applied to the
    recorded configuration; ``out_root`` is where the new run folder goes (default:
    beside the recorded run). See the module docstring for what is compared.
    """
    run = open_run(run_path)
    recorded = run.table
    if recorded.num_rows == 0:
        raise ReplayError(f"run {run.path}: the recording has no complete batch to replay")
    cfg, raw = replay_config(run, overrides, out_root)
    channel_map = ChannelMap(cfg.channels)
    rig = create_rig("replay", cfg.replay)
    n = rig.n_rows
    events = _operator_events(run, cfg.loop.rate_hz)
    rep_v = np.full(n, math.nan)
    rep_pump = np.zeros(n, dtype=np.int8)
    i_v, i_pump, i_tick = INDEX["valve_voltage_V"], INDEX["pump_on"], INDEX["tick"]
    rec_valve = recorded.column("valve_voltage_V").to_numpy()
    rec_safety = recorded.column("safety").to_numpy()
    lo, hi = cfg.control.valve_min_V, cfg.control.valve_max_V

    def applied(k: int) -> float | None:
        # The recorded voltage of tick k, when it can be a manual voltage (see _apply).
        if cfg.control.slew_V_per_s is not None or not 0 <= k < n or rec_safety[k] == SafetyState.TRIPPED:
            return None
        v = float(rec_valve[k])
        return v if lo <= v <= hi else None

    try:
        out = create_run(cfg.recording.root, cfg.recording.name, raw,
                         batch_interval_s=cfg.recording.batch_interval_s,
                         fsync_interval_s=None,
                         start_detail={"backend": "replay", "replay_of": run.name,
                                       "overrides": list(overrides)})
        with out:
            state = {"ev": 0}
            loop_box: dict[str, Any] = {}

            def publish(frame: tuple) -> None:
                out.publish(frame)
                k = frame[i_tick]
                if k < n:
                    rep_v[k] = frame[i_v]
                    rep_pump[k] = frame[i_pump]
                nxt = k + 1
                j = state["ev"]
                while j < len(events) and events[j][0] <= nxt:
                    _apply(loop_box["loop"], events[j][1], events[j][2], applied(events[j][0]))
                    j += 1
                state["ev"] = j

            # The recorded run's observer law, designed from the model it recorded (the
            # replay backend knows nothing of the rig's mechanics).
            plant = read_plant(run.path) if cfg.control.law == "observer" else None
            observer = observer_for(cfg, rig, 1.0 / cfg.loop.rate_hz, plant) if plant is not None else None
            loop = build_loop(cfg, rig, channel_map, publish,
                              lambda t, kind, detail: out.event(kind, t, **detail), observer)
            loop_box["loop"] = loop
            while state["ev"] < len(events) and events[state["ev"]][0] <= 0:
                _apply(loop, events[state["ev"]][1], events[state["ev"]][2], applied(0))
                state["ev"] += 1
            loop_summary = loop.run(n_ticks=n)
            rec_v = recorded.column("valve_voltage_V").to_numpy()[:n]
            rec_pump = recorded.column("pump_on").to_numpy()[:n].astype(np.int8)
            diff = rep_v - rec_v
            same = bool(np.array_equal(rep_v, rec_v) and np.array_equal(rep_pump, rec_pump))
            bad = np.flatnonzero((rep_v != rec_v) | (rep_pump != rec_pump))
            _write_compare(out.path / COMPARE_NAME, recorded.column("tick").to_numpy()[:n],
                           recorded.column("t_s").to_numpy()[:n], rec_v, rep_v, diff, rec_pump, rep_pump)
            out.summary.update({f"loop_{k}": v for k, v in loop_summary.items()})
            out.summary.update({
                "replay_of": str(run.path),
                "replay_overrides": list(overrides),
                "replay_ticks": int(n),
                "replay_commands_identical": same,
                "replay_max_abs_difference_V": float(np.nanmax(np.abs(diff))) if n else 0.0,
                "replay_rms_difference_V": float(np.sqrt(np.nanmean(diff ** 2))) if n else 0.0,
                "replay_first_difference_tick": int(bad[0]) if bad.size else None,
                "replay_operator_commands": len(events),
            })
    finally:
        rig.close()
    return out.path


def _write_compare(path: Path, tick: np.ndarray, t: np.ndarray, rec_v: np.ndarray, rep_v: np.ndarray,
                   diff: np.ndarray, rec_pump: np.ndarray, rep_pump: np.ndarray) -> None:
    table = pa.table({
        "tick": pa.array(tick, pa.int64()),
        "t_s": pa.array(t, pa.float64()),
        "recorded_valve_voltage_V": pa.array(rec_v, pa.float64()),
        "replayed_valve_voltage_V": pa.array(rep_v, pa.float64()),
        "difference_V": pa.array(diff, pa.float64()),
        "recorded_pump_on": pa.array(rec_pump, pa.int8()),
        "replayed_pump_on": pa.array(rep_pump, pa.int8()),
    })
    with pa.OSFile(str(path), "wb") as f, ipc.new_file(f, table.schema) as w:
        w.write_table(table)


def read_compare(run_path: str | os.PathLike) -> pa.Table:
    """The ``compare.arrow`` of a controller replay's run folder."""
    p = Path(run_path) / COMPARE_NAME
    if not p.is_file():
        raise FileNotFoundError(f"{run_path} has no {COMPARE_NAME}: it is not a controller replay "
                                "(make one with: rigctl replay RUN --control)")
    with pa.memory_map(str(p)) as f:
        return ipc.open_file(f).read_all()
