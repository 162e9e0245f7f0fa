"""What the operator reads in the viewer: readouts, the events table, the film maps, the layout."""
from pathlib import Path

import numpy as np

from model import ModelConfig
from rigctl.view.blueprint import default_blueprint
from rigctl.view.film_map import PadGeometry
from rigctl.view.liveview import LiveView
from rigctl.view.encoding import COLORS, SERIES
from rigctl.view.readouts import EventTable, SessionStates, readout_text
from frames import synthetic_frame
from rrd_read import rrd_rows


def test_the_readout_says_gap_set_point_pressure_and_state_with_their_units():
    text = readout_text(98.7654e-6, 99e-6, 3012.0, 2, 0, "running")
    assert "gap 98.77 µm" in text and "set point 99.00 µm" in text and "supply 3.01 kPa" in text
    assert "RUNNING · active · safety ok" in text
    tripped = readout_text(5e-6, 99e-6, 0.0, 0, 2, "tripped", "gap 3.10 um beyond min_gap_m 5.00 um")
    assert "TRIPPED" in tripped and "safety tripped" in tripped
    assert "tripped: gap 3.10 um beyond min_gap_m 5.00 um" in tripped  # the cause, in the readouts
    assert "tripped:" not in readout_text(98e-6, 99e-6, 3e3, 2, 0, "running", "an old trip")
    assert "gap no estimate" in readout_text(float("nan"), 99e-6, 3e3, 2, 2, "tripped", "x")


def test_the_trip_cause_at_any_rig_time():
    s = SessionStates()
    s.add(1.0, "safety", {"from": "ok", "to": "tripped", "reason": "supply pressure 91023 Pa above max"})
    s.add(3.0, "trip", {"reason": "E-STOP from the console"})
    assert [s.trip_at(t) for t in (0.5, 1.0, 2.0, 3.5)] == ["", "supply pressure 91023 Pa above max",
                                                           "supply pressure 91023 Pa above max",
                                                           "E-STOP from the console"]


def test_the_events_table_is_a_line_per_event_the_latest_first():
    t = EventTable()

    class Rec:
        def send_columns(self, path, indexes, columns):
            self.path = path
            self.docs = [d[0] for d in [c for c in columns][0].as_arrow_array().to_pylist()]

    rec = Rec()
    long = "supply pressure 91023 Pa above max_supply_pressure_Pa 90000 Pa"
    t.send(rec, [(0.5, "mark", {"text": "bearing warm", "source": "plan"}),
                 (2.4005, "safety", {"from": "warning", "to": "tripped", "reason": long})], 2000.0)
    assert rec.path == "event_table" and len(rec.docs) == 2
    lines = rec.docs[-1].splitlines()
    assert lines[0] == "| t (s) | kind | source | detail |"
    assert lines[2] == f"| 2.4005 | **safety** | loop | from=warning, to=tripped, reason={long} |"  # whole
    assert lines[3] == "| 0.5000 | **mark** | plan | text=bearing warm |"


def test_every_panel_with_several_series_has_its_colours_set():
    # The titles name the colours (no legend over the traces): they must be the ones drawn.
    for path, series, _ in SERIES:
        if len(series) > 1 and path != "state/codes":
            assert len(COLORS[path]) == len(series), path


def test_session_states_at_any_rig_time():
    s = SessionStates()
    s.add(0.0, "state", {"from": "idle", "to": "armed"})
    s.add(2.0, "state", {"from": "running", "to": "tripped"})
    s.add(1.0, "state", {"from": "armed", "to": "running"})  # out of order: sorted in
    s.add(1.5, "mark", {"text": "not a state"})
    assert [s.at(t) for t in (-1.0, 0.5, 1.0, 1.9, 5.0)] == ["", "armed", "running", "running", "tripped"]


def test_the_pad_is_drawn_at_its_physical_size():
    g = PadGeometry(ModelConfig())  # the paper's bearing: r 30..60 mm, six pads of 60 degrees
    r = np.hypot(g.xy_mm[:, 0], g.xy_mm[:, 1])
    assert 30.0 < r.min() < 31.0 and 59.0 < r.max() < 60.0
    angle = np.degrees(np.arctan2(-g.xy_mm[:, 1], g.xy_mm[:, 0]))
    assert 0.0 < angle.min() < 1.0 and 59.0 < angle.max() < 60.0
    (x0, x1), (y0, y1) = g.bounds_mm()
    assert x0 < g.xy_mm[:, 0].min() and x1 > g.x_max_mm and y0 < g.y_min_mm


def test_the_live_view_sends_readouts_the_events_table_and_film_maps(tmp_path):
    out = tmp_path / "op.rrd"
    view = LiveView([f"rrd:{out}"], rate_hz=1000.0, model_config=ModelConfig(), film_images_hz=1.0,
                    batch_interval_s=0.05)
    view.event(0.0, "state", {"from": "armed", "to": "running", "source": "plan", "reason": ""})
    for k in range(1500):
        view.publish(synthetic_frame(k))
    view.event(1.2, "trip", {"reason": "E-STOP", "source": "console"})
    stats = view.close()
    rows = rrd_rows(out)
    assert rows["/readout"] >= 5  # every 0.25 s of the 1.5 s
    assert rows["/event_table"] == 2
    if stats["film_images"]:
        for part in ("pad", "scale", "scale_ends", "size"):
            assert rows[f"/film/pressure_map/{part}"] == rows[f"/film/temperature_map/{part}"] == stats["film_images"]


def test_the_blueprint_builds_with_and_without_the_simulated_rig():
    for sim, film in ((True, True), (True, False), (False, False)):
        bp = default_blueprint(sim=sim, film=film, film_bounds_mm=([0.0, 80.0], [-60.0, 8.0]))
        assert bp is not None
