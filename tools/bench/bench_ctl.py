"""Benchmark of the light client: how long ``rigctl ctl`` takes to start, and how soon a
running session answers it, alone and beside hostile clients.

1. Start-up: ``rigctl ctl --root EMPTY status`` (no session: it says so and exits 2) run
   ``--repeats`` times; the wall time of the whole process, median / p90 / max. Beside it
   ``python -c pass`` (the interpreter's own start) and, with ``--base DIR``, the same
   command of another checkout (``git archive <commit> | tar -x -C DIR``) on this venv.
2. Answers: a default session (``rigctl run``: real clock, 2 kHz, observer law) in a process
   of its own; from this process, each request on a connection of its own, the time from
   sending it to its answer: ``status`` (answered from the latest frame), ``mark`` (answered
   once the loop has applied it, its next tick), and the whole ``rigctl ctl status``
   process against the live session.
3. The E-stop beside hostile clients: five connections saying nothing, one sending a byte
   at a time, one 4 kB request of nested brackets and one of garbage, opened afresh for
   each ``trip`` (then ``reset``); the trip's answer time, median / max. Then what the
   session's server says it did (its last ``control`` event): requests, and the CPU time
   its thread held (all told, per request, and at most at once: what it can hold the
   loop's GIL).

    python tools/bench/bench_ctl.py [--repeats 20] [--base /tmp/base-c4e04ee]
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from rigctl.operator.client import MAX_REQUEST, request  # noqa: E402


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree)
    return env


def _rigctl(tree: Path, *args: str) -> list[str]:
    return [sys.executable, "-P", "-m", "rigctl.cli", *args]


def _wall(cmd: list[str], env: dict[str, str] | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=120)
    return time.perf_counter() - t0


def _figures(xs: list[float], scale: float = 1e3) -> str:
    xs = sorted(xs)
    p90 = xs[min(len(xs) - 1, int(0.9 * len(xs)))]
    return f"{statistics.median(xs) * scale:8.1f} {p90 * scale:8.1f} {xs[-1] * scale:8.1f}"


def startup(repeats: int, base: Path | None, empty: str) -> None:
    print(f"start-up, {repeats} runs: wall time of the process, ms      median      p90      max")
    rows = [("python -c pass", [sys.executable, "-c", "pass"], None),
            ("rigctl ctl (this build, the venv's rigctl)",
             [str(Path(sys.executable).parent / "rigctl"), "ctl", "--root", empty, "status"], None),
            ("rigctl ctl (this build, python -m rigctl.cli)", _rigctl(ROOT, "ctl", "--root", empty, "status"),
             _env(ROOT))]
    if base is not None:
        rows.append((f"rigctl ctl ({base.name})", _rigctl(base, "ctl", "--root", empty, "status"), _env(base)))
    for name, cmd, env in rows:
        _wall(cmd, env)  # the first run reads the files into the page cache
        print(f"  {name:<56s} {_figures([_wall(cmd, env) for _ in range(repeats)])}")


def _wait_for_socket(root: Path, proc: subprocess.Popen, timeout_s: float = 120.0) -> Path:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        socks = list(root.glob("*/control.sock"))
        if socks:
            return socks[0]
        if proc.poll() is not None:
            raise SystemExit(f"the session ended: {proc.communicate()}")
        time.sleep(0.05)
    raise SystemExit("no control socket appeared")


def _timed(sock: Path, words: list[str]) -> float:
    t0 = time.perf_counter()
    reply = request(sock, words)
    dt = time.perf_counter() - t0
    if not reply.get("ok"):
        raise SystemExit(f"{words}: {reply}")
    return dt


def _hostile(sock: Path) -> list[socket.socket]:
    out = []
    for _ in range(8):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(sock))
        out.append(s)
    out[5].sendall(b'{"argv": ["sta')
    out[6].sendall(b"[" * (MAX_REQUEST - 1) + b"\n")
    out[7].sendall(bytes(b for b in os.urandom(3000) if b not in b"\n[{") + b"\n")
    return out


def answers(repeats: int, empty: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "runs"
        proc = subprocess.Popen([str(Path(sys.executable).parent / "rigctl"), "run", "--duration", "600",
                                 "--quiet", "--out", str(root)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            sock = _wait_for_socket(root, proc)
            time.sleep(1.0)
            rows = {"status": [], "mark (applied at the next tick)": [], "rigctl ctl status (whole process)": [],
                    "trip beside 8 hostile clients": []}
            ctl = [str(Path(sys.executable).parent / "rigctl"), "ctl", "--root", str(root), "status"]
            for i in range(repeats):
                rows["status"].append(_timed(sock, ["status"]))
                rows["mark (applied at the next tick)"].append(_timed(sock, ["mark", f"bench {i}"]))
                rows["rigctl ctl status (whole process)"].append(_wall(ctl))
                clients = _hostile(sock)
                rows["trip beside 8 hostile clients"].append(_timed(sock, ["trip", "bench"]))
                for c in clients:
                    c.close()
                _timed(sock, ["reset"])
                time.sleep(0.2)
            print(f"answers from a default session (real clock, 2 kHz), {repeats} each, ms   median      p90      max")
            for name, xs in rows.items():
                print(f"  {name:<56s} {_figures(xs)}")
            _timed(sock, ["stop"])
            proc.wait(timeout=60)
            for line in (sock.parent / "events.jsonl").read_text().splitlines():
                e = json.loads(line)
                if e["kind"] == "control" and e["detail"].get("what") == "served":
                    d = e["detail"]
                    print(f"  the server's thread: {d['requests']} requests ({d['bad_requests']} bad), "
                          f"{d['clients']} connections, busy {d['busy_s'] * 1e3:.1f} ms in all "
                          f"({d['busy_s'] / max(1, d['requests']) * 1e6:.0f} us a request), at most "
                          f"{d['busy_max_s'] * 1e6:.0f} us at once")
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--base", type=Path, help="another checkout to time the start-up of, for comparison")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as empty:
        startup(args.repeats, args.base, empty)
        answers(args.repeats, empty)


if __name__ == "__main__":
    main()
