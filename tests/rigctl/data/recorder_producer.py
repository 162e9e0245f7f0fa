"""Helper process for the recorder kill test: a fake loop publishing frames at a known rate.

Usage: python recorder_producer.py ROOT RATE_HZ COUNT_FILE EVERY_N END [END_AFTER_FRAMES [WRITER]]

Prints the run folder on its first stdout line, then publishes frames with ``tick`` =
0, 1, 2, ... and ``t_s`` = tick / RATE_HZ, paced on absolute deadlines. After every
EVERY_N frames it writes the number published so far into COUNT_FILE (fixed width, one
pwrite: a kill cannot tear it). END says how the producer ends:

- ``forever``: runs until killed (SIGKILL test);
- ``interrupt``: raises KeyboardInterrupt after END_AFTER_FRAMES frames (Ctrl-C path);
- ``error``: raises RuntimeError after END_AFTER_FRAMES frames (error path).

WRITER is create_run's ``writer`` (``thread``, the default, or ``process``).
"""
from __future__ import annotations

import os
import signal
import sys
import time

from rigctl.control.frame import DTYPE, FIELD_NAMES
from rigctl.data.run_folder import create_run


# Ctrl-C as a terminal's foreground process gets it, whoever started this: a shell without job
# control starts its background commands with SIGINT ignored, and Python then installs no
# KeyboardInterrupt handler of its own.
signal.signal(signal.SIGINT, signal.default_int_handler)


def make_frame(i: int, rate_hz: float) -> tuple:
    """A frame whose every field is derived from the tick index ``i``."""
    out = []
    for name in FIELD_NAMES:
        kind = DTYPE[name].kind
        if name == "t_s":
            out.append(i / rate_hz)
        elif name == "tick":
            out.append(i)
        elif kind == "f":
            out.append(i * 1e-6)
        else:
            out.append(i % 2)
    return tuple(out)


def main(argv: list[str]) -> int:
    root, rate_hz, count_file, every_n, end = argv[:5]
    rate_hz = float(rate_hz)
    every_n = int(every_n)
    end_after = int(argv[5]) if len(argv) > 5 else -1
    writer = argv[6] if len(argv) > 6 else "thread"
    fd = os.open(count_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    with create_run(root, name="producer", config={"rate_hz": rate_hz}, writer=writer) as run:
        print(run.path, flush=True)
        t0 = time.monotonic()
        i = 0
        while True:
            # Publish every frame that is due, then sleep to the next deadline.
            due = int((time.monotonic() - t0) * rate_hz) + 1
            while i < due:
                if i == end_after:
                    if end == "interrupt":
                        raise KeyboardInterrupt
                    if end == "error":
                        raise RuntimeError("producer failed on purpose")
                run.publish(make_frame(i, rate_hz))
                i += 1
                if i % every_n == 0:
                    os.pwrite(fd, b"%20d\n" % i, 0)
            time.sleep(max(0.0, t0 + i / rate_hz - time.monotonic()))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
