"""Run folders: TOML writer, events, summary, open_run (also on cut files), list_runs."""
from __future__ import annotations

import json
import math
import re
import shutil
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from rigctl.control.frame import DTYPE, FIELD_NAMES
from drivers.recording import RECORDING_NAME
from rigctl.data.config_toml import dumps_toml
from rigctl.data.events import EVENTS_NAME, EventLog, read_events
from rigctl.cli.runs import format_runs_table
from rigctl.data.listing import list_runs
from rigctl.data.reading import read_recording
from rigctl.data.recorder import Recorder
from rigctl.data.runs import SUMMARY_NAME, NotARunError, open_run
from rigctl.data.run_folder import create_run

from frames import FakeClock, frame


# ------------------------------------------------------------------------ TOML
def _same(a, b) -> bool:
    """Equality that counts NaN equal to NaN and tells -0.0 from 0.0."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) == math.copysign(1, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


CONFIG = {
    "name": "sim rig",
    "rate_hz": 1000,
    "big": 2**62,
    "negative": -7,
    "enabled": True,
    "off": False,
    "floats": [0.1, 1e300, 5e-324, -0.0, 1.0, 3.0e-6, float("inf"), float("-inf")],
    "not_a_number": float("nan"),
    "text": 'quote " backslash \\ newline \n tab \t bell \x07 unicode é 🚀',
    "empty_list": [],
    "nested_lists": [[1, 2], ["a"], [[True]]],
    "mixed": [1, "two", 3.0, {"four": 4}],
    "odd key": 1,
    "ünï": "x",
    "": "empty key",
    "a.b": "dotted key, not a table",
    "bearing": {
        "r_in_m": 0.025,
        "pads": 6,
        "land": {"taper_m": 2.0e-5, "fraction": 0.75},
        "empty": {},
    },
    "sensors": [
        {"name": "gap_1", "angle_rad": 0.0, "cal": {"gain": 1e-4}},
        {"name": "gap_2", "angle_rad": 1.5707963267948966},
    ],
}


def test_toml_writer_round_trips_through_tomllib() -> None:
    text = dumps_toml(CONFIG)
    assert _same(tomllib.loads(text), CONFIG), text


def test_toml_writer_converts_numpy_and_tuples() -> None:
    data = {"a": np.float64(0.5), "b": np.int64(3), "c": (1, 2), "d": np.arange(3),
            "e": np.bool_(True)}
    assert tomllib.loads(dumps_toml(data)) == {"a": 0.5, "b": 3, "c": [1, 2],
                                               "d": [0, 1, 2], "e": True}


@pytest.mark.parametrize("bad, where", [({"x": {"y": None}}, "x.y"),
                                        ({"z": object()}, "z"),
                                        ({"l": [1, None]}, r"l\[1\]")])
def test_toml_writer_names_the_bad_key(bad: dict, where: str) -> None:
    with pytest.raises(TypeError, match=where):
        dumps_toml(bad)


def test_empty_config_is_empty_toml() -> None:
    assert dumps_toml({}) == ""


# ------------------------------------------------------------------------ runs
def _record(run, n: int, start: int = 0) -> None:
    for i in range(start, start + n):
        run.publish(frame(i))


def test_create_run_writes_config_events_and_summary(tmp_path: Path) -> None:
    with create_run(tmp_path, name="step test", config=CONFIG) as run:
        assert re.fullmatch(r"\d{8}T\d{6}\.\d{3}Z_[0-9a-f]{6}_step-test", run.name)
        # The start event is on disk before anything else happens.
        assert read_events(run.path / EVENTS_NAME)[0]["kind"] == "start"
        run.event("mode", 0.5, mode="active")
        run.event("set_point", 1.0, set_point_m=np.float64(2.5e-5))
        _record(run, 1000)
        run.summary["gap_mean_m"] = 2.5e-5
        run.summary["note"] = "text figures are kept but not listed"
    r = open_run(run.path)
    assert _same(r.config, CONFIG)
    kinds = [e["kind"] for e in r.events]
    assert kinds == ["start", "mode", "set_point", "stop"]
    for e in r.events:
        assert set(e) == {"t_s", "wall_utc", "kind", "detail"}
        assert e["wall_utc"].endswith("Z")
    assert r.events[2]["detail"] == {"set_point_m": 2.5e-5}
    assert r.events[1]["t_s"] == 0.5
    s = r.summary
    assert s["frames"] == 1000 and s["dropped_frames"] == 0 and s["clean_close"] is True
    assert s["duration_s"] == pytest.approx(0.999)
    assert s["gap_mean_m"] == 2.5e-5 and s["exit"] == "ok"
    assert r.clean_close and r.complete
    assert r.frames.dtype == DTYPE and len(r.frames) == 1000
    np.testing.assert_array_equal(r.frames["tick"], np.arange(1000))
    some = r.columns(("t_s", "tick", "safety", "gap_m", "contact"))
    assert some.dtype.names == ("t_s", "tick", "safety", "gap_m", "contact")
    for name in some.dtype.names:
        assert some.dtype[name] == DTYPE[name]
        np.testing.assert_array_equal(some[name], r.frames[name])


def test_events_are_flushed_per_event_and_kinds_checked(tmp_path: Path) -> None:
    log = EventLog(tmp_path / EVENTS_NAME, clock=FakeClock())
    log.log("mark", 1.25, label="valve step")
    lines = (tmp_path / EVENTS_NAME).read_text().splitlines()  # before close
    assert json.loads(lines[0])["detail"] == {"label": "valve step"}
    with pytest.raises(ValueError, match="not one of"):
        log.log("banana")
    log.close()


def test_posted_events_are_written_off_the_posting_thread_in_order_and_before_the_stop(tmp_path: Path,
                                                                                       monkeypatch) -> None:
    writers = []
    real_append = EventLog._append

    def slow_append(self, line):  # a file system that holds a write up
        writers.append(threading.current_thread().name)
        time.sleep(0.05)
        real_append(self, line)

    with create_run(tmp_path, config=CONFIG) as run:
        monkeypatch.setattr(EventLog, "_append", slow_append)
        for i in range(5):
            run.post_event("mark", 0.1 * i, {"text": f"m{i}"})
        assert len(writers) < 5  # the posting thread did not wait for the writes
        t0 = time.monotonic()
        while not writers and time.monotonic() - t0 < 5:
            time.sleep(0.01)
    kinds = [(e["kind"], e["detail"].get("text")) for e in open_run(run.path).events]
    assert kinds == [("start", None), *[("mark", f"m{i}") for i in range(5)], ("stop", None)]
    assert writers[0] == "event-poster"  # the poster's thread wrote while the block ran


def test_events_cut_last_line_is_skipped(tmp_path: Path) -> None:
    p = tmp_path / EVENTS_NAME
    p.write_text('{"t_s": 0, "kind": "start", "detail": {}}\n{"t_s": 1, "ki')
    assert [e["kind"] for e in read_events(p)] == ["start"]


def test_run_names_are_unique_and_sort_in_time(tmp_path: Path) -> None:
    runs = [create_run(tmp_path) for _ in range(30)]
    for r in runs:
        r.close()
    names = [r.name for r in runs]
    assert len(set(names)) == 30
    stamps = [n.split("_")[0] for n in names]
    assert stamps == sorted(stamps)


def test_exception_in_the_block_closes_cleanly_and_logs_a_fault(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with create_run(tmp_path) as run:
            _record(run, 10)
            raise RuntimeError("boom")
    r = open_run(run.path)
    assert r.summary["clean_close"] and r.summary["exit"].startswith("error: RuntimeError")
    assert [e["kind"] for e in r.events] == ["start", "fault", "stop"]
    assert r.table.num_rows == 10


def test_close_is_idempotent(tmp_path: Path) -> None:
    run = create_run(tmp_path)
    _record(run, 5)
    s1 = run.close({"x": 1.0})
    s2 = run.close()
    assert s1 == s2 and s1["x"] == 1.0


def test_open_run_errors_name_path_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope"):
        open_run(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(NotARunError, match=r"empty.*missing recording.arrow, config.toml"):
        open_run(tmp_path / "empty")


def _recording_with_known_boundaries(run_dir: Path) -> tuple[list[int], list[int]]:
    """Write 6 batches of 37 rows by hand; return each batch's end offset and rows."""
    clock = FakeClock()
    rec = Recorder(run_dir, clock=clock, start=False)
    ends, rows = [], []
    for b in range(6):
        for i in range(37):
            rec.publish(frame(b * 37 + i))
        clock.t += 0.05
        rec.pump()
        ends.append(rec.stats().bytes_written)
        rows.append(37 * (b + 1))
    rec.close()
    (run_dir / "config.toml").write_text("")
    return ends, rows


def test_open_run_on_a_file_cut_anywhere(tmp_path: Path) -> None:
    good = tmp_path / "good"
    good.mkdir()
    ends, rows = _recording_with_known_boundaries(good)
    data = (good / RECORDING_NAME).read_bytes()
    cut = tmp_path / "cut"
    cut.mkdir()
    shutil.copy(good / "config.toml", cut / "config.toml")
    # Every byte around each batch boundary and through the schema/metadata of the
    # 2nd batch (where a cut is subtlest), plus a spread over the whole file.
    near = {o for e in [0] + ends[:4] for o in range(e - 16, e + 200)}
    offsets = sorted(o for o in near | set(range(0, len(data), 151)) if 0 <= o < len(data))
    for off in offsets:
        (cut / RECORDING_NAME).write_bytes(data[:off])
        r = open_run(cut)
        expected = max([n for e, n in zip(ends, rows) if e <= off], default=0)
        assert r.table.num_rows == expected, off
        np.testing.assert_array_equal(r.table.column("tick").to_numpy(), np.arange(expected))
        assert not r.complete
        assert r.summary is None


def test_open_run_mid_batch_by_hand(tmp_path: Path) -> None:
    ends, rows = _recording_with_known_boundaries(tmp_path)
    p = tmp_path / RECORDING_NAME
    data = p.read_bytes()
    p.write_bytes(data[: (ends[2] + ends[3]) // 2])      # half of the 4th batch
    assert read_recording(p).num_rows == rows[2]


def _crashed_run(root: Path, n: int) -> Path:
    """A run as SIGKILL leaves it: batches on disk, no summary, no end marker."""
    run = create_run(root, name="crashed")
    _record(run, n // 2)
    while run.recorder.stats().frames_written < n // 2:   # first batch on disk
        time.sleep(0.005)
    _record(run, n - n // 2, start=n // 2)
    run.close()
    (run.path / SUMMARY_NAME).unlink()
    rec = run.path / RECORDING_NAME
    rec.write_bytes(rec.read_bytes()[:-20])          # cut into the last batch
    return run.path


def test_list_runs_with_a_crashed_run_and_a_clean_one(tmp_path: Path) -> None:
    with create_run(tmp_path, name="clean") as run:
        _record(run, 300)
        run.summary.update(gap_mean_m=2.5e-5, gap_rms_error_m=1.2e-7, note="x")
    crashed = _crashed_run(tmp_path, 200)
    (tmp_path / "not-a-run").mkdir()
    (tmp_path / "stray.txt").write_text("")
    infos = list_runs(tmp_path)
    assert [i.name for i in infos] == sorted([run.name, crashed.name])
    by = {i.name: i for i in infos}
    c = by[run.name]
    assert c.clean_close and c.frames == 300 and c.dropped_frames == 0
    assert c.figures == {"gap_mean_m": 2.5e-5, "gap_rms_error_m": 1.2e-7}
    assert c.duration_s == pytest.approx(0.299)
    assert c.ended == "completed" and c.recording == "complete" and not c.damaged
    k = by[crashed.name]
    assert not k.clean_close and 0 < k.frames < 200 and k.dropped_frames is None
    assert k.start_utc is not None and k.start_utc.endswith("Z")
    assert k.damaged and k.recording == "truncated" and k.ended is None
    text = format_runs_table(infos)
    lines = text.splitlines()
    assert len(lines) == 4
    assert "gap 25 um" in text and "rms err 0.12 um" in text and "DAMAGED" in text and "no summary.json" in text
    assert list_runs(tmp_path / "missing") == []
    assert format_runs_table([]) == "no runs"


def test_dropped_frames_are_logged_as_events(tmp_path: Path) -> None:
    with create_run(tmp_path, max_pending=5) as run:
        run.recorder.close()                 # writer gone: every publish now drops
        _record(run, 3)
    r = open_run(run.path)
    assert r.summary["dropped_frames"] == 3
    assert r.events[-1]["kind"] == "stop" and r.events[-1]["detail"]["dropped"] == 3


def test_docs_list_every_frame_field() -> None:
    doc = (Path(__file__).parents[3] / "docs" / "recording.md").read_text()
    missing = [name for name in FIELD_NAMES if f"| `{name}` |" not in doc]
    assert not missing, f"docs/recording.md lacks fields {missing}"
