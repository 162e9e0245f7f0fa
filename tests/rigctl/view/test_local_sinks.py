"""The live view listens on the loopback address unless told; a bind that fails is an error."""
from __future__ import annotations

import json
import os
import signal
import socket
import sys
from pathlib import Path

import pytest

import rigctl.view.sinks as sinks
from rigctl.cli import main
from rigctl.studies.sweep import QUICK_SETS
from rigctl.view.bind import listeners
from rigctl.view.sinks import LiveViewError, open_stream

from scratch_fs import tmpfs

pytestmark = pytest.mark.skipif(listeners(1) is None, reason="reads the listening sockets from /proc/net/tcp (Linux)")

FAST = [a for s in QUICK_SETS for a in ("--set", s)]

# A stand-in for the rerun viewer binary: it records its arguments and listens where
# --bind and --port tell it, as the viewer does.
STUB = """#!{python}
import json, os, socket, sys, time
args = sys.argv[1:]
port = next(int(a.split("=", 1)[1]) for a in args if a.startswith("--port="))
host = args[args.index("--bind") + 1] if "--bind" in args else "0.0.0.0"
s = socket.socket()
s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind((host, port))
s.listen()
with open({out!r}, "w") as f:
    json.dump({{"args": args, "pid": os.getpid()}}, f)
time.sleep(20)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _close(rec) -> None:
    if rec is not None:
        rec.disconnect()


def test_serve_listens_on_the_loopback_address_only() -> None:
    port = _free_port()
    rec, described, _ = open_stream([f"serve:{port}"])
    try:
        assert listeners(port) == ["127.0.0.1"]
        assert described[0].startswith(f"serving on rerun+http://127.0.0.1:{port}/proxy")
    finally:
        _close(rec)


def test_serve_to_the_network_only_when_asked_and_says_so() -> None:
    port = _free_port()
    rec, described, _ = open_stream([f"serve:0.0.0.0:{port}"])
    try:
        assert listeners(port) == ["0.0.0.0"]
        assert "open to the network without authentication" in described[0]
    finally:
        _close(rec)


@pytest.mark.parametrize("where, why", [("taken", "the port is in use"),
                                        ("203.0.113.9:{port}", "not one of this machine's"),
                                        ("viewer.example:{port}", "is not an IP address")])
def test_a_bind_that_cannot_work_is_an_error_not_serving_on(where, why) -> None:
    held = socket.socket()
    held.bind(("0.0.0.0", 0))
    held.listen()
    port = held.getsockname()[1]
    try:
        spec = f"serve:{port}" if where == "taken" else "serve:" + where.format(port=port)
        with pytest.raises(LiveViewError, match=why):
            open_stream([spec])
    finally:
        held.close()


def test_run_with_a_taken_port_exits_2_in_one_line_and_records_nothing(tmp_path, capsys) -> None:
    held = socket.socket()
    held.bind(("127.0.0.1", 0))
    held.listen()
    try:
        rc = main(["run", "--clock", "virtual", "--duration", "0.01", "--out", str(tmp_path / "runs"), "--quiet",
                   "--viewer", "serve", str(held.getsockname()[1]), *FAST])
    finally:
        held.close()
    io = capsys.readouterr()
    assert rc == 2
    assert io.err.count("\n") == 1 and "the port is in use" in io.err and "serving on" not in io.err + io.out
    assert not (tmp_path / "runs").exists()


@pytest.fixture
def stub_viewer(tmp_path, monkeypatch):
    out = tmp_path / "viewer.json"
    exe = tmp_path / "rerun"
    exe.write_text(STUB.format(python=sys.executable, out=str(out)))
    exe.chmod(0o755)
    monkeypatch.setattr(sinks, "has_display", lambda: True)
    monkeypatch.setattr(sinks, "rerun_executable", lambda: str(exe))
    yield out
    if out.exists():
        try:
            os.kill(json.loads(out.read_text())["pid"], signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_the_spawned_viewer_is_told_to_listen_locally(stub_viewer) -> None:
    port = _free_port()
    rec, described, _ = open_stream(["spawn"], spawn_port=port)
    started = json.loads(stub_viewer.read_text())
    assert ["--bind", "127.0.0.1"] == started["args"][-2:]
    assert listeners(port) == ["127.0.0.1"]
    assert described == [f"spawned viewer on 127.0.0.1:{port}"]
    # The stand-in speaks no gRPC: stop it first, so the stream's close does not wait on it.
    os.kill(started["pid"], signal.SIGKILL)
    _close(rec)


def test_spawn_does_not_reuse_a_viewer_open_to_the_network(stub_viewer) -> None:
    held = socket.socket()
    held.bind(("0.0.0.0", 0))
    held.listen()
    try:
        with pytest.raises(LiveViewError, match="open to the network"):
            open_stream(["spawn"], spawn_port=held.getsockname()[1])
        assert not stub_viewer.exists()                   # nothing was started
    finally:
        held.close()


@pytest.mark.parametrize("target", ["folder", "device", "read-only"])
def test_rrd_onto_a_folder_a_device_or_a_read_only_place_is_one_line(tmp_path, capsys, target) -> None:
    if target == "folder":
        rrd = tmp_path
    elif target == "device":
        rrd = Path(os.devnull)
    else:
        ro = tmp_path / "ro"
        ctx = tmpfs(ro, read_only=True)
        ctx.__enter__()
        rrd = ro / "live.rrd"
    try:
        rc = main(["run", "--clock", "virtual", "--duration", "0.01", "--out", str(tmp_path / "runs"), "--quiet",
                   "--rrd", str(rrd), *FAST])
    finally:
        if target == "read-only":
            ctx.__exit__(None, None, None)
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and f"--rrd {rrd}" in err
    assert not (tmp_path / "runs").exists()
