"""The ROS side of every bridge: topics, QoS, the start handshake, the sample clock, arming
services, the E-stop topic and diagnostics (docs/hardware_bridge.md). The rules themselves
(stamps, lockstep completion, realtime deadlines, the safety layer) are in
loop/bridge.py's BridgeCore; a bridge is this node with a backend (loop/backend.py):
`plant_sim` is the simulated arm, a drive or a ros2_control adapter brings its own.

Publishes /clock, `/<joint>/state` per joint, /joint_states, /<node>/step_timing,
/<node>/safety_state (std_msgs/String, latched, on every change: the controllers follow it)
and /diagnostics; subscribes to `/<joint>/effort_command` (raw CDR: a malformed message is
refused and counted, never a crash) and to the E-stop topic; serves ~/arm and ~/disarm
(std_srvs/Trigger).

Start: it waits until the loop is complete on the graph (logged every 2 s): for every joint
a matched controller (a publisher of the effort command whose node subscribes to the joint's
state or /joint_states and to its reference), a reference generator that subscribes to
/clock, every subscriber the graph shows on /clock, the states and /joint_states matched by
this node's publishers, and a subscriber on each of `wait_for_subscribers`. Other publishers
of a command topic do not hold the start up: their commands meet the same checks.

/clock goes out on every `clock_decimation`-th sample (as gazebo_ros_init's publish_rate:
the loop's nodes take their sample time from the stamps) and on every re-published sample.

lockstep: publish sample k; when every joint's command stamped t_k is in, integrate it and
publish k+1. After `command_timeout` s without all of them, sample k is re-published (a
controller answers a repeated stamp from its cache). realtime: a steady-clock timer at 1/T;
each tick integrates every sample that has ended (the arm never waits: a command acts from
when it arrives, a late one when it comes) and publishes the newest. After `duration` s of
sample time (0: never) it lets reliable readers acknowledge and exits with status 0.

step_timing (one message per integrated sample k, stamped t_k): `<joint>_latency_s`... (NaN
when the command was late or missing), `late_or_missing`, `wall_time_s` (since sample 0),
`<joint>_arrival_s`... (realtime: from the sample instant to the fresh command's arrival;
it acts `actuation_delay` later), `safety_state` (loop/safety.py's STATE_CODES), `refused_commands` and `clamped_commands`
(totals so far), and with a backend that has end stops (the simulated arm)
`<joint>_end_stop_strikes`... (totals so far; sim_plant/plant.py).
"""
from __future__ import annotations

import time
from functools import partial
from typing import Any, Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger

from neural_block_control.loop import codec as wire
from neural_block_control.loop.backend import Backend
from neural_block_control.loop.bridge import BridgeCore, Step
from neural_block_control.loop.safety import (
    ACTIVE,
    ARMED,
    DAMPING,
    DAMPING_SHARE,
    UNGUARDED,
    EmergencyStopFeed,
    SafetyConfig,
)
from neural_block_control.nodes import transport
from neural_block_control.nodes.common import (
    CLOCK_QOS,
    JOINT_STATES_QOS,
    LATCHED_QOS,
    RECORD_QOS,
    LoopNode,
    log_kind,
    loop_qos,
)

START_RETRY_S = 0.2
#: the longest wait at the end for the readers of step_timing to acknowledge every row: a
#: reader acknowledges, and a lost row is repaired, on the writer's next periodic heartbeat
#: (Fast DDS's default period: 3 s; 0.1 s with config/fastdds/loop_profile.xml, which `nbc
#: run` gives every process), and a writer that left before it lost the run's last rows
#: (seen once in CI: 10 rows, with 0.5 s here); the wait ends as soon as all are acknowledged
FLUSH_S = 3.5
DIAGNOSTICS_PERIOD_S = 1.0
#: the E-stop and /diagnostics: reliable, volatile (an E-stop publisher of any durability matches)
EVENT_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
_LEVELS = {ACTIVE: DiagnosticStatus.OK, ARMED: DiagnosticStatus.OK, DAMPING: DiagnosticStatus.ERROR}


def _who(info: Any, topic: str) -> str:
    """The node behind an endpoint, for the start-up log (its name comes a little later)."""
    name = info.node_name
    return f"the node publishing {topic}" if not name or name.startswith("_") else name


class BridgeNode(LoopNode):
    """A bridge between the loop's topics and a backend; subclasses call setup()."""

    def setup(self, p: Mapping[str, Any], backend: Backend, safety: SafetyConfig) -> None:
        """Everything from validated parameters (schema.BRIDGE, QOS and the loop's keys)."""
        self.p = p
        self.mode: str = p["mode"]
        self.thread_priority: int = p["thread_priority"]
        self.core = BridgeCore(backend, safety, realtime=self.mode == "realtime")
        for line in safety.tightened:   # soft limits given wider than the arm's own
            self.get_logger().warn(f"safety: {line}")
        for line in safety.capped:   # gains the joints' inertias lowered
            self.get_logger().info(f"safety: {line}")
        unguarded = safety.unguarded()
        said = "; ".join(f"no {kind} ({UNGUARDED[kind]}): {', '.join(joints)}" for kind, joints in unguarded.items()
                         if kind != "inertias")   # said on its own line below
        if unguarded.keys() & {"position range", "velocity limit"}:
            self.get_logger().warn("safety: soft limits missing, nothing keeps a torque from driving these "
                                   f"joints on into their hard stops: {said}")
        elif said:
            self.get_logger().info(f"safety: {said}")
        if "inertias" in unguarded:
            self.get_logger().warn(
                f"safety: no inertias known, the damping {list(safety.per_joint['damping'])} N m s/rad is not "
                f"checked against the arm: a sampled damper overshoots where Kd T / J > {DAMPING_SHARE:g} and "
                f"shakes the joint where it exceeds 2 (J: the joint's least inertia, kg m^2; at T = "
                f"{safety.sample_time:g} s keep Kd <= {DAMPING_SHARE / safety.sample_time:g} J); give the bridge "
                "the arm's URDF, or the whole parameter table of a 2-DOF arm")
        if self.mode == "realtime" and (why := transport.shared_memory()):
            self.get_logger().warn(f"DDS: this bridge's participant has shared memory: {why}; a participant "
                                   "killed beside it can stall its loop for up to two seconds, the safety layer "
                                   f"idle meanwhile: {transport.ADVICE}")
        if self.mode == "realtime" and (cut := transport.capped_buffers()):
            self.get_logger().warn(f"DDS: this host cuts the socket buffers of the bridge's profile: {cut} "
                                   "(docs/hardware_bridge.md, \"A participant killed beside a running loop\")")
        self.joints: list[str] = list(backend.joints)
        self.sample_time: float = backend.sample_time
        self.steps: int | None = int(round(p["duration"] / self.sample_time)) or None
        self.publish_velocity: bool = p["publish_velocity"]
        self.clock_decimation: int = p["clock_decimation"]
        self.drop_state_every: int = p.get("fault.drop_state_every", 0)
        qos = loop_qos(self.mode, p["qos.reliability"], p["qos.depth"])
        name = self.get_name()

        self._clock_pub = self.create_publisher(Clock, "/clock", CLOCK_QOS)
        self._state_topics = [f"/{j}/state" for j in self.joints]
        self._command_topics = [f"/{j}/effort_command" for j in self.joints]
        self._reference_topics = [f"/{j}/reference" for j in self.joints]
        self._state_pubs = [self.create_publisher(JointState, t, qos) for t in self._state_topics]
        self._joint_states_pub = self.create_publisher(JointState, "/joint_states", JOINT_STATES_QOS)
        self._timing_pub = self.create_publisher(JointState, f"/{name}/step_timing", RECORD_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", EVENT_QOS)
        # what the controllers follow: suspended while the arm does not take commands
        self._safety_state_pub = self.create_publisher(String, f"/{name}/safety_state", LATCHED_QOS)
        self._safety_state_sent = ""
        # messages travel as CDR bytes (loop/codec.py): a third of the CPU per message
        self._command_subs = [self.create_subscription(JointState, t, partial(self._on_command, i), qos, raw=True)
                              for i, t in enumerate(self._command_topics)]
        # the E-stop twice: volatile (any publisher matches) and transient local (a latched
        # publisher's state, engaged before this bridge started); EmergencyStopFeed drops copies
        self._estop = EmergencyStopFeed()
        for estop_qos in (EVENT_QOS, LATCHED_QOS):
            self.create_subscription(Bool, p["emergency_stop_topic"], self._on_emergency_stop, estop_qos)
        self.create_service(Trigger, "~/arm", self._on_arm)
        self.create_service(Trigger, "~/disarm", self._on_disarm)

        self.counts = {"steps": 0, "republished": 0, "late_or_missing": 0, "overruns": 0,
                       "skipped_states": 0, "dropped_states": 0}
        self._timing = wire.JointStateTemplate([f"{j}_latency_s" for j in self.joints] + [
            "late_or_missing", "wall_time_s", *(f"{j}_arrival_s" for j in self.joints),
            "safety_state", "refused_commands", "clamped_commands",
            *((f"{j}_end_stop_strikes" for j in self.joints) if self.core.has_end_stops else ())])
        self._t_start = 0.0
        self._pending_timing: list[tuple[Step, float]] = []
        self._running = False
        self._finished = False
        self._last_wait_log = 0.0
        self._extra_logged: set[str] = set()
        self._start_timer = self.create_timer(0.05, self._check_graph)
        self._timeout_timer = None
        self._tick_timer = None
        self._start_wait_timer = None
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self._diagnostics_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._on_diagnostics_timer, clock=steady)

    def now(self) -> float:
        """Seconds since sample 0's instant (steady clock)."""
        return time.perf_counter() - self._t_start

    # ---------------------------------------------------------------------------- start
    def _node_subscribes(self, info: Any, topics: Sequence[str]) -> bool:
        """Whether the node behind endpoint `info` subscribes to one of `topics`."""
        try:
            names = self.get_subscriber_names_and_types_by_node(info.node_name, info.node_namespace)
        except Exception:  # the node is not (yet) in this node's graph
            return False
        subscribed = {name for name, _ in names}
        return any(t in subscribed for t in topics)

    def missing(self) -> list[str]:
        """What the loop still lacks on the graph (empty: ready to publish sample 0)."""
        out = []
        for i, joint in enumerate(self.joints):
            topic = self._command_topics[i]
            commanders = self.get_publishers_info_by_topic(topic)
            controllers = [info for info in commanders
                           if self._node_subscribes(info, [self._state_topics[i], "/joint_states"])
                           and self._node_subscribes(info, [self._reference_topics[i]])]
            if not controllers or self._command_subs[i].get_publisher_count() < len(controllers):
                out.append(f"a matched controller on {topic} (a publisher subscribing to "
                           f"{self._state_topics[i]} or /joint_states and to {self._reference_topics[i]})")
            for info in commanders:
                who = _who(info, topic)
                if info not in controllers and controllers and who not in self._extra_logged:
                    self._extra_logged.add(who)
                    self.get_logger().warn(f"{who} publishes {topic} but is no controller of the loop: "
                                           "not waiting for it; its commands meet the same checks")
            generators = [info for info in self.get_publishers_info_by_topic(self._reference_topics[i])
                          if self._node_subscribes(info, ["/clock"])]
            if not generators:
                out.append(f"a publisher of {self._reference_topics[i]} that subscribes to /clock "
                           f"({joint}'s reference generator)")
        pubs = [(self._clock_pub, "/clock"), (self._joint_states_pub, "/joint_states"),
                *zip(self._state_pubs, self._state_topics)]
        for pub, topic in pubs:
            known, matched = self.count_subscribers(topic), pub.get_subscription_count()
            if matched < known:
                out.append(f"matching {known - matched} more subscriber(s) of {topic}")
        for topic in self.p["wait_for_subscribers"]:
            if self.count_subscribers(topic) < 1:
                out.append(f"a subscriber of {topic}")
        return out

    def _check_graph(self) -> None:
        missing = self.missing()
        now = time.monotonic()
        if missing:
            if now - self._last_wait_log >= 2.0:
                self._last_wait_log = now
                self.get_logger().info("waiting for " + "; ".join(missing))
            return
        self.destroy_timer(self._start_timer)
        self._start_timer = None
        self.get_logger().info("every joint's controller and reference generator is up: starting")
        self._running = True
        self.core.start(arm=self.p["auto_arm"])
        self._t_start = time.perf_counter()
        if self.mode == "lockstep":
            timeout = self.p["command_timeout"]
            self._timeout_timer = self.create_timer(min(timeout / 4.0, START_RETRY_S / 2.0), self._check_timeout)
        elif self.core.holds_start():
            steady = RosClock(clock_type=ClockType.STEADY_TIME)
            self._start_wait_timer = self.create_timer(START_RETRY_S / 2.0, self._check_start, clock=steady)
        else:
            self._start_clock()
        self._publish_safety_state()   # disarmed too: the controllers wait suspended for ~/arm
        self._publish_sample()
        self._after()
        if self.core.safety.state != ARMED:
            self.get_logger().warn(f"{self.core.safety.state}: zero torque until {self.get_name()}/arm "
                                   "(std_srvs/Trigger) is called")

    def _start_clock(self) -> None:
        """Realtime: sample 0's instant is now; a tick every T from here."""
        self._t_start = time.perf_counter()
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self._tick_timer = self.create_timer(self.sample_time, self._tick, clock=steady)

    def _check_start(self) -> None:
        """The held start (loop/bridge.py): re-publish sample 0 every START_RETRY_S (a
        generator's window or a state that did not reach a controller goes out again) until
        every joint has answered one publication in time; the clock starts at once if the arm
        was disarmed meanwhile."""
        if self._start_wait_timer is None:
            return
        if self.core.safety.state != ARMED:
            self._end_held_start(f"{self.core.safety.state} while sample 0 was held")
            return
        if self.now() - self.core.gate.republished_at < START_RETRY_S:
            return
        self.counts["republished"] += 1
        if self.log_due("held start"):
            waiting = ", ".join(self.joints[i] for i in self.core.waiting_at_start())
            self.get_logger().info(f"no answer from {waiting} to sample 0 in time yet: the clock waits; "
                                   f"re-publishing it ({self.counts['republished']} times so far)")
        self.core.restart_answers()
        self._publish_sample(republish=True)

    def _end_held_start(self, why: str) -> None:
        """Start the clock from a new sample 0 (the controllers answer it again, from their
        caches: the commands act as a start's in time)."""
        self.destroy_timer(self._start_wait_timer)
        self._start_wait_timer = None
        held = self.now()
        self._start_clock()
        self.get_logger().info(f"{why}: the clock starts (sample 0 held {held:.3f} s)")
        self._publish_sample(republish=True, again=False)

    # ---------------------------------------------------------------------------- sample k
    def _publish_sample(self, republish: bool = False, again: bool | None = None) -> None:
        """Each joint's state, /clock t_k and /joint_states (tools come last).

        /clock on every clock_decimation-th sample and whenever a sample is re-published (a
        generator that missed its tick learns of it). With clock_decimation 1 it goes first,
        as reference generators with publish_period 1 answer it in parallel with the
        controllers; otherwise after the states: nothing waits for it, and a publication to
        its ~6 readers would delay them."""
        gate, sample = self.core.gate, self.core.sample
        k = gate.k
        ns = gate.stamp_ns()
        clock = republish or k % self.clock_decimation == 0
        if clock and self.clock_decimation == 1:
            self._clock_pub.publish(wire.encode_clock(ns))
        q, dq, applied = sample.q, sample.dq, sample.effort
        if self.drop_state_every and k > 0 and k % self.drop_state_every == 0:
            self.counts["dropped_states"] += 1  # fault injection: lost on the way
        else:
            for i, joint in enumerate(self.joints):
                velocity = (dq[i],) if self.publish_velocity else ()
                self._state_pubs[i].publish(wire.encode_joint_state(ns, (joint,), (q[i],), velocity,
                                                                    (applied[i],)))
        gate.published(self.now(), again=republish if again is None else again)
        if clock and self.clock_decimation > 1:
            self._clock_pub.publish(wire.encode_clock(ns))
        self._joint_states_pub.publish(wire.encode_joint_state(ns, self.joints, q, dq, applied))

    def _publish_timing(self, step: Step, wall: float) -> None:
        row = step.row
        values = [*row.latency, float(row.late), wall, *row.arrival, step.safety_state,
                  float(step.refused), float(step.clamped), *map(float, step.end_stops)]
        self._timing_pub.publish(self._timing.encode(row.k * self.core.gate.t_ns, values))
        self.counts["late_or_missing"] += row.late

    def _flush_timing(self) -> None:
        for step, wall in self._pending_timing:
            self._publish_timing(step, wall)
        self._pending_timing = []

    def _done(self) -> bool:
        return self.steps is not None and self.core.gate.k >= self.steps

    def _publish_steps(self, steps: list[Step]) -> None:
        """After integrating: the newest sample's state first (latency-critical), then the
        timing rows; the end of the run once `duration` is reached."""
        for _ in steps:
            self.count_sample()
        self._publish_safety_state()   # before the next state: a controller hears of it first
        self.counts["steps"] += len(steps)
        done = self._done()
        wall = self.now()
        if not done:
            self._publish_sample()
        # realtime: the timing rows wait until the new sample's commands are in (or the next
        # tick): they are for tools, and the window in which the controllers answer is the
        # loop's delay, on two cores shared with them
        self._flush_timing()
        self._pending_timing = [(step, wall) for step in steps]
        if not self.core.realtime or done:
            self._flush_timing()
        self._after()
        if done:
            self._finish()

    # ---------------------------------------------------------------------------- commands
    def _on_command(self, i: int, data: bytes) -> None:
        if not self._running:
            return
        if self._start_wait_timer is not None:
            if self.core.on_start_command(i, data, self.now()):
                self._end_held_start("every joint's controller answered sample 0")
            if self.core.safety.events:
                self._after()
            return
        if self.core.on_command(i, data, self.now()):
            self._publish_steps([self.core.advance()])  # lockstep: every command of k is in
            return
        if self._pending_timing and self.core.gate.complete():
            self._flush_timing()
        if self.core.safety.events:
            self._after()

    def _check_timeout(self) -> None:
        """Re-publish sample k when its commands do not come within command_timeout (sample
        0: within START_RETRY_S, as a subscriber matched just before the start may not have
        matched this node's publisher yet; re-publishing is idempotent: same stamp)."""
        gate = self.core.gate
        if self._finished or gate.complete():
            return
        timeout = self.p["command_timeout"]
        if gate.k == 0:
            timeout = min(START_RETRY_S, timeout)
        if self.now() - gate.republished_at < timeout:
            return
        waiting = ", ".join(self.joints[i] for i in gate.waiting())
        self.counts["republished"] += 1
        if gate.k == 0:
            self.get_logger().info(f"no command from {waiting} for sample 0 yet: re-publishing it")
        elif self.log_due("republished"):
            self.get_logger().warn(
                f"no command from {waiting} for sample {gate.k} within {self.p['command_timeout']} s: "
                f"re-publishing it ({self.counts['republished']} times so far)")
        self._publish_sample(republish=True)

    # ---------------------------------------------------------------------------- realtime
    def _tick(self) -> None:
        """Integrate every sample that has ended (more than one after a stall: counted as an
        overrun, the states in between are not published) and publish the newest."""
        if self._finished:
            return
        steps = self.core.tick(self.now(), last=self.steps)
        if not steps:
            return
        if len(steps) > 1:
            self.counts["overruns"] += 1
            self.counts["skipped_states"] += len(steps) - 1
        self._publish_steps(steps)

    # ---------------------------------------------------------------------------- safety I/O
    def _on_emergency_stop(self, msg: Bool, info: Mapping[str, Any]) -> None:
        if not self._estop.take(bool(msg.data), info.get("source_timestamp") or 0,
                                info.get("publication_sequence_number") or 0):
            return
        self.core.emergency_stop(bool(msg.data), self.now())
        self.get_logger().warn(f"emergency stop {'engaged' if msg.data else 'released'} "
                               f"({self.p['emergency_stop_topic']})")
        self._after()

    def _on_arm(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.core.arm()
        self.get_logger().info(f"arm request: {response.message}")
        self._after()
        return response

    def _on_disarm(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.core.disarm(self.now())
        response.success, response.message = True, "disarmed: zero torque"
        self._after()
        return response

    def _after(self) -> None:
        """Log the safety layer's events (each transition once) and publish diagnostics."""
        for event in self.core.drain_backend_events():   # the simulated arm at an end stop
            # once a second per kind: a joint pressed on its stop strikes it every few samples;
            # each line counts the strikes so far, and step_timing has every one
            if self.log_due(("backend", log_kind(event))):
                self.get_logger().warn(event)
        events = self.core.safety.drain_events()
        for event in events:
            self.get_logger().warn(event)
        if events:
            self._publish_safety_state()
            self._publish_diagnostics()

    def _publish_safety_state(self) -> None:
        """The safety state on ~/safety_state when it changed (the controllers follow it)."""
        state = self.core.safety.state
        if state != self._safety_state_sent:
            self._safety_state_sent = state
            self._safety_state_pub.publish(String(data=state))

    def _on_diagnostics_timer(self) -> None:
        summary = self.core.safety.refusal_summary()
        if summary:
            self.get_logger().warn(summary)
        self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        safety = self.core.safety
        status = DiagnosticStatus(
            level=_LEVELS.get(safety.state, DiagnosticStatus.WARN), name=f"{self.get_name()}: safety",
            message=f"{safety.state}: {safety.reason}", hardware_id=str(self.p.get("robot_name", "")))
        values = {"state": safety.state, "reason": safety.reason, "sample": self.core.gate.k,
                  "emergency_stop": safety.estop_engaged, **safety.counts, **self.counts}
        status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(msg)

    # ---------------------------------------------------------------------------- end
    def _finish(self) -> None:
        """The run is over: let reliable readers acknowledge, then end spin() with status 0."""
        self._finished = True
        self._running = False
        for timer in (self._timeout_timer, self._tick_timer, self._start_wait_timer):
            if timer is not None:
                timer.cancel()
        wall = self.now()
        # the record of the run (/joint_states is volatile): the samples are on their way, the
        # acknowledgement of the last ones may wait for the next heartbeat, so this is bounded
        if not self._timing_pub.wait_for_all_acked(Duration(seconds=FLUSH_S)):
            self.get_logger().info(f"{self._timing_pub.topic_name}: not every reader acknowledged "
                                   f"within {FLUSH_S} s")
        sim = self.core.gate.k * self.sample_time
        self.get_logger().info(f"done: {self.core.gate.k} steps, {sim:.3f} s in {wall:.3f} s "
                               f"({sim / max(wall, 1e-9):.2f}x real time)")
        self.stop(0)

    def on_shutdown(self) -> None:
        safety = self.core.safety
        counts = ", ".join(f"{k} {v}" for k, v in {**self.counts, **safety.counts}.items())
        self.get_logger().info(f"{self.get_name()}: {counts}; safety {safety.state} ({safety.reason})")
        summary = safety.refusal_summary()
        if summary:
            self.get_logger().warn(summary)

