"""The end of a session: one more tick, with the outputs in the safe state, so the recording
holds the frame of the safe state the rig was left in and the event log says so.

:meth:`LoopEnd._safe_end` runs when the session ends (:meth:`CommandQueue.end`), after the
last tick of its duration, a stop, an error or an interrupt. The tick is the loop's own
(compiled, the same arithmetic as every other): the rig is read when it can be (a rig that
failed, or a recording played back to its last row, gives a tick without a reading: NaN),
the outputs are held (the session is stopped), ``rig.safe_state()`` is driven, and the
frame goes to the recorder like any other. The ``safe_state`` event names its tick, the
valve voltage and pump it recorded, whether the rig was read, and what the safe state
call said if it failed.
"""
from __future__ import annotations

import math
import time
from typing import Any

from rigctl.control import layout as L
from rigctl.control.frame import INDEX, EventKind
from rigctl.control.loop_setup import frame_tuple
from rigctl.control.tick import F_COMPUTE

_V, _PUMP, _TICK = INDEX["valve_voltage_V"], INDEX["pump_on"], INDEX["tick"]


class LoopEnd:
    """The safe-state frame at the end (a mixin of :class:`rigctl.control.loop.ControlLoop`)."""

    def _safe_end(self: Any, reason: str) -> None:
        """One tick with the outputs held safe, recorded, and its ``safe_state`` event."""
        detail: dict[str, Any] = {"reason": reason}
        if not self.tick:
            # No tick ever ran (the rig did not open, the loop did not start): nothing to
            # record in a frame; the safe state is still driven.
            detail["frame"] = False
            self._drive_safe(detail)
            self._event(self.clock.now(), EventKind.SAFE_STATE, detail)
            return
        self.arrays.P[L.P_OUTPUTS] = 0.0  # stopped: the tick drives its safe command
        missed = self.clock.missed_total
        try:
            t, deadline, _ = self._wait_next()
        except Exception:  # noqa: BLE001 (a clock that cannot go on: the frame at its time)
            t = deadline = self.clock.now()
        # The end is not a deadline of the run: the slots since its last tick (the session
        # closing its console, an interrupt) are not deadlines the loop missed.
        self.clock.missed_total = missed
        c0 = time.perf_counter_ns()
        volts, truth, read_ok, t_acq = self._volts, self._truth, False, t
        if getattr(self.rig, "reads_left", None) != 0:
            try:
                t_acq = self._read_into(volts, truth)
                read_ok = True
            except Exception:  # noqa: BLE001 (a timeout, a failed rig: a frame without a reading)
                pass
        if not read_ok:
            volts, t_acq = self._no_reading, t
            truth[:4] = math.nan
            truth[4] = 0.0
        row = self._rows[self._filled]
        self._tick(volts, read_ok, t, t_acq, t - deadline, 0.0, float(self.clock.missed_total), truth,
                   self._arena, row)
        self._drive_safe(detail)
        row[F_COMPUTE] = (time.perf_counter_ns() - c0) * 1e-9
        self._row = row
        self.tick += 1
        self._filled += 1
        if self.arrays.S[L.S_NEV]:
            self._kernel_events(t)
        self._flush()
        if self.publish is not None:
            self.publish(frame_tuple(row))
        detail.update(frame=True, tick=int(row[_TICK]), valve_voltage_V=float(row[_V]),
                      pump_on=bool(row[_PUMP]), reading=read_ok)
        self._event(t, EventKind.SAFE_STATE, detail)

    def _drive_safe(self: Any, detail: dict[str, Any]) -> None:
        try:
            self.rig.safe_state()
        except Exception as exc:  # noqa: BLE001 (said in the event; the session's end goes on)
            detail["safe_state_error"] = f"{type(exc).__name__}: {exc}"
