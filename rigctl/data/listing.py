"""Listing recorded runs: one :class:`RunInfo` per run folder, with its summary figures and
what is wrong with it (a damaged run is listed, never an error for the whole folder)."""
from __future__ import annotations

import datetime as _dt
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from drivers.recording import CORRUPT, RECORDING_NAME, TRUNCATED, quick_check, read_stream
from rigctl.data.events import EVENTS_NAME, read_event_log
from rigctl.data.files import iso_utc
from rigctl.data.reading import read_recording
from rigctl.data.runs import (CONFIG_NAME, SUMMARY_KEYS, NotARunError, check_run_folder, read_config_checked)
from rigctl.data.summary_file import SUMMARY_NAME, read_summary_checked


@dataclass(frozen=True)
class RunInfo:
    """One line of ``rigctl runs``.

    ``frames``: the good frames the recording holds (the summary's count when the
    recording cannot be read). ``duration_s`` is the recorded rig-time span, s; ``figures`` the caller's numeric
    summary figures (empty without a summary). ``mode``, ``clock``, ``ended`` and
    ``trip`` (the trip cause) come from the summary (``mode`` and ``clock`` from the
    configuration when there is none). ``recording`` is what the recording's framing
    says (``complete``, ``truncated``, ``corrupt``; checksums are verified by
    :func:`rigctl.data.runs.open_run`), ``recording_frames`` the frames it holds.
    ``problems``: why the run is damaged (none for a run that closed with a whole
    recording that matches its summary).
    """

    name: str
    path: Path
    start_utc: Optional[str]
    duration_s: float
    frames: int
    clean_close: bool
    dropped_frames: Optional[int]
    figures: dict = field(default_factory=dict)
    mode: Optional[str] = None
    clock: Optional[str] = None
    ended: Optional[str] = None
    trip: Optional[str] = None
    recording: str = "?"
    recording_frames: Optional[int] = None
    problems: tuple[str, ...] = ()
    #: The summary's verdict on the gap (True held, False not, None not judged or no summary).
    gap_held: Optional[bool] = None

    @property
    def damaged(self) -> bool:
        """True when the run did not close, or its files do not agree or do not read."""
        return bool(self.problems)


def _start_from_name(name: str) -> Optional[str]:
    m = re.match(r"^(\d{8}T\d{6}\.\d{3})Z", name)
    if not m:
        return None
    t = _dt.datetime.strptime(m.group(1), "%Y%m%dT%H%M%S.%f")
    return iso_utc(t.replace(tzinfo=_dt.timezone.utc))


def _short(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:160] or type(exc).__name__


def _summary_of(path: Path, problems: list[str]) -> Optional[dict]:
    summary, bad = read_summary_checked(path)
    problems += bad
    if summary is None and not bad:
        problems.append(f"no {SUMMARY_NAME} (the run crashed, or is still recording)")
    return summary


def _events_of(path: Path, closed: bool, problems: list[str]) -> None:
    """The event log's problems: bad lines (each skipped by the readers), or none at all
    for a run that closed."""
    p = path / EVENTS_NAME
    if not p.is_file():
        if closed:
            problems.append(f"no {EVENTS_NAME}")
        return
    try:
        read = read_event_log(p)
    except OSError as exc:
        problems.append(f"{EVENTS_NAME} unreadable ({_short(exc)})")
        return
    problems += read.problems
    if read.cut and closed:
        problems.append(f"{EVENTS_NAME}: its last line is cut although the run closed")


def _int(v: Any) -> Optional[int]:
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def _float(v: Any) -> Optional[float]:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _check_recording(path: Path, verify: bool) -> tuple[str, int, str]:
    """(integrity, frames, problem) of a run's recording: every batch verified, or with
    ``verify`` off only its framing read (fast: the batch headers, not the bodies)."""
    if verify:
        r = read_stream(path / RECORDING_NAME)
        return r.integrity, r.frames_good, r.problem
    q = quick_check(path / RECORDING_NAME)
    return q.integrity, q.frames, q.problem


def run_info(path: str | os.PathLike, verify: bool = True) -> RunInfo:
    """Summarise one run folder; a damaged one is described, never an error.

    Reads ``summary.json``, ``config.toml`` and the recording: every batch and its
    checksum, or with ``verify`` off only the stream's framing (which finds a cut or a
    broken stream, not a changed value). Raises :class:`NotARunError` only for a folder
    that is not a run at all (neither a run's name nor any of its files).
    """
    path = Path(path)
    if not path.is_dir():
        check_run_folder(path)          # the error that names what it is
    files = [n for n in (RECORDING_NAME, CONFIG_NAME, SUMMARY_NAME, EVENTS_NAME) if (path / n).exists()]
    if not files and _start_from_name(path.name) is None:
        raise NotARunError(f"{path} is not a run folder")
    problems: list[str] = []
    summary = _summary_of(path, problems)
    config = read_config_checked(path, problems)
    _events_of(path, summary is not None, problems)
    try:
        recording, rec_frames, problem = _check_recording(path, verify)
        if recording == CORRUPT:
            problems.append(f"recording corrupt: {problem}")
        elif recording == TRUNCATED and summary is not None:
            problems.append(f"recording truncated: {problem}")
    except FileNotFoundError:
        recording, rec_frames = "missing", None
        problems.append(f"no {RECORDING_NAME}")
    except Exception as exc:  # noqa: BLE001 (a listing describes every run, whatever is wrong)
        recording, rec_frames = "unreadable", None
        problems.append(f"{RECORDING_NAME} unreadable ({_short(exc)})")
    s = summary or {}
    frames = _int(s.get("frames"))
    if summary is not None and rec_frames is not None and frames is not None and frames != rec_frames:
        problems.append(f"{SUMMARY_NAME} says {frames} frames, the recording holds {rec_frames}")
    section = (lambda name: config.get(name) if isinstance(config.get(name), dict) else {})
    figures = {k: v for k, v in s.items() if k not in SUMMARY_KEYS
               and isinstance(v, (int, float)) and not isinstance(v, bool)}
    duration = _float(s.get("duration_s"))
    if duration is None:
        duration = 0.0
        if rec_frames:
            try:
                t = read_recording(path).column("t_s")
                duration = float(t[-1].as_py() - t[0].as_py()) if len(t) else 0.0
            except Exception:  # noqa: BLE001 (already described by the quick check)
                pass
    ended = s.get("ended") if isinstance(s.get("ended"), str) else None
    trip = s.get("trip_cause") if s.get("safety") == "tripped" else None
    return RunInfo(
        path.name, path, s.get("start_utc") if isinstance(s.get("start_utc"), str) else _start_from_name(path.name),
        float(duration), frames if rec_frames is None else rec_frames,
        bool(s.get("clean_close")) and not problems, _int(s.get("dropped_frames")), figures,
        mode=s.get("mode") or section("control").get("mode"), clock=s.get("clock") or section("loop").get("clock"),
        ended=ended, trip=None if trip is None else str(trip), recording=recording,
        recording_frames=rec_frames, problems=tuple(problems),
        gap_held=s.get("gap_held") if isinstance(s.get("gap_held"), bool) else None)


def list_runs(root: str | os.PathLike = "runs", verify: bool = True) -> list[RunInfo]:
    """Every run folder directly under ``root``, oldest first (folder-name order).

    A damaged run is listed with its problems (:attr:`RunInfo.problems`), never an
    error for the whole folder; sub-folders that are not runs are skipped; a missing
    ``root`` gives an empty list. ``verify``: see :func:`run_info`.
    """
    root = Path(root)
    if not root.is_dir():
        return []
    out = []
    for p in sorted(root.iterdir()):
        if not p.is_dir():
            continue
        try:
            out.append(run_info(p, verify))
        except NotARunError:
            continue
        except Exception as exc:  # noqa: BLE001 (one run must not hide the others)
            out.append(RunInfo(p.name, p, _start_from_name(p.name), 0.0, 0, False, None,
                               problems=(f"unreadable ({_short(exc)})",)))
    return out


def find_run(name: str | os.PathLike, root: str | os.PathLike = "runs") -> Path:
    """The run folder ``name`` names: a path, a folder name under ``root`` (as ``rigctl runs``
    prints it), or a part of one that only one run folder under ``root`` has (its id).

    Raises :class:`NotARunError` naming what was looked for, and the candidates when several match.
    """
    p = Path(name)
    if p.is_dir():
        return p
    root = Path(root)
    if (root / p).is_dir():
        return root / p
    text = str(name).rstrip("/")
    matches = sorted(q for q in root.iterdir() if q.is_dir() and text in q.name) if root.is_dir() else []
    if len(matches) == 1:
        return matches[0]
    if not matches:
        raise NotARunError(f"no run {text!r}: it does not exist, and no run folder under {root}/ has it in its name "
                           "(list runs with: rigctl runs)")
    raise NotARunError(f"{text!r} names {len(matches)} runs under {root}/: "
                       + ", ".join(q.name for q in matches[:5]) + ("..." if len(matches) > 5 else ""))
