"""Benchmark: the default session riding through read outages on the virtual clock.

Runs the default session (`rigctl run`: the simulated rig, the observer law, 2 kHz, 5 s) on
the virtual clock with nine read outages (the simulated rig's ``read_timeout`` fault, one every
0.5 s from 0.6 s) of each length asked, the failed-read interlock widened so that it lets
them through (``safety.max_failed_reads``), and prints for each the true gap's peak-to-peak
after ``loop.settle_s``, the gap verdict and how the session ended, beside the undisturbed
session. The virtual clock makes it a measure of the law, not of the machine: the figures
are the same on any host. Figures only, no assertions.

    python tools/bench/bench_ride_through.py [--outages-ms 2.5,5,10] [--law observer,pid] [--set KEY=VALUE ...]
"""
from __future__ import annotations

import argparse
import glob
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RIGCTL = [sys.executable, "-m", "rigctl.cli"]
STARTS_S = [0.6 + 0.5 * i for i in range(9)]


def session(outage_s: float, law: str, sets: list[str], duration_s: float = 5.0) -> dict:
    """One virtual-clock default session with nine outages of ``outage_s`` (0: none); its summary."""
    faults = ", ".join(f'{{kind = "read_timeout", start_s = {t:g}, duration_s = {outage_s:g}}}' for t in STARTS_S)
    # Widened: an outage of outage_s misses outage_s / period reads in a row.
    reads = max(3, int(round(outage_s * 2000.0)) + 2)
    cmd = [*RIGCTL, "run", "--clock", "virtual", "--quiet", "--duration", str(duration_s),
           "--set", f'control.law="{law}"', "--set", f"safety.max_failed_reads={reads}",
           *(["--set", f"sim.faults=[{faults}]"] if outage_s > 0 else []), *(a for s in sets for a in ("--set", s))]
    with tempfile.TemporaryDirectory(prefix="bench-ride-") as tmp:
        r = subprocess.run([*cmd, "--out", tmp], cwd=ROOT, capture_output=True, text=True)
        found = glob.glob(str(Path(tmp) / "*" / "summary.json"))
        if not found:
            return {"ended": f"no summary (exit {r.returncode}): {r.stderr.strip()[-200:]}"}
        return json.loads(Path(found[0]).read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--outages-ms", default="2.5,5,10", help="comma-separated outage lengths, ms")
    ap.add_argument("--law", default="observer", help="comma-separated, of observer, pid")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args()
    outages = [0.0] + [float(x) * 1e-3 for x in a.outages_ms.split(",") if x]
    print("ride-through bench: the default session, virtual clock, nine read outages (one every 0.5 s from 0.6 s)")
    for law in [x for x in a.law.split(",") if x]:
        for o in outages:
            s = session(o, law, a.sets)
            pp = s.get("true_gap_peak_to_peak_m")
            what = "undisturbed" if o == 0 else f"9 x {1e3 * o:g} ms"
            pp_s = f"{1e6 * pp:6.1f} um" if pp is not None else "     - "
            print(f"  {law:8s} {what:12s} true p-p {pp_s}  held {str(bool(s.get('gap_held'))):5s}  "
                  f"ended {s.get('ended')}{' (' + s['trip_cause'] + ')' if s.get('trip_cause') else ''}", flush=True)


if __name__ == "__main__":
    main()
