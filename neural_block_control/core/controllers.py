"""Per-joint controllers behind one interface, so the in-process runner, the ROS node and the
comparisons treat the neural block controller and the PID baseline alike.

A controller sees only its own joint: position q (rad), measured velocity (rad/s, may be
ignored) and the reference preview x_d(k), x_d(k+1), x_d(k+2). Bad input (a non-finite
sample) is refused: the controller keeps its state, returns zero effort flagged `refused`, and
counts it, so no wrong torque is produced silently.

Given the sample index k, a controller knows when samples were lost since its last step (a
state that never arrived over best-effort DDS, a refused one) and steps across the gap
instead of taking the sample for the next one: one sample's error for another's was what
turned a single dropped state into a 13 N m wrong torque.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Sequence

from neural_block_control.core.block_control import BlockGains, block_control, delay_aware_block_control
from neural_block_control.core.delay import CommandHistory, DelaySplit
from neural_block_control.core.identifier import IdentifierSettings, RHONNIdentifier
from neural_block_control.core.velocity import VelocityEstimator, observed_velocity, trapezoid_velocity


@dataclass
class JointCommand:
    """One sample's output: the effort and the internal signals the paper plots, as a tuple
    in the order of the controller's `signal_names` (empty when refused)."""

    effort: float
    saturated: bool = False
    refused: bool = False
    signals: tuple[float, ...] = ()

    def signal_dict(self, names: Sequence[str]) -> dict[str, float]:
        return dict(zip(names, self.signals))


#: signals every joint controller reports first, whatever its law (docs/ros_interface.md)
COMMON_SIGNALS = ("reference", "position", "tracking_error", "effort", "saturated", "refused")


class JointController(ABC):
    """A decentralized controller of one joint."""

    kind: str = ""
    #: names of the law's own signals, in the order `_step` returns them
    law_signals: tuple[str, ...] = ()

    def __init__(self, joint: str, tau_max: float) -> None:
        if not (math.isfinite(tau_max) and tau_max > 0.0):
            raise ValueError(f"tau_max: {tau_max!r} must be a finite number > 0")
        self.joint = joint
        self.tau_max = tau_max
        self.refused = 0
        self.gaps = 0                 # steps that followed lost samples
        self._last_k: int | None = None

    @property
    def signal_names(self) -> tuple[str, ...]:
        """Names of JointCommand.signals: the common ones, then the law's."""
        return COMMON_SIGNALS + self.law_signals

    def reset(self, q0: float, dq0: float) -> None:
        """Start at the plant's initial state (no sample seen yet)."""
        self._last_k = None
        self._reset(q0, dq0)

    @abstractmethod
    def _reset(self, q0: float, dq0: float) -> None:
        """The law's own state at the start."""

    @abstractmethod
    def _step(self, q: float, dq_measured: float, preview: Sequence[float],
              applied_effort: float, skipped: int) -> JointCommand:
        """The control law proper, on validated input; `skipped`: samples lost since the
        previous step (0 almost always)."""

    @property
    def uses_measured_velocity(self) -> bool:
        """Whether dq_measured enters the law (else it may be NaN: not measured)."""
        return False

    @property
    def preview_points(self) -> int:
        """Reference points x_d(k), x_d(k+1), ... the law uses (3; more under a delay)."""
        return 3

    def step(self, q: float, dq_measured: float, preview: Sequence[float],
             applied_effort: float = math.nan, k: int | None = None) -> JointCommand:
        """u(k) for this joint; refuses (zero effort, counted) a non-finite or short sample.
        `applied_effort`: the torque the actuator applied over the last sample, when the
        state reports it (NaN: unknown, taken to be the last command). `k`: the sample
        index (None: the sample after the previous one)."""
        # one finiteness test for the sample: NaN and inf propagate through the sum
        if (len(preview) < 3 or not math.isfinite(q + preview[0] + preview[1] + preview[2])
                or (self.uses_measured_velocity and not math.isfinite(dq_measured))):
            return self._refuse(q, preview)
        skipped = 0
        if k is not None:
            if self._last_k is not None and k > self._last_k + 1:
                skipped = k - self._last_k - 1
                self.gaps += 1
            self._last_k = k
        command = self._step(q, dq_measured, preview, applied_effort, skipped)
        if not math.isfinite(command.effort):
            return self._refuse(q, preview)
        xd = preview[0]
        command.signals = (xd, q, xd - q, command.effort, float(command.saturated), 0.0,
                           *command.signals)
        return command

    def _refuse(self, q: float, preview: Sequence[float]) -> JointCommand:
        """Zero effort, counted; the law's state is left as it was."""
        self.refused += 1
        xd = preview[0] if len(preview) else math.nan
        signals = (xd, q, xd - q, 0.0, 0.0, 1.0) + (math.nan,) * len(self.law_signals)
        return JointCommand(effort=0.0, refused=True, signals=signals)


class NeuralBlockController(JointController):
    """RHONN identifier (18) trained by EKF (4)-(6), block control (19)-(25).

    `expected_delay` d > 0 (s): each command acts from d after its sample instant, the
    previous one until then (docs/delay.md). The law is then the delay-aware one: the
    identifier is fed the torque really applied over each sample [D1]-[D2], the velocity is
    observed with gain `observer_gain` [D7]-[D8], and (19)-(25) run at the predicted state
    one delay ahead [D4]-[D6]. d = 0 is the paper's law, bit for bit."""

    kind = "neural"

    def __init__(self, joint: str, identifier: IdentifierSettings, gains: BlockGains,
                 velocity: VelocityEstimator, expected_delay: float = 0.0,
                 observer_gain: float = 0.5) -> None:
        super().__init__(joint, gains.tau_max)
        self.identifier = RHONNIdentifier(identifier)
        self.gains = gains
        self.velocity = velocity
        if not (math.isfinite(observer_gain) and 0.0 < observer_gain <= 1.0):
            raise ValueError(f"observer_gain: {observer_gain!r} must be in (0, 1]")
        self.observer_gain = observer_gain
        split = DelaySplit.of(expected_delay, velocity.sample_time)
        self.history: CommandHistory | None = CommandHistory(split) if expected_delay > 0.0 else None
        self._chi2 = 0.0  # the delay-aware law's velocity of the previous sample
        self.law_signals = (
            "x1", "x2", "identification_error", "velocity_identification_error",
            "z1", "z2", "x2d", "u_eq", "chi2",
            *(f"w1_{i}" for i in range(len(self.identifier.z1))),
            *(f"w2_{i}" for i in range(len(self.identifier.z2))),
        )

    @property
    def uses_measured_velocity(self) -> bool:
        return self.velocity.source == "measured"

    @property
    def preview_points(self) -> int:
        return 3 if self.history is None else self.history.split.preview_points

    def _reset(self, q0: float, dq0: float) -> None:
        self.velocity.reset(q0)
        chi2 = dq0 if self.uses_measured_velocity and math.isfinite(dq0) else 0.0
        self.identifier.reset(q0, chi2)
        self._chi2 = chi2
        if self.history is not None:
            self.history.reset()

    def _step(self, q: float, dq_measured: float, preview: Sequence[float],
              applied_effort: float, skipped: int) -> JointCommand:
        if self.history is not None:
            return self._step_delayed(q, dq_measured, preview, applied_effort, skipped, self.history)
        ident = self.identifier
        chi2 = self.velocity(q, dq_measured, skipped + 1)
        if skipped:  # no prediction was made for this sample: nothing to train on
            ident.resync(q, chi2)
            x1 = x2 = e1 = e2 = math.nan
        else:
            ident.correct_input(applied_effort)
            x1, x2 = ident.x1, ident.x2                     # predictions made at k-1
            e1, e2 = ident.train(q, chi2)                   # (4)-(6)
        regressors = ident.regressors(q, chi2)
        out = block_control(ident, self.gains, q, chi2, preview[0], preview[1], preview[2], regressors)
        if not math.isfinite(out.u_eq):
            return JointCommand(effort=math.nan)
        ident.predict(q, chi2, out.u, regressors[1:])       # (18) for k+1
        signals = (x1, x2, e1, e2, out.z1, out.z2, out.x2d, out.u_eq, chi2, *ident.w1, *ident.w2)
        return JointCommand(effort=out.u, saturated=out.saturated, signals=signals)

    def _step_delayed(self, q: float, dq_measured: float, preview: Sequence[float],
                      applied_effort: float, skipped: int, history: CommandHistory) -> JointCommand:
        """The delay-aware law (docs/delay.md): the same steps as `_step`, with the torque
        applied over each sample, the observed velocity and the law one delay ahead."""
        ident = self.identifier
        raw = self.velocity(q, dq_measured, skipped + 1)
        if skipped:  # lost samples: the actuator held the last command meanwhile
            history.hold(skipped)
            chi2 = raw
            ident.resync(q, chi2)
            x1 = x2 = e1 = e2 = math.nan
        else:
            ident.correct_input(applied_effort)
            x1, x2 = ident.x1, ident.x2                     # predictions made at k-1
            chi2 = self._observe(raw, x2)
            e1, e2 = ident.train(q, chi2)                   # (4)-(6)
        self._chi2 = chi2
        regressors = ident.regressors(q, chi2)
        out = delay_aware_block_control(ident, self.gains, q, chi2, preview, history, regressors)
        if not math.isfinite(out.u_eq):
            return JointCommand(effort=math.nan)
        ident.predict(q, chi2, history.mean_with(out.u), regressors[1:])   # [D2]: (18) with [D1]
        history.push(out.u)
        signals = (x1, x2, e1, e2, out.z1, out.z2, out.x2d, out.u_eq, chi2, *ident.w1, *ident.w2)
        return JointCommand(effort=out.u, saturated=out.saturated, signals=signals)

    def _observe(self, raw: float, prediction: float) -> float:
        """chi2(k) of the delay-aware law [D7]-[D8]: the identifier's prediction corrected by
        the measured velocity, or by the velocity the backward difference implies at k T."""
        nu = raw if self.uses_measured_velocity else trapezoid_velocity(raw, self._chi2)
        return observed_velocity(prediction, nu, self.observer_gain)


@dataclass(frozen=True)
class PIDGains:
    """Parallel PID on the position error; derivative through a first-order filter of time
    constant `derivative_filter` (s); anti-windup by back-calculation with time constant
    `antiwindup_time` (s), so the integrator unwinds while the output is saturated."""

    kp: float
    ki: float
    kd: float
    derivative_filter: float
    antiwindup_time: float
    tau_max: float

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "derivative_filter"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: {value!r} must be a finite number >= 0")
        for name in ("antiwindup_time", "tau_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: {value!r} must be a finite number > 0")


class PIDController(JointController):
    """The decentralized baseline a ros2_control pid_controller user would run."""

    kind = "pid"
    law_signals = ("error", "error_derivative", "integral", "u_unsaturated")

    def __init__(self, joint: str, gains: PIDGains, sample_time: float) -> None:
        super().__init__(joint, gains.tau_max)
        if not (math.isfinite(sample_time) and sample_time > 0.0):
            raise ValueError(f"sample_time: {sample_time!r} must be a finite number > 0")
        self.gains = gains
        self.T = sample_time
        self._alpha = sample_time / (gains.derivative_filter + sample_time)
        self.reset(0.0, 0.0)

    def _reset(self, q0: float, dq0: float) -> None:
        self._integral = 0.0
        self._derivative = 0.0
        self._previous_error: float | None = None

    def _step(self, q: float, dq_measured: float, preview: Sequence[float],
              applied_effort: float, skipped: int) -> JointCommand:
        g = self.gains
        T = self.T * (skipped + 1)  # the time since the previous step
        error = preview[0] - q
        previous = error if self._previous_error is None else self._previous_error
        self._previous_error = error
        self._derivative += self._alpha * ((error - previous) / T - self._derivative)
        u_unsat = g.kp * error + g.ki * self._integral + g.kd * self._derivative
        u = min(max(u_unsat, -g.tau_max), g.tau_max)
        # back-calculation: the integrator tracks what the actuator can deliver
        if g.ki > 0.0:
            self._integral += T * (error + (u - u_unsat) / (g.ki * g.antiwindup_time))
        signals = (error, self._derivative, self._integral, u_unsat)
        return JointCommand(effort=u, saturated=u != u_unsat, signals=signals)
