"""Recorded runs again: to the viewer, and through the controller.

This room sits above :mod:`rigctl.session` (it replays a session's run through the loop a
session builds) and below the command line.

``replay_to_viewer`` (:mod:`rigctl.playback.to_viewer`)
    Sends a run's recording to the rerun viewer or an ``.rrd`` with its recorded
    timelines (``t`` = the rig's acquisition time, ``tick``), its events and the live
    view's blueprint, so it can be scrubbed.

``replay_through_controller`` (:mod:`rigctl.playback.through_controller`)
    Feeds the recorded measurements to the controller again, with the recorded operator
    commands, on the recorded run's own tick times (:mod:`rigctl.playback.recorded_clock`),
    and compares the commands with the recorded ones: identical, within the stated
    tolerance, or different, and why.
"""
from rigctl.playback.errors import ReplayError
from rigctl.playback.through_controller import (COMPARE_NAME, REAL_CLOCK_TOLERANCE_V, read_compare, replay_config,
                                                replay_through_controller)
from rigctl.playback.to_viewer import model_config_of, replay_to_viewer

__all__ = ["COMPARE_NAME", "REAL_CLOCK_TOLERANCE_V", "ReplayError", "model_config_of", "read_compare",
           "replay_config", "replay_through_controller", "replay_to_viewer"]
