"""Benchmark: the default session on a busy host, with and without real-time scheduling.

Runs the default session (`rigctl run`: the simulated rig, the observer law, the real clock at
2 kHz, 5 s) N times under each condition, and prints, per condition and scheduling, the
sessions held (the summary's gap verdict: mean within 5 um of the set point and the estimated
gap's p-p within 20 um after `loop.settle_s`, and the session completed), the deadlines missed
and the true gap's peak-to-peak after `loop.settle_s`:

* ``idle``: nothing beside it;
* ``hog1``, ``hog2``: one or two CPU-bound processes beside it (``python -c 'while True: pass'``;
  two: every core of a 2-core machine busy);
* ``console``: the session on a terminal (a pseudo-terminal: the live console runs) with
  ``rigctl ctl status`` every 0.25 s from another process, timing each answer (wall time of the
  command, start-up included: what the operator waits);
* ``stall``: the session process stopped 5 ms (SIGSTOP, SIGCONT) every 0.5 s.

Scheduling: ``rt`` is the default (``loop.realtime = "auto"``: SCHED_FIFO on a CPU of its own
where the machine permits it), ``off`` is ``loop.realtime = "off"`` (the loop an ordinary
thread, as where real-time scheduling is not permitted). Figures only, no assertions. Run it
alone (nothing else running on the machine): it measures the machine.

    python tools/bench/bench_busy.py [--sessions 10] [--conditions idle,hog1,hog2,console,stall]
                                     [--scheduling rt,off] [--duration 5] [--set KEY=VALUE ...]
"""
from __future__ import annotations

import argparse
import contextlib
import fcntl
import glob
import json
import os
import pty
import signal
import statistics
import struct
import subprocess
import sys
import tempfile
import termios
import threading
import time
from pathlib import Path
from typing import Iterator

ROOT = Path(__file__).resolve().parents[2]
RIGCTL = [sys.executable, "-m", "rigctl.cli"]
CONDITIONS = ("idle", "hog1", "hog2", "console", "stall")
SCHEDULING = {"rt": [], "off": ["--set", 'loop.realtime="off"']}


@contextlib.contextmanager
def hogs(n: int) -> Iterator[None]:
    """``n`` CPU-bound processes for the block's length."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def _loop_started(out: Path, proc: subprocess.Popen, timeout_s: float = 120.0) -> bool:
    """Wait until the session's loop runs (its events log the loop's start, which names its
    period: the run folder's own start comes first), or it ended."""
    give_up = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < give_up:
        for ev in glob.glob(str(out / "*" / "events.jsonl")):
            with contextlib.suppress(OSError):
                if any('"start"' in line and '"period_s"' in line for line in Path(ev).read_text().splitlines()):
                    return True
        time.sleep(0.02)
    return False


def _stop_every(proc: subprocess.Popen, stall_s: float, every_s: float, stops: list[float]) -> None:
    """SIGSTOP the session for ``stall_s`` every ``every_s`` until it ends (timed by a spin)."""
    with contextlib.suppress(OSError):  # precise stops where the machine permits it
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    nxt = time.monotonic()
    while proc.poll() is None:
        nxt += every_s
        while time.monotonic() < nxt:
            time.sleep(0.001)
        t0 = time.perf_counter()
        try:
            os.kill(proc.pid, signal.SIGSTOP)
        except ProcessLookupError:  # it ended meanwhile
            return
        while time.perf_counter() - t0 < stall_s:
            pass
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGCONT)
        stops.append(time.perf_counter() - t0)


def _poll_status(root: Path, proc: subprocess.Popen, every_s: float, answers: list[float]) -> None:
    """``rigctl ctl status`` every ``every_s`` while the session runs; each one's wall time."""
    while proc.poll() is None:
        t0 = time.perf_counter()
        r = subprocess.run([*RIGCTL, "ctl", "--root", str(root), "status"], cwd=ROOT, capture_output=True,
                           timeout=30)
        if r.returncode == 0:
            answers.append(time.perf_counter() - t0)
        time.sleep(max(0.0, every_s - (time.perf_counter() - t0)))


def _terminal() -> tuple[int, int]:
    """A pseudo-terminal of 130 x 40 for the console: (master, slave)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 130, 0, 0))
    return master, slave


def _drain(fd: int) -> None:
    """Read and drop what the console draws (else it would block on a full terminal)."""
    with contextlib.suppress(OSError):
        while os.read(fd, 65536):
            pass


def session(condition: str, sched: str, duration_s: float, sets: list[str]) -> dict:
    """One default session under ``condition`` and ``sched``: its summary and the condition's figures."""
    with tempfile.TemporaryDirectory(prefix="bench-busy-") as tmp:
        out = Path(tmp)
        cmd = [*RIGCTL, "run", "--duration", str(duration_s), "--out", str(out), *SCHEDULING[sched],
               *(a for s in sets for a in ("--set", s))]
        extra: dict = {}
        n_hogs = {"hog1": 1, "hog2": 2}.get(condition, 0)
        with hogs(n_hogs):
            if condition == "console":
                master, slave = _terminal()
                env = {**os.environ, "TERM": "xterm-256color", "COLUMNS": "130", "LINES": "40"}
                proc = subprocess.Popen(cmd, cwd=ROOT, stdin=slave, stdout=slave, stderr=subprocess.DEVNULL,
                                        env=env, start_new_session=True)
                os.close(slave)
                threading.Thread(target=_drain, args=(master,), daemon=True).start()
            else:
                cmd.append("--quiet")
                proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            helper = None
            if condition in ("stall", "console") and _loop_started(out, proc):
                if condition == "stall":
                    extra["stops"] = []
                    helper = threading.Thread(target=_stop_every, args=(proc, 0.005, 0.5, extra["stops"]))
                else:
                    extra["answers"] = []
                    helper = threading.Thread(target=_poll_status, args=(out, proc, 0.25, extra["answers"]))
                helper.start()
            try:
                proc.wait(timeout=duration_s + 180)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            if helper is not None:
                helper.join()
            if condition == "console":
                os.close(master)
        found = glob.glob(str(out / "*" / "summary.json"))
        summary = json.loads(Path(found[0]).read_text()) if found else {"ended": f"no summary (exit {proc.returncode})"}
    return {"summary": summary, **extra}


def _missed_pct(s: dict) -> float:
    """Deadlines the loop missed while it ran, % (the loop's own count: not the slots between
    its last tick and the session's end frame, which a console closing can lengthen)."""
    ticks, missed = s.get("loop_ticks"), s.get("loop_missed_ticks")
    if ticks is None or missed is None:
        return 100.0 * (s.get("missed_ticks_fraction") or 0.0)
    return 100.0 * missed / max(1, ticks + missed)


def figures(runs: list[dict]) -> str:
    held = sum(1 for r in runs if r["summary"].get("gap_held") and r["summary"].get("ended") == "completed")
    missed = [_missed_pct(r["summary"]) for r in runs]
    pp = [1e6 * r["summary"]["true_gap_peak_to_peak_m"] for r in runs
          if r["summary"].get("true_gap_peak_to_peak_m") is not None]
    ends = sorted({r["summary"].get("ended") or "?" for r in runs} - {"completed"})
    trips = sorted({r["summary"].get("trip_cause") for r in runs if r["summary"].get("trip_cause")})
    row = (f"held {held:2d}/{len(runs):<2d}  missed median {statistics.median(missed):5.2f} % max {max(missed):5.2f} %  "
           f"true p-p median {statistics.median(pp) if pp else float('nan'):6.1f} um max "
           f"{max(pp) if pp else float('nan'):6.1f} um")
    answers = [a for r in runs for a in r.get("answers", [])]
    if answers:
        row += f"  status answers {len(answers)}: median {statistics.median(answers):.2f} s max {max(answers):.2f} s"
    stops = [s for r in runs for s in r.get("stops", [])]
    if stops:
        row += f"  ({len(stops)} stops of {1e3 * statistics.mean(stops):.2f} ms)"
    if ends or trips:
        row += f"  [{', '.join(ends)}{'; ' if ends and trips else ''}{', '.join(trips)}]"
    for r in runs:  # each trip: when, and what it says
        if r["summary"].get("trip_reason"):
            row += f"\n      tripped at {r['summary'].get('trip_t_s') or float('nan'):.3f} s: {r['summary']['trip_reason']}"
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sessions", type=int, default=10, help="sessions per condition and scheduling")
    ap.add_argument("--conditions", default=",".join(CONDITIONS), help=f"comma-separated, of {', '.join(CONDITIONS)}")
    ap.add_argument("--scheduling", default="rt,off", help="comma-separated, of rt, off")
    ap.add_argument("--duration", type=float, default=5.0, help="session length, s")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="a configuration override for every session")
    a = ap.parse_args()
    conditions = [c for c in a.conditions.split(",") if c]
    scheds = [s for s in a.scheduling.split(",") if s]
    for c in conditions:
        if c not in CONDITIONS:
            ap.error(f"--conditions {c!r}; allowed: {', '.join(CONDITIONS)}")
    for s in scheds:
        if s not in SCHEDULING:
            ap.error(f"--scheduling {s!r}; allowed: {', '.join(SCHEDULING)}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"busy-host bench: {a.sessions} default sessions of {a.duration:g} s per line, {os.cpu_count()} CPUs, "
          f"load average {load:.2f} at the start", flush=True)
    for c in conditions:
        for s in scheds:
            runs = []
            for _ in range(a.sessions):
                runs.append(session(c, s, a.duration, a.sets))
            print(f"  {c:8s} {s:3s}  {figures(runs)}", flush=True)
    if hasattr(os, "getloadavg"):
        print(f"  (load average {os.getloadavg()[0]:.2f} at the end)")


if __name__ == "__main__":
    main()
