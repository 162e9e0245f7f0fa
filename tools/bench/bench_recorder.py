"""Recorder throughput: sustained frames/s taken without a dropped frame.

First produces frames as fast as one thread can publish them for --duration seconds
into a real run folder (the writer's ceiling), then climbs a ladder of paced rates until
one drops a frame. For each run it closes the run folder and prints: frames
produced, written, dropped, the producer's frames/s, the writer's sustained frames/s
(written / wall time up to close), the cost of one ``publish()`` call (p50/p99/p99.9/max,
microseconds; timing every call adds ~0.1 us) and the writer's batch and fsync counts.

    .venv/bin/python tools/bench/bench_recorder.py [--duration 3] [--rates 25000,50000,...]

Target (issue 3): at least 50 000 frames/s with no dropped frame. No assertions.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rigctl.control.frame import DTYPE, FIELD_NAMES
from rigctl.data.runs import open_run
from rigctl.data.run_folder import create_run


def _template() -> list:
    return [0.0 if DTYPE[n].kind == "f" else 0 for n in FIELD_NAMES]


def run_bench(duration_s: float, rate_hz: float, fsync_interval_s: float | None,
              batch_interval_s: float, root: Path) -> dict:
    """Run one benchmark; return its figures (rates in frames/s, costs in us)."""
    tmpl = _template()
    i_t, i_tick = FIELD_NAMES.index("t_s"), FIELD_NAMES.index("tick")
    costs = np.empty(int(max(rate_hz, 2_000_000) * duration_s) + 1, dtype=np.int64)
    perf = time.perf_counter_ns
    run = create_run(root, name="bench", config={"bench": {"duration_s": duration_s}},
                     batch_interval_s=batch_interval_s, fsync_interval_s=fsync_interval_s)
    publish = run.publish
    n = 0
    t0 = time.perf_counter()
    end = t0 + duration_s
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    while True:
        now = time.perf_counter()
        if now >= end or n >= len(costs):
            break
        if period:
            # Paced like the loop: publish the frames that are due, then sleep (which
            # releases the GIL to the writer) until the next 1 ms slot.
            due = int((now - t0) * rate_hz) + 1
            if n >= due:
                time.sleep(max(0.0, min(1e-3, t0 + n * period - now)))
                continue
        tmpl[i_t] = now - t0
        tmpl[i_tick] = n
        f = tuple(tmpl)
        a = perf()
        publish(f)
        costs[n] = perf() - a
        n += 1
    produce_s = time.perf_counter() - t0
    summary = run.close()
    total_s = time.perf_counter() - t0
    rec = open_run(run.path)
    ticks = rec.table.column("tick").to_numpy()
    c = costs[:n] / 1000.0
    return {
        "produced": n,
        "written": summary["frames"],
        "dropped": summary["dropped_frames"],
        "contiguous": bool(len(ticks) == n and (ticks == np.arange(n)).all()),
        "produce_fps": n / produce_s,
        "written_fps": summary["frames"] / total_s,   # includes the final drain
        "close_s": total_s - produce_s,
        "batches": summary["batches"],
        "publish_us": {q: float(np.percentile(c, q)) for q in (50, 99, 99.9)} | {"max": float(c.max())},
        "bytes_per_frame": (run.path / "recording.arrow").stat().st_size / max(summary["frames"], 1),
    }


def _print(label: str, r: dict) -> None:
    p = r["publish_us"]
    print(f"  {label:>9}  produced {r['produced']:>9d} ({r['produce_fps']:>9,.0f}/s)  "
          f"written {r['written']:>9d} ({r['written_fps']:>9,.0f}/s)  "
          f"dropped {r['dropped']:>8d}  contiguous {'yes' if r['contiguous'] else 'no ':3}  "
          f"publish p50 {p[50]:.2f} p99 {p[99]:.2f} p99.9 {p[99.9]:.2f} max {p['max']:.0f} us")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3.0,
                    help="seconds of producing per run")
    ap.add_argument("--rates", type=str, default="25000,50000,100000,150000,200000,300000",
                    help="paced rates to climb, frames/s, until one drops a frame")
    ap.add_argument("--fsync", type=float, default=0.0,
                    help="fsync interval, s (0: every batch; <0: never)")
    ap.add_argument("--batch", type=float, default=0.05, help="batch interval, s")
    ap.add_argument("--out", type=Path, default=None,
                    help="root for the run folders (default: a temp dir, removed)")
    a = ap.parse_args(argv)
    fsync = None if a.fsync < 0 else a.fsync
    root = a.out or Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    print(f"recorder bench: {a.duration:g} s per run, batch {a.batch * 1e3:g} ms, fsync "
          f"{'never' if fsync is None else ('every batch' if fsync == 0 else f'{fsync:g} s')}, "
          f"python {sys.version.split()[0]}, root {root}")
    best = 0.0
    try:
        flood = run_bench(a.duration, 0.0, fsync, a.batch, root)
        print("as fast as one thread can publish (the writer's ceiling; drops expected):")
        _print("flood", flood)
        print("paced like the loop (publish what is due, sleep to the next 1 ms slot):")
        for rate in (float(x) for x in a.rates.split(",")):
            r = run_bench(a.duration, rate, fsync, a.batch, root)
            _print(f"{rate:,.0f}/s", r)
            if r["dropped"] or not r["contiguous"]:
                break
            best = rate
        print(f"file size {flood['bytes_per_frame']:.0f} bytes/frame written (uncompressed Arrow: "
              f"{DTYPE.itemsize} bytes of column data + batch headers)")
    finally:
        if a.out is None:
            shutil.rmtree(root, ignore_errors=True)
    print(f"sustained without a dropped frame: {best:,.0f} frames/s (target 50,000)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
