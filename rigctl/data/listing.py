"""Listing recorded runs: one :class:`RunInfo` per run folder, with its summary figures."""
from __future__ import annotations

import datetime as _dt
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from rigctl.data.files import iso_utc
from rigctl.data.reading import read_recording
from rigctl.data.runs import SUMMARY_KEYS, NotARunError, check_run_folder, read_summary


@dataclass(frozen=True)
class RunInfo:
    """One line of ``rigctl runs``: ``duration_s`` is the recorded rig-time span, s;
    ``figures`` the caller's numeric summary figures (empty for a crashed run)."""

    name: str
    path: Path
    start_utc: Optional[str]
    duration_s: float
    frames: int
    clean_close: bool
    dropped_frames: Optional[int]
    figures: dict = field(default_factory=dict)
    #: The summary's verdict on the gap (True held, False not, None not judged or no summary).
    gap_held: Optional[bool] = None


def _start_from_name(name: str) -> Optional[str]:
    m = re.match(r"^(\d{8}T\d{6}\.\d{3})Z", name)
    if not m:
        return None
    t = _dt.datetime.strptime(m.group(1), "%Y%m%dT%H%M%S.%f")
    return iso_utc(t.replace(tzinfo=_dt.timezone.utc))


def run_info(path: str | os.PathLike) -> RunInfo:
    """Summarise one run folder (reads the recording only when there is no summary)."""
    path = Path(path)
    check_run_folder(path)
    summary = read_summary(path)
    if summary is not None:
        figures = {k: v for k, v in summary.items() if k not in SUMMARY_KEYS
                   and isinstance(v, (int, float)) and not isinstance(v, bool)}
        return RunInfo(path.name, path, summary.get("start_utc"),
                       float(summary.get("duration_s") or 0.0),
                       int(summary.get("frames", 0)), bool(summary.get("clean_close")),
                       summary.get("dropped_frames"), figures, summary.get("gap_held"))
    # Crashed (or still running): count what the recording holds.
    table = read_recording(path)
    t = table.column("t_s") if "t_s" in table.column_names else None
    span = float(t[-1].as_py() - t[0].as_py()) if t is not None and len(t) else 0.0
    return RunInfo(path.name, path, _start_from_name(path.name), span, table.num_rows,
                   False, None, {})


def list_runs(root: str | os.PathLike = "runs") -> list[RunInfo]:
    """Every run folder directly under ``root``, oldest first (folder-name order).

    Sub-folders that are not runs are skipped; a missing ``root`` gives an empty list.
    """
    root = Path(root)
    if not root.is_dir():
        return []
    out = []
    for p in sorted(root.iterdir()):
        if not p.is_dir():
            continue
        try:
            out.append(run_info(p))
        except NotARunError:
            continue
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
