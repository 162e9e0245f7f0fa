"""Many clients served at once by one thread: bounded JSON-line requests, answered in order.

The serving half of the control socket (:mod:`rigctl.operator.control_socket` says what
the requests mean). A selector watches non-blocking sockets, so a client that connects and
says nothing, sends a byte a second or never reads its answer delays no other. Every request
is bounded before it is parsed: :data:`~rigctl.operator.client.MAX_REQUEST` bytes,
:data:`~rigctl.operator.client.MAX_BRACKETS` brackets (so nesting at most that deep),
:data:`~rigctl.operator.client.MESSAGE_DEADLINE_S` to arrive whole; a client gets
:data:`LINES_PER_S` answers a second; a connection silent for
:data:`~rigctl.operator.client.IDLE_S` is closed, and with :data:`MAX_CLIENTS` open the
one quiet longest makes room. On a TCP listener every request carries the token (compared
in constant time). Whatever one request raises is answered as such; whatever the serving
loop raises is reported (:meth:`LineServer.failed`) and it serves on.
"""
from __future__ import annotations

import contextlib
import errno
import hashlib
import hmac
import json
import os
import selectors
import socket
import threading
import time
from typing import Any

from rigctl.operator.client import BAD_REQUEST, IDLE_S, MAX_BRACKETS, MAX_REQUEST, MESSAGE_DEADLINE_S

#: Clients served at once; one more makes the one quiet longest make room.
MAX_CLIENTS = 32
#: Requests a second one client is answered (a burst of :data:`BURST` at once).
LINES_PER_S = 100.0
BURST = 20.0
#: Unanswered input a client may pile up, bytes.
MAX_PENDING_INPUT = 64 * 1024
#: Longest wait of the serving loop, s (it comes round at least this often).
TICK_S = 0.1
#: Its wait while a client waits for the loop to settle a command, s.
PENDING_TICK_S = 0.001
_WAKE = object()


def digest(token: str) -> bytes:
    """What a token is compared by (equal lengths: the comparison tells nothing of it)."""
    return hashlib.sha256(token.encode("utf-8", "surrogatepass")).digest()


class Listener:
    """A listening socket and what its clients are called (``unix``, ``tcp``)."""

    __slots__ = ("sock", "kind")

    def __init__(self, sock: socket.socket, kind: str) -> None:
        sock.setblocking(False)
        self.sock, self.kind = sock, kind


class Client:
    """One connection's state, owned by the serving thread."""

    __slots__ = ("sock", "kind", "peer", "inbuf", "outbuf", "started", "last", "pending", "close_after",
                 "eof", "budget", "budget_t", "interest")

    def __init__(self, sock: socket.socket, kind: str, peer: str, now: float) -> None:
        self.sock, self.kind, self.peer = sock, kind, peer
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.started: float | None = None  # when the first byte of the request now arriving came
        self.last = now                    # last byte in or answer out
        self.pending: Any = None           # a request being answered (the subclass's)
        self.close_after = False
        self.eof = False
        self.budget, self.budget_t = BURST, now
        self.interest = selectors.EVENT_READ  # what the selector watches it for (0: nothing)


class LineServer:
    """The serving thread; a subclass says what a request means.

    Subclasses give :meth:`handle` (a request's answer, or None when it will come later
    through :meth:`settle`), and may give :meth:`problem` (an event), :meth:`failed`
    and :meth:`housekeeping` (called each time round).
    """

    def __init__(self, token: str | None = None) -> None:
        self._digest = digest(token) if token else b""
        self.listeners: list[Listener] = []
        self.clients: dict[int, Client] = {}
        self.stats: dict[str, Any] = {"requests": 0, "bad_requests": 0, "clients": 0, "clients_max": 0,
                                      "restarts": 0, "busy_max_s": 0.0, "busy_s": 0.0}
        self.stopping = threading.Event()
        self.beat = time.monotonic()  # when the serving loop last came round
        self._sel: selectors.BaseSelector | None = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)

    # ------------------------------------------------------------ for subclasses
    def handle(self, c: Client, request: dict[str, Any], now: float) -> dict[str, Any] | None:
        raise NotImplementedError

    def settle(self, c: Client, now: float) -> dict[str, Any] | None:
        """The answer to ``c.pending`` once it has one (None: not yet)."""
        return None

    def problem(self, what: str) -> None:
        """A bad request, a dropped client: worth an event."""

    def failed(self, what: str) -> None:
        """The serving loop raised ``what``; it serves on."""

    def housekeeping(self, now: float) -> None:
        """Called each time round the serving loop."""

    # ------------------------------------------------------------ the serving thread
    def serve_forever(self) -> None:
        """Serve until :meth:`stop`; the serving loop cannot end on an error."""
        while not self.stopping.is_set():
            try:
                self._serve()
            except BaseException as e:  # noqa: BLE001 (it must not die: it serves on)
                self.stats["restarts"] += 1
                for then in (lambda: self.drop_all(f"the server failed ({type(e).__name__}); connect again"),
                             lambda: self.failed(f"{type(e).__name__}: {e}")):
                    try:
                        then()
                    except BaseException:  # noqa: BLE001 (nor while it reports a failure)
                        self.clients.clear()
                self.stopping.wait(0.05)

    def replace_listener(self, old: Listener, new: Listener) -> None:
        """Serve ``new`` instead of ``old`` (serving thread); ``old`` is closed."""
        if self._sel is not None:
            with contextlib.suppress(KeyError, ValueError, OSError):
                self._sel.unregister(old.sock)
            self._sel.register(new.sock, selectors.EVENT_READ, new)
        self.listeners = [new if x is old else x for x in self.listeners]
        with contextlib.suppress(OSError):
            old.sock.close()

    def _serve(self) -> None:
        sel = selectors.DefaultSelector()
        try:
            self._sel = sel
            sel.register(self._wake_r, selectors.EVENT_READ, _WAKE)
            for listener in self.listeners:
                sel.register(listener.sock, selectors.EVENT_READ, listener)
            while not self.stopping.is_set():
                self.beat = time.monotonic()
                waiting = any(c.pending is not None for c in self.clients.values())
                ready = sel.select(PENDING_TICK_S if waiting else TICK_S)
                t0 = time.thread_time()
                now = time.monotonic()
                for key, mask in ready:
                    obj = key.data
                    if obj is _WAKE:
                        with contextlib.suppress(OSError):
                            os.read(self._wake_r, 4096)
                    elif isinstance(obj, Listener):
                        self._accept(obj, now)
                    else:
                        if mask & selectors.EVENT_READ:
                            self._receive(obj, now)
                        if mask & selectors.EVENT_WRITE and obj.outbuf:
                            self._send(obj)
                for c in list(self.clients.values()):
                    if c.sock.fileno() >= 0:
                        self._service(c, now)
                self.housekeeping(now)
                busy = time.thread_time() - t0
                self.stats["busy_s"] += busy
                self.stats["busy_max_s"] = max(self.stats["busy_max_s"], busy)
        finally:
            self._sel = None
            sel.close()

    def _accept(self, listener: Listener, now: float) -> None:
        for _ in range(MAX_CLIENTS):
            try:
                sock, addr = listener.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                if e.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM) and self.clients:
                    self._make_room("out of file descriptors")
                    continue
                raise
            if len(self.clients) >= MAX_CLIENTS:
                self._make_room(f"{MAX_CLIENTS} clients connected")
            sock.setblocking(False)
            peer = listener.kind if listener.kind == "unix" else f"{listener.kind} {addr[0]}:{addr[1]}"
            c = Client(sock, listener.kind, peer, now)
            self.clients[sock.fileno()] = c
            assert self._sel is not None
            self._sel.register(sock, selectors.EVENT_READ, c)
            self.stats["clients"] += 1
            self.stats["clients_max"] = max(self.stats["clients_max"], len(self.clients))

    def _make_room(self, why: str) -> None:
        quiet = min(self.clients.values(), key=lambda c: c.last)
        self.problem(f"{why}: dropped the one quiet longest ({quiet.peer})")
        self.hang_up(quiet)

    def _receive(self, c: Client, now: float) -> None:
        try:
            data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.hang_up(c)
            return
        if not data:
            c.eof = True  # half-closed: what it sent is still answered
            if c.pending is None and not c.outbuf and b"\n" not in c.inbuf:
                self.hang_up(c)
            else:
                self._watch_for(c)
            return
        if not c.inbuf:
            c.started = now
        c.inbuf += data
        c.last = now
        if len(c.inbuf) > MAX_PENDING_INPUT:
            self.bad(c, f"more than {MAX_PENDING_INPUT} bytes of requests unanswered", close=True)

    def _service(self, c: Client, now: float) -> None:
        try:
            self._process(c, now)
        except Exception as e:  # noqa: BLE001 (one request must not stop the server)
            c.pending = None
            c.inbuf.clear()
            self.bad(c, f"the server could not answer ({type(e).__name__}: {e})", close=True)
        if c.outbuf and now - c.last > MESSAGE_DEADLINE_S:
            self.problem(f"a client read no answer for {MESSAGE_DEADLINE_S:g} s: dropped ({c.peer})")
            self.hang_up(c)
        elif not c.outbuf and c.pending is None and (c.close_after or (c.eof and b"\n" not in c.inbuf)):
            self.hang_up(c)
        elif not c.inbuf and c.pending is None and not c.outbuf and now - c.last > IDLE_S:
            self.hang_up(c)  # a kept connection, closed without a word (the client opens another)

    def _process(self, c: Client, now: float) -> None:
        if c.pending is not None:
            reply = self.settle(c, now)
            if reply is None:
                return  # answers go in order: the next request waits for this one's
            c.pending = None
            self.reply(c, reply)
        c.budget = min(BURST, c.budget + (now - c.budget_t) * LINES_PER_S)
        c.budget_t = now
        while c.pending is None and not c.close_after and c.budget >= 1.0:
            end = c.inbuf.find(b"\n")
            if end < 0:
                break
            line = bytes(c.inbuf[:end])
            del c.inbuf[:end + 1]
            c.started = now if c.inbuf else None
            c.budget -= 1.0
            if end + 1 > MAX_REQUEST:
                self.bad(c, f"a request is at most {MAX_REQUEST} bytes; this one has {end + 1}", close=True)
                return
            self.stats["requests"] += 1
            reply = self._request(c, line, now)
            if reply is not None:
                self.reply(c, reply)
            # The GIL back between requests (tens of microseconds each): the loop's thread,
            # if it waits for it, need not wait for a whole burst.
            time.sleep(0)
        if c.close_after or c.pending is not None or b"\n" in c.inbuf:
            return
        if len(c.inbuf) >= MAX_REQUEST:
            self.bad(c, f"a request is at most {MAX_REQUEST} bytes (no end of line in the first "
                        f"{len(c.inbuf)})", close=True)
        elif c.started is not None and now - c.started > MESSAGE_DEADLINE_S:
            self.bad(c, f"no whole request line within {MESSAGE_DEADLINE_S:g} s", close=True)

    def _request(self, c: Client, line: bytes, now: float) -> dict[str, Any] | None:
        """One request line: bounded, parsed, its token checked, then :meth:`handle`."""
        n = line.count(b"[") + line.count(b"{")
        if n > MAX_BRACKETS:
            return self.bad(c, f"a request holds at most {MAX_BRACKETS} brackets ([ and {{); this one holds {n}")
        try:
            req = json.loads(line)
        except (ValueError, RecursionError):
            return self.bad(c, 'not a JSON line; send one JSON object a line: {"argv": ["status"]}')
        if not isinstance(req, dict):
            return self.bad(c, 'a request is a JSON object: {"argv": ["status"]}')
        if c.kind == "tcp":
            token = req.get("token")
            if not isinstance(token, str):
                return self.bad(c, "a TCP request carries the session's token", close=True)
            if not hmac.compare_digest(digest(token), self._digest):
                return self.bad(c, "token refused", close=True)
        return self.handle(c, req, now)

    def reply(self, c: Client, reply: dict[str, Any]) -> None:
        """Send one answer (JSON line) to ``c`` (what does not fit now goes when it can)."""
        c.outbuf += json.dumps(reply, default=str).encode() + b"\n"
        c.last = time.monotonic()
        self._send(c)

    def _send(self, c: Client) -> None:
        try:
            n = c.sock.send(c.outbuf)
            del c.outbuf[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self.hang_up(c)
            return
        self._watch_for(c)

    def _watch_for(self, c: Client) -> None:
        """Have the selector watch ``c`` for input (until it closed its side) and, while an
        answer waits, for room to send it."""
        want = (0 if c.eof else selectors.EVENT_READ) | (selectors.EVENT_WRITE if c.outbuf else 0)
        if want == c.interest or self._sel is None or c.sock.fileno() < 0:
            return
        if not c.interest:
            self._sel.register(c.sock, want, c)
        elif not want:
            self._sel.unregister(c.sock)
        else:
            self._sel.modify(c.sock, want, c)
        c.interest = want

    def bad(self, c: Client, reason: str, close: bool = False) -> dict[str, Any] | None:
        """A bad request: a :meth:`problem`, and the reason as the answer (returned, or sent
        at once when the connection is then closed)."""
        self.stats["bad_requests"] += 1
        self.problem(f"bad request from {c.peer}: {reason}")
        reply = {"ok": False, "error": BAD_REQUEST + reason}
        if not close:
            return reply
        c.close_after = True
        c.inbuf.clear()
        self.reply(c, reply)
        return None

    def hang_up(self, c: Client) -> None:
        """Close one connection."""
        fd = c.sock.fileno()
        if fd >= 0:
            if self._sel is not None and c.interest:
                with contextlib.suppress(KeyError, ValueError, OSError):
                    self._sel.unregister(c.sock)
            self.clients.pop(fd, None)
        with contextlib.suppress(OSError):
            c.sock.close()

    def drop_all(self, why: str) -> None:
        """Close every connection, each told ``why`` if it can take it."""
        for c in list(self.clients.values()):
            with contextlib.suppress(OSError):
                c.sock.send(json.dumps({"ok": False, "error": why}).encode() + b"\n")
            self.hang_up(c)
        self.clients.clear()

    def wake(self) -> None:
        """Make the serving loop come round now (any thread)."""
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def close_all(self) -> None:
        """After the serving thread has ended: close the connections, listeners and the wake pipe."""
        self.drop_all("the session has ended")
        for listener in self.listeners:
            with contextlib.suppress(OSError):
                listener.sock.close()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
