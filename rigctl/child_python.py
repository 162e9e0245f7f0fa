"""How rigctl starts a Python process of its own (the recording's writer, the live
view's film worker): the same interpreter, running the same ``rigctl``.

``python -m`` puts the current folder first on the child's import path, so a folder
that holds another checkout's ``rigctl/`` (or ``model/``) would give the child other
code than the parent's: with the writer that is another frame layout. ``-P`` (Python
3.11) leaves the current folder out, and the folder that holds this ``rigctl`` goes
first on ``PYTHONPATH``, so installed or not the child imports what the parent did.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

#: The folder holding ``rigctl/``, ``drivers/`` and ``model/``.
ROOT = Path(__file__).resolve().parents[1]


def module_command(module: str, *args: str) -> list[str]:
    """``python -P -m module args...`` with this interpreter."""
    return [sys.executable, "-P", "-m", module, *args]


def child_env() -> dict[str, str]:
    """This environment, with :data:`ROOT` first on ``PYTHONPATH``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return env
