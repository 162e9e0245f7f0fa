"""Where the live view goes: viewer sink specs parsed, and a rerun stream opened on them.

Sinks: ``"spawn"`` (a local viewer; without a display it says what to do instead and
carries on without it), ``"connect"`` / ``"connect:URL"`` / ``("connect", URL)`` (a
running viewer or server), ``"serve"`` / ``"serve:PORT"`` / ``"serve:HOST:PORT"`` (a gRPC
server a viewer on another screen connects to), ``"rrd:FILE"`` / ``("rrd", FILE)`` (an
``.rrd`` file). Several at once.

Local by default (:mod:`rigctl.view.bind`): the spawned viewer listens on 127.0.0.1
(``rerun --bind 127.0.0.1``), and so does the server unless an address is given; a port
held by a listener open to the network is not reused for a spawned viewer; a server that
cannot listen is an error (:class:`LiveViewError`), never "serving on".
"""
from __future__ import annotations

import os
import shutil
import signal
import stat
import sys
import uuid
from pathlib import Path
from typing import Any, Sequence

import rerun as rr
import rerun_bindings  # the SDK's native part: its spawn takes the viewer's own arguments

from drivers.errors import BadInputError
from rigctl.view.bind import LOCAL_HOST, BindError, claim_port, is_loopback, listeners, parse_host, wait_listening

DEFAULT_SERVE_PORT = 9876
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"


class LiveViewError(BadInputError):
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
    serving: list[tuple[str, int]] = []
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
            text = _spawn_local_viewer(exe, spawn_port, messages)
            if text is None:
                continue
            native.append(rr.GrpcSink(f"rerun+http://{LOCAL_HOST}:{spawn_port}/proxy"))
            described.append(text)
        elif kind == "connect":
            native.append(rr.GrpcSink(arg))
            described.append(f"viewer at {arg}")
        elif kind == "serve":
            host, port = _serve_address(*arg)
            sink = rr.GrpcServerSink(host, port)
            native.append(sink)
            serving.append((host, port))
            uri = getattr(sink, "uri", f"rerun+http://{host}:{port}/proxy")
            open_to = "" if is_loopback(host) else (
                "; open to the network without authentication: anyone who can reach this machine can read the run")
            described.append(f"serving on {uri} (connect with: rerun {uri}){open_to}")
        elif kind == "rrd":
            _check_rrd(arg)
            native.append(rr.FileSink(str(arg)))
            described.append(f"file {arg}")
    if not native:
        return None, described, messages
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    rec.set_sinks(*native)
    for host, port in serving:
        # The server binds in the background; a bind that failed only shows in its log.
        if not wait_listening(host, port):
            rec.disconnect()
            raise LiveViewError(f"--viewer serve {host}:{port}: the server is not listening (another program "
                                "took the port?); choose another port")
    if blueprint is not None:
        rec.send_blueprint(blueprint, make_active=True, make_default=True)
    return rec, described, messages


def _spawn_local_viewer(exe: str, port: int, messages: list[str]) -> str | None:
    """Start a viewer listening on the loopback address only, or use the local one already
    there; the description of the sink, or None (with a message) when there is none."""
    held = listeners(port)
    if held:
        network = [a for a in held if not is_loopback(a)]
        if network:
            raise LiveViewError(
                f"--viewer spawn: port {port} is taken by a listener on {', '.join(sorted(set(network)))}, open to "
                f"the network; rigctl's viewer listens on {LOCAL_HOST} only: stop that one, or send to it on "
                "purpose with --viewer connect")
        return f"the viewer already listening on {LOCAL_HOST}:{port}"
    try:
        pid = rerun_bindings.spawn(port=port, executable_path=exe, extra_args=["--bind", LOCAL_HOST],
                                   extra_env=[("RERUN_APP_ONLY", "true")])
    except Exception as exc:  # no crash for a viewer that cannot start
        messages.append(f"--viewer spawn failed ({exc}); use --rrd FILE or --viewer serve instead")
        return None
    network = [a for a in (listeners(port) or []) if not is_loopback(a)]
    if network:
        # A viewer that ignored --bind: it must not serve the run to the network.
        if pid:
            os.kill(pid, signal.SIGTERM)
        raise LiveViewError(f"--viewer spawn: the viewer listens on {', '.join(network)} despite --bind "
                            f"{LOCAL_HOST}; it was stopped")
    return f"spawned viewer on {LOCAL_HOST}:{port}"


def _serve_address(host: str, port: int) -> tuple[str, int]:
    """The checked address of ``--viewer serve`` (port 0: a free one); LiveViewError when
    it is not one this machine can listen on."""
    try:
        ip = parse_host(host)
    except ValueError:
        raise LiveViewError(f"--viewer serve {host}:{port}: {host!r} is not an IP address (give one of this "
                            f"machine's, {LOCAL_HOST} by default, 0.0.0.0 for every interface)") from None
    try:
        return ip, claim_port(ip, port)
    except BindError as exc:
        raise LiveViewError(f"--viewer serve: {exc.strerror}; choose another address or port") from None


def _check_rrd(path: Path) -> None:
    """An ``.rrd`` target is a new or regular file in a folder that takes it."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        st = None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise LiveViewError(f"--rrd {path}: is a folder; give a file name, e.g. {path / 'live.rrd'}")
    if st is not None and stat.S_ISLNK(st.st_mode):
        raise LiveViewError(f"--rrd {path}: is a symbolic link; rigctl does not write through links")
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise LiveViewError(f"--rrd {path}: is a device node, FIFO or socket; give a regular file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise LiveViewError(f"--rrd {path}: cannot write it: {exc.strerror or exc}") from None
