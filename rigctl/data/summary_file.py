"""A run's ``summary.json`` read back and checked: a summary that is not an object, or a
figure of the wrong type, is a problem named in words, never an exception in a reader.

Every reader of a summary (``open_run``, ``rigctl runs``, ``export``, ``replay``) goes
through :func:`read_summary_checked`: the values of the wrong type are left out of the
summary it returns and each one is a problem (``summary.json: frames = "many" is not an
integer``), so a damaged file is flagged where it is read and the rest of it still serves.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Optional

#: The summary's file name in a run folder.
SUMMARY_NAME = "summary.json"

#: Counts: integers.
INTEGERS = frozenset({
    "frames", "batches", "dropped_frames", "trips", "exit_status", "missed_ticks", "late_ticks", "frames_seen",
    "loop_ticks", "loop_missed_ticks", "replay_ticks", "replay_first_difference_tick", "replay_operator_commands",
    "gap_missing_frames", "steady_frames",
})
#: Flags: true or false (``gap_held`` may also be null: not judged).
BOOLEANS = frozenset({"clean_close", "missed_ticks_warning", "replay_commands_identical", "gap_held",
                      "replay_within_tolerance"})
#: Words: strings (or null).
STRINGS = frozenset({
    "backend", "mode", "clock", "safety", "trip_cause", "trip_reason", "state", "gap_verdict", "timing_verdict",
    "start_utc", "stop_utc", "exit", "ended", "recording_failure", "recorder_error", "loop_safety",
    "loop_safety_reason", "loop_trip_cause", "loop_mode", "loop_law", "loop_state", "replay_of", "law",
    "replay_verdict", "gap_judged_over", "held_meaning",
})
#: The run's course: lists of [t_s, value] pairs (rigctl.data.judgement), and other lists.
LISTS = frozenset({"states", "modes", "set_points_m", "replay_overrides", "replay_reasons", "replay_event_problems",
                   "replay_changed_keys"})
#: A key ending in a unit is a figure: a number (or null: nothing to say).
UNIT_SUFFIXES = ("_m", "_s", "_W", "_V", "_Pa", "_hz", "_N", "_fraction", "_C", "_rad", "_um")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _kind_problem(key: str, v: Any) -> Optional[str]:
    """Why ``v`` is not what ``key`` holds, or None."""
    if key in LISTS:
        return None if isinstance(v, list) else "is not a list"
    if key in INTEGERS:
        if v is None and key == "replay_first_difference_tick":
            return None
        return None if isinstance(v, int) and not isinstance(v, bool) else "is not an integer"
    if key in BOOLEANS:
        return None if isinstance(v, bool) or (v is None and key == "gap_held") else "is not true or false"
    if key in STRINGS:
        return None if v is None or isinstance(v, str) else "is not a string"
    if key.endswith(UNIT_SUFFIXES):
        return None if v is None or _is_number(v) else "is not a number"
    return None


def _short(v: Any) -> str:
    text = json.dumps(v) if not isinstance(v, float) or math.isfinite(v) else repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def check_summary(data: Any) -> tuple[Optional[dict], list[str]]:
    """The summary ``data`` (a parsed ``summary.json``) with its wrongly typed values left out,
    and a problem for each; (None, [why]) when it is not an object at all."""
    if not isinstance(data, dict):
        kind = "a list" if isinstance(data, list) else type(data).__name__
        return None, [f"{SUMMARY_NAME} is not an object (it holds {kind}: {_short(data)})"]
    out, problems = {}, []
    for key, v in data.items():
        why = _kind_problem(str(key), v)
        if why is None:
            out[key] = v
        else:
            problems.append(f"{SUMMARY_NAME}: {key} = {_short(v)} {why}")
    return out, problems


def read_summary_checked(path: str | os.PathLike) -> tuple[Optional[dict], list[str]]:
    """``summary.json`` of the run folder ``path``, checked (see :func:`check_summary`).

    (None, []) when there is none (the run crashed, or is still recording); (None, [why])
    when it does not read as JSON."""
    p = Path(path) / SUMMARY_NAME
    if not p.is_file():
        return None, []
    try:
        data = json.loads(p.read_bytes().decode("utf-8"))
    except (OSError, ValueError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        return None, [f"{SUMMARY_NAME} unreadable ({' '.join(str(exc).split())[:120]})"]
    return check_summary(data)
