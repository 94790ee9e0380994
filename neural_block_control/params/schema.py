"""Declared parameters of every node, in one place.

The ROS nodes declare these (with descriptions and ranges as ParameterDescriptors) and the
in-process runner validates the same YAML files against them, so a value that a node would
reject is rejected by `nbc simulate` too, with the same message. Values come only from the
parameter files in config/ (ROS parameter-file form) and explicit overrides.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping

from neural_block_control.core.activation import ACTIVATIONS
from neural_block_control.core.references import REFERENCE_TYPES
from neural_block_control.core.velocity import PID_DERIVATIVES, VELOCITY_SOURCES
from neural_block_control.loop.gate import MODES
from neural_block_control.loop.safety import MONOTONE_VARIATION
from neural_block_control.loop.topics import SAFETY_STATE

INF = math.inf


@dataclass(frozen=True)
class Param:
    """One declared parameter: type is one of float, int, bool, str, 'float[]', 'str[]'."""

    name: str
    default: Any
    type: Any
    description: str
    low: float = -INF          # inclusive bounds for numbers (and for every array entry)
    high: float = INF
    choices: tuple[str, ...] = ()
    read_only: bool = False
    open_low: bool = False     # the lower bound excluded (e.g. > 0)
    open_high: bool = False    # the upper bound excluded (e.g. |k1| < 1)
    nonzero: bool = False      # 0 excluded (a controllability weight)

    def check(self, value: Any) -> Any:
        """Return the value converted to the declared type, or raise ValueError naming it."""
        kind = self.type
        if kind is bool:
            if not isinstance(value, bool):
                raise self._error(value, "true or false")
            return value
        if kind is str:
            if not isinstance(value, str):
                raise self._error(value, "a string")
            if self.choices and value not in self.choices:
                raise self._error(value, "one of " + ", ".join(self.choices))
            return value
        if kind == "str[]":
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                raise self._error(value, "a list of strings")
            return list(value)
        if kind == "float[]":
            # empty is a value only where it is the default (it means "not given": e.g. the
            # robot's limits), so a validated set validates again unchanged
            empty_ok = isinstance(self.default, list) and not self.default
            if not isinstance(value, (list, tuple)) or (len(value) == 0 and not empty_ok):
                raise self._error(value, "a list of numbers" if empty_ok else "a non-empty list of numbers")
            return [self._number(v, float) for v in value]
        return self._number(value, kind)

    def _number(self, value: Any, kind: Any) -> Any:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self._error(value, "a number" if kind is float else "an integer")
        if kind is int and not float(value).is_integer():
            raise self._error(value, "an integer")
        number = kind(value)
        if not math.isfinite(number):
            raise self._error(value, "a finite number")
        low_ok = number > self.low if self.open_low else number >= self.low
        high_ok = number < self.high if self.open_high else number <= self.high
        if not (low_ok and high_ok):
            raise self._error(value, self.range_text())
        if self.nonzero and number == 0:
            raise self._error(value, "a finite number other than 0")
        return number

    def range_text(self) -> str:
        low = "" if self.low == -INF else f"{'>' if self.open_low else '>='} {self.low:g}"
        high = "" if self.high == INF else f"{'<' if self.open_high else '<='} {self.high:g}"
        nonzero = "not 0" if self.nonzero else ""
        return " and ".join(p for p in (low, high, nonzero) if p) or "any finite number"

    def _error(self, value: Any, allowed: str) -> ValueError:
        return ValueError(f"parameter {self.name}: {value!r} is not allowed; it must be {allowed}")


def _ekf(block: int, p0: float, q: float, r: float) -> list[Param]:
    what = "position (x1)" if block == 1 else "velocity (x2)"
    return [
        Param(f"ekf{block}.p0", p0, float, f"EKF of block {block}, {what}: P(0) = p0 I", 0.0, open_low=True),
        Param(f"ekf{block}.q", q, float, f"EKF of block {block}: weight random-walk covariance Q = q I, added to P (4)", 0.0, open_low=True),
        Param(f"ekf{block}.r", r, float, f"EKF of block {block}: innovation covariance R, in M (5)", 0.0, open_low=True),
        Param(f"ekf{block}.eta", 1.0, float, f"EKF of block {block}: learning rate eta in (0, 1], (4)", 0.0, 1.0, open_low=True),
    ]


#: the loop's nodes' SCHED_FIFO priority in realtime, and the reference generators' below it
LOOP_PRIORITY = 50
GENERATOR_PRIORITY = 40

#: shared by the nodes of the loop (plant, joint and computed-torque controllers): QoS and scheduling
QOS = [
    Param("qos.reliability", "auto", str, "QoS reliability of the state and command topics; auto: reliable in lockstep, best_effort in realtime (docs/ros_interface.md)", choices=("auto", "reliable", "best_effort")),
    Param("qos.depth", 0, int, "QoS history depth (keep last) of the state and command topics; 0: auto, 10 in lockstep, 1 in realtime", 0, 1000),
    Param("thread_priority", LOOP_PRIORITY, int, "realtime: SCHED_FIFO priority of this process's threads, as ros2_control's controller_manager (0: the default scheduler); where it is not permitted (needs CAP_SYS_NICE or an rtprio limit) a warning, and the default scheduler", 0, 99),
]

#: longest watchdog span (s): watchdog_periods * sample_time must not exceed it
MAX_WATCHDOG_S = 0.1
#: longest armed wait (s): safety.arm_periods * sample_time must not exceed it
MAX_ARM_WAIT_S = 0.5

#: the plant side of every bridge (loop/gate.py, loop/safety.py; docs/hardware_bridge.md)
BRIDGE = [
    Param("watchdog_periods", 10, int, "a joint without a valid command for this many whole periods latches damping (25 ms at 400 Hz; at most 0.1 s worth: watchdog_periods * sample_time <= 0.1; docs/hardware_bridge.md, \"Choosing watchdog_periods\")", 1, 1000),
    Param("watchdog_max_lag", 1, int, "only a command at most this many samples old when it arrives feeds the watchdog; an older one acts but is no answer, so a controller steadily later than this latches damping after watchdog_periods (1: the current sample's or, arrived after its end, the one before; raise it for controllers behind a slow link, with their expected_delay; docs/hardware_bridge.md, \"Choosing watchdog_periods\")", 0, 1000),
    Param("command_timeout", 2.0, float, "lockstep: seconds to wait for the commands of a sample before re-publishing it", 0.0, 10.0, open_low=True),
    Param("auto_arm", False, bool, "arm at the start without an ~/arm request; for simulation (config/experiments set it): a bridge to hardware starts disarmed"),
    Param("emergency_stop_topic", "/emergency_stop", str, "std_msgs/Bool: true disarms at once (zero torque) and blocks arming until false"),
    Param("safety.arm_periods", 40, int, "armed, a joint that has sent no valid command (or is not measured) after this many published periods disarms the arm, naming it: the trajectories would run on meanwhile and the other joints' laws wind up against an arm that does not follow (0.1 s at 400 Hz; at most 0.5 s worth; docs/hardware_bridge.md, \"Safety layer\")", 1, 100000),
    Param("safety.estop_damping", False, bool, "the E-stop topic damps a driven arm to a stop, then zero torque (IEC 60204-1 stop category 1), instead of zero torque at once (category 0): for an arm without holding brakes that gravity would drop; arming stays blocked until it is released either way (docs/hardware_bridge.md, \"Safety layer\")"),
    Param("safety.damping", [10.0], "float[]", "watchdog damping Kd per joint (N m s/rad; one value: every joint): tau = -Kd dq; keep Kd T well below the joint's inertia", 0.0),
    Param("safety.damping_effort_fraction", 0.3, float, "|tau| in damping at most this fraction of each joint's effort limit", 0.0, 1.0, open_low=True),
    Param("safety.still_velocity", 0.05, float, "damping ends in zero torque (stopped) once every joint's |dq| is below this (rad/s) for safety.still_periods samples", 0.0, open_low=True),
    Param("safety.still_periods", 20, int, "samples in a row below safety.still_velocity before damping ends in zero torque", 1, 100000),
    Param("safety.brake_after", 0.05, float, "an arm with holding brakes (plant_sim's holding_brake, the UDP bridge's drive.holding_brake) is stopped on them after at most this long in damping (s), still or not: damping holds no gravity, and a loaded arm sinks through it; without brakes damping lasts until the arm is still (docs/hardware_bridge.md, \"Holding brakes\")", 0.0, 10.0),
    Param("safety.position_min", [], "float[]", "soft lower position limit per joint (rad; one value: every joint; empty: the robot's, its URDF <limit lower>): no torque that pushes further down; not armed while below it"),
    Param("safety.position_max", [], "float[]", "soft upper position limit per joint (rad; empty: the robot's, <limit upper>): no torque that pushes further up; not armed while above it"),
    Param("safety.velocity_max", [], "float[]", "soft velocity limit per joint (rad/s; empty: the robot's, <limit velocity>): beyond it no torque that accelerates further", 0.0, open_low=True),
    Param("safety.soft_lower_limit", [], "float[]", "where the soft limits begin to brake, per joint (rad; empty: the robot's, its URDF <safety_controller soft_lower_limit>; docs/hardware_bridge.md, \"Safety layer\")"),
    Param("safety.soft_upper_limit", [], "float[]", "the same above (rad; empty: <safety_controller soft_upper_limit>)"),
    Param("safety.k_position", [], "float[]", "soft limits: the velocity allowed toward a soft limit is k_position x the distance to it (1/s; empty: <safety_controller k_position>; 0: no position part)", 0.0),
    Param("safety.k_velocity", [], "float[]", "soft limits: torque at most -k_velocity (dq - the allowed velocity) (N m s/rad; empty: <safety_controller k_velocity>; 0: off; capped as safety.damping is)", 0.0),
    Param("safety.torque_rate_limit", 0.0, float, "largest change of a joint's commanded torque per second (N m/s; 0: off)", 0.0),
    Param("safety.chatter_window", 40, int, "chatter at the torque limits latches damping: a joint saturated on safety.chatter_share of the last this many samples, its sign reversing safety.chatter_reversals times (0: off; docs/hardware_bridge.md, \"Safety layer\")", 0, 100000),
    Param("safety.chatter_share", 0.5, float, "share of safety.chatter_window a joint must be saturated (|tau| >= 98 % of its effort limit) for chatter", 0.0, 1.0, open_low=True),
    Param("safety.chatter_reversals", 2, int, "sign reversals of the saturated torque within safety.chatter_window for chatter", 1, 100000),
    Param("safety.unrenewed_share", 0.25, float, "a backend that did not renew its state (the same time on its clock) on more than this share of the last 40 published samples is slower than the loop, whose controllers answer one new state per sample: damping, and arming is refused (0: off; docs/hardware_bridge.md, \"The drive's state rate\")", 0.0, 1.0, open_high=True),
    Param("safety.chatter_variation", 16.0, float, "chatter anywhere in the torque range latches damping too: a joint whose torque varies by this many times its effort limit over the last safety.chatter_window samples (the sum of |tau(k) - tau(k-1)|; a torque going one way varies by at most 2; healthy runs at most 5.7 over 40 samples; 0: off; docs/hardware_bridge.md, \"Safety layer\")", 0.0, 1000.0),
]


def _mode(what: str) -> Param:
    return Param("mode", "lockstep", str, what, choices=MODES, read_only=True)

#: what a plausible input is (docs/robustness.md, "Plausibility"): the joint controllers' and
#: the computed-torque baseline's, around each joint's limits
GUARD_MARGINS: tuple[Param, ...] = (
    Param("guard.position_margin", 0.1, float, "a state or reference beyond the joint's position limits by more than this (rad) is refused", 0.0),
    Param("guard.velocity_margin", 0.5, float, "a measured velocity beyond (1 + this) times the joint's velocity limit is refused, and so is a position or reference that moves faster", 0.0),
    Param("guard.jump_margin", 0.01, float, "a position (or reference) jump between samples is allowed this much (rad) beyond what the velocity allows (noise, quantization)", 0.0),
)

JOINT_CONTROLLER: tuple[Param, ...] = (
    Param("joint", "", str, "the joint this controller drives (a name from the URDF)", read_only=True),
    Param("controller_type", "neural", str, "control law", choices=("neural", "pid"), read_only=True),
    Param("sample_time", 0.0025, float, "control period T (s)", 0.0, 1.0, open_low=True, read_only=True),
    Param("tau_max", 1.0, float, "torque bound tau_max (N m), eq. (24)", 0.0, open_low=True),
    Param("velocity_source", "measured", str, "chi2: the measured velocity or the backward difference of the position", choices=VELOCITY_SOURCES),
    Param("activation", "logistic", str, "activation S(.) of the RHONN", choices=ACTIVATIONS),
    Param("beta", 1.0, float, "slope of S(.)", 0.0, open_low=True),
    Param("block1_terms", ["S(chi1)"], "str[]", "regressor of x1, eq. (18) by default (high-order terms of (3) allowed)"),
    Param("block2_terms", ["S(chi1)", "S(chi2)"], "str[]", "regressor of x2, eq. (18) by default"),
    Param("w1_prime", 0.0025, float, "fixed controllability weight w1' of block 1, (18) (non-zero)", nonzero=True),
    Param("w2_prime", 0.001, float, "fixed controllability weight w2' of block 2, (18) (non-zero)", nonzero=True),
    Param("w1_initial", [0.0], "float[]", "initial adjustable weights of block 1 (one value: all)"),
    Param("w2_initial", [0.0], "float[]", "initial adjustable weights of block 2 (one value: all)"),
    *_ekf(1, 1.0e3, 1.0e-2, 1.0e-6),
    *_ekf(2, 1.0e3, 1.0e-3, 1.0e-2),
    Param("k1", 0.5, float, "block 1 pole, |k1| < 1, eq. (20)", -1.0, 1.0, open_low=True, open_high=True),
    Param("k2", 0.5, float, "block 2 pole, |k2| < 1, eq. (23); 0 gives (25)", -1.0, 1.0, open_low=True, open_high=True),
    Param("pid.kp", 0.0, float, "PID proportional gain (N m/rad)", 0.0),
    Param("pid.ki", 0.0, float, "PID integral gain (N m/(rad s))", 0.0),
    Param("pid.kd", 0.0, float, "PID derivative gain (N m s/rad)", 0.0),
    Param("pid.derivative_filter", 0.002, float, "PID derivative filter time constant (s)", 0.0),
    Param("pid.derivative", "error", str, "what the PID's derivative term differentiates: the position error's backward difference (error), or the reference's velocity less the measured one (velocity: needs velocity_source measured; behind a drive whose state is up to a servo cycle old, the difference kicks; docs/tuning.md, \"The PID's derivative\")", choices=PID_DERIVATIVES),
    Param("pid.antiwindup_time", 0.05, float, "PID back-calculation anti-windup time constant (s)", 0.0, open_low=True),
    Param("state_topic", "", str, "JointState input; empty: /<joint>/state"),
    Param("reference_topic", "", str, "JointTrajectory preview input; empty: /<joint>/reference"),
    Param("command_topic", "", str, "JointState effort output; empty: /<joint>/effort_command"),
    Param("signals_topic", "", str, "internal signals output; empty: /<joint>/controller_signals"),
    Param("arm_state_topic", SAFETY_STATE, str, "std_msgs/String, the bridge's safety state (latched): while it is not armed or active the controller is suspended (every sample refused, nothing trained) and it restarts from the joint's state when the arm is armed again (docs/hardware_bridge.md, \"Re-arming\"); empty: not followed"),
    _mode("loop of the run: lockstep buffers a state until its reference window arrives; realtime refuses the sample (zero effort) when none arrives before the next state"),
    *QOS,
    Param("expected_delay", 0.0, float, "neural: seconds from a sample instant until its command acts on the arm (computation, transport, the drive; plant_sim's actuation_delay in simulation); > 0 selects the delay-aware law, 0 is the paper's law (docs/delay.md)", 0.0, 1.0),
    Param("velocity_observer_gain", 0.5, float, "neural, delay-aware law only: gain L of chi2 = x2 + L (measured - x2), the identifier's velocity prediction corrected by the measurement (docs/delay.md [D8])", 0.0, 1.0, open_low=True),
    # guards (docs/robustness.md): plausibility of every input, bounded recovery, divergence
    Param("urdf_file", "", str, "robot description (a file in urdf/, or a path) whose <limit lower upper velocity> of this joint gives position_limits and velocity_limit when those are not set; with neither, the controller does not start (nbc fills the limits from the experiment's robot)"),
    Param("position_limits", [], "float[]", "[lower, upper] of the joint (rad); empty: from urdf_file (nbc fills it from the experiment's robot)"),
    Param("velocity_limit", 0.0, float, "velocity limit of the joint (rad/s); 0: from urdf_file (nbc fills it from the experiment's robot)", 0.0),
    Param("guard.position_unbounded", False, bool, "the joint has no position limits (a continuous joint): position_limits is not needed, and only the velocity and jump checks apply to positions"),
    *GUARD_MARGINS,
    Param("recovery.ramp_time", 0.02, float, "after a refused stretch, a gap, a restart or a divergence reset the torque moves to the law's output by at most tau_max per this time (s); 0: at once", 0.0, 10.0),
    Param("recovery.blend_time", 0.5, float, "and when such a recovery finds the joint further than recovery.blend_error from its reference, the law re-engages from the joint's position and velocity, joining the reference over this time (s; longer for a large error); 0: the law pulls the error back at once", 0.0, 60.0),
    Param("recovery.resume_blend_time", 2.0, float, "when the arm takes commands again after its bridge left active (armed after damping, stopped, disarmed or the E-stop; also the first arm of a bridge that starts disarmed), the law restarts from the joint's state and the blend lasts at least this long (s): the arm joins a reference that ran on from rest, gently (docs/hardware_bridge.md, \"Re-arming\")", 0.0, 60.0),
    Param("recovery.blend_error", 0.01, float, "the tracking error (rad) above which a recovery re-engages through recovery.blend_time", 0.0),
    Param("divergence.weight_max", 1.0e5, float, "neural: a flag when an adjustable weight leaves +-this", 0.0, open_low=True),
    Param("divergence.covariance_time", 60.0, float, "neural: every diagonal entry of an EKF's P is capped at p0 + q (this / T): the P this many seconds without any excitation make (the fault-free runs stay below 17 s of it)", 0.0, open_low=True),
    Param("divergence.position_error_max", 0.01, float, "neural: a flag when |identification error| stays above this (rad) for divergence.error_time", 0.0, open_low=True),
    Param("divergence.velocity_error_max", 2.0, float, "neural: a flag when |velocity identification error| stays above this (rad/s) for divergence.error_time", 0.0, open_low=True),
    Param("divergence.error_time", 0.1, float, "neural: how long (s) an identification error must persist to be flagged", 0.0, open_low=True),
    Param("divergence.latch_resets", 3, int, "neural: this many divergence resets within divergence.latch_window latch the controller (every sample refused, zero torque, until it is restarted); 0: never", 0, 1000),
    Param("divergence.latch_window", 10.0, float, "neural: the window (s) of divergence.latch_resets", 0.0, open_low=True),
    Param("divergence.saturation_time", 0.8, float, "neural: a flag when the law stays saturated this long (s), a break cancelling four times its length (the 2 kg payload case reaches 0.58 s)", 0.0, open_low=True),
    # excitation (core/excitation.py; docs/robots.md, "Tuning from a bag"): a known torque added to the command
    Param("excitation.fraction", 0.0, float, "excitation run: a known torque e(k), a function of the sample index alone (never of the state), is added to the command, peak this fraction of tau_max; the sum is clipped to +-tau_max (0: off; the excitation scenario sets it; docs/robots.md, \"Tuning from a bag\")", 0.0, 0.5),
    Param("excitation.signal", "multisine", str, "the excitation's signal: a multisine on this joint's share of the frequency grid, or a held pseudo-random binary sequence", choices=("multisine", "prbs")),
    Param("excitation.band", [6.0, 250.0], "float[]", "[low, high] (rad/s) of the excitation's frequencies (prbs: held 2 pi / (high T) samples)", 0.0, open_low=True),
    Param("excitation.index", 0, int, "this joint's share of the excitation's frequency grid (every excitation.joints-th line from this one; prbs: its seed), so no two joints are excited at one frequency; nbc sets it per joint", 0, 1000),
    Param("excitation.joints", 1, int, "how many joints share the excitation's frequency grid; nbc sets it", 1, 1000),
    Param("excitation.period", 4.0, float, "the excitation repeats after this (s); the multisine's lines are 2 pi / period apart", 0.01, 3600.0),
    Param("excitation.fade_time", 0.5, float, "the excitation fades in linearly over this (s) from the first sample", 0.0, 60.0),
)

COMPUTED_TORQUE: tuple[Param, ...] = (
    Param("joints", ["shoulder", "elbow"], "str[]", "joints, in the URDF order", read_only=True),
    Param("sample_time", 0.0025, float, "control period T (s)", 0.0, 1.0, open_low=True, read_only=True),
    Param("kp", [400.0, 400.0], "float[]", "outer-loop stiffness per joint (1/s^2)", 0.0),
    Param("kd", [40.0, 40.0], "float[]", "outer-loop damping per joint (1/s)", 0.0),
    Param("velocity_source", "measured", str, "joint velocities: measured or backward difference of the positions", choices=VELOCITY_SOURCES),
    Param("friction_compensation", True, bool, "add the nominal viscous and Coulomb friction"),
    Param("coulomb_velocity", 0.01, float, "smoothing width of the Coulomb compensation (rad/s)", 0.0, open_low=True),
    Param("tau_max", [150.0, 15.0], "float[]", "torque bound per joint (N m)", 0.0, open_low=True),
    Param("urdf_file", "itl_2dof.urdf", str, "the nominal model, in urdf/"),
    Param("gravity", 9.81, float, "gravity of the nominal model (m/s^2; the URDF does not hold it)", 0.0),
    Param("arm_state_topic", SAFETY_STATE, str, "std_msgs/String, the bridge's safety state (latched): while the arm takes no commands the controller is suspended (zero torque), and armed again it joins the reference from where the arm is over resume_blend_time (docs/hardware_bridge.md, \"Re-arming\"); empty: not followed"),
    Param("resume_blend_time", 2.0, float, "armed again, the reference is joined from the arm's position and velocity over this time (s); 0: at once", 0.0, 60.0),
    # a sample with any joint's state or reference outside these, around the nominal robot's
    # limits, is refused: zero torque, no command in realtime (docs/robustness.md)
    *GUARD_MARGINS,
    _mode("loop of the run: lockstep buffers /joint_states until every reference window arrives; realtime refuses the sample when none arrives before the next one"),
    *QOS,
)

REFERENCE_GENERATOR: tuple[Param, ...] = (
    Param("joint", "", str, "the joint this reference is for", read_only=True),
    Param("sample_time", 0.0025, float, "sample time T of the preview points (s)", 0.0, 1.0, open_low=True, read_only=True),
    Param("preview_points", 3, int, "points per message: x_d at k, k+1, ... (>= 3 for the block controller; >= publish_period + 3)", 3, 100000),
    Param("publish_period", 1, int, "a window every this many samples (1: on every /clock tick); > 1 publishes ahead: the window of k covers k .. k + preview_points - 1, so the controllers never wait for it", 1, 100000),
    Param("type", "paper", str, "trajectory kind", choices=REFERENCE_TYPES),
    Param("b", 0.0, float, "paper: offset amplitude b (rad)"),
    Param("c", 0.0, float, "paper: sinusoid amplitude c (rad)"),
    Param("d", -1.0, float, "paper: envelope rate d (< 0, 1/s^3)", high=0.0, open_high=True),
    Param("omega", 1.0, float, "paper/sinusoid: frequency (rad/s)"),
    Param("value", 0.0, float, "constant: position (rad)"),
    Param("initial", 0.0, float, "smooth_step: start position (rad)"),
    Param("final", 0.0, float, "smooth_step: end position (rad)"),
    Param("start", 0.0, float, "smooth_step: start time (s)", 0.0),
    Param("duration", 1.0, float, "smooth_step/chirp: duration (s)", 0.0, open_low=True),
    Param("offset", 0.0, float, "paper/sinusoid/chirp: offset (rad); paper: x_d = offset + (1 - e^{d t^3})(b + c sin(omega t))"),
    Param("amplitude", 0.0, float, "sinusoid/chirp: amplitude (rad)"),
    Param("phase", 0.0, float, "sinusoid: phase (rad)"),
    Param("omega0", 1.0, float, "chirp: start frequency (rad/s)"),
    Param("omega1", 10.0, float, "chirp: end frequency (rad/s)"),
    Param("file", "", str, "table: CSV file (time, position...)"),
    Param("column", "", str, "table: column name (empty: the second)"),
    Param("topic", "", str, "output topic; empty: /<joint>/reference"),
    Param("arm_state_topic", SAFETY_STATE, str, "std_msgs/String, the bridge's safety state (latched): the trajectory stands while the arm takes no commands and goes on from there when it does again, so an arm armed late starts it where it was left (docs/hardware_bridge.md, \"Re-arming\"); empty: the trajectory follows the clock alone"),
    Param("resume_time", 1.0, float, "when the trajectory goes on after standing, its pace rises smoothly from 0 to 1 over this time (s), so it starts again from rest, not at the speed it had when it stopped; 0: at once", 0.0, 60.0),
    _mode("the loop's mode: in realtime the windows are in the loop's chain (a window later than its slack makes the controllers refuse samples), so thread_priority applies"),
    Param("thread_priority", GENERATOR_PRIORITY, int, "realtime: SCHED_FIFO priority of this process's threads (0: the default scheduler), below the loop's nodes' (50): at the same priority its wake-ups on /clock took cores from the controllers (p99 latency 1.0 -> 1.8 ms); where it is not permitted, a warning and the default scheduler", 0, 99),
)

PLANT_SIM: tuple[Param, ...] = (
    Param("robot_name", "itl_2dof", str, "robot name"),
    Param("urdf_file", "itl_2dof.urdf", str, "URDF in urdf/, generated from the parameter table"),
    Param("joints", ["shoulder", "elbow"], "str[]", "joint names, from the URDF", read_only=True),
    Param("urdf_path", "", str, "a robot by its URDF (docs/robots.md): a file (relative to the package share) or package://PKG/PATH; empty: the 2-DOF parameter table (<joint>.mass, ...); per-joint overlay keys <joint>.coulomb_friction, .viscous_friction, .effort_limit, .velocity_limit, .position_lower, .position_upper, .encoder_counts, .soft_lower_limit, .soft_upper_limit, .k_position, .k_velocity", read_only=True),
    Param("robot_description", "", str, "a robot by its URDF text, as ROS nodes take it (instead of urdf_path)", read_only=True),
    Param("locked_joints", [], "str[]", "URDF joints held fixed (grippers, fingers): Pinocchio's reduced model", read_only=True),
    Param("locked_positions", [], "float[]", "positions of the locked joints (rad or m; empty: 0 clipped into each one's limits)", read_only=True),
    Param("payload_frame", "", str, "URDF frame that carries payload_mass (empty: the last body)", read_only=True),
    Param("home_positions", [], "float[]", "URDF robots: the posture experiments start from and generated references move about (empty: 0 clipped into the limits)", read_only=True),
    Param("gravity", 9.81, float, "gravity (m/s^2)", 0.0),
    Param("sample_time", 0.0025, float, "sample time T (s): torque held over T (zero-order hold)", 0.0, 1.0, open_low=True, read_only=True),
    Param("substeps", 10, int, "integration sub-steps per sample", 1, 1000),
    Param("duration", 20.0, float, "experiment length (s); 0 runs until stopped", 0.0),
    Param("initial_positions", [0.0, 0.0], "float[]", "q(0) (rad)"),
    Param("initial_velocities", [0.0, 0.0], "float[]", "dq(0) (rad/s)"),
    Param("payload_mass", 0.0, float, "extra point mass at the tip of the last link (kg)", 0.0),
    Param("friction_scale", 1.0, float, "scale of viscous and Coulomb friction", 0.0),
    Param("coulomb_model", "tanh", str, "Coulomb friction treatment", choices=("tanh", "karnopp")),
    Param("coulomb_velocity", 0.01, float, "Coulomb smoothing / stiction band (rad/s)", 0.0, open_low=True),
    Param("quantize_encoders", False, bool, "quantize measured positions to the encoder counts"),
    Param("dynamics", "pinocchio", str, "forward dynamics", choices=("pinocchio", "closed_form")),
    Param("mode", "lockstep", str, "loop: lockstep (wait for every command) or realtime (wall clock)", choices=MODES, read_only=True),
    *BRIDGE,
    Param("simulated_drive", True, bool, "what is behind this bridge is a simulation: plant_sim's arm always is. The conformance kit reads it: a bridge that does not say true is probed as a real arm, only within nbc conform --max-effort", read_only=True),
    Param("publish_velocity", True, bool, "include the measured velocity in each joint's state"),
    Param("clock_decimation", 1, int, "publish /clock on every N-th sample (and on every re-published one); 1: every sample, which reference generators with publish_period 1 need", 1, 100000),
    Param("wait_for_subscribers", [], "str[]", "more topics that need a subscriber before sample 0 is published (e.g. nbc's monitor, a recorder)"),
    Param("fault.drop_state_every", 0, int, "realtime fault injection (0: off): every N-th sample's per-joint states are not published, as lost best-effort messages (there is no netem here; the tests use it)", 0, 1000000),
    Param("holding_brake", False, bool, "the arm has holding brakes (most geared arms): on while the bridge is disarmed, armed but not yet active, or stopped, so the joints do not move whatever the torque; released while active or damping (docs/hardware_bridge.md, \"Holding brakes\")"),
    Param("brake_engage_time", 0.05, float, "seconds from the bridge leaving active or damping until the brakes hold (a real brake's engagement time: the arm moves at zero torque until then)", 0.0, 1.0),
    Param("actuation_delay", 0.0, float, "seconds from a sample instant until its command starts to act on the arm (computation, transport, the drive's cycle); the previous torque acts until then. Lockstep and in process: command k acts at k T + actuation_delay; realtime: at its arrival plus actuation_delay (docs/hardware_bridge.md, docs/delay.md)", 0.0, 1.0),
    *QOS,
)

def _named(params: tuple[Param, ...], *names: str) -> tuple[Param, ...]:
    """The entries of `params` with these names, in their order there."""
    return tuple(p for p in params if p.name in names)


#: what every bridge to real hardware shares with plant_sim (its robot, sample clock, topics)
_HARDWARE_BRIDGE = (
    *_named(PLANT_SIM, "robot_name", "joints", "urdf_path", "robot_description", "locked_joints",
            "locked_positions", "home_positions", "sample_time", "duration"),
    Param("mode", "realtime", str, "loop: a drive runs on its own clock, so realtime only", choices=("realtime",), read_only=True),
    *BRIDGE,
    *_named(PLANT_SIM, "publish_velocity", "clock_decimation", "wait_for_subscribers", "holding_brake"),
    Param("simulated_drive", False, bool, "what is behind this bridge is a simulation (drive_emulator, the ros2_control stand-in; nbc run --bridge sets it): only then is auto_arm honoured. A bridge to a real arm starts disarmed whatever auto_arm says (the experiment files set it for simulation) and arms on ~/arm"),
    *QOS,
)

#: udp_bridge: a bridge to a drive over UDP (loop/udp_drive.py; docs/hardware_bridge.md, "UDP drive protocol")
UDP_BRIDGE: tuple[Param, ...] = (
    *_HARDWARE_BRIDGE,
    Param("drive.host", "127.0.0.1", str, "the drive's IPv4 address"),
    Param("drive.port", 47100, int, "the drive's UDP port", 1, 65535),
    Param("drive.connect_timeout", 5.0, float, "seconds to wait for the drive's first state at start-up", 0.0, 60.0, open_low=True),
    Param("drive.state_timeout", 0.02, float, "no state from the drive for this long (s): the bridge disarms (zero torque) and says why", 0.0, 1.0, open_low=True),
    Param("drive.holding_brake", False, bool, "the arm has holding brakes its drive applies when disabled (also when the robot's overlay says holding_brake): while the bridge is disarmed, armed and waiting, or stopped, its commands go out without ENABLE, so the drive disables and brakes (docs/hardware_bridge.md, \"Holding brakes\"); false: enabled zero-torque keep-alives, for a drive without brakes"),
)

#: ros2_control_bridge: an adapter to ros2_control's topics (nodes/ros2_control_bridge.py; docs/hardware_bridge.md, "ros2_control")
ROS2_CONTROL_BRIDGE: tuple[Param, ...] = (
    *_HARDWARE_BRIDGE,
    Param("ros2_control.interface", "forward_command_controller", str, "what the adapter talks to: a ForwardCommandController (effort) with joint_state_broadcaster, or topic_based_ros2_control's JointState topics", choices=("forward_command_controller", "topic_based")),
    Param("ros2_control.controller", "effort_controller", str, "forward_command_controller: the controller's name; commands go to /<controller>/commands"),
    Param("ros2_control.controller_joints", [], "str[]", "forward_command_controller: the controller's `joints` parameter, in its order (empty: this bridge's joints)"),
    Param("ros2_control.joint_states_topic", "/joint_state_broadcaster/joint_states", str, "forward_command_controller: joint_state_broadcaster's topic (use_local_topics: true, so it does not clash with this bridge's /joint_states)"),
    Param("ros2_control.commands_topic", "/robot_joint_commands", str, "topic_based: topic_based_ros2_control's joint_commands_topic (sensor_msgs/JointState, effort)"),
    Param("ros2_control.states_topic", "/robot_joint_states", str, "topic_based: topic_based_ros2_control's joint_states_topic"),
    Param("ros2_control.connect_timeout", 10.0, float, "seconds to wait for the first joint state at start-up", 0.0, 60.0, open_low=True),
    Param("ros2_control.state_timeout", 0.02, float, "no joint state for this long (s): the bridge disarms (zero torque) and says why", 0.0, 1.0, open_low=True),
)


RUNNER: tuple[Param, ...] = (
    Param("name", "paper", str, "experiment name written to metrics.json"),
    Param("robot", "itl_2dof", str, "robot parameter file in config/robots/"),
    Param("metrics_from", 0.5, float, "errors count from this time on (s)", 0.0),
    Param("compare_controllers", ["neural", "pid", "computed_torque"], "str[]", "what `nbc compare` runs by default: files of config/controllers"),
    Param("compare_scenarios", ["nominal"], "str[]", "the scenarios `nbc compare` runs by default: files of config/scenarios"),
    Param("excitation", False, bool, "a chirp on top of every joint's paper reference: an excitation run to record a bag for nbc tune --from-bag (config/scenarios/excitation.yaml; docs/robots.md)"),
    Param("tuned_for_delay", 0.0, float, "set by a controller file: the actuation delay (s) its gains are made for; an arm whose joints it has no sections for gets gains derived for that delay (docs/robots.md, \"Gains for a delay\")", 0.0, 0.05),
)

RECORDER: tuple[Param, ...] = (
    Param("output", "", str, "bag directory to create (must not exist); empty: rosbag2_<date>-<time> in the working directory"),
    Param("joints", ["shoulder", "elbow"], "str[]", "joints whose topics belong to the run"),
    Param("run_topics", True, bool, "record every topic of a run: /clock, /joint_states, /plant_sim/step_timing, /plant_sim/safety_state and, per joint, state, effort_command, reference, controller_signals"),
    Param("topics", [], "str[]", "more topics, as name or name:type (e.g. /imu:sensor_msgs/msg/Imu); the type is otherwise taken from discovery"),
    Param("discover", False, bool, "also record every other topic that appears (except those matching exclude)"),
    Param("exclude", ["/rosout", "/parameter_events", ".*/_action/.*"], "str[]", "regular expressions (full match) of topics discovery skips"),
    Param("discovery_period", 0.5, float, "seconds between graph queries once every expected topic is subscribed", 0.01, 60.0),
    Param("depth", 10000, int, "history depth of the recorder's subscriptions (reliable ones lose nothing while the recorder lags by less)", 1, 1000000),
    Param("batch_period", 0.01, float, "after a wake-up the recorder waits this long and takes the batch: fewer wake-ups on a CPU it shares with the loop (depth must hold batch_period of messages per topic)", 0.0, 0.1),
    Param("compression", "zstd", str, "MCAP chunk compression", choices=("zstd", "lz4", "none")),
    Param("chunk_size", 1048576, int, "MCAP chunk size (bytes) at which a chunk is closed", 1024, 1 << 30),
    Param("chunk_time", 0.25, float, "seconds after which an open chunk is closed and flushed: at most this much (plus the queue) is lost when the recorder is killed", 0.01, 1.0),
    Param("fsync", False, bool, "fsync after every chunk (survives a power loss, costs disk latency)"),
    Param("max_duration", 0.0, float, "stop after this many seconds (0: until SIGINT/SIGTERM)", 0.0),
    Param("custom_data", [], "str[]", "key=value pairs stored in metadata.yaml custom_data (run description: experiment, controller, mode, sample_time, metrics_from, effort_limit.<joint>)"),
    Param("ready_file", "", str, "file written (JSON of the subscribed topics) once every expected topic is subscribed"),
)

PLAYER: tuple[Param, ...] = (
    Param("bag", "", str, "bag directory (or .mcap file) to play", read_only=True),
    Param("rate", 1.0, float, "playback rate: recorded time intervals are divided by it", 0.0, 1000.0, open_low=True),
    Param("topics", [], "str[]", "topics to play (empty: all)"),
    Param("exclude", [], "str[]", "topics not to play"),
    Param("clock", False, bool, "publish /clock from the bag's time (the recorded /clock is then not played)"),
    Param("clock_frequency", 0.0, float, "Hz of the published /clock (0: before every message with a newer time)", 0.0),
    Param("fast", False, bool, "ignore the recorded timing: publish as fast as reliable delivery allows (keep-all publishers)"),
    Param("start_offset", 0.0, float, "skip this many seconds at the start of the bag", 0.0),
    Param("wait_for_subscribers", 0, int, "before playing, wait until every topic has this many subscribers", 0, 1000),
    Param("wait_timeout", 10.0, float, "seconds to wait for those subscribers", 0.0),
    Param("depth", 1000, int, "history depth of the publishers", 1, 1000000),
)

SCHEMAS: dict[str, tuple[Param, ...]] = {
    "joint_controller": JOINT_CONTROLLER,
    "computed_torque_controller": COMPUTED_TORQUE,
    "reference_generator": REFERENCE_GENERATOR,
    "plant_sim": PLANT_SIM,
    "nbc": RUNNER,
    "recorder": RECORDER,
    "player": PLAYER,
    "udp_bridge": UDP_BRIDGE,
    "ros2_control_bridge": ROS2_CONTROL_BRIDGE,
}

#: the 2-DOF arm's parameter table, one group per joint: `<joint>.<key>` (sim_plant.params)
ROBOT_TABLE: tuple[Param, ...] = (
    Param("mass", 1.0, float, "link mass (kg)", 0.0, open_low=True),
    Param("length", 1.0, float, "link length, joint to joint (m)", 0.0, open_low=True),
    Param("com", 0.5, float, "centre of mass from the joint axis, along the link (m; <= length)", 0.0),
    Param("inertia", 1.0, float, "inertia about the centre of mass for the rotation axis (kg m^2)", 0.0, open_low=True),
    Param("viscous_friction", 0.0, float, "viscous friction fv (N m s/rad)", 0.0),
    Param("coulomb_friction", 0.0, float, "Coulomb friction fc (N m)", 0.0),
    Param("effort_limit", 1.0, float, "the actuator's torque limit (N m)", 0.0, open_low=True),
    Param("encoder_counts", 1, int, "encoder counts per revolution", 1),
)

#: a URDF robot's overlay, one group per joint: what the URDF lacks or what overrides it
#: (sim_plant.robot.JOINT_KEYS; docs/robots.md)
JOINT_OVERLAY: tuple[Param, ...] = (
    Param("viscous_friction", 0.0, float, "viscous friction (N m s/rad; the URDF's <dynamics damping>)", 0.0),
    Param("coulomb_friction", 0.0, float, "Coulomb friction (N m; the URDF's <dynamics friction>)", 0.0),
    Param("effort_limit", 1.0, float, "torque limit (N m; the URDF's <limit effort>)", 0.0, open_low=True),
    Param("velocity_limit", 1.0, float, "velocity limit (rad/s; the URDF's <limit velocity>)", 0.0, open_low=True),
    Param("position_lower", 0.0, float, "lower position limit (rad; the URDF's <limit lower>)"),
    Param("position_upper", 0.0, float, "upper position limit (rad; the URDF's <limit upper>)"),
    Param("encoder_counts", 1, int, "encoder counts per revolution", 1),
    Param("soft_lower_limit", 0.0, float, "the safety layer's soft lower limit (rad; the URDF's <safety_controller soft_lower_limit>)"),
    Param("soft_upper_limit", 0.0, float, "soft upper limit (rad; <safety_controller soft_upper_limit>)"),
    Param("k_position", 0.0, float, "soft limits' position gain (1/s; <safety_controller k_position>; 0: no soft position limits)", 0.0),
    Param("k_velocity", 0.0, float, "soft limits' velocity gain (N m s/rad; <safety_controller k_velocity>; 0: no safety controller)", 0.0),
)


def per_joint(joints: Iterable[str], group: Iterable[Param]) -> dict[str, Param]:
    """The `<joint>.<key>` entries of a per-joint group (ROBOT_TABLE, JOINT_OVERLAY) for these
    joints, each checked like any declared parameter."""
    return {f"{j}.{p.name}": dataclasses.replace(p, name=f"{j}.{p.name}") for j in joints for p in group}


# ------------------------------------------------------------------------------ cross-field rules
#: a rule between a node's parameters that no single range states: the validated values in,
#: the problem (None: none) out
Rule = Callable[[Mapping[str, Any]], "str | None"]
RULES: dict[str, list[Rule]] = {}


def rule(*kinds: str) -> Callable[[Rule], Rule]:
    """Register a cross-field rule of these schemas; `validate` applies it."""
    def register(fn: Rule) -> Rule:
        for kind in kinds:
            RULES.setdefault(kind, []).append(fn)
        return fn
    return register


def check_rules(kind: str, values: Mapping[str, Any], node: str = "") -> None:
    """Every cross-field rule of `kind` on validated values; ValueError naming the node."""
    for fn in RULES.get(kind, ()):
        problem = fn(values)
        if problem:
            raise ValueError(f"{node or kind}: {problem}")


@rule("reference_generator")
def _window_covers_its_period(p: Mapping[str, Any]) -> str | None:
    """Published every M samples, a window must cover the previews k..k+2 of every sample
    until the next one (docs/ros_interface.md, "Reference windows")."""
    points, period = p["preview_points"], p["publish_period"]
    if points < period + 3:
        return (f"preview_points = {points} with publish_period = {period}: a window must cover the "
                f"previews k..k+2 of every sample until the next one, so preview_points must be at "
                f"least publish_period + 3 = {period + 3}")
    return None


@rule("plant_sim")
def _states_are_dropped_in_realtime_only(p: Mapping[str, Any]) -> str | None:
    if p["fault.drop_state_every"] and p["mode"] != "realtime":
        return (f"parameter fault.drop_state_every = {p['fault.drop_state_every']}: states are dropped "
                "in realtime only (lockstep would wait for their commands)")
    return None


def _span_at_most(p: Mapping[str, Any], key: str, bound_s: float, what: str) -> str | None:
    """A count of periods `key` whose span in seconds (x sample_time) must be at most bound_s."""
    span = p[key] * p["sample_time"]
    if span > bound_s + 1e-12:
        return (f"parameter {key} = {p[key]}: with sample_time {p['sample_time']} s that is {span:g} s {what}; "
                f"it must be at most {bound_s} s ({int(bound_s / p['sample_time'] + 1e-9)} periods)")
    return None


@rule("plant_sim", "udp_bridge", "ros2_control_bridge")
def _watchdog_span(p: Mapping[str, Any]) -> str | None:
    """The watchdog's span in seconds is bounded: a dead controller's torque must not act long."""
    return _span_at_most(p, "watchdog_periods", MAX_WATCHDOG_S, "without a command before damping")


@rule("plant_sim", "udp_bridge", "ros2_control_bridge")
def _arm_wait(p: Mapping[str, Any]) -> str | None:
    """An armed wait is bounded: meanwhile the trajectories run and the laws that are up wind up."""
    return _span_at_most(p, "safety.arm_periods", MAX_ARM_WAIT_S, "armed before a silent joint disarms")


@rule("plant_sim", "udp_bridge", "ros2_control_bridge")
def _watchdog_lag(p: Mapping[str, Any]) -> str | None:
    """A lag beyond the watchdog's span means nothing: such commands are refused (too_old)."""
    if p["watchdog_max_lag"] > p["watchdog_periods"]:
        return (f"parameter watchdog_max_lag = {p['watchdog_max_lag']}: must not exceed watchdog_periods "
                f"({p['watchdog_periods']}); commands older than that are refused as too_old")
    return None


@rule("plant_sim", "udp_bridge", "ros2_control_bridge")
def _chatter_variation_beyond_one_way(p: Mapping[str, Any]) -> str | None:
    """A torque that goes one way within its limits varies by 2 of them: a variation rule at or
    below that would take any full-range motion for chatter (loop/safety.py, ChatterWatch)."""
    value = p["safety.chatter_variation"]
    if 0.0 < value <= MONOTONE_VARIATION:
        return (f"parameter safety.chatter_variation = {value!r}: must be 0 (off) or more than "
                f"{MONOTONE_VARIATION:g}, the effort limits a torque going one way within its limits varies by")
    return None


@rule("plant_sim", "udp_bridge", "ros2_control_bridge")
def _safety_lists_per_joint(p: Mapping[str, Any]) -> str | None:
    """The safety layer's per-joint lists: one value for every joint, or one per joint (the
    soft limits may also be empty: the robot's)."""
    n = len(p["joints"])
    for key in ("safety.damping", "safety.position_min", "safety.position_max", "safety.velocity_max",
                "safety.soft_lower_limit", "safety.soft_upper_limit", "safety.k_position", "safety.k_velocity"):
        values = p[key]
        if len(values) not in (0 if key != "safety.damping" else 1, 1, n):
            return f"parameter {key} = {list(values)}: one value for every joint, or {n} (one per joint of {p['joints']})"
    return None


@rule("plant_sim")
def _centre_of_mass_on_the_link(p: Mapping[str, Any]) -> str | None:
    for joint in p["joints"]:
        com, length = p.get(f"{joint}.com"), p.get(f"{joint}.length")
        if com is not None and length is not None and com > length:
            return (f"parameter {joint}.com = {com!r}: must be <= {joint}.length = {length!r} (the centre of "
                    "mass lies on the link)")
    return None


@rule("plant_sim")
def _position_limits_in_order(p: Mapping[str, Any]) -> str | None:
    for joint in p["joints"]:
        lower, upper = p.get(f"{joint}.position_lower"), p.get(f"{joint}.position_upper")
        if lower is not None and upper is not None and not lower < upper:
            return (f"parameters {joint}.position_lower = {lower!r} and {joint}.position_upper = {upper!r}: "
                    "the lower limit must be below the upper")
    return None


@rule("computed_torque_controller")
def _one_gain_per_joint(p: Mapping[str, Any]) -> str | None:
    n = len(p["joints"])
    for key in ("kp", "kd", "tau_max"):
        if len(p[key]) != n:
            return f"parameter {key}: {p[key]} needs {n} entries, one per joint of {p['joints']}"
    return None


@rule("joint_controller")
def _expected_delay_is_the_neural_laws(p: Mapping[str, Any]) -> str | None:
    if p["controller_type"] != "neural" and p["expected_delay"] > 0.0:
        return (f"parameter expected_delay = {p['expected_delay']!r} is for the neural law; a PID is "
                "retuned for a delay instead (tools/tune_pid.py --delay, config/controllers/pid_delay.yaml)")
    return None


@rule("joint_controller")
def _pid_velocity_derivative_is_measured(p: Mapping[str, Any]) -> str | None:
    if p["controller_type"] == "pid" and p["pid.derivative"] == "velocity" and p["velocity_source"] != "measured":
        return (f"parameter pid.derivative = velocity needs velocity_source measured, not "
                f"{p['velocity_source']!r}: without a measured velocity the error's difference is the derivative")
    return None


@rule("joint_controller")
def _excitation_band_in_order(p: Mapping[str, Any]) -> str | None:
    """When the excitation is on: [low, high] with low < high, below the sampled loop's
    Nyquist frequency, and a grid share that exists."""
    if p["excitation.fraction"] == 0.0:
        return None
    band = p["excitation.band"]
    if len(band) != 2 or not band[0] < band[1]:
        return f"parameter excitation.band = {list(band)}: it must be [low, high] with low < high (rad/s)"
    nyquist = math.pi / p["sample_time"]
    if band[1] >= nyquist:
        return (f"parameter excitation.band = {list(band)}: its upper end must be below the Nyquist "
                f"frequency pi / T = {nyquist:.4g} rad/s")
    if p["excitation.index"] >= p["excitation.joints"]:
        return (f"parameter excitation.index = {p['excitation.index']}: it must be below excitation.joints "
                f"= {p['excitation.joints']}")
    return None


# ------------------------------------------------------------------------------ validation
def validate(kind: str, values: Mapping[str, Any], *, node: str = "",
             extra_keys: Iterable[str] | Mapping[str, Param] = (), rules: bool = True) -> dict[str, Any]:
    """Defaults filled in, every value checked, then the cross-field rules (`rules` False:
    the caller applies them once it has filled in what depends on other sources, with
    check_rules). `extra_keys`: further keys, checked by their Param where one is given (the
    per-joint groups), else taken as they are. An unknown key is an error naming the node."""
    schema = {p.name: p for p in SCHEMAS[kind]}
    checked = dict(extra_keys) if isinstance(extra_keys, Mapping) else {}
    allowed_extra = set(extra_keys)
    where = f"{node or kind}: "
    result = {name: p.default for name, p in schema.items()}
    for key, value in values.items():
        param = schema.get(key) or checked.get(key)
        if param is not None:
            try:
                result[key] = param.check(value)
            except ValueError as error:
                raise ValueError(where + str(error)) from None
        elif key in allowed_extra or key == "use_sim_time":
            result[key] = value
        else:
            raise ValueError(
                f"{where}unknown parameter {key!r}; declared parameters are: "
                + ", ".join(sorted(schema))
            )
    if rules:
        check_rules(kind, result, node)
    return result
