"""Benchmark of what the recorder's writer costs the real-clock loop, thread against process.

The default session's loop (simulated rig, observer law) on the real clock at
``--rate-hz``, interleaved: its frames handed to a recording as a session does, written
by a writer thread in the loop's process (it converts, checksums and writes them and keeps
the run's statistics, holding the loop process's GIL), by the writer process (the loop
only copies them into shared memory), and handed to nothing. The loops are the same; the
difference is the writer's use of the GIL, which the loop thread waits for at each
deadline it finds the writer holding it. Printed per run and as medians: missed deadlines
(% of the deadlines), lateness p99 and tick compute p50/p99 (us, from the frames), and the
writer process's CPU time over the run (% of one CPU).

    python tools/bench/bench_writer_gil.py [--seconds 20] [--repeats 3] [--rate-hz 5000]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from drivers.channels import ChannelMap  # noqa: E402
from rigctl.control.frame import FIELD_NAMES  # noqa: E402
from rigctl.data.batch_file import consumer_spec  # noqa: E402
from rigctl.data.stats import RunStats  # noqa: E402
from rigctl.data.run_folder import create_run  # noqa: E402
from rigctl.config.rig import load_rig_config  # noqa: E402
from rigctl.session.run import build_loop, build_rig, writer_cpus  # noqa: E402


KINDS = {"thread writer": "thread", "process writer": "process", "not recorded": None}


def _run(rate_hz: float, seconds: float, writer: str | None, loop_cpus: list[int] | None) -> dict[str, float]:
    """Missed deadlines (% of the deadlines), lateness p99 and compute p50/p99 (us) of one run."""
    sets = ['loop.clock="real"', f"loop.rate_hz={rate_hz}", f"loop.duration_s={seconds}"]
    if loop_cpus:
        sets.append(f"loop.cpu_affinity={loop_cpus}")
    cfg, raw = load_rig_config(None, sets)
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, seed=1)
    late, comp = [], []
    j_late, j_comp = FIELD_NAMES.index("lateness_s"), FIELD_NAMES.index("compute_s")
    try:
        stats = consumer_spec(RunStats, rate_hz=rate_hz, settle_s=cfg.loop.settle_s)
        with tempfile.TemporaryDirectory() as tmp, \
                create_run(tmp, config=raw, consumer=stats, writer=writer or "thread",
                           writer_cpus=writer_cpus(cfg.loop.cpu_affinity)) as run:
            publish = run.publish_block if writer else (lambda block: None)

            def sink(block):
                # The same small cost in every kind: the figures come from the frames.
                late.append(block[:, j_late].copy())
                comp.append(block[:, j_comp].copy())
                publish(block)
            s = build_loop(cfg, rig, cm, None, None, publish_block=sink).run(seconds)
            writer_cpu = _cpu_s(run.recorder.writer_pid) if writer == "process" else float("nan")
    finally:
        rig.close()
    lat, cmp_ = np.concatenate(late) * 1e6, np.concatenate(comp) * 1e6
    return {"writer_cpu_pct": 100.0 * writer_cpu / seconds,
            "missed": 100.0 * s["missed_ticks"] / max(1, s["ticks"] + s["missed_ticks"]),
            "late_p99": float(np.percentile(lat, 99)), "compute_p50": float(np.percentile(cmp_, 50)),
            "compute_p99": float(np.percentile(cmp_, 99))}


def _cpu_s(pid: int) -> float:
    """CPU time (user + system) of process ``pid`` so far, s (Linux /proc)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _line(name: str, r: dict[str, float]) -> str:
    cpu = f"   writer {r['writer_cpu_pct']:4.1f} % of a CPU" if r["writer_cpu_pct"] == r["writer_cpu_pct"] else ""
    return (f"  {name:<22s} missed {r['missed']:6.2f} %   lateness p99 {r['late_p99']:8.1f} us   "
            f"compute p50 {r['compute_p50']:6.1f} us  p99 {r['compute_p99']:6.1f} us{cpu}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="run length, s")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each kind")
    ap.add_argument("--rate-hz", type=float, default=5000.0, help="loop rate, Hz")
    ap.add_argument("--kinds", nargs="+", choices=("thread", "process", "none"), default=None,
                    help="which runs (default all three)")
    ap.add_argument("--loop-cpus", type=int, nargs="+", default=None,
                    help="pin the loop to these CPUs (loop.cpu_affinity); a writer process gets the others")
    a = ap.parse_args()
    kinds = [k for k in KINDS if a.kinds is None or KINDS[k] in a.kinds or (KINDS[k] is None and "none" in a.kinds)]
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in kinds}
    pinned = f", loop on CPUs {a.loop_cpus}" if a.loop_cpus else ""
    print(f"real clock, {a.rate_hz:g} Hz, {a.seconds:g} s per run{pinned}, interleaved:")
    for _ in range(a.repeats):
        for name in kinds:
            runs[name].append(_run(a.rate_hz, a.seconds, KINDS[name], a.loop_cpus))
            print(_line(name, runs[name][-1]), flush=True)
    print(f"medians of {a.repeats}:")
    for name, v in runs.items():
        print(_line(name, {k: statistics.median(r[k] for r in v) for k in v[0]}))


if __name__ == "__main__":
    main()
