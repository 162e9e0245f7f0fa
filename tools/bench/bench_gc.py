"""Benchmark of the garbage collector's pause in a session process, and what freezing the
heap for a real-clock run (rigctl/control/heap.py) does to the loop.

1. The heap of a process that has run a session (everything ``rigctl run`` imports, a
   1 s virtual session): tracked objects, and the time of a full collection (median of
   5) as it is and after ``gc.freeze()``.
2. Real clock at ``--rate-hz``: a recorded rigctl session of ``--seconds``, with the heap
   frozen (what the loop does) and, interleaved, without (the freeze replaced by nothing);
   per run the missed deadlines, the max lateness and the full collections that ran.

    python tools/bench/bench_gc.py [--seconds 10] [--repeats 3] [--rate-hz 5000]
"""
from __future__ import annotations

import argparse
import gc
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import rigctl.cli  # noqa: E402,F401  (what `rigctl run` imports)
import rigctl.control.loop as loop_module  # noqa: E402
from rigctl.config.rig import load_rig_config  # noqa: E402
from rigctl.session.run import run_session  # noqa: E402


def _session(tmp: str, overrides: list[str]) -> dict:
    cfg, raw = load_rig_config(None, [f'recording.root="{tmp}"', *overrides])
    return run_session(cfg, raw, seed=1, progress=False).summary


def _full_collect_ms(n: int = 5) -> float:
    times = []
    for _ in range(n):
        t = time.perf_counter()
        gc.collect()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def heap() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        _session(tmp, ['loop.clock="virtual"', "loop.duration_s=1"])
    print(f"session process: {len(gc.get_objects()):,} tracked objects")
    print(f"  full collection: {_full_collect_ms():.2f} ms (median of 5), holding the GIL")
    gc.freeze()
    print(f"  after gc.freeze(): {_full_collect_ms():.4f} ms")
    gc.unfreeze()


def real(seconds: float, repeats: int, rate: float) -> None:
    frozen_heap = loop_module.freeze_heap
    full = []
    gc.callbacks.append(lambda phase, info: full.append(1) if phase == "stop" and info["generation"] == 2 else None)
    print(f"real clock, {rate:g} Hz, {seconds:g} s per run, interleaved:")
    print(f"  {'heap':<12s} {'missed':>8s} {'max lateness, us':>18s} {'full collections':>18s}")
    for _ in range(repeats):
        for name, freeze in (("frozen", frozen_heap), ("not frozen", lambda: 0)):
            loop_module.freeze_heap = freeze
            full.clear()
            with tempfile.TemporaryDirectory() as tmp:
                s = _session(tmp, ['loop.clock="real"', f"loop.duration_s={seconds}", f"loop.rate_hz={rate}"])
            print(f"  {name:<12s} {s['missed_ticks']:>8d} {s['lateness_max_s'] * 1e6:>18.1f} {len(full):>18d}")
    loop_module.freeze_heap = frozen_heap


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="real-clock run length, s")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each kind")
    ap.add_argument("--rate-hz", type=float, default=5000.0, help="loop rate, Hz")
    ap.add_argument("--skip-real", action="store_true", help="only the heap's figures")
    a = ap.parse_args()
    heap()
    if not a.skip_real:
        real(a.seconds, a.repeats, a.rate_hz)


if __name__ == "__main__":
    main()
