"""The UDP drive protocol (docs/hardware_bridge.md, "UDP drive protocol"): the wire format
between a bridge's UdpDrive backend (loop/udp_drive.py) and a drive (loop/drive_emulator.py
is the simulated one). ROS-free; the template for a driver of one's own motor controllers.

Every field is little-endian; times are integer nanoseconds, angles rad, velocities rad/s,
torques N m, impulses N m s. One datagram is one packet:

    command (host -> drive), 24 + 8 n bytes
      0  2s   magic b"ND"
      2  u8   version (VERSION)
      3  u8   type = COMMAND
      4  u8   n, the number of joints
      5  u8   flags: ENABLE (apply the torques), RESET (clear a latched fault)
      6  u16  reserved, 0
      8  u32  session: the host's random id, fixed for the life of its process
      12 u32  seq: the host's packet counter (serial-number arithmetic, wraps)
      16 u64  host_time_ns: the host's steady clock when sent (echoed back)
      24 f64  tau[n]

    state (drive -> host), 40 + 32 n bytes
      0  2s   magic b"ND"
      2  u8   version
      3  u8   type = STATE
      4  u8   n
      5  u8   status: DISABLED, ENABLED or FAULT (the drive's watchdog latched)
      6  u16  reserved, 0
      8  u32  session: the session of the newest accepted command (0: none yet)
      12 u32  seq: the drive's state counter
      16 u32  ack: seq of the newest accepted command
      20 u32  watchdog_trips: how often the drive's watchdog has latched so far
      24 u64  drive_time_ns: servo cycles since the drive started x the servo period
      32 u64  echo_host_time_ns: host_time_ns of the newest accepted command
      40 per joint, 32 bytes: q f64, dq f64, tau f64 (applied over the last servo cycle),
                              impulse f64 (the integral of the applied torque since start)

Rules. A packet of another magic, version, type or size is refused (ProtocolError) and
counted; so is a command with the wrong n or a non-finite torque. Sequence numbers: a
packet whose seq is not newer than the newest accepted one of its session is a duplicate
or arrived out of order and is ignored (counted); a command of another session starts that
session (a restarted host). A state's values are not judged here: a non-finite position or
velocity (a failed encoder) is the host's safety layer's to judge (loop/safety.py: damping).
The drive's watchdog: no accepted command for `watchdog_s`
latches FAULT (the drive brakes: tau = -Kd dq, within its limits) until a command with
RESET. The host sends a command at least once per sample (its keep-alive), so the
watchdog trips only when the host or the link is gone. A command without ENABLE disables the
drive: zero torque, and a drive with holding brakes applies them (the host sends such
commands while its bridge is braked, loop/udp_drive.py).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import lru_cache

MAGIC = b"ND"
VERSION = 1
COMMAND, STATE = 1, 2
#: command flags
ENABLE, RESET = 0x01, 0x02
#: drive status
DISABLED, ENABLED, FAULT = 0, 1, 2
STATUS_NAMES = {DISABLED: "disabled", ENABLED: "enabled", FAULT: "fault"}
MAX_JOINTS = 64
_COMMAND_HEAD = struct.Struct("<2sBBBBHIIQ")       # 24 bytes
_STATE_HEAD = struct.Struct("<2sBBBBHIIIIQQ")      # 40 bytes
SEQ_MOD = 1 << 32


class ProtocolError(ValueError):
    """A datagram that is not a valid packet of this protocol."""


@dataclass(frozen=True)
class Command:
    session: int
    seq: int
    host_time_ns: int
    tau: tuple[float, ...]
    flags: int = ENABLE


@dataclass(frozen=True)
class State:
    status: int
    session: int
    seq: int
    ack: int
    watchdog_trips: int
    drive_time_ns: int
    echo_host_time_ns: int
    q: tuple[float, ...]
    dq: tuple[float, ...]
    tau: tuple[float, ...]
    impulse: tuple[float, ...]


def newer(seq: int, than: int) -> bool:
    """seq comes after `than` in serial-number arithmetic (RFC 1982, 32 bits)."""
    return 0 < (seq - than) % SEQ_MOD < SEQ_MOD // 2


@lru_cache(maxsize=8)
def _body(kind: int, n: int) -> struct.Struct:
    return struct.Struct(f"<{n}d" if kind == COMMAND else f"<{4 * n}d")


def command_size(n: int) -> int:
    return _COMMAND_HEAD.size + 8 * n


def state_size(n: int) -> int:
    return _STATE_HEAD.size + 32 * n


def encode_command(c: Command) -> bytes:
    n = len(c.tau)
    if not 1 <= n <= MAX_JOINTS:
        raise ValueError(f"{n} joints: 1 .. {MAX_JOINTS}")
    return (_COMMAND_HEAD.pack(MAGIC, VERSION, COMMAND, n, c.flags, 0, c.session % SEQ_MOD,
                               c.seq % SEQ_MOD, c.host_time_ns)
            + _body(COMMAND, n).pack(*c.tau))


def encode_state(s: State) -> bytes:
    n = len(s.q)
    values = [v for i in range(n) for v in (s.q[i], s.dq[i], s.tau[i], s.impulse[i])]
    return (_STATE_HEAD.pack(MAGIC, VERSION, STATE, n, s.status, 0, s.session, s.seq % SEQ_MOD,
                             s.ack % SEQ_MOD, s.watchdog_trips, s.drive_time_ns, s.echo_host_time_ns)
            + _body(STATE, n).pack(*values))


def _head(data: bytes, head: struct.Struct, kind: int, size) -> tuple:
    if len(data) < head.size:
        raise ProtocolError(f"{len(data)} bytes: shorter than a header ({head.size})")
    fields = head.unpack_from(data)
    magic, version, kind_, n = fields[:4]
    if magic != MAGIC:
        raise ProtocolError(f"magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise ProtocolError(f"version {version}, this side speaks {VERSION}")
    if kind_ != kind:
        raise ProtocolError(f"packet type {kind_}, expected {kind}")
    if not 1 <= n <= MAX_JOINTS or len(data) != size(n):
        raise ProtocolError(f"{len(data)} bytes for n = {n} joints, expected {size(n)}")
    return fields


def decode_command(data: bytes) -> Command:
    _, _, _, n, flags, _, session, seq, host_ns = _head(data, _COMMAND_HEAD, COMMAND, command_size)
    tau = _body(COMMAND, n).unpack_from(data, _COMMAND_HEAD.size)
    if not all(math.isfinite(x) for x in tau):
        raise ProtocolError(f"non-finite torque {list(tau)}")
    return Command(session, seq, host_ns, tau, flags)


def decode_state(data: bytes) -> State:
    fields = _head(data, _STATE_HEAD, STATE, state_size)
    n, status = fields[3], fields[4]
    values = _body(STATE, n).unpack_from(data, _STATE_HEAD.size)
    return State(status, *fields[6:12], values[0::4], values[1::4], values[2::4], values[3::4])
