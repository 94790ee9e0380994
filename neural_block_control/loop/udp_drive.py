"""A bridge backend (loop/backend.py) for a drive over UDP (docs/hardware_bridge.md, "UDP
drive protocol"). ROS-free. The template for a driver of one's own motor controllers: the
bridge node, its gate and its safety layer stay as they are; only this class knows the wire.

    write(joint, tau, t)  sends a command packet with every joint's newest torque at once
    read(k)               drains the socket, keeps the newest state packet, and sends the held
                          command again (the keep-alive the drive's watchdog needs: a host
                          that is alive sends at least once per sample)

The measurement at k is the newest state the drive has sent; the effort is the mean applied
torque between the states read at k - 1 and k (from the impulses the drive integrates), so a
torque that switched inside the sample shows as its mean, as on the simulated arm. A mean
beyond an effort limit (an impulse counter that jumped) is not passed on: the state's own
torque of its last servo cycle is, counted `efforts_implausible`. The drive
runs on its own clock (steps_on_demand False: realtime only).

Health (`fault()`): no state for `state_timeout` s, or the drive reports FAULT (its own
watchdog latched): the bridge node disarms its safety layer, says why, and calls
`on_fault()`, after which nothing is sent: the drive's own watchdog then latches FAULT and
brakes (tau = -Kd dq from its own encoders). The bridge cannot damp an arm it cannot see,
and zero-torque keep-alives would keep the drive enabled, the arm undamped (on a vertical
arm, falling). `reset()` sends RESET with the next commands, and sending again (the node
calls it on an arm request).

Holding brakes (`holding_brake`, the bridge's `drive.holding_brake`): while the bridge's state
is BRAKED (loop/safety.py: disarmed, armed and waiting, stopped), `brake()` takes ENABLE off
the commands, so the drive disables and applies its brakes (a disarm, an E-stop, the stop
after damping); they are released with the first commands once the bridge is active. Without
it, every command carries ENABLE and a disarmed bridge's keep-alives hold the drive enabled at
zero torque: what a drive without brakes needs, and on a geared vertical arm a fall.
"""
from __future__ import annotations

import math
import os
import socket
import time
from typing import Sequence

from neural_block_control.core.guards import within_torque_limit
from neural_block_control.loop import drive_protocol as proto
from neural_block_control.loop.backend import Sample

NAN = math.nan
#: after reset(), a FAULT the drive still reports is the one being reset, for this long (s)
RESET_GRACE_S = 0.2


class DriveUnavailable(RuntimeError):
    """No state packet from the drive within the connect timeout."""


class UdpDrive:
    steps_on_demand = False

    def __init__(self, joints: Sequence[str], effort_limits: Sequence[float], sample_time: float,
                 address: tuple[str, int], *, state_timeout: float = 0.02, session: int | None = None,
                 holding_brake: bool = False) -> None:
        self.joints = tuple(joints)
        self.effort_limits = tuple(float(x) for x in effort_limits)
        self.sample_time = float(sample_time)
        self.address = address
        self.state_timeout = float(state_timeout)
        self.session = session if session is not None else int.from_bytes(os.urandom(4), "little") or 1
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("0.0.0.0" if address[0] not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
        self.sock.connect(address)
        self.sock.setblocking(False)
        self.tau = [0.0] * len(self.joints)
        self.seq = 0
        # connect() sends RESET alone (a new session clears an old one's fault, and the drive
        # stays disabled: its watchdog runs only once enabled); read/write add ENABLE
        self.flags = proto.RESET
        self._reset_at = time.perf_counter()
        self.state: proto.State | None = None
        self.silent = False                          # after on_fault(): nothing sent until reset()
        self.holding_brake = bool(holding_brake)
        # commands carry ENABLE; with holding brakes not until the bridge releases them (brake())
        self.enable = not self.holding_brake
        self.state_at = 0.0                          # perf_counter of the newest state
        self._used: proto.State | None = None        # the state the previous read returned
        self.counts = {"commands_sent": 0, "states": 0, "states_out_of_order": 0, "states_refused": 0,
                       "reads_without_new_state": 0, "send_errors": 0, "efforts_implausible": 0,
                       "commands_withheld": 0}

    # ---------------------------------------------------------------------------- wire
    def _send(self) -> None:
        if self.silent:
            self.counts["commands_withheld"] += 1
            return
        packet = proto.encode_command(proto.Command(self.session, self.seq, time.perf_counter_ns(),
                                                    tuple(self.tau), self.flags))
        self.seq = (self.seq + 1) % proto.SEQ_MOD
        try:
            self.sock.send(packet)
            self.counts["commands_sent"] += 1
        except OSError:  # the drive's port is closed (ICMP refused): the fault check reports it
            self.counts["send_errors"] += 1

    def poll(self) -> None:
        """Take every datagram waiting on the socket; keep the newest state."""
        while True:
            try:
                data = self.sock.recv(4096)
            except BlockingIOError:
                return
            except OSError:   # ICMP port unreachable from an earlier send
                self.counts["send_errors"] += 1
                continue
            try:
                state = proto.decode_state(data)
            except proto.ProtocolError:
                self.counts["states_refused"] += 1
                continue
            if len(state.q) != len(self.joints):
                self.counts["states_refused"] += 1
                continue
            if self.state is not None and not proto.newer(state.seq, self.state.seq):
                self.counts["states_out_of_order"] += 1
                continue
            self.state, self.state_at = state, time.perf_counter()
            self.counts["states"] += 1
            if state.status != proto.FAULT and state.session == self.session:
                self.flags &= ~proto.RESET

    def connect(self, timeout: float = 5.0) -> proto.State:
        """Send keep-alives (zero torque) until the drive answers; DriveUnavailable if not."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._send()
            time.sleep(0.01)
            self.poll()
            if self.state is not None and self.state.session == self.session:
                return self.state
        raise DriveUnavailable(f"no state from the drive at {self.address[0]}:{self.address[1]} within {timeout} s")

    # ---------------------------------------------------------------------------- backend
    def write(self, joint: int, tau: float, t: float) -> None:
        self._enable_flag()
        self.tau[joint] = float(tau)
        self._send()

    def brake(self, engaged: bool, t: float) -> None:
        """The bridge's brake demand (module docstring); nothing without holding brakes. A
        release goes out at once, with the torques just written."""
        if not self.holding_brake or self.enable == (not engaged):
            return
        self.enable = not engaged
        self._enable_flag()
        if self.enable:
            self._send()

    def _enable_flag(self) -> None:
        self.flags = self.flags | proto.ENABLE if self.enable else self.flags & ~proto.ENABLE

    def read(self, k: int) -> Sample:
        self.poll()
        self._enable_flag()
        self._send()   # keep-alive: the held command, once per sample
        s = self.state
        if s is None:
            n = len(self.joints)
            return Sample([NAN] * n, [NAN] * n, [0.0] * n)
        used = self._used
        if used is None or used is s or s.drive_time_ns <= used.drive_time_ns:
            if used is s:
                self.counts["reads_without_new_state"] += 1
            effort = list(s.tau)
        else:
            dt = (s.drive_time_ns - used.drive_time_ns) * 1e-9
            effort = [(b - a) / dt for a, b in zip(used.impulse, s.impulse)]
            # a drive clamps its torque, so a mean beyond a limit is a counter that jumped (or
            # was reset): the torque of the last servo cycle is what is known then
            if not all(within_torque_limit(e, lim) for e, lim in zip(effort, self.effort_limits)):
                self.counts["efforts_implausible"] += 1
                effort = list(s.tau)
        self._used = s
        return Sample(list(s.q), list(s.dq), effort, time=s.drive_time_ns * 1e-9)

    # ---------------------------------------------------------------------------- health
    def fault(self) -> str:
        """Why the drive cannot be trusted now ('' if it can)."""
        if self.state is None:
            return "no state from the drive yet"
        age = time.perf_counter() - self.state_at
        if age > self.state_timeout:
            return f"no state from the drive for {1e3 * age:.1f} ms (limit {1e3 * self.state_timeout:.1f} ms)"
        resetting = self.flags & proto.RESET and time.perf_counter() - self._reset_at < RESET_GRACE_S
        if self.state.status == proto.FAULT and not resetting:
            return f"the drive's watchdog latched (trips so far: {self.state.watchdog_trips}); arm again to reset it"
        return ""

    def on_fault(self) -> None:
        """The bridge faulted (fault() said why): send nothing until reset(), so that the
        drive's watchdog latches FAULT and the drive brakes by itself."""
        self.silent = True

    def reset(self) -> None:
        """Clear a latched drive fault with the next commands (and send again)."""
        self.silent = False
        self.flags |= proto.RESET
        self._reset_at = time.perf_counter()

    def close(self) -> None:
        self.sock.close()
