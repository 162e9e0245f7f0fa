"""Session metadata in the run folder: who ran it, on which rig, notes, and the files it used.

``session.json`` holds ``operator``, ``rig``, ``notes`` and ``files``: for each file written
into the run folder beside the recording (a session plan, calibration files), its name
there and its SHA-256, so a run says exactly which calibration and plan it ran with.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Mapping

SESSION_NAME = "session.json"


def sha256(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def write_session_files(run_dir: Path, session: Any, files: Mapping[str, bytes]) -> dict[str, Any]:
    """Write ``files`` (relative name -> content) into ``run_dir`` and ``session.json``; return
    the metadata written (``session`` has ``operator``, ``rig`` and ``notes`` attributes)."""
    listed = []
    for name, content in files.items():
        target = run_dir / name
        if target.resolve().parent != run_dir.resolve() and run_dir.resolve() not in target.resolve().parents:
            raise ValueError(f"run folder file {name!r} would land outside the run folder")
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(content)
        listed.append({"name": name, "sha256": sha256(content), "bytes": len(content)})
    meta = {"operator": session.operator, "rig": session.rig, "notes": session.notes, "files": listed}
    with open(run_dir / SESSION_NAME, "w", encoding="utf-8") as f:
        json.dump(meta, f, indent=2)
        f.write("\n")
    return meta
