"""Per-joint controllers behind one interface, so the in-process runner, the ROS node and the
comparisons treat the neural block controller and the PID baseline alike.

A controller sees only its own joint: position q (rad), measured velocity (rad/s, may be
ignored) and the reference preview x_d(k), x_d(k+1), x_d(k+2). Bad input (non-finite, or
implausible for the joint's limits: core/guards.py) is refused: the controller keeps its
state, returns zero effort flagged `refused`, and counts it, so no wrong torque is produced
silently. After a refused stretch, a gap, a restart or a divergence reset the torque ramps
back to the law's (docs/robustness.md).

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

from neural_block_control.core import guards
from neural_block_control.core.block_control import BlockGains, block_control, delay_aware_block_control
from neural_block_control.core.delay import CommandHistory, DelaySplit
from neural_block_control.core.excitation import OFF, ExcitationSettings, TorqueExcitation
from neural_block_control.core.guards import (
    DivergenceMonitor,
    DivergenceSettings,
    GuardSettings,
    Plausibility,
    RecoveryRamp,
    ReferenceBlend,
)
from neural_block_control.core.identifier import IdentifierSettings, RHONNIdentifier
from neural_block_control.core.velocity import PID_DERIVATIVES, VelocityEstimator, observed_velocity, trapezoid_velocity


@dataclass(slots=True)
class JointCommand:
    """One sample's output: the effort and the internal signals the paper plots, as a tuple
    in the order of the controller's `signal_names` (empty when refused). Slotted: every
    joint makes one every sample."""

    effort: float
    saturated: bool = False
    refused: bool = False
    signals: tuple[float, ...] = ()

    def signal_dict(self, names: Sequence[str]) -> dict[str, float]:
        return dict(zip(names, self.signals))


#: signals every joint controller reports first, whatever its law (docs/ros_interface.md)
COMMON_SIGNALS = ("reference", "position", "tracking_error", "effort", "saturated", "refused")
#: signals of the guards every joint controller reports last (docs/ros_interface.md): the
#: refusal code of the sample (core.guards.REFUSAL_NAMES; 0 accepted), the refused samples so
#: far, the law's output before the recovery ramp, 1 while the ramp bounds the torque, the
#: offset of the reference the law sees while it re-engages (ReferenceBlend)
GUARD_SIGNALS = ("guard_reason", "guard_refused", "effort_law", "ramp_active", "reference_offset")
#: and the neural controller's divergence guard: the cause of a flag on this sample
#: (core.guards.DIVERGENCE_NAMES; 0 none), the resets so far, the largest variance of each EKF
DIVERGENCE_SIGNALS = ("divergence", "divergence_resets", "p1_max", "p2_max")


class JointController(ABC):
    """A decentralized controller of one joint: the law (`_step`, `_reset`) of a subclass,
    inside the guards of core/guards.py (configured by `configure_guards`)."""

    kind: str = ""
    #: names of the law's own signals, in the order `_step` returns them
    law_signals: tuple[str, ...] = ()
    #: names of the guards' signals, after the law's (docs/ros_interface.md)
    guard_signals: tuple[str, ...] = GUARD_SIGNALS

    def __init__(self, joint: str, tau_max: float) -> None:
        if not (math.isfinite(tau_max) and tau_max > 0.0):
            raise ValueError(f"tau_max: {tau_max!r} must be a finite number > 0")
        self.joint = joint
        self.tau_max = tau_max
        self.refused = 0
        self.gaps = 0                 # steps that followed lost samples
        self.refusals: dict[str, int] = {}   # refused samples by reason (REFUSAL_NAMES)
        self.last_refusal = ""        # what was wrong with the last refused sample
        self.last_refusal_kind = ""   # and its name (REFUSAL_NAMES)
        self.recoveries = 0           # recoveries (refused stretches, gaps, restarts, resets)
        self.applied_ignored = 0      # applied efforts beyond +-tau_max, taken as unknown
        self._last_k: int | None = None
        self._k = -1                  # index of the last sample seen (when no k is given)
        self._restart_pending = False
        self._last_effort = 0.0
        self._recovering = False
        self._resuming = False
        self._use_dq: bool | None = None  # uses_measured_velocity and preview_points, once known
        self._points = 3
        self.latched = ""             # why the controller refuses every sample until reset
        self.suspended = ""           # why the arm does not take commands now (suspend())
        self.suspensions = 0          # times the arm stopped taking commands
        self.divergence_resets = 0    # identifier restarts by the divergence guard
        self.divergences: dict[str, int] = {}    # and by cause (DIVERGENCE_NAMES)
        self.last_divergence = ""     # what the last one saw
        self.configure_guards(GuardSettings(), 1.0)
        self.configure_excitation(OFF, 1.0)

    def configure_excitation(self, settings: ExcitationSettings, sample_time: float) -> None:
        """A known torque e(k), a function of the sample index alone, added to every accepted
        sample's command, the sum clipped to +-tau_max (core/excitation.py): an excitation
        run for `nbc tune --from-bag`. OFF (the default) adds nothing."""
        self.excitation = TorqueExcitation(settings, self.tau_max, sample_time)

    def configure_guards(self, settings: GuardSettings, sample_time: float) -> None:
        """Plausibility limits, recovery ramp and divergence guard (core/guards.py)."""
        self.guards = settings
        self._plausibility = Plausibility(settings.inputs, sample_time) if settings.inputs else None
        self._ramp = RecoveryRamp(settings.ramp_time, self.tau_max, sample_time)
        velocity_limit = settings.inputs.limits.velocity if settings.inputs else math.inf
        blend_time = settings.blend_time if settings.inputs else 0.0
        self._blend = ReferenceBlend(blend_time, settings.blend_error, velocity_limit, sample_time)
        self._T = sample_time
        self._configure_divergence(settings.divergence, sample_time)

    def _configure_divergence(self, settings: DivergenceSettings | None, sample_time: float) -> None:
        """A law with an identifier watches it (NeuralBlockController); others have nothing to."""

    @property
    def signal_names(self) -> tuple[str, ...]:
        """Names of JointCommand.signals: the common ones, the law's, then the guards'."""
        return COMMON_SIGNALS + self.law_signals + self.guard_signals

    def reset(self, q0: float, dq0: float) -> None:
        """Start at the plant's initial state (no sample seen yet). An implausible initial
        state is not started from: the law starts at the first accepted sample instead. The
        first command ramps from the torque the actuator applies (docs/robustness.md)."""
        self._last_k = None
        self._k = -1
        self._restart_pending = False
        self._last_effort = 0.0
        self.latched = ""
        if self._plausibility is not None:
            self._plausibility.forget()
            dq_bad = self.uses_measured_velocity and not abs(dq0) <= self._plausibility.velocity_max
            if not math.isfinite(q0) or self._plausibility.position(q0) is not None or dq_bad:
                self._restart_pending = True
        self._recover()
        self._restart_divergence()
        if not self._restart_pending:
            self._reset(q0, dq0)

    def suspend(self, why: str) -> None:
        """The arm no longer takes this controller's commands (its bridge left active: damping,
        stopped, disarmed). Until resume() every sample is refused (zero effort, code
        `suspended`): the law neither trains nor integrates on a time in which its torque did
        not act, so nothing of it is left when the arm takes commands again."""
        if not self.suspended:
            self.suspensions += 1
        self.suspended = why or "suspended"

    def resume(self) -> None:
        """The arm takes commands again (armed). The law restarts from the next accepted
        sample as at a start: from its measurement, the identifier with its initial weights,
        the PID's integral and derivative cleared; its torque ramps from the applied one and,
        far from the reference, it joins the reference through the blend, over
        resume_blend_time at least (docs/hardware_bridge.md, "Re-arming"). A latch of the
        controller's own stays until it is reset."""
        if not self.suspended:
            return
        self.suspended = ""
        self._restart_pending = True
        self._last_k = None
        self._clear_symptoms()
        self._recover()
        self._resuming = True   # the blend of this recovery lasts resume_blend_time at least

    def _restart_divergence(self) -> None:
        """Clear the divergence guard's counts (a start)."""

    def _clear_symptoms(self) -> None:
        """Clear the divergence guard's symptom counts, not its flags toward the latch."""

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

    def _check(self, q: float, dq: float, preview: Sequence[float], k: int) -> tuple[int, str] | None:
        """(code, what was wrong) for a sample the law must not see, else None."""
        if self._use_dq is None:  # properties of the law, fixed once it is built
            self._use_dq, self._points = self.uses_measured_velocity, self.preview_points
        use_dq, n = self._use_dq, self._points
        if self.latched:
            return guards.LATCHED, self.latched
        if self.suspended:
            # the joint is still watched, so that the restart knows its motion (the blend
            # starts from its velocity) and its next jump is measured from where it was
            plausibility = self._plausibility
            if plausibility is not None and math.isfinite(q) and len(preview) >= 3 and math.isfinite(sum(preview[:3])):
                plausibility.sample(q, dq, use_dq, preview, k, 3)
            return guards.SUSPENDED, self.suspended
        # one finiteness test for the state: NaN and inf propagate through the sum
        if not math.isfinite(q + dq if use_dq else q):
            return guards.NON_FINITE, f"non-finite state q = {q!r}" + (f", dq = {dq!r}" if use_dq else "")
        if len(preview) < 3:
            return guards.REFERENCE_SHORT, (f"no reference window covering samples k..k+2 "
                                            f"({len(preview)} point(s))")
        n = min(n, len(preview))   # the points the law uses (up to preview_points; 3 suffice)
        if not math.isfinite(sum(preview[:n])):
            return guards.REFERENCE_NON_FINITE, f"non-finite reference {list(preview[:n])!r}"
        plausibility = self._plausibility
        if plausibility is None:
            return None
        return plausibility.sample(q, dq, use_dq, preview, k, n)

    def step(self, q: float, dq_measured: float, preview: Sequence[float],
             applied_effort: float = math.nan, k: int | None = None) -> JointCommand:
        """u(k) for this joint; refuses (zero effort, counted) a non-finite, implausible or
        short sample. `applied_effort`: the torque the actuator applied over the last
        sample, when the state reports it (NaN: unknown, taken to be the last command). One
        beyond +-tau_max is unknown too (counted `applied_ignored`): this controller never
        commands more, so it is a misreport (a drive's impulse counter, a garbled field), and
        taken as it is it became the torque held on a divergence, the start of every recovery
        ramp and the identifier's input. `k`: the sample index (None: the sample after the
        previous one, refused ones included)."""
        k = self._k + 1 if k is None else k
        self._k = k
        use_dq, n, plausibility = self._use_dq, self._points, self._plausibility
        # the common case in one test (the messages are made by _check when it fails)
        if (use_dq is None or self.latched or self.suspended or len(preview) < 3
                or not math.isfinite((q + dq_measured if use_dq else q)
                                     + (preview[0] + preview[1] + preview[2] if n == 3 else sum(preview[:n])))
                or (plausibility is not None
                    and plausibility.sample(q, dq_measured, use_dq, preview, k, min(n, len(preview))) is not None)):
            refusal = self._check(q, dq_measured, preview, k)
            if refusal is not None:
                return self._refuse(q, preview, *refusal)
        if self._restart_pending:  # the reset's state was implausible: start from this one
            self._restart_pending = False
            self._reset(q, dq_measured)
        skipped = 0
        last_k = self._last_k
        if last_k is not None and k > last_k + 1:
            skipped = k - last_k - 1
            self.gaps += 1
            self._recover()
        self._last_k = k
        # (a mean of held torques at the limit may round a hair above it; NaN fails the test too)
        if not guards.within_torque_limit(applied_effort, self.tau_max):
            if math.isfinite(applied_effort):
                self.applied_ignored += 1
            applied_effort = math.nan
        applied = self._last_effort if applied_effort != applied_effort else applied_effort
        if self._recovering:  # the first sample of a recovery: ramp from the applied torque
            self._recovering = False
            self.recoveries += 1
            self._ramp.arm(applied)
            self._start_blend(q, dq_measured, preview, k)
            if self._resuming:   # armed again: an excitation fades in anew, as at the start
                self.excitation.fade_in_from(k)
            self._resuming = False
        law_preview = self._blend.apply(k, preview) if self._blend.active else preview
        command = self._step(q, dq_measured, law_preview, applied_effort, skipped)
        u_law, law_saturated = command.effort, command.saturated
        if not math.isfinite(u_law):  # this sample made no prediction: the next one is a gap
            self._last_k = last_k
            self._recover()
            return self._refuse(q, preview, guards.LAW, f"the law's output {u_law!r} is not finite")
        flagged = self._watch(q, command, law_saturated, k)
        if flagged:
            # the diverged law's output is not used: the applied torque is held this sample,
            # and the restarted identifier's law is joined through a recovery
            effort = applied
            self._recover()
        else:
            effort = self._ramp(u_law) if self._ramp.active else u_law
        ramping = effort != u_law
        if ramping:
            command.effort = effort
            command.saturated = law_saturated and abs(effort) >= self.tau_max
        excited = False
        if self.excitation.amplitude:
            effort, clipped = self._excite(effort, k)
            command.effort = effort
            command.saturated = command.saturated or clipped
            excited = True
        if ramping or flagged or excited:
            self._commanded(effort, u_law)
        self._last_effort = effort
        xd = preview[0]
        command.signals = (xd, q, xd - q, effort, float(command.saturated), 0.0, *command.signals,
                           0.0, float(self.refused), u_law, float(ramping), law_preview[0] - xd,
                           *self._watch_values)
        return command

    def _excite(self, effort: float, k: int) -> tuple[float, bool]:
        """The command with the excitation e(k) added, clipped to +-tau_max; and whether
        it was clipped. The law's own output (effort_law) is left as it was: what is sent,
        and what the plant echoes as applied, is the sum."""
        total = effort + self.excitation(k)
        tau = self.tau_max
        if total > tau:
            return tau, True
        if total < -tau:
            return -tau, True
        return total, False

    def _recover(self) -> None:
        """A recovery starts: the next accepted sample's torque ramps from the applied one,
        and the law re-engages from where the joint is if it is far from its reference."""
        self._recovering = True

    def _start_blend(self, q: float, dq: float, preview: Sequence[float], k: int) -> None:
        """The joint's position and velocity errors at the first sample of a recovery."""
        plausibility = self._plausibility
        if plausibility is None:
            return
        T = self._T
        if self.uses_measured_velocity:
            velocity = dq
        elif plausibility.previous is not None and plausibility.previous[0] < k:   # (this sample is the last accepted)
            k_last, q_last = plausibility.previous
            velocity = (q - q_last) / ((k - k_last) * T)
        else:   # nothing before it (a start), or a sample index that did not advance
            velocity = 0.0
        shortest = self.guards.resume_blend_time if self._resuming else 0.0
        self._blend.start(k, q - preview[0], velocity - (preview[1] - preview[0]) / T, shortest)

    def _watch(self, q: float, command: JointCommand, law_saturated: bool, k: int) -> int:
        """The divergence guard after the law's step (0: nothing wrong); a law with an
        identifier restarts it on a flag, and sets `latched` when flags come too often. It
        leaves the values of the law's guard_signals beyond GUARD_SIGNALS in _watch_values."""
        return 0

    #: the values of guard_signals beyond GUARD_SIGNALS, of the last accepted sample
    _watch_values: tuple[float, ...] = ()

    def _refused_watch_values(self) -> tuple[float, ...]:
        """The same on a refused sample."""
        return self._watch_values

    def _commanded(self, effort: float, u_law: float) -> None:
        """The torque sent this sample when it is not the law's u_law (ramping, the
        excitation added), or after a divergence flag."""


    def _refuse(self, q: float, preview: Sequence[float], code: int = guards.NON_FINITE,
                why: str = "") -> JointCommand:
        """Zero effort, counted by reason; the law's state is left as it was, and the sample
        is never trained on. The next accepted sample is a gap: the law steps across it and
        its torque ramps from the applied one."""
        self.refused += 1
        name = guards.REFUSAL_NAMES[code]
        self.refusals[name] = self.refusals.get(name, 0) + 1
        self.last_refusal = why or name
        self.last_refusal_kind = name
        self._last_effort = 0.0
        xd = preview[0] if len(preview) else math.nan
        signals = ((xd, q, xd - q, 0.0, 0.0, 1.0) + (math.nan,) * len(self.law_signals)
                   + (float(code), float(self.refused), math.nan, 0.0, math.nan)
                   + self._refused_watch_values())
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
        self._identifier_settings = identifier  # for the divergence guard, configured by super()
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
        index = self.law_signals.index
        self._index_e1, self._index_e2 = index("identification_error"), index("velocity_identification_error")
        self._index_chi2 = index("chi2")

    @property
    def uses_measured_velocity(self) -> bool:
        return self.velocity.source == "measured"

    @property
    def preview_points(self) -> int:
        return 3 if self.history is None else self.history.split.preview_points

    # -- the divergence guard (core/guards.py) around the law --------------------------------
    guard_signals = GUARD_SIGNALS + DIVERGENCE_SIGNALS

    def _configure_divergence(self, settings: DivergenceSettings | None, sample_time: float) -> None:
        self.divergence = DivergenceMonitor(settings, sample_time) if settings else None
        self.covariance_caps = 0                 # samples on which P was capped
        samples = round(settings.covariance_time / sample_time) if settings else math.inf
        ekf1, ekf2 = self._identifier_settings.ekf1, self._identifier_settings.ekf2
        self._p_max = (ekf1.p0 + ekf1.q * samples, ekf2.p0 + ekf2.q * samples)
        self._watch_values = (0.0, 0.0, self._identifier_settings.ekf1.p0, self._identifier_settings.ekf2.p0)
        self._restart_at: tuple[float, float] | None = None

    def _restart_divergence(self) -> None:
        if self.divergence is not None:
            self.divergence.restart()

    def _clear_symptoms(self) -> None:
        if self.divergence is not None:
            self.divergence.clear()

    def _watch(self, q: float, command: JointCommand, law_saturated: bool, k: int) -> int:
        """Cap P, then look for a symptom; on a flag the identifier restarts (in `_commanded`,
        once the torque of this sample is known), or the controller latches when flags
        come too often."""
        monitor = self.divergence
        ident = self.identifier
        p1_max, p2_max = self._p_max
        P1, P2 = ident.ekf1.P, ident.ekf2.P   # the paper's blocks (1 and 2 weights) written out
        p1 = P1[0][0] if len(P1) == 1 else ident.ekf1.max_variance()
        p2 = (P2[0][0] if P2[0][0] > P2[1][1] else P2[1][1]) if len(P2) == 2 else ident.ekf2.max_variance()
        if p1 > p1_max or p2 > p2_max:
            self.covariance_caps += 1
            ident.ekf1.cap_covariance(p1_max)
            ident.ekf2.cap_covariance(p2_max)
            p1, p2 = min(p1, p1_max), min(p2, p2_max)
        cause, why = 0, ""
        if monitor is not None:
            signals = command.signals
            cause, why = monitor.observe(signals[self._index_e1], signals[self._index_e2], law_saturated,
                                         ident.ekf1.weights, ident.ekf2.weights)
        if cause:
            self.divergence_resets += 1
            name = guards.DIVERGENCE_NAMES[cause]
            self.divergences[name] = self.divergences.get(name, 0) + 1
            self.last_divergence = why
            monitor.clear()
            self._restart_at = (q, signals[self._index_chi2])
            if monitor.latches(k):
                s = monitor.settings
                self.latched = (f"latched after {s.latch_resets} divergence resets within "
                                f"{s.latch_window:g} s (the last: {why}); restart the controller")
        self._watch_values = (float(cause), float(self.divergence_resets), p1, p2)
        return cause

    def _refused_watch_values(self) -> tuple[float, ...]:
        return (0.0, *self._watch_values[1:])

    def _commanded(self, effort: float, u_law: float) -> None:
        """x2(k+1) from the torque really sent: it changes the torque applied over sample k
        by its difference from the law's (under a delay by the share of the sample it acts
        over, docs/delay.md [D1]), and the command history holds it."""
        ident, history = self.identifier, self.history
        delta = effort - u_law
        if history is not None:
            history.replace_last(effort)
            delta *= (1.0 - history.split.alpha) if history.split.m == 0 else 0.0
        if self._restart_at is not None:
            ident.restart(*self._restart_at, delta)   # initial weights and P(0)
            self._restart_at = None
        else:
            ident.rebase_input(delta)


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
        ident.predict(q, chi2, out.u, regressors[1:], (out.f1, out.f2))   # (18) for k+1
        signals = (x1, x2, e1, e2, out.z1, out.z2, out.x2d, out.u_eq, chi2, *ident.ekf1.weights, *ident.ekf2.weights)
        return JointCommand(out.u, out.saturated, False, signals)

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
    `antiwindup_time` (s), so the integrator unwinds while the output is saturated.

    `derivative`: what the derivative term differentiates. "error": the backward difference
    of the position error, (e(k) - e(k-1)) / T, as for an arm with encoders only. "velocity":
    the reference's velocity less the measured one, (q_d(k+1) - q_d(k)) / T - dq, as
    control_toolbox's Pid takes an error_dot: a drive's state is up to a servo cycle old when
    read, varying from sample to sample, and the difference turns that into kicks of kd times
    the joint's speed over the sample (docs/tuning.md, "The PID's derivative")."""

    kp: float
    ki: float
    kd: float
    derivative_filter: float
    antiwindup_time: float
    tau_max: float
    derivative: str = "error"

    def __post_init__(self) -> None:
        if self.derivative not in PID_DERIVATIVES:
            raise ValueError(f"derivative: {self.derivative!r} is not one of {', '.join(PID_DERIVATIVES)}")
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

    @property
    def uses_measured_velocity(self) -> bool:
        return self.gains.derivative == "velocity"

    def _reset(self, q0: float, dq0: float) -> None:
        self._integral = 0.0
        self._derivative = 0.0
        self._previous_error: float | None = None

    def _step(self, q: float, dq_measured: float, preview: Sequence[float],
              applied_effort: float, skipped: int) -> JointCommand:
        g = self.gains
        T = self.T * (skipped + 1)  # the time since the previous step
        error = preview[0] - q
        if g.derivative == "velocity":   # the reference's velocity over the sample, less the measured one
            rate = (preview[1] - preview[0]) / self.T - dq_measured
        else:
            previous = error if self._previous_error is None else self._previous_error
            self._previous_error = error
            rate = (error - previous) / T
        self._derivative += self._alpha * (rate - self._derivative)
        u_unsat = g.kp * error + g.ki * self._integral + g.kd * self._derivative
        u = min(max(u_unsat, -g.tau_max), g.tau_max)
        # back-calculation: the integrator tracks what the actuator can deliver
        if g.ki > 0.0:
            self._integral += T * (error + (u - u_unsat) / (g.ki * g.antiwindup_time))
        signals = (error, self._derivative, self._integral, u_unsat)
        return JointCommand(effort=u, saturated=u != u_unsat, signals=signals)
