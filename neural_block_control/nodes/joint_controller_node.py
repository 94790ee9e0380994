"""`joint_controller`: one joint's decentralized controller (neural block control or PID).

    joint_controller --ros-args -r __node:=shoulder_controller --params-file config/...yaml

A thin adapter between topics and core.controllers (docs/ros_interface.md):

- subscribes only to its own joint: `/<joint>/state` (sensor_msgs/JointState) and
  `/<joint>/reference` (trajectory_msgs/JointTrajectory, a preview window); with
  use_sim_time it also has rclpy's /clock subscription, and /parameter_events as every node;
- follows the bridge's safety state (`arm_state_topic`, std_msgs/String, latched): while the
  arm does not take commands (disarmed, damping, stopped) every sample is refused (zero
  effort, nothing trained) and, in realtime, no command is sent (the bridge would refuse it;
  lockstep's plant waits for an answer to every sample, so there the zero is sent); armed
  again, the law restarts from the joint's state and joins its reference through the blend
  (docs/hardware_bridge.md, "Re-arming");
- publishes `/<joint>/effort_command` (JointState, effort, stamped with the state it
  answers) and `/<joint>/controller_signals` (JointState as a named vector: names =
  controller.signal_names, position = JointCommand.signals);
- decodes with loop/codec.py: bytes that are not a message (truncated, malformed, another
  encapsulation) are counted and warned about (at most once a second), never answered;
- pairs states and windows with loop/pairing.py (which sample meets which preview, repeated
  and stale stamps, stamp discontinuities) and steps the controller as it says; a refused
  sample gets zero effort in its controller_signals and no command (see Pairing);
- a state must name this joint (an empty name is no joint's); one that does not is counted,
  warned about and not answered;
- with velocity_source measured, a first state without velocity is an error: the node says
  how to configure it and exits 2 (an encoder-only robot needs velocity_source difference);
- the controller refuses non-finite or implausible input (zero effort, counted; the guards of
  docs/robustness.md, with the joint's limits from the parameters or urdf_file): the node
  logs a refused stretch once, with what was wrong, and its end; divergence resets and the
  latch too. In realtime a refused sample sends no command: the bridge holds the torque it
  applies, and its watchdog latches damping after watchdog_periods of them (lockstep's
  plant waits for every answer: there the zero is sent).

The controller is reset from the first state it receives (the identifier's initial state is
the plant's, as in the in-process run), and again when the stamps restart (Pairing).
"""
from __future__ import annotations

import math
from typing import Any, Sequence

from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from neural_block_control.loop import codec
from neural_block_control.loop.pairing import Answer, Event, Pairing, Refuse, Repeat, Sample, max_gap
from neural_block_control.loop.safety import follow_arm
from neural_block_control.loop.stamps import period_ns
from neural_block_control.nodes.common import (
    EXIT_BAD_PARAMETER,
    RECORD_QOS,
    REFERENCE_QOS,
    LoopNode,
    ParameterError,
    declare_from_schema,
    follow_safety_state,
    log_pairing_event,
    loop_qos,
    main_for,
    warn_malformed,
)
from neural_block_control.params import factory

NAN = math.nan


def _at(values: Sequence[float], i: int) -> float:
    return values[i] if i < len(values) else NAN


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
        t_ns = period_ns(p["sample_time"])
        self.pairing = Pairing(t_ns, self.mode, cover=3, max_gap=max_gap(t_ns),
                               prefer=self.controller.preview_points)
        joint = self.joint
        self.state_topic = p["state_topic"] or f"/{joint}/state"
        reference_topic = p["reference_topic"] or f"/{joint}/reference"
        command_topic = p["command_topic"] or f"/{joint}/effort_command"
        signals_topic = p["signals_topic"] or f"/{joint}/controller_signals"
        qos = loop_qos(self.mode, p["qos.reliability"], p["qos.depth"])
        self.counts = {"other_joint": 0, "other_joint_references": 0, "refused_input": 0, "latched": 0,
                       "suspended": 0}
        self._decode_state = codec.JointStateDecoder()
        self._checked_velocity = False
        # subscriptions first: the plant starts when it sees the command publisher, by then
        # the state subscription is announced too
        # messages travel as CDR bytes (loop/codec.py): a third of the CPU per message
        self.create_subscription(JointState, self.state_topic, self._on_state, qos, raw=True)
        self.create_subscription(JointTrajectory, reference_topic, self._on_reference, REFERENCE_QOS, raw=True)
        self._command_pub = self.create_publisher(JointState, command_topic, qos)
        follow_safety_state(self, p["arm_state_topic"], self._on_arm_state)
        self._signals_pub = self.create_publisher(JointState, signals_topic, RECORD_QOS)
        self._command = b""
        self._signals = codec.JointStateTemplate(self.controller.signal_names)
        self._refusing: tuple[int, str] | None = None  # first sample and kind of a refused stretch
        limits = self.controller.guards.inputs.limits  # type: ignore[union-attr]
        self.get_logger().info(
            f"{self.controller.kind} controller of joint {joint!r}, T = {p['sample_time']} s, "
            f"{self.mode}; {self.state_topic} + {reference_topic} -> {command_topic}, {signals_topic}; "
            f"limits [{limits.lower:g}, {limits.upper:g}] rad, {limits.velocity:g} rad/s")

    # ---------------------------------------------------------------------------- inputs
    def _on_reference(self, data: bytes) -> None:
        try:
            window = codec.decode_trajectory(data)
        except codec.CodecError as error:
            warn_malformed(self, "reference", error)
            return
        if window.joint_names != (self.joint,):
            self.counts["other_joint_references"] += 1
            if self.log_due("other joint's reference"):
                self.get_logger().warn(f"ignoring a reference for {list(window.joint_names)}, not [{self.joint!r}] "
                                       f"({self.counts['other_joint_references']} so far)")
            return
        self._handle(self.pairing.reference(0, window.stamp_ns, window.positions, window.time_from_start_ns))

    def _on_arm_state(self, state: str) -> None:
        """The bridge's safety state: suspend while the arm does not take commands, restart
        the law from the joint's state when it does again (loop/safety.follow_arm)."""
        c = self.controller
        if not follow_arm(c, state):
            return
        if c.suspended:
            self.get_logger().warn(f"the arm is {state}: suspended (every sample refused, nothing trained) "
                                   "until it is armed again")
        else:
            self.get_logger().info(f"the arm is {state}: the law restarts from the joint's state, joining "
                                   f"its reference over {c.guards.resume_blend_time:g} s or more")

    def _on_state(self, data: bytes) -> None:
        try:
            js = self._decode_state(data)
        except codec.CodecError as error:
            warn_malformed(self, "state", error)
            return
        names = js.name
        i = 0 if names == (self.joint,) else names.index(self.joint) if self.joint in names else -1
        if i < 0:  # another joint's state, or no name at all
            self.counts["other_joint"] += 1
            if self.log_due("other joint's state"):
                self.get_logger().warn(f"ignoring a state of {list(names)} on {self.joint!r}'s topic "
                                       f"({self.counts['other_joint']} so far)")
            return
        if not self._checked_velocity and not self._velocity_usable(js.velocity, i):
            return
        # effort: the torque applied over the previous sample (fed to the identifier)
        state = (_at(js.position, i), _at(js.velocity, i), _at(js.effort, i))
        self._handle(self.pairing.state(js.stamp_ns, state))

    def _velocity_usable(self, velocity: Sequence[float], i: int) -> bool:
        """At the first state: a controller on measured velocity needs a state that has one."""
        if self.controller.uses_measured_velocity and len(velocity) <= i:
            self.get_logger().error(
                f"velocity_source is 'measured' but the first state on {self.state_topic} has no "
                f"velocity (an encoder-only robot, or plant_sim with publish_velocity false): set "
                f"velocity_source: difference for {self.get_name()}; stopping")
            self.stop(EXIT_BAD_PARAMETER)
            return False
        self._checked_velocity = True
        return True

    # ---------------------------------------------------------------------------- pairing
    def _handle(self, events: list[Event]) -> None:
        for event in events:
            kind = type(event)
            if kind is Answer:
                self._answer(event.sample, event.preview[0], event.reset)  # type: ignore[union-attr]
            elif kind is Repeat:  # the plant re-published: answer again, do not retrain
                self._command_pub.publish(self._command)
            else:
                log_pairing_event(self, event, self.pairing.counts)
                if kind is Refuse:
                    self._answer(event.sample, (), event.reset, send=False)  # type: ignore[union-attr]

    def _answer(self, sample: Sample, preview: Sequence[float], reset: bool, send: bool = True) -> None:
        """Step the controller; with an empty preview it refuses (zero effort, counted). The
        command of a refused sample is not sent: its deadline has passed (a newer sample
        exists), and the plant holds the newest command it has."""
        self.count_sample()
        controller = self.controller
        k, ns = sample.k, sample.stamp_ns
        q, dq, applied = sample.state
        if reset:
            controller.reset(q, dq)
        gaps, resets = controller.gaps, controller.divergence_resets
        command = controller.step(q, dq, preview, applied, k)
        if controller.gaps > gaps and self.log_due("gap"):
            self.get_logger().warn(f"sample {k}: samples since the last one were lost; stepping across "
                                   f"the gap ({controller.gaps} gaps so far)")
        answered = send  # False: the pairing refused the sample (and logged why)
        if command.refused and send and not (controller.latched or controller.suspended):
            self.counts["refused_input"] += 1
        if self.mode == "realtime" and (controller.latched or controller.suspended):
            # latched, no command: the plant's watchdog latches damping (docs/hardware_bridge.md),
            # the damped state a controller cannot command itself. Suspended, none either: the
            # bridge takes no commands now, and would refuse and count each. (Lockstep's plant
            # waits for an answer to every sample: there the zero is sent.)
            self.counts["latched" if controller.latched else "suspended"] += 1
            send = False
        elif self.mode == "realtime" and command.refused:
            # refused input, no command either: the bridge holds the torque it applies, and
            # after watchdog_periods of refusals its watchdog latches damping. A controller
            # that cannot see its joint hands the arm to the plant's damped state; its zero
            # would be taken as a valid command, and on a vertical arm the joint falls under it
            send = False
        if send:
            self._command = codec.encode_joint_state(ns, (self.joint,), (), (), (command.effort,))
            self._command_pub.publish(self._command)  # the latency-critical message first
        self._log_guards(k, command.refused, answered, resets)
        self._signals_pub.publish(self._signals.encode(ns, command.signals))

    def _log_guards(self, k: int, refused: bool, answered: bool, resets: int) -> None:
        """The guards' events (docs/robustness.md): a refused stretch logged once, at its first
        sample, with what was wrong (and again if that changes; each kind at most once a
        second); its end; a divergence reset; the latch, as an error. (A sample refused for
        want of a window is logged by the pairing.)"""
        c = self.controller
        log = self.get_logger()
        if refused:
            kind = c.last_refusal_kind
            if answered and (self._refusing is None or self._refusing[1] != kind):
                self._refusing = (k, kind)
                if self.log_due(("refused", kind)):
                    if c.latched:
                        log.error(f"sample {k}: {c.latched}; " + (
                            "no more commands: the plant's watchdog takes the joint to its damped state"
                            if self.mode == "realtime" else "zero effort from now on"))
                    else:
                        what = "no command: the bridge holds its torque" if self.mode == "realtime" else "zero effort"
                        log.warn(f"refused sample {k} ({what}): {c.last_refusal}; {c.refused} refused so far")
        elif self._refusing is not None:
            log.info(f"sample {k} accepted after {k - self._refusing[0]} refused; the torque ramps back")
            self._refusing = None
        if c.divergence_resets > resets and self.log_due("divergence"):
            log.warn(f"sample {k}: divergence ({c.last_divergence}): the identifier restarts from its "
                     f"initial weights ({c.divergence_resets} resets so far)")

    def on_shutdown(self) -> None:
        everything = {**self.pairing.counts, **self.counts, "malformed": self.malformed}
        counts = ", ".join(f"{k} {v}" for k, v in everything.items())
        c = self.controller
        self.get_logger().info(f"{self.joint}: {counts}; refused by the controller {c.refused} {c.refusals}; "
                               f"divergence resets {c.divergence_resets} {c.divergences}"
                               + (f"; {c.latched}" if c.latched else "") + f"; gaps stepped across {c.gaps}"
                               + (f"; applied efforts beyond tau_max ignored {c.applied_ignored}"
                                  if c.applied_ignored else ""))


def main(args: Any = None) -> int:
    return main_for(JointControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
