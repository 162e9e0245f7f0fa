"""The control socket of a running session: ``control.sock`` in its run folder.

A Unix stream socket, mode 0600 (only the user who runs the session may connect), removed
when the session ends. One request per connection: a JSON line ``{"argv": ["pump", "on"]}``,
answered by one JSON line (:func:`rigctl.operator.words.execute`). No network listener
unless ``session.control_listen = "HOST:PORT"`` asks for one; that TCP listener has no
authentication, so bind it to an address only trusted hosts reach.

Commands arrive with the source ``socket`` and meet the loop's state checks like any other.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import threading
from pathlib import Path
from typing import Any, Iterator

from rigctl.operator.words import execute

log = logging.getLogger(__name__)

SOCKET_NAME = "control.sock"
#: Longest request line accepted, bytes.
MAX_REQUEST = 4096
#: A client that does not finish its request within this is dropped, s.
CLIENT_TIMEOUT_S = 2.0
# sun_path holds 108 bytes on Linux; longer paths go through the folder's descriptor.
_SUN_PATH_MAX = 100


@contextlib.contextmanager
def unix_address(path: Path) -> Iterator[str]:
    """An address for ``path`` that fits ``sun_path``: the path itself, or, when too long,
    the same file reached through ``/proc/self/fd`` of its folder (Linux)."""
    if len(os.fsencode(str(path))) <= _SUN_PATH_MAX:
        yield str(path)
        return
    fd = os.open(path.parent, os.O_PATH | os.O_DIRECTORY)
    try:
        yield f"/proc/self/fd/{fd}/{path.name}"
    finally:
        os.close(fd)


def request(path: Path, argv: list[str], timeout_s: float = 5.0) -> dict[str, Any]:
    """Send one command to the socket at ``path``; the reply (raises OSError if nobody listens)."""
    with unix_address(path) as addr, socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(addr)
        s.sendall(json.dumps({"argv": list(argv)}).encode() + b"\n")
        return json.loads(_read_line(s, 1 << 20))


def _read_line(conn: socket.socket, limit: int) -> bytes:
    buf = b""
    while b"\n" not in buf:
        chunk = conn.recv(4096)
        if not chunk:
            break
        buf += chunk
        if len(buf) > limit:
            raise ValueError(f"line longer than {limit} bytes")
    return buf.split(b"\n", 1)[0]


class ControlServer:
    """Serves the session's commands on ``control.sock`` (and TCP when asked) in a thread.

    Args:
        loop: the session's :class:`rigctl.control.loop.ControlLoop`.
        run_dir: the run folder (the socket is made there).
        listen: ``"HOST:PORT"`` for a TCP listener too, or None.
    """

    def __init__(self, loop: Any, run_dir: Path, listen: str | None = None) -> None:
        self.loop = loop
        self.run_name = run_dir.name
        self.path = run_dir / SOCKET_NAME
        self._sockets: list[socket.socket] = []
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        unix = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        # Created 0600 from the start (umask), not chmod-ed after a window where others could connect.
        old = os.umask(0o177)
        try:
            with unix_address(self.path) as addr:
                unix.bind(addr)
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        unix.listen(8)
        self._sockets.append(unix)
        self.tcp_address: tuple[str, int] | None = None
        if listen:
            host, _, port = listen.rpartition(":")
            tcp = socket.create_server((host.strip("[]"), int(port)))
            self.tcp_address = tcp.getsockname()[:2]
            self._sockets.append(tcp)
        for s in self._sockets:
            s.settimeout(0.2)
            t = threading.Thread(target=self._serve, args=(s,), name="control-socket", daemon=True)
            self._threads.append(t)
            t.start()

    def _serve(self, server: socket.socket) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = server.accept()
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return  # closed
            with conn:
                try:
                    conn.settimeout(CLIENT_TIMEOUT_S)
                    line = _read_line(conn, MAX_REQUEST)
                    reply = self.handle(line)
                    conn.sendall(json.dumps(reply).encode() + b"\n")
                except (OSError, ValueError) as e:
                    log.warning("control socket: dropped a client: %s", e)

    def handle(self, line: bytes) -> dict[str, Any]:
        """The reply to one request line."""
        try:
            req = json.loads(line)
            argv = req["argv"]
            if not isinstance(argv, list) or not all(isinstance(a, str) for a in argv):
                raise TypeError
        except (ValueError, KeyError, TypeError):
            return {"ok": False, "error": 'bad request; send one JSON line {"argv": ["status"]}'}
        return execute(self.loop, argv, "socket", self.run_name)

    def close(self) -> None:
        """Stop serving and remove the socket file (idempotent)."""
        self._stop.set()
        for s in self._sockets:
            s.close()
        for t in self._threads:
            t.join(timeout=2.0)
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


@contextlib.contextmanager
def serve_control(loop: Any, run: Any, listen: str | None = None) -> Iterator[ControlServer]:
    """A session attachment: the control socket for as long as the loop runs."""
    server = ControlServer(loop, Path(run.path), listen)
    try:
        yield server
    finally:
        server.close()
