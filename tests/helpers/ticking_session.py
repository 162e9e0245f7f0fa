"""A loop ticking in a thread of the test's process with its control socket: what the
console's and the socket's tests drive, through the socket, as another process would."""
from __future__ import annotations

import threading
import time
from pathlib import Path

from rigctl.control.clock import RealClock
from rigctl.control.safety import SafetyMonitor
from rigctl.operator.client import Channel
from rigctl.operator.console import Console
from rigctl.operator.control_socket import ControlServer
from stand_in_loop import UM, make_loop


class TickingSession:
    """The stand-in rig's loop on a real clock that sleeps, at 100 Hz (it leaves textual's
    pilot and the test's threads time to run), serving ``control.sock`` in ``run_dir``;
    ``events`` holds the loop's and the server's events ``(t_s, kind, detail)``."""

    def __init__(self, run_dir: Path, rate_hz: float = 100.0, **server_kw):
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        # No stall trip: a loaded test machine stalls a 100 Hz loop beyond 10 ms now and then.
        safety = SafetyMonitor(min_gap_m=5 * UM, max_gap_m=150 * UM, max_supply_pressure_Pa=1e6, max_stall_s=0.0)
        self.loop, self.rig, self.frames, self.events = make_loop(mode="active", set_point_m=40 * UM, safety=safety)
        self.loop.clock = RealClock(1.0 / rate_hz, wait="sleep")
        self.server = ControlServer(self.loop, Path(run_dir),
                                    log_event=lambda kind, t, d: self.events.append((t, kind, d)), **server_kw)
        previous = self.loop.on_event
        server = self.server
        self.loop.on_event = lambda t, k, d: (previous(t, k, d), server.event(t, k, d))
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    @property
    def path(self) -> Path:
        return self.server.path

    def _run(self) -> None:
        try:
            self.loop.run()  # until stopped
        finally:
            self.done.set()

    def console(self, owner: bool = True) -> Console:
        return Console(lambda: Channel(self.server.path, timeout_s=2.0), owner=owner, run_name="the run")

    def wait_running(self, timeout_s: float = 10.0) -> None:
        t0 = time.monotonic()
        while self.loop.state != "running":
            assert time.monotonic() - t0 < timeout_s, f"the loop is {self.loop.state}"
            time.sleep(0.01)

    def __enter__(self) -> "TickingSession":
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if not self.done.is_set():
            try:
                self.loop.stop()
            except ValueError:
                pass
        self.thread.join(timeout=10)
        self.server.close()

    def kinds(self, *kinds: str) -> list[tuple[str, str | None]]:
        """(kind, source) of the events of those kinds, in order."""
        return [(k, d.get("source")) for _, k, d in self.events if k in kinds]

    def control(self) -> list[str]:
        """What the server's own events say."""
        return [d["what"] for _, k, d in self.events if k == "control"]
