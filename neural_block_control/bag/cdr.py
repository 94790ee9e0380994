"""Decoding the run's messages from their CDR bytes (ROS-free).

sensor_msgs/JointState carries almost everything a run publishes (states, commands,
controller signals, step timing, joint_states), so it has a dedicated decoder: struct and
numpy on the bytes, about 3 us a message against 17-19 us for rclpy's or rosbags'
deserializers (a 20 s run has ~90 000 messages). It is also tolerant: rclpy's
`serialize_message` returns buffers with 8 trailing bytes, which a node publishing
serialized bytes puts on the wire, and rosbags' strict size check rejects those. Every other
type goes through rosbags' type store. Tests check the fast decoder against both.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from neural_block_control.bag import msgdefs

JOINT_STATE = "sensor_msgs/msg/JointState"
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_EMPTY = np.zeros(0)


@dataclass
class JointStateData:
    stamp_ns: int
    frame_id: str
    name: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class CdrError(ValueError):
    pass


def stamp_ns(data: bytes) -> int:
    """header.stamp of a message that starts with a std_msgs/Header (or a Clock's time)."""
    if len(data) < 12 or data[1] != 1:
        raise CdrError("not a little-endian CDR message with a header")
    sec, nsec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


class JointStateDecoder:
    """Decodes JointState CDR. The name list of a topic repeats from message to message, so
    decoded names are cached by their bytes (use one decoder per topic)."""

    def __init__(self) -> None:
        self._names: dict[bytes, tuple[str, ...]] = {}
        self._last: tuple[bytes, tuple[str, ...]] | None = None

    def __call__(self, data: bytes) -> JointStateData:
        try:
            return self._decode(data)
        except (struct.error, IndexError, ValueError) as error:
            if isinstance(error, CdrError):
                raise
            raise CdrError(f"truncated or malformed JointState ({len(data)} bytes)") from None

    def _decode(self, data: bytes) -> JointStateData:
        if data[1] != 1:  # big-endian CDR: rare, let rosbags deal with it
            return _via_typestore(data)
        base = 4  # CDR alignment counts from after the encapsulation header
        sec, nsec = _STAMP.unpack_from(data, base)
        pos = base + 8
        (n,) = _U32.unpack_from(data, pos)
        frame_id = data[pos + 4:pos + 4 + max(n - 1, 0)].decode()
        pos += 4 + n
        pos += (-(pos - base)) % 4
        start = pos
        last = self._last
        if last is not None and data.startswith(last[0], start):
            # the same names as the previous message of this topic: skip parsing them
            names = last[1]
            pos = start + len(last[0])
        else:
            (count,) = _U32.unpack_from(data, pos)
            pos += 4
            offsets = []
            for _ in range(count):
                pos += (-(pos - base)) % 4
                (n,) = _U32.unpack_from(data, pos)
                offsets.append((pos + 4, pos + 4 + max(n - 1, 0)))
                pos += 4 + n
            key = data[start:pos]
            names = self._names.get(key)
            if names is None:
                names = tuple(data[a:b].decode() for a, b in offsets)
                if len(self._names) < 4096:
                    self._names[key] = names
            self._last = (key, names)
        arrays = []
        for _ in range(3):
            pos += (-(pos - base)) % 4
            (n,) = _U32.unpack_from(data, pos)
            pos += 4
            if n == 0:
                arrays.append(_EMPTY)
                continue
            pos += (-(pos - base)) % 8
            end = pos + 8 * n
            if end > len(data):
                raise CdrError("JointState array runs past the end of the message")
            arrays.append(np.frombuffer(data, dtype="<f8", count=n, offset=pos))
            pos = end
        return JointStateData(sec * 1_000_000_000 + nsec, frame_id, names, *arrays)


def _via_typestore(data: bytes) -> JointStateData:
    msg = deserialize(data, JOINT_STATE)
    stamp = msg.header.stamp
    return JointStateData(stamp.sec * 1_000_000_000 + stamp.nanosec, msg.header.frame_id,
                          tuple(msg.name), np.asarray(msg.position, float),
                          np.asarray(msg.velocity, float), np.asarray(msg.effort, float))


def deserialize(data: bytes, msgtype: str) -> Any:
    """Any type, through rosbags' type store (definitions from msgdefs)."""
    msgtype = msgdefs.normalize(msgtype)
    store = msgdefs.typestore()
    if msgtype not in store.types:
        msgdefs.definition(msgtype)  # loads it from its .msg file when it is installed
    return store.deserialize_cdr(data, msgtype)
