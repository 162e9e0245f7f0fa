"""External axial load profiles F(t) on the rotor, N.

Sign: F(t) enters the rotor's equation as ``m y'' = F_film - m g + F(t)``, so a
negative F pushes the disk towards the bearing (closes the gap), like the weight.

Profiles (``kind`` selects one; keys carry their unit):

* ``paper``: ``F = A_D sin(w t/10 + pi/2) sin(w t/5 + pi/2) - A_D`` (Babin et al.),
  ``amplitude_N`` = A_D, w the shaft speed (``speed_rad_s``, default the model's).
  It ranges over ``[-2 A_D, 0]`` and starts at 0.
* ``step``: ``offset_N`` before ``step_time_s``, ``offset_N + amplitude_N`` after.
* ``sine``: ``offset_N + amplitude_N sin(2 pi frequency_Hz t + phase_rad)``.
* ``csv``: a file with a header line naming columns ``t_s`` and ``force_N``; linear
  interpolation between rows, the end values held outside.
* ``constant``: ``force_N`` at all times.

Each profile evaluates scalar (``profile(t)``) and vectorised
(``profile.evaluate(t_array)``), and exposes ``code``/``params``/``table_t``/
``table_f`` for :func:`load_at`, the numba kernel the simulated rig calls inside
its integrator.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal, Union

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, field_validator

from drivers.errors import DriverError

LOAD_CONSTANT, LOAD_PAPER, LOAD_STEP, LOAD_SINE, LOAD_CSV = 0, 1, 2, 3, 4


class LoadFileError(DriverError, ValueError):
    """A load profile file is missing or malformed (the message names file and line)."""


class _Load(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PaperLoad(_Load):
    """The paper's load: A_D sin(w t/10 + pi/2) sin(w t/5 + pi/2) - A_D."""

    kind: Literal["paper"] = "paper"
    amplitude_N: float = Field(50.0, ge=0, le=1e6, description="A_D, N")
    speed_rad_s: float | None = Field(None, ge=0, le=1e5, description="w, rad/s (default: the shaft speed)")


class StepLoad(_Load):
    kind: Literal["step"] = "step"
    step_time_s: float = Field(0.1, ge=0, description="time of the step, s")
    amplitude_N: float = Field(-50.0, ge=-1e9, le=1e9, description="height of the step, N")
    offset_N: float = Field(0.0, ge=-1e9, le=1e9, description="force before the step, N")


class SineLoad(_Load):
    kind: Literal["sine"] = "sine"
    amplitude_N: float = Field(10.0, ge=-1e9, le=1e9, description="amplitude, N")
    frequency_Hz: float = Field(10.0, ge=0, le=1e5, description="frequency, Hz")
    offset_N: float = Field(0.0, ge=-1e9, le=1e9, description="mean force, N")
    phase_rad: float = Field(0.0, description="phase at t = 0, rad")


class CsvLoad(_Load):
    kind: Literal["csv"] = "csv"
    path: str = Field(..., description="CSV file with columns t_s, force_N")

    @field_validator("path")
    @classmethod
    def _exists(cls, v: str) -> str:
        if not Path(v).expanduser().is_file():
            raise ValueError(f"load.path = {v!r}: no such file")
        return v


class ConstantLoad(_Load):
    kind: Literal["constant"] = "constant"
    force_N: float = Field(0.0, ge=-1e9, le=1e9, description="force, N")


LoadConfig = Annotated[
    Union[PaperLoad, StepLoad, SineLoad, CsvLoad, ConstantLoad], Field(discriminator="kind")
]
_ADAPTER: TypeAdapter = TypeAdapter(LoadConfig)


def parse_load(config: "LoadConfig | dict | None") -> BaseModel:
    """Validate a load configuration (a mapping with ``kind``); default: the paper's, A_D = 50 N."""
    if config is None:
        return PaperLoad()
    if isinstance(config, BaseModel):
        return config
    return _ADAPTER.validate_python(config)


def read_load_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and forces (N) of a load CSV file (header ``t_s,force_N``, any column order).

    Raises:
        LoadFileError: missing file, missing columns, a non-numeric or non-finite
            value (with its line), fewer than one row, or times not increasing.
    """
    p = Path(path).expanduser()
    try:
        lines = p.read_text().splitlines()
    except OSError as exc:
        raise LoadFileError(f"load profile {str(p)!r}: cannot read ({exc})") from exc
    rows = [(n, ln) for n, ln in enumerate(lines, 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise LoadFileError(f"load profile {str(p)!r}: empty file; expected a header 't_s,force_N' and rows")
    head_no, head = rows[0]
    cols = [c.strip() for c in head.split(",")]
    if "t_s" not in cols or "force_N" not in cols:
        raise LoadFileError(
            f"load profile {str(p)!r} line {head_no}: header {head!r} must name the columns 't_s' and 'force_N'"
        )
    it, iff = cols.index("t_s"), cols.index("force_N")
    t, f = [], []
    for n, ln in rows[1:]:
        parts = [c.strip() for c in ln.split(",")]
        if len(parts) != len(cols):
            raise LoadFileError(f"load profile {str(p)!r} line {n}: {len(parts)} fields, header has {len(cols)}")
        try:
            tv, fv = float(parts[it]), float(parts[iff])
        except ValueError:
            raise LoadFileError(f"load profile {str(p)!r} line {n}: not a number in {ln!r}") from None
        if not (math.isfinite(tv) and math.isfinite(fv)):
            raise LoadFileError(f"load profile {str(p)!r} line {n}: non-finite value in {ln!r}")
        t.append(tv)
        f.append(fv)
    if not t:
        raise LoadFileError(f"load profile {str(p)!r}: no data rows after the header")
    ta = np.array(t)
    if np.any(np.diff(ta) <= 0):
        bad = int(np.argmax(np.diff(ta) <= 0)) + 1
        raise LoadFileError(
            f"load profile {str(p)!r}: t_s must increase strictly, row {bad + 1} has t_s = {ta[bad]} "
            f"after {ta[bad - 1]}"
        )
    return ta, np.array(f)


@njit(cache=True)
def load_at(code: int, params: np.ndarray, table_t: np.ndarray, table_f: np.ndarray, t: float) -> float:
    """External load at time t (s), N (numba; see :class:`LoadProfile`)."""
    if code == LOAD_PAPER:
        a = params[0]
        w = params[1]
        return a * math.sin(w * t / 10.0 + 0.5 * math.pi) * math.sin(w * t / 5.0 + 0.5 * math.pi) - a
    if code == LOAD_STEP:
        return params[2] + (params[1] if t >= params[0] else 0.0)
    if code == LOAD_SINE:
        return params[2] + params[0] * math.sin(2.0 * math.pi * params[1] * t + params[3])
    if code == LOAD_CSV:
        n = table_t.size
        if t <= table_t[0]:
            return table_f[0]
        if t >= table_t[n - 1]:
            return table_f[n - 1]
        i = np.searchsorted(table_t, t) - 1
        s = (t - table_t[i]) / (table_t[i + 1] - table_t[i])
        return table_f[i] + s * (table_f[i + 1] - table_f[i])
    return params[0]


class LoadProfile:
    """An external load profile, ready to evaluate.

    Args:
        config: a load configuration (mapping with ``kind``, or one of the models).
        speed_rad_s: the shaft speed, rad/s (the paper's profile's w by default).
    """

    def __init__(self, config: "LoadConfig | dict | None" = None, speed_rad_s: float = 500.0) -> None:
        cfg = parse_load(config)
        self.config = cfg
        self.table_t = np.zeros(1)
        self.table_f = np.zeros(1)
        if isinstance(cfg, PaperLoad):
            w = speed_rad_s if cfg.speed_rad_s is None else cfg.speed_rad_s
            self.code, self.params = LOAD_PAPER, np.array([cfg.amplitude_N, w])
        elif isinstance(cfg, StepLoad):
            self.code, self.params = LOAD_STEP, np.array([cfg.step_time_s, cfg.amplitude_N, cfg.offset_N])
        elif isinstance(cfg, SineLoad):
            self.code = LOAD_SINE
            self.params = np.array([cfg.amplitude_N, cfg.frequency_Hz, cfg.offset_N, cfg.phase_rad])
        elif isinstance(cfg, CsvLoad):
            self.code, self.params = LOAD_CSV, np.zeros(1)
            self.table_t, self.table_f = read_load_csv(cfg.path)
        else:
            assert isinstance(cfg, ConstantLoad)
            self.code, self.params = LOAD_CONSTANT, np.array([cfg.force_N])

    def __call__(self, t_s: float) -> float:
        """Load at time ``t_s`` (s), N."""
        return load_at(self.code, self.params, self.table_t, self.table_f, float(t_s))

    def evaluate(self, t_s: np.ndarray) -> np.ndarray:
        """Vectorised load at the times ``t_s`` (s), N (numpy, any shape)."""
        t = np.asarray(t_s, dtype=float)
        a = self.params
        if self.code == LOAD_PAPER:
            return a[0] * np.sin(a[1] * t / 10 + np.pi / 2) * np.sin(a[1] * t / 5 + np.pi / 2) - a[0]
        if self.code == LOAD_STEP:
            return a[2] + np.where(t >= a[0], a[1], 0.0)
        if self.code == LOAD_SINE:
            return a[2] + a[0] * np.sin(2 * np.pi * a[1] * t + a[3])
        if self.code == LOAD_CSV:
            return np.interp(t, self.table_t, self.table_f)
        return np.full(t.shape, a[0])
