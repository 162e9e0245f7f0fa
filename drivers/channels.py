"""The channel map: raw volts of every channel to SI and back.

Every backend speaks volts; the channel map is the one place that knows what a
volt means on each channel. It is shared by hardware and simulation so that
calibration, estimation and safety run the same code everywhere.

Calibration scheme (one per channel, configuration keys in brackets):

* ``kind = "linear"``: ``SI = gain * V + offset``. ``gain`` is in SI units per
  volt, ``offset`` in SI units; ``unit`` names the SI unit (a gap probe:
  ``unit = "m"``, ``gain = 50e-6`` m/V).
* ``kind = "polynomial"``: ``SI = sum_k coefficients[k] * V**k`` (ascending
  powers, ``coefficients[0]`` is the SI value at 0 V). It must be strictly
  monotonic over ``[min_V, max_V]`` so that it can be inverted.
* ``min_V``, ``max_V``: the valid raw voltage range of the channel (the sensor's
  output span); :meth:`ChannelMap.in_range` flags samples outside it.

The SI unit of each channel is fixed (gap ``m``, supply pressure ``Pa`` gauge,
inflow temperature ``degC``, valve ``V``); the ``unit`` key is checked against it
so a calibration written in micrometres or bar is refused instead of silently
scaled wrong.

The hot path (:meth:`ChannelMap.to_si`, called every control tick) uses only
precomputed numpy arrays: no pydantic, no Python loop over channels.
"""
from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.base import INPUT_CHANNELS, SafeStateConfig, as_config
from drivers.errors import CalibrationError

#: SI unit of every channel (inputs in :data:`INPUT_CHANNELS` order, then the valve).
CHANNEL_UNITS: dict[str, str] = {
    "gap_1": "m",
    "gap_2": "m",
    "gap_3": "m",
    "gap_4": "m",
    "supply_pressure": "Pa",
    "inflow_temperature": "degC",
    "valve": "V",
}

# Points on which a polynomial's derivative is checked for a sign change. A
# calibration polynomial is low order (<= 5 in practice), so 2001 points over
# the range cannot miss a wiggle that matters.
_MONOTONIC_CHECK_POINTS = 2001


class ChannelConfig(BaseModel):
    """Calibration and valid raw range of one channel.

    Keys: ``kind`` ("linear" | "polynomial"), ``unit`` (SI unit of the channel),
    ``gain`` (SI unit per V, linear only), ``offset`` (SI unit, linear only),
    ``coefficients`` (SI unit per V**k, ascending powers, polynomial only),
    ``min_V`` / ``max_V`` (valid raw range, V).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["linear", "polynomial"] = "linear"
    unit: str
    gain: float | None = Field(default=None, description="SI unit per volt (linear)")
    offset: float = Field(default=0.0, description="SI value at 0 V (linear)")
    coefficients: list[float] | None = Field(
        default=None, description="ascending powers: SI = sum c_k V^k (polynomial)"
    )
    min_V: float = Field(default=0.0, description="lowest valid raw voltage, V")
    max_V: float = Field(default=10.0, description="highest valid raw voltage, V")

    @model_validator(mode="after")
    def _check(self) -> "ChannelConfig":
        if not (math.isfinite(self.min_V) and math.isfinite(self.max_V)):
            raise ValueError(f"min_V and max_V must be finite, got min_V={self.min_V}, max_V={self.max_V}")
        if not self.min_V < self.max_V:
            raise ValueError(
                f"min_V must be below max_V, got min_V={self.min_V} V, max_V={self.max_V} V"
            )
        if self.kind == "linear":
            if self.coefficients is not None:
                raise ValueError("coefficients is only allowed with kind = 'polynomial'")
            if self.gain is None:
                raise ValueError("gain is required with kind = 'linear' (SI unit per V)")
            if not math.isfinite(self.gain) or self.gain == 0.0:
                raise ValueError(f"gain must be finite and non-zero, got gain={self.gain}")
            if not math.isfinite(self.offset):
                raise ValueError(f"offset must be finite, got offset={self.offset}")
        else:
            if self.gain is not None or self.offset != 0.0:
                raise ValueError(
                    "gain/offset are only allowed with kind = 'linear'; "
                    "put them in coefficients = [offset, gain, ...]"
                )
            c = self.coefficients
            if c is None or len(c) < 2:
                raise ValueError(
                    f"coefficients needs at least 2 entries (ascending powers), got {c}"
                )
            if not all(math.isfinite(x) for x in c):
                raise ValueError(f"coefficients must be finite, got {c}")
            _check_monotonic(c, self.min_V, self.max_V)
        return self

    def as_coefficients(self) -> list[float]:
        """The calibration as ascending polynomial coefficients (SI per V**k)."""
        if self.kind == "linear":
            assert self.gain is not None
            return [self.offset, self.gain]
        assert self.coefficients is not None
        return list(self.coefficients)


def _check_monotonic(c: list[float], lo: float, hi: float) -> None:
    """Raise ValueError if the polynomial ``c`` is not strictly monotonic on [lo, hi]."""
    v = np.linspace(lo, hi, _MONOTONIC_CHECK_POINTS)
    d = np.polynomial.polynomial.polyval(v, np.polynomial.polynomial.polyder(c))
    scale = np.max(np.abs(d))
    if scale == 0.0:
        raise ValueError(f"coefficients {c} give a constant calibration over [{lo}, {hi}] V")
    # A derivative that touches zero (relative to its largest value) makes the
    # inverse ill-conditioned as well as ambiguous: refuse it too.
    if np.all(d > 1e-9 * scale) or np.all(d < -1e-9 * scale):
        return
    sign = np.sign(d[0]) or 1.0
    bad = v[np.argmax(d * sign <= 1e-9 * scale)]
    raise ValueError(
        f"coefficients {c} are not strictly monotonic over [min_V, max_V] = [{lo}, {hi}] V "
        f"(slope changes sign or vanishes near {bad:.4g} V), so the calibration cannot be inverted"
    )


def _linear(unit: str, gain: float, min_V: float = 0.0, max_V: float = 10.0) -> ChannelConfig:
    return ChannelConfig(kind="linear", unit=unit, gain=gain, offset=0.0, min_V=min_V, max_V=max_V)


# Defaults: eddy-current gap probes 0..10 V over 0..500 um; supply pressure
# transducer 0..10 V over 0..100 kPa gauge (the rig's supply pressures are tens
# of kPa, so a 1 MPa transducer would waste most of its resolution); inflow
# temperature 0..10 V over 0..100 degC; valve: the command is the DAQ voltage.
def _gap() -> ChannelConfig:
    return _linear("m", 50e-6)


class ChannelMapConfig(BaseModel):
    """Calibration of every channel of the rig (one :class:`ChannelConfig` each).

    The input channels are those of :data:`drivers.base.INPUT_CHANNELS`; ``valve``
    maps the commanded valve voltage to the DAQ output voltage (identity by
    default, for an amplifier between DAQ and valve set its gain). The pump is a
    discrete output and has no calibration (its line polarity is a backend key).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    gap_1: ChannelConfig = Field(default_factory=_gap)
    gap_2: ChannelConfig = Field(default_factory=_gap)
    gap_3: ChannelConfig = Field(default_factory=_gap)
    gap_4: ChannelConfig = Field(default_factory=_gap)
    supply_pressure: ChannelConfig = Field(default_factory=lambda: _linear("Pa", 1e4))
    inflow_temperature: ChannelConfig = Field(default_factory=lambda: _linear("degC", 10.0))
    valve: ChannelConfig = Field(default_factory=lambda: _linear("V", 1.0, -10.0, 10.0))

    @model_validator(mode="before")
    @classmethod
    def _complete_channels(cls, data: Any) -> Any:
        # A channel given in part, without its unit (``--set channels.gap_1.max_V=1.2``),
        # keeps the rest of its default calibration; one that names its unit is a whole
        # calibration of its own and must be complete.
        if not isinstance(data, dict):
            return data
        out = dict(data)
        for name, field in cls.model_fields.items():
            given = out.get(name)
            if isinstance(given, dict) and "unit" not in given:
                base = field.default_factory().model_dump()  # type: ignore[misc]
                if given.get("kind", base["kind"]) != base["kind"]:
                    base = {"unit": base["unit"], "min_V": base["min_V"], "max_V": base["max_V"]}
                out[name] = {**base, **given}
        return out

    @model_validator(mode="after")
    def _check_units(self) -> "ChannelMapConfig":
        for name, unit in CHANNEL_UNITS.items():
            got = getattr(self, name).unit
            if got != unit:
                raise ValueError(
                    f"{name}.unit must be {unit!r} (SI inside the code), got {got!r}; "
                    f"scale gain/coefficients to {unit} instead"
                )
        return self


class ChannelMap:
    """Vectorised calibration of every input channel, and of the valve output.

    Arrays are in :data:`INPUT_CHANNELS` order, shape ``(6,)``: gaps in m, supply
    pressure in Pa gauge, inflow temperature in degC.
    """

    __slots__ = (
        "config", "names", "units", "min_V", "max_V", "_gain", "_offset", "_all_linear",
        "_coef", "_poly_idx", "_dcoef", "_valve", "_valve_coef", "_valve_dcoef", "_valve_lo",
        "_valve_hi",
    )

    def __init__(self, config: ChannelMapConfig | dict | None = None) -> None:
        config = as_config(ChannelMapConfig, config)
        self.config = config
        chans = [getattr(config, n) for n in INPUT_CHANNELS]
        self.names: tuple[str, ...] = INPUT_CHANNELS
        self.units: tuple[str, ...] = tuple(c.unit for c in chans)
        self.min_V = np.array([c.min_V for c in chans], dtype=float)
        self.max_V = np.array([c.max_V for c in chans], dtype=float)
        coefs = [c.as_coefficients() for c in chans]
        order = max(len(c) for c in coefs)
        # Coefficient matrix padded with zeros: row i holds channel i's
        # ascending powers, so Horner's scheme runs over all channels at once.
        self._coef = np.zeros((len(chans), order))
        for i, c in enumerate(coefs):
            self._coef[i, : len(c)] = c
        self._all_linear = order == 2
        self._offset = self._coef[:, 0].copy()
        self._gain = self._coef[:, 1].copy()
        self._poly_idx = np.array([i for i, c in enumerate(chans) if c.kind == "polynomial"], dtype=int)
        self._dcoef = self._coef[:, 1:] * np.arange(1, order)
        self._valve = config.valve
        self._valve_coef = np.array([config.valve.as_coefficients()], dtype=float)
        self._valve_dcoef = self._valve_coef[:, 1:] * np.arange(1, self._valve_coef.shape[1])
        self._valve_lo = np.array([config.valve.min_V])
        self._valve_hi = np.array([config.valve.max_V])

    @classmethod
    def default(cls) -> "ChannelMap":
        """The default calibration (see :class:`ChannelMapConfig`)."""
        return cls(ChannelMapConfig())

    # --- arrays for compiled code ------------------------------------------
    @property
    def coefficients(self) -> np.ndarray:
        """Calibration polynomials of the inputs, ascending powers, shape (6, K) (SI per V**k)."""
        return self._coef

    @property
    def valve_coefficients(self) -> np.ndarray:
        """Valve channel polynomial DAQ volts -> valve volts, ascending powers."""
        return self._valve_coef[0]

    # --- inputs -----------------------------------------------------------
    def to_si(self, volts: np.ndarray) -> np.ndarray:
        """Raw volts, shape (6,), to SI values, shape (6,) (m, Pa gauge, degC)."""
        if self._all_linear:
            return volts * self._gain + self._offset
        c = self._coef
        acc = c[:, -1] * volts
        for k in range(c.shape[1] - 2, 0, -1):
            acc += c[:, k]
            acc *= volts
        return acc + c[:, 0]

    def to_volts(self, si: np.ndarray) -> np.ndarray:
        """SI values, shape (6,), to the raw volts that produce them (inverse of :meth:`to_si`).

        Linear channels invert exactly, also outside ``[min_V, max_V]`` (a
        simulated sensor saturates in its own ADC model, not here). Polynomial
        channels are inverted by safeguarded Newton iteration on ``[min_V, max_V]``,
        where they are monotonic; beyond the ends they extrapolate linearly with
        the end slope. Accuracy: the returned volts reproduce ``si`` through
        :meth:`to_si` to 1e-12 relative to the channel's SI span.
        """
        si = np.asarray(si, dtype=float)
        v = (si - self._offset) / self._gain
        if self._poly_idx.size:
            idx = self._poly_idx
            v[idx] = self._invert_poly(idx, si[idx])
        return v

    def _invert_poly(self, idx: np.ndarray, target: np.ndarray) -> np.ndarray:
        return _invert_poly(
            self._coef[idx], self._dcoef[idx], self.min_V[idx], self.max_V[idx], target,
            [self.names[i] for i in idx],
        )

    def in_range(self, volts: np.ndarray) -> np.ndarray:
        """Per channel: is the raw voltage inside ``[min_V, max_V]``? (NaN is not.)"""
        return (volts >= self.min_V) & (volts <= self.max_V)

    # --- valve output -----------------------------------------------------
    def valve_to_volts(self, valve_V: float) -> float:
        """Commanded valve voltage, V, to the DAQ output voltage, V (identity by default)."""
        c = self._valve_coef
        if c.shape[1] == 2:
            return (valve_V - c[0, 0]) / c[0, 1]
        return float(
            _invert_poly(c, self._valve_dcoef, self._valve_lo, self._valve_hi,
                         np.array([valve_V], dtype=float), ["valve"])[0]
        )

    def valve_from_volts(self, volts: float) -> float:
        """DAQ output voltage, V, to the valve voltage it commands, V."""
        return float(_horner(self._valve_coef, np.array([volts], dtype=float))[0])

    @property
    def valve_range_V(self) -> tuple[float, float]:
        """Valid DAQ output voltage range of the valve channel, V."""
        return (self._valve.min_V, self._valve.max_V)


def _horner(c: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Evaluate row-wise polynomials ``c`` (n, K) ascending powers at ``v`` (n,)."""
    acc = c[:, -1].copy()
    for k in range(c.shape[1] - 2, -1, -1):
        acc = acc * v + c[:, k]
    return acc


def _invert_poly(
    c: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray, target: np.ndarray,
    names: list[str],
) -> np.ndarray:
    """Invert row-wise monotonic polynomials ``c`` (derivatives ``d``) at ``target``.

    Safeguarded Newton on the bracket ``[lo, hi]``; linear extrapolation with the
    end slope beyond it.
    """
    p_lo = _horner(c, lo)
    p_hi = _horner(c, hi)
    increasing = p_hi > p_lo
    span = np.abs(p_hi - p_lo)
    # Beyond the range: linear extrapolation with the end slope.
    below = np.where(increasing, target < p_lo, target > p_lo)
    above = np.where(increasing, target > p_hi, target < p_hi)
    # Bracket [a, b] with p(a) <= target <= p(b) after orienting the polynomial.
    sgn = np.where(increasing, 1.0, -1.0)
    a, b = lo.copy(), hi.copy()
    t = np.clip(target, np.minimum(p_lo, p_hi), np.maximum(p_lo, p_hi))
    v = lo + (t - p_lo) / (p_hi - p_lo) * (hi - lo)  # secant start
    # Stop at 1e-13 of the span, or at the rounding floor of the values
    # themselves when a large offset makes that unreachable.
    tol = np.maximum(1e-13 * span, 8 * np.finfo(float).eps * np.maximum(np.abs(p_lo), np.abs(p_hi)))
    for _ in range(60):
        f = (_horner(c, v) - t) * sgn
        done = np.abs(f) <= tol
        if np.all(done):
            break
        # Shrink the bracket, then take Newton's step, falling back to
        # bisection where Newton would leave the bracket.
        a = np.where(f < 0, v, a)
        b = np.where(f > 0, v, b)
        slope = _horner(d, v) * sgn
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = v - f / slope
        ok = (newton > a) & (newton < b) & np.isfinite(newton)
        v = np.where(done, v, np.where(ok, newton, 0.5 * (a + b)))
    else:  # pragma: no cover - monotonic polynomials converge well before
        raise CalibrationError(
            f"polynomial inverse did not converge for channels "
            f"{names} at SI values {target.tolist()}"
        )
    if np.any(below | above):
        s_lo = _horner(d, lo)
        s_hi = _horner(d, hi)
        v = np.where(below, lo + (target - p_lo) / s_lo, v)
        v = np.where(above, hi + (target - p_hi) / s_hi, v)
    return v


class OutputSafetyConfig(SafeStateConfig):
    """Output limits and safe state shared by the hardware backends' configurations.

    Keys: the :class:`~drivers.base.SafeStateConfig` keys ``safe_valve_voltage_V``
    (valve voltage of the safe state, V: valve volts, as on the simulated rig, in
    ``[control]`` and in the frames) and ``safe_pump_on``; ``valve_min_V`` /
    ``valve_max_V`` (the output, DAQ or device volts, the backend never drives outside,
    V; the application's limiter clamps first, this is the last line of defence).

    The backend drives the output that commands the safe valve voltage through the
    channel map's valve calibration (:meth:`safe_output_V`), as the loop does every tick.
    """

    model_config = ConfigDict(extra="forbid")

    valve_min_V: float = -10.0
    valve_max_V: float = 10.0

    @model_validator(mode="after")
    def _check_outputs(self) -> "OutputSafetyConfig":
        if not self.valve_min_V < self.valve_max_V:
            raise ValueError(
                f"valve_min_V must be below valve_max_V, got valve_min_V={self.valve_min_V} V, "
                f"valve_max_V={self.valve_max_V} V"
            )
        return self

    def safe_output_V(self, channel_map: "ChannelMap | None" = None) -> float:
        """The output voltage, V, that commands ``safe_valve_voltage_V`` (valve volts)
        through ``channel_map``'s valve calibration (identity without a map).

        Raises :class:`CalibrationError` naming the key, its value and the allowed range
        when that output lies outside ``[valve_min_V, valve_max_V]``.
        """
        v = self.safe_valve_voltage_V
        out = v if channel_map is None else channel_map.valve_to_volts(v)
        if not self.valve_min_V <= out <= self.valve_max_V:
            through = "" if out == v else f" needs an output of {out:g} V through the valve calibration, which"
            raise CalibrationError(
                f"safe_valve_voltage_V={v} V{through} is outside the allowed range "
                f"[valve_min_V, valve_max_V] = [{self.valve_min_V}, {self.valve_max_V}] V"
            )
        return out

    def clip_valve(self, valve_V: float, safe_V: float | None = None) -> float:
        """The output ``valve_V`` clamped to ``[valve_min_V, valve_max_V]``, V; NaN goes to
        ``safe_V``, the safe state's output (default: :meth:`safe_output_V` without a map)."""
        if valve_V != valve_V:  # NaN: never write it to hardware
            return self.safe_output_V() if safe_V is None else safe_V
        return min(max(valve_V, self.valve_min_V), self.valve_max_V)
