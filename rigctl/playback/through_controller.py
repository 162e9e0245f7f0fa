"""A recorded run through the controller again.

:func:`replay_through_controller` feeds the recorded measurements (the raw volts, through
the ``replay`` backend) to the controller again: the run's own ``config.toml`` with
``--set`` overrides, the loop of :func:`rigctl.session.run.build_loop`, one tick per recorded
row on the recorded run's own tick times, and the recorded operator commands (set point,
mode, gains, manual voltage, pump, trip, reset, mark) applied at the ticks they were
applied. The result is a new run folder whose ``recording.arrow`` holds the replayed loop's
frames (same schema as any run, so every tool reads it), plus ``compare.arrow`` (Arrow IPC
file, one row per tick: ``tick``, ``t_s``, ``recorded_valve_voltage_V``,
``replayed_valve_voltage_V``, ``difference_V``, ``recorded_pump_on``,
``replayed_pump_on``) and the comparison in ``summary.json``
(``replay_commands_identical``, ``replay_within_tolerance``, ``replay_verdict``, ...).

The ticks of a virtual-clock recording start at exactly one period apart, as the virtual
clock ran them: with the recorded configuration its commands come out bit-identical. A
real-clock recording's ticks started late and skipped deadlines; the replay ticks at
those same times (:class:`~rigctl.playback.recorded_clock.RecordedClock`: each tick's
deadline from its index and the deadlines missed before it, plus its recorded lateness),
so the law sees the periods it saw. The tick start is rebuilt from two rounded numbers,
so the commands agree to :data:`REAL_CLOCK_TOLERANCE_V`, not always to the bit. The plant
does not respond to the new commands (the measurements are the recorded ones): a what-if
shows what the controller would have commanded, not how the bearing would have moved.
"""
from __future__ import annotations

import copy
import math
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc

from drivers.channels import ChannelMap
from drivers.registry import create_rig
from rigctl.config.loading import apply_overrides, validate
from rigctl.control.frame import INDEX, OPERATOR_EVENTS, EventKind, Mode, SafetyState
from rigctl.data.runs import Run, open_run
from rigctl.data.run_folder import create_run
from rigctl.session.law import observer_for, read_plant
from rigctl.control.states import CommandRefused
from rigctl.playback.errors import ReplayError
from rigctl.playback.recorded_clock import RecordedClock, tick_starts
from rigctl.config.rig import SAFE_STATE_KEYS, SECTIONS, RigConfig
from rigctl.session.run import build_loop

COMPARE_NAME = "compare.arrow"


#: Real-clock recordings: the commands agree to this, V (the tick starts are rebuilt from
#: rounded numbers; see the module docstring). Virtual-clock recordings: exactly.
REAL_CLOCK_TOLERANCE_V = 1e-9


def _operator_events(run: Run, starts: np.ndarray) -> list[tuple[int, EventKind, dict]]:
    """(row, kind, detail) of the recorded operator commands: each at the first recorded
    tick that started at or after it (an event's time is the start of the tick that
    drained it; a real-clock run's ticks are not one period apart)."""
    out = []
    operator = {k.label: k for k in OPERATOR_EVENTS}
    for e in run.events:
        kind = operator.get(e.get("kind"))
        if kind is not None:
            # The tick it was drained at started at its time (both rounded the same way, to
            # within a nanosecond); a late tick's successor may start a fraction of a period on.
            row = int(np.searchsorted(starts, float(e["t_s"]) - 1e-9, side="left"))
            out.append((row, kind, e.get("detail") or {}))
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
    recorded_cfg, _ = replay_config(run, (), out_root)
    channel_map = ChannelMap(cfg.channels)
    rig = create_rig("replay", cfg.replay)
    n = rig.n_rows
    # A recording that ends with its session's safe-state frame: the replayed loop ends its
    # own session the same way, on that row (loop.end below), so the rows before it are ticks.
    end_row = _safe_state_row(run, recorded)
    n_ticks = n - 1 if end_row == n - 1 else n
    period = 1.0 / cfg.loop.rate_hz
    real = (run.config.get("loop") or {}).get("clock") == "real"
    cols = {k: recorded.column(k).to_numpy()[:n] for k in ("tick", "missed_ticks", "lateness_s")}
    clock = RecordedClock(period, cols["tick"], cols["missed_ticks"], cols["lateness_s"]) if real else None
    starts = (tick_starts(cols["tick"], cols["missed_ticks"], cols["lateness_s"], period)[0] if real
              else cols["tick"] * period)
    events = _operator_events(run, starts)
    refused: list[str] = []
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
                    _apply_or_note(loop_box["loop"], events[j], applied(events[j][0]), refused)
                    j += 1
                state["ev"] = j

            # The recorded run's observer law, designed from the model it recorded (the
            # replay backend knows nothing of the rig's mechanics).
            plant = read_plant(run.path) if cfg.control.law == "observer" else None
            observer = observer_for(cfg, rig, 1.0 / cfg.loop.rate_hz, plant) if plant is not None else None
            loop = build_loop(cfg, rig, channel_map, publish,
                              lambda t, kind, detail: out.event(kind, t, **detail), observer)
            if clock is not None:
                loop.clock = clock  # the recorded run's own tick times
            loop_box["loop"] = loop
            while state["ev"] < len(events) and events[state["ev"]][0] <= 0:
                _apply_or_note(loop, events[state["ev"]], applied(0), refused)
                state["ev"] += 1
            loop_summary = loop.run(n_ticks=n_ticks)
            loop.end(loop.clock.now(), "end of the recording")
            rec_v = recorded.column("valve_voltage_V").to_numpy()[:n]
            rec_pump = recorded.column("pump_on").to_numpy()[:n].astype(np.int8)
            diff = rep_v - rec_v
            same = bool(np.array_equal(rep_v, rec_v) and np.array_equal(rep_pump, rec_pump))
            bad = np.flatnonzero((rep_v != rec_v) | (rep_pump != rec_pump))
            _write_compare(out.path / COMPARE_NAME, recorded.column("tick").to_numpy()[:n],
                           recorded.column("t_s").to_numpy()[:n], rec_v, rep_v, diff, rec_pump, rep_pump)
            out.summary.update({f"loop_{k}": v for k, v in loop_summary.items()})
            max_diff = float(np.nanmax(np.abs(diff))) if n else 0.0
            tolerance = REAL_CLOCK_TOLERANCE_V if real else 0.0
            pumps_same = bool(np.array_equal(rep_pump, rec_pump))
            within = same or (pumps_same and not np.isnan(diff).any() and max_diff <= tolerance)
            facts = {
                "same": same, "within": within, "real": real, "tolerance": tolerance, "max_diff": max_diff,
                "overrides": list(overrides), "changes": _changed_keys(recorded_cfg, cfg),
                "event_problems": list(run.event_problems), "refused": refused,
                "dropped": (run.summary or {}).get("dropped_frames"),
                "missed": int(cols["missed_ticks"][-1]) if n else 0,
                "first": int(bad[0]) if bad.size else None, "events": events, "law": cfg.control.law,
            }
            out.summary.update({
                "replay_of": str(run.path),
                "replay_overrides": list(overrides),
                "replay_ticks": int(n),
                "replay_commands_identical": same,
                "replay_within_tolerance": within,
                "replay_tolerance_V": tolerance,
                "replay_max_abs_difference_V": max_diff,
                "replay_rms_difference_V": float(np.sqrt(np.nanmean(diff ** 2))) if n else 0.0,
                "replay_first_difference_tick": facts["first"],
                "replay_operator_commands": len(events),
                "replay_commands_refused": len(refused),
                "replay_event_problems": list(run.event_problems),
                "replay_changed_keys": facts["changes"],
                "replay_reasons": replay_reasons(facts),
                "replay_verdict": replay_verdict(facts),
            })
    finally:
        rig.close()
    return out.path


def _apply_or_note(loop: Any, event: tuple[int, EventKind, dict], applied_V: float | None,
                   refused: list[str]) -> None:
    """Apply a recorded command; one the loop refuses now (older recordings: gains under the
    observer law, a set point beyond the gap limits) is noted, not fatal."""
    row, kind, detail = event
    try:
        _apply(loop, kind, detail, applied_V)
    except (CommandRefused, ValueError) as exc:
        refused.append(f"tick {row}: {kind.label}: {' '.join(str(exc).split())}")


def _changed_keys(recorded: RigConfig, replayed: RigConfig) -> list[str]:
    """The dotted keys whose values the overrides changed (none: they gave the recorded values)."""
    def flat(d: Any, prefix: str = "") -> dict[str, Any]:
        if isinstance(d, dict):
            out: dict[str, Any] = {}
            for k, v in d.items():
                out.update(flat(v, f"{prefix}{k}."))
            return out
        return {prefix[:-1]: d}

    a, b = flat(recorded.model_dump(mode="json")), flat(replayed.model_dump(mode="json"))
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


def replay_reasons(f: dict[str, Any]) -> list[str]:
    """Why a replay's commands may differ from the recorded ones (empty: no reason to)."""
    out = []
    if f["overrides"] and not f["changes"]:
        out.append(f"the overrides ({', '.join(f['overrides'])}) give the recorded values: the configuration is "
                   "the recorded one")
    elif f["changes"]:
        out.append(f"a what-if: {', '.join(f['changes'])} changed")
        if f["same"]:
            pid = [k for k in f["changes"] if k.startswith(("control.kp", "control.ki", "control.kd",
                                                            "control.derivative", "control.anti_windup"))]
            if pid and f["law"] != "pid" and len(pid) == len(f["changes"]):
                out.append(f'the PID\'s keys do nothing under control.law = "{f["law"]}"')
    if f["event_problems"]:
        out.append(f"the event log is damaged ({'; '.join(f['event_problems'])}): operator commands it held are "
                   "missing from the replay")
    if f["refused"]:
        out.append(f"{len(f['refused'])} recorded command(s) refused now: {'; '.join(f['refused'][:3])}")
    if f["dropped"]:
        out.append(f"the recording dropped {f['dropped']} frames: the replay's ticks run past them")
    if f["real"]:
        out.append(f"a real-clock recording ({f['missed']} deadlines missed): replayed on its own tick times, "
                   f"commands compared within {f['tolerance']:g} V")
    return out


def replay_verdict(f: dict[str, Any]) -> str:
    """One sentence: identical, within the tolerance, or how far apart and from where."""
    if f["same"]:
        return "identical to the recorded commands"
    if f["within"]:
        return (f"within {f['tolerance']:g} V of the recorded commands (max |difference| {f['max_diff']:.3g} V: "
                "the tick times rebuilt from rounded numbers)")
    first = f["first"]
    at = ""
    if first is not None:
        here = [e[1].label for e in f["events"] if e[0] in (first - 1, first)]
        at = f"; first at tick {first}" + (f", where the recording has a {', '.join(here)} command" if here else "")
    return f"differ: max |difference| {f['max_diff']:.6g} V{at}"


def _safe_state_row(run: Run, recorded: pa.Table) -> int | None:
    """The row of the recording that holds its session's safe-state frame (the last, named
    by the ``safe_state`` event), or None (a recording from before that frame was kept)."""
    ticks = [e["detail"].get("tick") for e in run.events
             if e.get("kind") == EventKind.SAFE_STATE.label and isinstance(e.get("detail"), dict)]
    if not ticks or not isinstance(ticks[-1], int) or recorded.num_rows == 0:
        return None
    last = recorded.num_rows - 1
    return last if int(recorded.column("tick")[last].as_py()) == ticks[-1] else None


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
