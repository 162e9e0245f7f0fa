"""Run a script in a fresh interpreter with an empty numba cache, from a folder that holds
another, broken copy of one of this project's packages: a child process that put the
current folder first on its import path would import that copy and fail."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run_fresh(script: str, tmp_path: Path, decoy_package: str) -> None:
    """Run ``script`` (which prints ``ok`` last) with ``NUMBA_CACHE_DIR`` new under
    ``tmp_path`` and the current folder holding a ``decoy_package`` that raises on import;
    fails the test with the script's stderr unless it exits 0 having printed ``ok``."""
    decoy = tmp_path / "elsewhere" / decoy_package
    decoy.mkdir(parents=True)
    (decoy / "__init__.py").write_text("raise ImportError('the other checkout')\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-P", "-c", script], env=env, cwd=decoy.parent, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")
