"""The commands of ``rigctl``, by import path, with their one-line help.

The way python-can names its interfaces: ``rigctl --help`` lists every command from this
table without importing one, and a command's module is imported only when it runs (or
shows its own ``--help``), so ``rigctl ctl`` does not load the film model, numba or the
recorder. Each module's ``register(sub)`` takes its one line from :data:`HELP`.
"""
from __future__ import annotations

#: name -> (module, one-line help), in the order ``rigctl --help`` lists them.
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("rigctl.cli.run", "run a recorded session of the rig (the simulated rig by default)"),
    "ctl": ("rigctl.cli.ctl", "send a command to a running session (status, set-point, ramp, mode, valve, pump, ...)"),
    "console": ("rigctl.cli.console", "the live console of a running session, in this terminal (Esc: E-STOP)"),
    "runs": ("rigctl.cli.runs", "list recorded runs: how each ended, its trip, its recording, its figures"),
    "replay": ("rigctl.cli.replay", "replay a recorded run: to the rerun viewer, or through the controller (--control)"),
    "export": ("rigctl.cli.export", "export a run's recording as CSV or Parquet"),
    "devices": ("rigctl.cli.devices", "list NI-DAQmx devices, serial ports and CAN interfaces (or why none)"),
    "check": ("rigctl.cli.check", "bring-up check: read every channel for a second (volts, SI, range, noise, "
                                  "probe agreement, the line's budget)"),
    "identify": ("rigctl.cli.identify_plant", "identify the plant on the rig (valve, film): plant.toml for the observer law"),
    "emulate": ("rigctl.cli.emulate", "serve the simulated rig as a serial or CAN device at the line's pace (bring-up "
                                      "without hardware)"),
    "model": ("rigctl.cli.model", "solve the thermo-hydrodynamic film model"),
    "study": ("rigctl.cli.study", "studies on the simulated rig: the paper's results, its open parameters, the "
                                  "quality index"),
    "tune": ("rigctl.cli.tune", "find PID gains on the simulated rig for the configured load profile"),
    "analyse": ("rigctl.cli.analyse", "linear analysis of the gap loop: margins, poles, predicted oscillation, the "
                                      "full-state-feedback bound"),
}

HELP: dict[str, str] = {name: help_line for name, (_, help_line) in COMMANDS.items()}
