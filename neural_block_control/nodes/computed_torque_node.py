"""`computed_torque_controller`: the centralized model-based baseline (not decentralized).

    computed_torque_controller --ros-args --params-file config/controllers/computed_torque.yaml

Subscribes to /joint_states (all joints) and each joint's `/<joint>/reference`; publishes
each joint's `/<joint>/effort_command` and `/<joint>/controller_signals` with the common
signals (reference, position, tracking_error, effort, saturated, refused). Its nominal model
comes from the URDF (`urdf_file`, `gravity`), as on a robot where the controller knows the
robot description but not the simulator's parameter table (or a payload it carries).

Pairing as in the joint controllers: /joint_states of sample k with, for every joint, the
newest reference window that covers k (its position, velocity and acceleration at k). In
lockstep the sample waits for them; in realtime a sample still unpaired when the next one
arrives is refused (zero effort, counted). A repeated stamp is answered from the cache.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Any, Sequence

from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from neural_block_control.core.controllers import COMMON_SIGNALS
from neural_block_control.loop.stamps import period_ns, sample_index
from neural_block_control.nodes.common import (
    RECORD_QOS,
    REFERENCE_QOS,
    LoopNode,
    ParameterError,
    declare_from_schema,
    loop_qos,
    main_for,
    stamp_ns,
    to_stamp,
)
from neural_block_control.params import factory

THROTTLE_S = 1.0
NAN = math.nan
WINDOWS = 8

Window = tuple[int, tuple[tuple[float, float, float], ...]]


def sample_at(windows: Sequence[Window], k: int) -> tuple[float, float, float] | None:
    """(position, velocity, acceleration) at sample k from the newest window covering it."""
    for k0, points in reversed(windows):
        if 0 <= k - k0 < len(points):
            return points[k - k0]
    return None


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
        self.t_ns = period_ns(p["sample_time"])
        qos = loop_qos(self.mode, p["qos.reliability"], p["qos.depth"])
        n = len(self.joints)
        self._windows: list[deque[Window]] = [deque(maxlen=WINDOWS) for _ in range(n)]
        self._pending: tuple[int, int, list[float], list[float]] | None = None
        self._answered_ns: int | None = None
        self._answered_k = -1
        self._started = False
        self.counts = {"answered": 0, "repeated_states": 0, "stale_states": 0, "no_reference": 0,
                       "refused_input": 0, "incomplete_states": 0}
        self.create_subscription(JointState, "/joint_states", self._on_joint_states, qos)
        for i, joint in enumerate(self.joints):
            self.create_subscription(JointTrajectory, f"/{joint}/reference",
                                     lambda msg, i=i: self._on_reference(i, msg), REFERENCE_QOS)
        self._command_pubs = [self.create_publisher(JointState, f"/{j}/effort_command", qos)
                              for j in self.joints]
        self._signal_pubs = [self.create_publisher(JointState, f"/{j}/controller_signals", RECORD_QOS)
                             for j in self.joints]
        self._commands = [JointState(name=[j], effort=[0.0]) for j in self.joints]
        self._signals = [JointState(name=list(COMMON_SIGNALS)) for _ in self.joints]
        self.get_logger().info(f"computed torque on {self.joints} from {p['urdf_file']}, {self.mode}")

    def _on_reference(self, i: int, msg: JointTrajectory) -> None:
        k0 = sample_index(stamp_ns(msg.header.stamp), self.t_ns)
        points = tuple((pt.positions[0], pt.velocities[0] if len(pt.velocities) else 0.0,
                        pt.accelerations[0] if len(pt.accelerations) else 0.0) for pt in msg.points)
        self._windows[i].append((k0, points))
        if self._pending is not None:
            self._try_answer(newest_k0=k0)

    def _on_joint_states(self, msg: JointState) -> None:
        ns = stamp_ns(msg.header.stamp)
        if ns == self._answered_ns:
            self.counts["repeated_states"] += 1
            for pub, command in zip(self._command_pubs, self._commands):
                pub.publish(command)
            return
        if self._pending is not None and self._pending[1] == ns:
            return
        names = list(msg.name)
        try:
            index = [names.index(j) for j in self.joints]
        except ValueError:
            self.counts["incomplete_states"] += 1
            self.get_logger().warn(f"/joint_states {names} lacks one of {self.joints}",
                                   throttle_duration_sec=THROTTLE_S)
            return
        k = sample_index(ns, self.t_ns)
        if self._started and k <= self._answered_k:
            self.counts["stale_states"] += 1
            return
        q = [float(msg.position[j]) for j in index]
        dq = [float(msg.velocity[j]) if len(msg.velocity) > j else NAN for j in index]
        if self._pending is not None:
            self._refuse_pending()
        self._pending = (k, ns, q, dq)
        self._try_answer()

    def _try_answer(self, newest_k0: int | None = None) -> None:
        k, ns, q, dq = self._pending  # type: ignore[misc]
        samples = [sample_at(w, k) for w in self._windows]
        if any(s is None for s in samples):
            if newest_k0 is not None and newest_k0 > k:
                self._refuse_pending()
            return
        self._pending = None
        self._answer(k, ns, q, dq, samples)  # type: ignore[arg-type]

    def _refuse_pending(self) -> None:
        k, ns, q, dq = self._pending  # type: ignore[misc]
        self._pending = None
        self.counts["no_reference"] += 1
        self.get_logger().warn(f"refused sample {k} (zero effort): no reference window covers it; "
                               f"{self.counts['no_reference']} so far", throttle_duration_sec=THROTTLE_S)
        self._answer(k, ns, q, dq, None, send=False)  # past its deadline: see joint_controller

    def _answer(self, k: int, ns: int, q: list[float], dq: list[float],
                samples: list[tuple[float, float, float]] | None, send: bool = True) -> None:
        self.count_sample()
        ct = self.controller
        if not self._started:
            ct.reset(q)
            self._started = True
        n = len(self.joints)
        if samples is None:
            tau, saturated, refused = [0.0] * n, [False] * n, True
            reference = [NAN] * n
        else:
            before = ct.refused
            tau_array, saturated_array = ct.step(q, dq, samples)
            tau, saturated = tau_array.tolist(), saturated_array.tolist()
            refused = ct.refused > before
            if refused:
                self.counts["refused_input"] += 1
                self.get_logger().warn(f"refused sample {k}: non-finite input", throttle_duration_sec=THROTTLE_S)
            reference = [s[0] for s in samples]
        stamp = to_stamp(ns)
        for i, (pub, command) in enumerate(zip(self._command_pubs, self._commands)):
            command.header.stamp = stamp
            command.effort = [float(tau[i])]
            if send:
                pub.publish(command)
        self._answered_ns, self._answered_k = ns, k
        self.counts["answered"] += 1
        for i, (pub, signals) in enumerate(zip(self._signal_pubs, self._signals)):
            signals.header.stamp = stamp
            signals.position = [reference[i], q[i], reference[i] - q[i], float(tau[i]),
                                float(bool(saturated[i])), float(refused)]
            pub.publish(signals)

    def on_shutdown(self) -> None:
        self.get_logger().info(", ".join(f"{k} {v}" for k, v in self.counts.items()))


def main(args: Any = None) -> int:
    return main_for(ComputedTorqueNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
