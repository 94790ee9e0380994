"""`computed_torque_controller`: the centralized model-based baseline (not decentralized).

    computed_torque_controller --ros-args --params-file config/controllers/computed_torque.yaml

Subscribes to /joint_states (all joints), each joint's `/<joint>/reference` and the bridge's
safety state (`arm_state_topic`: suspended while the arm takes no commands, joining the
reference from the arm when armed again, core/computed_torque.py); publishes
each joint's `/<joint>/effort_command` and `/<joint>/controller_signals` with the common
signals (reference, position, tracking_error, effort, saturated, refused). Its nominal model
comes from the URDF (`urdf_file`, `gravity`), as on a robot where the controller knows the
robot description but not the simulator's parameter table (or a payload it carries).

A thin adapter as the joint controllers are: loop/codec.py decodes (a malformed message is
counted and warned about), loop/pairing.py pairs /joint_states of sample k with, for every
joint, the newest reference window that covers k (its position, velocity and acceleration
at k; one stream a joint, cover 1), with the same rules for waiting, refusing, repeated and
stale stamps and stamp discontinuities. /joint_states that lack one of the joints are
counted and not answered; with velocity_source measured, a first /joint_states without
velocities stops the node with exit status 2 and says what to set.
"""
from __future__ import annotations

import math
from typing import Any

from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from neural_block_control.core.controllers import COMMON_SIGNALS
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


class ComputedTorqueNode(LoopNode):
    """tau = RNEA(q, dq, ddq_d + Kd (dq_d - dq) + Kp (q_d - q)) + friction, for all joints."""

    def __init__(self) -> None:
        super().__init__("computed_torque_controller")
        p = declare_from_schema(self, "computed_torque_controller")
        self.joints: list[str] = list(p["joints"])
        try:
            nominal = factory.nominal_arm_from_urdf(p["urdf_file"], p["gravity"], self.joints)
            self.controller = factory.computed_torque(p, nominal)
        except ValueError as error:
            text = str(error)
            raise ParameterError(text if text.startswith(self.get_name()) else f"{self.get_name()}: {text}") from None
        self.mode: str = p["mode"]
        self.thread_priority: int = p["thread_priority"]
        self.measured_velocity = p["velocity_source"] == "measured"
        t_ns = period_ns(p["sample_time"])
        n = len(self.joints)
        self.pairing = Pairing(t_ns, self.mode, streams=n, cover=1, max_gap=max_gap(t_ns))
        qos = loop_qos(self.mode, p["qos.reliability"], p["qos.depth"])
        self.counts = {"incomplete_states": 0, "other_joint_references": 0, "refused_input": 0}
        self._decode_states = codec.JointStateDecoder()
        self._checked_velocity = False
        self.create_subscription(JointState, "/joint_states", self._on_joint_states, qos, raw=True)
        for i, joint in enumerate(self.joints):
            self.create_subscription(JointTrajectory, f"/{joint}/reference",
                                     lambda data, i=i: self._on_reference(i, data), REFERENCE_QOS, raw=True)
        self._command_pubs = [self.create_publisher(JointState, f"/{j}/effort_command", qos)
                              for j in self.joints]
        self._signal_pubs = [self.create_publisher(JointState, f"/{j}/controller_signals", RECORD_QOS)
                             for j in self.joints]
        self._commands: list[bytes] = [b""] * n
        self._signals = codec.JointStateTemplate(COMMON_SIGNALS)
        follow_safety_state(self, p["arm_state_topic"], self._on_arm_state)
        self.get_logger().info(f"computed torque on {self.joints} from {p['urdf_file']}, {self.mode}")

    def _on_arm_state(self, state: str) -> None:
        """The bridge's safety state: suspended while the arm takes no commands, joining the
        reference from the arm when it does again (loop/safety.follow_arm)."""
        if follow_arm(self.controller, state):
            self.get_logger().info(f"the arm is {state}: " + (
                "suspended (zero torque) until it is armed again" if self.controller.suspended
                else "joining the reference from where the arm is"))

    def _on_reference(self, i: int, data: bytes) -> None:
        try:
            window = codec.decode_trajectory(data)
        except codec.CodecError as error:
            warn_malformed(self, f"/{self.joints[i]}/reference", error)
            return
        if window.joint_names != (self.joints[i],):
            self.counts["other_joint_references"] += 1
            if self.log_due("other joint's reference"):
                self.get_logger().warn(f"ignoring a reference for {list(window.joint_names)} on "
                                       f"/{self.joints[i]}/reference ({self.counts['other_joint_references']} so far)")
            return
        points = tuple(zip(window.positions, window.velocities, window.accelerations))
        self._handle(self.pairing.reference(i, window.stamp_ns, points, window.time_from_start_ns))

    def _on_joint_states(self, data: bytes) -> None:
        try:
            js = self._decode_states(data)
        except codec.CodecError as error:
            warn_malformed(self, "/joint_states", error)
            return
        names = js.name
        if not all(j in names for j in self.joints):
            self.counts["incomplete_states"] += 1
            if self.log_due("incomplete state"):
                self.get_logger().warn(f"/joint_states {list(names)} lacks one of {self.joints} "
                                       f"({self.counts['incomplete_states']} so far)")
            return
        index = [names.index(j) for j in self.joints]
        if not self._checked_velocity:
            if self.measured_velocity and len(js.velocity) <= max(index):
                self.get_logger().error(
                    "velocity_source is 'measured' but the first /joint_states has no velocities: "
                    f"set velocity_source: difference for {self.get_name()}; stopping")
                self.stop(EXIT_BAD_PARAMETER)
                return
            self._checked_velocity = True
        position, velocity = js.position, js.velocity
        q = [position[j] if j < len(position) else NAN for j in index]
        dq = [velocity[j] if j < len(velocity) else NAN for j in index]
        self._handle(self.pairing.state(js.stamp_ns, (q, dq)))

    def _handle(self, events: list[Event]) -> None:
        for event in events:
            kind = type(event)
            if kind is Answer:
                self._answer(event.sample, [p[0] for p in event.preview], event.reset)  # type: ignore[union-attr]
            elif kind is Repeat:
                for pub, command in zip(self._command_pubs, self._commands):
                    pub.publish(command)
            else:
                log_pairing_event(self, event, self.pairing.counts)
                if kind is Refuse:
                    self._answer(event.sample, None, event.reset)  # type: ignore[union-attr]

    def _answer(self, sample: Sample, samples: list[tuple[float, float, float]] | None, reset: bool) -> None:
        """Step on the sample; `samples` None: refused (zero effort in the signals, no
        command: past its deadline, see joint_controller)."""
        self.count_sample()
        ct = self.controller
        q, dq = sample.state
        if reset:
            ct.reset(q)
        n = len(self.joints)
        if samples is None:
            tau, saturated, refused = [0.0] * n, [False] * n, True
            reference = [NAN] * n
        else:
            before = ct.refused
            tau_array, saturated_array = ct.step(q, dq, samples, sample.k)
            tau, saturated = tau_array.tolist(), saturated_array.tolist()
            bad_input = ct.refused > before
            refused = bad_input or bool(ct.suspended)   # suspended: zero torque, said once on the change
            if bad_input:
                self.counts["refused_input"] += 1
                if self.log_due("refused input"):
                    what = "no command" if self.mode == "realtime" else "zero effort"
                    self.get_logger().warn(f"sample {sample.k}: the controller refused its input, {ct.last_refusal} "
                                           f"({what}; {self.counts['refused_input']} so far)")
            reference = [s[0] for s in samples]
        ns = sample.stamp_ns
        # in realtime, suspended or refused: no command, as joint_controller (the bridge takes
        # none now; or it holds its torque, and its watchdog damps a stretch of refusals)
        if samples is not None and not ((ct.suspended or refused) and self.mode == "realtime"):
            for i, (pub, joint) in enumerate(zip(self._command_pubs, self.joints)):
                self._commands[i] = codec.encode_joint_state(ns, (joint,), (), (), (float(tau[i]),))
                pub.publish(self._commands[i])
        for i, pub in enumerate(self._signal_pubs):
            pub.publish(self._signals.encode(ns, (reference[i], q[i], reference[i] - q[i], float(tau[i]),
                                                  float(bool(saturated[i])), float(refused))))

    def on_shutdown(self) -> None:
        everything = {**self.pairing.counts, **self.counts, "malformed": self.malformed}
        self.get_logger().info(", ".join(f"{k} {v}" for k, v in everything.items()))


def main(args: Any = None) -> int:
    return main_for(ComputedTorqueNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
