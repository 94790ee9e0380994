"""`plant_sim`: the simulated arm on the ROS graph (docs/ros_interface.md).

    plant_sim --ros-args --params-file config/robots/itl_2dof.yaml --params-file ...

Publishes /clock, `/<joint>/state` per joint, /joint_states and /plant_sim/step_timing;
applies `/<joint>/effort_command`. It runs on system time (it is the clock).

Start: it waits until the loop is complete on the graph (logged every 2 s): for every joint
a matched publisher of the effort command (the joint's controller or the computed-torque
node), a publisher of the reference (its reference generator), a subscriber of its state or
of /joint_states, every subscriber the graph shows on /clock, the states and /joint_states
matched by this node's publishers, and a subscriber on each of `wait_for_subscribers`.

/clock is published on every `clock_decimation`-th sample (as gazebo_ros_init's
publish_rate: the loop's nodes take their sample time from the stamps, /clock only drives ROS
time and the reference generators, which publish ahead).

lockstep (event-driven, deterministic): publish /clock t_k (when due), the states of sample
k and /joint_states; when every joint's command stamped t_k has arrived, integrate one sample
(zero-order hold) and go on with k+1. This is the order of experiment.run_in_process, so the
trajectory equals the in-process one. A command with another stamp is counted and ignored;
after `command_timeout` s without all commands the sample is re-published (a controller
answers a repeated stamp from its cache). After `duration` s of simulated time (0: never) it
waits for its reliable messages to be acknowledged and exits with status 0.

realtime: a steady-clock timer at 1/T. Each tick integrates the sample that just ended with
the newest command of each joint (zero-order hold): the one answering that sample if it came
in time (fresh), else the previous one (late or missing, counted); after `watchdog_periods`
periods without any command from a joint its torque is zero. Then it publishes the next
sample. "In time" is one period from when the state went out: after a delayed tick, while a
command is missing, the sample is integrated when the last command arrives or at that
deadline. Latency = wall time from publishing a state to receiving its command.

/plant_sim/step_timing (one message per integrated sample k, stamped t_k): names
`<joint>_latency_s`... (NaN when the command was late or missing), `late_or_missing` (the
number of joints whose command for k was late or missing), `wall_time_s` (since sample 0).
"""
from __future__ import annotations

import math
import time
from functools import partial
from typing import Any, Sequence

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from neural_block_control.loop import codec as wire
from neural_block_control.loop.stamps import period_ns, sample_index
from neural_block_control.nodes.common import (
    CLOCK_QOS,
    JOINT_STATES_QOS,
    RECORD_QOS,
    LoopNode,
    ParameterError,
    declare_from_schema,
    loop_qos,
    main_for,
)
from neural_block_control.params import factory

THROTTLE_S = 1.0
NAN = math.nan
STEP_TIMING_TOPIC = "/plant_sim/step_timing"
START_RETRY_S = 0.2
FLUSH_S = 0.5


def _who(info: Any, topic: str) -> str:
    """The node behind an endpoint, for the start-up log (its name comes a little later)."""
    name = info.node_name
    return f"the node publishing {topic}" if not name or name.startswith("_") else name


class PlantNode(LoopNode):
    """The arm (sim_plant.plant.ArmPlant) stepped by its joints' effort commands."""

    def __init__(self) -> None:
        super().__init__("plant_sim")
        # the robot-table keys to declare depend on the joints
        p = declare_from_schema(self, "plant_sim", extra=factory.plant_extra_keys,
                                validator=lambda values, node: factory.validate_plant(values, node))
        try:
            self.arm, self.plant = factory.plant(p, self.get_name())
        except ValueError as error:
            raise ParameterError(str(error)) from None
        self.p = p
        self.joints: list[str] = list(p["joints"])
        self.mode: str = p["mode"]
        self.thread_priority: int = p["thread_priority"]
        self.sample_time: float = p["sample_time"]
        self.t_ns = period_ns(self.sample_time)
        self.steps: int | None = int(round(p["duration"] / self.sample_time)) or None
        self.publish_velocity: bool = p["publish_velocity"]
        self.clock_decimation: int = p["clock_decimation"]
        self.drop_state_every: int = p["fault.drop_state_every"]
        n = len(self.joints)
        qos = loop_qos(self.mode, p["qos.reliability"], p["qos.depth"])

        self._clock_pub = self.create_publisher(Clock, "/clock", CLOCK_QOS)
        self._state_topics = [f"/{j}/state" for j in self.joints]
        self._command_topics = [f"/{j}/effort_command" for j in self.joints]
        self._reference_topics = [f"/{j}/reference" for j in self.joints]
        self._state_pubs = [self.create_publisher(JointState, t, qos) for t in self._state_topics]
        self._joint_states_pub = self.create_publisher(JointState, "/joint_states", JOINT_STATES_QOS)
        self._timing_pub = self.create_publisher(JointState, STEP_TIMING_TOPIC, RECORD_QOS)
        # messages travel as CDR bytes (loop/codec.py): a third of the
        # CPU per message
        self._command_subs = [self.create_subscription(JointState, t, partial(self._on_command, i), qos, raw=True)
                              for i, t in enumerate(self._command_topics)]

        self.k = 0
        self._applied = [0.0] * n          # torque applied over the previous sample
        self._effort = [0.0] * n           # lockstep: commands of sample k
        self._have = [False] * n
        self._missing = n
        self._latency = [NAN] * n
        self._newest: list[tuple[int, float] | None] = [None] * n  # realtime: (k, effort)
        self._t_publish = 0.0              # perf_counter when sample k was published
        self._t_start = 0.0
        self._running = False
        self._finished = False
        self.counts = {"steps": 0, "other_stamp_commands": 0, "other_joint_commands": 0,
                       "invalid_commands": 0, "republished": 0, "late_or_missing": 0,
                       "watchdog": 0, "overruns": 0, "deferred": 0, "dropped_states": 0}
        self._timing = wire.JointStateTemplate([f"{j}_latency_s" for j in self.joints]
                                               + ["late_or_missing", "wall_time_s"])
        self._last_wait_log = 0.0
        self._start_timer = self.create_timer(0.05, self._check_graph)
        self._timeout_timer = None
        self._tick_timer = None
        self._deadline_timer = None
        self.get_logger().info(
            f"{self.arm.joint_names} arm, T = {self.sample_time} s, {p['substeps']} substeps, "
            f"{p['dynamics']} dynamics, {self.mode}, "
            + (f"{self.steps} steps ({p['duration']} s)" if self.steps else "until stopped"))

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
            commanders = self.get_publishers_info_by_topic(self._command_topics[i])
            if not commanders or self._command_subs[i].get_publisher_count() < len(commanders):
                out.append(f"a matched publisher of {self._command_topics[i]} ({joint}'s controller)")
            for info in commanders:
                who = _who(info, self._command_topics[i])
                if not self._node_subscribes(info, [self._state_topics[i], "/joint_states"]):
                    out.append(f"{who} to subscribe to {self._state_topics[i]} or /joint_states")
                if not self._node_subscribes(info, [self._reference_topics[i]]):
                    out.append(f"{who} to subscribe to {self._reference_topics[i]}")
            generators = self.get_publishers_info_by_topic(self._reference_topics[i])
            if not generators:
                out.append(f"a publisher of {self._reference_topics[i]} ({joint}'s reference generator)")
            for info in generators:
                if not self._node_subscribes(info, ["/clock"]):
                    out.append(f"{_who(info, self._reference_topics[i])} to subscribe to /clock")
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
        self._t_start = time.perf_counter()
        if self.mode == "lockstep":
            timeout = self.p["command_timeout"]
            self._timeout_timer = self.create_timer(min(timeout / 4.0, START_RETRY_S / 2.0), self._check_timeout)
        else:
            steady = RosClock(clock_type=ClockType.STEADY_TIME)
            self._tick_timer = self.create_timer(self.sample_time, self._tick, clock=steady)
            self._t_tick = time.perf_counter()
        self._publish_sample()

    # ---------------------------------------------------------------------------- sample k
    def _publish_sample(self, republish: bool = False) -> None:
        """Each joint's state, /clock t_k and /joint_states (tools come last).

        /clock on every clock_decimation-th sample and whenever a sample is re-published (a
        generator that missed its tick learns of it). With clock_decimation 1 it goes first,
        as reference generators with publish_period 1 answer it in parallel with the
        controllers; otherwise after the states: nothing waits for it, and a publication to
        its ~6 readers would delay them."""
        ns = self.k * self.t_ns
        clock = republish or self.k % self.clock_decimation == 0
        if clock and self.clock_decimation == 1:
            self._clock_pub.publish(wire.encode_clock(ns))
        plant = self.plant
        q = plant.measured_position().tolist()
        dq = plant.dq.tolist()
        applied = self._applied
        if self.drop_state_every and self.k > 0 and self.k % self.drop_state_every == 0:
            self.counts["dropped_states"] += 1  # fault injection: lost on the way
        else:
            for i, joint in enumerate(self.joints):
                velocity = (dq[i],) if self.publish_velocity else ()
                self._state_pubs[i].publish(wire.encode_joint_state(ns, (joint,), (q[i],), velocity,
                                                                    (applied[i],)))
        self._t_publish = self._t_republish = time.perf_counter()
        if clock and self.clock_decimation > 1:
            self._clock_pub.publish(wire.encode_clock(ns))
        self._joint_states_pub.publish(wire.encode_joint_state(ns, self.joints, q, dq, applied))

    def _integrate(self, tau: Sequence[float]) -> None:
        for i, value in enumerate(tau):
            if not math.isfinite(value):  # never from our controllers (the core refuses)
                self.counts["invalid_commands"] += 1
                self.get_logger().error(f"non-finite command {value!r} for {self.joints[i]}: "
                                        "applying zero", throttle_duration_sec=THROTTLE_S)
        self.count_sample()
        safe = [v if math.isfinite(v) else 0.0 for v in tau]
        self._applied = self.plant.step(safe).tolist()
        self.counts["steps"] += 1

    def _publish_timing(self, k: int, latency: list[float], late: int) -> None:
        values = [*latency, float(late), time.perf_counter() - self._t_start]
        self._timing_pub.publish(self._timing.encode(k * self.t_ns, values))

    # ---------------------------------------------------------------------------- commands
    def _on_command(self, i: int, data: bytes) -> None:
        now = time.perf_counter()
        ns, names, _, _, efforts = wire.decode_joint_state(data)
        if names and names[0] != self.joints[i]:
            self.counts["other_joint_commands"] += 1
            self.get_logger().warn(f"ignoring a command for {names[0]!r} on {self._command_topics[i]}",
                                   throttle_duration_sec=THROTTLE_S)
            return
        if not efforts:
            self.counts["invalid_commands"] += 1
            return
        effort = efforts[0]
        if not self._running:
            return
        if self.mode == "realtime":
            k = sample_index(ns, self.t_ns)
            newest = self._newest[i]
            if newest is None or k > newest[0]:
                self._newest[i] = (k, effort)
                if k == self.k and ns == k * self.t_ns:
                    self._latency[i] = now - self._t_publish
                    if self._deadline_timer is not None and self._all_fresh():
                        self._step_realtime()
            return
        if ns != self.k * self.t_ns:
            self.counts["other_stamp_commands"] += 1
            return
        if self._have[i]:
            return  # a second answer to a re-published sample
        self._have[i] = True
        self._effort[i] = effort
        self._latency[i] = now - self._t_publish
        self._missing -= 1
        if self._missing == 0:
            self._advance_lockstep()

    def _advance_lockstep(self) -> None:
        """Every command of sample k is in: integrate, publish k+1 (latency-critical) first."""
        k, latency, n = self.k, self._latency, len(self.joints)
        self._integrate(self._effort)
        self.k = k + 1
        self._have, self._missing, self._latency = [False] * n, n, [NAN] * n
        if self.steps is not None and self.k >= self.steps:
            self._publish_timing(k, latency, 0)
            self._finish()
            return
        self._publish_sample()
        self._publish_timing(k, latency, 0)

    def _check_timeout(self) -> None:
        """Re-publish sample k when its commands do not come within command_timeout (sample
        0: within START_RETRY_S, as a subscriber matched just before the start may not have
        matched this node's publisher yet; re-publishing is idempotent: same stamp)."""
        if self._finished or self._missing == 0:
            return
        now = time.perf_counter()
        timeout = min(START_RETRY_S, self.p["command_timeout"]) if self.k == 0 else self.p["command_timeout"]
        if now - self._t_republish < timeout:
            return
        waiting = [j for j, have in zip(self.joints, self._have) if not have]
        self.counts["republished"] += 1
        if self.k == 0:
            self.get_logger().info(f"no command from {', '.join(waiting)} for sample 0 yet: re-publishing it")
            t_publish = self._t_publish
            self._publish_sample(republish=True)
            self._t_publish = t_publish
            return
        self.get_logger().warn(
            f"no command from {', '.join(waiting)} for sample {self.k} within "
            f"{self.p['command_timeout']} s: re-publishing it ({self.counts['republished']} times so far)",
            throttle_duration_sec=THROTTLE_S)
        t_publish = self._t_publish
        self._publish_sample(republish=True)
        self._t_publish = t_publish  # latency counts from the first publication

    # ---------------------------------------------------------------------------- realtime
    def _tick(self) -> None:
        """Integrate the sample that just ended with each joint's newest command, publish
        the next one. A state that went out late (a delayed tick) still gets its full
        period: while a command of it is missing, the sample is integrated when the last
        command arrives or one period after the state was published, whichever is first."""
        now = time.perf_counter()
        if now - self._t_tick > 1.5 * self.sample_time:
            self.counts["overruns"] += 1
        self._t_tick = now
        left = self._t_publish + self.sample_time - now
        if self._deadline_timer is None and left > 0.0 and not self._all_fresh():
            self.counts["deferred"] += 1
            steady = RosClock(clock_type=ClockType.STEADY_TIME)
            self._deadline_timer = self.create_timer(left, self._deadline, clock=steady)
            return
        self._step_realtime()

    def _all_fresh(self) -> bool:
        """Every joint's newest command answers the current sample."""
        return all(newest is not None and newest[0] == self.k for newest in self._newest)

    def _deadline(self) -> None:
        """The deferred sample's period is over: integrate it with what has come."""
        if self._deadline_timer is not None:  # not already integrated on its last command
            self._step_realtime()

    def _step_realtime(self) -> None:
        if self._deadline_timer is not None:  # every command came before the deadline
            self.destroy_timer(self._deadline_timer)
            self._deadline_timer = None
        k, latency, n = self.k, self._latency, len(self.joints)
        watchdog = self.p["watchdog_periods"]
        tau, late = [], 0
        for i, newest in enumerate(self._newest):
            last_k, effort = newest if newest is not None else (-1, 0.0)
            if last_k == k:
                tau.append(effort)  # fresh: the answer to sample k
                continue
            late += 1
            latency[i] = NAN
            if k - last_k <= watchdog:
                tau.append(effort)  # zero-order hold of the newest command (0 before the first)
            else:
                tau.append(0.0)
                self.counts["watchdog"] += 1
                self.get_logger().warn(f"watchdog: no command from {self.joints[i]} for {watchdog} "
                                       "periods: zero torque", throttle_duration_sec=THROTTLE_S)
        self.counts["late_or_missing"] += late
        self._integrate(tau)
        self.k = k + 1
        self._latency = [NAN] * n
        if self.steps is not None and self.k >= self.steps:
            self._publish_timing(k, latency, late)
            self._finish()
            return
        self._publish_sample()
        self._publish_timing(k, latency, late)

    # ---------------------------------------------------------------------------- end
    def _finish(self) -> None:
        """The run is over: let reliable readers acknowledge, then end spin() with status 0."""
        self._finished = True
        self._running = False
        for timer in (self._timeout_timer, self._tick_timer, self._deadline_timer):
            if timer is not None:
                timer.cancel()
        wall = time.perf_counter() - self._t_start
        # the record of the run (/joint_states is volatile): the samples are on their way, the
        # acknowledgement of the last ones may wait for the next heartbeat, so this is bounded
        if not self._timing_pub.wait_for_all_acked(Duration(seconds=FLUSH_S)):
            self.get_logger().info(f"{self._timing_pub.topic_name}: not every reader acknowledged "
                                   f"within {FLUSH_S} s")
        sim = self.k * self.sample_time
        self.get_logger().info(f"done: {self.k} steps, {sim:.3f} s simulated in {wall:.3f} s "
                               f"({sim / max(wall, 1e-9):.2f}x real time)")
        self.stop(0)

    def on_shutdown(self) -> None:
        counts = ", ".join(f"{k} {v}" for k, v in self.counts.items())
        self.get_logger().info(f"plant: {counts}")


def main(args: Any = None) -> int:
    return main_for(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
