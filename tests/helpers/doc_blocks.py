"""Quoted tables and command outputs of the documentation, compared number by number with a fresh run.

A table or a fenced block whose figures a test checks is marked on the line before it::

    <!-- figures: analyse_observer -->
    ```
    $ rigctl analyse
    ...
    ```

:func:`marked_blocks` finds every such block; :func:`differences` compares its text with the
fresh text a test renders the same way: line by line, every word (numbers masked) must be the
same and every number within ``rel`` of the quoted one plus one unit of its last quoted digit
(so a figure rounded for the page is not a difference). Markup the page adds (``**``, backticks,
``<!-- -->`` comments) and column padding are ignored.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

MARK = re.compile(r"^<!-- figures: (?P<name>[\w.-]+) -->\s*$")
#: A number: not the tail of a word or of another number (x2.5, A_D, 0.3-0.7 give no sign).
NUM = re.compile(r"(?<!\w)(?<!\d\.)-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
COMMENT = re.compile(r"<!--.*?-->")


@dataclass(frozen=True)
class Block:
    where: str          #: "docs/x.md:12", the first line of the block's text
    name: str           #: the marker's name
    text: str           #: the table's lines, or the fenced block's content
    first_line: int     #: line number of the first line of ``text``


def marked_blocks(paths: list[Path], root: Path) -> list[Block]:
    """Every marked block of ``paths``; a marker not followed by a table or fenced block raises."""
    out = []
    for path in paths:
        lines = path.read_text().splitlines()
        for n, line in enumerate(lines):
            m = MARK.match(line)
            if not m:
                continue
            i = n + 1
            while i < len(lines) and not lines[i].strip():
                i += 1
            rel = path.relative_to(root)
            if i < len(lines) and lines[i].startswith("```"):
                j = i + 1
                while j < len(lines) and not lines[j].startswith("```"):
                    j += 1
                body, first = lines[i + 1:j], i + 2
            elif i < len(lines) and lines[i].startswith("|"):
                j = i
                while j < len(lines) and lines[j].startswith("|"):
                    j += 1
                body, first = lines[i:j], i + 1
            else:
                raise ValueError(f"{rel}:{n + 1}: marker {m['name']!r} is not followed by a table or a fenced block")
            out.append(Block(f"{rel}:{first}", m["name"], "\n".join(body), first))
    return out


def _clean(line: str) -> str:
    return COMMENT.sub("", line).replace("**", "").replace("`", "")


def _words(line: str) -> str:
    return " ".join(NUM.sub("#", line).split())


def _unit(s: str) -> float:
    """One unit of the last digit quoted: 0.01 for '4.33', 1 for '86', 1e5 for '3.2e+06'."""
    mant, _, exp = s.lower().partition("e")
    decimals = len(mant.partition(".")[2])
    return 10.0 ** (-decimals + (int(exp) if exp else 0))


def differences(block: Block, fresh: str, rel: float, prefix: bool = False) -> list[str]:
    """What differs between the quoted ``block`` and the ``fresh`` text; [] when it holds.

    ``prefix``: the quoted lines may be the first lines of a longer fresh output."""
    q_lines, f_lines = block.text.splitlines(), fresh.strip("\n").splitlines()
    out = []
    if len(f_lines) < len(q_lines) or (not prefix and len(f_lines) != len(q_lines)):
        out.append(f"{block.where}: {len(q_lines)} lines quoted, the fresh run gives {len(f_lines)}")
    for k, (q, f) in enumerate(zip(q_lines, f_lines)):
        q, f = _clean(q), _clean(f)
        at = f"{block.where.rsplit(':', 1)[0]}:{block.first_line + k}"
        if _words(q) != _words(f):
            out.append(f"{at}: quoted  {' '.join(q.split())!r}\n{' ' * len(at)}  fresh   {' '.join(f.split())!r}")
            continue
        for qs, fs in zip(NUM.findall(q), NUM.findall(f)):
            qv, fv = float(qs), float(fs)
            tol = (rel * abs(qv) + _unit(qs)) * (1 + 1e-9)
            if abs(fv - qv) > tol:
                out.append(f"{at}: quoted {qs}, a fresh run gives {fs} (tolerance {tol:.3g})")
    return out


def section_table(markdown: str, heading: str, nth: int = 0) -> str:
    """The ``nth`` table under the heading ``heading`` (its text without the '#'s) of a report."""
    lines = markdown.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("#") and ln.lstrip("#").strip() == heading)
    tables, i = [], start + 1
    while i < len(lines) and not lines[i].startswith("#"):
        if lines[i].startswith("|"):
            j = i
            while j < len(lines) and lines[j].startswith("|"):
                j += 1
            tables.append("\n".join(lines[i:j]))
            i = j
        else:
            i += 1
    return tables[nth]
