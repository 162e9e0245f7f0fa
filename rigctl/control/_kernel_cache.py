"""Keeps numba's on-disk cache of the tick's kernels consistent with the layout they were built for.

numba caches a compiled function beside its source file and reuses it while that file
is unchanged; the integer slots the kernels take from :mod:`rigctl.control.layout` and
the frame columns from :mod:`rigctl.control.frame` are frozen into the compiled code but
are not part of the cache's key. So a digest of those two files is kept beside the
cache, and a changed digest removes the cached kernels before any is loaded.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

_HERE = Path(__file__).resolve().parent
_SOURCES = ("layout.py", "frame.py")
_STAMP = "kernel-layout.stamp"


def forget_stale_kernels() -> bool:
    """Remove this folder's cached kernels if the layout changed since they were built; True if removed."""
    digest = hashlib.sha256(b"".join((_HERE / name).read_bytes() for name in _SOURCES)).hexdigest()
    cache = _HERE / "__pycache__"
    stamp = cache / _STAMP
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    removed = False
    try:
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
            removed = True
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass  # a read-only install: its caches were built with it
    return removed
