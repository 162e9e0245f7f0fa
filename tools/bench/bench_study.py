"""Wall and CPU time of the full paper study once its film tables are cached.

    .venv/bin/python tools/bench/bench_study.py                 # one run, 2 worker processes
    .venv/bin/python tools/bench/bench_study.py --repeats 3     # medians of 3
    .venv/bin/python tools/bench/bench_study.py --quick         # the --quick study

Each repeat runs ``rigctl study paper --out DIR --executor local:N`` in a fresh output
folder (a fresh interpreter, as a user runs it), then the same command again on that
folder, where every case resumes: that second run is the study's own work around the
cases (imports, planning, reading the recordings back, figures, report). A first run
builds any film table missing from the cache (``$RIGCTL_CACHE_DIR``, as the study
itself), outside the figures. CPU time is that of the study's process and its worker
processes (``RUSAGE_CHILDREN``); wall time above CPU time / workers is waiting, or others'
work on a shared machine, so the load average is printed too.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RIGCTL = Path(sys.executable).with_name("rigctl")


def run_study(out: Path, workers: int, quick: bool) -> tuple[float, float, dict]:
    """(wall s, CPU s of the process tree, results.json) of one study run into ``out``."""
    cmd = [str(RIGCTL), "study", "paper", "--out", str(out), "--executor", f"local:{workers}"]
    if quick:
        cmd.append("--quick")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, json.loads((out / "results.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2, help="worker processes (--executor local:N)")
    ap.add_argument("--quick", action="store_true", help="the --quick study")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-study-") as tmp:
        warm = Path(tmp) / "warm-up"
        w, c, _ = run_study(warm, args.workers, args.quick)  # builds missing tables, loads kernels once
        print(f"warm-up run (builds any missing film table): {w:.1f} s wall, {c:.1f} s CPU")
        full, resumed = [], []
        for k in range(args.repeats):
            out = Path(tmp) / f"run{k}"
            full.append(run_study(out, args.workers, args.quick))
            resumed.append(run_study(out, args.workers, args.quick))
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
        print(f"paper study{' --quick' if args.quick else ''}, tables cached, --executor local:{args.workers}, "
              f"{args.repeats} repeat(s), medians; load average now {load} on {os.cpu_count()} CPUs")
        for name, rows in (("whole study", full), ("again, every case resumed", resumed)):
            wall = statistics.median(r[0] for r in rows)
            cpu = statistics.median(r[1] for r in rows)
            sweep = statistics.median(r[2]["sweep_s"] for r in rows)
            print(f"  {name:26s} wall {wall:6.1f} s (runs {', '.join(f'{r[0]:.1f}' for r in rows)}), "
                  f"CPU {cpu:6.1f} s; the sweep (planning and cases) {sweep:5.1f} s of it")


if __name__ == "__main__":
    main()
