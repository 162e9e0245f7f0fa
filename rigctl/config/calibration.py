"""Calibration files: one per sensor, with its serial number and date, applied to the channel map.

A rig configuration lists them::

    [calibration]
    files = ["calibration/probe_1.toml", "calibration/probe_2.toml"]   # beside the configuration file

and each file holds one channel's calibration (the keys of a ``[channels.<name>]`` table,
see :mod:`drivers.channels`) with what identifies the sensor::

    channel = "gap_1"
    serial_number = "EC-1042"
    date = 2026-12-01          # a TOML date: when it was calibrated
    kind = "linear"
    unit = "m"
    gain = 50e-6               # m/V
    min_V = 0.0
    max_V = 10.0

The file wins over a ``[channels.<name>]`` table of the configuration; a run folder keeps
a copy of every file used, with its SHA-256 (``session.json``).
"""
from __future__ import annotations

import datetime as dt
import tomllib
from pathlib import Path
from typing import Any

from drivers.channels import CHANNEL_UNITS
from rigctl.config.loading import ConfigError

#: Keys of a calibration file that identify the sensor (the rest is the channel's calibration).
IDENTITY_KEYS = ("channel", "serial_number", "date")


def _resolve(name: str, base: Path | None) -> Path:
    p = Path(name)
    if not p.is_absolute() and base is not None and (base / p).is_file():
        return base / p
    return p


def read_calibration(path: Path) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """``(channel, calibration keys, identity)`` of one calibration file; ConfigError naming the key."""
    if not path.is_file():
        raise ConfigError(f"calibration.files: {str(path)!r} does not exist")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"calibration file {path}: not valid TOML: {e}") from None
    channel = data.get("channel")
    if channel not in CHANNEL_UNITS:
        raise ConfigError(f"calibration file {path}: channel = {channel!r}; allowed: {', '.join(CHANNEL_UNITS)}")
    serial = data.get("serial_number")
    if not isinstance(serial, str) or not serial.strip():
        raise ConfigError(f"calibration file {path}: serial_number = {serial!r}: must name the sensor (a string)")
    date = data.get("date")
    if not isinstance(date, dt.date):
        raise ConfigError(f"calibration file {path}: date = {date!r}: must be a TOML date, e.g. date = 2026-12-01")
    calibration = {k: v for k, v in data.items() if k not in IDENTITY_KEYS}
    return channel, calibration, {"channel": channel, "serial_number": serial, "date": date.isoformat()}


def apply_calibration_files(data: dict[str, Any], base: Path | None) -> dict[str, Any]:
    """The configuration ``data`` with its ``[calibration] files`` put into ``[channels]``.

    Paths are taken beside the configuration file (``base``) first, then as given. The
    resolved paths replace the listed names, so the recorded configuration says which files.
    """
    section = data.get("calibration")
    if not section:
        return data
    files = section.get("files", [])
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise ConfigError(f"calibration.files = {files!r}: must be a list of file names")
    out = dict(data)
    channels = dict(out.get("channels", {}))
    resolved, seen = [], {}
    for name in files:
        path = _resolve(name, base)
        channel, calibration, _ = read_calibration(path)
        if channel in seen:
            raise ConfigError(f"calibration.files: {name!r} and {seen[channel]!r} both calibrate {channel}")
        seen[channel] = name
        channels[channel] = calibration
        resolved.append(str(path.resolve()))
    out["channels"] = channels
    out["calibration"] = {**section, "files": resolved}
    return out


def calibration_copies(files: list[str]) -> dict[str, bytes]:
    """The run folder's copies of the calibration files: ``calibration/<name>`` -> content."""
    return {f"calibration/{Path(f).name}": Path(f).read_bytes() for f in files}
