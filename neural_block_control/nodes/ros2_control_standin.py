"""`ros2_control_standin`: a stand-in for ros2_control (not installable here) with the arm
simulated behind it, to test ros2_control_bridge against (docs/hardware_bridge.md,
"ros2_control"). It is NOT ros2_control: it reproduces the documented behaviours the adapter
depends on, read from the sources:

- ros-controls/ros2_control, controller_manager/src/ros2_control_node.cpp: one loop at
  `update_rate` on the steady clock, read() -> update() -> write() each cycle, then sleep to
  the next period; controller_manager/src/controller_manager.cpp (update): a controller whose
  update returns ERROR is deactivated ("Deactivating controllers ... as their update resulted
  in an error!"); the hardware keeps the last command value it was written.
- ros-controls/ros2_controllers, forward_command_controller/src/forward_controllers_base.cpp:
  subscribes `~/commands` (std_msgs/Float64MultiArray, SystemDefaultsQoS); a message with a
  non-finite value is dropped ("Non-finite value received. Dropping message"); update() takes
  the newest message, does nothing until the first one (all NaN), returns ERROR when its length
  differs from the number of joints, and otherwise writes it: the last command holds forever,
  there is no timeout; on activation and deactivation the command buffer is reset to NaN.
- ros-controls/ros2_controllers, joint_state_broadcaster/src/joint_state_broadcaster.cpp:
  publishes sensor_msgs/JointState (SystemDefaultsQoS) on `joint_states`, or
  `~/joint_states` with use_local_topics, every update, stamped with the update time, with
  position, velocity and effort of every joint (NaN where an interface is missing).
- PickNikRobotics/topic_based_ros2_control, src/topic_based_system.cpp and doc/user.md
  (interface topic_based): the robot side of TopicBasedSystem: commands as JointState
  (name, effort) on joint_commands_topic (QoS depth 1), states as JointState on
  joint_states_topic (SensorDataQoS), matched by name; the newest command holds.

The arm is plant_sim's (the `plant_sim` section of the --params-file files), integrated over
each update period with the torque written at the previous cycle (clamped to its limits; NaN,
before any command: zero). Parameters (this node's own, -p): update_rate (Hz), interface
(forward_command_controller | topic_based), controller (name), controller_joints,
use_local_topics, commands_topic, states_topic.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Any, Sequence

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from neural_block_control.loop import codec as wire
from neural_block_control.loop.ros2_control import JointOrder
from neural_block_control.nodes.common import LoopNode, ParameterError, main_for
from neural_block_control.params import factory

SYSTEM_DEFAULT = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
SENSOR_DATA = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
NAN = math.nan


def plant_from_files(argv: Sequence[str], period: float) -> tuple[list[str], Any, list[float]]:
    """plant_sim's arm from the --params-file files of argv, at `period` per step."""
    files = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--params-file"]
    _, robot, plant = factory.plant_from_files(files, period, "ros2_control_standin")
    return list(robot.joint_names), plant, robot.array("effort_limit").tolist()


class StandIn(LoopNode):
    """controller_manager + joint_state_broadcaster + an effort ForwardCommandController (or
    a topic-based robot) over the simulated arm."""

    def __init__(self) -> None:
        super().__init__("controller_manager")
        declare = lambda name, default: self.declare_parameter(name, default).value  # noqa: E731
        rate = float(declare("update_rate", 1000.0))
        interface = declare("interface", "forward_command_controller")
        controller = declare("controller", "effort_controller")
        controller_joints = list(declare("controller_joints", [""]))
        local = bool(declare("use_local_topics", True))
        commands_topic = declare("commands_topic", "/robot_joint_commands")
        states_topic = declare("states_topic", "/robot_joint_states")
        if not 1.0 <= rate <= 10000.0 or interface not in ("forward_command_controller", "topic_based"):
            raise ParameterError(f"{self.get_name()}: update_rate {rate} (1 .. 10000 Hz) or interface {interface!r}")
        self.period = 1.0 / rate
        try:
            self.joints, self.plant, self.limits = plant_from_files(sys.argv, self.period)
        except ValueError as error:
            raise ParameterError(f"{self.get_name()}: {error}") from None
        n = len(self.joints)
        self.topic_based = interface == "topic_based"
        theirs = [j for j in controller_joints if j] or self.joints
        self.order = JointOrder(self.joints, theirs)   # the controller's joints -> the arm's
        self.command: list[float] = [NAN] * len(theirs)    # the command interfaces (NaN: none yet)
        self.newest: list[float] | None = None             # the controller's realtime buffer
        self.active = True
        self.applied = [0.0] * n
        self.counts = {"updates": 0, "late_updates": 0, "dropped_non_finite": 0, "wrong_length": 0, "commands": 0}
        if self.topic_based:
            self.create_subscription(JointState, commands_topic, self._on_joint_command, QoSProfile(depth=1), raw=True)
            self.state_pub = self.create_publisher(JointState, states_topic, SENSOR_DATA)
        else:
            self.create_subscription(Float64MultiArray, f"/{controller}/commands", self._on_commands, SYSTEM_DEFAULT)
            topic = "/joint_state_broadcaster/joint_states" if local else "/joint_states"
            self.state_pub = self.create_publisher(JointState, topic, SYSTEM_DEFAULT)
        self.theirs = theirs
        self._t0 = time.perf_counter()
        self._cycles = 0
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.period, self._cycle, clock=steady)
        self.mode, self.thread_priority = "realtime", int(declare("thread_priority", 50))
        self.get_logger().info(f"stand-in for ros2_control: {interface}, {rate:g} Hz, joints {theirs}")

    # ---------------------------------------------------------------------------- subscriptions
    def _on_commands(self, msg: Float64MultiArray) -> None:
        data = list(msg.data)
        if not all(math.isfinite(v) for v in data):   # forward_controllers_base.cpp: dropped
            self.counts["dropped_non_finite"] += 1
            if self.log_due("non-finite"):   # RCLCPP_WARN_THROTTLE, 1 s
                self.get_logger().warn("Non-finite value received. Dropping message")
            return
        self.newest = data

    def _on_joint_command(self, data: bytes) -> None:
        _, names, _, _, effort = wire.decode_joint_state(data)
        if len(effort) == len(names):
            by_name = dict(zip(names, effort))
            self.newest = [by_name.get(j, NAN) for j in self.theirs]

    # ---------------------------------------------------------------------------- the loop
    def _cycle(self) -> None:
        """read() -> update() -> write(), as ros2_control_node.cpp; the arm integrates the
        periods that passed (more than one after a stall) with the torque last written."""
        due = int((time.perf_counter() - self._t0) / self.period)
        if due - self._cycles > 1:
            self.counts["late_updates"] += 1
        while self._cycles < due:
            self.applied = [float(x) for x in self.plant.step(self.applied)]
            self._cycles += 1
        q, dq = self.plant.measured()                           # read()
        stamp = time.time_ns()
        effort = self.applied
        if self.topic_based:
            self.state_pub.publish(wire.encode_joint_state(stamp, self.joints, q, dq, effort))
        else:                                                   # joint_state_broadcaster
            idx = self.order.index
            theirs = [0.0] * len(self.theirs)
            out_q, out_dq, out_e = list(theirs), list(theirs), list(theirs)
            for i, j in enumerate(idx):
                out_q[j], out_dq[j], out_e[j] = q[i], dq[i], effort[i]
            self.state_pub.publish(wire.encode_joint_state(stamp, self.theirs, out_q, out_dq, out_e))
        self._update()
        # write(): the hardware applies the command interfaces (none yet: zero torque)
        tau = [self.command[j] for j in self.order.index]
        self.applied = [0.0 if not math.isfinite(t) else max(-lim, min(lim, t)) for t, lim in zip(tau, self.limits)]
        self.counts["updates"] += 1
        self.count_sample()

    def _update(self) -> None:
        """The controller's update(): newest message, ERROR (deactivated) on a wrong length."""
        if not self.active or self.newest is None:
            return
        data = self.newest
        if all(math.isnan(v) for v in data):
            return
        if len(data) != len(self.command):
            self.counts["wrong_length"] += 1
            self.active = False  # controller_manager deactivates it; the hardware holds the last value
            self.get_logger().error(f"command size ({len(data)}) does not match number of interfaces "
                                    f"({len(self.command)}); Deactivating controllers : [ effort_controller ] "
                                    "as their update resulted in an error!")
            return
        self.command = data
        self.counts["commands"] += 1

    def on_shutdown(self) -> None:
        self.get_logger().info("stand-in: " + ", ".join(f"{k} {v}" for k, v in self.counts.items()))


def main(args: Any = None) -> int:
    return main_for(StandIn, args)


if __name__ == "__main__":
    raise SystemExit(main())
