"""Export a run's recording for analysis elsewhere (CSV or Parquet).

Both formats hold one row per tick and one column per frame field, named as in
``rigctl/control/frame.py`` (the unit is part of each name: ``gap_m``, ``supply_pressure_Pa``,
``valve_voltage_V``). Parquet keeps the exact types and each field's description as
field metadata; CSV writes floats with their shortest round-tripping repr (so a CSV
read back gives the same numbers) and ``nan`` for NaN.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from drivers.errors import BadInputError
from drivers.recording import COMPLETE
from rigctl.data.output_file import OutputFileError, atomic_output
from rigctl.data.runs import open_run

FORMATS = ("csv", "parquet")


class ExportError(BadInputError):
    """An export argument is not valid; the message names it and what is allowed."""


class NothingToExportError(ExportError):
    """The recording holds no good frame (empty, cut before its first batch, or garbage)."""


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote: the file, the frames in it, and the run's recording.

    ``damaged``: the file holds fewer frames than the run recorded (the recording is
    corrupt, or truncated although the run closed); see :attr:`rigctl.data.runs.Run.damaged`.
    """

    path: Path
    frames: int
    integrity: str
    damaged: bool
    recording: str

    def describe(self) -> str:
        """One line: the file, the frames, and what is missing if anything is."""
        text = f"wrote {self.path}: {self.frames} frames"
        if self.integrity != COMPLETE or self.damaged:
            text += f" (recording {self.recording})"
        return text


def export_run(run_path: str | os.PathLike, format: str = "csv", out: str | os.PathLike | None = None,
               *, force: bool = False) -> ExportResult:
    """Write a run's good frames as CSV or Parquet.

    Args:
        run_path: the run folder.
        format: ``"csv"`` or ``"parquet"``.
        out: output file, or a folder to put ``<run>.<format>`` in (default:
            ``recording.csv`` / ``recording.parquet`` in the run folder).
        force: replace an existing file. Never written: a symbolic link, a device node.

    The file is written aside and renamed into place (:mod:`rigctl.data.output_file`).
    Raises :class:`NothingToExportError` when the recording holds no good frame (nothing
    is written) and :class:`ExportError` when the output cannot be written as asked.
    """
    fmt = str(format).lower()
    if fmt not in FORMATS:
        raise ExportError(f"format={format!r}; allowed: {', '.join(FORMATS)}")
    run = open_run(run_path)
    read = run.recording
    table: pa.Table = read.table
    if table.num_rows == 0:
        raise NothingToExportError(f"nothing to export from {run.path}: the recording holds no good frame "
                          f"({read.describe()})")
    path = Path(out) if out is not None else run.path / f"recording.{fmt}"
    if path.is_dir() and not path.is_symlink():
        path = path / f"{run.name}.{fmt}"
    try:
        with atomic_output(path, force=force) as tmp:
            if fmt == "parquet":
                pq.write_table(table, str(tmp), compression="zstd")
            else:
                _write_csv(table, tmp)
    except OutputFileError as exc:
        raise ExportError(str(exc)) from None
    return ExportResult(path, table.num_rows, read.integrity, run.damaged, run.describe_recording())


def _write_csv(table: pa.Table, path: Path) -> None:
    # repr() of a float is the shortest string that reads back to the same double;
    # pyarrow's CSV writer would be faster but does not promise that round trip.
    names = table.column_names
    cols = [table.column(n).to_numpy() for n in names]
    kinds = [c.dtype.kind for c in cols]
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(",".join(names) + "\n")
        n = table.num_rows
        for start in range(0, n, 10_000):
            stop = min(n, start + 10_000)
            parts = [c[start:stop].tolist() for c in cols]
            lines = []
            for row in zip(*parts):
                lines.append(",".join(repr(v) if k == "f" else str(v) for v, k in zip(row, kinds)))
            f.write("\n".join(lines) + "\n")
