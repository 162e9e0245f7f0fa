"""What an emulated device reads and drives: fixed voltages, or the simulated rig on the wall clock."""
from __future__ import annotations

import threading
import time
from typing import Protocol

import numpy as np

from drivers.base import Command
from drivers.emulators.pacing import device_priority


class Signals(Protocol):
    """The device side of an emulator: its inputs' volts and its outputs."""

    def volts(self) -> np.ndarray:
        """The six input voltages now (INPUT_CHANNELS order), V."""
        ...

    def drive(self, valve_V: float, pump_on: bool) -> None:
        """Drive the valve voltage (V) and the pump."""
        ...


class FixedSignals:
    """Inputs held at ``volts`` (set them freely); outputs recorded."""

    def __init__(self, volts: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 2.5, 2.3)) -> None:
        self.values = np.array(volts, dtype=float)
        self.valve_V = float("nan")
        self.pump_on = False

    def volts(self) -> np.ndarray:
        return self.values.copy()

    def drive(self, valve_V: float, pump_on: bool) -> None:
        self.valve_V, self.pump_on = float(valve_V), bool(pump_on)


class WallClock:
    """Seconds since it was made, on the monotonic clock."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0


class SimSignals:
    """The simulated rig (:class:`drivers.backends.sim.SimRig`) behind a device: the plant
    advances on the wall clock to each read, the outputs are held between writes.

    Thread-safe (the serial and CAN servers call it from their threads). ``priority``: the
    advancing thread's SCHED_FIFO priority where the system allows it (as the serving
    thread's: the two share the interpreter's lock, so a normal one would hold up the other).
    """

    def __init__(self, rig: object, advance_every_s: float = 1e-3, priority: int | None = None) -> None:
        self.rig = rig
        self._lock = threading.Lock()
        rig.open(WallClock())  # type: ignore[attr-defined]
        self.valve_V = float("nan")
        self.pump_on = False
        # The plant moves on whether the host reads or not: a thread keeps it within a
        # millisecond of the wall clock, so that no read has a long stretch to integrate
        # (a read after a pause of seconds would outlast the host's reply timeout).
        self._every = advance_every_s
        self._priority = priority
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._advance, name="sim-device", daemon=True)
        self._thread.start()

    def _advance(self) -> None:
        device_priority(self._priority)
        while not self._stop.wait(self._every):
            with self._lock:
                self.rig.read()  # type: ignore[attr-defined]

    def volts(self) -> np.ndarray:
        with self._lock:
            return self.rig.read().volts.copy()  # type: ignore[attr-defined]

    def drive(self, valve_V: float, pump_on: bool) -> None:
        with self._lock:
            self.rig.write(Command(float(valve_V), bool(pump_on)))  # type: ignore[attr-defined]
            self.valve_V, self.pump_on = float(valve_V), bool(pump_on)

    def true_gap_m(self) -> float:
        """The simulated rig's true gap now, m."""
        with self._lock:
            return float(self.rig.truth().gap_m)  # type: ignore[attr-defined]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        with self._lock:
            self.rig.close()  # type: ignore[attr-defined]
