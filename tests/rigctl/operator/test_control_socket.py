"""The control socket and `rigctl ctl`, from other processes, against a real-clock session."""
import json
import os
import socket as socketlib
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rigctl.cli import main
from rigctl.data.runs import open_run
from rigctl.operator.client import request
from rigctl.operator.control_socket import ControlServer
from rigctl.studies.sweep import QUICK_SETS

FAST = [a for s in QUICK_SETS for a in ("--set", s)]


def ctl(root, *words):
    return subprocess.run([sys.executable, "-m", "rigctl.cli", "ctl", "--root", str(root), *words],
                          capture_output=True, text=True, timeout=60)


def _wait_for_socket(root: Path, proc, timeout_s=60.0) -> Path:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        socks = list(root.glob("*/control.sock"))
        if socks:
            return socks[0]
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("no control socket appeared")


def test_ctl_drives_a_running_session_from_another_process(tmp_path, warm_table):
    root = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "rigctl.cli", "run", "--clock", "real", "--duration", "120",
                             "--out", str(root), "--quiet", *FAST,
                             # On a shared, loaded test machine the real clock misses deadlines: the
                             # passive bearing at 500 Hz is stable whatever the timing, and the
                             # watchdog is off, since neither is what is tested here.
                             "--mode", "passive", "--set", "loop.rate_hz=500",
                             "--set", "safety.max_consecutive_late=1000000", "--set", "safety.max_stall_s=0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        sock = _wait_for_socket(root, proc)
        assert stat.S_IMODE(os.stat(sock).st_mode) == 0o600
        time.sleep(0.3)
        st = ctl(root, "status")
        assert st.returncode == 0, st.stderr
        status = json.loads(st.stdout)
        assert status["state"] == "running" and status["mode"] == "passive" and status["tick"] > 0
        assert status["set_point_m"] == pytest.approx(99e-6) and 50e-6 < status["gap_m"] < 150e-6
        assert len(status["probes_m"]) == 4

        r = ctl(root, "set-point", "95e-6")
        assert r.returncode == 0 and "applied at t =" in r.stdout, r.stdout + r.stderr
        r = ctl(root, "reset")
        assert r.returncode == 1 and "refused" in r.stdout and "nothing is tripped" in r.stdout
        # The same socket straight from this process.
        assert request(sock, ["trip", "from", "the", "bench"])["ok"]
        assert request(sock, ["status"])["status"]["state"] == "tripped"
        r = request(sock, ["disarm"])
        assert not r["ok"] and "reset first" in r["error"]
        assert request(sock, ["reset"])["ok"]
        assert request(sock, ["mark", "after", "the", "reset"])["ok"]
        r = ctl(root, "stop")
        assert r.returncode == 0
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert not sock.exists()  # removed at the end of the session
    run = open_run(sock.parent)
    ops = [(e["kind"], e["detail"].get("source")) for e in run.events
           if e["kind"] in ("set_point", "trip", "reset", "mark", "stop", "refused") and "source" in e["detail"]]
    # Refusals in the caller's thread answer at once; nothing of them reaches the loop.
    assert ops == [("set_point", "socket"), ("trip", "socket"), ("reset", "socket"), ("mark", "socket"),
                   ("stop", "socket")]
    trip = next(e for e in run.events if e["kind"] == "trip")
    assert trip["detail"]["reason"] == "from the bench"
    states = [(e["detail"]["from"], e["detail"]["to"]) for e in run.events if e["kind"] == "state"]
    assert ("running", "tripped") in states and ("tripped", "running") in states and states[-1][1] == "stopped"


class StandInLoop:
    """Enough of a loop for a status answer."""

    state, mode, last_frame = "running", "active", None

    class safety:
        reason = ""


def test_a_bad_command_is_refused_before_looking_for_a_session(tmp_path, capsys):
    assert main(["ctl", "--root", str(tmp_path), "pump", "sideways"]) == 2
    assert "pump: 'sideways'; allowed: on, off" in capsys.readouterr().err
    assert main(["ctl", "--root", str(tmp_path), "gains", "1", "2"]) == 2
    assert "gains takes 3 arguments: gains KP KI KD" in capsys.readouterr().err


def test_ctl_without_run_says_which_sessions_are_running(tmp_path, capsys):
    root = tmp_path / "runs"
    assert main(["ctl", "--root", str(root), "status"]) == 2
    servers = []
    try:
        for name in ("20260101T000000.000Z_aaaaaa", "20260101T000001.000Z_bbbbbb"):
            (root / name).mkdir(parents=True)
            servers.append(ControlServer(StandInLoop(), root / name))
        (root / "20250101T000000.000Z_dead00").mkdir()
        (root / "20250101T000000.000Z_dead00" / "control.sock").touch()  # left by a killed session
        # In this process (the servers are threads here); test_ctl_drives_... crosses processes.
        capsys.readouterr()
        assert main(["ctl", "--root", str(root), "status"]) == 2
        err = capsys.readouterr().err
        assert "2 sessions are running" in err and "_aaaaaa" in err and "_bbbbbb" in err
        assert main(["ctl", "--root", str(root), "--run", "20260101T000001.000Z_bbbbbb", "status"]) == 0
        assert json.loads(capsys.readouterr().out)["run"] == "20260101T000001.000Z_bbbbbb"
    finally:
        for s in servers:
            s.close()
    assert not list(root.glob("*_aaaaaa/control.sock"))


def test_a_long_run_folder_path_still_gets_its_socket(tmp_path):
    deep = tmp_path / ("x" * 60) / ("y" * 60)
    deep.mkdir(parents=True)
    server = ControlServer(StandInLoop(), deep)
    try:
        assert len(str(server.path)) > 108
        assert request(server.path, ["status"])["status"]["state"] == "running"
        assert request(server.path, ["launch"]) == {"ok": False, "error": request(server.path, ["launch"])["error"]}
        assert "unknown command 'launch'" in request(server.path, ["launch"])["error"]
    finally:
        server.close()


def test_a_tcp_listener_only_with_its_token(tmp_path):
    server = ControlServer(StandInLoop(), tmp_path)
    try:
        assert server.tcp_address is None  # the Unix socket only
    finally:
        server.close()
    with pytest.raises(ValueError, match="needs a token"):
        ControlServer(StandInLoop(), tmp_path, listen="127.0.0.1:0")
    token = "t" * 43
    server = ControlServer(StandInLoop(), tmp_path, listen="127.0.0.1:0", token=token)
    try:
        host, port = server.tcp_address
        assert host == "127.0.0.1" and port > 0

        def ask(line: bytes, closed: bool = True):
            with socketlib.create_connection((host, port), timeout=5) as s:
                s.sendall(line)
                f = s.makefile("rb")
                reply = json.loads(f.readline())
                return reply, f.readline() if closed else None  # b"": the session closed the connection

        reply, after = ask(b'{"argv": ["status"]}\n')
        assert reply == {"ok": False, "error": "bad request: a TCP request carries the session's token"} and not after
        reply, after = ask(b'{"argv": ["status"], "token": "' + b"u" * 43 + b'"}\n')
        assert reply == {"ok": False, "error": "bad request: token refused"} and not after
        reply, _ = ask(json.dumps({"argv": ["status"], "token": token}).encode() + b"\n", closed=False)
        assert reply["ok"] and reply["status"]["state"] == "running"
        # The Unix socket needs none: its mode (0600) is the user's.
        assert request(server.path, ["status"])["ok"]
    finally:
        server.close()
