"""Integer counts on a wire and the volts they stand for: the CAN frames and the binary serial frames.

An input is an unsigned 16-bit count, ``n`` (0..65535) standing for
``input_min_V + n * (input_max_V - input_min_V) / 65535`` volts (0..10 V by default: 153 uV a
count); the valve is a signed 16-bit count, ``n`` (-32767..32767) standing for
``n * valve_full_scale_V / 32767`` volts (10 V by default: 305 uV a count).
"""
from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

INPUT_FULL_COUNT = 65535
VALVE_FULL_COUNT = 32767


class CountScalingConfig(BaseModel):
    """The keys that scale counts to volts: ``input_min_V`` / ``input_max_V`` (volts of input
    counts 0 and 65535) and ``valve_full_scale_V`` (volts of valve count 32767), which must
    cover the valve range ``valve_min_V`` .. ``valve_max_V`` of the output safety keys."""

    model_config = ConfigDict(extra="forbid")

    input_min_V: float = 0.0
    input_max_V: float = 10.0
    valve_full_scale_V: float = Field(default=10.0, gt=0.0)

    @model_validator(mode="after")
    def _scaling(self) -> "CountScalingConfig":
        if not self.input_min_V < self.input_max_V:
            raise ValueError(
                f"input_min_V must be below input_max_V, got {self.input_min_V} V, {self.input_max_V} V"
            )
        lo, hi = getattr(self, "valve_min_V", 0.0), getattr(self, "valve_max_V", 0.0)
        if max(abs(lo), abs(hi)) > self.valve_full_scale_V:
            raise ValueError(
                f"valve range [{lo}, {hi}] V exceeds valve_full_scale_V={self.valve_full_scale_V} V"
            )
        return self

    @property
    def volts_per_count(self) -> float:
        """Volts of one input count, V."""
        return (self.input_max_V - self.input_min_V) / INPUT_FULL_COUNT

    def input_volts(self, counts: np.ndarray) -> np.ndarray:
        """Input counts to volts, V."""
        return self.input_min_V + np.asarray(counts, dtype=float) * self.volts_per_count

    def input_counts(self, volts: np.ndarray) -> list[int]:
        """Volts to the nearest input counts (clamped to 0..65535; halves to even, as numpy's rint).

        Plain Python on purpose: an emulated device calls it for every read, and for six values
        it is several times quicker than the array expression."""
        lo, per = self.input_min_V, self.volts_per_count
        return [min(INPUT_FULL_COUNT, max(0, round((float(v) - lo) / per))) for v in volts]

    def valve_count(self, valve_V: float) -> int:
        """A valve voltage to the nearest valve count (clamped to +-32767)."""
        n = int(round(valve_V / self.valve_full_scale_V * VALVE_FULL_COUNT))
        return max(-VALVE_FULL_COUNT, min(VALVE_FULL_COUNT, n))

    def valve_volts(self, count: int) -> float:
        """A valve count to volts, V."""
        return count * self.valve_full_scale_V / VALVE_FULL_COUNT
