"""`ros2_control_bridge`: the bridge node (nodes/bridge_node.py) over ros2_control's topics
(docs/hardware_bridge.md, "ros2_control"). The same node class as plant_sim; the backend is
ros2_control as a controller's client sees it.

ros2_control.interface forward_command_controller (default):
    in   joint_state_broadcaster's joint states (ros2_control.joint_states_topic; give the
         broadcaster `use_local_topics: true` so its /joint_states does not clash with this
         bridge's), stamped at update times: the bridge samples them on its own clock
         (loop/ros2_control.py) and publishes /<joint>/state stamped k T
    out  one std_msgs/Float64MultiArray on /<controller>/commands in the controller's `joints`
         order (ros2_control.controller_joints), for a ForwardCommandController with
         `interface_name: effort`. That controller holds the last command forever and has no
         timeout: this bridge's safety layer is the watchdog, and its damping and zero torque
         are what it publishes. If this process dies, the controller still holds the last
         torque: the hardware needs a watchdog of its own (see the docs).
ros2_control.interface topic_based:
    topic_based_ros2_control's topics: sensor_msgs/JointState commands (name, effort) on
    ros2_control.commands_topic, joint states from ros2_control.states_topic.
"""
from __future__ import annotations

import time
from typing import Any

from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from neural_block_control.loop import codec as wire
from neural_block_control.loop.backend import Sample
from neural_block_control.loop.ros2_control import JointOrder, StateStream
from neural_block_control.nodes.common import ParameterError, main_for
from neural_block_control.nodes.udp_bridge_node import HardwareBridgeNode

#: rclcpp::SystemDefaultsQoS (reliable, keep last 10), what both controllers use
SYSTEM_DEFAULT = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: rclcpp::SensorDataQoS (best effort, keep last 5), topic_based_ros2_control's state subscription
SENSOR_DATA = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)


class Ros2ControlBackend:
    """The Backend of loop/backend.py over ros2_control's topics, on the bridge's own node."""

    steps_on_demand = False

    def __init__(self, node: Any, p: dict[str, Any], limits: list[float]) -> None:
        self.joints = tuple(p["joints"])
        self.effort_limits = tuple(limits)
        self.sample_time = p["sample_time"]
        self.state_timeout = p["ros2_control.state_timeout"]
        self.topic_based = p["ros2_control.interface"] == "topic_based"
        self.stream = StateStream(self.joints)
        self.tau = [0.0] * len(self.joints)
        self.arrived_at = 0.0
        self.counts = {"commands_published": 0}
        if self.topic_based:
            states, qos = p["ros2_control.states_topic"], SENSOR_DATA
            self.publisher = node.create_publisher(JointState, p["ros2_control.commands_topic"], SYSTEM_DEFAULT)
        else:
            theirs = p["ros2_control.controller_joints"] or list(self.joints)
            try:
                self.order = JointOrder(self.joints, theirs)
            except ValueError as error:
                raise ParameterError(f"{node.get_name()}: ros2_control.controller_joints: {error}") from None
            states, qos = p["ros2_control.joint_states_topic"], SYSTEM_DEFAULT
            topic = f"/{p['ros2_control.controller'].strip('/')}/commands"
            self.publisher = node.create_publisher(Float64MultiArray, topic, SYSTEM_DEFAULT)
            self._msg = Float64MultiArray()
            self._msg.layout.dim = [MultiArrayDimension(label="joints", size=len(theirs), stride=len(theirs))]
        self.states_topic = states
        node.create_subscription(JointState, states, self._on_state, qos, raw=True)

    def _on_state(self, data: bytes) -> None:
        ns, names, q, dq, effort = wire.decode_joint_state(data)
        if self.stream.add(ns, names, q, dq, effort):
            self.arrived_at = time.perf_counter()

    def write(self, joint: int, tau: float, t: float) -> None:
        self.tau[joint] = float(tau)
        if self.topic_based:
            self.publisher.publish(wire.encode_joint_state(time.time_ns(), self.joints, (), (), self.tau))
        else:
            self._msg.data = self.order.to_theirs(self.tau)
            self.publisher.publish(self._msg)
        self.counts["commands_published"] += 1

    def read(self, k: int) -> Sample:
        return self.stream.sample()

    def fault(self) -> str:
        if self.stream.stamp_ns is None:
            return f"no joint state on {self.states_topic} yet"
        age = time.perf_counter() - self.arrived_at
        if age > self.state_timeout:
            return (f"no joint state accepted on {self.states_topic} for {1e3 * age:.1f} ms (limit "
                    f"{1e3 * self.state_timeout:.1f} ms; {self.stream.received} accepted, {self.stream.refused} "
                    "refused so far: without one of our joints, or not newer than the newest)")
        return ""

    def reset(self) -> None:
        """Nothing latches on the ros2_control side."""


class Ros2ControlBridgeNode(HardwareBridgeNode):
    kind = "ros2_control_bridge"

    def __init__(self) -> None:
        super().__init__("ros2_control_bridge")
        p = self.declare()
        limits = [p[f"{j}.effort_limit"] for j in p["joints"]]
        backend = Ros2ControlBackend(self, p, limits)
        self._wait_for_first_state(backend, p["ros2_control.connect_timeout"])
        self.start_bridge(p, backend)
        where = (f"JointState commands on {p['ros2_control.commands_topic']}" if backend.topic_based else
                 f"/{p['ros2_control.controller']}/commands in the order {list(backend.order.theirs)}")
        self.get_logger().info(f"{list(backend.joints)} through ros2_control: states from {backend.states_topic}, "
                               f"{where}; T = {self.sample_time} s; starts disarmed")
        if p["holding_brake"]:
            self.get_logger().warn("holding_brake: ros2_control has no brake interface here; while disarmed or "
                                   "stopped this bridge commands zero torque, and your hardware interface decides "
                                   "whether that brakes; its damping assumes no brake and lasts until the arm is "
                                   "still (docs/hardware_bridge.md, \"Holding brakes\")")

    def _wait_for_first_state(self, backend: Ros2ControlBackend, timeout: float) -> None:
        """Spin this node alone until the first joint state is in (before the loop starts)."""
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        deadline = time.monotonic() + timeout
        try:
            while backend.stream.stamp_ns is None:
                if time.monotonic() > deadline:
                    raise ParameterError(f"{self.get_name()}: no joint state on {backend.states_topic} within "
                                         f"{timeout} s (is the controller_manager up?)")
                executor.spin_once(0.05)
        finally:
            executor.remove_node(self)
            executor.shutdown()

    def on_shutdown(self) -> None:
        super().on_shutdown()
        b = self.backend
        self.get_logger().info(f"ros2_control: joint states {b.stream.received} (refused {b.stream.refused}, "
                               f"resyncs {b.stream.resyncs}, efforts unknown {b.stream.efforts_unknown}), commands published {b.counts['commands_published']}")


def main(args: Any = None) -> int:
    return main_for(Ros2ControlBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
