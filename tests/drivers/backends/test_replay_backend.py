"""The replay backend: a recording played back as the rig (no rigctl needed)."""
from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pytest

from drivers.base import INPUT_CHANNELS, Command
from drivers.errors import DriverError
from drivers.registry import create_rig
from drivers.backends.replay import RAW_COLUMNS, ReplayEnded, ReplayRig

RATE = 1000.0


class Clock:
    def __init__(self, period_s=1.0 / RATE):
        self.period_s = period_s
        self.t = 0.0

    def now(self):
        return self.t


def write_recording(path, n=50, batch=10, truth=True, cut_bytes=0, eos=True):
    """A recording-like Arrow stream: t_s, tick, raw volts derived from the tick, truth."""
    cols = {"t_s": pa.float64(), "tick": pa.int64()}
    cols.update({c: pa.float64() for c in RAW_COLUMNS})
    cols.update({"supply_pressure_Pa": pa.float64(), "valve_voltage_V": pa.float64(),
                 "true_gap_m": pa.float64(), "external_force_N": pa.float64(), "film_force_N": pa.float64(),
                 "power_loss_W": pa.float64(), "contact": pa.int8()})
    schema = pa.schema(list(cols.items()))
    sink = pa.BufferOutputStream()
    w = ipc.new_stream(sink, schema)
    for a in range(0, n, batch):
        k = np.arange(a, min(n, a + batch))
        data = {"t_s": k / RATE, "tick": k}
        for j, c in enumerate(RAW_COLUMNS):
            data[c] = 1.0 + j + k * 1e-3
        data["supply_pressure_Pa"] = 3e4 + k
        data["valve_voltage_V"] = 2.0 + k * 1e-2
        data["true_gap_m"] = (40e-6 + k * 1e-9) if truth else np.full(len(k), math.nan)
        data["external_force_N"] = np.full(len(k), -50.0)
        data["film_force_N"] = np.full(len(k), 50.0)
        data["power_loss_W"] = np.full(len(k), 3.0)
        data["contact"] = np.zeros(len(k), dtype=np.int8)
        w.write_batch(pa.record_batch([pa.array(data[name], type=t) for name, t in cols.items()], schema=schema))
    if eos:
        w.close()
    buf = sink.getvalue().to_pybytes()
    if cut_bytes:
        buf = buf[:-cut_bytes]
    path.write_bytes(buf)
    return path


def test_reads_rows_in_tick_order_with_recorded_times(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    write_recording(folder / "recording.arrow", n=30)
    rig = ReplayRig({"path": str(folder)})
    assert rig.n_rows == 30
    rig.open(Clock())
    for k in range(30):
        s = rig.read()
        assert s.t == k / RATE
        assert np.array_equal(s.volts, [1.0 + j + k * 1e-3 for j in range(len(INPUT_CHANNELS))])
        tr = rig.truth()
        assert tr.gap_m == 40e-6 + k * 1e-9 and tr.supply_pressure_Pa == 3e4 + k
        rig.write(Command(1.0 + k, True))
    assert rig.remaining == 0
    assert [c.valve_voltage_V for c in rig.commands] == [1.0 + k for k in range(30)]
    with pytest.raises(ReplayEnded, match="ended after 30 rows.*replay.loop = true"):
        rig.read()


def test_loop_restarts_with_increasing_time(tmp_path):
    p = write_recording(tmp_path / "r.arrow", n=10, batch=5)
    rig = ReplayRig(None, path=str(p), loop=True)
    rig.open(Clock())
    t = [rig.read().t for _ in range(25)]
    assert np.all(np.diff(t) > 0)
    assert rig.row == 4  # 25th read is row 4 of the third pass
    assert math.isclose(t[10], 10 / RATE)


def test_speed_picks_rows_by_recorded_time(tmp_path):
    p = write_recording(tmp_path / "r.arrow", n=100)
    rig = ReplayRig({"path": str(p), "speed": 2.0})
    clock = Clock()
    rig.open(clock)
    clock.t = 0.010  # 10 ms of loop time at 2x = 20 ms of recording
    s = rig.read()
    assert rig.row == 20 and s.t == 0.010
    clock.t = 1.0
    with pytest.raises(ReplayEnded):
        rig.read()


def test_a_stream_cut_by_a_crash_keeps_complete_batches(tmp_path):
    p = write_recording(tmp_path / "r.arrow", n=50, batch=10, eos=False, cut_bytes=37)
    rig = ReplayRig({"path": str(p)})
    assert rig.n_rows == 40


def test_hardware_recording_has_no_truth(tmp_path):
    p = write_recording(tmp_path / "r.arrow", truth=False)
    rig = ReplayRig({"path": str(p)})
    rig.open(Clock())
    rig.read()
    assert rig.truth() is None


def test_registry_builds_it_and_errors_are_clear(tmp_path):
    p = write_recording(tmp_path / "r.arrow")
    rig = create_rig("replay", {"path": str(p)}, channel_map=object())  # extra kwargs are ignored
    assert isinstance(rig, ReplayRig)
    with pytest.raises(DriverError, match="replay.path is required"):
        ReplayRig({})
    with pytest.raises(FileNotFoundError, match="has no recording.arrow"):
        ReplayRig({"path": str(tmp_path)})
    with pytest.raises(Exception, match="speed"):
        ReplayRig({"path": str(p), "speed": -1})
    bad = tmp_path / "bad.arrow"
    bad.write_bytes(b"not arrow at all")
    with pytest.raises(DriverError, match="not an Arrow IPC stream"):
        ReplayRig({"path": str(bad)})


def test_drivers_replay_does_not_import_rigctl():
    import subprocess
    import sys

    code = "import sys, drivers.backends.replay; print(any(m.startswith('rigctl') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
