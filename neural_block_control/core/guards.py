"""Guards around a joint's control law (docs/robustness.md): nothing between a bad sample and
full torque.

- `Plausibility`: every input is checked against the joint's limits from the robot
  description, not only for finiteness. A position outside the joint's range (with a margin),
  a velocity beyond its limit, a jump since the last accepted sample that the velocity limit
  cannot explain: the sample is refused (zero effort, counted, never trained on). The
  reference window gets the same checks.
- `DivergenceMonitor`: the identifier's weights bounded, its covariances capped, and a
  persistent identification error or a persistent saturation flagged; on a flag the
  identifier goes back to its initial weights and covariances.
- `RecoveryRamp`: after a refused stretch, a restart, a gap or a divergence reset, the torque
  moves from what the actuator applies to the law's output at a bounded rate.
- `ReferenceBlend`: and when that recovery finds the joint far from its reference, the law
  re-engages from where the joint is, joining the trajectory smoothly.

Refusal reasons and divergence causes are small integer codes (published as signals) with a
name and a message that says what was wrong.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

#: refusal codes (signal `guard_reason`; 0: accepted), docs/ros_interface.md "Controller signals"
REFUSAL_NAMES = {
    1: "non_finite",            # q (or the measured velocity the law uses) NaN or inf
    2: "position",              # q outside the joint's range
    3: "velocity",              # measured velocity beyond the limit
    4: "jump",                  # q moved more than the velocity limit allows
    5: "reference_short",       # fewer than the 3 preview points x_d(k), x_d(k+1), x_d(k+2)
    6: "reference_non_finite",
    7: "reference_position",
    8: "reference_velocity",    # the preview moves faster than the velocity limit
    9: "reference_jump",        # x_d(k) moved more than the limit allows since the last window
    10: "law",                  # the law's output is not finite
    11: "latched",              # divergence flagged too often: refused until a restart
    12: "suspended",            # the arm does not take commands (its bridge left active)
}
NON_FINITE, POSITION, VELOCITY, JUMP = 1, 2, 3, 4
REFERENCE_SHORT, REFERENCE_NON_FINITE, REFERENCE_POSITION, REFERENCE_VELOCITY, REFERENCE_JUMP = 5, 6, 7, 8, 9
LAW, LATCHED, SUSPENDED = 10, 11, 12

#: divergence causes (signal `divergence`; 0: none)
DIVERGENCE_NAMES = {1: "weights", 2: "identification_error", 3: "velocity_identification_error",
                    4: "saturation"}
WEIGHTS, IDENTIFICATION_ERROR, VELOCITY_IDENTIFICATION_ERROR, SATURATION = 1, 2, 3, 4


#: a mean torque (an impulse over a sample) of commands clamped to a limit can exceed that limit
#: by the rounding of the mean; up to the limit times this it is within the limit
MEAN_TORQUE_TOLERANCE = 1.0 + 1e-9


def within_torque_limit(effort: float, limit: float) -> bool:
    """A reported (mean) torque that clamped commands could have given: False for one beyond
    the limit, and for NaN (unknown either way)."""
    return abs(effort) <= limit * MEAN_TORQUE_TOLERANCE


def _positive(name: str, value: float, *, zero: bool = False) -> None:
    ok = value >= 0.0 if zero else value > 0.0
    if not (math.isfinite(value) and ok):
        raise ValueError(f"{name}: {value!r} must be a finite number {'>=' if zero else '>'} 0")


@dataclass(frozen=True)
class JointLimits:
    """The joint's limits from the robot description (URDF `<limit lower upper velocity>`):
    lower < upper in rad (infinite for a continuous joint), velocity > 0 in rad/s."""

    lower: float
    upper: float
    velocity: float

    def __post_init__(self) -> None:
        if math.isnan(self.lower) or math.isnan(self.upper) or not self.lower < self.upper:
            raise ValueError(f"position limits [{self.lower!r}, {self.upper!r}]: need lower < upper")
        _positive("velocity limit", self.velocity)


@dataclass(frozen=True)
class InputLimits:
    """What a plausible sample is: q within [lower - position_margin, upper + position_margin],
    |dq| <= (1 + velocity_margin) velocity, and |q(k) - q(j)| <= that velocity (k - j) T +
    jump_margin since the last accepted sample j. The margins leave room for overshoot past a
    soft limit, measured velocity noise and encoder quantization."""

    limits: JointLimits
    position_margin: float = 0.1
    velocity_margin: float = 0.5
    jump_margin: float = 0.01

    def __post_init__(self) -> None:
        for name in ("position_margin", "velocity_margin", "jump_margin"):
            _positive(name, getattr(self, name), zero=True)


class Plausibility:
    """Checks one joint's samples (state and reference window) against InputLimits. A sample
    `sample` finds plausible (or one given to `accept`) is the one the next jump checks
    compare with."""

    def __init__(self, settings: InputLimits, sample_time: float) -> None:
        _positive("sample_time", sample_time)
        limits = settings.limits
        self.settings = settings
        self.low = limits.lower - settings.position_margin
        self.high = limits.upper + settings.position_margin
        self.velocity_max = (1.0 + settings.velocity_margin) * limits.velocity
        self.step_max = self.velocity_max * sample_time   # rad per sample at that velocity
        self.jump_margin = settings.jump_margin
        self.forget()

    def forget(self) -> None:
        """No previous sample (a start): the next one is checked without the jump test."""
        self._k: int | None = None
        self._q = 0.0
        self._xd = 0.0
        self.previous: tuple[int, float] | None = None   # (k, q) of the one before the last

    def accept(self, q: float, xd: float, k: int) -> None:
        self.previous = None if self._k is None else (self._k, self._q)
        self._k, self._q, self._xd = k, q, xd

    def _allowed(self, k: int) -> float:
        return self.step_max * max(1, k - self._k) + self.jump_margin  # type: ignore[operator]

    def position(self, q: float) -> str | None:
        if self.low <= q <= self.high:
            return None
        return f"position {q!r} rad outside [{self.low:g}, {self.high:g}] (the joint's range and its margin)"

    def state(self, q: float, dq: float, check_velocity: bool, k: int) -> tuple[int, str] | None:
        """None if plausible, else (code, what was wrong). q and (if checked) dq are finite."""
        why = self.position(q)
        if why is not None:
            return POSITION, why
        if check_velocity and abs(dq) > self.velocity_max:
            return VELOCITY, f"velocity {dq!r} rad/s beyond {self.velocity_max:g} (the limit and its margin)"
        if self._k is not None and abs(q - self._q) > self._allowed(k):
            return JUMP, (f"position jumped {q - self._q:+.6g} rad in {k - self._k} sample(s), more "
                          f"than {self._allowed(k):g} rad that the velocity limit allows")
        return None

    def sample(self, q: float, dq: float, check_velocity: bool, preview: Sequence[float],
               k: int, points: int = 3) -> tuple[int, str] | None:
        """`state` and `reference` at once (the window's first `points` points, the ones the
        law uses), the common case (all plausible) in one test; a plausible sample is
        accepted."""
        if points == 3:
            low, high, x0, x1, x2 = self.low, self.high, preview[0], preview[1], preview[2]
            step = self.step_max + self.jump_margin
            allowed = step if self._k is None else self.step_max * max(1, k - self._k) + self.jump_margin
            if (low <= q <= high and low <= x0 <= high and low <= x1 <= high and low <= x2 <= high
                    and (not check_velocity or -self.velocity_max <= dq <= self.velocity_max)
                    and -step <= x1 - x0 <= step and -step <= x2 - x1 <= step
                    and (self._k is None or (-allowed <= q - self._q <= allowed
                                             and -allowed <= x0 - self._xd <= allowed))):
                self.accept(q, x0, k)
                return None
        refusal = self.state(q, dq, check_velocity, k) or self.reference(preview, k, points)
        if refusal is None:
            self.accept(q, preview[0], k)
        return refusal

    def reference(self, preview: Sequence[float], k: int, points: int = 3) -> tuple[int, str] | None:
        """None if the window's x_d(k) .. x_d(k + points - 1) are plausible (they are finite)."""
        for i in range(points):
            if not self.low <= preview[i] <= self.high:
                return REFERENCE_POSITION, (f"reference x_d(k+{i}) = {preview[i]!r} rad outside "
                                            f"[{self.low:g}, {self.high:g}] (the joint's range and its margin)")
        limit = self.step_max + self.jump_margin
        for i in range(points - 1):
            if abs(preview[i + 1] - preview[i]) > limit:
                return REFERENCE_VELOCITY, (f"reference moves {preview[i + 1] - preview[i]:+.6g} rad from "
                                            f"x_d(k+{i}) to x_d(k+{i + 1}), more than {limit:g} rad a sample "
                                            "that the velocity limit allows")
        if self._k is not None and abs(preview[0] - self._xd) > self._allowed(k):
            return REFERENCE_JUMP, (f"reference x_d(k) jumped {preview[0] - self._xd:+.6g} rad in {k - self._k} "
                                    f"sample(s) since the last accepted window, more than {self._allowed(k):g} rad")
        return None


class RecoveryRamp:
    """Bounded recovery: once armed, the output moves from `start` towards the law's output by
    at most tau_max T / ramp_time a sample. It is released once it has reached the law's
    output with the law no longer saturated: a law that pulls a large error back swings
    between its bounds, and those swings are rate-bounded too. ramp_time 0: never armed (the
    output is the law's, steps included)."""

    def __init__(self, ramp_time: float, tau_max: float, sample_time: float) -> None:
        _positive("ramp_time", ramp_time, zero=True)
        self.ramp_time = ramp_time
        self.rate = tau_max * sample_time / ramp_time if ramp_time > 0.0 else math.inf
        self.active = False
        self._u = 0.0

    def arm(self, start: float) -> None:
        if self.rate < math.inf:
            self.active = True
            self._u = start

    def __call__(self, u: float) -> float:
        if not self.active:
            return u
        delta = u - self._u
        if abs(delta) <= self.rate:
            self.active = False
            self._u = u
            return u
        self._u += math.copysign(self.rate, delta)
        return self._u


class ReferenceBlend:
    """Re-engaging from where the joint is: after a recovery that finds the joint further than
    `threshold` from its reference, the law is given the reference plus an offset p that
    starts at the joint's position and velocity errors and vanishes after D seconds (a cubic
    Hermite: p(0) = dq, p'(0) = dv, p(D) = p'(D) = 0), instead of being asked to pull the
    whole error back at once (at full torque, swinging between its bounds). D is blend_time,
    longer for a large error: the offset moves at most a quarter of the velocity limit on
    average."""

    def __init__(self, blend_time: float, threshold: float, velocity_limit: float, sample_time: float) -> None:
        _positive("blend_time", blend_time, zero=True)
        _positive("blend threshold", threshold, zero=True)
        self.blend_time = blend_time
        self.threshold = threshold
        self.velocity_limit = velocity_limit
        self.T = sample_time
        self.active = False
        self._k0 = 0
        self._n = 1
        self._dq = self._dv_span = 0.0

    def start(self, k: int, position_error: float, velocity_error: float, shortest: float = 0.0) -> None:
        """position_error, velocity_error = the joint's minus the reference's, at sample k;
        `shortest` > 0: a resume (the arm armed again), which blends whatever the error, over
        that long at least: a law restarted from rest pulls no error back at once."""
        self.active = self.blend_time > 0.0 and (shortest > 0.0 or abs(position_error) > self.threshold)
        if self.active:
            duration = max(self.blend_time, shortest, 4.0 * abs(position_error) / self.velocity_limit)
            self._k0, self._n = k, max(1, round(duration / self.T))
            self._dq, self._dv_span = position_error, velocity_error * self._n * self.T

    def offset(self, k: int) -> float:
        """p at sample k (0 outside the blend)."""
        if not self.active:
            return 0.0
        tau = (k - self._k0) / self._n
        if tau >= 1.0:
            return 0.0
        tau2 = tau * tau
        return self._dq * (2.0 * tau2 * tau - 3.0 * tau2 + 1.0) + self._dv_span * (tau2 * tau - 2.0 * tau2 + tau)

    def apply(self, k: int, preview: Sequence[float]) -> Sequence[float]:
        """The preview the law sees at sample k; the blend ends when its offset has vanished."""
        if not self.active:
            return preview
        if k - self._k0 >= self._n:
            self.active = False
            return preview
        return [x + self.offset(k + i) for i, x in enumerate(preview)]


@dataclass(frozen=True)
class DivergenceSettings:
    """Bounds of a healthy identifier. A flag when a weight leaves +-weight_max, when |e1| >
    position_error_max or |e2| > velocity_error_max for error_time, or when the law is
    saturated for saturation_time (a break cancels four times its length). Each diagonal
    entry of P is capped at p0 + q covariance_time / T: what covariance_time seconds without
    any excitation make of P(0) (P grows by Q a sample in a direction the regressor does not
    excite). latch_resets flags within latch_window seconds latch the controller: the data
    are not what a reset can cure (a frozen encoder, a velocity of the wrong sign), so it
    refuses every sample (zero torque) until it is restarted; 0: never latch."""

    weight_max: float = 1.0e5
    covariance_time: float = 60.0
    position_error_max: float = 0.01
    velocity_error_max: float = 2.0
    error_time: float = 0.1
    saturation_time: float = 0.8
    latch_resets: int = 3
    latch_window: float = 10.0

    def __post_init__(self) -> None:
        for name in ("weight_max", "position_error_max", "velocity_error_max", "error_time",
                     "saturation_time", "latch_window", "covariance_time"):
            _positive(name, getattr(self, name))
        if self.latch_resets < 0:
            raise ValueError(f"latch_resets: {self.latch_resets!r} must be >= 0")


class DivergenceMonitor:
    """Counts how long each symptom has lasted; `observe` returns the cause of a flag (0: none)
    and a message. A NaN identification error (no prediction for the sample) holds the count."""

    def __init__(self, settings: DivergenceSettings, sample_time: float) -> None:
        _positive("sample_time", sample_time)
        self.settings = settings
        self.error_samples = max(1, math.ceil(settings.error_time / sample_time - 1e-9))
        self.saturation_samples = max(1, math.ceil(settings.saturation_time / sample_time - 1e-9))
        self.latch_samples = max(1, round(settings.latch_window / sample_time))
        self.restart()

    def clear(self) -> None:
        """A new start of the symptom counts (after a flag, at a start)."""
        self._e1 = self._e2 = self._saturated = 0

    def restart(self) -> None:
        """A start: the counts, and the flags that count towards the latch."""
        self.clear()
        self._flags: list[int] = []

    def latches(self, k: int) -> bool:
        """Record a flag at sample k; True when it is the latch_resets-th within latch_window."""
        s = self.settings
        if s.latch_resets == 0:
            return False
        self._flags = [j for j in self._flags if k - j < self.latch_samples] + [k]
        return len(self._flags) >= s.latch_resets

    def observe(self, e1: float, e2: float, saturated: bool, *weights: Sequence[float]) -> tuple[int, str]:
        """The symptoms of one sample: the identification errors (NaN: none), whether the law
        is saturated, and the identifier's weights (one sequence per block)."""
        s = self.settings
        bound = s.weight_max
        for block in weights:
            for w in block:
                if not -bound <= w <= bound:
                    return WEIGHTS, f"a weight reached {w:.6g}, beyond +-{bound:g}"
        if e1 == e1:  # not NaN
            self._e1 = self._e1 + 1 if abs(e1) > s.position_error_max else 0
        if e2 == e2:
            self._e2 = self._e2 + 1 if abs(e2) > s.velocity_error_max else 0
        # a break cancels four times its length: a swing between the bounds is no break
        count = self._saturated
        self._saturated = count + 1 if saturated else (count - 4 if count > 4 else 0)
        if self._e1 >= self.error_samples:
            return IDENTIFICATION_ERROR, (f"identification error above {s.position_error_max:g} rad for "
                                          f"{self._e1} samples (now {e1:.6g})")
        if self._e2 >= self.error_samples:
            return VELOCITY_IDENTIFICATION_ERROR, (f"velocity identification error above {s.velocity_error_max:g} "
                                                   f"rad/s for {self._e2} samples (now {e2:.6g})")
        if self._saturated >= self.saturation_samples:
            return SATURATION, f"saturated for {self._saturated} samples (net of breaks)"
        return 0, ""


@dataclass(frozen=True)
class GuardSettings:
    """The guards of one controller. The defaults are the controller of the first release:
    finiteness only, no ramp, no blend, no divergence guard (the parameter layer always sets
    limits). The blend needs `inputs` (its duration scales with the velocity limit)."""

    inputs: InputLimits | None = None
    ramp_time: float = 0.0
    blend_time: float = 0.0
    blend_error: float = 0.01
    divergence: DivergenceSettings | None = None
    resume_blend_time: float = 0.0   # the blend's shortest time when the arm takes commands again
