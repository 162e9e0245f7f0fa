"""Finding running sessions: run folders under a root whose control socket answers.

Light (the standard library and :mod:`rigctl.operator.client`): ``rigctl ctl`` and
``rigctl console`` find their session with it.
"""
from __future__ import annotations

import os
from pathlib import Path

from drivers.errors import RigctlError
from rigctl.operator.client import SOCKET_NAME, request


class NoSessionError(RigctlError, LookupError):
    """No running session, or more than one when one was asked for; the message says which."""

    exit_status = 2


def _answers(sock: Path) -> bool:
    try:
        return bool(request(sock, ["status"], timeout_s=2.0).get("ok"))
    except (OSError, ValueError):
        return False  # a socket left by a killed session, or not ours


def running_sessions(root: str | os.PathLike = "runs") -> list[Path]:
    """Run folders directly under ``root`` with a live control socket, oldest first."""
    root = Path(root)
    if not root.is_dir():
        return []
    return [p.parent for p in sorted(root.glob(f"*/{SOCKET_NAME}")) if _answers(p)]


def find_session(run: str | None, root: str | os.PathLike = "runs") -> Path:
    """The control socket of ``run`` (a run folder, or a name under ``root``), or of the one
    running session under ``root`` when ``run`` is None."""
    if run is not None:
        for folder in (Path(run), Path(root) / run):
            sock = folder / SOCKET_NAME
            if folder.is_dir():
                if not sock.exists():
                    raise NoSessionError(f"run {run!r} has no control socket (it is not running, "
                                         "or was started with session.control_socket = false)")
                return sock
        raise NoSessionError(f"run {run!r}: no such run folder (here or under {root}/)")
    live = running_sessions(root)
    if not live:
        raise NoSessionError(f"no running session under {root}/ (start one with: rigctl run)")
    if len(live) > 1:
        names = ", ".join(p.name for p in live)
        raise NoSessionError(f"{len(live)} sessions are running under {root}/: {names}; name one with --run")
    return live[0] / SOCKET_NAME
