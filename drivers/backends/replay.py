"""The ``replay`` backend: a recorded run stands in for the rig.

``ReplayRig`` reads a recording (the ``recording.arrow`` Arrow IPC stream of a run
folder, see ``docs/recording.md``) and plays its raw signals back as if they came from
the rig: calibration, estimation, safety and control then run exactly the code they
run on hardware or in simulation.

Which row a read returns
    * ``speed`` unset (default): **tick order**. Read number k returns recorded row k
      (its raw volts ``raw_*_V`` and its acquisition time ``t_s``), whatever the loop's
      clock says; the loop's clock drives the pace (a virtual clock replays as fast as
      the CPU allows, a real clock at the loop rate). This is what replay through the
      controller uses: tick k of the replayed loop sees what tick k of the recorded loop
      saw.
    * ``speed = X``: **time order**. A read at loop time ``now`` returns the last
      recorded row whose ``t_s - t_first`` is at most ``X * now`` (rows repeat when the
      loop runs faster than the recording, and are skipped when it runs slower); the
      timestamp is the loop clock's ``now``.

End of the recording
    With ``loop = false`` (default) a read past the last row raises
    :class:`ReplayEnded` (a :class:`~drivers.errors.DriverError` and an
    :class:`EOFError`) naming the recording, the rows played and what to do. The loop
    goes to its safe state and stops on that error like on any other; callers that want
    a clean end run exactly :attr:`ReplayRig.n_rows` ticks (``rigctl replay --control``
    does). With ``loop = true`` playback restarts at the first row; in tick order the
    timestamps keep increasing (each pass is shifted by the recording's span plus one
    recorded period) so the timeline never goes backwards.

The recording is read by :mod:`drivers.recording`, which tolerates a stream cut by a
crash: every complete batch is kept.
"""
from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import pyarrow as pa
from pydantic import ConfigDict, Field

from drivers.base import INPUT_CHANNELS, Clock, Command, RawSample, Rig, SafeStateConfig, Truth
from drivers.errors import DriverError
from drivers.recording import read_stream, recording_path

#: The raw-signal columns a recording must hold to be played back.
RAW_COLUMNS: tuple[str, ...] = tuple(f"raw_{c}_V" for c in INPUT_CHANNELS)
TRUTH_COLUMNS: tuple[str, ...] = ("true_gap_m", "external_force_N", "film_force_N",
                                  "power_loss_W", "contact")


class ReplayEnded(DriverError, EOFError):
    """The recording has no more rows (and ``loop`` is off)."""


class ReplayConfig(SafeStateConfig):
    """Configuration of the replay backend (the ``[replay]`` section).

    Keys: ``path`` (a run folder or its ``recording.arrow``), ``loop`` (restart at the
    end instead of raising :class:`ReplayEnded`), ``speed`` (play by recorded time at
    this multiple of the loop clock; unset = tick order, row k at tick k), and the
    safe-state keys: what the recorded rig's safe state drove (nothing is driven here;
    the loop records it while tripped).
    """

    model_config = ConfigDict(extra="forbid")

    path: str = Field(description="run folder or recording.arrow file to play back")
    loop: bool = Field(False, description="restart at the first row after the last one")
    speed: float | None = Field(None, gt=0, le=1000,
                                description="play by recorded time at this multiple of the loop clock "
                                            "(unset: tick order, recorded row k at tick k)")


def read_table(path: str | os.PathLike) -> pa.Table:
    """Every complete batch of the recording at ``path`` (a run folder or the file).

    Raises FileNotFoundError naming the path when there is none, and DriverError when
    the file holds no schema (empty, or not an Arrow IPC stream).
    """
    try:
        read = read_stream(path)
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"replay: {exc}") from None
    if read.table is None:
        raise DriverError(f"replay: recording {recording_path(path)} is {read.problem}")
    return read.table


class ReplayRig(Rig):
    """A rig that plays a recording back (see the module docstring for the policy).

    Args:
        config: a :class:`ReplayConfig`, a mapping with its keys, or None (then
            ``path`` must be given as a keyword).
        **kwargs: configuration keys given directly (they win over ``config``);
            unknown extra keywords such as a channel map are ignored.

    Attributes:
        n_rows: rows in the recording.
        commands: every command written, in order (for comparison with the recorded one).
        safe_state_calls: how many times :meth:`safe_state` was called.
        recorded_valve_voltage_V: the recorded valve command per row, V.
    """

    name = "replay"

    def __init__(self, config: ReplayConfig | dict | None = None, **kwargs: Any) -> None:
        data: dict[str, Any] = {}
        if isinstance(config, ReplayConfig):
            data = config.model_dump()
        elif config is not None:
            data = dict(config)
        for key in ReplayConfig.model_fields:
            if key in kwargs:
                data[key] = kwargs.pop(key)
        if "path" not in data:
            raise DriverError("replay backend: the key replay.path is required "
                              "(a run folder or its recording.arrow)")
        self.config = ReplayConfig.model_validate(data)
        self.path = recording_path(self.config.path)
        table = read_table(self.config.path)
        missing = [c for c in ("t_s",) + RAW_COLUMNS if c not in table.column_names]
        if missing:
            raise DriverError(f"replay: recording {self.path} lacks the columns {', '.join(missing)}; "
                              "it is not a rigctl recording")
        self.n_rows = table.num_rows
        if self.n_rows == 0:
            raise DriverError(f"replay: recording {self.path} has no complete batch to play")
        # Raw volts as one (n, 6) C-contiguous array: a read is one row view.
        self._volts = np.ascontiguousarray(
            np.column_stack([table.column(c).to_numpy() for c in RAW_COLUMNS]), dtype=np.float64)
        self._t = table.column("t_s").to_numpy().astype(np.float64)
        self._t_rel = self._t - self._t[0]
        # Span of one pass plus one recorded period: the shift of each looped pass.
        step = float(np.median(np.diff(self._t))) if self.n_rows > 1 else 0.0
        self._pass_span = float(self._t[-1] - self._t[0]) + (step if math.isfinite(step) else 0.0)
        self.recorded_valve_voltage_V = (table.column("valve_voltage_V").to_numpy()
                                         if "valve_voltage_V" in table.column_names else None)
        self._truth = None
        if all(c in table.column_names for c in TRUTH_COLUMNS):
            cols = {c: table.column(c).to_numpy() for c in TRUTH_COLUMNS}
            if np.isfinite(cols["true_gap_m"]).any():
                self._truth = cols
                self._supply = (table.column("supply_pressure_Pa").to_numpy()
                                if "supply_pressure_Pa" in table.column_names
                                else np.full(self.n_rows, math.nan))
                dt = np.diff(self._t)
                rate = np.zeros(self.n_rows)
                with np.errstate(divide="ignore", invalid="ignore"):
                    rate[1:] = np.where(dt > 0, np.diff(cols["true_gap_m"]) / dt, 0.0)
                self._gap_rate = rate
        self.commands: list[Command] = []
        self.safe_state_calls = 0
        self._clock: Clock | None = None
        self._reads = 0
        self._row = -1
        self._opened = False

    # ------------------------------------------------------------ Rig interface
    def open(self, clock: Clock) -> None:
        """Start playback at the first row; ``clock`` is the loop's (time-order mode uses it)."""
        self._clock = clock
        self._reads = 0
        self._row = -1
        self._opened = True

    def _end(self) -> None:
        raise ReplayEnded(
            f"replay: the recording {self.path} ended after {self.n_rows} rows "
            f"({self._t_rel[-1]:.6g} s of rig time); run at most {self.n_rows} ticks "
            "(loop.duration_s no longer than the recording) or set replay.loop = true")

    def read(self) -> RawSample:
        """The next recorded sample: raw volts of every input channel, V, and its time, s."""
        if not self._opened:
            raise DriverError("replay: read() before open(clock)")
        k = self._reads
        n = self.n_rows
        speed = self.config.speed
        if speed is None:
            if k >= n and not self.config.loop:
                self._end()
            passes, row = divmod(k, n)
            t = float(self._t[row]) + passes * self._pass_span
        else:
            now = self._clock.now() if self._clock is not None else 0.0
            target = speed * now
            passes = 0
            if target > self._t_rel[-1]:
                if not self.config.loop:
                    self._end()
                span = self._pass_span or 1.0
                passes, target = divmod(target, span)
            row = int(np.searchsorted(self._t_rel, target, side="right")) - 1
            row = min(max(row, 0), n - 1)
            t = float(now)
        self._reads = k + 1
        self._row = row
        # A copy: the loop may keep the array in its frame building.
        return RawSample(t, self._volts[row].copy())

    def write(self, command: Command) -> None:
        """Keep the command (nothing to drive)."""
        self.commands.append(command)

    @property
    def safe_command(self) -> Command:
        """``safe_valve_voltage_V`` and ``safe_pump_on`` of the configuration."""
        return self.config.safe_command

    def safe_state(self) -> None:
        """Nothing to drive; counted."""
        self.safe_state_calls += 1

    def close(self) -> None:
        """Nothing to release."""
        self._opened = False

    def truth(self) -> Truth | None:
        """The recorded simulated-rig truth of the last row read; None for hardware recordings."""
        if self._truth is None or self._row < 0:
            return None
        k = self._row
        tr = self._truth
        return Truth(
            gap_m=float(tr["true_gap_m"][k]),
            gap_rate_m_s=float(self._gap_rate[k]),
            external_force_N=float(tr["external_force_N"][k]),
            film_force_N=float(tr["film_force_N"][k]),
            supply_pressure_Pa=float(self._supply[k]),
            power_loss_W=float(tr["power_loss_W"][k]),
            contact=bool(tr["contact"][k]),
        )

    # ------------------------------------------------------------ extras
    @property
    def row(self) -> int:
        """Recorded row of the last read (-1 before the first)."""
        return self._row

    @property
    def reads_left(self) -> int | None:
        """Rows left in tick order (None when looping or in time order)."""
        return self.remaining

    @property
    def remaining(self) -> int | None:
        """Rows left in tick order (None when looping or in time order)."""
        if self.config.loop or self.config.speed is not None:
            return None
        return max(0, self.n_rows - self._reads)

    @property
    def duration_s(self) -> float:
        """Recorded rig-time span of one pass, s."""
        return float(self._t_rel[-1])

    def __repr__(self) -> str:
        return f"ReplayRig({str(self.path)!r}, rows={self.n_rows}, read={self._reads})"
