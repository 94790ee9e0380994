"""Malformed messages and stamps against a real joint_controller process over DDS: a test
publisher in this process sends raw bytes on its state and reference topics (truncated,
big-endian, foreign encapsulation, junk, an empty name, stamps restarting from 0, a window
too short), and the node lives, counts them, says what was wrong, and keeps answering good
states (docs/robustness.md, "Malformed messages and stamps")."""
from __future__ import annotations

import signal
import time

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from neural_block_control.loop import codec

from ros_helpers import in_this_process, node_argv, ros_env

pytestmark = pytest.mark.ros

T_NS = 2_500_000
JOINT = "shoulder"


class Harness:
    """A node in the test process: publishes raw bytes on /shoulder/state and
    /shoulder/reference, collects the stamps of /shoulder/effort_command."""

    def __init__(self, env: dict[str, str], mode: str = "lockstep") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        from neural_block_control.nodes.common import REFERENCE_QOS, loop_qos

        with in_this_process(env):
            self.context = Context()
            rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
            self.node = rclpy.create_node("fault_injector", context=self.context, start_parameter_services=False)
        qos = loop_qos(mode)
        self.state_pub = self.node.create_publisher(JointState, f"/{JOINT}/state", qos)
        self.reference_pub = self.node.create_publisher(JointTrajectory, f"/{JOINT}/reference", REFERENCE_QOS)
        self.commands: list[int] = []
        self.command_sub = self.node.create_subscription(
            JointState, f"/{JOINT}/effort_command", lambda data: self.commands.append(codec.decode_stamp(data)),
            qos, raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def wait_matched(self, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if (self.state_pub.get_subscription_count() and self.reference_pub.get_subscription_count()
                    and self.command_sub.get_publisher_count()):
                self.spin(0.5)  # let the other side match too
                return
            self.spin(0.05)
        raise TimeoutError("the joint controller did not match")

    def window(self, k0: int, points: int = 23) -> None:
        xd = [0.01 * (k0 + i) for i in range(points)]
        self.reference_pub.publish(codec.encode_trajectory(k0 * T_NS, JOINT, xd, [0.0] * points, [0.0] * points, T_NS))

    def state(self, k: int, data: bytes | None = None) -> None:
        self.state_pub.publish(data if data is not None else
                               codec.encode_joint_state(k * T_NS, [JOINT], [0.01 * k], [0.0], [0.0]))

    def answered(self, k: int, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if k * T_NS in self.commands:
                return True
            self.spin(0.02)
        return False

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def big_endian_state(k: int) -> bytes:
    store = get_typestore(Stores.ROS2_JAZZY)
    t = store.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=k * T_NS), frame_id="")
    msg = t["sensor_msgs/msg/JointState"](header=header, name=[JOINT], position=np.array([0.01 * k]),
                                          velocity=np.array([0.0]), effort=np.array([0.0]))
    return bytes(store.serialize_cdr(msg, "sensor_msgs/msg/JointState", little_endian=False))


def start_controller(procs, env, name: str, *params: str):
    proc = procs.start(node_argv("joint_controller", "shoulder_controller", *params), env, name)
    harness = Harness(env, mode="realtime" if "mode:=realtime" in params else "lockstep")
    harness.wait_matched()
    return proc, harness


def stop(procs, proc) -> str:
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=15) == 0, procs.output(proc)
    return procs.output(proc)


def test_malformed_bytes_are_counted_and_good_states_still_answered(procs):
    env = ros_env()
    proc, h = start_controller(procs, env, "faults")
    try:
        h.window(0)
        h.state(0)
        assert h.answered(0)
        good = codec.encode_joint_state(T_NS, [JOINT], [0.01], [0.0], [0.0])
        # (not b"": Fast DDS does not deliver an empty payload, and a reliable reader then
        # waits behind it for that writer's later samples; Fast DDS pads a payload to 4 bytes)
        malformed = [good[:20], b"\x00\x06" + good[2:], bytes(range(256)), good[:-8]]
        for data in malformed:
            h.state(1, data)
        window = codec.encode_trajectory(0, JOINT, [0.0] * 23, [0.0] * 23, [0.0] * 23, T_NS)
        h.reference_pub.publish(window[:32])   # truncated references
        h.reference_pub.publish(window[:-12])
        h.spin(0.3)
        assert proc.poll() is None, procs.output(proc)
        h.state(1, big_endian_state(1))        # foreign byte order: decoded, answered
        assert h.answered(1), procs.output(proc)
        h.state(2, codec.encode_joint_state(2 * T_NS, [], [0.02], [0.0], [0.0]))  # empty name
        h.spin(0.3)
        assert 2 * T_NS not in h.commands
        h.state(2)
        assert h.answered(2)
        # stamps restart from 0 (a restarted bridge): resynchronised, answered at once
        h.window(0)
        h.state(0)
        deadline = time.monotonic() + 10
        while h.commands.count(0) < 2 and time.monotonic() < deadline:
            h.spin(0.02)
        assert h.commands.count(0) == 2, (h.commands, procs.output(proc))
        h.state(1)
        assert h.answered(1)
    finally:
        h.close()
    text = stop(procs, proc)
    assert "ignoring a malformed state message: JointState: truncated" in text, text
    assert "ignoring a malformed reference message: JointTrajectory:" in text, text
    assert "malformed 6" in text, text
    assert "ignoring a state of [] on 'shoulder'" in text and "other_joint 1" in text, text
    assert "stamps jumped back from sample 2 to 0: resynchronised" in text and "resyncs 1" in text, text
    assert "Traceback" not in text, text


@pytest.mark.timing
def test_a_window_too_short_is_named_and_the_next_good_one_answers(procs):
    env = ros_env()
    proc, h = start_controller(procs, env, "short_window", "mode:=realtime", "thread_priority:=0")
    try:
        h.window(0, points=2)
        h.state(0)
        h.spin(0.3)
        h.state(1)  # the waiting sample 0 is refused: named, no command
        h.spin(0.3)
        assert 0 not in h.commands
        h.window(1, points=23)
        assert h.answered(1), procs.output(proc)
    finally:
        h.close()
    text = stop(procs, proc)
    assert "the reference window of sample 0 covers nothing: 2 point(s) cannot cover samples 0..2" in text, text
    assert "refused sample 0: no reference window covering samples 0..2 came before the next state; the " \
           "newest window (sample 0, 2 point(s)) is too short" in text, text


def test_measured_velocity_missing_is_one_clear_error(procs):
    env = ros_env()
    proc, h = start_controller(procs, env, "no_velocity", "velocity_source:=measured")
    try:
        h.window(0)
        h.state(0, codec.encode_joint_state(0, [JOINT], [0.0], [], [0.0]))
        code = proc.wait(timeout=15)
    finally:
        h.close()
    text = procs.output(proc)
    assert code == 2, text
    assert "velocity_source is 'measured' but the first state on /shoulder/state has no velocity" in text, text
    assert "set velocity_source: difference" in text and "Traceback" not in text, text


def test_a_malformed_clock_ends_neither_a_sim_time_controller_nor_the_reference_generator(procs):
    """rclpy's own /clock callback (use_sim_time) raises on a negative time: guarded; the
    reference generator decodes /clock with the codec."""
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import JointTrajectory

    from neural_block_control.nodes.common import CLOCK_QOS, REFERENCE_QOS

    env = ros_env()
    generator = procs.start(node_argv("reference_generator", "shoulder_reference", "use_sim_time:=true"),
                            env, "generator")
    proc, h = start_controller(procs, env, "sim_time", "use_sim_time:=true")
    windows: list[int] = []
    try:
        clock = h.node.create_publisher(Clock, "/clock", CLOCK_QOS)
        h.node.create_subscription(JointTrajectory, f"/{JOINT}/reference",
                                   lambda data: windows.append(codec.decode_stamp(data)), REFERENCE_QOS, raw=True)
        deadline = time.monotonic() + 30
        while clock.get_subscription_count() < 2 and time.monotonic() < deadline:
            h.spin(0.05)
        h.spin(0.5)
        negative = b"\x00\x01\x00\x00" + (-1).to_bytes(4, "little", signed=True) + bytes(4)
        nanosec = b"\x00\x01\x00\x00" + (1).to_bytes(4, "little") + (2**32 - 1).to_bytes(4, "little")
        # (Fast DDS does not publish more bytes than a Clock can have: 12)
        # one by one: rclpy's /clock subscription keeps the newest message only
        for data in (codec.encode_clock(0)[:6], negative, b"\x01\x01\x00\x00" + bytes(8), nanosec):
            clock.publish(data)
            h.spin(0.3)
        clock.publish(codec.encode_clock(0))
        deadline = time.monotonic() + 10
        while 0 not in windows and time.monotonic() < deadline:
            h.spin(0.05)
        assert 0 in windows, procs.output(generator)
        assert proc.poll() is None and generator.poll() is None
        h.state(0)
        assert h.answered(0), procs.output(proc)
    finally:
        h.close()
    text = stop(procs, proc)
    assert "ignoring a malformed /clock (ROS time) message: Seconds value must not be negative" in text, text
    generated = stop(procs, generator)
    assert "ignoring a malformed /clock message: Clock:" in generated, generated
    assert "malformed /clock messages ignored" in generated and "Traceback" not in generated + text
