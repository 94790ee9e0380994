"""loop/codec.py against rclpy.serialization (no DDS involved): what wire encodes,
rclpy decodes to the same message, and what rclpy encodes, wire decodes. (Bytes differ only
in padding, which rclpy leaves uninitialised, and in trailing bytes of its buffer.)"""
import math
import random

import pytest
from builtin_interfaces.msg import Duration, Time
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from neural_block_control.loop import codec as wire

pytestmark = pytest.mark.ros

NAMES = [["shoulder"], ["elbow"], ["a"], ["ab", "abc", "abcd", "abcde"], [], ["x1", "w1_0", "identification_error"] * 7]


def stamp(ns):
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


@pytest.mark.parametrize("names", NAMES)
@pytest.mark.parametrize("ns", [0, 2_500_000, 19_997_500_000, 1_797_212_694_971_337_199])
def test_joint_state_bytes_equal_rclpy(names, ns):
    rng = random.Random(len(names) + ns)
    n = len(names)
    for fields in ((n, n, n), (n, 0, n), (n, 0, 0), (0, 0, 0)):
        values = [[rng.uniform(-10, 10) for _ in range(m)] for m in fields]
        msg = JointState(name=names, position=values[0], velocity=values[1], effort=values[2])
        msg.header.stamp = stamp(ns)
        back = deserialize_message(wire.encode_joint_state(ns, names, *values), JointState)
        assert back == msg
        got = wire.decode_joint_state(serialize_message(msg))
        assert got == (ns, names, *map(tuple, values))


@pytest.mark.parametrize("names", [n for n in NAMES if n])
def test_template_equals_encoder(names):
    template = wire.JointStateTemplate(names)
    values = [float(i) - 0.5 for i in range(len(names))]
    values[0] = math.nan
    a = template.encode(12_345_000, values)
    b = wire.encode_joint_state(12_345_000, names, values)
    assert a == b
    msg = deserialize_message(a, JointState)
    assert list(msg.name) == names and math.isnan(msg.position[0])


@pytest.mark.parametrize("joint", ["shoulder", "elbow", "j"])
@pytest.mark.parametrize("points", [3, 4, 10])
def test_trajectory_bytes_equal_rclpy(joint, points):
    t_ns = 2_500_000
    rng = random.Random(points)
    p, v, a = ([rng.uniform(-3, 3) for _ in range(points)] for _ in range(3))
    msg = JointTrajectory(joint_names=[joint])
    msg.header.stamp = stamp(7 * t_ns)
    msg.points = [JointTrajectoryPoint(positions=[p[i]], velocities=[v[i]], accelerations=[a[i]],
                                       time_from_start=Duration(sec=i * t_ns // 10**9, nanosec=i * t_ns % 10**9))
                  for i in range(points)]
    data = wire.encode_trajectory(7 * t_ns, joint, p, v, a, t_ns)
    assert deserialize_message(data, JointTrajectory) == msg
    assert wire.decode_trajectory_positions(bytes(serialize_message(msg))) == (7 * t_ns, [joint], list(zip(p, v, a)))
    assert wire.decode_trajectory_positions(data) == (7 * t_ns, [joint], list(zip(p, v, a)))


def test_clock():
    for ns in (0, 2_500_000, 20 * 10**9 + 1):
        msg = Clock(clock=stamp(ns))
        assert deserialize_message(wire.encode_clock(ns), Clock) == msg
        assert wire.decode_clock(serialize_message(msg)) == ns
