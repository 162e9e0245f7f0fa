"""Keeps numba's on-disk caches consistent with the sources of the kernels they hold.

numba caches a compiled function beside its own source file and reuses it while that
file is unchanged; but a kernel is compiled together with the kernels it calls and the
constants it reads from other modules (the film table's spline, the plant, the tick's
layout), and a change there does not invalidate it. So a digest of every kernel source
(every module with ``@njit``) of the packages concerned is kept beside the caches, and
a changed digest removes the cached kernels before any is loaded: they compile again,
once.
"""
from __future__ import annotations

import hashlib
from importlib.util import find_spec
from pathlib import Path

_STAMP = "kernel-sources.stamp"


def package_dir(name: str) -> Path:
    """The folder of the installed package ``name``, found without importing it (a process
    that needs none of the film model, the recorder's writer, does not pay for loading it)."""
    return Path(find_spec(name).origin).resolve().parent


def _kernel_sources(roots: list[Path]) -> list[Path]:
    out = []
    for root in roots:
        for f in sorted(root.rglob("*.py")):
            if "__pycache__" in f.parts:
                continue
            try:
                if "njit" in f.read_text(encoding="utf-8", errors="replace"):
                    out.append(f)
            except OSError:
                continue
    return out


def forget_stale_kernels(own: Path, sources: list[Path]) -> bool:
    """Remove the numba caches under ``own`` if a kernel source under ``sources`` changed.

    Returns True when caches were removed. Never raises: a read-only install keeps the
    caches it was built with.
    """
    h = hashlib.sha256()
    for f in _kernel_sources(sources):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    digest = h.hexdigest()
    stamp = own / "__pycache__" / _STAMP
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    removed = False
    try:
        for cache in own.rglob("__pycache__"):
            for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
                f.unlink(missing_ok=True)
                removed = True
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass
    return removed
