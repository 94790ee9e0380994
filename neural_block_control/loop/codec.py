"""CDR encoding and decoding of the loop's hot messages, for raw subscriptions and publishing
serialized messages (both are rclpy API: `create_subscription(..., raw=True)` hands the
callback the CDR bytes, `publisher.publish(bytes)` sends them as they are).

Why: on this 2-core machine a message costs about 90 us of CPU per hop with rclpy's
conversion between Python objects and C structures, about 55 us as bytes; a lockstep sample
moves a dozen messages. Only the types and fields of docs/ros_interface.md are covered:

    sensor_msgs/JointState          encode_joint_state / decode_joint_state
    trajectory_msgs/JointTrajectory encode_trajectory / decode_trajectory_positions
    rosgraph_msgs/Clock             encode_clock / decode_clock

Layout: the 4-byte encapsulation header (CDR little endian, 00 01 00 00), then XCDR1 with
each primitive aligned to its size relative to the end of the encapsulation header; strings
as uint32 length including the NUL, bytes, NUL. test/test_wire.py checks both directions
against rclpy.serialization (the bytes differ only in padding, which rclpy leaves
uninitialised).
"""
from __future__ import annotations

import struct
from typing import Sequence

HEADER = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_I32U32 = struct.Struct("<iI")
NS = 1_000_000_000


def _pad(length: int, align: int) -> int:
    """Bytes of padding before a field of alignment `align` at payload offset `length`."""
    return -length % align


def _string(out: bytearray, text: str) -> None:
    out += b"\x00" * _pad(len(out) - 4, 4)
    data = text.encode()
    out += _U32.pack(len(data) + 1)
    out += data
    out += b"\x00"


def _doubles(out: bytearray, values: Sequence[float]) -> None:
    out += b"\x00" * _pad(len(out) - 4, 4)
    out += _U32.pack(len(values))
    if values:
        out += b"\x00" * _pad(len(out) - 4, 8)
        out += struct.pack(f"<{len(values)}d", *values)


def _header(out: bytearray, stamp_ns: int, frame_id: str = "") -> None:
    sec, nanosec = divmod(int(stamp_ns), NS)
    out += _I32U32.pack(sec, nanosec)
    _string(out, frame_id)


# ------------------------------------------------------------------------------ JointState
def encode_joint_state(stamp_ns: int, names: Sequence[str], position: Sequence[float] = (),
                       velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> bytes:
    out = bytearray(HEADER)
    _header(out, stamp_ns)
    out += b"\x00" * _pad(len(out) - 4, 4)
    out += _U32.pack(len(names))
    for name in names:
        _string(out, name)
    _doubles(out, position)
    _doubles(out, velocity)
    _doubles(out, effort)
    return bytes(out)


class JointStateTemplate:
    """Fast encoder for JointStates with fixed names and only `position` filled (the named
    vectors controller_signals and step_timing): apart from the stamp and the values, the
    bytes are the same every time."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(names)
        n = len(self.names)
        sample = encode_joint_state(0, self.names, [0.0] * n)
        self._middle = sample[12:len(sample) - 8 * n - 8]  # frame_id, names, position length
        self._tail = sample[len(sample) - 8:]               # empty velocity and effort
        self._values = struct.Struct(f"<{n}d")

    def encode(self, stamp_ns: int, values: Sequence[float]) -> bytes:
        if len(values) != len(self.names):
            raise ValueError(f"{len(values)} values for {len(self.names)} names")
        return b"".join((HEADER, _I32U32.pack(*divmod(int(stamp_ns), NS)), self._middle,
                         self._values.pack(*values), self._tail))


def _read_string(data: bytes, pos: int) -> tuple[str, int]:
    pos += _pad(pos - 4, 4)
    (length,) = _U32.unpack_from(data, pos)
    pos += 4
    return data[pos:pos + length - 1].decode(), pos + length


def _read_strings(data: bytes, pos: int) -> tuple[list[str], int]:
    """A sequence<string> at pos (already aligned to 4)."""
    (count,) = _U32.unpack_from(data, pos)
    pos += 4
    names = []
    for _ in range(count):
        name, pos = _read_string(data, pos)
        names.append(name)
    return names, pos


def _read_doubles(data: bytes, pos: int) -> tuple[tuple[float, ...], int]:
    pos += _pad(pos - 4, 4)
    (count,) = _U32.unpack_from(data, pos)
    pos += 4
    if not count:
        return (), pos
    pos += _pad(pos - 4, 8)
    return struct.unpack_from(f"<{count}d", data, pos), pos + 8 * count


def _read_header(data: bytes) -> tuple[int, int]:
    """(stamp_ns, position after the header) of a message that starts with std_msgs/Header."""
    if data[:2] != b"\x00\x01":
        raise ValueError("not a little-endian CDR message")
    sec, nanosec = _I32U32.unpack_from(data, 4)
    _, pos = _read_string(data, 12)
    return sec * NS + nanosec, pos


def decode_joint_state(data: bytes) -> tuple[int, list[str], tuple[float, ...], tuple[float, ...],
                                             tuple[float, ...]]:
    """(stamp_ns, names, position, velocity, effort)."""
    stamp, pos = _read_header(data)
    pos += _pad(pos - 4, 4)
    names, pos = _read_strings(data, pos)
    position, pos = _read_doubles(data, pos)
    velocity, pos = _read_doubles(data, pos)
    effort, pos = _read_doubles(data, pos)
    return stamp, names, position, velocity, effort


# ------------------------------------------------------------------------------ JointTrajectory
def encode_trajectory(stamp_ns: int, joint: str, positions: Sequence[float], velocities: Sequence[float],
                      accelerations: Sequence[float], period_ns: int) -> bytes:
    """One joint's preview window: point i = (positions[i], velocities[i], accelerations[i]) at
    time_from_start i * period_ns; effort empty."""
    out = bytearray(HEADER)
    _header(out, stamp_ns)
    out += b"\x00" * _pad(len(out) - 4, 4)
    out += _U32.pack(1)
    _string(out, joint)
    out += b"\x00" * _pad(len(out) - 4, 4)
    out += _U32.pack(len(positions))
    for i, (p, v, a) in enumerate(zip(positions, velocities, accelerations)):
        _doubles(out, (p,))
        _doubles(out, (v,))
        _doubles(out, (a,))
        _doubles(out, ())
        out += b"\x00" * _pad(len(out) - 4, 4)
        out += _I32U32.pack(*divmod(i * period_ns, NS))
    return bytes(out)


def decode_trajectory_positions(data: bytes) -> tuple[int, list[str], list[tuple[float, float, float]]]:
    """(stamp_ns, joint_names, [(position, velocity, acceleration) of the first joint per
    point]); NaN-free zeros for an empty velocity or acceleration field."""
    stamp, pos = _read_header(data)
    pos += _pad(pos - 4, 4)
    names, pos = _read_strings(data, pos)
    pos += _pad(pos - 4, 4)
    (points,) = _U32.unpack_from(data, pos)
    pos += 4
    out = []
    for _ in range(points):
        p, pos = _read_doubles(data, pos)
        v, pos = _read_doubles(data, pos)
        a, pos = _read_doubles(data, pos)
        _, pos = _read_doubles(data, pos)
        pos += _pad(pos - 4, 4) + 8  # time_from_start
        out.append((p[0] if p else float("nan"), v[0] if v else 0.0, a[0] if a else 0.0))
    return stamp, names, out


# ------------------------------------------------------------------------------ Clock
_CLOCK = struct.Struct("<4siI")


def encode_clock(stamp_ns: int) -> bytes:
    sec, nanosec = divmod(int(stamp_ns), NS)
    return _CLOCK.pack(HEADER, sec, nanosec)


def decode_clock(data: bytes) -> int:
    _, sec, nanosec = _CLOCK.unpack_from(data)
    return sec * NS + nanosec
