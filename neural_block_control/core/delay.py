"""The actuation delay as a controller sees it (docs/delay.md [D1], and the reference between
samples that [D6] aims at).

Command u(k) is computed from the state sampled at k T and starts to act at k T + d; the
previous command acts until then. With d = (m + alpha) T, m whole samples and a fraction
0 <= alpha < 1, the torque over sample j is u(j-m-1) on [jT, jT + alpha T) and u(j-m) on
[jT + alpha T, (j+1) T), so its mean is

    u_bar(j) = alpha u(j-m-1) + (1 - alpha) u(j-m)                                   [D1]

`CommandHistory` keeps the commands still needed for that, `preview_at` evaluates the
reference between its samples (the delay-aware law aims at instants k T + d + i T).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

#: a delay within this fraction of a sample of a whole number of samples is taken as whole
WHOLE = 1e-9


@dataclass(frozen=True)
class DelaySplit:
    """d = (m + alpha) T."""

    delay: float
    sample_time: float
    m: int
    alpha: float

    @classmethod
    def of(cls, delay: float, sample_time: float) -> "DelaySplit":
        if not (math.isfinite(delay) and delay >= 0.0):
            raise ValueError(f"expected_delay: {delay!r} must be a finite number >= 0")
        if not (math.isfinite(sample_time) and sample_time > 0.0):
            raise ValueError(f"sample_time: {sample_time!r} must be a finite number > 0")
        samples = delay / sample_time
        m = int(math.floor(samples + WHOLE))
        alpha = samples - m
        if abs(alpha) < WHOLE:
            alpha = 0.0
        return cls(float(delay), float(sample_time), m, alpha)

    @property
    def preview_points(self) -> int:
        """Reference points the law needs: x_d at k .. k + 2 + m, and one more when the
        instants it aims at fall between samples (alpha > 0)."""
        return 3 + self.m + (1 if self.alpha > 0.0 else 0)


class CommandHistory:
    """u(k-1), u(k-2), ..., u(k-m-1): the commands sent that act over the next samples."""

    def __init__(self, split: DelaySplit) -> None:
        self.split = split
        self._u = [0.0] * (split.m + 1)   # _u[i] = u(k-1-i)

    def reset(self) -> None:
        self._u = [0.0] * len(self._u)

    def before(self, i: int) -> float:
        """u(k-i), i >= 1 (zero before the first command)."""
        return self._u[i - 1]

    def push(self, u: float) -> None:
        """u(k) was sent: it becomes u(k-1) of the next sample."""
        self._u.insert(0, float(u))
        self._u.pop()

    def replace_last(self, u: float) -> None:
        """The command sent at k was not the one pushed (a guard bounded it, core/guards.py):
        u(k-1) of the next sample is this one."""
        self._u[0] = float(u)

    def hold(self, samples: int) -> None:
        """Samples went by without a command (lost states): the actuator held the last one."""
        for _ in range(min(samples, len(self._u))):
            self.push(self._u[0])

    def mean_over(self, j: int) -> float:
        """u_bar(k+j) of [D1] for j <= m (uses only commands sent before u(k) when j < m);
        j = m needs u(k): use `mean_with`."""
        s = self.split
        return s.alpha * self.before(s.m + 1 - j) + (1.0 - s.alpha) * self.before(s.m - j)

    def mean_with(self, u: float) -> float:
        """u_bar(k) of [D1] once u(k) is known: the torque really applied over sample k."""
        s = self.split
        newer = u if s.m == 0 else self.before(s.m)
        return s.alpha * self.before(s.m + 1) + (1.0 - s.alpha) * newer


def preview_at(preview: Sequence[float], index: float) -> float:
    """x_d at the fractional sample index `index` (0 = the preview's first point): the
    quadratic through the three samples around it (a sample itself when it falls on one).
    The error is below T^3 |x_d'''| / 15, nanoradians for the paper's references."""
    j = int(math.floor(index + WHOLE))
    if abs(index - j) < WHOLE and 0 <= j < len(preview):
        return float(preview[j])
    first = max(0, min(j, len(preview) - 3))
    t = index - first
    y0, y1, y2 = preview[first], preview[first + 1], preview[first + 2]
    return y0 * (t - 1.0) * (t - 2.0) / 2.0 - y1 * t * (t - 2.0) + y2 * t * (t - 1.0) / 2.0
