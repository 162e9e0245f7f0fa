"""A screenshot of a recording in the rerun viewer, headless, once its data has loaded.

    python tools/viewer_screenshot.py RUN.rrd shot.png [--window-size 1600x1000] [--at-s T]

``--window-size ""`` leaves the size to the viewer: headless, rerun 0.41 paints 1920 x 1080,
which works as well (the layout is made for 1600 x 1000 and up).

Starts ``rerun --headless --window-size W`` with a gRPC port, opens the ``.rrd`` through
the viewer's control API (which waits for the recording to load), puts the time cursor at
the end of the data on the ``t`` timeline (or at ``--at-s``), waits until the viewer has
the rows, saves the screenshot and stops the viewer. A plain ``rerun --headless FILE
--screenshot-to PNG`` shoots the first painted frame, before the data has arrived.

Needs a renderer: a GPU, or Mesa's software Vulkan (``apt-get install mesa-vulkan-drivers``).
Exit 0 with the PNG written; 3 when the viewer cannot render here (the reason printed).
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
from rerun.chunk import RrdReader
from rerun.experimental import ViewerClient

#: What the viewer prints when it has no renderer.
NO_RENDERER = ("Failed to get render context", "No graphics adapter", "Failed to create render state")


class NoRenderer(RuntimeError):
    """The viewer cannot render on this machine."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def viewer_binary() -> str | None:
    """The ``rerun`` binary next to this Python (the wheel's), or on the PATH."""
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.is_file() else shutil.which("rerun")


def screenshot(rrd: Path, png: Path, *, window_size: str = "1600x1000", at_s: float | None = None,
               settle_s: float = 2.0, timeout_s: float = 60.0) -> None:
    """Write ``png``: the viewer showing ``rrd`` at ``at_s`` (default: the end) on timeline ``t``."""
    exe = viewer_binary()
    if exe is None:
        raise NoRenderer("no rerun viewer binary")
    port = _free_port()
    # Bound to this machine; no welcome screen (its examples would be fetched from the network).
    proc = subprocess.Popen([exe, "--headless", "--bind", "127.0.0.1", "--port", str(port), "--hide-welcome-screen",
                             "--expect-data-soon", *(["--window-size", window_size] if window_size else [])],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "RERUN_APP_ONLY": "true"}, start_new_session=True)
    try:
        client = None
        t0 = time.monotonic()
        while client is None:
            if proc.poll() is not None:
                out = proc.stdout.read() if proc.stdout else ""
                reason = next((r for r in NO_RENDERER if r in out), None)
                raise NoRenderer(reason or f"the viewer exited {proc.returncode}: {out[-500:]}")
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
            except Exception:  # not listening yet
                client = None
                if time.monotonic() - t0 > timeout_s:
                    raise TimeoutError(f"the headless viewer did not answer within {timeout_s} s")
                time.sleep(0.2)
        if at_s is None:
            at_s = _last_t(rrd)
        try:
            client.open(str(rrd.resolve()))
            client.set_time("t", duration=float(at_s), play_state="paused")
            time.sleep(settle_s)  # the views query and paint the rows at the new cursor
            client.save_screenshot(str(png.resolve()))
        except Exception as e:  # the control API gives up after 15 s (a machine too busy to paint)
            raise TimeoutError(f"the viewer did not answer: {type(e).__name__}: {e}") from e
    finally:
        _stop(proc)


def _stop(proc: subprocess.Popen) -> None:
    """End the viewer and everything it started.

    ``.venv/bin/rerun`` is a Python launcher that runs the viewer binary as its child: ending
    the launcher alone would leave the viewer running, so the whole process group goes.
    """
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        pass
    # The launcher can end before the viewer it started: whatever is left of the group goes.
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _last_t(rrd: Path) -> float:
    """The latest time on the ``t`` timeline of a recording, s."""
    latest = 0
    for chunk in RrdReader(str(rrd)).stream().to_chunks():
        if not chunk.is_static and "t" in chunk.timeline_names:
            t = chunk.to_record_batch().column("t").cast(pa.int64())
            if len(t):
                latest = max(latest, pc.max(t).as_py())
    return latest * 1e-9


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("png", type=Path)
    ap.add_argument("--window-size", default="1600x1000",
                    help='WxH in pixels (default 1600x1000); "" for the viewer\'s own (1920x1080 headless)')
    ap.add_argument("--at-s", type=float, help="rig time of the shot, s (default: the end of the data)")
    a = ap.parse_args()
    try:
        screenshot(a.rrd, a.png, window_size=a.window_size, at_s=a.at_s)
    except NoRenderer as e:
        print(f"cannot render here: {e}", file=sys.stderr)
        return 3
    print(a.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
