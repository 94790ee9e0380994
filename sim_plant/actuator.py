"""The simulated actuators' timing: when a command starts to act on the arm.

On a real arm a torque command does not act at the sample instant it answers: the
computation, the transport and the drive's cycle delay it, and the drive holds the previous
torque until the new one arrives. `DelayLine` keeps, per joint, the commands on their way
with the time each one starts to act, and turns them into the piecewise-constant torque of
one sample that `ArmPlant.step_piecewise` integrates. With every command acting at its own
sample instant (no delay) a sample has one segment, and the plant's zero-order hold is
unchanged bit for bit.

Times are seconds on the plant's clock: simulated time in lockstep (command k, delay d: acts
at k T + d, so the result is deterministic), wall time since the first sample in realtime
(arrival time plus the declared actuation delay).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

#: switch times this close to a sample boundary are on it (s)
EPSILON = 1e-12


class DelayLine:
    """Per joint: the torque it holds and the commands queued to act later."""

    def __init__(self, joints: int, sample_time: float, initial: Sequence[float] | None = None) -> None:
        if joints < 1:
            raise ValueError(f"joints = {joints!r}: must be >= 1")
        if not (math.isfinite(sample_time) and sample_time > 0.0):
            raise ValueError(f"sample_time = {sample_time!r}: must be a finite number > 0")
        self.sample_time = float(sample_time)
        held = [0.0] * joints if initial is None else [float(x) for x in initial]
        if len(held) != joints:
            raise ValueError(f"initial = {initial!r}: must have {joints} values")
        self.held = held
        self._queue: list[list[tuple[float, float]]] = [[] for _ in range(joints)]

    def push(self, joint: int, act_at: float, tau: float) -> None:
        """Command `tau` for `joint` starts to act at time `act_at`. The actuator takes the
        newest command: a queued one that would act at or after `act_at` is replaced."""
        if not (math.isfinite(act_at) and math.isfinite(tau)):
            raise ValueError(f"push({joint}, {act_at!r}, {tau!r}): time and torque must be finite")
        queue = self._queue[joint]
        while queue and queue[-1][0] >= act_at - EPSILON:
            queue.pop()
        queue.append((float(act_at), float(tau)))

    def pending(self, joint: int) -> int:
        """Commands of `joint` that have not started to act yet."""
        return len(self._queue[joint])

    def segments(self, t0: float) -> list[tuple[float, list[float]]]:
        """The torque over the sample [t0, t0 + T) as [(offset from t0, torques)], first
        offset 0, for ArmPlant.step_piecewise; commands that start to act within it are
        consumed (one due before t0 acts from t0)."""
        end = t0 + self.sample_time - EPSILON
        held = list(self.held)
        switches: dict[float, dict[int, float]] = {}
        for joint, queue in enumerate(self._queue):
            while queue and queue[0][0] < end:
                act_at, tau = queue.pop(0)
                offset = act_at - t0
                if offset <= EPSILON:
                    held[joint] = tau
                else:
                    switches.setdefault(offset, {})[joint] = tau
        out = [(0.0, list(held))]
        for offset in sorted(switches):
            for joint, tau in switches[offset].items():
                held[joint] = tau
            out.append((offset, list(held)))
        self.held = held
        return out


class HoldingBrake:
    """An arm's holding brakes, as its drive applies them (docs/hardware_bridge.md, "Holding
    brakes"): on from power-up when the arm has them, released at once, holding again
    `engage_time` after an engagement (a brake that is closing keeps its time; until it holds,
    the arm moves at the torque it is given). Without brakes (`fitted` False) it never holds."""

    def __init__(self, fitted: bool, engage_time: float = 0.05) -> None:
        if not (math.isfinite(engage_time) and engage_time >= 0.0):
            raise ValueError(f"brake_engage_time = {engage_time!r}: must be a finite number >= 0")
        self.fitted = bool(fitted)
        self.engage_time = float(engage_time)
        self._held_from = 0.0 if self.fitted else math.inf   # holds from this time on (inf: released)

    def release(self) -> None:
        self._held_from = math.inf

    def engage(self, t: float) -> None:
        """Closing from t: holding from t + engage_time, unless it is closing or holding already."""
        if self.fitted and self._held_from == math.inf:
            self._held_from = t + self.engage_time

    def holds(self, t: float) -> bool:
        """Whether the brakes hold at time t (a time within EPSILON of the instant counts)."""
        return t >= self._held_from - EPSILON
