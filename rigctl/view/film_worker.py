"""The film's pressure and temperature fields for the live view, solved in a worker process.

The film solver's numba kernels hold the GIL for tens of milliseconds, which a thread
would take from the loop: the fields are solved in a separate process (this module run
with ``python -m``), fed pickled requests on stdin, at most one in flight.
"""
from __future__ import annotations

import json
import logging
import math
import os
import pickle
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np

from model import ModelConfig, Problem, solve
from drivers.processes import child_env, module_command
from rigctl.view.encoding import send_film
from rigctl.view.film_map import PadGeometry

log = logging.getLogger(__name__)

_PROBLEMS: dict[str, Any] = {}
#: The worker's niceness (Linux nice values: 0 is the loop's, 19 the lowest).
WORKER_NICENESS = 10
#: The gap of the warm-up solve, m: any gap the solver takes loads the same kernels.
WARM_UP_GAP_M = 100e-6


def solve_film(model_config: dict, film_thickness_m: float, supply_pressure_Pa: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Pressure (Pa) and temperature (deg C) fields of one pad at a gap (m) and supply
    pressure (Pa gauge), without squeeze. Runs in the film worker process."""
    key = json.dumps(model_config, sort_keys=True, default=str)
    problem = _PROBLEMS.get(key)
    if problem is None:
        problem = _PROBLEMS[key] = Problem.from_config(ModelConfig.model_validate(model_config))
    res = solve(problem, film_thickness_m=film_thickness_m, supply_pressure_Pa=supply_pressure_Pa,
                squeeze_velocity_m_s=0.0)
    return np.asarray(res.pressure_Pa), np.asarray(res.temperature_C)


def model_dict(model_config: Any) -> dict | None:
    """A film model configuration (``ModelConfig`` or its dict) as a plain dict, or None."""
    if model_config is None:
        return None
    if hasattr(model_config, "model_dump"):
        return model_config.model_dump(mode="json")
    return dict(model_config)


def worker_main() -> None:
    """The film worker process: pickled ``(model_config, gap_m, supply_Pa)`` requests on
    stdin, pickled ``("ok", pressure, temperature)`` or ``("error", text)`` on stdout."""
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    while True:
        try:
            req = pickle.load(inp)
        except EOFError:
            return
        try:
            p, t = solve_film(*req)
            pickle.dump(("ok", p, t), out)
        except Exception as exc:  # reported to the parent, which turns film images off
            pickle.dump(("error", f"{type(exc).__name__}: {exc}"), out)
        out.flush()


class FilmImager:
    """Solves film fields in one worker process, at most one request in flight.

    A process, not a thread: the solver's numba kernels hold the GIL for tens of ms.
    A plain subprocess (not multiprocessing) so the worker never re-imports the
    caller's ``__main__``. A small thread here does the blocking pipe I/O (which
    releases the GIL); the live view's drain thread only offers and polls.
    """

    def __init__(self, model_config: dict, every_s: float) -> None:
        self.model_config = model_config
        self.geometry = PadGeometry(ModelConfig.model_validate(model_config))
        self.every_s = every_s
        self._next_t = -math.inf
        self._proc: Any = None
        self._thread: threading.Thread | None = None
        self._request: tuple | None = None
        self._result: tuple | None = None
        self._busy = False
        self._cv = threading.Condition()
        self.failed = False
        self.images = 0
        #: True once :meth:`warm_up` has had its answer.
        self.warmed = False

    def _start(self) -> None:
        self._proc = subprocess.Popen(module_command(__name__), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=subprocess.DEVNULL, env=child_env())
        try:
            # Below the loop: on a machine of few CPUs the scheduler then never puts the
            # worker's solves before a real-clock loop's deadlines.
            os.setpriority(os.PRIO_PROCESS, self._proc.pid, WORKER_NICENESS)
        except (OSError, AttributeError):
            pass
        self._thread = threading.Thread(target=self._io, name="rigctl-liveview-film", daemon=True)
        self._thread.start()

    def _io(self) -> None:
        proc = self._proc
        while True:
            with self._cv:
                while self._request is None and not self.failed:
                    self._cv.wait()
                if self.failed:
                    return
                req, at = self._request
            try:
                pickle.dump(req, proc.stdin)
                proc.stdin.flush()
                reply = pickle.load(proc.stdout)
            except Exception as exc:
                reply = ("error", f"the film worker stopped ({type(exc).__name__}: {exc})")
            with self._cv:
                self._request = None
                self._result = (reply, at)
                self._cv.notify_all()
                if reply[0] != "ok":
                    return

    def warm_up(self, gap_m: float = WARM_UP_GAP_M, timeout_s: float = 60.0) -> bool:
        """Start the worker and have it solve once, so that it loads (or, on a fresh install,
        compiles) the film solver's kernels now, waiting at most ``timeout_s`` (s); True when
        it answered. The live view calls this before the session's clock starts: that
        start-up, one to several seconds of CPU, would otherwise fall in the first seconds of
        a real-clock loop, which on two CPUs it made miss deadlines and go unstable."""
        if self.failed:
            return False
        if self._proc is None:
            self._start()
        with self._cv:
            self._busy = True
            self._request = ((self.model_config, float(gap_m), 0.0), None)
            self._cv.notify_all()
        self.wait(timeout_s)
        with self._cv:
            res = self._result
            if res is None:
                return False  # still solving: poll() discards the answer when it comes
            self._result = None
            self._busy = False
        if res[0][0] != "ok":
            self._turn_off(res[0][1])
            return False
        self.warmed = True
        return True

    def _turn_off(self, reason: str) -> None:
        self.failed = True
        log.warning("live view: film fields turned off, the solver failed: %s", reason)

    def offer(self, t_s: float, tick: int, gap_m: float, supply_Pa: float) -> None:
        if self.failed or self._busy or t_s < self._next_t:
            return
        if not (math.isfinite(gap_m) and gap_m > 0 and math.isfinite(supply_Pa)):
            return
        if self._proc is None:
            self._start()
        self._next_t = t_s + self.every_s
        with self._cv:
            self._busy = True
            self._request = ((self.model_config, float(gap_m), max(0.0, float(supply_Pa))), (t_s, tick))
            self._cv.notify_all()

    def poll(self, rec: Any) -> None:
        with self._cv:
            res = self._result
            self._result = None
        if res is None:
            return
        self._busy = False
        reply, at = res
        if at is None and reply[0] == "ok":
            return  # the warm-up's answer, come late
        if reply[0] != "ok":
            self._turn_off(reply[1])
            return
        t_s, tick = at
        send_film(rec, t_s, tick, reply[1], reply[2], self.geometry)
        self.images += 1

    def wait(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while self._busy and self._result is None and not self.failed:
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._cv.wait(left)

    def close(self) -> None:
        with self._cv:
            self.failed = True
            self._cv.notify_all()
        proc = self._proc
        if proc is not None:
            try:
                proc.stdin.close()
            except Exception:
                pass
            try:
                proc.wait(timeout=2.0)
            except Exception:
                proc.kill()  # our own worker, by its handle
            self._proc = None


if __name__ == "__main__":
    worker_main()
