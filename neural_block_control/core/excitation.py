"""A known torque added to a joint controller's command, for an excitation run (`nbc tune
--from-bag`, docs/robots.md "Tuning from a bag").

A reference chirp reaches the torque only through the closed loop: what the regression of
bag/estimate.py then sees is mostly the controller's answer to the arm's own motion, a
function of the state it also regresses on. A torque e(k) that depends on the sample index
alone, never on the state, is what tells the input gains T M^-1 apart from the rest: the arm's
acceleration over sample k answers e(k), and the state at k cannot have anticipated it.

The signal is one period of N = period / T samples, repeated, built once:

- multisine: cosines on the grid w_m = 2 pi m / (N T) inside `band`, joint `index` of
  `joints` taking every joints-th line (m = index mod joints), so over a period no two joints
  share a frequency (their torques are orthogonal); Schroeder phases keep the crest factor low;
- prbs: a pseudo-random +-1 sequence held for the samples of band's upper end (2 pi / (w T)),
  seeded by `index`, so the joints' sequences are uncorrelated.

Either is scaled so that its peak over the period is exactly `fraction` of the joint's
tau_max, and faded in over `fade_time` (the start is a recovery ramp: no step at t = 0). The
controller adds it to the law's output and clips the sum to +-tau_max (core/controllers.py),
so the command never exceeds the limit. ROS-free: the joint controller node and the
in-process runner add the same e(k).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SIGNALS = ("multisine", "prbs")
MAX_FRACTION = 0.5   # of tau_max: the law keeps at least half of the torque range


@dataclass(frozen=True)
class ExcitationSettings:
    """What the schema's excitation.* parameters give (params/schema.py). fraction 0: off."""

    fraction: float = 0.0
    signal: str = "multisine"
    band: tuple[float, float] = (6.0, 250.0)   # rad/s
    index: int = 0          # this joint's share of the grid (multisine) or seed (prbs)
    joints: int = 1         # how many joints share the grid
    period: float = 4.0     # s: the signal repeats after this
    fade_time: float = 0.5  # s: linear fade-in from the first sample

    def __post_init__(self) -> None:
        if not (0.0 <= self.fraction <= MAX_FRACTION):
            raise ValueError(f"excitation.fraction: {self.fraction!r} must be in [0, {MAX_FRACTION}]")
        if self.signal not in SIGNALS:
            raise ValueError(f"excitation.signal: {self.signal!r} must be one of {', '.join(SIGNALS)}")
        low, high = self.band
        if not (0.0 < low < high and math.isfinite(high)):
            raise ValueError(f"excitation.band: {list(self.band)!r} must be [low, high] with 0 < low < high")
        if not (0 <= self.index < self.joints):
            raise ValueError(f"excitation.index: {self.index!r} must be in [0, excitation.joints = {self.joints})")
        if not (self.period > 0.0 and self.fade_time >= 0.0):
            raise ValueError("excitation.period must be > 0 and excitation.fade_time >= 0")

    @property
    def enabled(self) -> bool:
        return self.fraction > 0.0


def multisine_period(settings: ExcitationSettings, sample_time: float) -> np.ndarray:
    """One period of the joint's multisine (module docstring), peak 1."""
    n = max(8, int(round(settings.period / sample_time)))
    w0 = 2.0 * math.pi / (n * sample_time)
    low, high = settings.band
    nyquist = n // 2 - 1
    lines = [m for m in range(max(1, math.ceil(low / w0)), min(nyquist, math.floor(high / w0)) + 1)
             if m % settings.joints == settings.index]
    if not lines:
        raise ValueError(f"excitation: no frequency line of joint {settings.index} of {settings.joints} in "
                         f"band {list(settings.band)} rad/s with period {settings.period} s (spacing {w0:.3g} rad/s)")
    m = np.array(lines, dtype=float)
    count = m.size
    phases = -math.pi * np.arange(count) * (np.arange(count) + 1) / count   # Schroeder
    k = np.arange(n)
    table = np.cos(2.0 * math.pi * np.outer(k, m) / n + phases).sum(axis=1)
    return table / np.max(np.abs(table))


def prbs_period(settings: ExcitationSettings, sample_time: float) -> np.ndarray:
    """One period of the joint's held pseudo-random binary sequence (module docstring), +-1."""
    n = max(8, int(round(settings.period / sample_time)))
    hold = max(1, int(round(2.0 * math.pi / (settings.band[1] * sample_time))))
    rng = np.random.default_rng(1009 + settings.index)
    bits = rng.choice((-1.0, 1.0), size=-(-n // hold))
    return np.repeat(bits, hold)[:n]


class TorqueExcitation:
    """e(k), the torque added at sample k: a function of k alone (never of the state)."""

    def __init__(self, settings: ExcitationSettings, tau_max: float, sample_time: float) -> None:
        self.settings = settings
        self.amplitude = settings.fraction * tau_max   # N m: the peak of e
        if settings.enabled:
            make = multisine_period if settings.signal == "multisine" else prbs_period
            self._table = [float(x) for x in make(settings, sample_time)]
        else:
            self._table = [0.0]
        self._fade = max(1, int(round(settings.fade_time / sample_time)))
        self._k0 = 0

    def fade_in_from(self, k0: int) -> None:
        """Fade in again from sample k0, 0 before it (the law restarted there, armed again:
        docs/hardware_bridge.md, "Re-arming"); the signal itself stays a function of k."""
        self._k0 = k0

    def __call__(self, k: int) -> float:
        """The torque of sample k (N m); |e(k)| <= amplitude, and 0 before the first sample."""
        n = k - self._k0
        if n < 0 or not self.amplitude:
            return 0.0
        envelope = 1.0 if n >= self._fade else (n + 1) / self._fade
        return self.amplitude * envelope * self._table[k % len(self._table)]


OFF = ExcitationSettings()
