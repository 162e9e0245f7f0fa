"""Argument checks shared by several commands."""
from __future__ import annotations

from pathlib import Path

from rigctl.config.loading import ConfigError
from drivers.recording import RECORDING_NAME
from rigctl.data.listing import find_run
from rigctl.data.runs import CONFIG_NAME, NotARunError


def locate_run(path: str, root: str = "runs") -> Path:
    """The folder a RUN argument names (a path, or a name or id as ``rigctl runs`` prints it,
    under ``root``), whatever it holds; ConfigError when there is none."""
    p = Path(path)
    if not p.exists():
        try:
            p = find_run(path, root)
        except NotARunError as e:
            raise ConfigError(str(e)) from None
    if not p.is_dir():
        raise ConfigError(f"{str(p)!r} is a file, not a run folder (a run folder holds {RECORDING_NAME} "
                          f"and {CONFIG_NAME})")
    return p


def check_run(path: str, root: str = "runs", need_config: bool = True) -> Path:
    """The run folder named on the command line (a path, or a name or id as ``rigctl runs``
    prints it, under ``root``); ConfigError naming what is wrong with it. ``need_config``:
    the command needs the run's configuration as well as its recording."""
    p = locate_run(path, root)
    needed = (RECORDING_NAME, CONFIG_NAME) if need_config else (RECORDING_NAME,)
    missing = [n for n in needed if not (p / n).is_file()]
    if missing:
        raise ConfigError(f"{str(p)!r} is not a run folder: missing {', '.join(missing)}")
    return p
