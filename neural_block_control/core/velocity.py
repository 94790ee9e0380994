"""Joint velocity for the controller: the measured one, or (as in the paper, which has only
encoders) the backward difference of the (quantized) position, (q(k) - q(k-1)) / T."""
from __future__ import annotations

import math

VELOCITY_SOURCES = ("measured", "difference")


class VelocityEstimator:
    def __init__(self, source: str, sample_time: float) -> None:
        if source not in VELOCITY_SOURCES:
            raise ValueError(f"velocity_source: {source!r} is not one of {', '.join(VELOCITY_SOURCES)}")
        if not (math.isfinite(sample_time) and sample_time > 0.0):
            raise ValueError(f"sample_time: {sample_time!r} must be a finite number > 0")
        self.source = source
        self.sample_time = sample_time
        self._previous: float | None = None

    def reset(self, q0: float) -> None:
        """Start from rest at q0 (the first difference is then taken against q0)."""
        self._previous = float(q0)

    def __call__(self, q: float, dq_measured: float, samples: int = 1) -> float:
        """The velocity at this sample; `samples`: how many periods since the previous call
        (more than 1 when samples were lost: the difference spans all of them)."""
        if self.source == "measured":
            return dq_measured
        previous = q if self._previous is None else self._previous
        self._previous = q
        return (q - previous) / (samples * self.sample_time)
