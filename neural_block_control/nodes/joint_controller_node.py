"""`joint_controller`: one joint's decentralized controller (neural block control or PID).

    joint_controller --ros-args -r __node:=shoulder_controller --params-file config/...yaml

A thin adapter between topics and core.controllers (docs/ros_interface.md):

- subscribes only to its own joint: `/<joint>/state` (sensor_msgs/JointState) and
  `/<joint>/reference` (trajectory_msgs/JointTrajectory, a preview window); with
  use_sim_time it also has rclpy's /clock subscription, and /parameter_events as every node;
- publishes `/<joint>/effort_command` (JointState, effort, stamped with the state it
  answers) and `/<joint>/controller_signals` (JointState as a named vector: names =
  controller.signal_names, position = JointCommand.signals);
- pairs the state of sample k with the newest reference window covering k, k+1, k+2. In
  lockstep a state waits (is buffered) until such a window arrives. In realtime it waits at
  most until the next state: a state still unpaired then is refused (zero effort in its
  controller_signals, counted, logged at most once a second; its command is not sent, being
  past its deadline, so the plant holds the newest command it has);
- answers a repeated state stamp (the lockstep plant re-publishing after command_timeout)
  with the command already computed: the identifier never trains twice on one sample;
- the core refuses non-finite input (zero effort, counted); states that name another joint
  are counted, warned about and not answered.

The controller is reset from the first state it receives (the identifier's initial state is
the plant's, as in the in-process run).
"""
from __future__ import annotations

from collections import deque
from typing import Any, Sequence

from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from neural_block_control.loop import codec as wire
from neural_block_control.loop.stamps import period_ns, sample_index
from neural_block_control.nodes.common import (
    RECORD_QOS,
    REFERENCE_QOS,
    LoopNode,
    ParameterError,
    declare_from_schema,
    first,
    loop_qos,
    main_for,
)
from neural_block_control.params import factory

THROTTLE_S = 1.0
#: reference windows kept for pairing (newest last)
WINDOWS = 8


def covering(windows: Sequence[tuple[int, Sequence[float]]], k: int, n: int = 3) -> list[float] | None:
    """Positions x_d(k) .. x_d(k+n-1) from the newest window (k0, positions) covering them."""
    for k0, positions in reversed(windows):
        i = k - k0
        if 0 <= i and i + n <= len(positions):
            return list(positions[i:i + n])
    return None


class JointControllerNode(LoopNode):
    """One joint's controller between its state/reference topics and its command topic."""

    def __init__(self) -> None:
        super().__init__("joint_controller")
        p = declare_from_schema(self, "joint_controller")
        try:
            self.controller = factory.joint_controller(p, self.get_name())
        except ValueError as error:
            raise ParameterError(str(error)) from None
        self.joint: str = p["joint"]
        self.mode: str = p["mode"]
        self.thread_priority: int = p["thread_priority"]
        self.t_ns = period_ns(p["sample_time"])
        self.names = list(self.controller.signal_names)
        joint = self.joint
        state_topic = p["state_topic"] or f"/{joint}/state"
        reference_topic = p["reference_topic"] or f"/{joint}/reference"
        command_topic = p["command_topic"] or f"/{joint}/effort_command"
        signals_topic = p["signals_topic"] or f"/{joint}/controller_signals"
        qos = loop_qos(self.mode, p["qos.reliability"], p["qos.depth"])

        self._windows: deque[tuple[int, tuple[float, ...]]] = deque(maxlen=WINDOWS)
        self._pending: tuple[int, int, float, float, float] | None = None  # k, stamp_ns, q, dq, applied
        self._answered_ns: int | None = None
        self._answered_k = -1
        self._started = False
        self.counts = {"answered": 0, "repeated_states": 0, "stale_states": 0, "other_joint": 0,
                       "no_reference": 0, "refused_input": 0, "other_joint_references": 0}
        # subscriptions first: the plant starts when it sees the command publisher, by then
        # the state subscription is announced too
        # messages travel as CDR bytes (loop/codec.py): a third of the CPU per message
        self.create_subscription(JointState, state_topic, self._on_state, qos, raw=True)
        self.create_subscription(JointTrajectory, reference_topic, self._on_reference, REFERENCE_QOS, raw=True)
        self._command_pub = self.create_publisher(JointState, command_topic, qos)
        self._signals_pub = self.create_publisher(JointState, signals_topic, RECORD_QOS)
        self._command = b""
        self._signals = wire.JointStateTemplate(self.names)
        self.get_logger().info(
            f"{self.controller.kind} controller of joint {joint!r}, T = {p['sample_time']} s, "
            f"{self.mode}; {state_topic} + {reference_topic} -> {command_topic}, {signals_topic}")

    # ---------------------------------------------------------------------------- inputs
    def _on_reference(self, data: bytes) -> None:
        window = wire.decode_trajectory(data)
        ns, joints = window.stamp_ns, list(window.joint_names)
        if joints != [self.joint]:
            self.counts["other_joint_references"] += 1
            self.get_logger().warn(f"ignoring a reference for {joints}, not [{self.joint!r}]",
                                   throttle_duration_sec=THROTTLE_S)
            return
        k0 = sample_index(ns, self.t_ns)
        self._windows.append((k0, window.positions))
        if self._pending is not None:
            self._try_answer(newest_k0=k0)

    def _on_state(self, data: bytes) -> None:
        ns, names, position, velocity, effort = wire.decode_joint_state(data)
        if names and names[0] != self.joint:
            self.counts["other_joint"] += 1
            self.get_logger().warn(f"ignoring a state of joint {names[0]!r} on {self.joint!r}'s topic "
                                   f"({self.counts['other_joint']} so far)", throttle_duration_sec=THROTTLE_S)
            return
        if ns == self._answered_ns:  # the plant re-published: answer again, do not retrain
            self.counts["repeated_states"] += 1
            self._command_pub.publish(self._command)
            return
        pending = self._pending
        if pending is not None and pending[1] == ns:
            return  # still waiting for its reference window
        k = sample_index(ns, self.t_ns)
        if k <= self._answered_k and self._started:
            self.counts["stale_states"] += 1
            return
        if pending is not None:  # a newer state came before the window of the pending one
            self._refuse_pending("no reference window arrived before the next state")
        # effort: the torque applied over the previous sample (fed to the identifier)
        self._pending = (k, ns, first(position), first(velocity), first(effort))
        self._try_answer()

    # ---------------------------------------------------------------------------- pairing
    def _try_answer(self, newest_k0: int | None = None) -> None:
        k, ns, q, dq, applied = self._pending  # type: ignore[misc]
        preview = covering(self._windows, k)
        if preview is None:
            if newest_k0 is not None and newest_k0 > k:  # windows moved past this sample
                self._refuse_pending(f"the reference windows start after it (k0 = {newest_k0})")
            return
        self._pending = None
        self._answer(k, ns, q, dq, preview, applied)

    def _refuse_pending(self, why: str) -> None:
        """Refuse the buffered sample: zero effort, counted, in controller_signals. Its
        command is not sent: a newer sample exists, so its deadline has passed, and the plant
        holds the newest command it has (its policy for a late command)."""
        k, ns, q, dq, applied = self._pending  # type: ignore[misc]
        self._pending = None
        self.counts["no_reference"] += 1
        self.get_logger().warn(f"refused sample {k} (zero effort): {why}; "
                               f"{self.counts['no_reference']} refused so far",
                               throttle_duration_sec=THROTTLE_S)
        self._answer(k, ns, q, dq, (), applied, send=False)

    def _answer(self, k: int, ns: int, q: float, dq: float, preview: Sequence[float],
                applied: float, send: bool = True) -> None:
        self.count_sample()
        controller = self.controller
        if not self._started:
            controller.reset(q, dq)
            self._started = True
        refused_before = controller.refused
        gaps = controller.gaps
        command = controller.step(q, dq, preview, applied, k)
        if controller.gaps > gaps:
            self.get_logger().warn(f"sample {k}: samples since the last one were lost; stepping across "
                                   f"the gap ({controller.gaps} gaps so far)", throttle_duration_sec=THROTTLE_S)
        self._command = wire.encode_joint_state(ns, (self.joint,), (), (), (command.effort,))
        if send:
            self._command_pub.publish(self._command)  # the latency-critical message first
        self._answered_ns, self._answered_k = ns, k
        self.counts["answered"] += 1
        if controller.refused > refused_before and len(preview) >= 3:
            self.counts["refused_input"] += 1
            self.get_logger().warn(f"refused sample {k} (zero effort): non-finite input q={q!r}, "
                                   f"dq={dq!r}; {self.counts['refused_input']} so far",
                                   throttle_duration_sec=THROTTLE_S)
        self._signals_pub.publish(self._signals.encode(ns, command.signals))

    def on_shutdown(self) -> None:
        counts = ", ".join(f"{k} {v}" for k, v in self.counts.items())
        self.get_logger().info(f"{self.joint}: {counts}; refused by the law {self.controller.refused}; "
                               f"gaps stepped across {self.controller.gaps}")


def main(args: Any = None) -> int:
    return main_for(JointControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
