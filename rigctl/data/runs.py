"""Run folders: the recording, the exact configuration, the event log and the summary.

A run is one folder under a root (``runs/`` by default)::

    runs/20260509T073525.123Z_3f9a1c[_name]/
        config.toml       the exact configuration used (written at creation)
        recording.arrow   Arrow IPC stream of frames (see rigctl.data.recorder)
        events.jsonl      one JSON object per line: t_s, wall_utc, kind, detail
        summary.json      written at close: caller figures + counters; absent after a crash

:mod:`rigctl.data.run_folder` makes them (:func:`~rigctl.data.run_folder.create_run`),
:mod:`rigctl.data.listing` lists them; this module opens one in one call::

    from rigctl.data.runs import open_run
    run = open_run("runs/20260509T073525.123Z_3f9a1c")
    run.table      # pyarrow.Table, up to the last complete batch even after a crash
    run.frames     # numpy structured array with rigctl.control.frame.DTYPE
"""
from __future__ import annotations

import os
import tomllib
from functools import cached_property
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pyarrow as pa

from drivers.errors import RigctlError
from drivers.recording import CORRUPT, RECORDING_NAME, StreamRead
from rigctl.data.events import EVENTS_NAME, read_event_log
from rigctl.data.reading import read_recording_stream, table_to_frames
from rigctl.data.summary_file import SUMMARY_NAME, read_summary_checked

CONFIG_NAME = "config.toml"

#: Keys the run writes into summary.json itself (they win over caller figures).
SUMMARY_KEYS = ("frames", "batches", "duration_s", "wall_duration_s", "t_first_s",
                "t_last_s", "dropped_frames", "clean_close", "start_utc", "stop_utc",
                "exit", "ended", "exit_status", "recording_failure", "recorder_error")


class NotARunError(RigctlError, FileNotFoundError):
    """A folder that lacks the files of a run."""

    exit_status = 2


class Run:
    """A recorded run opened for reading (see :func:`open_run`).

    ``table`` (pyarrow.Table) and ``frames`` (numpy structured array) are read on first
    use; ``config`` (dict), ``events`` (list of dicts) and ``summary`` (dict, or None
    when the process died before closing the run, or when it does not read: see
    ``problems``) are read at open.
    """

    def __init__(self, path: Path):
        self.path = path
        self.name = path.name
        #: What is wrong with the run's files besides the recording (its own state is
        #: :attr:`recording`): a missing or unreadable configuration, bad lines of the event
        #: log (each skipped), a summary that is not an object or holds a wrongly typed figure.
        self.problems: list[str] = []
        #: The problems of the event log alone (a replay through the controller needs it whole).
        self.event_problems: list[str] = []
        self.config: dict = read_config_checked(path, self.problems)
        ev = path / EVENTS_NAME
        self.events: list[dict] = []
        if ev.is_file():
            try:
                read = read_event_log(ev)
                self.events = read.events
                self.event_problems = list(read.problems)
            except OSError as exc:
                self.event_problems = [f"{EVENTS_NAME} unreadable ({exc})"]
        self.problems += self.event_problems
        summary, problems = read_summary_checked(path)
        self.summary: Optional[dict] = summary
        self.problems += problems
        if ev.is_file() is False and summary is not None:
            self.problems.append(f"no {EVENTS_NAME}")
            self.event_problems.append(f"no {EVENTS_NAME}")

    @cached_property
    def _read(self) -> StreamRead:
        return read_recording_stream(self.path / RECORDING_NAME)

    @property
    def table(self) -> pa.Table:
        """The recording's good frames: up to its last complete batch, or to the batch
        before the damage (:attr:`recording` says which)."""
        return self._read.table

    @cached_property
    def frames(self) -> np.ndarray:
        """The recording as a numpy structured array (one row per frame)."""
        return table_to_frames(self.table)

    def columns(self, names: Sequence[str], end_frame: bool = True) -> np.ndarray:
        """Some fields of the recording as a numpy structured array (one row per frame):
        what :attr:`frames` holds of them, without converting the other fields (a 20 kHz
        run of 12 s is 70 MB of frames). ``end_frame=False``: without the session's
        safe-state frame at the end (:attr:`end_row`)."""
        table = self.table if end_frame else self.session_table
        return table_to_frames(table.select(list(names)))

    @cached_property
    def end_row(self) -> Optional[int]:
        """The row of the session's safe-state frame (the frame of the tick that drove the
        safe state when the session ended: the recording's last row, named by the
        ``safe_state`` event), or None (a run cut before its end, or recorded before it)."""
        ticks = [e["detail"].get("tick") for e in self.events
                 if e.get("kind") == "safe_state" and isinstance(e.get("detail"), dict)]
        n = self._read.frames_good
        if not ticks or not isinstance(ticks[-1], int) or not n:
            return None
        last = self.table.column("tick")[n - 1].as_py()
        return n - 1 if last == ticks[-1] else None

    @property
    def session_table(self) -> pa.Table:
        """:attr:`table` without the safe-state frame of the session's end: the ticks of
        the session itself (what a study or a figure over the run's duration wants)."""
        return self.table if self.end_row is None else self.table.slice(0, self.end_row)

    @cached_property
    def session_frames(self) -> np.ndarray:
        """:attr:`session_table` as numpy frames."""
        return table_to_frames(self.session_table)

    @property
    def complete(self) -> bool:
        """True when the recording ends with its end-of-stream marker and every batch verifies."""
        return self._read.complete

    @property
    def recording(self) -> StreamRead:
        """The recording read back and checked: ``integrity`` (complete, truncated or
        corrupt), ``problem``, good frames and batches (see :mod:`drivers.recording`)."""
        return self._read

    @property
    def integrity(self) -> str:
        """``complete``, ``truncated`` or ``corrupt``."""
        return self._read.integrity

    @property
    def frames_recorded(self) -> Optional[int]:
        """Frames the run's summary says it recorded (None without a summary)."""
        n = (self.summary or {}).get("frames")
        return n if isinstance(n, int) and not isinstance(n, bool) else None

    @property
    def damaged(self) -> bool:
        """The recording is corrupt, or holds fewer good frames than the summary says were
        recorded. A recording a crash cut (no summary) is truncated, not damaged."""
        if self._read.integrity == CORRUPT:
            return True
        expected = self.frames_recorded
        return expected is not None and self._read.frames_good < expected

    def describe_recording(self) -> str:
        """One line: the recording's state, its good frames of those recorded, and the damage."""
        text = self._read.describe()
        expected = self.frames_recorded
        if expected is not None and self._read.frames_good != expected:
            text += f" (the summary says {expected} frames were recorded)"
        return text

    @property
    def batches(self) -> int:
        """Number of complete record batches in the recording."""
        return self._read.batches

    @property
    def clean_close(self) -> bool:
        """True when the run was closed and its recording ended cleanly."""
        return bool(self.summary and self.summary.get("clean_close"))

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r})"


def read_summary(path: Path) -> Optional[dict]:
    """``summary.json`` of the run folder ``path``, or None (the run has not closed, or the
    file is not a summary); wrongly typed values left out (:func:`read_summary_checked`
    says what they were)."""
    return read_summary_checked(path)[0]


def read_config_checked(path: Path, problems: list[str]) -> dict:
    """``config.toml`` of the run folder ``path`` ({} when it is missing or does not read:
    the reason goes into ``problems``)."""
    try:
        with open(path / CONFIG_NAME, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        problems.append(f"no {CONFIG_NAME}")
    except (OSError, ValueError) as exc:   # TOMLDecodeError and UnicodeDecodeError are ValueErrors
        problems.append(f"{CONFIG_NAME} unreadable ({' '.join(str(exc).split())[:160]})")
    return {}


def check_run_folder(path: Path) -> None:
    """FileNotFoundError or :class:`NotARunError` unless ``path`` holds a run (a recording;
    a run without its configuration is a run with a problem)."""
    if not path.exists():
        raise FileNotFoundError(f"run folder {path} does not exist")
    if not path.is_dir():
        raise NotARunError(f"{path} is not a run folder (it is a file)")
    if not (path / RECORDING_NAME).is_file():
        missing = [n for n in (RECORDING_NAME, CONFIG_NAME) if not (path / n).is_file()]
        raise NotARunError(f"{path} is not a run folder: missing {', '.join(missing)}")


def open_run(path: str | os.PathLike) -> Run:
    """Open the run folder at ``path`` for reading.

    Raises :class:`FileNotFoundError` when ``path`` does not exist and
    :class:`NotARunError` (naming the missing files) when it is not a run folder.
    """
    path = Path(path)
    check_run_folder(path)
    return Run(path)
