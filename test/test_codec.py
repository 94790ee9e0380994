"""loop/codec.py, both directions, against rosbags (unit layer) and rclpy.serialization (ros
layer, no DDS involved): what the codec encodes, they decode to the same message; what they
encode (little- and big-endian), the codec decodes to the same values. Bytes differ only in
padding, which rclpy leaves uninitialised, and in the trailing bytes of rclpy's buffer.
Malformed bytes raise CodecError, a ValueError (test_codec_fuzz.py feeds it random ones)."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from neural_block_control.loop import codec

JS = "sensor_msgs/msg/JointState"
TRAJ = "trajectory_msgs/msg/JointTrajectory"
CLOCK = "rosgraph_msgs/msg/Clock"
NAMES = [["shoulder"], ["elbow"], ["a"], ["ab", "abc", "abcd", "abcde"], [],
         ["x1", "w1_0", "identification_error"] * 7, ["ünïcödé"]]
STAMPS = [0, 2_500_000, 19_997_500_000, 1_797_212_694_971_337_199]
STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types


def rosbags_joint_state(ns, names, position, velocity, effort, frame_id=""):
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                      frame_id=frame_id)
    return T[JS](header=header, name=list(names), position=np.array(position, float),
                 velocity=np.array(velocity, float), effort=np.array(effort, float))


def rosbags_trajectory(ns, joints, points, t_ns):
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                      frame_id="")
    Point, Duration = T["trajectory_msgs/msg/JointTrajectoryPoint"], T["builtin_interfaces/msg/Duration"]
    pts = [Point(positions=np.array(p, float), velocities=np.array(v, float), accelerations=np.array(a, float),
                 effort=np.zeros(0), time_from_start=Duration(sec=i * t_ns // 10**9, nanosec=i * t_ns % 10**9))
           for i, (p, v, a) in enumerate(points)]
    return T[TRAJ](header=header, joint_names=list(joints), points=pts)


def random_fields(rng, n):
    return [[rng.uniform(-10, 10) for _ in range(m)] for m in rng.choice([(n, n, n), (n, 0, n), (n, 0, 0), (0, 0, 0)])]


# ------------------------------------------------------------------------------ unit layer: rosbags
@pytest.mark.parametrize("names", NAMES)
@pytest.mark.parametrize("ns", STAMPS)
def test_joint_state_against_rosbags_both_byte_orders(names, ns):
    rng = random.Random(len(names) + ns)
    decoder = codec.JointStateDecoder()
    for _ in range(4):
        values = random_fields(rng, len(names))
        data = codec.encode_joint_state(ns, names, *values)
        back = STORE.deserialize_cdr(data, JS)
        assert (back.header.stamp.sec * 10**9 + back.header.stamp.nanosec, list(back.name)) == (ns, names)
        assert [list(back.position), list(back.velocity), list(back.effort)] == values
        for little in (True, False):
            theirs = bytes(STORE.serialize_cdr(rosbags_joint_state(ns, names, *values, frame_id="map"), JS,
                                               little_endian=little))
            expected = (ns, tuple(names), *map(tuple, values))
            assert codec.decode_joint_state(theirs) == expected
            assert decoder(theirs) == expected  # the name cache: same names, other bytes around


def test_the_name_cache_never_mixes_byte_orders_or_topics():
    decoder = codec.JointStateDecoder()
    for names in (["a"], ["a"], ["b"], ["a", "b"], ["a"]):
        for little in (True, False, True):
            data = bytes(STORE.serialize_cdr(rosbags_joint_state(5, names, [1.0] * len(names), [], []), JS,
                                             little_endian=little))
            assert decoder(data).name == tuple(names)


@pytest.mark.parametrize("joint", ["shoulder", "elbow", "j"])
@pytest.mark.parametrize("points", [0, 2, 3, 23])
def test_trajectory_against_rosbags_both_byte_orders(joint, points):
    t_ns = 2_500_000
    rng = random.Random(points)
    p, v, a = ([rng.uniform(-3, 3) for _ in range(points)] for _ in range(3))
    data = codec.encode_trajectory(7 * t_ns, joint, p, v, a, t_ns)
    back = STORE.deserialize_cdr(data, TRAJ)
    assert list(back.joint_names) == [joint] and len(back.points) == points
    assert [(pt.positions[0], pt.velocities[0], pt.accelerations[0]) for pt in back.points] == list(zip(p, v, a))
    expected = codec.TrajectoryData(7 * t_ns, (joint,), tuple(p), tuple(v), tuple(a),
                                    tuple(i * t_ns for i in range(points)))
    assert codec.decode_trajectory(data) == expected
    for little in (True, False):
        theirs = rosbags_trajectory(7 * t_ns, [joint], [([x], [y], [z]) for x, y, z in zip(p, v, a)], t_ns)
        assert codec.decode_trajectory(bytes(STORE.serialize_cdr(theirs, TRAJ, little_endian=little))) == expected


def test_a_trajectory_point_without_values_reads_nan_position_and_zero_derivatives():
    msg = rosbags_trajectory(0, ["j", "k"], [([], [], []), ([1.0, 2.0], [3.0, 4.0], [5.0, 6.0])], 10)
    got = codec.decode_trajectory(bytes(STORE.serialize_cdr(msg, TRAJ)))
    assert got.joint_names == ("j", "k") and math.isnan(got.positions[0])
    assert got.positions[1:] == (1.0,) and got.velocities == (0.0, 3.0) and got.accelerations == (0.0, 5.0)
    assert got.time_from_start_ns == (0, 10)


def test_clock_against_rosbags():
    for ns in (0, 2_500_000, 20 * 10**9 + 1, -10**9):
        msg = T[CLOCK](clock=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9))
        assert STORE.deserialize_cdr(codec.encode_clock(ns), CLOCK) == msg
        for little in (True, False):
            assert codec.decode_clock(bytes(STORE.serialize_cdr(msg, CLOCK, little_endian=little))) == ns
    assert codec.decode_stamp(codec.encode_joint_state(42, ["a"])) == 42


def test_string_against_rosbags():
    for text in ("active", "", "dämpfung"):
        msg = T["std_msgs/msg/String"](data=text)
        for little in (True, False):
            assert codec.decode_string(bytes(STORE.serialize_cdr(msg, "std_msgs/msg/String", little_endian=little))) == text


@pytest.mark.parametrize("names", [n for n in NAMES if n])
def test_template_equals_encoder(names):
    template = codec.JointStateTemplate(names)
    values = [float(i) - 0.5 for i in range(len(names))]
    values[0] = math.nan
    a = template.encode(12_345_000, values)
    assert a == codec.encode_joint_state(12_345_000, names, values)
    got = codec.decode_joint_state(a)
    assert got.name == tuple(names) and math.isnan(got.position[0]) and got.position[1:] == tuple(values[1:])


# ------------------------------------------------------------------------------ malformed bytes
GOOD = {
    "joint_state": (codec.decode_joint_state, codec.encode_joint_state(2_500_000, ["shoulder"], [0.1], [0.2], [0.3])),
    "signals": (codec.decode_joint_state, codec.JointStateTemplate(["a", "bc", "def"]).encode(5, [1.0, 2.0, 3.0])),
    "trajectory": (codec.decode_trajectory, codec.encode_trajectory(0, "shoulder", [1.0] * 3, [0.0] * 3, [0.0] * 3, 10)),
    "clock": (codec.decode_clock, codec.encode_clock(2_500_000)),
    "string": (codec.decode_string, bytes(STORE.serialize_cdr(T["std_msgs/msg/String"](data="armed"), "std_msgs/msg/String"))),
}


@pytest.mark.parametrize("kind", sorted(GOOD))
def test_every_truncation_is_refused_with_a_codec_error(kind):
    decode, data = GOOD[kind]
    decode(data)
    for cut in range(len(data)):
        with pytest.raises(codec.CodecError):
            decode(data[:cut])


def test_a_codec_error_is_a_value_error_that_says_what_was_wrong():
    with pytest.raises(ValueError, match=r"JointState: truncated at a sequence length \(20 bytes\)"):
        codec.decode_joint_state(GOOD["joint_state"][1][:20])
    with pytest.raises(codec.CodecError, match="encapsulation 0006 is not plain CDR"):
        codec.decode_joint_state(b"\x00\x06" + GOOD["joint_state"][1][2:])  # XCDR2
    with pytest.raises(codec.CodecError, match="nanosec 1000000000"):
        codec.decode_clock(b"\x00\x01\x00\x00" + (0).to_bytes(4, "little") + (10**9).to_bytes(4, "little"))


def test_a_huge_count_is_refused_before_anything_is_allocated():
    data = bytearray(GOOD["joint_state"][1])
    data[20:24] = (2**32 - 1).to_bytes(4, "little")  # the name count
    with pytest.raises(codec.CodecError, match="sequence of 4294967295"):
        codec.decode_joint_state(bytes(data))
    traj = bytearray(GOOD["trajectory"][1])
    traj[40:44] = (2**31).to_bytes(4, "little")  # the point count
    with pytest.raises(codec.CodecError, match="sequence of 2147483648"):
        codec.decode_trajectory(bytes(traj))


def test_strings_must_end_in_nul_and_be_utf8():
    data = bytearray(GOOD["joint_state"][1])
    assert data[28:37] == b"shoulder\x00"
    data[36] = ord("x")
    with pytest.raises(codec.CodecError, match="not NUL-terminated"):
        codec.decode_joint_state(bytes(data))
    data[36], data[28] = 0, 0xFF
    with pytest.raises(codec.CodecError, match="not UTF-8"):
        codec.decode_joint_state(bytes(data))


def test_trailing_bytes_are_ignored_and_a_memoryview_is_read():
    data = GOOD["joint_state"][1]
    assert codec.decode_joint_state(data + b"\x00" * 8) == codec.decode_joint_state(memoryview(data))


# ------------------------------------------------------------------------------ ros layer: rclpy
def rclpy_stamp(ns):
    from builtin_interfaces.msg import Time

    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


@pytest.mark.ros
@pytest.mark.parametrize("names", NAMES)
@pytest.mark.parametrize("ns", STAMPS)
def test_joint_state_against_rclpy(names, ns):
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    rng = random.Random(len(names) + ns)
    for _ in range(4):
        values = random_fields(rng, len(names))
        msg = JointState(name=names, position=values[0], velocity=values[1], effort=values[2])
        msg.header.stamp = rclpy_stamp(ns)
        assert deserialize_message(codec.encode_joint_state(ns, names, *values), JointState) == msg
        msg.header.frame_id = "base_link"
        got = codec.decode_joint_state(serialize_message(msg))  # rclpy's buffer, stray bytes included
        assert got == (ns, tuple(names), *map(tuple, values))


@pytest.mark.ros
def test_big_endian_bytes_decode_as_rclpy_decodes_them():
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    data = bytes(STORE.serialize_cdr(rosbags_joint_state(7_500_000, ["elbow"], [0.5], [-1.5], [2.5]), JS,
                                     little_endian=False))
    assert data[:2] == b"\x00\x00"
    ref = deserialize_message(data, JointState)
    got = codec.decode_joint_state(data)
    assert got == (ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec, tuple(ref.name),
                   tuple(ref.position), tuple(ref.velocity), tuple(ref.effort))
    assert got == (7_500_000, ("elbow",), (0.5,), (-1.5,), (2.5,))


@pytest.mark.ros
@pytest.mark.parametrize("points", [3, 4, 23])
def test_trajectory_against_rclpy(points):
    from builtin_interfaces.msg import Duration
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    t_ns = 2_500_000
    rng = random.Random(points)
    p, v, a = ([rng.uniform(-3, 3) for _ in range(points)] for _ in range(3))
    msg = JointTrajectory(joint_names=["shoulder"])
    msg.header.stamp = rclpy_stamp(7 * t_ns)
    msg.points = [JointTrajectoryPoint(positions=[p[i]], velocities=[v[i]], accelerations=[a[i]],
                                       time_from_start=Duration(sec=i * t_ns // 10**9, nanosec=i * t_ns % 10**9))
                  for i in range(points)]
    data = codec.encode_trajectory(7 * t_ns, "shoulder", p, v, a, t_ns)
    assert deserialize_message(data, JointTrajectory) == msg
    expected = (7 * t_ns, ("shoulder",), tuple(p), tuple(v), tuple(a), tuple(i * t_ns for i in range(points)))
    assert codec.decode_trajectory(bytes(serialize_message(msg))) == expected


@pytest.mark.ros
def test_clock_against_rclpy():
    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock

    for ns in (0, 2_500_000, 20 * 10**9 + 1):
        msg = Clock(clock=rclpy_stamp(ns))
        assert deserialize_message(codec.encode_clock(ns), Clock) == msg
        assert codec.decode_clock(serialize_message(msg)) == ns


@pytest.mark.ros
def test_random_joint_states_decode_as_rclpy_and_rosbags_decode_them():
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    rng = random.Random(3)
    decode = codec.JointStateDecoder()
    for i in range(400):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = rng.randrange(2**31), rng.randrange(10**9)
        m.header.frame_id = "f" * rng.randrange(6)
        m.name = ["n" * rng.randrange(5) for _ in range(rng.randrange(4))] if i % 4 else ["a", "bc", "def"]
        m.position = [rng.uniform(-9, 9) for _ in range(rng.randrange(5))]
        m.velocity = [rng.uniform(-9, 9) for _ in range(rng.randrange(3))]
        m.effort = [rng.uniform(-9, 9) for _ in range(rng.randrange(3))]
        data = bytes(serialize_message(m))
        ref = deserialize_message(data, JointState)
        expected = (ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec, tuple(ref.name),
                    tuple(ref.position), tuple(ref.velocity), tuple(ref.effort))
        assert decode(data) == expected
        clean = bytes(STORE.serialize_cdr(rosbags_joint_state(expected[0], ref.name, ref.position, ref.velocity,
                                                              ref.effort, ref.header.frame_id), JS))  # what DDS carries
        strict = STORE.deserialize_cdr(clean, JS)
        assert decode(clean) == expected
        assert (tuple(strict.name), tuple(strict.position), tuple(strict.effort)) == \
            (expected[1], expected[2], expected[4])
