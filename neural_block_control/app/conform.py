"""`nbc conform`: the conformance kit of a bridge (docs/hardware_bridge.md, "Conformance").

    nbc conform --node plant_sim            # in the bridge's ROS_DOMAIN_ID, before it starts

It probes a running realtime bridge through its topics and services only, as the loop's
controllers and reference generators (so the bridge's start check passes), and prints one
line per rule, PASS or FAIL, exiting 1 on a failure. The rules, in the order they are probed:

    disarmed_at_start  the bridge starts disarmed: commands refused, zero torque echoed; it
                       arms on ~/arm once every joint has commanded
    joint_names        /joint_states and each /<joint>/state carry the declared names
    effort_echo        the effort echoed (/joint_states) equals the applied command
    latency            state to applied torque: from sample k's instant to when a new command
                       is in force, from the echoed mean torques of torque steps; p50/p99
                       (fails above --max-latency)
    clamp              an over-limit command is applied at the limit and counted clamped
    non_finite         NaN and Inf commands are refused (counted), nothing non-finite applied
    stale              a command older than the newest accepted one is refused
    future             a command stamped ahead of the newest published sample is refused
    estop              the E-stop topic disarms at once (zero torque echoed from the second
                       sample after) and blocks arming
    watchdog_silence   commands stop: damping latches within watchdog_periods (+ 1) samples
                       whose state went out (a bridge's own stalls are not counted)
    watchdog_kill      a controller process is killed (SIGKILL): likewise
    stamps             every stamp is k T; each joint's states increasing, step_timing
                       consecutive (checked over everything received; a best-effort state the
                       probe did not receive is counted, not failed)

The probe commands small torques (a few % of each limit), one clamp pulse of 3 x the limit
for 3 samples, and the bridge's own damping: run it on a simulated arm, a drive emulator or
a stand-in, or on hardware with its limits set low. It ends with ~/disarm.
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

from neural_block_control.loop import codec as wire
from neural_block_control.loop.safety import STATE_CODES, WATCHDOG_HARD_FACTOR

RULES = ("disarmed_at_start", "joint_names", "effort_echo", "latency", "clamp", "non_finite", "stale",
         "future", "estop", "watchdog_silence", "watchdog_kill", "stamps")
DISARMED, ACTIVE, DAMPING, STOPPED = (STATE_CODES[s] for s in ("disarmed", "active", "damping", "stopped"))
#: torques the probe commands, as fractions of each joint's limit
STEP_FRACTION = 0.03
#: samples per level of the torque steps (effort_echo and latency)
STEP_SAMPLES = 8
#: steps per round; rounds go on (up to MAX_ROUNDS) until MIN_JUDGED steps could be judged:
#: a step is judged only where the command in force is known (a loaded machine loses some)
STEPS = 12
MAX_ROUNDS = 4
MIN_JUDGED = 8
#: std_msgs/Bool: true tells the controller process of watchdog_kill to start answering
CHILD_TOPIC = "/conform_probe/child_go"
#: tries of each refusal case before it fails
REFUSAL_ATTEMPTS = 3
#: s to let the discovery of that process settle before the probe starts judging
CHILD_SETTLE_S = 1.0


@dataclass
class Result:
    rule: str
    ok: bool
    message: str

    def line(self) -> str:
        return f"{'PASS' if self.ok else 'FAIL'} {self.rule}: {self.message}"


@dataclass
class Options:
    node: str = "plant_sim"
    joints: list[str] = field(default_factory=list)    # empty: the bridge's `joints` parameter
    rules: list[str] = field(default_factory=lambda: list(RULES))
    start_timeout: float = 60.0
    max_latency: float = 0.0    # s; 0: 2 T
    rt_priority: int = 50       # of the killed controller process (as the loop's controllers)
    domain_id: int | None = None


class ConformanceError(RuntimeError):
    """The probe cannot go on (the bridge stopped, a service does not answer)."""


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
        self.policy: Callable[[int, int, float, float], float | None] = lambda i, k, q, dq: 0.0
        self.rows: dict[int, dict[str, float]] = {}
        self.echo: dict[int, list[float]] = {}       # sample k -> mean torque applied over it
        self.sent: dict[tuple[int, int], float] = {}
        self.state_stamps: list[list[int]] = []
        self.names_seen: dict[str, set[tuple[str, ...]]] = {}
        self.k = -1
        self.other_commands: dict[int, int] = {}     # joint -> newest stamp k another node commanded

    # ---------------------------------------------------------------------------- set-up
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
        p = self.parameters(["joints", "sample_time", "watchdog_periods", "emergency_stop_topic"])
        self.joints = list(self.options.joints or p.get("joints") or [])
        if not self.joints:
            raise ConformanceError(f"/{self.options.node} has no `joints` parameter: give --joints")
        self.T = float(p.get("sample_time", 0.0025))
        self.t_ns = int(round(self.T * 1e9))
        self.periods = int(p.get("watchdog_periods", 4))
        self.estop_topic = p.get("emergency_stop_topic", "/emergency_stop")
        limits = self.parameters([f"{j}.effort_limit" for j in self.joints])
        missing = [j for j in self.joints if f"{j}.effort_limit" not in limits]
        if missing:
            raise ConformanceError(f"/{self.options.node} declares no effort_limit for {missing}")
        self.limits = [float(limits[f"{j}.effort_limit"]) for j in self.joints]
        self._create_endpoints()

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

    # ---------------------------------------------------------------------------- callbacks
    def _on_state(self, i: int, data: bytes) -> None:
        ns, names, q, dq, _ = wire.decode_joint_state(data)
        self.state_stamps[i].append(ns)
        self.names_seen.setdefault(f"/{self.joints[i]}/state", set()).add(tuple(names))
        k = ns // self.t_ns
        self.k = max(self.k, k)
        value = self.policy(i, k, q[0] if q else math.nan, dq[0] if dq else math.nan)
        if value is not None:
            self.sent[(i, k)] = value
            self.commands[i].publish(wire.encode_joint_state(ns, (self.joints[i],), (), (), (value,)))

    def _on_other_command(self, i: int, data: bytes) -> None:
        ns = wire.decode_joint_state(data)[0]
        if (i, ns // self.t_ns) not in self.sent:
            self.other_commands[i] = max(self.other_commands.get(i, -1), ns // self.t_ns)

    def _on_timing(self, data: bytes) -> None:
        ns, names, values, _, _ = wire.decode_joint_state(data)
        self.rows[ns // self.t_ns] = dict(zip(names, values))
        self.rows[ns // self.t_ns]["_ns"] = ns

    def _on_joint_states(self, data: bytes) -> None:
        ns, names, _, _, effort = wire.decode_joint_state(data)
        self.names_seen.setdefault("/joint_states", set()).add(tuple(names))
        if ns % self.t_ns == 0 and ns > 0:
            self.echo[ns // self.t_ns - 1] = list(effort)

    # ---------------------------------------------------------------------------- helpers
    def spin_until(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise ConformanceError(f"timed out after {timeout} s waiting for {what}")
            self.executor.spin_once(0.01)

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

    def newest_row(self) -> dict[str, float]:
        return self.rows[max(self.rows)] if self.rows else {}

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 5.0) -> Any:
        """A service call on a node of its own; the loop goes on answering meanwhile."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        node = rclpy.create_node("conform_client", context=self.context, start_parameter_services=False)
        try:
            client = node.create_client(srv_type, name)
            executor = SingleThreadedExecutor(context=self.context)
            executor.add_node(node)
            deadline = time.monotonic() + timeout
            while not client.service_is_ready():
                if time.monotonic() > deadline:
                    raise ConformanceError(f"service {name} is not available")
                executor.spin_once(0.002)
                self.executor.spin_once(0.0)
            future = client.call_async(request)
            while not future.done() and time.monotonic() < deadline:
                executor.spin_once(0.002)
                self.executor.spin_once(0.0)
            executor.shutdown()
            if not future.done():
                raise ConformanceError(f"service {name} did not answer within {timeout} s")
            return future.result()
        finally:
            node.destroy_node()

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

        self.executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        self.intruder.destroy_node()
        rclpy.try_shutdown(context=self.context)


# ------------------------------------------------------------------------------ the rules
class Kit:
    """The probe's phases; each records its Result."""

    def __init__(self, probe: Probe, options: Options) -> None:
        self.p = probe
        self.options = options
        self.results: list[Result] = []

    def record(self, rule: str, ok: bool, message: str) -> None:
        if rule in self.options.rules:
            self.results.append(Result(rule, ok, message))

    def hold(self) -> Callable[[int, int, float, float], float]:
        """A gentle PD about where each joint is now (a few % of the limit per 0.1 rad)."""
        p = self.p
        q0: dict[int, float] = {}

        def policy(i: int, k: int, q: float, dq: float) -> float:
            q0.setdefault(i, q)
            lim = p.limits[i]
            value = -0.3 * lim * (q - q0[i]) - 0.03 * lim * (dq if math.isfinite(dq) else 0.0)
            return max(-0.1 * lim, min(0.1 * lim, value))
        return policy

    def arm(self) -> bool:
        p = self.p
        ok, message = p.trigger("arm")
        if not ok:
            raise ConformanceError(f"~/arm refused: {message}")
        k = p.spin_samples(2)
        try:
            p.spin_until(lambda: p.newest_row().get("safety_state") == ACTIVE, 2.0, "the bridge to become active")
        except ConformanceError:
            return False
        return k >= 0

    # ---------------------------------------------------------------------------- phases
    def start(self) -> None:
        p = self.p
        if "watchdog_kill" in self.options.rules:
            self.spawn_child()
            # every process discovers the new participant: a stall of the loop (measured here:
            # up to ~0.1 s) that must be over before anything is judged
            p.spin_until(lambda: self.child_go.get_subscription_count() > 0, 30.0, "the controller process")
            p.spin_for(CHILD_SETTLE_S)
        p.policy = lambda i, k, q, dq: STEP_FRACTION * p.limits[i]   # valid commands while disarmed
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
        p.policy = self.hold()
        if not self.arm():
            self.record("disarmed_at_start", False, "not active within 2 s of ~/arm with every joint commanding")
            raise ConformanceError("the bridge did not become active")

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
        while rounds < MAX_ROUNDS and (len(errors) < MIN_JUDGED or len(delays) < MIN_JUDGED):
            start, end, e, d, u = self._step_round()
            errors, delays, unjudged, rounds = errors + e, delays + d, unjudged + u, rounds + 1
            windows.append((start, end))
        worst = max(errors, default=math.nan)
        skipped = f"; {unjudged} not judged (a stall: no echo, or a command not sent in time)" if unjudged else ""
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
        self.record("latency", p99 <= limit, f"state to applied torque p50 {1e3 * p50:.3f} ms, p99 {1e3 * p99:.3f} ms "
                    f"over {len(delays)} steps (limit {1e3 * limit:.3f} ms){bridge}")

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
        p = self.p
        n = len(p.joints)
        clamped0 = p.newest_row().get("clamped_commands", 0.0)
        start = p.k + 2
        hold = p.policy

        def policy(i: int, k: int, q: float, dq: float) -> float:
            if start <= k < start + 3:
                return 3.0 * p.limits[i]
            if start + 3 <= k < start + 6:
                return -3.0 * p.limits[i]
            return hold(i, k, q, dq)

        p.policy = policy
        p.spin_until(lambda: p.k >= start + 8, 3.0, "the clamp pulse")
        p.settle_rows(start + 7)
        p.spin_until(lambda: max(p.echo, default=-1) >= start + 7, 2.0, "the echo of the clamp pulse")
        echoed = [p.echo.get(k, [math.nan] * n) for k in range(start, start + 8)]
        over = max(abs(e[i]) - p.limits[i] for e in echoed for i in range(n))
        peak = [max(abs(e[i]) for e in echoed) for i in range(n)]
        counted = p.newest_row().get("clamped_commands", 0.0) - clamped0
        at_limit = all(abs(peak[i] - p.limits[i]) <= 1e-6 * p.limits[i] for i in range(n))
        ok = over <= 1e-9 and at_limit and counted >= 2 * n
        self.record("clamp", ok, f"3 x the limit applied at {[round(x, 6) for x in peak]} N m (limits {p.limits}), "
                    f"{counted:.0f} counted clamped" + ("" if counted >= 2 * n else " (expected >= %d)" % (2 * n)))

    def refusals(self) -> None:
        """NaN, Inf, stale and future commands from a second publisher."""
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
                    p.spin_until(lambda: p.refused() > before, 0.5, "the refusal")
                    text = f"{value!r} stamped {k - sent_at:+d} samples refused"
                    break
                except ConformanceError:
                    text = (f"FAILED: {value!r} stamped {k - sent_at:+d} samples was not refused within 0.5 s "
                            f"({REFUSAL_ATTEMPTS} tries)")
            outcome.setdefault(rule, []).append(text)
        p.spin_samples(4)
        finite = all(math.isfinite(e) for efforts in p.echo.values() for e in efforts)
        state = p.newest_row().get("safety_state")
        for rule, texts in outcome.items():
            ok = not any(t.startswith("FAILED") for t in texts) and finite and state == ACTIVE
            extra = "" if finite else "; a non-finite torque was echoed"
            extra += "" if state == ACTIVE else f"; the bridge left active (state {state})"
            self.record(rule, ok, ", ".join(t.replace("FAILED: ", "") for t in texts) + extra)

    def estop(self) -> None:
        from std_msgs.msg import Bool

        p = self.p
        n = len(p.joints)
        k0 = p.k
        p.estop.publish(Bool(data=True))
        try:
            p.spin_until(lambda: p.newest_row().get("safety_state") == DISARMED, 1.0, "disarmed after the E-stop")
            latched_at = max(p.rows)
            p.spin_samples(4)
            p.spin_until(lambda: max(p.echo, default=-1) >= latched_at + 3, 1.0, "the echo")
            # from the second sample after: an echo of reported torques (ros2_control) may show
            # the torque of before the E-stop in the sample after it
            zero = all(p.echo[k][i] == 0.0 for k in p.echo if k >= latched_at + 2 for i in range(n))
            armed, message = p.trigger("arm")
            ok = zero and not armed
            text = (f"disarmed {latched_at - k0} samples after the E-stop, zero torque after; arming refused while "
                    f"engaged" if ok else f"zero torque after: {zero}; arming while engaged: {armed} ({message})")
        except ConformanceError as error:
            ok, text = False, f"not disarmed by {p.estop_topic}: {error}"
        p.estop.publish(Bool(data=False))
        p.spin_samples(4)
        self.record("estop", ok, text)
        if not self.arm():
            raise ConformanceError("not active again after the E-stop was released")

    def _damping_after(self, last: int, rule: str, how: str) -> None:
        """Damping must latch within watchdog_periods + 1 answerable samples after `last`, the
        newest sample commanded (the hard bound, WATCHDOG_HARD_FACTOR x the periods on the
        arm's clock, may latch it sooner). A sample is answerable when its state went out:
        the first of the samples one tick of the bridge integrated (its step_timing rows
        share one wall_time_s)."""
        p = self.p
        wait = max(2.0, 40 * WATCHDOG_HARD_FACTOR * p.periods * p.T)
        try:
            p.spin_until(lambda: any(row.get("safety_state") == DAMPING for k, row in p.rows.items() if k > last),
                         wait, "damping")
        except ConformanceError:
            self.record(rule, False, f"{how}: no damping within {wait:.1f} s (watchdog_periods {p.periods})")
            return
        latched = min(k for k, row in p.rows.items() if k > last and row.get("safety_state") == DAMPING)
        answerable = sum(1 for k in range(last + 1, latched) if self._published(k))
        hard = WATCHDOG_HARD_FACTOR * p.periods
        within = answerable <= p.periods + 1
        stalls = f", {latched - last - 1 - answerable} of them never published (bridge stalls)" \
            if answerable < latched - last - 1 else ""
        self.record(rule, within, f"{how}: damping latched at sample {latched}, {latched - last} samples after the "
                    f"last command{stalls} (watchdog_periods {p.periods}, hard bound {hard}"
                    f"{')' if within else '): too late'}")

    def _published(self, k: int) -> bool:
        """Whether sample k's state went out (unknown: counted as if it did)."""
        row, previous = self.p.rows.get(k), self.p.rows.get(k - 1)
        if row is None or previous is None:
            return True
        return row.get("wall_time_s") != previous.get("wall_time_s")

    def wait_stopped(self) -> None:
        p = self.p
        p.spin_until(lambda: p.newest_row().get("safety_state") in (STOPPED, DISARMED), 10.0,
                     "the arm to be still after damping (stopped)")

    def silence(self) -> None:
        p = self.p
        p.policy = lambda i, k, q, dq: None
        last = max(k for (_, k) in p.sent)
        self._damping_after(last, "watchdog_silence", "every controller silent")
        self.wait_stopped()

    def spawn_child(self) -> None:
        """The controller process the watchdog_kill rule kills, started before the loop runs
        (a participant that joins later makes every process of the loop discover it, a stall
        that is not what the rule is about); it answers once told to (CHILD_TOPIC)."""
        from std_msgs.msg import Bool

        p = self.p
        env = dict(os.environ)
        env["ROS_DOMAIN_ID"] = str(p.context.get_domain_id())
        self.child = subprocess.Popen(
            [sys.executable, "-m", "neural_block_control.app.conform", "--child", p.joints[0],
             "--child-limit", repr(p.limits[0]), "--rt-priority", str(self.options.rt_priority)],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        self.child_go = p.intruder.create_publisher(Bool, CHILD_TOPIC, 10)

    def kill(self) -> None:
        from std_msgs.msg import Bool

        p = self.p
        child = self.child
        joint = p.joints[0]
        try:
            hold = self.hold()
            p.policy = lambda i, k, q, dq: None if i == 0 else hold(i, k, q, dq)
            self.child_go.publish(Bool(data=True))
            p.spin_until(lambda: p.other_commands.get(0, -1) > p.k - 3, 5.0, f"commands of the {joint} controller process")
            if not self.arm():
                self.record("watchdog_kill", False, "not active with the controller process")
                return
            p.spin_samples(20)
            os.kill(child.pid, signal.SIGKILL)
            child.wait(5)
            p.spin_samples(2)
            last = p.other_commands.get(0, -1)
            self._damping_after(last, "watchdog_kill", f"the {joint} controller process killed (SIGKILL)")
            self.wait_stopped()
        finally:
            self.end_child()

    def end_child(self) -> None:
        child = getattr(self, "child", None)
        if child is not None and child.poll() is None:
            os.kill(child.pid, signal.SIGKILL)
            child.wait(5)

    def stamps(self) -> None:
        p = self.p
        if not hasattr(p, "t_ns"):   # not configured: the bridge's parameters never came
            self.record("stamps", False, "nothing to check: the bridge's parameters were not read")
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
    unknown = [r for r in options.rules if r not in RULES]
    if unknown:
        raise ValueError(f"unknown rule(s) {unknown}; the rules: {', '.join(RULES)}")
    probe = Probe(options)
    kit = Kit(probe, options)
    phases = [("start", kit.start, ()), ("names", kit.names, ("joint_names",)),
              ("steps", kit.steps, ("effort_echo", "latency")), ("clamp", kit.clamp, ("clamp",)),
              ("refusals", kit.refusals, ("non_finite", "stale", "future")), ("estop", kit.estop, ("estop",)),
              ("silence", kit.silence, ("watchdog_silence", "watchdog_kill")),
              ("kill", kit.kill, ("watchdog_kill",))]
    try:
        probe.configure()
        for name, phase, rules in phases:
            if rules and not set(rules) & set(options.rules):
                continue
            log(f"conform: {name}")
            phase()
    except ConformanceError as error:
        done = {r.rule for r in kit.results}
        for rule in options.rules:
            if rule not in done and rule != "stamps":
                kit.record(rule, False, f"not reached: {error}")
    finally:
        kit.end_child()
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
def child_controller(joint: str, limit: float, priority: int) -> int:
    """A controller process for one joint (the watchdog_kill rule kills it): a gentle PD."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    rclpy.init()
    node = rclpy.create_node(f"conform_{joint}_controller", start_parameter_services=False)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(JointState, f"/{joint}/effort_command", reliable)
    q0: list[float] = []
    go = [False]

    def on_go(msg: Bool) -> None:
        go[0] = bool(msg.data)

    node.create_subscription(Bool, CHILD_TOPIC, on_go, 10)

    def on_state(data: bytes) -> None:
        ns, _, q, dq, _ = wire.decode_joint_state(data)
        if not q or not go[0]:
            return
        q0[:] = q0 or [q[0]]
        v = dq[0] if dq and math.isfinite(dq[0]) else 0.0
        tau = max(-0.1 * limit, min(0.1 * limit, -0.3 * limit * (q[0] - q0[0]) - 0.03 * limit * v))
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
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's)")
    parser.add_argument("--rt-priority", type=int, default=50,
                        help="SCHED_FIFO priority of the probe, as the loop's controllers (0: the default scheduler)")
    parser.add_argument("--child", default="", help=argparse.SUPPRESS)
    parser.add_argument("--child-limit", type=float, default=1.0, help=argparse.SUPPRESS)


def options_from(args: argparse.Namespace) -> Options:
    return Options(node=args.node, joints=[j for j in args.joints.split(",") if j],
                   rules=[r for r in args.rules.split(",") if r], start_timeout=args.start_timeout,
                   max_latency=args.max_latency, domain_id=args.domain_id, rt_priority=args.rt_priority)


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
        return child_controller(args.child, args.child_limit, args.rt_priority)
    scheduling = realtime_priority(args.rt_priority)
    print(f"conform: probing /{args.node} ({scheduling})", file=sys.stderr, flush=True)
    results = check(options_from(args), log=lambda text: print(text, file=sys.stderr, flush=True))
    for result in results:
        print(result.line(), flush=True)
    failed = [r.rule for r in results if not r.ok]
    print(f"{len(results) - len(failed)} passed, {len(failed)} failed" + (f": {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(prog="nbc conform")
    add_arguments(_parser)
    raise SystemExit(cmd_conform(_parser.parse_args()))
