"""The control socket of a running session, served so that no client can take it away.

``control.sock`` in the run folder is a Unix stream socket, mode 0600 (only the user who
runs the session may connect), removed when the session ends; a TCP listener only when
``session.control_listen = "HOST:PORT"`` asks for one, and then every request carries the
token of ``session.control_token_file`` (compared in constant time). The protocol is in
:mod:`rigctl.operator.client`; the serving (every client at once, each request bounded in
size, brackets and time) in :mod:`rigctl.operator.line_server`.

A bad request is answered with the reason and is a ``control`` event (at most one a
second, with the count of those left out). The server never waits on the loop: a
command's answer goes when the loop has applied it (its next tick), so ``trip`` and
``stop`` are answered within milliseconds whatever other clients do.

The server cannot die: whatever it raises is an event and it serves on. A deleted or
replaced ``control.sock`` is made again (an event). When it cannot serve (the socket
cannot be made again, the serving thread stalls or keeps failing) the session trips: an
E-stop path that is gone is a trip. The loop's side costs one ``deque.append`` per event;
the JSON, the status and the events' text are made in the server's thread, tens of
microseconds a request (docs/benchmarks.md).
"""
from __future__ import annotations

import contextlib
import itertools
import logging
import math
import numbers
import os
import secrets
import socket
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable, Iterator

from rigctl.control.frame import EventKind, SafetyState
from rigctl.session.fanout import fan_out
from rigctl.operator.client import SOCKET_NAME, SOURCES, TokenError, read_token, unix_address
from rigctl.operator.dispatch import WAIT_S, answer, refused, status, submit
from rigctl.operator.line_server import MAX_CLIENTS, Client, LineServer, Listener
from rigctl.operator.words import EVENTS_PER_ANSWER, WordError, parse

log = logging.getLogger(__name__)

#: Events the server keeps for ``events`` (the console's log).
EVENTS_KEPT = 200
#: How often the socket file is checked, s.
CHECK_S = 0.5
#: A serving thread that has not come round for this long has stalled: the session trips, s.
STALL_S = 2.0
#: Failures of the serving loop within :data:`FAILURE_WINDOW_S` that trip the session.
MAX_FAILURES = 5
FAILURE_WINDOW_S = 10.0
#: At most one ``control`` event for problems this often, s (the rest are counted).
EVENT_EVERY_S = 1.0
_CONTROL = EventKind.CONTROL.label
_SAFETY = EventKind.SAFETY.label
_TRIPPED = SafetyState.TRIPPED.label


def ensure_token(path: str | os.PathLike) -> tuple[str, bool]:
    """The token of ``path``, made (mode 0600, 32 random bytes) when there is none yet;
    ``(token, made)``. :class:`~rigctl.operator.client.TokenError` for a file that may
    not be used (readable by others, another user's, too short)."""
    p = Path(path).expanduser()
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return read_token(p), False
    except OSError as e:
        raise TokenError(f"token file {str(p)!r} cannot be made: {e.strerror or e}") from None
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_urlsafe(32) + "\n")
    return read_token(p), True


def _plain(v: Any) -> Any:
    """An event's detail as plain JSON: NaN and infinities as None, numpy numbers as numbers."""
    if v is None or isinstance(v, (str, bool)):
        return v
    if isinstance(v, numbers.Integral):
        return int(v)
    if isinstance(v, numbers.Real):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return str(v)


class ControlServer(LineServer):
    """Serves the session's commands on ``control.sock`` (and TCP with a token) in a thread.

    Args:
        loop: the session's :class:`rigctl.control.loop.ControlLoop`.
        run_dir: the run folder (the socket is made there).
        listen: ``"HOST:PORT"`` for a TCP listener too, or None.
        token: the TCP listener's token (required with ``listen``).
        log_event: ``log_event(kind, t_s, detail)`` for the server's own events (the run
            folder's event log; any thread), or None.
    """

    def __init__(self, loop: Any, run_dir: Path, listen: str | None = None, token: str | None = None,
                 log_event: Callable[[str, float, dict], Any] | None = None) -> None:
        if listen and not token:
            raise ValueError("a TCP listener needs a token (session.control_token_file)")
        super().__init__(token)
        self.loop = loop
        self.run_name = Path(run_dir).name
        self.path = Path(run_dir) / SOCKET_NAME
        self._log_event = log_event
        self.events: deque = deque(maxlen=EVENTS_KEPT)  # (number, t_s, kind, detail)
        self._numbers = itertools.count(1)
        self._events_lock = threading.Lock()
        self.stats["socket_remade"] = 0
        self.lost: str | None = None  # why the E-stop path is gone (the session was tripped for it)
        self._failures: deque = deque()
        self._left_out = 0
        self._last_event = -math.inf
        self._next_check = 0.0
        self._unix = Listener(self._bind_unix(), "unix")
        self._file_id = self._socket_file_id()
        self.listeners.append(self._unix)
        self.tcp_address: tuple[str, int] | None = None
        if listen:
            host, _, port = listen.rpartition(":")
            tcp = socket.create_server((host.strip("[]"), int(port)))
            self.tcp_address = tcp.getsockname()[:2]
            self.listeners.append(Listener(tcp, "tcp"))
        self._thread = self._start_serving()
        self._watchdog = threading.Thread(target=self._watch, name="control-socket-watchdog", daemon=True)
        self._watchdog.start()

    def _start_serving(self) -> threading.Thread:
        thread = threading.Thread(target=self.serve_forever, name="control-socket", daemon=True)
        thread.start()
        return thread

    # ------------------------------------------------------------ the loop's side
    def event(self, t_s: float, kind: str, detail: dict) -> None:
        """The loop's on_event (loop thread): kept for ``events``, nothing else is done here.

        A warning that comes and goes (a late tick, a gap near its limit) is left out: on a
        busy host there are tens a second, and they would push the operator's events out of
        the :data:`EVENTS_KEPT`; the event log has them, and the status shows the state."""
        if kind == _SAFETY and _TRIPPED not in (detail.get("from"), detail.get("to")):
            return
        with self._events_lock:
            self.events.append((next(self._numbers), t_s, kind, detail))

    # ------------------------------------------------------------ requests
    def handle(self, c: Client, req: dict[str, Any], now: float) -> dict[str, Any] | None:
        argv = req.get("argv")
        if not isinstance(argv, list) or not all(isinstance(a, str) for a in argv):
            return self.bad(c, '"argv" must be a list of words (strings): {"argv": ["set-point", "95e-6"]}')
        source = req.get("source", "socket")
        if source not in SOURCES:
            return self.bad(c, f"source {source!r}; allowed: {', '.join(SOURCES)}")
        try:
            command = parse(argv)
        except WordError as e:
            return self.bad(c, str(e))
        if command.word == "status":
            return {"ok": True, "status": status(self.loop, self.run_name)}
        if command.word == "events":
            return self._events(command.values[0])
        try:
            ticket = submit(self.loop, command, source)
        except WordError as e:  # words only the session can check (a fault the rig does not know)
            return self.bad(c, str(e))
        except ValueError as e:  # refused now (the state, or a value the loop does not allow)
            return refused(command.word, e)
        c.pending = (command.word, ticket, now)
        return None

    def settle(self, c: Client, now: float) -> dict[str, Any] | None:
        word, ticket, sent = c.pending
        if ticket.accepted is None and now - sent < WAIT_S:
            return None
        return answer(word, ticket, WAIT_S)

    def _events(self, after: int | None) -> dict[str, Any]:
        with self._events_lock:
            kept = list(self.events)
        last = kept[-1][0] if kept else 0
        picked = kept[-20:] if after is None else [e for e in kept if e[0] > after]
        more = len(picked) > EVENTS_PER_ANSWER
        return {"ok": True, "events": [[n, _plain(t), str(kind), _plain(d)] for n, t, kind, d in
                                       picked[:EVENTS_PER_ANSWER]], "last": last, "more": more}

    # ------------------------------------------------------------ the socket file
    def _bind_unix(self) -> socket.socket:
        unix = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            # Made 0600 from the start (umask), not chmod-ed after a window where others could connect.
            old = os.umask(0o177)
            try:
                with unix_address(self.path) as addr:
                    unix.bind(addr)
            finally:
                os.umask(old)
            os.chmod(self.path, 0o600)
            unix.listen(MAX_CLIENTS)
        except BaseException:
            unix.close()
            raise
        return unix

    def _socket_file_id(self) -> tuple[int, int] | None:
        try:
            st = os.stat(self.path)
        except OSError:
            return None
        return st.st_dev, st.st_ino

    def housekeeping(self, now: float) -> None:
        """Every :data:`CHECK_S`: make ``control.sock`` again if it was deleted or replaced."""
        if now < self._next_check:
            return
        self._next_check = now + CHECK_S
        if self._file_id is not None and self._socket_file_id() == self._file_id:
            return
        gone = "removed" if not self.path.exists() else "replaced"
        try:
            with contextlib.suppress(FileNotFoundError):
                if not self.path.is_dir():  # whatever stands in the socket's place, in the run folder
                    self.path.unlink()
            fresh = Listener(self._bind_unix(), "unix")
        except OSError as e:
            if self.lost is None:
                self._trip(f"control socket {self.path.name} was {gone} and cannot be made again "
                           f"({e.strerror or e}): the E-stop path is gone")
            return
        self.replace_listener(self._unix, fresh)
        self._unix = fresh
        self._file_id = self._socket_file_id()
        self.stats["socket_remade"] += 1
        tripped = self.lost is not None
        self.lost = None
        self._control_event(f"{self.path.name} was {gone}; made again"
                            + ("; the session stays tripped until reset" if tripped else ""), force=True)

    # ------------------------------------------------------------ events, trips, watchdog
    def problem(self, what: str) -> None:
        self._control_event(what)

    def failed(self, what: str) -> None:
        now = time.monotonic()
        self._control_event(f"the server failed ({what}); serving on", force=True)
        self._failures.append(now)
        while self._failures and now - self._failures[0] > FAILURE_WINDOW_S:
            self._failures.popleft()
        if len(self._failures) >= MAX_FAILURES and self.lost is None:
            self._trip(f"the control socket's server failed {len(self._failures)} times in "
                       f"{FAILURE_WINDOW_S:g} s (last: {what}): the E-stop path is not safe")

    def _control_event(self, what: str, force: bool = False) -> None:
        """A ``control`` event (the run's event log and ``events``), at most one a second
        unless ``force``; the ones left out are counted in the next."""
        now = time.monotonic()
        if not force and now - self._last_event < EVENT_EVERY_S:
            self._left_out += 1
            return
        self._last_event = now
        detail: dict[str, Any] = {"what": what}
        if self._left_out:
            detail["left_out"] = self._left_out
            self._left_out = 0
        log.debug("control socket: %s", what)
        self._emit(detail)

    def _emit(self, detail: dict[str, Any]) -> None:
        try:
            t = float(self.loop.clock.now())
        except Exception:  # noqa: BLE001 (a stand-in loop without a clock)
            t = 0.0
        self.event(t, _CONTROL, detail)
        if self._log_event is not None:
            try:
                self._log_event(_CONTROL, t, detail)
            except Exception:  # noqa: BLE001 (the event log's own failure fails the run there)
                log.debug("control socket: could not log an event", exc_info=True)

    def _trip(self, reason: str) -> None:
        """The E-stop path is gone: trip the session (once, until the path is back)."""
        self.lost = reason
        self._control_event(reason, force=True)
        try:
            self.loop.trip(reason, source="socket")
        except Exception as e:  # noqa: BLE001 (a session that has ended, or is tripped already)
            log.debug("control socket: %s; the trip was refused: %s", reason, e)

    def _watch(self) -> None:
        """A second thread: a serving thread that stalls or is gone trips the session."""
        while not self.stopping.wait(CHECK_S):
            age = time.monotonic() - self.beat
            if not self._thread.is_alive():
                self._thread = self._start_serving()
                self._control_event("the server's thread had ended; started again", force=True)
            elif age > STALL_S and self.lost is None:
                self._trip(f"the control socket's server has not come round for {age:.1f} s: "
                           "the E-stop path is stalled")
            elif age <= STALL_S and self.lost is not None and "has not come round" in self.lost:
                self.lost = None

    def close(self) -> None:
        """Stop serving and remove the socket file (idempotent); the figures of what was
        served are the last ``control`` event."""
        if self.stopping.is_set():
            return
        self.stopping.set()
        self.wake()
        self._thread.join(timeout=2.0)
        self._watchdog.join(timeout=2.0)
        self.close_all()
        if self._socket_file_id() == self._file_id:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
        if self.stats["requests"]:
            figures = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in self.stats.items()}
            self._emit({"what": "served", **figures, "left_out": self._left_out})


@contextlib.contextmanager
def serve_control(loop: Any, run: Any, listen: str | None = None,
                  token_file: str | None = None) -> Iterator[ControlServer]:
    """A session attachment: the control socket for as long as the loop runs, which keeps
    the loop's events (and its own) for ``events``."""
    token = None
    if listen:
        if not token_file:
            raise TokenError("session.control_listen needs session.control_token_file (a 0600 file "
                             "holding the token TCP clients send)")
        token, _ = ensure_token(token_file)
        run.event(_CONTROL, 0.0, what=f"listening on TCP {listen}, with the token of {token_file}")
    # Its events join the loop's on the run's poster, in the order they come.
    server = ControlServer(loop, Path(run.path), listen, token, log_event=run.post_event)
    previous = loop.on_event
    loop.on_event = fan_out(previous, server.event)
    try:
        yield server
    finally:
        loop.on_event = previous
        server.close()
