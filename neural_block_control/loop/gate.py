"""The plant side's sample clock and what a command's stamp must be (docs/hardware_bridge.md,
"Stamps and samples"). ROS-free: every bridge (the simulated arm, a drive, an adapter) uses
this one implementation.

Sample k has the instant k T (seconds from sample 0) and the stamp k T_ns (integer
nanoseconds). The gate holds the current sample: the newest one whose state went out, whose
commands it collects. A command answers the sample it is stamped with:

    off_grid   the stamp is not k T_ns of any sample                      refused
    future     stamped ahead of the newest published sample                refused
    stale      older than the newest command accepted for the joint, or
               (lockstep) for another sample than the current one, or < 0  refused
    duplicate  the same stamp as the newest accepted (a repeated answer)   ignored
    too_old    older than `max_age` samples (the watchdog's span)          refused
    fresh      the current sample's, arrived before the sample ended       accepted
    late       an earlier sample's, or arrived after the end               accepted

Lockstep (event-driven): the sample is complete when every joint's command for it is in;
the plant integrates then. Realtime (wall clock): a sample ends at (k + 1) T whether or not
its commands came; `ended(now)` says whether the current one has. A late command still acts,
from when it arrives (the backend's zero-order hold keeps the previous torque until then).

Latency = time from the (first) publication of a sample's state to the arrival of its
command, recorded for fresh commands only, as is (realtime) the arrival's offset from the
sample instant, the delay the physics sees; `close()` gives the row of /plant_sim/step_timing
for the sample that ended and moves to the next.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from neural_block_control.loop.stamps import period_ns, sample_index

NAN = math.nan
FRESH = "fresh"
LATE = "late"
DUPLICATE = "duplicate"
FUTURE = "future"
STALE = "stale"
TOO_OLD = "too_old"
OFF_GRID = "off_grid"
#: the verdicts under which a command goes on to the safety layer
ACCEPTED = (FRESH, LATE)
#: a sample end this close after `now` counts as passed (s): the timer's own start is taken
#: a few microseconds after the gate's, so a tick due at (k + 1) T may read a hair earlier
END_TOLERANCE_S = 20e-6


#: the two loops a bridge runs (docs/hardware_bridge.md, "The two loops"): the one list of them
MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class Row:
    """The timing of one closed sample (an entry of /plant_sim/step_timing)."""

    k: int
    latency: tuple[float, ...]   # per joint, s; NaN when its command was late or missing
    late: int                    # joints whose command for k was late or missing
    arrival: tuple[float, ...]   # realtime: s from the instant k T to the fresh command (else NaN)


class StepGate:
    """Sample counter, stamps, the verdict on each command's stamp, completion and deadline."""

    def __init__(self, joints: int, sample_time: float, *, realtime: bool, max_age: int) -> None:
        if joints < 1:
            raise ValueError(f"joints = {joints!r}: must be >= 1")
        if not (math.isfinite(sample_time) and sample_time > 0.0):
            raise ValueError(f"sample_time = {sample_time!r}: must be a finite number > 0")
        if max_age < 1:
            raise ValueError(f"max_age = {max_age!r}: must be >= 1")
        self.joints = joints
        self.sample_time = float(sample_time)
        self.t_ns = period_ns(sample_time)
        self.realtime = realtime
        self.max_age = max_age
        self.k = 0
        self.newest = [-1] * joints          # sample index of the newest accepted command
        self._answered = [False] * joints    # a fresh command for the current sample is in
        self._missing = joints
        self._latency = [NAN] * joints
        self._arrival = [NAN] * joints
        self.published_at = 0.0              # when the current sample's state first went out
        self.republished_at = 0.0            # ... and when it last did (lockstep)

    # ---------------------------------------------------------------------------- samples
    def stamp_ns(self, k: int | None = None) -> int:
        """The stamp of sample k (default: the current one), integer nanoseconds."""
        return (self.k if k is None else k) * self.t_ns

    def instant(self, k: int | None = None) -> float:
        """The instant of sample k (default: the current one), s from sample 0."""
        return (self.k if k is None else k) * self.sample_time

    def published(self, now: float, *, again: bool = False) -> None:
        """The current sample's state went out at `now` (again: re-published, latency still
        counts from the first time)."""
        if not again:
            self.published_at = now
        self.republished_at = now

    def ended(self, now: float) -> bool:
        """Realtime: the current sample's period is over at `now` (s from sample 0)."""
        return (self.k + 1) * self.sample_time <= now + END_TOLERANCE_S

    # ---------------------------------------------------------------------------- commands
    def classify(self, joint: int, stamp_ns: int, now: float) -> str:
        """The verdict on a command for `joint` stamped `stamp_ns`, received at `now`; an
        accepted one (fresh or late) becomes the joint's newest."""
        k = sample_index(stamp_ns, self.t_ns)
        if stamp_ns != k * self.t_ns:
            return OFF_GRID
        if k > self.k:
            return FUTURE
        if k < 0:
            return STALE
        newest = self.newest[joint]
        if k == newest:
            return DUPLICATE
        if k < newest or (not self.realtime and k != self.k):
            return STALE
        if self.k - k > self.max_age:
            return TOO_OLD
        self.newest[joint] = k
        in_time = not self.realtime or now < (k + 1) * self.sample_time
        if k == self.k and in_time:
            self._answered[joint] = True
            self._missing -= 1
            self._latency[joint] = now - self.published_at
            if self.realtime:
                self._arrival[joint] = now - k * self.sample_time
            return FRESH
        return LATE

    def complete(self) -> bool:
        """Every joint's command for the current sample is in (lockstep integrates now)."""
        return self._missing == 0

    def waiting(self) -> list[int]:
        """The joints whose command for the current sample is not in."""
        return [i for i, done in enumerate(self._answered) if not done]

    def close(self) -> Row:
        """The current sample is over: its timing row; the next sample becomes current."""
        row = Row(self.k, tuple(self._latency), self._missing, tuple(self._arrival))
        n = self.joints
        self.k += 1
        self._answered, self._missing, self._latency, self._arrival = [False] * n, n, [NAN] * n, [NAN] * n
        return row
