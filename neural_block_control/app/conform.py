"""`nbc conform`: the conformance kit of a bridge (docs/hardware_bridge.md, "Conformance").

    nbc conform --node plant_sim            # in the bridge's ROS_DOMAIN_ID, before it starts

It probes a running realtime bridge through its topics and services only, as the loop's
controllers and reference generators (so the bridge's start check passes), and prints one
line per rule, PASS or FAIL, exiting 1 on a failure. The rules, in the order they are probed:

    disarmed_at_start  the bridge starts disarmed: commands refused, zero torque echoed; it
                       arms on ~/arm once every joint has commanded
    directions         each joint in turn, the others held: two torque doublets of opposite
                       sign (DIRECTION_FRACTION of its limit, or less where the bridge's
                       model says that moves it further than twice DIRECTION_TARGET_BUMP)
                       must move it the way they push
                       it, as its states say; where the bridge has a model of the arm, the way
                       the model moves it when the torques the bridge applied are replayed on
                       it (a joint still swinging from the last one's doublets bumps as its
                       model does). A joint that moves against them (an encoder or a motor
                       wired the other way round) fails, and the kit stops there: every later
                       rule holds the arm with its states. A joint that does not move
                       (friction, a brake) fails too: raise --direction-effort
    scale              each joint's bump under those doublets, as its states report it, over
                       the bump the bridge's own model of the arm (its URDF and overlay, or
                       its parameter table) predicts under the torques it applied: within
                       1/SCALE_TOLERANCE..SCALE_TOLERANCE. An encoder that reads half the
                       motion (a gear ratio, a decoding) bumps half as far, and its controller
                       would drive the joint twice as far as its reference, past soft limits
                       judged on the readings. Reported, not judged, for a bridge with no model
    arm_timeout        armed while the last joint sends nothing (the others command): the
                       bridge disarms within safety.arm_periods (+ 1) published samples (40
                       where it has no such parameter), zero torque echoed throughout
    joint_names        /joint_states and each /<joint>/state carry the declared names
    effort_echo        the effort echoed (/joint_states) equals the applied command
    latency            state to applied torque: from sample k's instant to when a new command
                       is in force, from the echoed mean torques of torque steps; p50/p99
                       (fails above --max-latency)
    clamp              an over-limit command is applied at the limit and counted clamped (a
                       pulse of 3 x the limit, each sign until it acted over a whole sample)
    non_finite         NaN and Inf commands are refused (counted), nothing non-finite applied
    stale              a command older than the newest accepted one is refused
    future             a command stamped ahead of the newest published sample is refused
    estop              with 3 % of each limit in force, the E-stop topic disarms at once (zero
                       torque echoed from the second published sample after; a bridge with
                       safety.estop_damping: damps within the damping bound, never the torque
                       in force, to stopped and zero torque) and blocks arming
    chatter            the first joint commanded at + and - its limit in turn, every 6 samples:
                       damping latches within safety.chatter_window samples (40 by default)
    swing              the first joint commanded at + and - a share of its limit in turn, every
                       sample, never saturated: its torque varies by safety.chatter_variation
                       (16) effort limits within 3/4 of the window, and damping latches within it
    watchdog_silence   commands stop: damping latches within watchdog_periods (+ 1) samples
                       whose state went out (a bridge's own stalls are not counted)
    watchdog_lag       the first joint's commands all come watchdog_max_lag + 1 samples after
                       their samples (each answers an old state): they act, but damping latches
                       within watchdog_periods (+ 1) published samples, as for a silent one
    watchdog_kill      a controller process is killed (SIGKILL): likewise
    safety_state       /<node>/safety_state (std_msgs/String, latched) says every state the
                       step_timing rows show for 20 samples or more, in their order, and the
                       last one: the joint controllers follow it, suspended
                       while the arm takes no commands (docs/hardware_bridge.md, "Re-arming")
    stamps             every stamp is k T; each joint's states increasing, step_timing
                       consecutive (checked over everything received; a best-effort state the
                       probe did not receive is counted, not failed)

Before it arms the bridge, the kit asks the bridge's model what gravity needs where the arm
is: a joint that needs more than the kit's hold gives (HOLD_SHARE of its limit) would fall
onto its stop, and the kit stops there, naming it.

A rule is judged on a try in which the bridge stayed active until the rule's own trigger and
the commands the rule's judgement rests on came in time. If the bridge leaves active before
(its watchdog latched because the host paused the probe, a drive link timed out), or those
commands came late (the clamp pulse, the last command before a watchdog rule's silence), the
kit names why (the bridge's own line from /rosout), re-arms it and tries the phase again, up
to PHASE_ATTEMPTS times; a bridge that leaves active on every try fails. A bridge that does
not act (disarm, latch damping, count a refusal) is failed on the arm's clock: once
ARM_CLOCK_FACTOR times the published samples it had have gone out without it (410 for
arm_timeout, 110 for the watchdog rules, 40 for a refusal), which no stall of the host
advances.
`--report-only latency` measures and prints a rule without judging it (INFO), for a host
whose own stalls, not the bridge, set the latency's tail.

The probe commands small torques (a few % of each limit), one clamp pulse of 3 x the limit
(3 samples of each sign, up to PULSE_SAMPLES where its commands come late), the chatter
rule's + and - the limit, and the bridge's own damping: run it on a simulated arm, a drive
emulator or a stand-in, or on hardware with its limits set low. A bridge that does not say
it drives a simulation (`simulated_drive: true`) is taken to drive a real arm: the kit probes
it only with --max-effort, the most torque the operator lets a joint apply, at or above each
of the bridge's effort limits (`real_arm_refusal`). It ends with ~/disarm.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from neural_block_control.loop import codec as wire
from neural_block_control.loop.safety import STATE_CODES, STATES, WATCHDOG_HARD_FACTOR, state_name

RULES = ("disarmed_at_start", "arm_timeout", "directions", "scale", "joint_names", "effort_echo", "latency", "clamp", "non_finite", "stale",
         "future", "estop", "chatter", "swing", "watchdog_silence", "watchdog_lag", "watchdog_kill", "safety_state", "stamps")
DISARMED, ARMED, ACTIVE, DAMPING, STOPPED = (STATE_CODES[s] for s in ("disarmed", "armed", "active", "damping", "stopped"))
#: torques the probe commands, as fractions of each joint's limit
STEP_FRACTION = 0.03
#: the directions rule: its torque (a fraction of each joint's limit; --direction-effort), the
#: samples of each level of its doublets, the samples its position readings lag their levels by
#: (the bridge's latency), and the least bump (rad) between the two doublets that judges a way
DIRECTION_FRACTION = 0.2
DIRECTION_SAMPLES = 8
DIRECTION_LAG = 2
DIRECTION_MIN_BUMP = 2e-3
#: the levels of the directions rule's two doublets, a block of DIRECTION_SAMPLES each
DIRECTION_LEVELS = (1, -1, -1, 1, -1, 1, 1, -1)
#: how the directions rule's message of a joint wired the wrong way begins (the kit stops on it)
AGAINST = "moves against its torque"
#: the bump the directions doublets aim at where the bridge has a model of the arm (rad), and
#: in encoder counts at least: the model chooses each joint's torque for it, up to
#: --direction-effort of its limit (a fixed share moved the Panda's wrist 0.25 rad)
DIRECTION_TARGET_BUMP = 0.01
DIRECTION_TARGET_COUNTS = 8
#: the most of each joint's limit the kit's hold (a PD about where the arm was armed) applies
HOLD_SHARE = 0.1
#: the hold's stiffness and damping, as shares of the joint's limit per rad and per rad/s: a
#: constant load of s times the limit sags the joint s / HOLD_STIFFNESS rad
HOLD_STIFFNESS, HOLD_DAMPING = 0.3, 0.03
#: where gravity outweighs the hold, the kit names a posture in the bridge's model where gravity
#: needs at most this share of each limit (a sag of 0.17 rad at most), each joint kept a full
#: hold's sag (HOLD_SHARE / HOLD_STIFFNESS) from the ends of its range
SUGGESTED_SHARE = 0.5 * HOLD_SHARE
#: the scale rule: a joint's bump as its states report it, over the bump its model predicts,
#: must lie within 1 / SCALE_TOLERANCE .. SCALE_TOLERANCE (an encoder off by 2 is outside; a
#: model's inertia or friction 40 % off is inside)
SCALE_TOLERANCE = 1.6
#: samples per level of the torque steps (effort_echo and latency)
STEP_SAMPLES = 8
#: steps per round; rounds go on (up to MAX_ROUNDS) until MIN_JUDGED steps could be judged:
#: a step is judged only where the command in force is known (a loaded machine loses some)
STEPS = 12
MAX_ROUNDS = 4
MIN_JUDGED = 8
#: std_msgs/Bool: true tells the controller process of watchdog_kill to start answering (the
#: n-th process started listens on CHILD_TOPIC_<n>)
CHILD_TOPIC = "/conform_probe/child_go"
#: tries of each refusal case (and of the E-stop's echo) before it fails
REFUSAL_ATTEMPTS = 3
#: s to let the discovery of that process settle before the probe starts judging
CHILD_SETTLE_S = 1.0
#: a state of the step_timing rows lasting this many samples must be on ~/safety_state
LASTING_SAMPLES = 20
#: the most samples each sign of the clamp pulse lasts while its commands come late
PULSE_SAMPLES = 12
#: samples the chatter rule's torque keeps one sign
CHATTER_HALF_PERIOD = 6
#: the swing rule's torque (a share of the limit) stays below this: below the saturation the
#: chatter rule needs (loop/safety.py, SATURATED_SHARE 0.98), with a margin
SWING_MAX_SHARE = 0.9
#: tries of a phase whose precondition (the bridge active) a stall or a fault broke
PHASE_ATTEMPTS = 4
#: a bridge that should act within N of its samples (disarm, latch damping, count a refusal)
#: has failed once ARM_CLOCK_FACTOR x N of them have gone out without it (Probe.spin_until)
ARM_CLOCK_FACTOR = 10
#: the samples within which a bridge counts a refused command (the next sample's row shows it)
REFUSAL_SAMPLES = 4


class Interrupted(Exception):
    """The bridge left active before the rule's trigger: this try cannot judge the rule."""


@dataclass
class Result:
    rule: str
    ok: bool
    message: str
    judged: bool = True   # False: measured and reported only (--report-only)

    def line(self) -> str:
        verdict = ("PASS" if self.ok else "FAIL") if self.judged else "INFO"
        return f"{verdict} {self.rule}: {self.message}"


@dataclass
class Options:
    node: str = "plant_sim"
    joints: list[str] = field(default_factory=list)    # empty: the bridge's `joints` parameter
    rules: list[str] = field(default_factory=lambda: list(RULES))
    start_timeout: float = 60.0
    max_latency: float = 0.0    # s; 0: 2 T
    rt_priority: int = 50       # of the killed controller process (as the loop's controllers)
    domain_id: int | None = None
    report_only: list[str] = field(default_factory=list)   # measured, printed, not judged
    direction_effort: float = DIRECTION_FRACTION   # the directions rule's torque, a fraction of each limit
    max_effort: list[float] = field(default_factory=list)   # N m: one, or one per joint; empty: not given


class ConformanceError(RuntimeError):
    """The probe cannot go on (the bridge stopped, a service does not answer)."""


class NotWithin(ConformanceError):
    """The bridge did not act within the samples given it on the arm's clock (Probe.spin_until)."""


class Refused(ConformanceError):
    """The kit will not probe this bridge as it is set (a real arm at limits it was not allowed)."""


def real_arm_refusal(node: str, joints: Sequence[str], limits: Sequence[float], simulated: bool,
                     max_effort: Sequence[float]) -> str | None:
    """Why the kit will not probe this bridge, or None. The clamp and chatter rules drive a
    joint at its effort limit (the clamp pulse asks for 3 x it, which a bridge that does not
    clamp applies), so on a real arm the bridge's limits are what the kit does to the arm. A
    bridge that does not say it drives a simulation (`simulated_drive: true`) is taken to drive
    a real arm; the operator states the most a joint may apply (--max-effort, N m) and the
    bridge's limits must not exceed it."""
    if simulated:
        return None
    at = ", ".join(f"{j} {lim:g}" for j, lim in zip(joints, limits))
    if not max_effort:
        return (f"/{node} drives a real arm (it does not say simulated_drive: true): the kit drives each "
                f"joint at its effort limit ({at} N m; the clamp rule asks for 3 x it, the chatter rule "
                "+ and - it). Set the bridge's <joint>.effort_limit low for the kit and give the most a "
                "joint may apply with --max-effort N (N m: one value, or one per joint)")
    if len(max_effort) not in (1, len(joints)):
        return f"--max-effort has {len(max_effort)} values for {len(joints)} joints ({', '.join(joints)}): give one or one per joint"
    ceiling = list(max_effort) * len(joints) if len(max_effort) == 1 else list(max_effort)
    over = [f"{j} {lim:g} > {m:g}" for j, lim, m in zip(joints, limits, ceiling) if lim > m]
    if over:
        return (f"/{node} drives a real arm with effort limits above --max-effort ({'; '.join(over)} N m): "
                "lower the bridge's <joint>.effort_limit, or allow more")
    return None


class Probe:
    """The loop's controllers and reference generators as far as a bridge sees them, with a
    record of everything the bridge publishes."""

    def __init__(self, options: Options) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        self.options = options
        self.context = Context()
        domain = options.domain_id if options.domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID", "0"))
        rclpy.init(context=self.context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("conform_probe", context=self.context, start_parameter_services=False)
        self.intruder = rclpy.create_node("conform_intruder", context=self.context, start_parameter_services=False)
        from neural_block_control.nodes.executor import LeanExecutor

        self.executor = LeanExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.intruder)
        # the service clients live on a node of their own for the whole probe (see call())
        from rclpy.executors import SingleThreadedExecutor

        self.client_node = rclpy.create_node("conform_client", context=self.context, start_parameter_services=False)
        self.client_executor = SingleThreadedExecutor(context=self.context)
        self.client_executor.add_node(self.client_node)
        self.clients: dict[str, Any] = {}
        self.policy: Callable[[int, int, float, float], float | None] = lambda i, k, q, dq: 0.0
        self.rows: dict[int, dict[str, float]] = {}
        self.echo: dict[int, list[float]] = {}       # sample k -> mean torque applied over it
        self.sent: dict[tuple[int, int], float] = {}
        self.state_stamps: list[list[int]] = []
        self.names_seen: dict[str, set[tuple[str, ...]]] = {}
        self.k = -1
        self.other_commands: dict[int, int] = {}     # joint -> newest stamp k another node commanded
        self.events: list[tuple[int, str]] = []      # the bridge's safety and backend log lines (k then)
        self.received: dict[int, float] = {}         # sample k -> when its first state came (perf_counter)
        self.safety_states: list[str] = []           # what ~/safety_state said, in order
        self._model: tuple[Any, str] | None = None   # model(): the bridge's model of the arm, or why none

    # ---------------------------------------------------------------------------- set-up
    def model(self) -> tuple[Any, str]:
        """The bridge's own model of the arm from all of its parameters (model_plant), built
        once; or (None, why not)."""
        if self._model is None:
            from rcl_interfaces.srv import ListParameters

            listed = self.call(ListParameters, f"/{self.options.node}/list_parameters", ListParameters.Request(),
                               timeout=self.options.start_timeout)
            self._model = model_plant(self.parameters(list(listed.result.names)), self.options.node,
                                      self.joints, self.T)
        return self._model

    def parameters(self, names: Sequence[str]) -> dict[str, Any]:
        """The bridge's parameters (rcl_interfaces GetParameters); missing ones absent."""
        from rcl_interfaces.srv import GetParameters

        response = self.call(GetParameters, f"/{self.options.node}/get_parameters",
                             GetParameters.Request(names=list(names)), timeout=self.options.start_timeout)
        out = {}
        for name, value in zip(names, response.values):
            v = {1: value.bool_value, 2: value.integer_value, 3: value.double_value, 4: value.string_value,
                 9: list(value.string_array_value), 8: list(value.double_array_value)}.get(value.type)
            if v is not None:
                out[name] = v
        return out

    def configure(self) -> None:
        p = self.parameters(["joints", "sample_time", "watchdog_periods", "watchdog_max_lag",
                             "emergency_stop_topic", "safety.chatter_window", "safety.chatter_variation",
                             "safety.arm_periods",
                             "safety.estop_damping", "safety.damping_effort_fraction", "simulated_drive"])
        self.joints = list(self.options.joints or p.get("joints") or [])
        if not self.joints:
            raise ConformanceError(f"/{self.options.node} has no `joints` parameter: give --joints")
        self.T = float(p.get("sample_time", 0.0025))
        self.t_ns = int(round(self.T * 1e9))
        self.periods = int(p.get("watchdog_periods", 4))
        self.max_lag = int(p.get("watchdog_max_lag", 1))   # a bridge without it: the default
        self.estop_topic = p.get("emergency_stop_topic", "/emergency_stop")
        self.chatter_window = int(p.get("safety.chatter_window", 40))   # a bridge without it: the default
        self.chatter_variation = float(p.get("safety.chatter_variation", 16.0))   # likewise
        self.arm_periods = int(p.get("safety.arm_periods", 40))         # likewise
        self.estop_damping = bool(p.get("safety.estop_damping", False))  # the E-stop's stop category 1
        self.damping_fraction = float(p.get("safety.damping_effort_fraction", 0.3))
        limits = self.parameters([f"{j}.effort_limit" for j in self.joints])
        missing = [j for j in self.joints if f"{j}.effort_limit" not in limits]
        if missing:   # a URDF robot's limits are its URDF's, as the bridge's own model has them
            plant, _ = self.model()
            if plant is None:
                raise ConformanceError(f"/{self.options.node} declares no effort_limit for {missing}, and gives no "
                                       "model of the arm that has them")
            limits = {f"{j.name}.effort_limit": j.effort_limit for j in plant.robot.joints} | limits
        self.limits = [float(limits[f"{j}.effort_limit"]) for j in self.joints]
        self.simulated = p.get("simulated_drive") is True   # not declared: a real arm
        refusal = real_arm_refusal(self.options.node, self.joints, self.limits, self.simulated, self.options.max_effort)
        if refusal:
            raise Refused(refusal)   # before the probe publishes or subscribes to anything
        self._create_endpoints()
        from std_srvs.srv import Trigger

        for what in ("arm", "disarm"):   # now, not while a rule runs (see call())
            name = f"/{self.options.node}/{what}"
            self.clients[name] = self.client_node.create_client(Trigger, name)

    def _create_endpoints(self) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool
        from trajectory_msgs.msg import JointTrajectory

        from neural_block_control.nodes.common import CLOCK_QOS, JOINT_STATES_QOS, RECORD_QOS, REFERENCE_QOS

        node = self.node
        best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        n = len(self.joints)
        self.state_stamps = [[] for _ in range(n)]
        self.commands = [node.create_publisher(JointState, f"/{j}/effort_command", reliable) for j in self.joints]
        self.extra = [self.intruder.create_publisher(JointState, f"/{j}/effort_command", reliable) for j in self.joints]
        self.estop = self.intruder.create_publisher(Bool, self.estop_topic, reliable)
        for i, joint in enumerate(self.joints):
            node.create_subscription(JointState, f"/{joint}/state", lambda d, i=i: self._on_state(i, d),
                                     best_effort, raw=True)
            node.create_subscription(JointTrajectory, f"/{joint}/reference", lambda _d: None, REFERENCE_QOS, raw=True)
            node.create_publisher(JointTrajectory, f"/{joint}/reference", REFERENCE_QOS)
            # reliable: the newest sample the killed controller commanded must not be missed
            self.intruder.create_subscription(JointState, f"/{joint}/effort_command",
                                              lambda d, i=i: self._on_other_command(i, d), reliable, raw=True)
        node.create_subscription(Clock, "/clock", lambda _d: None, CLOCK_QOS, raw=True)
        node.create_subscription(JointState, f"/{self.options.node}/step_timing", self._on_timing, RECORD_QOS, raw=True)
        node.create_subscription(JointState, "/joint_states", self._on_joint_states, JOINT_STATES_QOS, raw=True)
        from rcl_interfaces.msg import Log

        log_qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(Log, "/rosout", self._on_log, log_qos)   # why the bridge left active
        from std_msgs.msg import String

        from neural_block_control.nodes.common import LATCHED_QOS

        # as a joint controller reads it (a deeper history: every change, not only the newest)
        latched = QoSProfile(depth=100, reliability=LATCHED_QOS.reliability, durability=LATCHED_QOS.durability)
        node.create_subscription(String, f"/{self.options.node}/safety_state",
                                 lambda msg: self.safety_states.append(msg.data), latched)

    # ---------------------------------------------------------------------------- callbacks
    def _on_state(self, i: int, data: bytes) -> None:
        ns, names, q, dq, _ = wire.decode_joint_state(data)
        self.state_stamps[i].append(ns)
        self.names_seen.setdefault(f"/{self.joints[i]}/state", set()).add(tuple(names))
        k = ns // self.t_ns
        self.k = max(self.k, k)
        self.received.setdefault(k, time.perf_counter())
        value = self.policy(i, k, q[0] if q else math.nan, dq[0] if dq else math.nan)
        if value is not None:
            self.send(i, ns, value)

    def send(self, i: int, stamp_ns: int, value: float) -> None:
        """Joint i's command stamped `stamp_ns`, as the loop's controller would send it."""
        self.sent[(i, stamp_ns // self.t_ns)] = value
        self.commands[i].publish(wire.encode_joint_state(stamp_ns, (self.joints[i],), (), (), (value,)))

    def _on_other_command(self, i: int, data: bytes) -> None:
        ns = wire.decode_joint_state(data)[0]
        if (i, ns // self.t_ns) not in self.sent:
            self.other_commands[i] = max(self.other_commands.get(i, -1), ns // self.t_ns)

    def _on_timing(self, data: bytes) -> None:
        ns, names, values, _, _ = wire.decode_joint_state(data)
        self.rows[ns // self.t_ns] = dict(zip(names, values))
        self.rows[ns // self.t_ns]["_ns"] = ns

    def _on_log(self, msg: Any) -> None:
        if msg.name == self.options.node and msg.msg.startswith(("safety:", "backend:")):
            self.events.append((self.k, msg.msg))

    def _on_joint_states(self, data: bytes) -> None:
        ns, names, _, _, effort = wire.decode_joint_state(data)
        self.names_seen.setdefault("/joint_states", set()).add(tuple(names))
        if ns % self.t_ns == 0 and ns > 0:
            self.echo[ns // self.t_ns - 1] = list(effort)

    # ---------------------------------------------------------------------------- helpers
    def spin_until(self, condition: Callable[[], bool], timeout: float, what: str,
                   samples: int | None = None, since: int | None = None) -> None:
        """Answer and record until condition() holds: at most `timeout` s, and with `samples`,
        until that many samples after sample `since` (the newest state's, by default) have
        gone out by the bridge's step_timing rows (NotWithin, a ConformanceError, says so).
        That second bound is the arm's clock, which no stall of this host or of the bridge
        advances: a bridge that should have acted within some samples of its own and has not
        after ARM_CLOCK_FACTOR times as many has failed, however fast the wall clock went
        meanwhile. The wall clock only bounds a bridge that publishes nothing."""
        deadline = time.monotonic() + timeout
        after = self.k if since is None else since
        counted, gone = after, 0   # rows looked at up to here; the published samples among them
        while not condition():
            if samples is not None:
                top = max(self.rows, default=after)
                gone += sum(self.published(k) for k in range(counted + 1, top + 1))
                counted = max(counted, top)
                if gone >= samples:
                    raise NotWithin(f"not within {samples} published samples waiting for {what}")
            if time.monotonic() > deadline:
                raise ConformanceError(f"timed out after {timeout} s waiting for {what}")
            self.executor.spin_once(0.01)

    def published(self, k: int) -> bool:
        """Whether sample k's state went out: its step_timing row's wall_time_s differs from
        the previous sample's (the samples one tick integrated share one; unknown: counted as
        if it did)."""
        row, previous = self.rows.get(k), self.rows.get(k - 1)
        if row is None or previous is None:
            return True
        return row.get("wall_time_s") != previous.get("wall_time_s")

    def between(self) -> None:
        """Between two steps of the probe's own computation (the model's): answer what the
        bridge sent, and give the core to a thread of the same SCHED_FIFO priority (the
        bridge, on this core) that waits for it."""
        self.executor.spin_once(0.0)
        os.sched_yield()

    def spin_for(self, seconds: float) -> None:
        """Go on answering and recording for `seconds`."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(0.01)

    def spin_samples(self, n: int) -> int:
        """Go on for n more samples (by the states received); the newest k then."""
        target = self.k + n
        self.spin_until(lambda: self.k >= target, max(2.0, 20 * n * self.T), f"{n} more samples")
        return self.k

    def settle_rows(self, k: int) -> None:
        """Wait until step_timing has reached sample k (its rows come after the states)."""
        self.spin_until(lambda: bool(self.rows) and max(self.rows) >= k, 2.0, f"step_timing of sample {k}")

    def fresh(self, joint: str, k: int) -> bool:
        """Whether step_timing has sample k and joint's command for it came in time (a
        finite `<joint>_arrival_s`; a row without the field: not known to be late)."""
        row = self.rows.get(k)
        return row is not None and math.isfinite(row.get(f"{joint}_arrival_s", 0.0))

    def newest_row(self) -> dict[str, float]:
        return self.rows[max(self.rows)] if self.rows else {}

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 5.0) -> Any:
        """A service call; the loop goes on answering meanwhile. The clients live on a node of
        their own for the whole probe: a client made and destroyed per call is discovered by
        every process of the loop each time, a stall of the loop just when a rule begins."""
        client = self.clients.get(name)
        if client is None:
            client = self.clients[name] = self.client_node.create_client(srv_type, name)
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise ConformanceError(f"service {name} is not available")
            self.client_executor.spin_once(0.002)
            self.executor.spin_once(0.0)
        future = client.call_async(request)
        while not future.done() and time.monotonic() < deadline:
            self.client_executor.spin_once(0.002)
            self.executor.spin_once(0.0)
        if not future.done():
            client.remove_pending_request(future)
            raise ConformanceError(f"service {name} did not answer within {timeout} s")
        return future.result()

    def trigger(self, what: str) -> tuple[bool, str]:
        from std_srvs.srv import Trigger

        result = self.call(Trigger, f"/{self.options.node}/{what}", Trigger.Request())
        return result.success, result.message

    def intrude(self, joint: int, k: int, value: float) -> None:
        """A command from a second publisher, stamped k T."""
        self.extra[joint].publish(wire.encode_joint_state(k * self.t_ns, (self.joints[joint],), (), (), (value,)))

    def refused(self) -> float:
        return self.newest_row().get("refused_commands", math.nan)

    def close(self) -> None:
        import rclpy

        self.client_executor.shutdown(timeout_sec=0.5)
        self.client_node.destroy_node()
        self.executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        self.intruder.destroy_node()
        rclpy.try_shutdown(context=self.context)


# ------------------------------------------------------------------------------ the rules
def doublet_bump(position: Callable[[int], float], first: int) -> float:
    """The directions rule's measure (DIRECTION_LEVELS, DIRECTION_SAMPLES a level): the first
    doublet's bump, from `first` (its start plus DIRECTION_LAG), less the second's; a drift
    and a constant acceleration cancel."""
    D = DIRECTION_SAMPLES
    at = [position(first + m * D) for m in range(len(DIRECTION_LEVELS) + 1)]
    return (at[2] - 0.5 * (at[0] + at[4])) - (at[6] - 0.5 * (at[4] + at[8]))


def doublet_torque(a: float, k: int, start: int) -> float | None:
    """The probed joint's torque at sample k under doublets of `a` N m that begin at sample
    `start` (DIRECTION_LEVELS, DIRECTION_SAMPLES a level); None before or after them (the
    joint is held then)."""
    level = (k - start) // DIRECTION_SAMPLES
    return a * DIRECTION_LEVELS[level] if 0 <= level < len(DIRECTION_LEVELS) else None


def replayed_bump(plant: Any, q0: Sequence[float], dq0: Sequence[float], torques: Sequence[Sequence[float]],
                  k0: int, first: int, joint: int, between: Callable[[], None] = lambda: None) -> float:
    """doublet_bump of `joint` on a model of the arm (sim_plant ArmPlant) that starts at
    sample k0 in (q0, dq0) and holds each row of `torques` (every joint's) over a sample.
    `between` runs after each step (the probe answers the bridge meanwhile)."""
    plant.reset(q0, dq0)
    q = {k0: float(q0[joint])}
    for k, tau in enumerate(torques, start=k0):
        plant.step(tau)
        q[k + 1] = float(plant.q[joint])
        between()
    return doublet_bump(lambda k: q.get(k, math.nan), first)


def directions_verdict(joints: Sequence[str], bumps: Sequence[float], predicted: Sequence[float] | None,
                       why: str, efforts: Sequence[float]) -> list[tuple]:
    """The directions and scale rules' lines from each joint's bump as read (`bumps`) and as
    the bridge's model predicts it (`predicted`; None, `why`: the bridge has no model; NaN:
    the model could not replay that joint's doublets, so nothing is judged). With a model a
    joint moves the wrong way when its bump has the other sign than the model's, which has the
    arm's own motion under the hold in it (a light joint still swinging from the last one's
    doublets may bump against its torque, and does so in the model too); without one, when
    its bump is negative."""
    share = ", ".join(f"{a:.3g}" for a in efforts) + " N m"
    if predicted is not None and not all(math.isfinite(m) for m in predicted):   # the model cannot say
        lost = ", ".join(j for j, m in zip(joints, predicted) if not math.isfinite(m))
        reason = f"{lost}: no whole state of the arm was received as its doublets began, on every try"
        return [("directions", False, f"not judged: {reason}"), ("scale", False, f"not judged: {reason}")]
    said = ", ".join(f"{j} {b * 1e3:+.3g} mrad" for j, b in zip(joints, bumps))
    still = [f"{j} ({b * 1e3:+.3g} mrad)" for j, b in zip(joints, bumps)
             if not abs(b) >= DIRECTION_MIN_BUMP]   # NaN: a state not received
    modelled = predicted is not None and all(abs(m) >= 0.5 * DIRECTION_MIN_BUMP for m in predicted)
    if modelled:
        against = [f"{j} ({b * 1e3:+.3g} mrad, its model {m * 1e3:+.3g})" for j, b, m in zip(joints, bumps, predicted)
                   if abs(b) >= DIRECTION_MIN_BUMP and b * m < 0.0]
    else:
        against = [f"{j} ({b * 1e3:+.3g} mrad)" for j, b in zip(joints, bumps) if b <= -DIRECTION_MIN_BUMP]
    if against:
        return [("directions", False, f"{AGAINST}: {', '.join(against)} under doublets of {share}: its encoder or "
                                      "its motor is wired the other way round")]
    if still:
        reason = (f"{', '.join(still)} moved less than {DIRECTION_MIN_BUMP * 1e3:g} mrad under doublets of {share} "
                  "(friction, a brake, a state not received): raise --direction-effort")
        return [("directions", False, f"not judged: {reason}"), ("scale", False, f"not judged: {reason}")]
    as_model = (", as its model predicts: " + ", ".join(f"{m * 1e3:+.3g}" for m in predicted)) if modelled else ""
    passed = ("directions", True, f"every joint moves the way its torque pushes it ({said} under doublets of "
                                  f"{share}{as_model})")
    if predicted is None:
        return [passed, ("scale", True, f"not judged: {why}", False)]
    if not modelled:
        small = [f"{j} {m * 1e3:+.3g} mrad" for j, m in zip(joints, predicted) if not abs(m) >= 0.5 * DIRECTION_MIN_BUMP]
        return [passed, ("scale", False, f"not judged: the model predicts {', '.join(small)} only (its friction): "
                                         "raise --direction-effort")]
    return [passed, ("scale", *scale_verdict(joints, [b / m for b, m in zip(bumps, predicted)]))]


def simulated_bump(plant: Any, q0: Sequence[float], limits: Sequence[float], joint: int, a: float,
                   between: Callable[[], None] = lambda: None) -> float:
    """The directions measure of `joint` under doublets of `a` N m on a model of the arm (sim_plant
    ArmPlant) at rest at q0, the other joints under the kit's hold (Hold): what the probe would
    read on that arm. `between` runs after each step."""
    hold = Hold(limits)
    plant.reset(q0, [0.0] * len(q0))
    start = 2
    end = start + len(DIRECTION_LEVELS) * DIRECTION_SAMPLES
    at: dict[int, float] = {}
    for k in range(end + DIRECTION_LAG + 1):
        q, dq = plant.q.tolist(), plant.dq.tolist()
        at[k] = q[joint]
        tau = [hold(j, k, q[j], dq[j]) for j in range(len(q0))]
        doublet = doublet_torque(a, k, start)
        if doublet is not None:
            tau[joint] = doublet
        plant.step(tau)
        between()
    return doublet_bump(lambda k: at[k], start + DIRECTION_LAG)


def direction_efforts(plant: Any, q: Sequence[float], limits: Sequence[float], fraction: float,
                      between: Callable[[], None] = lambda: None) -> list[float]:
    """Each joint's doublet torque (N m): `fraction` of its limit, or less where the model of
    the arm says that moves it further than DIRECTION_TARGET_BUMP (or DIRECTION_TARGET_COUNTS
    of its encoder, where that is more): the torque above its Coulomb friction halved while
    the model's bump stays at the target or over it, then the interval to the first torque
    that fell short halved, until the bump lies between the target and twice it (or four
    halvings have gone). Without a model (plant None) or a posture, that fraction."""
    caps = [fraction * lim for lim in limits]
    if plant is None or not all(math.isfinite(x) for x in q):
        return caps
    out = []
    for i, (joint, cap) in enumerate(zip(plant.robot.joints, caps)):
        count = 2.0 * math.pi / joint.encoder_counts if joint.encoder_counts > 0 else 0.0
        target = max(DIRECTION_TARGET_BUMP, DIRECTION_TARGET_COUNTS * count)
        friction = min(joint.coulomb_friction, cap)
        a, bump = cap, abs(simulated_bump(plant, q, limits, i, cap, between))
        below = None   # a torque whose bump fell short of the target
        for _ in range(8):   # the torque above friction halved while the model's bump stays over the target
            if not bump > 2.0 * target:
                break
            lower = friction + 0.5 * (a - friction)
            smaller = abs(simulated_bump(plant, q, limits, i, lower, between))
            if not smaller >= target:
                below = lower
                break
            a, bump = lower, smaller
        for _ in range(4 if below is not None else 0):   # then halves of the interval, where friction bends it
            if not bump > 2.0 * target:
                break
            middle = 0.5 * (below + a)
            at = abs(simulated_bump(plant, q, limits, i, middle, between))
            if at >= target:
                a, bump = middle, at
            else:
                below = middle
        out.append(a)
    return out


def scale_verdict(joints: Sequence[str], ratios: Sequence[float]) -> tuple[bool, str]:
    """The scale rule's verdict on each joint's bump as read over its model's (ratios)."""
    said = ", ".join(f"{j} {r:.2f}" for j, r in zip(joints, ratios))
    off = [(j, r) for j, r in zip(joints, ratios) if not 1.0 / SCALE_TOLERANCE <= r <= SCALE_TOLERANCE]
    if off:
        who = "; ".join(f"{j} reads {r:.2f} x the bump its model predicts (its controller would drive it "
                        f"{1.0 / r:.2g} x as far as its reference)" for j, r in off)
        return False, (f"{who}, under the torques the bridge applied: an encoder at the wrong scale (a gear ratio, "
                       "a decoding), or a model whose inertia or friction is off (check the URDF and the overlay; "
                       "a larger --direction-effort lessens friction's share)")
    return True, (f"each joint reads its motion at its model's scale ({said} x the predicted bump; within "
                  f"1/{SCALE_TOLERANCE:g}..{SCALE_TOLERANCE:g})")


def model_plant(values: dict[str, Any], node: str, joints: Sequence[str], T: float) -> tuple[Any, str]:
    """A bridge's own model of the arm from its parameters (its URDF and overlay, or its whole
    2-DOF parameter table, as the bridge's safety layer takes them), stepped every T (sim_plant
    ArmPlant, with plant_sim's friction settings where the bridge has them); or (None, why not)."""
    from neural_block_control.params import factory
    from sim_plant.plant import ArmPlant

    try:
        robot = factory.hardware_robot(values, node)
        if robot is None:
            return None, f"/{node} gives no model of the arm (urdf_path, robot_description or the whole parameter table)"
        if list(robot.joint_names) != list(joints):
            return None, f"the model's joints {list(robot.joint_names)} are not the bridge's {list(joints)}"
        plant = ArmPlant(robot, sample_time=T, substeps=int(values.get("substeps", 10)),
                         payload_mass=float(values.get("payload_mass", 0.0)),
                         friction_scale=float(values.get("friction_scale", 1.0)),
                         coulomb_model=str(values.get("coulomb_model", "tanh")),
                         coulomb_velocity=float(values.get("coulomb_velocity", 0.01)))
    except (ValueError, OSError, RuntimeError) as error:
        return None, f"the bridge's model of the arm could not be built: {error}"
    return plant, ""


def _position_at(q: dict[int, float], k: int, reach: int = 3) -> float:
    """A joint's position at sample k from the states received (sample -> position): its own,
    else interpolated between the nearest received on each side within `reach` samples (a
    best-effort state the probe lost), else NaN."""
    if k in q:
        return q[k]
    before = next((j for j in range(k - 1, k - reach - 1, -1) if j in q), None)
    after = next((j for j in range(k + 1, k + reach + 1) if j in q), None)
    if before is None or after is None:
        return math.nan
    return q[before] + (q[after] - q[before]) * (k - before) / (after - before)


def lighter_posture(model: Any, limits: Sequence[float], q: Sequence[float], lower: Sequence[float],
                    upper: Sequence[float], starts: int = 16, steps: int = 200) -> tuple[list[float], float]:
    """A posture near q where gravity (the arm's model: sim_plant ArmModel) needs a smaller share
    of each joint's limit, for the user to start the kit from: (the posture, the largest share
    gravity needs there). A descent of the sum of the squared shares from q, each joint kept a
    hold's sag inside its range; where it stops above SUGGESTED_SHARE (on a range's end), also
    from `starts` postures about q (seeded: the same answer each time), and the nearest to q of
    those that reach it, or else the lowest."""
    lim = np.asarray(limits, dtype=float)
    sag = HOLD_SHARE / HOLD_STIFFNESS
    here = np.asarray(q, dtype=float)
    lo = np.array([a + sag if math.isfinite(a) else x - math.pi for a, x in zip(lower, here)])
    hi = np.array([b - sag if math.isfinite(b) else x + math.pi for b, x in zip(upper, here)])
    hi = np.maximum(hi, lo)   # a range narrower than two sags: its middle

    def shares(x: np.ndarray) -> np.ndarray:
        return model.gravity(x) / lim

    def largest(x: np.ndarray) -> float:
        return float(np.max(np.abs(shares(x))))

    def descend(x: np.ndarray) -> np.ndarray:
        for _ in range(steps):
            s = shares(x)
            if float(np.max(np.abs(s))) <= SUGGESTED_SHARE:
                break
            gradient = 2.0 * (model.gravity_derivative(x) / lim[:, None]).T @ s
            length, before = 0.2 / (float(np.linalg.norm(gradient)) + 1e-12), float(s @ s)
            while length > 1e-6:   # the longest of 0.2 rad, 0.1, ... that lowers the sum
                trial = np.clip(x - length * gradient, lo, hi)
                after = shares(trial)
                if float(after @ after) < before:
                    break
                length *= 0.5
            if length <= 1e-6 or before - float(after @ after) < 1e-7:   # at a minimum, or crawling
                break
            x = trial
        return x

    found = [descend(np.clip(here, lo, hi))]
    worst = [largest(found[0])]
    if worst[0] > SUGGESTED_SHARE:   # stuck (a range's end): start about q as well
        rng = np.random.default_rng(0)
        found += [descend(np.clip(here + rng.uniform(-0.5, 0.5, here.size), lo, hi)) for _ in range(starts)]
        worst += [largest(x) for x in found[1:]]
    light = [i for i, w in enumerate(worst) if w <= SUGGESTED_SHARE]
    best = (min(light, key=lambda i: float(np.linalg.norm(found[i] - here))) if light
            else min(range(len(found)), key=worst.__getitem__))
    return found[best].tolist(), worst[best]


class Hold:
    """The kit's hold of each joint it is not probing: a PD about where the joint was when
    the hold first saw it, at most HOLD_SHARE of its limit (a probe policy)."""

    def __init__(self, limits: Sequence[float]) -> None:
        self.limits = list(limits)
        self.q0: dict[int, float] = {}   # joint -> the position held

    def __call__(self, i: int, k: int, q: float, dq: float) -> float:
        q0 = self.q0.setdefault(i, q)
        lim = self.limits[i]
        value = -HOLD_STIFFNESS * lim * (q - q0) - HOLD_DAMPING * lim * (dq if math.isfinite(dq) else 0.0)
        return max(-HOLD_SHARE * lim, min(HOLD_SHARE * lim, value))

    def posture(self) -> list[float]:
        """The positions held (NaN for a joint not seen yet)."""
        return [self.q0.get(i, math.nan) for i in range(len(self.limits))]


class Kit:
    """The probe's phases; each records its Result."""

    def __init__(self, probe: Probe, options: Options) -> None:
        self.p = probe
        self.options = options
        self.results: list[Result] = []
        self.efforts: list[float] = []   # the directions doublets' torques, chosen at the start

    def record(self, rule: str, ok: bool, message: str, judged: bool = True) -> None:
        """A rule's line; judged=False: it could only be reported here (INFO), as --report-only."""
        if rule in self.options.rules:
            self.results.append(Result(rule, ok, message, judged=judged and rule not in self.options.report_only))

    # ---------------------------------------------------------------------------- interruptions
    def first_not_active(self, start: int, end: int) -> int | None:
        """The first of samples start..end whose step_timing row is not active (a missing
        row: not known to be), or None."""
        rows = self.p.rows
        return next((k for k in range(start, end + 1) if rows.get(k, {}).get("safety_state", ACTIVE) != ACTIVE), None)

    def left_active(self, start: int, end: int) -> str:
        """'' if the bridge was active over samples start..end (their step_timing rows), else
        where it left and why (its safety or backend line on /rosout nearest that sample)."""
        p = self.p
        k = self.first_not_active(start, end)
        if k is None:
            return ""
        name = state_name(p.rows[k]["safety_state"])
        near = [(abs(at - k), e) for at, e in p.events if "-> " + name in e]
        return f"the bridge left active at sample {k} ({min(near)[1] if near else name})"

    def check_active(self, end: int) -> None:
        """Raise Interrupted unless the bridge has been active from its arming up to sample end."""
        self.p.settle_rows(end)
        why = self.left_active(self.active_since, end)
        if why:
            raise Interrupted(why)

    def recover(self) -> None:
        """Active again after an interruption: still first if it was damping, then ~/arm (a
        latch the rows had not shown yet refuses it: then again, once still)."""
        p = self.p
        p.policy = self.hold()
        message = ""
        for _ in range(PHASE_ATTEMPTS):
            p.spin_samples(2)
            if p.newest_row().get("safety_state") == DAMPING:
                self.wait_stopped()
            ok, message = p.trigger("arm")
            if ok and self._active_soon():
                return
        raise ConformanceError(f"not active again after {PHASE_ATTEMPTS} arm requests (the last: {message})")

    def tried(self, rules: Sequence[str], once: Callable[[], list[tuple[str, bool, str]]]) -> None:
        """Record once()'s (rule, ok, message) from its first try that was not interrupted
        (PHASE_ATTEMPTS tries, re-armed in between); the interruptions are named."""
        notes: list[str] = []
        for _ in range(PHASE_ATTEMPTS):
            try:
                outcome = once()
            except Interrupted as why:
                notes.append(str(why))
                self.recover()
                continue
            note = f" (try {len(notes) + 1} of {PHASE_ATTEMPTS}; before: {'; '.join(notes)})" if notes else ""
            for rule, ok, message, *judged in outcome:   # (rule, ok, message[, judged])
                self.record(rule, ok, message + note, *judged)
            return
        for rule in rules:
            self.record(rule, False, f"not judged: interrupted on every try ({'; '.join(notes)})")

    def hold(self) -> "Hold":
        """A gentle PD about where each joint is now (a few % of the limit per 0.1 rad)."""
        return Hold(self.p.limits)

    def arm(self) -> bool:
        p = self.p
        ok, message = p.trigger("arm")
        if not ok:
            raise ConformanceError(f"~/arm refused: {message}")
        return self._active_soon()

    def _active_soon(self) -> bool:
        """Whether the bridge is active within 2 s (every joint commanding); it is active
        since the newest row then."""
        p = self.p
        p.spin_samples(2)
        try:
            p.spin_until(lambda: p.newest_row().get("safety_state") == ACTIVE, 2.0, "the bridge to become active")
        except ConformanceError:
            return False
        self.active_since = max(p.rows)
        return True

    # ---------------------------------------------------------------------------- phases
    def start(self) -> None:
        p = self.p
        if "watchdog_kill" in self.options.rules:
            self.spawn_child()
            # every process discovers the new participant: a stall of the loop (measured here:
            # up to ~0.1 s) that must be over before anything is judged
            p.spin_until(lambda: self.child_go.get_subscription_count() > 0, 30.0, "the controller process")
            p.spin_for(CHILD_SETTLE_S)
        seen: dict[int, float] = {}   # each joint's newest position, where the arm will be armed

        def disarmed(i: int, k: int, q: float, dq: float) -> float:
            seen[i] = q
            return STEP_FRACTION * p.limits[i]   # valid commands while disarmed

        p.policy = disarmed
        p.spin_until(lambda: p.k >= 0, self.options.start_timeout, f"the first state of /{self.options.node}")
        k = p.spin_samples(20)
        p.settle_rows(k - 1)
        rows = [p.rows[j] for j in sorted(p.rows) if j < k]
        states = {row["safety_state"] for row in rows}
        echoed = [e for j, efforts in p.echo.items() if j < k - 1 for e in efforts]
        refused = rows[-1]["refused_commands"] if rows else 0
        ok = states == {DISARMED} and all(e == 0.0 for e in echoed) and refused >= 1
        self.record("disarmed_at_start", ok,
                    f"{len(rows)} samples {'disarmed' if states == {DISARMED} else 'in states ' + str(sorted(states))}, "
                    f"{refused:.0f} commands refused, max |echoed torque| {max(map(abs, echoed), default=0.0):g} N m")
        posture = [seen.get(i, math.nan) for i in range(len(p.joints))]
        weak = self.too_heavy_to_hold(posture)
        if weak:
            raise ConformanceError(weak)
        if {"directions", "scale"} & set(self.options.rules):   # chosen while nothing waits on the probe
            self.efforts = direction_efforts(p.model()[0], posture, p.limits, self.options.direction_effort, p.between)
        if "arm_timeout" in self.options.rules:
            self.arm_wait()
        p.policy = self.hold()
        if not self.arm():
            self.record("disarmed_at_start", False, "not active within 2 s of ~/arm with every joint commanding")
            raise ConformanceError("the bridge did not become active")

    def too_heavy_to_hold(self, q: Sequence[float]) -> str:
        """Why the kit must not arm the arm where it is ('' where it may): the bridge's model
        says gravity needs more than the kit's hold gives some joint (HOLD_SHARE of its limit),
        so that, armed, the joint would fall onto its stop. A bridge with no model: ''."""
        p = self.p
        plant, _ = p.model()
        if plant is None or plant.model is None or not all(math.isfinite(x) for x in q):
            return ""
        gravity = plant.model.gravity(q)
        weak = [f"{j} {g:+.3g} of its {lim:g} N m" for j, g, lim in zip(p.joints, gravity.tolist(), p.limits)
                if abs(g) > HOLD_SHARE * lim]
        if not weak:
            return ""
        joints = plant.robot.joints
        lighter, worst = lighter_posture(plant.model, p.limits, q, [j.position_lower for j in joints],
                                         [j.position_upper for j in joints])
        moved = [f"{j} {x:+.2f}" for j, x, x0 in zip(p.joints, lighter, q) if abs(x - x0) >= 0.005]
        others = ", the other joints where they are" if len(moved) < len(p.joints) else ""
        where = (f"; in the model it needs at most {100 * worst:.2g} % of each limit at {', '.join(moved)} rad{others}"
                 if moved and worst < HOLD_SHARE else "")
        return (f"not armed: the kit holds each joint with at most {100 * HOLD_SHARE:g} % of its limit, and where the "
                f"arm is gravity needs more ({', '.join(weak)}, the bridge's model): armed, it would fall onto its "
                f"stop. Start from a posture where gravity needs less (an arm upright, hanging, or supported{where})")

    def arm_wait(self) -> None:
        """arm_timeout: armed while the last joint's 'controller' sends nothing and the others
        command, the bridge must disarm within arm_periods (+ 1) published samples and apply
        no torque meanwhile (the trajectories would run on and the laws that are up wind up
        against an arm at rest, to meet it when the last controller came)."""
        p = self.p
        silent = len(p.joints) - 1
        hold = self.hold()
        p.policy = lambda i, k, q, dq: None if i == silent else hold(i, k, q, dq)
        ok, message = p.trigger("arm")
        if not ok:
            self.record("arm_timeout", False, f"~/arm refused: {message}")
            return
        k0 = p.k
        wait = max(2.0, 40 * p.arm_periods * p.T)
        # its first rows may be from before the arming: the samples from k0 on, plus the bound's
        within = ARM_CLOCK_FACTOR * (p.arm_periods + 1)

        def first(state: float, after: int) -> int | None:
            return min((k for k, row in p.rows.items() if k > after and row.get("safety_state") == state), default=None)

        def disarmed() -> bool:   # the rows just after k0 may be from before the arming
            armed_at = first(ARMED, k0)
            return armed_at is not None and first(DISARMED, armed_at) is not None
        try:
            p.spin_until(disarmed, wait, "the armed bridge to disarm", samples=within, since=k0)
        except ConformanceError:
            state = state_name(p.newest_row().get("safety_state", math.nan))
            self.record("arm_timeout", False, f"still {state} {p.k - k0} samples after ~/arm with {p.joints[silent]} "
                        f"silent (safety.arm_periods {p.arm_periods})")
            p.trigger("disarm")
            return
        armed_at = first(ARMED, k0)
        left = first(DISARMED, armed_at)
        armed = list(range(armed_at, left))
        published = sum(1 for k in armed if self.p.published(k))
        echoed = [e for k in range(armed_at, left + 1) for e in p.echo.get(k, [])]
        within = bool(armed) and published <= p.arm_periods + 1 and all(e == 0.0 for e in echoed)
        near = [e for at, e in p.events if "-> disarmed" in e]
        self.record("arm_timeout", within,
                    f"{p.joints[silent]} silent: disarmed at sample {left}, {published} published samples armed "
                    f"(safety.arm_periods {p.arm_periods}{')' if published <= p.arm_periods + 1 else '): too late'}, "
                    f"max |echoed torque| {max(map(abs, echoed), default=0.0):g} N m"
                    + (f"; {near[-1]}" if near else ""))

    def directions(self) -> None:
        """directions: each joint in turn, the others held, under two torque doublets of
        opposite sign. A doublet (+, -, -, +) from rest bumps the joint out and back the way
        it pushes: the bump of the first less that of the second (-, +, +, -) cancels a drift
        and a constant acceleration (gravity, the hold). Its sign, against the sign of the bump
        the bridge's model gives under the torques applied (where it has one), is the joint's
        direction as its states report it; their ratio is the scale rule's. A joint's doublets
        of which a state was lost go again (REFUSAL_ATTEMPTS tries). A joint read the wrong
        way fails and the kit stops: each later rule holds the arm with a PD on its states,
        which would push it on."""
        self.tried(("directions", "scale"), self._directions_once)
        wrong = [r for r in self.results if r.rule == "directions" and not r.ok and r.message.startswith(AGAINST)]
        if wrong:
            raise ConformanceError("a joint moves against its torque: the kit stops before holding the arm on its "
                                   "states (check its encoder's and its motor's directions)")

    def _directions_once(self) -> list[tuple]:
        p = self.p
        hold = self.hold()
        plant, why = p.model()
        p.policy = hold
        caps = [self.options.direction_effort * lim for lim in p.limits]
        efforts = list(self.efforts or caps)
        states: dict[int, dict[int, tuple[float, float]]] = {}   # sample -> joint -> (q, dq) as read
        bumps: list[float] = []
        replays: list[tuple | None] = []
        again: list[str] = []
        for i in range(len(p.joints)):
            for _ in range(REFUSAL_ATTEMPTS):   # a best-effort state lost: the joint's doublets again
                start, bump = self._doublets(i, efforts[i], hold, states)
                replay = self._replay_inputs(start, states) if plant is not None else None
                if math.isfinite(bump) and (plant is None or replay is not None):
                    if abs(bump) >= DIRECTION_MIN_BUMP or efforts[i] >= caps[i]:
                        break
                    efforts[i] = caps[i]   # friction the model lacks held it: at the most allowed
                again.append(p.joints[i])
            bumps.append(bump)
            replays.append(replay)
        p.policy = self.hold()
        predicted = None if plant is None else [math.nan if r is None else replayed_bump(plant, *r, i, p.between)
                                                for i, r in enumerate(replays)]
        note = f" (doublets again, a state not received or no motion: {', '.join(again)})" if again else ""
        return [(rule, ok, message + note, *judged) for rule, ok, message, *judged in
                directions_verdict(p.joints, bumps, predicted, why, efforts)]

    def _doublets(self, i: int, a: float, hold: Hold,
                  states: dict[int, dict[int, tuple[float, float]]]) -> tuple[int, float]:
        """Joint i's two doublets of `a` N m, the others held, every state read into `states`:
        (the sample they start at, the bump as read; NaN where a state was not received)."""
        p = self.p
        D, lag = DIRECTION_SAMPLES, DIRECTION_LAG
        start = p.k + 2
        end = start + len(DIRECTION_LEVELS) * D
        q: dict[int, float] = {}

        def policy(j: int, k: int, qj: float, dq: float) -> float:
            states.setdefault(k, {})[j] = (qj, dq)
            if j != i:
                return hold(j, k, qj, dq)
            q[k] = qj
            doublet = doublet_torque(a, k, start)
            return hold(j, k, qj, dq) if doublet is None else doublet

        p.policy = policy
        p.spin_until(lambda: p.k >= end + lag + 1, 5.0 + 20 * (end + lag - p.k) * p.T, "the direction doublets")
        self.check_active(end + lag)
        return start, doublet_bump(lambda k: _position_at(q, k), start + lag)

    def _replay_inputs(self, start: int, states: dict[int, dict[int, tuple[float, float]]]) -> tuple | None:
        """What the bridge's model replays for doublets that began at `start`: (the state of
        every joint at the last sample before it read whole, its velocities, the torques the
        bridge applied from then to the bump's end, the sample they begin at, the bump's
        first sample); None where no whole state was read. A torque the probe did not see
        echoed is the command it sent, or else the one before (a bridge holds its torque)."""
        p = self.p
        n = len(p.joints)
        k0 = next((k for k in range(start, start - 4, -1) if len(states.get(k, {})) == n), None)
        if k0 is None:
            return None
        last = start + len(DIRECTION_LEVELS) * DIRECTION_SAMPLES + DIRECTION_LAG
        torques: list[list[float]] = []
        held = [p.sent.get((j, k0 - 1), 0.0) for j in range(n)]
        for k in range(k0, last):
            echo = p.echo.get(k)
            row = list(echo) if echo and len(echo) == n else [p.sent.get((j, k), held[j]) for j in range(n)]
            torques.append(row)
            held = row
        q0 = [states[k0][j][0] for j in range(n)]
        dq0 = [v if math.isfinite(v) else 0.0 for v in (states[k0][j][1] for j in range(n))]
        return q0, dq0, torques, k0, start + DIRECTION_LAG

    def names(self) -> None:
        p = self.p
        expected = {"/joint_states": {tuple(p.joints)}, **{f"/{j}/state": {(j,)} for j in p.joints}}
        wrong = {t: sorted(p.names_seen.get(t, set())) for t, names in expected.items() if p.names_seen.get(t) != names}
        self.record("joint_names", not wrong, f"{p.joints} on /joint_states and each /<joint>/state" if not wrong
                    else "; ".join(f"{t} carried {v or 'nothing'}" for t, v in wrong.items()))

    def steps(self) -> None:
        """Torque steps between +a and -a, STEP_SAMPLES samples each: the echo must equal the
        command once it is in force; the delay from the sample instant until it is. In rounds
        of STEPS steps until MIN_JUDGED steps of each kind could be measured."""
        p = self.p
        errors: list[float] = []
        delays: list[float] = []
        unjudged = rounds = 0
        windows: list[tuple[int, int]] = []
        notes: list[str] = []
        while rounds < MAX_ROUNDS and (len(errors) < MIN_JUDGED or len(delays) < MIN_JUDGED):
            try:
                start, end, e, d, u = self._step_round()
            except Interrupted as why:   # the round's echo is not the bridge's contract at work
                notes.append(str(why))
                if len(notes) >= PHASE_ATTEMPTS:
                    for rule in ("effort_echo", "latency"):
                        self.record(rule, False, f"not judged: interrupted {len(notes)} times ({'; '.join(notes)})")
                    return
                self.recover()
                continue
            errors, delays, unjudged, rounds = errors + e, delays + d, unjudged + u, rounds + 1
            windows.append((start, end))
        worst = max(errors, default=math.nan)
        skipped = f"; {unjudged} not judged (a stall: no echo, or a command not sent in time)" if unjudged else ""
        skipped += f"; {len(notes)} rounds interrupted ({'; '.join(notes)})" if notes else ""
        ok = worst <= 1e-6 and len(errors) >= MIN_JUDGED
        self.record("effort_echo", ok, f"the echoed torque equals the command in force to "
                    f"{worst:.1e} of the limit ({len(errors)} steps{skipped})" if ok else
                    f"echoed torque differs from the applied command by {worst:.3g} of the limit"
                    f" ({len(errors)} steps judged, at least {MIN_JUDGED} needed{skipped})")
        limit = self.options.max_latency or 2 * p.T
        if not delays:
            self.record("latency", False, "no torque step could be measured")
            return
        q = statistics.quantiles(delays, n=100, method="inclusive") if len(delays) > 1 else [delays[0]] * 99
        p50, p99 = statistics.median(delays), q[98]
        timing = [p.rows[k].get(f"{j}_latency_s", math.nan) for start, end in windows for k in range(start, end)
                  if k in p.rows for j in p.joints]
        timing = [t for t in timing if math.isfinite(t)]
        bridge = (f"; the bridge's state-to-command latency p50 {1e3 * statistics.median(timing):.3f} ms"
                  if timing else "")
        self.latency = (p50, p99)
        # the p50 from the sample instant to the new torque in force is what the delay-aware law
        # expects (docs/delay.md, "Choosing expected_delay"): the line says so for a bridge of one's own
        self.record("latency", p99 <= limit, f"state to applied torque p50 {1e3 * p50:.3f} ms, p99 {1e3 * p99:.3f} ms "
                    f"over {len(delays)} steps (limit {1e3 * limit:.3f} ms){bridge}; for the delay-aware law "
                    f"on this bridge, gains made for it (nbc tune --plant ARM --expected-delay {p50:.6f}) and "
                    f"nbc run --expected-delay {p50:.6f}")

    def _step_round(self) -> tuple[int, int, list[float], list[float], int]:
        """One round of STEPS steps: (first sample, end, echo errors / limit of the judged
        steps, delays of the measured ones (s), steps not judged)."""
        p = self.p
        n = len(p.joints)
        start = p.k + 2
        levels = [STEP_FRACTION * lim for lim in p.limits]

        def level(k: int) -> int:
            return 1 if ((k - start) // STEP_SAMPLES) % 2 == 0 else -1

        hold = self.hold()

        def policy(i: int, k: int, q: float, dq: float) -> float:
            return levels[i] * level(k) if k >= start else hold(i, k, q, dq)

        p.policy = policy
        end = start + STEPS * STEP_SAMPLES
        p.spin_until(lambda: p.k >= end + 2, 5.0 + 20 * (end - p.k) * p.T, "the torque steps")
        p.policy = self.hold()
        p.spin_until(lambda: max(p.echo, default=-1) >= end, 2.0, "the echo of the steps")
        self.check_active(end)
        errors, delays, unjudged = [], [], 0
        for s in range(1, STEPS):
            k0 = start + s * STEP_SAMPLES
            for i in range(n):
                new, old = levels[i] * level(k0), levels[i] * level(k0 - 1)
                block = [p.echo.get(k, [math.nan] * n)[i] for k in range(k0, k0 + STEP_SAMPLES)]
                if self._in_force(i, k0 + STEP_SAMPLES - 1, new):
                    errors.append(abs(block[-1] - new) / p.limits[i])
                else:  # a stall: the command in force over the block's last sample is unknown
                    unjudged += 1
                if all(math.isfinite(e) for e in block):
                    delays.append(p.T * sum((e - new) / (old - new) for e in block))
        return start, end, errors, [d for d in delays if math.isfinite(d)], unjudged

    def _in_force(self, i: int, k: int, value: float) -> bool:
        """Whether joint i's torque over sample k is known to be `value` throughout: the echo
        is there, and the probe sent `value` for k and for k - 1 and both came in time (a
        stalled bridge publishes only its newest state, and a command never sent or late
        leaves the previous torque in force for part of the sample)."""
        p = self.p
        if k not in p.echo or not math.isfinite(p.echo[k][i]):
            return False
        for j in (k - 1, k):
            row = p.rows.get(j)
            if p.sent.get((i, j)) != value or row is None or row.get("late_or_missing", 1.0) != 0.0:
                return False
        return True

    def clamp(self) -> None:
        self.tried(("clamp",), self._clamp_once)

    def _clamp_once(self) -> list[tuple[str, bool, str]]:
        """+3 x the limit, then -3 x, each until the pulse has acted over a whole sample of
        every joint (two consecutive commands of it in time; at most PULSE_SAMPLES): the echo
        must show the limit there, and nothing above it anywhere."""
        p = self.p
        n = len(p.joints)
        clamped0 = p.newest_row().get("clamped_commands", 0.0)
        hold = p.policy
        starts = {1: p.k + 2}          # sign -> its first sample (0: the hold after)
        decided: dict[int, int] = {}   # sample -> the sign commanded (0: the hold)
        current = [1]

        def sign_at(k: int) -> int:
            if k < starts[1]:
                return 0
            if k not in decided:
                sign = current[0]
                # the rows of up to k - 2 are in by the time sample k's state is
                if sign and (k - starts[sign] >= PULSE_SAMPLES or self._acted(starts[sign], k - 2)):
                    sign = current[0] = -1 if sign == 1 else 0
                    starts[sign] = k
                decided[k] = sign
            return decided[k]

        def policy(i: int, k: int, q: float, dq: float) -> float:
            sign = sign_at(k)
            return sign * 3.0 * p.limits[i] if sign else hold(i, k, q, dq)

        p.policy = policy
        p.spin_until(lambda: 0 in starts, 5.0 + 40 * PULSE_SAMPLES * p.T, "the clamp pulse")
        first, last = starts[1], starts[0] + 2
        p.spin_until(lambda: p.k >= last, 2.0, "the clamp pulse's end")
        p.settle_rows(last)
        p.spin_until(lambda: max(p.echo, default=-1) >= last, 2.0, "the echo of the clamp pulse")
        p.policy = hold
        self.check_active(last)
        if not (self._acted(starts[1], starts[-1] - 1) and self._acted(starts[-1], starts[0] - 1)):
            raise Interrupted(f"the clamp pulse (samples {first}..{starts[0] - 1}) never acted over a whole sample "
                              f"of every joint: its commands came late")
        echoed = [p.echo.get(k, [math.nan] * n) for k in range(first, last + 1)]
        over = max(abs(e[i]) - p.limits[i] for e in echoed for i in range(n))
        peak = [max(abs(e[i]) for e in echoed) for i in range(n)]
        counted = p.newest_row().get("clamped_commands", 0.0) - clamped0
        at_limit = all(abs(peak[i] - p.limits[i]) <= 1e-6 * p.limits[i] for i in range(n))
        ok = over <= 1e-9 and at_limit and counted >= 2 * n
        return [("clamp", ok, f"3 x the limit applied at {[round(x, 6) for x in peak]} N m (limits {p.limits}), "
                 f"{counted:.0f} counted clamped" + ("" if counted >= 2 * n else " (expected >= %d)" % (2 * n)))]

    def _acted(self, first: int, last: int) -> bool:
        """Whether every joint had two consecutive commands of samples first..last in time
        (fresh: the torque over the second sample was the command throughout)."""
        fresh = self.p.fresh
        return all(any(fresh(j, k) and fresh(j, k + 1) for k in range(first, last)) for j in self.p.joints)

    def refusals(self) -> None:
        """NaN, Inf, stale and future commands from a second publisher."""
        self.tried(("non_finite", "stale", "future"), self._refusals_once)

    def _refusals_once(self) -> list[tuple[str, bool, str]]:
        p = self.p
        n = len(p.joints)
        cases = [("non_finite", lambda k: (k, math.nan)), ("non_finite", lambda k: (k, math.inf)),
                 ("stale", lambda k: (k - 3, 0.5 * p.limits[0])),
                 ("future", lambda k: (k + 50, 0.5 * p.limits[0]))]
        outcome: dict[str, list[str]] = {}
        for rule, make in cases:
            for attempt in range(REFUSAL_ATTEMPTS):   # a message lost or delayed on the way is tried again
                p.spin_samples(3)
                p.settle_rows(p.k - 1)
                before = p.refused()
                k, value = make(p.k)
                sent_at = p.k
                p.intrude(0, k, value)
                try:
                    p.spin_until(lambda: p.refused() > before, 0.5, "the refusal",
                                 samples=ARM_CLOCK_FACTOR * REFUSAL_SAMPLES, since=sent_at)
                    text = f"{value!r} stamped {k - sent_at:+d} samples refused"
                    break
                except ConformanceError as error:
                    after = f"{ARM_CLOCK_FACTOR * REFUSAL_SAMPLES} published samples" \
                        if isinstance(error, NotWithin) else "0.5 s"
                    text = (f"FAILED: {value!r} stamped {k - sent_at:+d} samples was not refused within {after} "
                            f"({REFUSAL_ATTEMPTS} tries)")
            outcome.setdefault(rule, []).append(text)
        end = p.spin_samples(4)
        finite = all(math.isfinite(e) for efforts in p.echo.values() for e in efforts)
        if finite:   # a bridge that applied a non-finite torque fails, wherever it went then
            self.check_active(end - 1)
        results = []
        for rule, texts in outcome.items():
            ok = not any(t.startswith("FAILED") for t in texts) and finite
            extra = "" if finite else "; a non-finite torque was echoed"
            results.append((rule, ok, ", ".join(t.replace("FAILED: ", "") for t in texts) + extra))
        return results

    def estop(self) -> None:
        """The E-stop rule, tried up to REFUSAL_ATTEMPTS times where only the echo of the torque
        lagged (a stalled update of a stand-in's echo, seen on a loaded machine): a bridge that
        keeps its torque fails every try, and one that arms while the E-stop is engaged, or
        does not disarm, fails at once."""
        def once() -> list[tuple[str, bool, str]]:
            for attempt in range(1, REFUSAL_ATTEMPTS + 1):
                ok, text, lagged = self._estop_once()
                self.recover()
                if ok or not lagged:
                    break
            if attempt > 1:
                text += f" (try {attempt} of {REFUSAL_ATTEMPTS}: the echo lagged before)" if ok else \
                    f" ({REFUSAL_ATTEMPTS} tries)"
            return [("estop", ok, text)]
        self.tried(("estop",), once)

    def _estop_once(self) -> tuple[bool, str, bool]:
        """One E-stop, then its release: (ok, the rule's text, whether only the echo's zero
        torque was missing)."""
        from std_msgs.msg import Bool

        p = self.p
        # a known torque in force first, or a bridge that keeps its torque would pass on a hold
        # torque that happens to be zero
        hold = p.policy
        p.policy = lambda i, k, q, dq: STEP_FRACTION * p.limits[i]
        try:
            p.spin_samples(6)
            k0 = p.k
            self.check_active(k0 - 1)
        except Interrupted:
            p.policy = hold
            raise
        if not any(e != 0.0 for j in range(k0 - 3, k0) for e in p.echo.get(j, ())):
            p.policy = hold
            return False, f"no torque echoed in force before the E-stop (samples {k0 - 3}..{k0 - 1})", False
        p.estop.publish(Bool(data=True))
        if p.estop_damping:
            ok, text, lagged = self._damped_estop(k0)
        else:
            ok, text, lagged = self._disarming_estop(k0)
        p.estop.publish(Bool(data=False))
        p.policy = hold
        p.spin_samples(4)
        return ok, text, lagged

    def _disarming_estop(self, k0: int) -> tuple[bool, str, bool]:
        """The E-stop (stop category 0), engaged after sample k0 with STEP_FRACTION of each
        limit in force: disarmed, zero torque echoed from the second published sample after,
        arming refused while engaged."""
        p = self.p
        n = len(p.joints)
        lagged = False
        try:
            p.spin_until(lambda: p.newest_row().get("safety_state") == DISARMED, 1.0, "disarmed after the E-stop")
            latched_at = max(p.rows)
            p.spin_samples(4)
            p.spin_until(lambda: max(p.echo, default=-1) >= latched_at + 3, 1.0, "the echo")
            # from the second published sample after: an echo of reported torques (ros2_control)
            # may show the torque of before the E-stop in the sample after it, and samples a
            # stalled bridge integrated at once (never published) cannot show anything sooner
            start = self._published_after(latched_at, 2)
            p.spin_until(lambda: max(p.echo, default=-1) >= start + 1, 1.0, "the echo")
            torqued = [k for k in sorted(p.echo) if k >= start and any(p.echo[k][i] != 0.0 for i in range(n))]
            zero = not torqued
            armed, message = p.trigger("arm")
            ok = zero and not armed
            lagged = not zero and not armed
            where = f" (non-zero echo at samples {torqued[:3]}, disarmed at {latched_at})" if torqued else ""
            text = (f"disarmed {latched_at - k0} samples after the E-stop, zero torque after; arming refused while "
                    f"engaged" if ok else f"zero torque after: {zero}{where}; arming while engaged: {armed} ({message})")
        except ConformanceError as error:
            ok, text = False, f"not disarmed by {p.estop_topic}: {error}"
        return ok, text, lagged

    def _damped_estop(self, k0: int) -> tuple[bool, str, bool]:
        """The E-stop of a bridge with safety.estop_damping (stop category 1), engaged with
        STEP_FRACTION of each limit in force: damping within a second, the echoed torque from
        the second published sample after it within the damping bound and never the torque
        that was in force, then zero torque once stopped; arming refused while engaged."""
        p = self.p
        n = len(p.joints)
        held = [STEP_FRACTION * lim for lim in p.limits]
        bound = [p.damping_fraction * lim for lim in p.limits]
        try:
            p.spin_until(lambda: p.newest_row().get("safety_state") in (DAMPING, STOPPED), 1.0,
                         "damping after the E-stop (safety.estop_damping)")
            latched_at = max(p.rows)
            self.wait_stopped()
            stopped_at = max(p.rows)
            p.spin_samples(4)
            p.spin_until(lambda: max(p.echo, default=-1) >= stopped_at + 3, 1.0, "the echo")
            start = self._published_after(latched_at, 2)
            after = {k: e for k, e in p.echo.items() if k >= start}
            kept = [k for k, e in sorted(after.items()) if k < stopped_at and any(e[i] == held[i] for i in range(n))]
            beyond = [k for k, e in sorted(after.items()) if any(abs(e[i]) > bound[i] + 1e-9 for i in range(n))]
            torqued = [k for k, e in sorted(after.items()) if k > stopped_at + 1 and any(e[i] != 0.0 for i in range(n))]
            stopped = p.newest_row().get("safety_state") == STOPPED
            armed, message = p.trigger("arm")
            ok = stopped and not (kept or beyond or torqued or armed)
            lagged = bool(kept) and not (beyond or torqued or armed)
            text = (f"damped {latched_at - k0} samples after the E-stop (safety.estop_damping), stopped at sample "
                    f"{stopped_at}, zero torque after; arming refused while engaged" if ok else
                    f"stopped: {stopped}; the torque in force kept at {kept[:3]}; beyond the damping bound at "
                    f"{beyond[:3]}; torque after stopping at {torqued[:3]}; arming while engaged: {armed} ({message})")
        except ConformanceError as error:
            ok, text, lagged = False, f"not damped to a stop by {p.estop_topic}: {error}", False
        return ok, text, lagged

    def chatter(self) -> None:
        self.tried(("chatter",), self._chatter_once)
        self._recovered()

    def swing(self) -> None:
        self.tried(("swing",), self._swing_once)
        self._recovered()

    def _recovered(self) -> None:
        """Armed again after a rule that latched damping."""
        if self.p.newest_row().get("safety_state") != ACTIVE:
            self.wait_stopped()
            self.recover()

    def _chatter_once(self) -> list[tuple[str, bool, str]]:
        """The first joint at + and - its limit in turn (CHATTER_HALF_PERIOD samples each), the
        others held: damping must latch within safety.chatter_window samples, after the second
        reversal."""
        window = self.p.chatter_window
        if window <= 0:
            return [("chatter", False, f"the bridge's chatter guard is off (safety.chatter_window {window})")]
        gone, how = self._oscillate("chatter", 1.0, CHATTER_HALF_PERIOD,
                                    f"at + and - its limit in turn, every {CHATTER_HALF_PERIOD} samples")
        if gone is None:
            return [("chatter", False, f"{how}: no damping within {window + 4} samples "
                                       f"(safety.chatter_window {window})")]
        # not before two reversals (a bridge that latches on any saturated torque fails the
        # clamp rule, whose pulse must leave it active), not after the window
        ok = 2 * CHATTER_HALF_PERIOD <= gone <= window
        return [("chatter", ok, f"{how}: damping latched {gone} samples after it began (between "
                 f"{2 * CHATTER_HALF_PERIOD} and safety.chatter_window {window})")]

    def _swing_once(self) -> list[tuple[str, bool, str]]:
        """The first joint at + and - a share of its limit in turn every sample, never
        saturated, the others held: its torque varies by 2 x that share a sample, reaching
        safety.chatter_variation limits within 3/4 of the window; damping must latch within the
        window (loop/safety.py, ChatterWatch's variation rule)."""
        window, variation = self.p.chatter_window, self.p.chatter_variation
        if window <= 0 or variation <= 0.0:
            return [("swing", False, f"the bridge's variation rule is off (safety.chatter_window {window}, "
                                     f"safety.chatter_variation {variation:g})")]
        share = variation / (2.0 * math.floor(0.75 * window))
        if share > SWING_MAX_SHARE:
            return [("swing", False, f"safety.chatter_variation {variation:g} over safety.chatter_window {window} "
                                     f"samples: no torque below saturation reaches it (a share of {share:.2f} "
                                     f"of the limit each sample)")]
        gone, how = self._oscillate("swing", share, 1, f"at + and - {share:.2f} of its limit in turn, every sample")
        if gone is None:
            return [("swing", False, f"{how}: no damping within {window + 4} samples (safety.chatter_variation "
                                     f"{variation:g} over safety.chatter_window {window})")]
        return [("swing", gone <= window, f"{how}: damping latched {gone} samples after it began (within "
                                          f"safety.chatter_window {window})")]

    def _oscillate(self, rule: str, share: float, half_period: int, what: str) -> tuple[int | None, str]:
        """The first joint at + and - `share` of its limit in turn, `half_period` samples each,
        the others held, for safety.chatter_window + 4 samples: the samples after its start
        that the bridge left active in (None: it stayed), and how it was driven. Interrupted
        when the bridge left active before, or otherwise than to damping, or the probe did not
        answer every sample in time before the latch (then the watchdog may have latched it)."""
        p = self.p
        window, joint = p.chatter_window, p.joints[0]
        hold = self.hold()
        start = p.k + 2
        end = start + window + 4

        def policy(i: int, k: int, q: float, dq: float) -> float:
            if i == 0 and k >= start:
                return share * p.limits[0] * (1.0 if ((k - start) // half_period) % 2 == 0 else -1.0)
            return hold(i, k, q, dq)

        def left() -> bool:   # the rows of the rule's samples only (a few dozen)
            return self.first_not_active(start, max(p.rows, default=start)) is not None

        p.policy = policy
        try:
            p.spin_until(lambda: p.k >= end or (p.k > start and left()), 5.0 + 20 * (end - p.k) * p.T,
                         f"the {rule} rule's torques")
        finally:
            p.policy = hold
        p.settle_rows(min(p.k, end) - 1)
        self.check_active(start - 1)
        gone = self.first_not_active(start, max(p.rows))   # the sample the bridge left active in
        until = end if gone is None else gone
        # the watchdog cannot have latched it if the probe answered every sample without a gap of
        # half its span: every joint's command for each sample sent, each state taken in time
        # (a command that merely came late still answers; one a paused probe never sent does not)
        unanswered = [k for k in range(start, until) if any((i, k) not in p.sent for i in range(len(p.joints)))]
        t0 = p.received.get(start, math.nan)
        lag = max((p.received.get(k, math.inf) - t0 - (k - start) * p.T for k in range(start, until)), default=0.0)
        if unanswered or not lag <= 0.5 * p.periods * p.T:
            if gone is not None:
                self.wait_stopped()
            raise Interrupted(f"the probe did not answer in time (samples unanswered {unanswered[:3]}, its states up "
                              f"to {1e3 * lag:.1f} ms behind)")
        if gone is not None and p.rows[gone]["safety_state"] != DAMPING:
            raise Interrupted(self.left_active(gone, gone))
        if gone is not None:
            self.wait_stopped()
        return (None if gone is None else gone - start), f"{joint} {what}"

    def _damping_after(self, newest: dict[int, int], rule: str, how: str) -> list[tuple[str, bool, str]]:
        """Damping must latch within watchdog_periods + 1 answerable samples after the first
        silent joint's newest sample commanded (`newest`: joint -> sample; the hard bound,
        WATCHDOG_HARD_FACTOR x the periods on the arm's clock, may latch it sooner). A sample
        is answerable when its state went out: the first of the samples one tick of the
        bridge integrated (its step_timing rows share one wall_time_s). Interrupted when the
        bridge left active before those commands, or one of them arrived late: a late
        command still answers, so the watchdog counts from its arrival, which no row shows."""
        p = self.p
        last = min(newest.values())
        wait = max(2.0, 40 * WATCHDOG_HARD_FACTOR * p.periods * p.T)
        within = ARM_CLOCK_FACTOR * (p.periods + 1)
        seen = [last]   # rows up to here looked at (the probe keeps answering other joints meanwhile)

        def damping() -> bool:
            top = max(p.rows, default=last)
            found = any(p.rows.get(k, {}).get("safety_state") == DAMPING for k in range(seen[0] + 1, top + 1))
            seen[0] = top if not found else seen[0]
            return found
        try:
            p.spin_until(damping, wait, "damping", samples=within, since=last)
        except ConformanceError as error:
            # left active for another state (a backend fault: the drive's own watchdog, when
            # the bridge itself stalled): not this rule's case; a bridge that always does so
            # fails every try
            top = max(p.rows, default=last)
            why = self.left_active(last + 1, top)
            if why:
                raise Interrupted(why + self.stall_note(last, top)) from None
            after = f"{within} published samples" if isinstance(error, NotWithin) else f"{wait:.1f} s"
            return [(rule, False, f"{how}: no damping within {after} (watchdog_periods {p.periods})"
                     + self.stall_note(last, top))]
        late = {p.joints[i]: k for i, k in newest.items() if k in p.rows and not p.fresh(p.joints[i], k)}
        why = self.left_active(self.active_since, max(newest.values()))
        if why or late:
            self.wait_stopped()
            raise Interrupted(why or f"the newest command of {late} arrived late (the watchdog counts from "
                              f"its arrival, which the probe does not see)")
        latched = min(k for k, row in p.rows.items() if k > last and row.get("safety_state") == DAMPING)
        answerable = sum(1 for k in range(last + 1, latched) if self.p.published(k))
        hard = WATCHDOG_HARD_FACTOR * p.periods
        within = answerable <= p.periods + 1
        stalls = f", {latched - last - 1 - answerable} of them never published (bridge stalls)" \
            if answerable < latched - last - 1 else ""
        self.wait_stopped()
        last_one = "last command in time" if rule == "watchdog_lag" else "last command"
        return [(rule, within, f"{how}: damping latched at sample {latched}, {latched - last} samples after the "
                 f"{last_one}{stalls} (watchdog_periods {p.periods}, hard bound {hard}"
                 f"{')' if within else '): too late'}")]

    def _published_after(self, k: int, count: int) -> int:
        """The sample `count` published samples after sample k (_published)."""
        seen = 0
        while seen < count:
            k += 1
            seen += self.p.published(k)
        return k

    def stall_note(self, start: int, end: int) -> str:
        """The bridge's longest stall over samples start..end, from its step_timing rows'
        wall_time_s (the samples one tick integrated share it), as a clause; '' below 10 T."""
        rows = self.p.rows
        walls = [(k, rows[k]["wall_time_s"]) for k in range(start, end + 1)
                 if k in rows and math.isfinite(rows[k].get("wall_time_s", math.nan))]
        gap, k = max(((b - a, kb) for (_, a), (kb, b) in zip(walls, walls[1:])), default=(0.0, start))
        if gap < 10 * self.p.T:
            return ""
        return f"; the bridge stalled {1e3 * gap:.0f} ms before sample {k}"

    def wait_stopped(self) -> None:
        p = self.p
        p.spin_until(lambda: p.newest_row().get("safety_state") in (STOPPED, DISARMED), 10.0,
                     "the arm to be still after damping (stopped)")

    def in_time(self, joints: Sequence[int], samples: int = 3, timeout: float = 1.0) -> None:
        """Wait (at most `timeout`) for the newest `samples` rows to show the commands of
        `joints` in time: a rule that stops commanding then likely has its last command in
        time too, which it needs to be judged."""
        p = self.p

        def in_time() -> bool:
            top = max(p.rows, default=-1)
            return top >= 0 and all(p.fresh(p.joints[i], k) for k in range(top - samples + 1, top + 1) for i in joints)
        try:
            p.spin_until(in_time, timeout, "commands in time")
        except ConformanceError:
            pass   # go on: the rule sees whether its last command came in time

    def silence(self) -> None:
        def once() -> list[tuple[str, bool, str]]:
            p = self.p
            self.in_time(range(len(p.joints)))
            p.policy = lambda i, k, q, dq: None
            newest = {i: max((k for (j, k) in p.sent if j == i), default=-1) for i in range(len(p.joints))}
            return self._damping_after(newest, "watchdog_silence", "every controller silent")
        self.tried(("watchdog_silence",), once)

    def lag(self) -> None:
        """watchdog_lag, from active again after the silence."""
        self.recover()
        self.tried(("watchdog_lag",), self._lag_once)

    def _lag_once(self) -> list[tuple[str, bool, str]]:
        """The first joint answers each state with the gentle hold's torque stamped
        watchdog_max_lag + 1 samples before it (a controller that late every sample), the
        others in time: judged as watchdog_silence, from its last command in time."""
        p = self.p
        self.in_time(range(len(p.joints)))
        hold, lag = self.hold(), p.max_lag + 1
        newest = {0: max((k for (j, k) in p.sent if j == 0), default=-1)}

        def policy(i: int, k: int, q: float, dq: float) -> float | None:
            if i != 0:
                return hold(i, k, q, dq)
            if k - lag > newest[0]:   # (older ones would be refused as stale: not this rule's case)
                p.send(0, (k - lag) * p.t_ns, hold(i, k, q, dq))
            return None
        p.policy = policy
        return self._damping_after(newest, "watchdog_lag",
                                   f"{p.joints[0]} answering every state {lag} samples late (watchdog_max_lag {p.max_lag})")

    def spawn_child(self) -> None:
        """The controller process the watchdog_kill rule kills, started before the loop runs
        (a participant that joins later makes every process of the loop discover it, a stall
        that is not what the rule is about); it answers once told to (CHILD_TOPIC)."""
        from std_msgs.msg import Bool

        p = self.p
        env = dict(os.environ)
        env["ROS_DOMAIN_ID"] = str(p.context.get_domain_id())
        # a topic of its own: a killed one's subscription lingers in discovery for a while
        self.children = getattr(self, "children", 0) + 1
        if self.children == 1:
            self.children_since = time.time()
        topic = f"{CHILD_TOPIC}_{self.children}"
        self.child = subprocess.Popen(
            [sys.executable, "-m", "neural_block_control.app.conform", "--child", p.joints[0],
             "--child-limit", repr(p.limits[0]), "--child-go", topic, "--rt-priority", str(self.options.rt_priority)],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        self.child_go = p.intruder.create_publisher(Bool, topic, 10)

    def kill(self) -> None:
        try:
            self.tried(("watchdog_kill",), self._kill_once)
        finally:
            self.end_child()
            self.remove_children_segments()

    def remove_children_segments(self) -> None:
        """A process killed with SIGKILL leaves its Fast DDS shared-memory files in /dev/shm
        (its participant's segment, its ports); remove those of the controller processes this
        rule killed, as `nbc run`'s supervisor does for a run: the segments made since the
        first of them started and the domain's ports, where no live process holds the lock.
        (A port of the dead process is made again by the bridge's sends to it until discovery
        drops it; the next clean-up of the domain removes that.)"""
        from neural_block_control.app.supervisor import clean_since

        since = getattr(self, "children_since", None)
        if since is not None:
            clean_since(since, self.p.context.get_domain_id())

    def _kill_once(self) -> list[tuple[str, bool, str]]:
        from std_msgs.msg import Bool

        p = self.p
        joint = p.joints[0]
        if self.child.poll() is not None:   # killed by an earlier try: another one, settled first
            self.spawn_child()
            p.spin_until(lambda: self.child_go.get_subscription_count() > 0, 30.0, "the controller process")
            p.spin_for(CHILD_SETTLE_S)
        try:
            hold = self.hold()
            p.policy = lambda i, k, q, dq: None if i == 0 else hold(i, k, q, dq)
            p.other_commands.pop(0, None)
            sent = [-math.inf]

            def commanding() -> bool:
                # `go` again every 0.25 s: the probe may match the process's subscription before
                # the process matches the probe's publisher, and a volatile message is then lost
                if time.monotonic() - sent[0] > 0.25:
                    self.child_go.publish(Bool(data=True))
                    sent[0] = time.monotonic()
                return p.other_commands.get(0, -1) > p.k - 3

            try:
                p.spin_until(commanding, 5.0, f"commands of the {joint} controller process")
            except ConformanceError as why:   # a loaded host's process start: another process, another try
                raise Interrupted(str(why)) from None
            if not self.arm():
                raise Interrupted("not active within 2 s of ~/arm with the controller process commanding")
            p.spin_samples(20)
            self.in_time([0])
            os.kill(self.child.pid, signal.SIGKILL)
            self.child.wait(5)
            p.spin_samples(6)
            # its newest command: as this probe saw it go by, or as the bridge took it in time
            # (the probe's own copy may come in later than the bridge's)
            arrived = [k for k, row in p.rows.items() if k > p.k - 60
                       and math.isfinite(row.get(f"{joint}_arrival_s", math.nan))]
            newest = {0: max([p.other_commands.get(0, -1), *arrived])}
            return self._damping_after(newest, "watchdog_kill", f"the {joint} controller process killed (SIGKILL)")
        finally:
            self.end_child()

    def end_child(self) -> None:
        child = getattr(self, "child", None)
        if child is not None and child.poll() is None:
            os.kill(child.pid, signal.SIGKILL)
            child.wait(5)

    def safety_state(self) -> None:
        """Judge ~/safety_state against the step_timing rows (module docstring)."""
        p = self.p
        runs: list[tuple[str, int]] = []   # the rows' states, consecutive ones merged: (state, samples)
        for k in sorted(p.rows):
            name = state_name(p.rows[k]["safety_state"])
            if runs and runs[-1][0] == name:
                runs[-1] = (name, runs[-1][1] + 1)
            else:
                runs.append((name, 1))
        said = [s for i, s in enumerate(p.safety_states) if i == 0 or s != p.safety_states[i - 1]]
        topic = f"/{self.options.node}/safety_state"
        if not said:
            self.record("safety_state", False, f"nothing on {topic}: the joint controllers cannot follow the "
                                               "arm, and a PID left running meets it with a wound-up state")
            return
        unknown = sorted(set(said) - set(STATES))
        # every lasting state must be said, in order; a state that lasted less than a sample
        # or two may be missing on either side (armed -> active within one sample)
        lasting: list[tuple[str, int]] = []
        for name, samples in runs:
            if samples >= LASTING_SAMPLES and (not lasting or lasting[-1][0] != name):
                lasting.append((name, samples))
        j, missed = 0, []
        for n, (name, samples) in enumerate(lasting):
            while j < len(said) and said[j] != name:
                j += 1
            if j == len(said):
                missed = [f"{s} ({c} samples)" for s, c in lasting[n:]]
                break
            j += 1
        problems = []
        if unknown:
            problems.append(f"not a state: {unknown}")
        if missed:
            problems.append(f"the rows' {', '.join(missed)} not said in order (said: {' -> '.join(said)})")
        if runs and said[-1] != runs[-1][0]:
            problems.append(f"says {said[-1]} at the end, the rows {runs[-1][0]}")
        self.record("safety_state", not problems, "; ".join(problems) or
                    f"{len(said)} states said ({' -> '.join(said[:8])}{' ...' if len(said) > 8 else ''}), "
                    f"as the {sum(n for _, n in runs)} step_timing rows show them")

    def stamps(self) -> None:
        p = self.p
        if not hasattr(p, "t_ns") or len(p.state_stamps) != len(p.joints):   # not configured: the
            # bridge's parameters never came, or they stopped the probe before it subscribed
            self.record("stamps", False, "nothing to check: the probe did not subscribe to the bridge's states")
            return
        problems: list[str] = []
        missing: list[int] = []     # best effort: lost on the way or while the probe was busy
        for i, joint in enumerate(p.joints):
            stamps = p.state_stamps[i]
            off = [s for s in stamps if s % p.t_ns]
            ks = [s // p.t_ns for s in stamps]
            backwards = sum(1 for a, b in zip(ks, ks[1:]) if b <= a)
            gaps = sum(b - a - 1 for a, b in zip(ks, ks[1:]) if b > a + 1)
            if off:
                problems.append(f"/{joint}/state: {len(off)} stamps not k T (e.g. {off[0]} ns)")
            if backwards:
                problems.append(f"/{joint}/state: {backwards} stamps not after the previous one")
            missing.append(gaps)
        rows = sorted(p.rows)
        off_rows = [k for k in rows if p.rows[k]["_ns"] % p.t_ns]
        holes = [(a, b) for a, b in zip(rows, rows[1:]) if b != a + 1]
        if off_rows:
            problems.append(f"step_timing: {len(off_rows)} stamps not k T")
        if holes:
            problems.append(f"step_timing: not consecutive ({len(holes)} holes, e.g. {holes[0]})")
        n = sum(len(s) for s in p.state_stamps)
        if not rows or not n:
            problems.append(f"nothing to check: {n} states, {len(rows)} step_timing rows received")
        self.record("stamps", not problems, "; ".join(problems) or
                    f"{n} states and {len(rows)} step_timing rows stamped k T = k x {p.t_ns} ns, increasing; "
                    f"step_timing consecutive (states not received by the probe: {missing})")


def check(options: Options, log: Callable[[str], None] = lambda _t: None) -> list[Result]:
    """Probe the bridge `options.node`; one Result per selected rule (a rule the probe could
    not reach fails with the reason)."""
    unknown = [r for r in [*options.rules, *options.report_only] if r not in RULES]
    if unknown:
        raise ValueError(f"unknown rule(s) {unknown}; the rules: {', '.join(RULES)}")
    if not 0.0 < options.direction_effort <= 1.0:
        raise ValueError(f"--direction-effort {options.direction_effort!r}: must be > 0 and <= 1 (a fraction of "
                         "each joint's limit)")
    if not all(math.isfinite(m) and m > 0.0 for m in options.max_effort):
        raise ValueError(f"--max-effort {options.max_effort}: each must be a finite torque > 0 (N m)")
    probe = Probe(options)
    kit = Kit(probe, options)
    phases = [("start", kit.start, ()), ("directions", kit.directions, ("directions", "scale")),
              ("names", kit.names, ("joint_names",)),
              ("steps", kit.steps, ("effort_echo", "latency")), ("clamp", kit.clamp, ("clamp",)),
              ("refusals", kit.refusals, ("non_finite", "stale", "future")), ("estop", kit.estop, ("estop",)),
              ("chatter", kit.chatter, ("chatter",)), ("swing", kit.swing, ("swing",)),
              ("silence", kit.silence, ("watchdog_silence", "watchdog_lag", "watchdog_kill")),
              ("lag", kit.lag, ("watchdog_lag",)),
              ("kill", kit.kill, ("watchdog_kill",))]
    refused = False
    try:
        probe.configure()
        if not probe.simulated:
            log(f"conform: /{options.node} drives a real arm: effort limits {probe.limits} N m, within "
                f"--max-effort {options.max_effort}")
        for name, phase, rules in phases:
            if rules and not set(rules) & set(options.rules):
                continue
            log(f"conform: {name}")
            phase()
    except ConformanceError as error:
        refused = isinstance(error, Refused)
        done = {r.rule for r in kit.results}
        for rule in options.rules:
            if rule not in done and (refused or rule not in ("stamps", "safety_state")):
                kit.record(rule, False, f"not reached: {error}")
    finally:
        kit.end_child()
        if "safety_state" in options.rules and not refused:   # judged on everything seen, as stamps
            if probe.rows:
                probe.spin_for(0.2)   # the last change on its way
            kit.safety_state()
        if not refused:
            kit.stamps()
        try:
            if probe.rows:
                probe.trigger("disarm")
        except ConformanceError:
            pass
        probe.close()
    order = {r: i for i, r in enumerate(RULES)}
    return sorted(kit.results, key=lambda r: order[r.rule])


# ------------------------------------------------------------------------------ the child
def child_controller(joint: str, limit: float, priority: int, go_topic: str = CHILD_TOPIC) -> int:
    """A controller process for one joint (the watchdog_kill rule kills it): a gentle PD."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    rclpy.init()
    node = rclpy.create_node(f"conform_{joint}_controller", start_parameter_services=False)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(JointState, f"/{joint}/effort_command", reliable)
    hold = Hold([limit])   # the kit's own hold, about where the joint is when told to go
    go = [False]

    def on_go(msg: Bool) -> None:
        go[0] = bool(msg.data)

    node.create_subscription(Bool, go_topic, on_go, 10)

    def on_state(data: bytes) -> None:
        ns, _, q, dq, _ = wire.decode_joint_state(data)
        if not q or not go[0]:
            return
        tau = hold(0, 0, q[0], dq[0] if dq else math.nan)
        pub.publish(wire.encode_joint_state(ns, (joint,), (), (), (tau,)))

    node.create_subscription(JointState, f"/{joint}/state", on_state,
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT), raw=True)
    realtime_priority(priority)   # after the start-up, which must not starve the loop
    rclpy.spin(node)
    return 0


def add_command(sub: Any) -> None:
    """`nbc conform` on the cli's subparsers."""
    parser = sub.add_parser("conform", help="probe a running bridge against the plant-side contract")
    add_arguments(parser)
    parser.set_defaults(func=cmd_conform)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--node", default="plant_sim", help="the bridge node's name (default: plant_sim)")
    parser.add_argument("--joints", default="", help="comma-separated joints (default: the bridge's `joints`)")
    parser.add_argument("--rules", default=",".join(RULES), help="comma-separated rules to probe (default: all)")
    parser.add_argument("--start-timeout", type=float, default=60.0, help="s to wait for the bridge's first state")
    parser.add_argument("--max-latency", type=float, default=0.0, help="latency rule's limit on p99 (s; 0: 2 T)")
    parser.add_argument("--report-only", default="",
                        help="comma-separated rules measured and printed (INFO) but not judged, e.g. latency on a "
                             "host without a realtime kernel")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's)")
    parser.add_argument("--direction-effort", type=float, default=DIRECTION_FRACTION,
                        help="the directions rule's torque, a fraction of each joint's limit (default "
                             f"{DIRECTION_FRACTION:g}; raise it for a joint whose friction holds it)")
    parser.add_argument("--max-effort", type=_efforts, default=[],
                        help="N m, one value or one per joint (comma-separated): the most torque the kit may have a "
                             "joint of a real arm apply. Needed for a bridge that does not say simulated_drive: "
                             "true; each of its effort limits must be at or below it (the clamp and chatter rules "
                             "drive a joint at its limit)")
    parser.add_argument("--rt-priority", type=int, default=50,
                        help="SCHED_FIFO priority of the probe, as the loop's controllers (0: the default scheduler)")
    parser.add_argument("--child", default="", help=argparse.SUPPRESS)
    parser.add_argument("--child-limit", type=float, default=1.0, help=argparse.SUPPRESS)
    parser.add_argument("--child-go", default=CHILD_TOPIC, help=argparse.SUPPRESS)


def _efforts(text: str) -> list[float]:
    """--max-effort's comma-separated torques (N m)."""
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: comma-separated torques in N m, e.g. 3 or 5,2") from None
    if not values or not all(math.isfinite(v) and v > 0.0 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: each torque must be finite and > 0 (N m)")
    return values


def options_from(args: argparse.Namespace) -> Options:
    return Options(node=args.node, joints=[j for j in args.joints.split(",") if j],
                   rules=[r for r in args.rules.split(",") if r], start_timeout=args.start_timeout,
                   max_latency=args.max_latency, domain_id=args.domain_id, rt_priority=args.rt_priority,
                   report_only=[r for r in args.report_only.split(",") if r],
                   direction_effort=args.direction_effort, max_effort=list(args.max_effort))


def realtime_priority(priority: int) -> str:
    """SCHED_FIFO for this process's threads (as the loop's controllers run): a probe that
    waits behind the machine's load for its core would trip the watchdog it is checking."""
    if priority <= 0:
        return "default scheduler"
    try:
        for tid in os.listdir("/proc/self/task"):
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as error:
        return f"default scheduler (SCHED_FIFO not permitted: {error})"
    return f"SCHED_FIFO {priority}"


def cmd_conform(args: argparse.Namespace) -> int:
    if args.child:
        return child_controller(args.child, args.child_limit, args.rt_priority, args.child_go)
    scheduling = realtime_priority(args.rt_priority)
    print(f"conform: probing /{args.node} ({scheduling})", file=sys.stderr, flush=True)
    results = check(options_from(args), log=lambda text: print(text, file=sys.stderr, flush=True))
    for result in results:
        print(result.line(), flush=True)
    failed = [r.rule for r in results if r.judged and not r.ok]
    reported = [r.rule for r in results if not r.judged]
    print(f"{len(results) - len(failed) - len(reported)} passed, {len(failed)} failed"
          + (f": {', '.join(failed)}" if failed else "")
          + (f"; reported, not judged: {', '.join(reported)}" if reported else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(prog="nbc conform")
    add_arguments(_parser)
    raise SystemExit(cmd_conform(_parser.parse_args()))
