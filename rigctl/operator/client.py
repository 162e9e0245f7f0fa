"""The client's side of a session's control channel: addresses, requests, the TCP token.

The channel is ``control.sock`` in the run folder (a Unix stream socket, mode 0600), and a
TCP listener only when ``session.control_listen`` asks for one, with a token. Its protocol
is one JSON object per line (UTF-8, at most :data:`MAX_REQUEST` bytes with the newline, at
most :data:`MAX_BRACKETS` brackets), answered by one JSON line::

    {"argv": ["set-point", "95e-6"]}                 -> {"ok": true, "command": "set-point", "t_s": 3.2}
    {"argv": ["trip"], "source": "console"}          (the console's commands say so)
    {"argv": ["status"], "token": "..."}             (TCP: every request carries the token)

A connection may carry one request after another; each must arrive whole within
:data:`MESSAGE_DEADLINE_S` of its first byte, and a connection silent for
:data:`IDLE_S` is closed. This module imports the standard library alone: ``rigctl ctl``
starts in a few tens of milliseconds.
"""
from __future__ import annotations

import contextlib
import json
import os
import socket
import stat
from pathlib import Path
from typing import Any, Iterator, Sequence

from drivers.errors import BadInputError, RigctlError

SOCKET_NAME = "control.sock"
#: Longest request line, bytes (its newline included).
MAX_REQUEST = 4096
#: Most brackets (``[`` and ``{``) a request may hold, so its nesting is at most as deep.
MAX_BRACKETS = 16
#: A request must arrive whole within this of its first byte, s.
MESSAGE_DEADLINE_S = 2.0
#: A connection with nothing to say for this long is closed, s.
IDLE_S = 30.0
#: Longest reply a client reads, bytes.
MAX_REPLY = 1 << 20
#: Sources a request may name (the command's event records it); the socket's by default.
SOURCES = ("socket", "console")
#: How the answer to a bad request (one that does not make a command) begins.
BAD_REQUEST = "bad request: "
#: A token shorter than this is refused (it could be guessed), characters.
MIN_TOKEN = 16
# sun_path holds 108 bytes on Linux; longer paths go through the folder's descriptor.
_SUN_PATH_MAX = 100


class ChannelError(RigctlError, OSError):
    """The session cannot be reached or does not answer; the message says which and why."""


class TokenError(BadInputError):
    """A token file that may not be used (missing, readable by others, too short)."""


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


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (IPv6 hosts in brackets) as ``(host, port)``; ValueError naming the form."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{text!r}: must be HOST:PORT, e.g. 127.0.0.1:7600")
    return host.strip("[]"), int(port)


def read_token(path: str | os.PathLike) -> str:
    """The token in ``path``, which must be the user's own file, readable by no one else."""
    p = Path(path).expanduser()
    try:
        st = p.stat()
        text = p.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        raise TokenError(f"token file {str(p)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise TokenError(f"token file {str(p)!r}: {e}") from None
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise TokenError(f"token file {str(p)!r} has mode {mode:04o}; allowed: 0600, readable by its owner "
                         f"only (chmod 600 {p})")
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise TokenError(f"token file {str(p)!r} belongs to uid {st.st_uid}, not to this user ({os.getuid()})")
    if len(text) < MIN_TOKEN or any(c.isspace() for c in text):
        raise TokenError(f"token file {str(p)!r}: the token must be one word of at least {MIN_TOKEN} characters")
    return text


class Channel:
    """One connection to a session's control channel, kept open across requests.

    Args:
        path: the ``control.sock`` of the session (or None with ``tcp``).
        tcp: ``(host, port)`` of the session's TCP listener.
        token: the TCP listener's token (:func:`read_token`).
        timeout_s: the longest wait for a connection or an answer, s.
    """

    def __init__(self, path: str | os.PathLike | None = None, tcp: tuple[str, int] | None = None,
                 token: str | None = None, timeout_s: float = 5.0) -> None:
        if (path is None) == (tcp is None):
            raise ValueError("a channel is a socket path or a TCP address (one of the two)")
        self.path = None if path is None else Path(path)
        self.tcp = tcp
        self.token = token
        self.timeout_s = float(timeout_s)
        self._sock: socket.socket | None = None
        self._buf = b""

    def another(self, timeout_s: float | None = None) -> "Channel":
        """A new channel (a connection of its own) to the same session."""
        return Channel(self.path, self.tcp, self.token, self.timeout_s if timeout_s is None else timeout_s)

    @property
    def where(self) -> str:
        """The address, as an operator would name it."""
        return str(self.path) if self.path is not None else f"{self.tcp[0]}:{self.tcp[1]}"

    def _connect(self) -> socket.socket:
        if self.path is not None:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                s.settimeout(self.timeout_s)
                with unix_address(self.path) as addr:
                    s.connect(addr)
            except BaseException:
                s.close()
                raise
        else:
            s = socket.create_connection(self.tcp, timeout=self.timeout_s)
        self._buf = b""
        return s

    def request(self, argv: Sequence[str], source: str | None = None) -> dict[str, Any]:
        """Send one command as words; the session's reply. A connection the session closed
        meanwhile (idle) is opened again once; ChannelError when it cannot be reached."""
        message: dict[str, Any] = {"argv": list(argv)}
        if source is not None:
            message["source"] = source
        if self.token is not None:
            message["token"] = self.token
        line = json.dumps(message).encode() + b"\n"
        for attempt in (1, 2):
            fresh = self._sock is None
            try:
                if self._sock is None:
                    self._sock = self._connect()
                self._sock.sendall(line)
                return json.loads(self._read_line())
            except (OSError, ValueError, EOFError) as e:
                self.close()
                # A kept connection may have been closed by the session (idle): once more, anew.
                if fresh or attempt == 2 or isinstance(e, (TimeoutError, socket.timeout)):
                    raise ChannelError(_why(e)) from None
        raise AssertionError("unreachable")

    def _read_line(self) -> bytes:
        assert self._sock is not None
        while b"\n" not in self._buf:
            chunk = self._sock.recv(65536)
            if not chunk:
                raise EOFError("the session closed the connection without an answer")
            self._buf += chunk
            if len(self._buf) > MAX_REPLY:
                raise ValueError(f"an answer longer than {MAX_REPLY} bytes")
        line, _, self._buf = self._buf.partition(b"\n")
        return line

    def close(self) -> None:
        """Close the connection (idempotent; the next request opens a new one)."""
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None

    def __enter__(self) -> "Channel":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _why(e: BaseException) -> str:
    if isinstance(e, (TimeoutError, socket.timeout)):
        return "no answer in time"
    if isinstance(e, FileNotFoundError):
        return "no control socket there (the session has ended?)"
    if isinstance(e, ConnectionRefusedError):
        return "nobody listens (the session has ended?)"
    return str(e) or type(e).__name__


def request(path: str | os.PathLike, argv: Sequence[str], timeout_s: float = 5.0,
            source: str | None = None) -> dict[str, Any]:
    """One command to the socket at ``path`` on a connection of its own; the reply
    (ChannelError, an OSError, when nobody answers)."""
    with Channel(path, timeout_s=timeout_s) as channel:
        return channel.request(argv, source)
