"""A small tmpfs mounted for one test: a full disk or a read-only folder, for real.

Permission bits do not stop root, so a read-only folder and a full disk are made with a
file system of their own; a test that cannot mount one is skipped with the reason.
"""
from __future__ import annotations

import shutil
import subprocess
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pytest


@contextmanager
def tmpfs(path: Path, size: str = "256k", read_only: bool = False) -> Iterator[Path]:
    """Mount a tmpfs of ``size`` at ``path`` (made if missing) for the block; unmount after."""
    path.mkdir(parents=True, exist_ok=True)
    if shutil.which("mount") is None:
        pytest.skip("no mount command: cannot make a small or read-only file system")
    opts = f"size={size}" + (",ro" if read_only else "")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"mounting a tmpfs is not permitted here ({r.stderr.strip() or r.returncode})")
    try:
        yield path
    finally:
        # Lazy: a file a failed writer left open must not keep the mount.
        subprocess.run(["umount", "-l", str(path)], capture_output=True)
