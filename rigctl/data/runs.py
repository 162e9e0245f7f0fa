"""Run folders: the recording, the exact configuration, the event log and the summary.

A run is one folder under a root (``runs/`` by default)::

    runs/20260509T073525.123Z_3f9a1c[_name]/
        config.toml       the exact configuration used (written at creation)
        recording.arrow   Arrow IPC stream of frames (see rigctl.data.recorder)
        events.jsonl      one JSON object per line: t_s, wall_utc, kind, detail
        summary.json      written at close: caller figures + counters; absent after a crash

Folder names start with the UTC creation time to the millisecond, so they sort in time
order; a random 6-hex-digit id makes them collision-safe (the folder is created with an
exclusive ``mkdir`` and a new id is drawn if it exists).

Open a run in one call::

    from rigctl.data.runs import open_run
    run = open_run("runs/20260509T073525.123Z_3f9a1c")
    run.table      # pyarrow.Table, up to the last complete batch even after a crash
    run.frames     # numpy structured array with rigctl.control.frame.DTYPE
"""
from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import os
import re
import secrets
import threading
import time
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser as a package
    import tomli as tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc

from rigctl.control.frame import DTYPE, FIELD_NAMES, EventKind
from rigctl.data.recorder import RECORDING_NAME, Recorder, frame_schema

log = logging.getLogger(__name__)

CONFIG_NAME = "config.toml"
EVENTS_NAME = "events.jsonl"
SUMMARY_NAME = "summary.json"


#: Keys the run writes into summary.json itself (they win over caller figures).
SUMMARY_KEYS = ("frames", "batches", "duration_s", "wall_duration_s", "t_first_s",
                "t_last_s", "dropped_frames", "clean_close", "start_utc", "stop_utc",
                "exit", "recorder_error")

# The end-of-stream marker of the Arrow IPC stream format: continuation token + length 0.
_EOS = b"\xff\xff\xff\xff\x00\x00\x00\x00"


class NotARunError(FileNotFoundError):
    """A folder that lacks the files of a run."""


# ====================================================================== TOML writer
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(key: Any) -> str:
    if not isinstance(key, str):
        raise TypeError(f"TOML keys must be str, got {key!r} ({type(key).__name__})")
    return key if _BARE_KEY.match(key) else _toml_str(key)


def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ch == "\r":
            out.append("\\r")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _plain(value: Any) -> Any:
    """numpy scalars/arrays, tuples, paths and pydantic models -> plain TOML types."""
    if hasattr(value, "model_dump"):           # pydantic v2 model
        return value.model_dump(mode="python")
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


def _toml_value(value: Any, where: str) -> str:
    value = _plain(value)
    if isinstance(value, bool):                # before int: bool is an int
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        r = repr(value)                        # shortest repr round-trips exactly
        return r if ("." in r or "e" in r or "n" in r) else r + ".0"
    if isinstance(value, str):
        return _toml_str(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v, f"{where}[{i}]")
                               for i, v in enumerate(value)) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v, f'{where}.{k}')}"
                               for k, v in value.items()) + "}"
    if value is None:
        raise TypeError(f"config key {where!r}: None has no TOML form (omit the key)")
    raise TypeError(f"config key {where!r}: cannot write {type(value).__name__} "
                    f"{value!r} as TOML (str, int, float, bool, lists, dicts)")


def _is_table(v: Any) -> bool:
    return isinstance(_plain(v), Mapping)


def _is_table_array(v: Any) -> bool:
    v = _plain(v)
    return isinstance(v, list) and len(v) > 0 and all(_is_table(x) for x in v)


def _write_table(lines: list[str], table: Mapping, path: list[str]) -> None:
    # TOML wants a table's own keys before any sub-table header.
    subtables, arrays = [], []
    for k, v in table.items():
        if _is_table(v):
            subtables.append((k, _plain(v)))
        elif _is_table_array(v):
            arrays.append((k, [_plain(x) for x in _plain(v)]))
        else:
            where = ".".join(path + [str(k)])
            lines.append(f"{_toml_key(k)} = {_toml_value(v, where)}")
    for k, v in subtables:
        sub = path + [_toml_key(k)]
        if lines:
            lines.append("")
        lines.append("[" + ".".join(sub) + "]")
        _write_table(lines, v, sub)
    for k, items in arrays:
        sub = path + [_toml_key(k)]
        for item in items:
            if lines:
                lines.append("")
            lines.append("[[" + ".".join(sub) + "]]")
            _write_table(lines, item, sub)


def dumps_toml(data: Mapping[str, Any]) -> str:
    """Nested dict of str/int/float/bool/lists -> TOML text (round-trips via tomllib).

    Sub-dicts become ``[tables]``, lists of dicts ``[[arrays of tables]]``, other lists
    inline arrays. numpy scalars, tuples, paths and pydantic models are converted.
    ``None`` and other types raise :class:`TypeError` naming the key.
    """
    data = _plain(data)
    if not isinstance(data, Mapping):
        raise TypeError(f"configuration must be a dict, got {type(data).__name__}")
    lines: list[str] = []
    _write_table(lines, data, [])
    return "\n".join(lines) + ("\n" if lines else "")


# ====================================================================== event log
def _utc_now() -> _dt.datetime:
    return _dt.datetime.now(_dt.timezone.utc)


def _iso(t: _dt.datetime) -> str:
    return t.isoformat(timespec="microseconds").replace("+00:00", "Z")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (set, frozenset, tuple)):
        return list(o)
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    if isinstance(o, BaseException):
        return repr(o)
    return str(o)


class EventLog:
    """Append-only ``events.jsonl``: one JSON object per line, flushed per event.

    Each line is ``{"t_s": ..., "wall_utc": ..., "kind": ..., "detail": {...}}`` where
    ``t_s`` is the rig time of the event, s (the caller's loop time when given, else
    seconds on ``clock`` since the log was opened). Thread-safe: the loop thread and
    the recorder's writer thread both log.
    """

    def __init__(self, path: str | os.PathLike, clock: Callable[[], float] = time.monotonic):
        self.path = Path(path)
        self._clock = clock
        self._t0 = clock()
        self._lock = threading.Lock()
        # Line buffering is not enough across threads; flush explicitly under the lock.
        self._file = open(self.path, "a", encoding="utf-8")

    def log(self, kind: EventKind | str, t_s: Optional[float] = None, **detail: Any) -> dict:
        """Append one event of ``kind`` (an :class:`EventKind` or its label) and flush it."""
        try:
            label = EventKind.parse(kind).label
        except ValueError:
            raise ValueError(f"event kind {kind!r} is not one of {sorted(k.label for k in EventKind)}") from None
        if t_s is None:
            t_s = self._clock() - self._t0
        record = {"t_s": float(t_s), "wall_utc": _iso(_utc_now()), "kind": label,
                  "detail": detail}
        line = json.dumps(record, default=_json_default) + "\n"
        with self._lock:
            if self._file.closed:
                raise ValueError(f"event log {self.path} is closed")
            self._file.write(line)
            self._file.flush()
        return record

    def close(self) -> None:
        """Close the file (idempotent)."""
        with self._lock:
            if not self._file.closed:
                self._file.close()


def read_events(path: str | os.PathLike) -> list[dict]:
    """Events of an ``events.jsonl``; a line cut by a crash (the last one) is skipped."""
    events = []
    with open(path, encoding="utf-8") as f:
        lines = f.read().split("\n")
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            if i < len(lines) - 1 and any(s.strip() for s in lines[i + 1:]):
                raise ValueError(f"{path}: line {i + 1} is not JSON: {line[:80]!r}")
            log.warning("%s: last line cut (crash during write), skipped", path)
    return events


# ====================================================================== reading
@dataclass(frozen=True)
class RecordingRead:
    """A recording read back: the table, its batch count, and whether it ended cleanly
    (end-of-stream marker present) or was cut (crash: read up to the last full batch)."""

    table: pa.Table
    batches: int
    complete: bool


def _read_stream(path: str | os.PathLike) -> RecordingRead:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"recording {path} does not exist")
    batches: list[pa.RecordBatch] = []
    complete = False
    with pa.OSFile(str(path), "rb") as f:
        size = f.size()
        if size == 0:
            # Killed before the first batch: the schema is written with it.
            return RecordingRead(frame_schema().empty_table(), 0, False)
        try:
            reader = ipc.open_stream(f)
        except (pa.ArrowInvalid, OSError) as exc:
            log.warning("%s: schema cut (%s); no complete batch", path, exc)
            return RecordingRead(frame_schema().empty_table(), 0, False)
        schema = reader.schema
        while True:
            try:
                batches.append(reader.read_next_batch())
            except StopIteration:
                # End of stream: either the marker, or the file ends on a boundary.
                complete = f.tell() == size and _ends_with_eos(path)
                break
            except (pa.ArrowInvalid, OSError) as exc:
                # A batch cut mid-message by a crash: keep what was read so far.
                log.info("%s: cut after %d complete batches (%s)", path, len(batches), exc)
                break
    table = pa.Table.from_batches(batches, schema=schema)
    return RecordingRead(table, len(batches), complete)


def _ends_with_eos(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() < len(_EOS):
            return False
        f.seek(-len(_EOS), os.SEEK_END)
        return f.read() == _EOS


def read_recording(path: str | os.PathLike) -> pa.Table:
    """Read ``recording.arrow`` (or the run folder holding it) as a :class:`pyarrow.Table`.

    A stream cut by a crash reads up to its last complete batch; a file with no complete
    batch gives an empty table with the frame schema.
    """
    path = Path(path)
    if path.is_dir():
        path = path / RECORDING_NAME
    return _read_stream(path).table


def table_to_frames(table: pa.Table) -> np.ndarray:
    """Arrow table of a recording -> numpy structured array (:data:`DTYPE` when the
    columns are the current frame fields, else a dtype built from the table's schema)."""
    names = table.column_names
    if tuple(names) == FIELD_NAMES:
        dtype = DTYPE
    else:
        dtype = np.dtype([(f.name, f.type.to_pandas_dtype()) for f in table.schema])
    out = np.empty(table.num_rows, dtype=dtype)
    for name in dtype.names:
        out[name] = table.column(name).to_numpy()
    return out


# ====================================================================== writing
def _slug(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-.")
    if not s:
        raise ValueError(f"run name {name!r} has no usable characters "
                         "(letters, digits, _ . -)")
    return s[:64]


def _folder_name(now: _dt.datetime, name: Optional[str]) -> str:
    stamp = now.strftime("%Y%m%dT%H%M%S.") + f"{now.microsecond // 1000:03d}Z"
    base = f"{stamp}_{secrets.token_hex(3)}"
    return f"{base}_{_slug(name)}" if name else base


def _write_json_atomic(path: Path, data: Mapping) -> None:
    # A crash while writing must not leave half a summary: write aside, then rename.
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2, default=_json_default)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class RunFolder:
    """A run being recorded. Made by :func:`create_run`; use as a context manager.

    ``publish(frame)`` hands a frame to the recorder (never blocks); ``event(kind,
    t_s=None, **detail)`` appends to the event log; ``summary`` is a dict the caller
    fills with its figures (e.g. ``gap_mean_m``) before :meth:`close` writes it.
    Leaving the ``with`` block by an exception (Ctrl-C included) logs a ``fault`` (or
    an interrupted ``stop``) event and still closes the recording cleanly.
    """

    def __init__(self, path: Path, config: Mapping[str, Any], recorder: Recorder,
                 events: EventLog, start_utc: _dt.datetime, clock: Callable[[], float]):
        self.path = path
        self.name = path.name
        self.config = config
        self.recorder = recorder
        self.events = events
        self.summary: dict[str, Any] = {}
        #: Called at close, after the recording is drained, to add summary figures
        #: computed from the frames (e.g. :class:`rigctl.data.stats.RunStats`).
        self.summary_sources: list[Callable[[], Mapping[str, Any]]] = []
        self.start_utc = start_utc
        self._clock = clock
        self._t0 = clock()
        self._closed = False
        self._close_lock = threading.RLock()
        # Bound once: the loop calls this every tick.
        self.publish: Callable[[tuple], None] = recorder.publish

    def event(self, kind: EventKind | str, t_s: Optional[float] = None, **detail: Any) -> dict:
        """Log one event (see :class:`EventLog`); ``t_s`` is rig time, s."""
        return self.events.log(kind, t_s, **detail)

    def _recorder_event(self, kind: str, detail: dict) -> None:
        try:
            self.events.log(kind, None, **detail)
        except ValueError:  # log already closed at the very end of close()
            pass

    def close(self, summary: Optional[Mapping[str, Any]] = None, *,
              t_s: Optional[float] = None, exit: str = "ok") -> dict:
        """Stop: log ``stop``, close the recording, write ``summary.json``; return it.

        ``summary`` is merged into :attr:`summary`. ``exit`` says how the run ended
        (``"ok"``, ``"interrupted"``, ``"error: ..."``). Idempotent; never raises for a
        recorder failure (it shows as ``clean_close: false`` and ``recorder_error``).
        """
        with self._close_lock:
            if self._closed:
                return dict(self.summary)
            self._closed = True
            if summary:
                self.summary.update(summary)
            stats = self.recorder.close()
            for source in self.summary_sources:
                try:
                    self.summary.update(source())
                except Exception:
                    log.exception("run %s: a summary source failed", self.path)
            stop_utc = _utc_now()
            try:
                self.events.log(EventKind.STOP, t_s, exit=exit, frames=stats.frames_written,
                                dropped=stats.dropped)
            except Exception:
                log.exception("run %s: could not log the stop event", self.path)
            clash = [k for k in SUMMARY_KEYS if k in self.summary]
            if clash:
                log.warning("run %s: summary keys %s are the run's own; caller values "
                            "replaced", self.path, clash)
            span = (stats.t_last_s - stats.t_first_s) if stats.frames_written else 0.0
            self.summary.update({
                "frames": stats.frames_written,
                "batches": stats.batches,
                "duration_s": span,
                "wall_duration_s": self._clock() - self._t0,
                "t_first_s": None if math.isnan(stats.t_first_s) else stats.t_first_s,
                "t_last_s": None if math.isnan(stats.t_last_s) else stats.t_last_s,
                "dropped_frames": stats.dropped,
                "clean_close": bool(stats.clean_close),
                "start_utc": _iso(self.start_utc),
                "stop_utc": _iso(stop_utc),
                "exit": exit,
                "recorder_error": stats.error,
            })
            try:
                _write_json_atomic(self.path / SUMMARY_NAME, self.summary)
            except Exception:
                log.exception("run %s: could not write %s", self.path, SUMMARY_NAME)
            self.events.close()
            return dict(self.summary)

    def __enter__(self) -> "RunFolder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close(exit="interrupted")
        else:
            try:
                self.event(EventKind.FAULT, None, source="exception", error=repr(exc))
            except Exception:
                pass
            self.close(exit=f"error: {exc_type.__name__}: {exc}")

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"


def create_run(
    root: str | os.PathLike = "runs",
    name: Optional[str] = None,
    config: Optional[Mapping[str, Any]] = None,
    *,
    batch_interval_s: float = 0.05,
    max_batch_rows: int = 8192,
    fsync_interval_s: Optional[float] = 0.0,
    max_pending: int = 131_072,
    start_detail: Optional[Mapping[str, Any]] = None,
    clock: Callable[[], float] = time.monotonic,
    on_batch: Optional[Callable[[Any], None]] = None,
) -> RunFolder:
    """Create a run folder under ``root`` and start recording into it.

    Writes ``config.toml`` from ``config`` (the exact configuration used; a nested
    dict, see :func:`dumps_toml`), opens ``events.jsonl`` with a ``start`` event
    (``start_detail`` as its detail) and starts a :class:`~rigctl.data.recorder.Recorder`
    (``batch_interval_s`` s, ``fsync_interval_s`` s, ``max_batch_rows`` and
    ``max_pending`` frames; see there). ``name`` is appended to the folder name.
    """
    config = dict(_plain(config) if config is not None else {})
    text = dumps_toml(config)                     # fail before creating anything
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        now = _utc_now()
        path = root / _folder_name(now, name)
        try:
            path.mkdir()                          # exclusive: the collision check
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(f"could not make a unique run folder under {root}")
    with open(path / CONFIG_NAME, "w", encoding="utf-8") as f:
        f.write(f"# configuration of run {path.name}\n")
        f.write(text)
    events = EventLog(path / EVENTS_NAME, clock=clock)
    events.log(EventKind.START, 0.0, run=path.name, **dict(start_detail or {}))
    holder: dict[str, RunFolder] = {}

    def on_event(kind: str, detail: dict) -> None:
        if "run" in holder:
            holder["run"]._recorder_event(kind, detail)

    try:
        recorder = Recorder(path, batch_interval_s, max_batch_rows,
                            fsync_interval_s=fsync_interval_s, max_pending=max_pending,
                            on_event=on_event, clock=clock, on_batch=on_batch)
    except BaseException:
        events.close()
        raise
    run = RunFolder(path, config, recorder, events, now, clock)
    holder["run"] = run
    return run


# ====================================================================== opened runs
class Run:
    """A recorded run opened for reading (see :func:`open_run`).

    ``table`` (pyarrow.Table) and ``frames`` (numpy structured array) are read on first
    use; ``config`` (dict), ``events`` (list of dicts) and ``summary`` (dict, or None
    when the process died before closing the run) are read at open.
    """

    def __init__(self, path: Path):
        self.path = path
        self.name = path.name
        with open(path / CONFIG_NAME, "rb") as f:
            self.config: dict = tomllib.load(f)
        ev = path / EVENTS_NAME
        self.events: list[dict] = read_events(ev) if ev.is_file() else []
        self.summary: Optional[dict] = _read_summary(path)

    @cached_property
    def _read(self) -> RecordingRead:
        return _read_stream(self.path / RECORDING_NAME)

    @property
    def table(self) -> pa.Table:
        """The recording, up to its last complete batch."""
        return self._read.table

    @cached_property
    def frames(self) -> np.ndarray:
        """The recording as a numpy structured array (one row per frame)."""
        return table_to_frames(self.table)

    @property
    def complete(self) -> bool:
        """True when the recording ends with its end-of-stream marker."""
        return self._read.complete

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


def _read_summary(path: Path) -> Optional[dict]:
    p = path / SUMMARY_NAME
    if not p.is_file():
        return None
    with open(p, encoding="utf-8") as f:
        return json.load(f)


def _check_run_folder(path: Path) -> None:
    if not path.exists():
        raise FileNotFoundError(f"run folder {path} does not exist")
    if not path.is_dir():
        raise NotARunError(f"{path} is not a run folder (it is a file)")
    missing = [n for n in (RECORDING_NAME, CONFIG_NAME) if not (path / n).is_file()]
    if missing:
        raise NotARunError(f"{path} is not a run folder: missing {', '.join(missing)}")


def open_run(path: str | os.PathLike) -> Run:
    """Open the run folder at ``path`` for reading.

    Raises :class:`FileNotFoundError` when ``path`` does not exist and
    :class:`NotARunError` (naming the missing files) when it is not a run folder.
    """
    path = Path(path)
    _check_run_folder(path)
    return Run(path)


# ====================================================================== listing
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


def _start_from_name(name: str) -> Optional[str]:
    m = re.match(r"^(\d{8}T\d{6}\.\d{3})Z", name)
    if not m:
        return None
    t = _dt.datetime.strptime(m.group(1), "%Y%m%dT%H%M%S.%f")
    return _iso(t.replace(tzinfo=_dt.timezone.utc))


def run_info(path: str | os.PathLike) -> RunInfo:
    """Summarise one run folder (reads the recording only when there is no summary)."""
    path = Path(path)
    _check_run_folder(path)
    summary = _read_summary(path)
    if summary is not None:
        figures = {k: v for k, v in summary.items() if k not in SUMMARY_KEYS
                   and isinstance(v, (int, float)) and not isinstance(v, bool)}
        return RunInfo(path.name, path, summary.get("start_utc"),
                       float(summary.get("duration_s") or 0.0),
                       int(summary.get("frames", 0)), bool(summary.get("clean_close")),
                       summary.get("dropped_frames"), figures)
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


def _fmt_num(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


#: Summary figures ``rigctl runs`` shows, with their display scale and unit.
HEADLINE = (("gap_mean_m", 1e6, "um", "gap"), ("gap_rms_error_m", 1e6, "um", "rms err"),
            ("gap_peak_to_peak_m", 1e6, "um", "p-p"), ("power_loss_mean_W", 1.0, "W", "loss"),
            ("missed_ticks", 1, "", "missed"))


def _headline(figures: dict) -> str:
    """The headline figures of a run summary (all of them when none is known)."""
    parts = [f"{label} {_fmt_num(figures[k] * scale)}{(' ' + unit) if unit else ''}"
             for k, scale, unit, label in HEADLINE if isinstance(figures.get(k), (int, float))]
    if not parts:
        return " ".join(f"{k}={_fmt_num(v)}" for k, v in figures.items())
    return ", ".join(parts)


def format_runs_table(runs: Iterable[RunInfo]) -> str:
    """Plain-text table of runs: name, start (UTC), duration (s), frames, closed
    cleanly, dropped frames, and the caller's summary figures as ``key=value``."""
    header = ("run", "start (UTC)", "duration s", "frames", "clean", "dropped", "figures")
    rows = []
    for r in runs:
        start = (r.start_utc or "?").replace("T", " ")[:19]
        rows.append((r.name, start, f"{r.duration_s:.3f}", str(r.frames),
                     "yes" if r.clean_close else "NO (crashed)" if r.dropped_frames is None
                     else "no",
                     "?" if r.dropped_frames is None else str(r.dropped_frames),
                     _headline(r.figures)))
    if not rows:
        return "no runs"
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(header)]
    right = {2, 3, 5}

    def line(cells):
        return "  ".join(c.rjust(w) if i in right else c.ljust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    return "\n".join([line(header), line(["-" * w for w in widths])]
                     + [line(r) for r in rows])
