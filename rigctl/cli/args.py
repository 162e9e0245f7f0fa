"""Argument checks shared by several commands."""
from __future__ import annotations

from pathlib import Path

from rigctl.config import ConfigError
from drivers.recording import RECORDING_NAME
from rigctl.data.runs import CONFIG_NAME


def check_run(path: str) -> Path:
    """The run folder named on the command line; ConfigError naming what is wrong with it."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"run folder {str(p)!r} does not exist (list runs with: rigctl runs)")
    if not p.is_dir():
        raise ConfigError(f"{str(p)!r} is a file, not a run folder (a run folder holds {RECORDING_NAME} "
                          f"and {CONFIG_NAME})")
    missing = [n for n in (RECORDING_NAME, CONFIG_NAME) if not (p / n).is_file()]
    if missing:
        raise ConfigError(f"{str(p)!r} is not a run folder: missing {', '.join(missing)}")
    return p
