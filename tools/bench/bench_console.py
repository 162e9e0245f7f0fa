"""Benchmark of what the operator's channel costs the loop: the console and the control
socket's clients beside the default session.

The default session (``rigctl run``: simulated rig, real clock, 2 kHz, observer law, 5 s)
``--sessions`` times under each condition:

- ``alone``: no console, no client (``--quiet``);
- ``ctl status``: ``rigctl ctl status`` again 0.25 s after each answer, from processes of
  its own (the answer time is the whole process's);
- ``console``: ``rigctl run`` on a pseudo-terminal (130 x 40), its console drawn and read;
- ``console + ctl status``: both;
- ``hostile + status``: five connections saying nothing, one sending a byte at a time, a
  4 kB request of nested brackets and one of garbage every 0.25 s, and a ``status``
  request from this process every 0.25 s (answer time: sending to answer).

Printed per condition: sessions held (the summary's verdict), gap p-p (median, max),
missed deadlines (% median, max), lateness p99 (median, us) and the answers' times
(median, max, ms). ``--base DIR`` runs the same conditions with another checkout
(``git archive <commit> | tar -x -C DIR``) on this venv, interleaved with this build's.

``--keep DIR`` keeps the run folders there (one per session: its events say what happened).

    python tools/bench/bench_console.py [--sessions 3] [--base /tmp/base-c4e04ee] [--only console] [--set K=V] [--keep DIR]
"""
from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import pty
import select
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import termios
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CONDITIONS = ("alone", "ctl status", "console", "console + ctl status", "hostile + status")


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree)
    env["TERM"] = "xterm-256color"
    return env


def _rigctl(*args: str) -> list[str]:
    return [sys.executable, "-P", "-m", "rigctl.cli", *args]


def _on_a_terminal(cmd: list[str], env: dict[str, str]) -> tuple[int, threading.Thread]:
    """Start ``cmd`` on a pseudo-terminal whose output a thread reads (as a terminal would)."""
    pid, fd = pty.fork()
    if pid == 0:
        os.execve(cmd[0], cmd, env)
    fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 130, 0, 0))

    def drain() -> None:
        while True:
            r, _, _ = select.select([fd], [], [], 0.5)
            if r:
                try:
                    if not os.read(fd, 65536):
                        break
                except OSError:
                    break
        os.close(fd)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    return pid, reader


def _socket(root: Path, alive, timeout_s: float = 120.0) -> Path | None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s and alive():
        socks = list(root.glob("*/control.sock"))
        if socks:
            return socks[0]
        time.sleep(0.02)
    return None


def _ctl_status(tree: Path, root: Path, stop: threading.Event, times: list[float]) -> None:
    cmd = _rigctl("ctl", "--root", str(root), "status")
    while not stop.is_set():
        t0 = time.perf_counter()
        r = subprocess.run(cmd, env=_env(tree), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60)
        if r.returncode == 0 and not stop.is_set():
            times.append(time.perf_counter() - t0)
        stop.wait(0.25)


def _request(sock: Path, line: bytes, timeout_s: float = 15.0) -> bytes:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(sock))
        s.sendall(line)
        return s.makefile("rb").readline()


def _hostile(sock: Path, stop: threading.Event, times: list[float]) -> None:
    clients = []
    try:
        for _ in range(6):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(str(sock))
            clients.append(s)
        slow = b'{"argv": ["status"]}\n'
        i = 0
        while not stop.is_set():
            for c in list(clients):
                if c is clients[5]:
                    try:
                        c.send(slow[i % len(slow):i % len(slow) + 1])
                    except OSError:
                        clients[5] = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                        clients[5].connect(str(sock))
            i += 1
            for junk in (b"[" * 4095 + b"\n", bytes(b for b in os.urandom(3000) if b not in b"\n[{") + b"\n"):
                threading.Thread(target=_request, args=(sock, junk, 5.0), daemon=True).start()
            t0 = time.perf_counter()
            try:
                if b'"ok": true' in _request(sock, b'{"argv": ["status"]}\n'):
                    times.append(time.perf_counter() - t0)
            except OSError:
                pass
            stop.wait(0.25)
    except OSError:
        pass
    finally:
        for c in clients:
            c.close()


def one_session(tree: Path, condition: str, out: Path, sets: list[str]) -> dict:
    """One default session under ``condition``; its summary, the answers' times and what the
    control socket's server says it served (this build's)."""
    env = _env(tree)
    root = out / "runs"
    console = condition.startswith("console")
    cmd = _rigctl("run", "--out", str(root), *([] if console else ["--quiet"]), *(a for s in sets for a in ("--set", s)))
    times: list[float] = []
    stop = threading.Event()
    if console:
        pid, reader = _on_a_terminal(cmd, env)
        state = {"status": None}

        def alive() -> bool:
            if state["status"] is None:
                p, st = os.waitpid(pid, os.WNOHANG)
                if p:
                    state["status"] = st
            return state["status"] is None

        def wait() -> None:
            while alive():
                time.sleep(0.05)
            reader.join(timeout=10)
    else:
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

        def alive() -> bool:
            return proc.poll() is None

        def wait() -> None:
            proc.wait(timeout=300)
    client = None
    if condition != "alone" and condition != "console":
        sock = _socket(root, alive)
        if sock is not None:
            target = _hostile if condition.startswith("hostile") else _ctl_status
            args = (sock, stop, times) if condition.startswith("hostile") else (tree, root, stop, times)
            client = threading.Thread(target=target, args=args, daemon=True)
            client.start()
    wait()
    stop.set()
    if client is not None:
        client.join(timeout=60)
    summaries = list(root.glob("*/summary.json"))
    summary = json.loads(summaries[0].read_text()) if summaries else {}
    served = {}
    for events in root.glob("*/events.jsonl"):
        for line in events.read_text().splitlines():
            e = json.loads(line)
            if e["kind"] == "control" and e["detail"].get("what") == "served":
                served = e["detail"]
    return {"summary": summary, "times": times, "served": served}


def _med(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def report(label: str, results: list[dict]) -> None:
    ss = [r["summary"] for r in results if r["summary"]]
    held = sum(1 for s in ss if s.get("gap_held"))
    pp = [s["gap_peak_to_peak_m"] * 1e6 for s in ss if s.get("gap_peak_to_peak_m") is not None]
    missed = [100 * s.get("missed_ticks_fraction", float("nan")) for s in ss]
    p99 = [s["lateness_p99_s"] * 1e6 for s in ss if s.get("lateness_p99_s") is not None]
    times = [t * 1e3 for r in results for t in r["times"]]
    ended = ",".join(sorted({s.get("ended", "?") for s in ss}))
    served = [r["served"] for r in results if r["served"]]
    busy = (f"  server: {max(x['requests'] for x in served)} requests, its thread busy {_med([x['busy_s'] * 1e3 for x in served]):.1f} ms"
            f" in all, at most {max(x['busy_max_s'] for x in served) * 1e6:.0f} us at once" if served else "")
    print(f"  {label:<34s} {held}/{len(results)} held ({ended})  p-p {_med(pp):6.1f} / {max(pp, default=float('nan')):6.1f} um"
          f"  missed {_med(missed):5.2f} / {max(missed, default=float('nan')):5.2f} %  p99 {_med(p99):7.0f} us"
          + (f"  answers {_med(times):7.1f} / {max(times):7.1f} ms ({len(times)})" if times else "") + busy, flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sessions", type=int, default=3)
    p.add_argument("--base", type=Path, help="another checkout, run interleaved with this build")
    p.add_argument("--only", action="append", choices=CONDITIONS, help="these conditions only (repeatable)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="a configuration override for every session, e.g. loop.cpu_affinity=[1]")
    p.add_argument("--keep", type=Path, metavar="DIR", help="keep the run folders in DIR (default: a temporary folder)")
    args = p.parse_args()
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
        if any(args.keep.iterdir()):  # a session's figures are read from the run folder it made
            p.error(f"--keep {args.keep}: not empty; allowed: a new or empty folder")
    trees = [("this build", ROOT)] + ([(args.base.name, args.base)] if args.base else [])
    print(f"default session (real clock, 2 kHz, 5 s), {args.sessions} per condition; "
          "held, p-p median / max, missed median / max, lateness p99 median, answers median / max")
    with contextlib.ExitStack() as stack:
        tmp = args.keep or stack.enter_context(tempfile.TemporaryDirectory())
        for name, tree in trees:  # kernels compiled and the film table built before anything is timed
            subprocess.run(_rigctl("run", "--clock", "virtual", "--duration", "0.2", "--quiet", "--out",
                                   str(Path(tmp) / f"warm-{name}".replace(" ", "_"))), env=_env(tree),
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600)
        for condition in args.only or CONDITIONS:
            print(condition, flush=True)
            results: dict[str, list[dict]] = {name: [] for name, _ in trees}
            for i in range(args.sessions):
                for name, tree in trees:
                    if condition.startswith("hostile") and name != "this build":
                        continue  # the old server took one client at a time: seconds per request
                    out = Path(tmp) / f"{condition}-{name}-{i}".replace(" ", "_")
                    results[name].append(one_session(tree, condition, out, args.sets))
            for name, _ in trees:
                if results[name]:
                    report(name, results[name])


if __name__ == "__main__":
    main()
