"""Where the live view goes: viewer sink specs parsed, and a rerun stream opened on them.

Sinks: ``"spawn"`` (a local viewer; without a display it says what to do instead and
carries on without it), ``"connect"`` / ``"connect:URL"`` / ``("connect", URL)`` (a
running viewer or server), ``"serve"`` / ``"serve:PORT"`` / ``"serve:HOST:PORT"`` (a gRPC
server a viewer on another screen connects to; bound to 127.0.0.1 unless a host is
given), ``"rrd:FILE"`` / ``("rrd", FILE)`` (an ``.rrd`` file). Several at once.
"""
from __future__ import annotations

import os
import shutil
import sys
import uuid
from pathlib import Path
from typing import Any, Sequence

import rerun as rr
from rerun._spawn import _spawn_viewer  # the SDK's own spawn, given the viewer binary found here

DEFAULT_SERVE_PORT = 9876
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"


class LiveViewError(ValueError):
    """A live-view argument is not valid; the message names it and what is allowed."""


def has_display() -> bool:
    """Whether a local viewer window can open (Linux needs DISPLAY or WAYLAND_DISPLAY)."""
    if sys.platform.startswith("linux") or "bsd" in sys.platform:
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def rerun_executable() -> str | None:
    """The ``rerun`` viewer binary: next to this Python (a venv's bin/) or on PATH."""
    here = Path(sys.executable).parent / ("rerun.exe" if os.name == "nt" else "rerun")
    if here.is_file():
        return str(here)
    return shutil.which("rerun")


NO_DISPLAY_HINT = ("no display for a local viewer (DISPLAY/WAYLAND_DISPLAY unset): record to a file with "
                   "--rrd FILE and open it later with `rerun FILE`, or use --viewer serve and connect a "
                   "viewer on another machine with `rerun rerun+http://HOST:9876/proxy`")


def parse_sink(spec: Any) -> tuple[str, Any]:
    """One sink spec -> ``(kind, arg)``: ``("spawn", None)``, ``("connect", url)``,
    ``("serve", (host, port))`` or ``("rrd", Path)``. Raises :class:`LiveViewError`."""
    if isinstance(spec, (tuple, list)) and len(spec) == 2:
        kind, arg = str(spec[0]), spec[1]
    elif isinstance(spec, (str, os.PathLike)):
        s = os.fspath(spec)
        kind, _, arg = s.partition(":")
        arg = arg or None
    else:
        raise LiveViewError(f"viewer sink {spec!r}: allowed: 'spawn', 'connect[:URL]', 'serve[:[HOST:]PORT]', "
                            "'rrd:FILE' or a (kind, argument) pair")
    if kind == "spawn":
        return "spawn", None
    if kind == "connect":
        url = str(arg) if arg else DEFAULT_CONNECT_URL
        if not url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise LiveViewError(f"viewer connect URL {url!r}: allowed: rerun+http://HOST:PORT/proxy "
                                "(or rerun:// / rerun+https://)")
        return "connect", url
    if kind == "serve":
        host, port = "127.0.0.1", DEFAULT_SERVE_PORT
        if arg:
            text = str(arg)
            if ":" in text:
                host, _, ptxt = text.rpartition(":")
            else:
                ptxt = text
            try:
                port = int(ptxt)
            except ValueError:
                raise LiveViewError(f"viewer serve {text!r}: allowed: PORT or HOST:PORT "
                                    "(default 127.0.0.1:9876)") from None
            if not 0 <= port <= 65535:
                raise LiveViewError(f"viewer serve port {port}: allowed: 0..65535")
        return "serve", (host, port)
    if kind == "rrd":
        if not arg:
            raise LiveViewError("viewer sink 'rrd' needs a file: 'rrd:FILE'")
        return "rrd", Path(arg)
    raise LiveViewError(f"viewer sink kind {kind!r} (from {spec!r}): allowed: spawn, connect, serve, rrd")


def open_stream(sinks: Sequence[Any], application_id: str = "rigctl", blueprint: Any = None,
                spawn_port: int = 9876) -> tuple[Any, list[str], list[str]]:
    """A new rerun recording stream logging to ``sinks``.

    Returns ``(recording, described sinks, messages)``; ``recording`` is None when no
    sink could be opened (e.g. only ``spawn`` and no display). Messages say what was
    skipped and what to do instead.
    """
    parsed = [parse_sink(s) for s in sinks]
    messages: list[str] = []
    native: list[Any] = []
    described: list[str] = []
    for kind, arg in parsed:
        if kind == "spawn":
            if not has_display():
                messages.append(f"--viewer spawn skipped: {NO_DISPLAY_HINT}")
                continue
            exe = rerun_executable()
            if exe is None:
                messages.append("--viewer spawn skipped: no `rerun` viewer binary found (pip install "
                                "rerun-sdk); use --rrd FILE instead")
                continue
            try:
                _spawn_viewer(port=spawn_port, executable_path=exe)
            except Exception as exc:  # no crash for a viewer that cannot start
                messages.append(f"--viewer spawn failed ({exc}); use --rrd FILE or --viewer serve instead")
                continue
            native.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{spawn_port}/proxy"))
            described.append(f"spawned viewer on port {spawn_port}")
        elif kind == "connect":
            native.append(rr.GrpcSink(arg))
            described.append(f"viewer at {arg}")
        elif kind == "serve":
            host, port = arg
            sink = rr.GrpcServerSink(host, port)
            native.append(sink)
            uri = getattr(sink, "uri", f"rerun+http://{host}:{port}/proxy")
            described.append(f"serving on {uri} (connect with: rerun {uri})")
        elif kind == "rrd":
            arg.parent.mkdir(parents=True, exist_ok=True)
            native.append(rr.FileSink(str(arg)))
            described.append(f"file {arg}")
    if not native:
        return None, described, messages
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    rec.set_sinks(*native)
    if blueprint is not None:
        rec.send_blueprint(blueprint, make_active=True, make_default=True)
    return rec, described, messages
