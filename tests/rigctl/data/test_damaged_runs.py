"""Damaged runs as the commands see them: `rigctl runs` lists them, `export` and `replay`
say which frames are good and exit 5, `export` never clobbers, links or devices."""
from __future__ import annotations

import csv
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.recording import RECORDING_NAME
from rigctl.cli import main
from rigctl.data.events import EVENTS_NAME
from rigctl.data.runs import CONFIG_NAME, SUMMARY_NAME, open_run
from rigctl.data.run_folder import create_run

from scratch_fs import tmpfs
from frames import frame

N = 600


def _make_run(root: Path, name: str, n: int = N) -> Path:
    with create_run(root, name=name, config={"loop": {"rate_hz": 1000.0, "clock": "virtual"},
                                             "control": {"mode": "active"}}, batch_interval_s=0.005) as run:
        run.summary.update(mode="active", clock="virtual", gap_mean_m=99e-6)
        for i in range(n):
            run.publish(frame(i))
            if i % 100 == 99:                    # one batch per 100 frames
                while run.recorder.stats().frames_written <= i:
                    time.sleep(0.002)
    return run.path


@pytest.fixture(scope="module")
def damaged_root(tmp_path_factory) -> dict[str, Path]:
    """A root with a good run and one of each kind of damage."""
    root = tmp_path_factory.mktemp("template") / "runs"
    out = {k: _make_run(root, k) for k in ("good", "cut", "crashed", "corrupt", "empty", "garbage",
                                           "badsummary", "nosummary", "listsummary", "typedsummary",
                                           "badbyte", "badevent", "noconfig")}
    data = (out["good"] / RECORDING_NAME).read_bytes()
    (out["cut"] / RECORDING_NAME).write_bytes(data[: len(data) * 2 // 3])     # cut after it closed
    (out["crashed"] / RECORDING_NAME).write_bytes(data[: len(data) // 2])     # and no summary: a crash
    (out["crashed"] / SUMMARY_NAME).unlink()
    rng = np.random.default_rng(0)
    mid = len(data) // 2
    (out["corrupt"] / RECORDING_NAME).write_bytes(data[:mid] + rng.bytes(400) + data[mid + 400:])
    (out["empty"] / RECORDING_NAME).write_bytes(b"")
    (out["garbage"] / RECORDING_NAME).write_bytes(rng.bytes(3000))
    (out["badsummary"] / SUMMARY_NAME).write_text("{ not json")
    (out["nosummary"] / SUMMARY_NAME).unlink()
    (out["listsummary"] / SUMMARY_NAME).write_text("[1, 2]")
    summary = json.loads((out["typedsummary"] / SUMMARY_NAME).read_text())
    summary.update(frames="many", gap_mean_m="99 um", clean_close="yes")
    (out["typedsummary"] / SUMMARY_NAME).write_text(json.dumps(summary))
    for kind, damage in (("badbyte", lambda b: b[:5] + b"\xff" + b[6:]),
                         ("badevent", lambda b: b + b'[1, 2]\n{"t_s": 1.0, "kind": "mark", "detail": {"text": "after"}}\n')):
        ev = out[kind] / EVENTS_NAME
        ev.write_bytes(damage(ev.read_bytes()))
    (out["noconfig"] / CONFIG_NAME).unlink()
    return out


@pytest.fixture
def runs(damaged_root, tmp_path) -> dict[str, Path]:
    """A fresh copy of the damaged root for one test."""
    root = tmp_path / "runs"
    shutil.copytree(next(iter(damaged_root.values())).parent, root)
    return {k: root / p.name for k, p in damaged_root.items()}


def test_runs_lists_every_run_and_marks_the_damaged_ones(runs, capsys) -> None:
    root = runs["good"].parent
    assert main(["runs", "--root", str(root)]) == 0
    out = capsys.readouterr().out
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith("2")}
    assert len(lines) == len(runs)                          # one bad summary does not hide the others
    good = lines[runs["good"].name]
    assert "DAMAGED" not in good and "completed" in good and "active" in good and "virtual" in good
    assert "complete" in good and "gap 99 um" in good
    for k in ("cut", "crashed", "corrupt", "empty", "garbage", "badsummary", "nosummary", *OTHER_FILES):
        assert "DAMAGED" in lines[runs[k].name], k
    assert "corrupt" in lines[runs["corrupt"].name] and "truncated" in lines[runs["cut"].name]
    assert "says 600 frames" in lines[runs["cut"].name]      # a zero-byte or cut file is not "600 frames, clean"
    assert "summary.json unreadable" in lines[runs["badsummary"].name]
    for kind, why in OTHER_FILES.items():
        assert why in lines[runs[kind].name], (kind, lines[runs[kind].name])
    assert f"{7 + len(OTHER_FILES)} damaged runs" in out


#: Damage to the files beside the recording, and how each is named.
OTHER_FILES = {
    "listsummary": "summary.json is not an object (it holds a list: [1, 2])",
    "typedsummary": 'summary.json: frames = "many" is not an integer',
    "badbyte": "events.jsonl line 1: not UTF-8 (byte 0xff at 6); skipped",
    "badevent": "events.jsonl line 3: is not an event object (a JSON list); skipped",
    "noconfig": "no config.toml",
}


@pytest.mark.parametrize("kind", list(OTHER_FILES))
def test_every_file_of_a_run_is_checked_and_the_rest_still_reads(runs, tmp_path, capsys, kind) -> None:
    run = open_run(runs[kind])  # no exception: the problem is named, the rest read
    assert OTHER_FILES[kind] in "; ".join(run.problems)
    assert run.table.num_rows == N
    if kind == "badevent":
        assert [e["kind"] for e in run.events][-1] == "mark"   # the line after the bad one is kept
    if kind == "typedsummary":
        assert "frames" not in run.summary and "gap_mean_m" not in run.summary and run.summary["mode"] == "active"
    assert main(["runs", str(runs[kind])]) == 0
    assert OTHER_FILES[kind] in capsys.readouterr().out
    # The export needs the recording only: every frame, exit 0.
    assert main(["export", str(runs[kind]), "--out", str(tmp_path / "x.csv")]) == 0
    assert len((tmp_path / "x.csv").read_text().splitlines()) == N + 1
    capsys.readouterr()
    # A replay sends what reads, names the damage and exits 5.
    assert main(["replay", str(runs[kind]), "--rrd", str(tmp_path / "r.rrd")]) == 5
    assert f"DAMAGED: {OTHER_FILES[kind]}" in capsys.readouterr().err


def test_runs_accepts_the_names_it_prints_and_verifies_them(runs, capsys) -> None:
    root = runs["good"].parent
    assert main(["runs", "--root", str(root), runs["good"].name, runs["corrupt"].name]) == 0
    out = capsys.readouterr().out
    assert f"complete: {N} good frames" in out
    assert "checksum mismatch" in out or "does not decode" in out
    assert "DAMAGED:" in out


@pytest.mark.parametrize("kind, status, frames", [("good", 0, N), ("crashed", 0, None), ("cut", 5, None),
                                                  ("corrupt", 5, None), ("empty", 5, 0), ("garbage", 5, 0)])
def test_export_says_which_frames_are_good(runs, tmp_path, capsys, kind, status, frames) -> None:
    out = tmp_path / f"{kind}.csv"
    rc = main(["export", str(runs[kind]), "--out", str(out)])
    io = capsys.readouterr()
    assert rc == status, io.err
    good = open_run(runs[kind]).table
    if frames == 0:
        assert not out.exists() and "no good frame" in io.err
        return
    with open(out, newline="") as f:
        rows = list(csv.reader(f))[1:]
    assert len(rows) == good.num_rows > 0
    # Exactly the good frames: the first rows of the recording, tick by tick.
    assert [int(r[1]) for r in rows] == list(range(good.num_rows))
    if kind != "good":
        assert "good" in io.out and ("truncated" in io.out or "corrupt" in io.out)
    if status == 5:
        assert "damaged" in io.err


def test_export_keeps_an_existing_file_unless_forced_and_never_follows_a_link(runs, tmp_path, capsys) -> None:
    run = str(runs["good"])
    out = tmp_path / "x.csv"
    out.write_text("precious\n")
    assert main(["export", run, "--out", str(out)]) == 2
    assert "exists; --force replaces it" in capsys.readouterr().err and out.read_text() == "precious\n"
    assert main(["export", run, "--out", str(out), "--force"]) == 0
    assert out.read_text().startswith("t_s,tick,")
    target = tmp_path / "target.txt"
    target.write_text("precious\n")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    for extra in ([], ["--force"]):
        assert main(["export", run, "--out", str(link), *extra]) == 2
        assert "symbolic link" in capsys.readouterr().err
    assert target.read_text() == "precious\n" and link.is_symlink()
    assert main(["export", run, "--out", os.devnull, "--force"]) == 2
    assert "device node" in capsys.readouterr().err
    assert not list(tmp_path.glob(".*.part"))                  # no temporary file left behind


def test_export_is_atomic(runs, tmp_path, monkeypatch) -> None:
    import rigctl.data.export as export

    out = tmp_path / "x.csv"
    out.write_text("old\n")

    def dies_half_way(table, path):
        Path(path).write_text("t_s,tick\n0.0,0\n")
        raise KeyboardInterrupt

    monkeypatch.setattr(export, "_write_csv", dies_half_way)
    with pytest.raises(KeyboardInterrupt):
        export.export_run(runs["good"], "csv", out, force=True)
    assert out.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["runs", "x.csv"]


def test_export_onto_a_read_only_place_is_one_line(runs, tmp_path, capsys) -> None:
    with tmpfs(tmp_path / "ro", read_only=True) as ro:
        assert main(["export", str(runs["good"]), "--out", str(ro / "x.csv")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Read-only file system" in err


@pytest.mark.parametrize("kind, status", [("good", 0), ("crashed", 0), ("corrupt", 5), ("empty", 5)])
def test_replay_says_which_frames_are_good(runs, tmp_path, capsys, kind, status) -> None:
    rc = main(["replay", str(runs[kind]), "--rrd", str(tmp_path / "r.rrd")])
    err = capsys.readouterr().err
    assert rc == status, err
    if kind != "good":
        assert "good frame" in err
    assert "Traceback" not in err
