"""Export a run's recording for analysis elsewhere (CSV or Parquet).

Both formats hold one row per tick and one column per frame field, named as in
``rigctl/control/frame.py`` (the unit is part of each name: ``gap_m``, ``supply_pressure_Pa``,
``valve_voltage_V``). Parquet keeps the exact types and each field's description as
field metadata; CSV writes floats with their shortest round-tripping repr (so a CSV
read back gives the same numbers) and ``nan`` for NaN.
"""
from __future__ import annotations

import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from rigctl.data.runs import open_run

FORMATS = ("csv", "parquet")


class ExportError(ValueError):
    """An export argument is not valid; the message names it and what is allowed."""


def export_run(run_path: str | os.PathLike, format: str = "csv", out: str | os.PathLike | None = None) -> Path:
    """Write a run's recording as CSV or Parquet; return the file written.

    Args:
        run_path: the run folder.
        format: ``"csv"`` or ``"parquet"``.
        out: output file (default: ``recording.csv`` / ``recording.parquet`` in the run folder).
    """
    fmt = str(format).lower()
    if fmt not in FORMATS:
        raise ExportError(f"format={format!r}; allowed: {', '.join(FORMATS)}")
    run = open_run(run_path)
    table: pa.Table = run.table
    path = Path(out) if out is not None else run.path / f"recording.{fmt}"
    if path.is_dir():
        path = path / f"{run.name}.{fmt}"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    if fmt == "parquet":
        pq.write_table(table, str(tmp), compression="zstd")
    else:
        _write_csv(table, tmp)
    os.replace(tmp, path)  # a half-written export never carries the final name
    return path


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
