"""Joint velocity for the controller: the measured one, or (as in the paper, which has only
encoders) the backward difference of the (quantized) position, (q(k) - q(k-1)) / T.

Under an actuation delay the delay-aware law does not take either as it is: it observes the
velocity at the sample instant from the identifier's prediction and the measurement
(`observed_velocity`; for the backward difference, which is the mean velocity over the last
sample, through `trapezoid_velocity`), docs/delay.md "The velocity"."""
from __future__ import annotations

import math

VELOCITY_SOURCES = ("measured", "difference")
#: what the PID's derivative term differentiates (core/controllers.py PIDGains.derivative)
PID_DERIVATIVES = ("error", "velocity")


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


def trapezoid_velocity(difference: float, previous: float) -> float:
    """The velocity at k T whose trapezoid with the previous estimate equals the backward
    difference, the mean velocity over the sample (docs/delay.md [D7]): 2 dq_diff - dq(k-1).
    Alone it has a pole at z = -1; the observer [D8] with gain 1/2 places it at 0."""
    return 2.0 * difference - previous


def observed_velocity(prediction: float, measurement: float, gain: float) -> float:
    """chi2 = x2 + L (nu - x2): the identifier's velocity prediction for this sample,
    corrected by the measurement nu with gain L in (0, 1] (docs/delay.md [D8])."""
    return prediction + gain * (measurement - prediction)
