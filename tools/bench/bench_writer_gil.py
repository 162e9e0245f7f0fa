"""Benchmark of what the recorder's writer thread costs the real-clock loop.

The default session's loop (simulated rig, observer law) on the real clock at
``--rate-hz``, interleaved: its frames handed to a recording as a session does (the
writer thread converts, checksums and writes them, and keeps the run's statistics), and
handed to nothing. Both loops are the same; the difference is the writer's use of the GIL,
which the loop thread waits for at each deadline it finds the writer holding it.

    python tools/bench/bench_writer_gil.py [--seconds 20] [--repeats 3] [--rate-hz 5000]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from drivers.channels import ChannelMap  # noqa: E402
from rigctl.data.stats import RunStats  # noqa: E402
from rigctl.data.writer import create_run  # noqa: E402
from rigctl.rig_config import load_rig_config  # noqa: E402
from rigctl.session import build_loop, build_rig  # noqa: E402


def _missed(rate_hz: float, seconds: float, record: bool) -> float:
    """Missed deadlines of one run, % of its deadlines."""
    cfg, raw = load_rig_config(None, ['loop.clock="real"', f"loop.rate_hz={rate_hz}", f"loop.duration_s={seconds}"])
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, seed=1)
    try:
        stats = RunStats(rate_hz, cfg.loop.settle_s)  # what a session's writer also keeps
        with tempfile.TemporaryDirectory() as tmp, create_run(tmp, config=raw, on_batch=stats.add) as run:
            sink = run.publish_block if record else (lambda block: None)
            s = build_loop(cfg, rig, cm, None, None, publish_block=sink).run(seconds)
    finally:
        rig.close()
    return 100.0 * s["missed_ticks"] / max(1, s["ticks"] + s["missed_ticks"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="run length, s")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each kind")
    ap.add_argument("--rate-hz", type=float, default=5000.0, help="loop rate, Hz")
    a = ap.parse_args()
    runs: dict[str, list[float]] = {"recorded": [], "not recorded": []}
    print(f"real clock, {a.rate_hz:g} Hz, {a.seconds:g} s per run, interleaved; missed deadlines, %:")
    for _ in range(a.repeats):
        for name in runs:
            runs[name].append(_missed(a.rate_hz, a.seconds, name == "recorded"))
            print(f"  {name:<14s} {runs[name][-1]:6.2f}", flush=True)
    for name, v in runs.items():
        print(f"  median, {name:<14s} {statistics.median(v):6.2f}")


if __name__ == "__main__":
    main()
