"""The CDR codec of the loop's messages, from bytes to values and back (ROS-free).

The one place where the project turns message bytes into values: the nodes (raw
subscriptions: `create_subscription(..., raw=True)` hands the callback the CDR bytes,
`publisher.publish(bytes)` sends them as they are), the bag loader and the run monitor all
decode here. Only the types and fields of docs/ros_interface.md are covered:

    sensor_msgs/JointState          encode_joint_state, JointStateTemplate / decode_joint_state,
                                    JointStateDecoder -> JointStateData
    trajectory_msgs/JointTrajectory encode_trajectory / decode_trajectory -> TrajectoryData
    rosgraph_msgs/Clock             encode_clock / decode_clock -> stamp (ns)
    std_msgs/String                 decode_string -> text (a bag's /plant_sim/safety_state)

Why hand-written: about 2 us a JointState against 5-20 us for rosbags' deserializer and
14-16 us for rclpy's, 30 us a 23-point window against 106 and 153 us (measured on this
2-core machine, loaded); a lockstep sample moves a dozen messages, and a bag of a 20 s run
holds tens of thousands.

Layout: the 4-byte encapsulation header, then XCDR1 with each primitive aligned to its size
relative to the end of that header; strings as uint32 length including the NUL, bytes, NUL.
The encoders write little-endian CDR (00 01 00 00). The decoders read little- and big-endian
CDR (00 01 / 00 00: the byte order of a foreign DDS is decoded, not refused) and refuse
everything else by raising CodecError, a ValueError saying what was wrong: another
encapsulation (XCDR2, parameter lists), a truncated message, a sequence or string that runs
past the end, a string without its NUL or not UTF-8, a nanosec field of 10^9 or more.
Trailing bytes after the last field are ignored (rclpy's `serialize_message` buffer has
some, and a node publishing it puts them on the wire). Values are not judged here: NaN is a
value; what a non-finite or implausible one means is the controllers' business.

test/test_codec.py checks both directions against rosbags (unit layer) and rclpy (ros layer);
test/test_codec_fuzz.py feeds the decoders random and mutated bytes (docs/robustness.md).
"""
from __future__ import annotations

import math
import struct
from typing import NamedTuple, Sequence

HEADER = b"\x00\x01\x00\x00"
NS = 1_000_000_000
_U32 = struct.Struct("<I")
_I32U32 = struct.Struct("<iI")


class CodecError(ValueError):
    """Bytes that are not a well-formed message of the expected type; the text says what was
    wrong. A ValueError, so that code catching ValueError catches it too."""


class JointStateData(NamedTuple):
    """A decoded sensor_msgs/JointState (header.frame_id is checked, not kept). A tuple, so
    `stamp_ns, names, position, velocity, effort = decode_joint_state(data)` works."""

    stamp_ns: int
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class TrajectoryData(NamedTuple):
    """A decoded trajectory_msgs/JointTrajectory, per point the first joint's values (the
    loop's windows name one joint, docs/ros_interface.md): position NaN when a point has
    none, velocity and acceleration 0.0 when it has none."""

    stamp_ns: int
    joint_names: tuple[str, ...]
    positions: tuple[float, ...]
    velocities: tuple[float, ...]
    accelerations: tuple[float, ...]
    time_from_start_ns: tuple[int, ...]


# ------------------------------------------------------------------------------ encoding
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


#: one JointTrajectoryPoint with one value in each of positions, velocities, accelerations
#: and no effort (counts 1, 1, 1, 0, then time_from_start), by the payload offset it starts at
#: mod 8 (a double is 8-aligned): at 0 every count is followed by 4 bytes of padding (60
#: bytes); at 4 the first is not (56 bytes); either way the next point starts at 4 mod 8
_POINT = {0: struct.Struct("<I4xdI4xdI4xdIiI"), 4: struct.Struct("<IdI4xdI4xdIiI")}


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
        out += _POINT[(len(out) - 4) % 8].pack(1, p, 1, v, 1, a, 0, *divmod(i * period_ns, NS))
    return bytes(out)


_CLOCK = struct.Struct("<4siI")


def encode_clock(stamp_ns: int) -> bytes:
    sec, nanosec = divmod(int(stamp_ns), NS)
    return _CLOCK.pack(HEADER, sec, nanosec)


# ------------------------------------------------------------------------------ decoding
class _Order:
    """The struct formats of one byte order, and its double-array formats by length."""

    __slots__ = ("u32", "time", "double", "doubles", "prefix")

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.u32 = struct.Struct(prefix + "I").unpack_from
        self.time = struct.Struct(prefix + "iI").unpack_from
        self.double = struct.Struct(prefix + "d").unpack_from
        self.doubles: dict[int, struct.Struct] = {}

    def unpack_doubles(self, data: bytes, pos: int, count: int) -> tuple[float, ...]:
        fmt = self.doubles.get(count)
        if fmt is None:
            fmt = struct.Struct(f"{self.prefix}{count}d")
            if count <= 256:
                self.doubles[count] = fmt
        return fmt.unpack_from(data, pos)


_LITTLE, _BIG = _Order("<"), _Order(">")
_EMPTY: tuple[float, ...] = ()


def _order(data: bytes, what: str) -> _Order:
    if len(data) < 4:
        raise CodecError(f"{what}: {len(data)} bytes, shorter than the encapsulation header")
    if data[0] == 0 and data[1] == 1:
        return _LITTLE
    if data[0] == 0 and data[1] == 0:
        return _BIG
    raise CodecError(f"{what}: encapsulation {bytes(data[:2]).hex()} is not plain CDR (00 00 or 00 01)")


def _time(order: _Order, data: bytes, pos: int, what: str) -> int:
    """builtin_interfaces/Time (or Duration) at pos (aligned to 4) as nanoseconds."""
    if pos + 8 > len(data):
        raise CodecError(f"{what}: truncated at its time field ({len(data)} bytes)")
    sec, nanosec = order.time(data, pos)
    if nanosec >= NS:
        raise CodecError(f"{what}: nanosec {nanosec} is not below 10^9")
    return sec * NS + nanosec


def _read_u32(order: _Order, data: bytes, pos: int, what: str, field: str) -> tuple[int, int]:
    """A length field (uint32, aligned to 4) at pos: (value, position after it)."""
    pos += -pos % 4
    if pos + 4 > len(data):
        raise CodecError(f"{what}: truncated at {field} ({len(data)} bytes)")
    return order.u32(data, pos)[0], pos + 4


def _read_string(order: _Order, data: bytes, pos: int, what: str) -> tuple[str, int]:
    length, pos = _read_u32(order, data, pos, what, "a string length")
    end = pos + length
    if end > len(data):
        raise CodecError(f"{what}: a string of {length} bytes runs past the end ({len(data)} bytes)")
    if length == 0:  # not conforming, but what Fast CDR reads as ""
        return "", pos
    if data[end - 1] != 0:
        raise CodecError(f"{what}: a string is not NUL-terminated")
    try:
        return data[pos:end - 1].decode(), end
    except UnicodeDecodeError:
        raise CodecError(f"{what}: a string is not UTF-8") from None


def _read_count(order: _Order, data: bytes, pos: int, item_size: int, what: str) -> tuple[int, int]:
    """A sequence length at pos: (count, position after it); refused when `count` items of
    at least `item_size` bytes cannot fit in what is left."""
    count, pos = _read_u32(order, data, pos, what, "a sequence length")
    if count * item_size > len(data) - pos:
        raise CodecError(f"{what}: a sequence of {count} runs past the end ({len(data)} bytes)")
    return count, pos


def _read_doubles(order: _Order, data: bytes, pos: int, what: str) -> tuple[tuple[float, ...], int]:
    count, pos = _read_count(order, data, pos, 8, what)
    if not count:
        return _EMPTY, pos
    pos += (4 - pos) % 8  # doubles align to 8 relative to the end of the 4-byte header
    end = pos + 8 * count
    if end > len(data):
        raise CodecError(f"{what}: {count} doubles run past the end ({len(data)} bytes)")
    return order.unpack_doubles(data, pos, count), end


def _read_strings(order: _Order, data: bytes, pos: int, what: str) -> tuple[tuple[str, ...], int]:
    count, pos = _read_count(order, data, pos, 4, what)
    names = []
    for _ in range(count):
        name, pos = _read_string(order, data, pos, what)
        names.append(name)
    return tuple(names), pos


def _bytes(data: bytes) -> bytes:
    """rclpy and the bag readers give bytes; a memoryview or bytearray is copied once."""
    return data if type(data) is bytes else bytes(data)


class JointStateDecoder:
    """Decodes sensor_msgs/JointState. The name list of a topic repeats from message to
    message, so the names of the previous message are kept with their bytes and reused when
    the next message has the same bytes there (one decoder per topic is fastest; any mix of
    topics is still decoded right)."""

    __slots__ = ("_last",)
    WHAT = "JointState"

    def __init__(self) -> None:
        # (byte order, bytes of the name sequence, names); the first matches no message
        self._last: tuple[_Order | None, bytes, tuple[str, ...]] = (None, b"", ())

    def __call__(self, data: bytes) -> JointStateData:
        data = _bytes(data)
        what = self.WHAT
        order = _order(data, what)
        stamp = _time(order, data, 4, what)
        if data.startswith(b"\x00", 16) and order.u32(data, 12)[0] == 1:
            pos = 20  # frame_id "" (every message of the loop): checked here, not kept
        else:
            _, pos = _read_string(order, data, 12, what)
            pos += -pos % 4
        last_order, key, names = self._last
        if last_order is order and data.startswith(key, pos):  # the names of the previous message
            pos += len(key)
        else:
            start = pos
            names, pos = _read_strings(order, data, pos, what)
            self._last = (order, data[start:pos], names)
        # position, velocity, effort: _read_doubles, inlined (the loader decodes ~10^5 of these)
        size = len(data)
        u32 = order.u32
        arrays = []
        for _ in range(3):
            pos += -pos % 4
            if pos + 4 > size:
                raise CodecError(f"{what}: truncated at a sequence length ({size} bytes)")
            (count,) = u32(data, pos)
            pos += 4
            if not count:
                arrays.append(_EMPTY)
                continue
            pos += (4 - pos) % 8
            end = pos + 8 * count
            if end > size:
                raise CodecError(f"{what}: {count} doubles run past the end ({size} bytes)")
            arrays.append(order.unpack_doubles(data, pos, count))
            pos = end
        return JointStateData(stamp, names, *arrays)


_joint_state = JointStateDecoder()


def decode_joint_state(data: bytes) -> JointStateData:
    """A sensor_msgs/JointState from its CDR bytes; CodecError when they are not one."""
    return _joint_state(data)


def decode_trajectory(data: bytes) -> TrajectoryData:
    """A trajectory_msgs/JointTrajectory from its CDR bytes (the first joint's values of each
    point, see TrajectoryData); CodecError when they are not one."""
    data = _bytes(data)
    what = "JointTrajectory"
    order = _order(data, what)
    stamp = _time(order, data, 4, what)
    _, pos = _read_string(order, data, 12, what)
    names, pos = _read_strings(order, data, pos, what)
    # a point is at least four sequence lengths and a Duration: 24 bytes
    count, pos = _read_count(order, data, pos, 24, what)
    size = len(data)
    u32, first, time_ = order.u32, order.double, order.time
    nan = math.nan
    positions, velocities, accelerations, offsets = [], [], [], []
    for _ in range(count):  # _read_doubles and _time inlined: a window has tens of points
        for values, empty in ((positions, nan), (velocities, 0.0), (accelerations, 0.0), (None, 0.0)):
            pos += -pos % 4
            if pos + 4 > size:
                raise CodecError(f"{what}: truncated at a sequence length ({size} bytes)")
            (n,) = u32(data, pos)
            pos += 4
            if n:
                pos += (4 - pos) % 8
                end = pos + 8 * n
                if end > size:
                    raise CodecError(f"{what}: {n} doubles run past the end ({size} bytes)")
                if values is not None:
                    values.append(first(data, pos)[0])
                pos = end
            elif values is not None:
                values.append(empty)
        pos += -pos % 4
        if pos + 8 > size:
            raise CodecError(f"{what}: truncated at its time field ({size} bytes)")
        sec, nanosec = time_(data, pos)
        if nanosec >= NS:
            raise CodecError(f"{what}: nanosec {nanosec} is not below 10^9")
        offsets.append(sec * NS + nanosec)
        pos += 8
    return TrajectoryData(stamp, names, tuple(positions), tuple(velocities), tuple(accelerations),
                          tuple(offsets))


def decode_clock(data: bytes) -> int:
    """A rosgraph_msgs/Clock's time in nanoseconds; CodecError when the bytes are not one."""
    data = _bytes(data)
    return _time(_order(data, "Clock"), data, 4, "Clock")


def decode_string(data: bytes) -> str:
    """A std_msgs/String's text; CodecError when the bytes are not one."""
    data = _bytes(data)
    return _read_string(_order(data, "String"), data, 4, "String")[0]


def decode_stamp(data: bytes) -> int:
    """header.stamp of a message that starts with a std_msgs/Header (or a Clock's time), in
    nanoseconds, without decoding the rest."""
    data = _bytes(data)
    return _time(_order(data, "message"), data, 4, "message")
