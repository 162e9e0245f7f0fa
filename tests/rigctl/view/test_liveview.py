"""The live view: what reaches the .rrd, that it never blocks the loop, sinks, CLI arguments."""
from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from rigctl.control.frame import FIELD_NAMES
from rigctl.cli.viewer import add_viewer_arguments, liveview_from_args, viewer_sinks
from rigctl.session.fanout import fan_out
from rigctl.view.encoding import EVENTS_PATH, SCALAR_PATHS, SIM_PATHS
from rigctl.view.liveview import LiveView
from rigctl.view.sinks import LiveViewError, parse_sink

rr_chunk = pytest.importorskip("rerun.chunk")

from frames import synthetic_frame  # noqa: E402
from rrd_read import rrd_rows  # noqa: E402

_TOOL = Path(__file__).resolve().parents[3] / "tools" / "viewer_screenshot.py"
_spec = importlib.util.spec_from_file_location("viewer_screenshot", _TOOL)
viewer_screenshot = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(viewer_screenshot)

# ------------------------------------------------------------------ what reaches the .rrd
def test_rrd_has_every_entity_with_every_frame(tmp_path):
    out = tmp_path / "live.rrd"
    view = LiveView([f"rrd:{out}"], rate_hz=1000.0, batch_interval_s=0.02)
    for k in range(2500):
        view.publish(synthetic_frame(k))
    view.event(0.5, "mode", {"from": "passive", "to": "active"})
    view.event(1.0, "safety", {"from": "ok", "to": "tripped", "reason": "gap below 5 um"})
    stats = view.close()
    assert stats["shown"] == 2500 and stats["dropped"] == 0 and stats["errors"] == 0
    rows = rrd_rows(out)
    for path in SCALAR_PATHS:
        assert rows.get("/" + path) == 2500, path
    assert rows["/" + EVENTS_PATH] == 2
    assert rr_chunk.RrdReader(str(out)).blueprints(), "the default blueprint is in the file"
    # close() is idempotent and never raises.
    assert view.close()["shown"] == 2500


def test_fed_by_the_recorders_batches(tmp_path):
    # The recorder's on_batch (writer thread) feeds the live view: no live-view work on the loop thread.
    from rigctl.data.run_folder import create_run

    out = tmp_path / "batches.rrd"
    view = LiveView([f"rrd:{out}"], rate_hz=1000.0, batch_interval_s=0.02)
    with create_run(tmp_path / "runs", "b", {}, on_batch=view.publish_batch, fsync_interval_s=None) as run:
        for k in range(1200):
            run.publish(synthetic_frame(k))
    stats = view.close()
    assert stats["shown"] == 1200 and stats["dropped"] == 0
    rows = rrd_rows(out)
    assert all(rows.get("/" + p) == 1200 for p in SCALAR_PATHS)
    t_ns = np.concatenate([c.to_record_batch().column("t").to_numpy().astype("int64")
                           for c in rr_chunk.RrdReader(str(out)).stream().to_chunks()
                           if c.entity_path == "/gap/estimate_um" and not c.is_static])
    # The rig's acquisition times (to the ns: rerun stores durations as integer ns).
    assert np.abs(np.sort(t_ns) - np.arange(1200) / 1000.0 * 1e9).max() <= 1.0


def test_hardware_frames_have_no_sim_entities_and_thinning_is_by_tick(tmp_path):
    out = tmp_path / "hw.rrd"
    view = LiveView([("rrd", out)], rate_hz=1000.0, thin_to_hz=100.0, batch_interval_s=0.02)
    for k in range(1000):
        view.publish(synthetic_frame(k, sim=False))
    stats = view.close()
    assert stats["shown"] == 100 and stats["thinned"] == 900
    rows = rrd_rows(out)
    assert rows["/gap/estimate_um"] == 100
    assert not any(p.lstrip("/") in SIM_PATHS for p in rows)
    ticks = np.concatenate([c.to_record_batch().column("tick").to_numpy()
                            for c in rr_chunk.RrdReader(str(out)).stream().to_chunks()
                            if c.entity_path == "/valve/voltage_V" and not c.is_static])
    assert set(np.asarray(ticks) % 10) == {0}


def test_film_images_from_the_model(tmp_path):
    from model.config import ModelConfig

    out = tmp_path / "film.rrd"
    view = LiveView([f"rrd:{out}"], rate_hz=1000.0, model_config=ModelConfig(), film_images_hz=1.0,
                    batch_interval_s=0.02)
    # Ready before any loop starts: the worker has loaded the solver's kernels and answered
    # (their start-up in a real-clock run's first second made a 2 kHz loop miss deadlines
    # and lose the gap).
    assert view._film.warmed and view._film._proc.poll() is None
    assert view._film.images == 0        # the warm-up's answer is not shown as the rig's film
    for k in range(1500):
        view.publish(synthetic_frame(k))
    stats = view.close(timeout_s=30.0)
    assert stats["film_images"] >= 1
    rows = rrd_rows(out)
    assert rows["/film/pressure_kPa"] == rows["/film/temperature_C"] == stats["film_images"]


# ------------------------------------------------------------------ never blocks the loop
def _loop_recording(tmp_path: Path, name: str, view: LiveView | None) -> tuple[np.ndarray, dict]:
    """A recorded virtual-clock run (the test plant of test_replay), with or without a live view."""
    from plant import PLANT, PlantRig, record_run

    from drivers.registry import register_backend, unregister_backend
    from rigctl.data.runs import open_run

    register_backend(PLANT, PlantRig, replace=True)
    try:
        path = record_run(tmp_path / name, seconds=2.0, rate_hz=1000.0, operator=True, live=view)
    finally:
        unregister_backend(PLANT)
    run = open_run(path)
    return run.frames, run.summary


def test_a_stalled_live_view_changes_nothing_in_the_loop_or_the_recording(tmp_path):
    # The logging thread blocks on its first batch (a viewer that stopped reading).
    view = LiveView([f"rrd:{tmp_path / 'stalled.rrd'}"], rate_hz=1000.0, batch_interval_s=0.01,
                    max_pending=300)
    release = threading.Event()
    entered = threading.Event()
    original = view._send_frames

    def stalled(arr):
        entered.set()
        release.wait(60)
        original(arr)

    view._send_frames = stalled
    # Make sure the drain thread is stuck before the loop starts.
    view.publish(synthetic_frame(0))
    assert entered.wait(10)
    calls = {"n": 0, "max_pending": 0}
    publish = view.publish

    def counting(frame):
        publish(frame)
        calls["n"] += 1
        calls["max_pending"] = max(calls["max_pending"], len(view._q))

    view.publish = counting
    with_view, s1 = _loop_recording(tmp_path, "with", view)
    pending_at_end = len(view._q)
    release.set()
    stats = view.close()
    without, s2 = _loop_recording(tmp_path, "without", None)

    assert len(with_view) == len(without) == 2001  # and the safe-state frame at the end
    for name in FIELD_NAMES:
        if name == "compute_s":  # wall time of the tick itself: noise by nature
            continue
        assert np.array_equal(with_view[name], without[name], equal_nan=True), name
    # Timing figures of the loop: identical period, lateness, missed ticks (virtual clock).
    for k in ("loop_ticks", "loop_missed_ticks", "frames", "dropped_frames"):
        assert s1[k] == s2[k], k
    assert s1["dropped_frames"] == 0
    # publish() stayed bounded: the hand-off never grew past its bound, the rest was counted.
    assert calls["n"] == 2001
    assert calls["max_pending"] <= 300 and pending_at_end == 300
    assert stats["dropped"] == 2001 - 300
    assert stats["shown"] + stats["thinned_under_load"] == 1 + 300


def test_connect_to_a_viewer_that_is_not_there_neither_blocks_nor_raises(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    view = LiveView([f"connect:rerun+http://127.0.0.1:{port}/proxy"], rate_hz=1000.0, batch_interval_s=0.02)
    for k in range(500):
        view.publish(synthetic_frame(k))
    stats = view.close(timeout_s=3.0)
    assert stats["dropped"] == 0  # nothing refused at the hand-off


def test_serve_binds_localhost_and_says_how_to_connect(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    view = LiveView([f"serve:{port}", f"rrd:{tmp_path / 'both.rrd'}"], rate_hz=1000.0, batch_interval_s=0.02)
    try:
        assert any(f"127.0.0.1:{port}" in s for s in view.sinks)
        for k in range(200):
            view.publish(synthetic_frame(k))
    finally:
        view.close(timeout_s=3.0)
    assert rrd_rows(tmp_path / "both.rrd")["/gap/sensors_um"] == 200


def test_spawn_without_a_display_is_not_an_error(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if sys.platform not in ("linux",):
        pytest.skip("display detection is for Linux")
    view = LiveView(["spawn"], rate_hz=1000.0)
    assert not view.enabled
    assert any("--rrd FILE" in m and "--viewer serve" in m for m in view.messages)
    view.publish(synthetic_frame(0))  # still a harmless no-op
    view.close()
    # Through the CLI helper: a message, no live view, the run goes on.
    p = argparse.ArgumentParser()
    add_viewer_arguments(p)
    assert liveview_from_args(p.parse_args(["--viewer", "spawn"]), 1000.0, None) is None
    assert "--rrd FILE" in capsys.readouterr().err
    # With a file sink too, the file still gets the data.
    view = LiveView(["spawn", f"rrd:{tmp_path / 'x.rrd'}"], rate_hz=1000.0)
    assert view.enabled
    view.publish(synthetic_frame(0))
    view.close()
    assert rrd_rows(tmp_path / "x.rrd")["/gap/estimate_um"] == 1


# ------------------------------------------------------------------ sinks and arguments
def test_parse_sink_forms_and_errors():
    assert parse_sink("spawn") == ("spawn", None)
    assert parse_sink("connect") == ("connect", "rerun+http://127.0.0.1:9876/proxy")
    assert parse_sink(("connect", "rerun+http://10.0.0.2:9876/proxy"))[1] == "rerun+http://10.0.0.2:9876/proxy"
    assert parse_sink("serve") == ("serve", ("127.0.0.1", 9876))
    assert parse_sink("serve:0.0.0.0:9000") == ("serve", ("0.0.0.0", 9000))
    assert parse_sink("rrd:a/b.rrd") == ("rrd", Path("a/b.rrd"))
    with pytest.raises(LiveViewError, match="allowed: spawn, connect, serve, rrd"):
        parse_sink("window")
    with pytest.raises(LiveViewError, match="rerun\\+http://HOST:PORT/proxy"):
        parse_sink("connect:http://x")
    with pytest.raises(LiveViewError, match="PORT or HOST:PORT"):
        parse_sink("serve:abc")
    with pytest.raises(LiveViewError, match="rate_hz"):
        LiveView(["rrd:x.rrd"], rate_hz=0)


def test_viewer_arguments_are_repeatable_and_combinable():
    p = argparse.ArgumentParser()
    add_viewer_arguments(p)
    a = p.parse_args(["--viewer", "serve", "--viewer", "connect", "rerun+http://h:1/proxy", "--rrd", "f.rrd"])
    assert viewer_sinks(a) == ["serve", "connect:rerun+http://h:1/proxy", "rrd:f.rrd"]
    assert viewer_sinks(p.parse_args([])) == []
    assert liveview_from_args(p.parse_args([]), 1000.0) is None


def test_fan_out_calls_every_sink():
    got = []
    f = fan_out(got.append, None, lambda x: got.append(-x))
    f(3)
    assert got == [3, -3]
    assert fan_out(None) is None


# ------------------------------------------------------------------ screenshot
def test_headless_screenshot_of_the_blueprint(tmp_path):
    """The operator's layout rendered by the real viewer (software Vulkan will do: apt-get
    install mesa-vulkan-drivers), shot once the recording has loaded (tools/viewer_screenshot.py)."""
    rrd = tmp_path / "shot.rrd"
    view = LiveView([f"rrd:{rrd}"], rate_hz=1000.0)
    view.event(0.0, "state", {"from": "armed", "to": "running", "source": "plan", "reason": ""})
    for k in range(2000):
        view.publish(synthetic_frame(k))
    view.event(1.5, "mark", {"text": "a mark", "source": "console"})
    view.close()
    png = tmp_path / "shot.png"
    try:
        viewer_screenshot.screenshot(rrd, png, window_size="1600x1000")
    except viewer_screenshot.NoRenderer as e:
        pytest.skip(f"the headless viewer cannot render here (no usable GPU/software renderer: {e})")
    except TimeoutError as e:
        pytest.skip(f"the headless viewer did not start on this machine: {e}")
    from PIL import Image  # pragma: no cover - only where a renderer exists

    img = np.asarray(Image.open(png).convert("L"), dtype=float)
    assert img.shape[1] >= 1600 and img.shape[0] >= 1000
    # Drawn data, not an empty layout: the gap panel (left, under the readouts) has traces.
    h, w = img.shape
    gap_panel = img[int(0.25 * h):int(0.6 * h), int(0.05 * w):int(0.55 * w)]
    assert gap_panel.std() > 5.0
    # ... and the viewer it started is gone (the launcher's child included).
    assert not _headless_viewers()


def _headless_viewers() -> list[str]:
    """Command lines of headless rerun viewers that are this process's children or orphans."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if "--headless" in cmd and "rerun" in cmd and ppid in (1, os.getpid()):
            found.append(cmd)
    return found
