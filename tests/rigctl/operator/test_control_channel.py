"""The control channel under hostile input: it cannot be taken away, it answers the E-stop
whatever other clients do, and a session whose channel is gone trips."""
import json
import os
import socket
import stat
import time
from pathlib import Path

import pytest

from rigctl.cli import main
from rigctl.operator import control_socket as cs, line_server
from rigctl.operator.client import MAX_REQUEST, Channel, TokenError, read_token, request
from rigctl.operator.control_socket import ensure_token
from ticking_session import TickingSession


def connect(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(10)
    s.connect(str(path))
    return s


def answer_of(s: socket.socket) -> dict:
    return json.loads(s.makefile("rb").readline())


def untouched(s: socket.socket) -> bool:
    """Nothing came on ``s`` yet (neither an answer nor the end of the connection)."""
    s.setblocking(False)
    try:
        s.recv(1, socket.MSG_PEEK)  # an answer, or b"" for a closed connection
        return False
    except BlockingIOError:
        return True
    finally:
        s.setblocking(True)


@pytest.fixture
def every_event(monkeypatch):
    monkeypatch.setattr(cs, "EVENT_EVERY_S", 0.0)  # no event left out: each is checked


def test_trip_and_stop_are_answered_whatever_other_clients_do(tmp_path, every_event):
    with TickingSession(tmp_path) as s:
        s.wait_running()
        idle = [connect(s.path) for _ in range(5)]            # connected, saying nothing
        slow = connect(s.path)
        slow.sendall(b'{"argv": ["sta')                       # a request that never ends
        brackets = connect(s.path)
        brackets.sendall(b"[" * (MAX_REQUEST - 1) + b"\n")    # 4 kB of nested brackets
        garbage = connect(s.path)
        garbage.sendall(bytes(b for b in os.urandom(3000) if b not in b"\n[{") + b"\n")
        unread = connect(s.path)
        unread.sendall(b'{"argv": ["status"]}\n' * 20)         # asks, and never reads
        reply = request(s.path, ["trip", "E-STOP", "from", "a", "bench"])
        assert reply["ok"] and s.loop.state == "tripped"
        # Answered while the slow client's 2 s to finish its line are still running, and
        # while the idle ones are still connected: nobody waited for them.
        assert untouched(slow) and all(untouched(c) for c in idle)
        assert answer_of(brackets) == {"ok": False, "error": "bad request: a request holds at most 16 brackets "
                                                             "([ and {); this one holds 4095"}
        assert answer_of(garbage)["error"].startswith("bad request: not a JSON line")
        assert request(s.path, ["stop"])["ok"]
        s.thread.join(timeout=10)
        assert s.loop.state == "stopped"
        assert answer_of(slow) == {"ok": False, "error": "bad request: no whole request line within 2 s"}
        for c in (*idle, slow, brackets, garbage, unread):
            c.close()
    assert s.kinds("trip", "stop")[:2] == [("trip", "socket"), ("stop", "socket")]
    control = s.control()
    assert any("brackets" in w for w in control) and any("not a JSON line" in w for w in control)


@pytest.mark.parametrize("line, error", [
    (b'{"argv": ["launch"]}', "unknown command 'launch'"),
    (b'{"argv": "status"}', '"argv" must be a list of words'),
    (b'{"argv": [1, 2]}', '"argv" must be a list of words'),
    (b'["status"]', "a request is a JSON object"),
    (b'{"argv": ["trip"], "source": "plan"}', "source 'plan'; allowed: socket, console"),
    (b'{"argv": ["status"]', "not a JSON line"),
    (b"\xff\xfe{}", "not a JSON line"),
    (b'{"argv": ["mark", "' + b"x" * MAX_REQUEST + b'"]}', f"a request is at most {MAX_REQUEST} bytes"),
])
def test_a_bad_request_is_answered_with_the_reason_and_an_event(tmp_path, every_event, line, error):
    with TickingSession(tmp_path) as s:
        with connect(s.path) as c:
            c.sendall(line + b"\n")
            reply = answer_of(c)
        assert not reply["ok"] and error in reply["error"], reply
        assert any(error in w for w in s.control())
        assert request(s.path, ["status"])["ok"]  # and the server serves on


def test_one_connection_carries_requests_one_after_another_answered_in_order(tmp_path):
    with TickingSession(tmp_path) as s:
        s.wait_running()
        with connect(s.path) as c:
            c.sendall(b'{"argv": ["mark", "one"]}\n{"argv": ["status"]}\n{"argv": ["mark", "two"]}\n')
            f = c.makefile("rb")
            replies = [json.loads(f.readline()) for _ in range(3)]
        assert [r.get("command") for r in replies] == ["mark", None, "mark"] and all(r["ok"] for r in replies)
        assert [d["text"] for _, k, d in s.events if k == "mark"] == ["one", "two"]
        with Channel(s.path) as ch:
            first = ch.request(["events"])
            ch.request(["mark", "three"])
            later = ch.request(["events", str(first["last"])])
        assert [e[2] for e in later["events"]] == ["mark"] and later["events"][0][3]["text"] == "three"
        assert later["events"][0][0] == first["last"] + 1


def test_more_clients_than_it_serves_make_the_quietest_make_room(tmp_path, monkeypatch):
    monkeypatch.setattr(line_server, "MAX_CLIENTS", 4)
    with TickingSession(tmp_path) as s:
        quiet = [connect(s.path) for _ in range(4)]
        time.sleep(0.3)
        assert request(s.path, ["status"])["ok"]  # a fifth: the one quiet longest went
        assert quiet[0].recv(100) == b""
        for c in quiet:
            c.close()
    assert any("dropped the one quiet longest" in w for w in s.control())


def test_the_server_serves_on_when_a_request_or_its_own_loop_fails(tmp_path, monkeypatch):
    with TickingSession(tmp_path) as s:
        real_status = cs.status
        monkeypatch.setattr(cs, "status", lambda *a: 1 / 0)
        reply = request(s.path, ["status"])
        assert not reply["ok"] and "could not answer (ZeroDivisionError" in reply["error"]
        monkeypatch.setattr(cs, "status", real_status)
        assert request(s.path, ["status"])["ok"]
        # Its loop raises (here: housekeeping, once): it is reported, and it serves on.
        calls = []
        real_housekeeping = s.server.housekeeping

        def fails_once(now):
            calls.append(now)
            if len(calls) == 1:
                raise MemoryError("no room")
            real_housekeeping(now)

        monkeypatch.setattr(s.server, "housekeeping", fails_once)
        time.sleep(0.5)
        assert request(s.path, ["status"])["ok"]
        assert s.server.stats["restarts"] == 1 and s.loop.state == "running"
    assert any("the server failed (MemoryError: no room); serving on" in w for w in s.control())


def test_a_server_that_keeps_failing_trips_the_session(tmp_path, monkeypatch):
    with TickingSession(tmp_path) as s:
        s.wait_running()
        monkeypatch.setattr(s.server, "housekeeping", lambda now: 1 / 0)
        t0 = time.monotonic()
        while s.loop.state != "tripped":
            assert time.monotonic() - t0 < 10
            time.sleep(0.05)
    trip = next(d for _, k, d in s.events if k == "trip")
    assert "failed 5 times" in trip["reason"] and "E-stop path" in trip["reason"]


def test_a_stalled_server_trips_the_session(tmp_path, monkeypatch):
    with TickingSession(tmp_path) as s:
        s.wait_running()
        monkeypatch.setattr(cs, "status", lambda *a: time.sleep(cs.STALL_S + 1.5) or {})
        with connect(s.path) as c:
            c.sendall(b'{"argv": ["status"]}\n')
            t0 = time.monotonic()
            while s.loop.state != "tripped":
                assert time.monotonic() - t0 < 10
                time.sleep(0.05)
    trip = next(d for _, k, d in s.events if k == "trip")
    assert "has not come round" in trip["reason"]


def test_a_deleted_socket_is_made_again_and_one_that_cannot_be_trips(tmp_path, every_event):
    with TickingSession(tmp_path) as s:
        s.wait_running()
        os.unlink(s.path)
        t0 = time.monotonic()
        while not s.path.exists():
            assert time.monotonic() - t0 < 5
            time.sleep(0.05)
        assert stat.S_IMODE(os.stat(s.path).st_mode) == 0o600
        assert request(s.path, ["status"])["status"]["state"] == "running"
        assert s.loop.state == "running"
        # Something else in its place, which the session cannot remove: it trips.
        os.unlink(s.path)
        os.mkdir(s.path)
        while s.loop.state != "tripped":
            assert time.monotonic() - t0 < 10
            time.sleep(0.05)
        os.rmdir(s.path)  # the place is free again: the socket is back, and reset works through it
        while not s.path.is_socket():
            assert time.monotonic() - t0 < 15
            time.sleep(0.05)
        assert request(s.path, ["reset"])["ok"] and s.loop.state == "running"
    control = s.control()
    assert "control.sock was removed; made again" in control
    assert any("cannot be made again" in w and "E-stop path is gone" in w for w in control)
    assert "control.sock was removed; made again; the session stays tripped until reset" in control
    trip = next(d for _, k, d in s.events if k == "trip")
    assert trip["source"] == "socket" and "cannot be made again" in trip["reason"]


def test_a_token_file_is_made_0600_and_one_others_can_read_is_refused(tmp_path, capsys):
    token, made = ensure_token(tmp_path / "token")
    assert made and len(token) >= 32 and stat.S_IMODE(os.stat(tmp_path / "token").st_mode) == 0o600
    assert ensure_token(tmp_path / "token") == (token, False)
    os.chmod(tmp_path / "token", 0o644)
    with pytest.raises(TokenError, match="has mode 0644; allowed: 0600"):
        read_token(tmp_path / "token")
    (tmp_path / "short").write_text("abc")
    os.chmod(tmp_path / "short", 0o600)
    with pytest.raises(TokenError, match="at least 16 characters"):
        read_token(tmp_path / "short")
    # The configuration: a TCP listener only with a token file; a bad one is refused before anything runs.
    listen = "--set", 'session.control_listen="127.0.0.1:7600"'
    assert main(["run", "--clock", "virtual", "--duration", "0.1", "--out", str(tmp_path / "runs"), *listen]) == 2
    assert "control_listen = '127.0.0.1:7600' needs control_token_file" in capsys.readouterr().err
    assert main(["run", "--clock", "virtual", "--duration", "0.1", "--out", str(tmp_path / "runs"), *listen,
                 "--set", f'session.control_token_file="{tmp_path / "token"}"']) == 2
    assert "has mode 0644" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()
    # The client checks its file too.
    assert main(["ctl", "--connect", "127.0.0.1:7600", "--token-file", str(tmp_path / "token"), "status"]) == 2
    assert "--token-file: token file" in capsys.readouterr().err


def test_events_keep_what_the_operator_reads_and_leave_out_warnings_that_come_and_go(tmp_path):
    with TickingSession(tmp_path) as s:
        server = s.server
        for detail in ({"from": "ok", "to": "warning", "reason": "late tick"}, {"from": "warning", "to": "ok"},
                       {"from": "warning", "to": "tripped", "reason": "gap 3 um beyond min_gap_m 5 um"}):
            server.event(1.0, "safety", detail)
        server.event(1.5, "mark", {"text": "x", "value": float("nan")})
        with Channel(s.path) as ch:
            events = ch.request(["events"])["events"]
        mine = [e for e in events if e[1] in (1.0, 1.5)]  # the loop's own may come between
        assert [(e[2], e[3].get("to")) for e in mine] == [("safety", "tripped"), ("mark", None)]
        assert mine[-1][3]["value"] is None  # NaN as null: plain JSON for any client
        assert not any(e[2] == "safety" and e[3].get("to") in ("warning", "ok") for e in events)
