"""Plain-text tables for the command line: one printer for every table rigctl prints."""
from __future__ import annotations

from typing import Iterable, Sequence


def _numeric(cell: str) -> bool:
    text = cell.strip().rstrip("%").strip()
    if text in ("", "n/a", "inf", "-inf", "nan", "?"):
        return True
    try:
        float(text)
    except ValueError:
        return False
    return True


def format_table(header: Sequence[str], rows: Iterable[Sequence[str]], *, align: str | None = None,
                 indent: str = "", rule: bool = False) -> str:
    """Rows of already formatted cells as aligned columns, with ``header`` on top.

    Each column is as wide as its widest cell; ``align`` gives ``l`` or ``r`` per column
    (default: right for a column whose cells are all numbers, left otherwise).
    ``rule`` draws a line of dashes under the header; ``indent`` starts every line.
    Trailing blanks are stripped.
    """
    body = [[str(c) for c in r] for r in rows]
    n = len(header)
    for r in body:
        if len(r) != n:
            raise ValueError(f"a table row has {len(r)} cells, the header {n}: {r!r}")
    widths = [max([len(h)] + [len(r[i]) for r in body]) for i, h in enumerate(header)]
    if align is None:
        align = "".join("r" if body and all(_numeric(r[i]) for r in body) else "l" for i in range(n))
    if len(align) != n:
        raise ValueError(f"align {align!r} has {len(align)} letters for {n} columns")

    def line(cells: Sequence[str]) -> str:
        return (indent + "  ".join(c.rjust(w) if a == "r" else c.ljust(w)
                                   for c, w, a in zip(cells, widths, align))).rstrip()

    out = [line(header)]
    if rule:
        out.append(line(["-" * w for w in widths]))
    out += [line(r) for r in body]
    return "\n".join(out)
