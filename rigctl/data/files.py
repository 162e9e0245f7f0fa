"""Small helpers for files at rest: UTC time stamps, JSON of numpy values, atomic writes."""
from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np


def utc_now() -> _dt.datetime:
    """The current time, UTC."""
    return _dt.datetime.now(_dt.timezone.utc)


def iso_utc(t: _dt.datetime) -> str:
    """ISO 8601 to the microsecond with a Z: how run folders write times."""
    return t.isoformat(timespec="microseconds").replace("+00:00", "Z")


def json_default(o: Any) -> Any:
    """JSON for what ``json`` does not know: numpy values, sets, paths, exceptions."""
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


def write_json_atomic(path: Path, data: Mapping) -> None:
    # A crash while writing must not leave half a summary: write aside, then rename.
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2, default=json_default)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
