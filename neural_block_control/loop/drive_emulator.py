"""A simulated drive behind a UDP socket (docs/hardware_bridge.md, "UDP drive protocol"):
sim_plant's ArmPlant with a servo cycle of its own, the drive's watchdog, and a lossy link.
ROS-free; `drive_emulator` (app/drive_emulator.py) runs it as a process.

Servo cycle (period P, e.g. 250 us for 4 kHz, much shorter than the loop's T): at each cycle
the drive takes the newest torque it has accepted, clamps it to its limits and integrates
the arm over P with it (zero-order hold over the cycle), then sends a state packet. It runs
on its own clock: it never waits for a command. Watchdog: with no accepted command for
`watchdog_s` it latches FAULT and brakes (tau = -Kd dq within its limits: a drive's dynamic
braking) until a command with the RESET flag. A command without ENABLE: zero torque, and
for an arm with holding brakes (`holding_brake`) the brakes: on at power-up, released when
enabled, holding again `brake_engage_time` after the drive is disabled (the arm moves at zero
torque while they close).

The link injects what tc netem would on a real network (not available here): each packet, in
either direction, is lost with probability `loss` and otherwise delayed by `delay` plus a
uniform `jitter` (so packets may be reordered; the sequence numbers take care of that).
An encoder fault (`encoder_fault`: a joint and a time on the drive's clock) makes the drive
report that joint's position and velocity as NaN from then on, as a drive whose encoder
failed does; the arm itself, and the drive's own braking, go on as before. A state outage
(`state_outage`: a start and a length on the drive's clock) loses every state packet in that
span, the commands still getting through: the host cannot see the arm, the drive can. An
encoder glitch (`encoder_glitch`: a joint, a time and an offset) makes that joint's position
read the offset more for GLITCH_S from then on, its velocity as measured: a bit error, which
the host's safety layer must take for no motion of the arm. A velocity glitch
(`velocity_glitch`: a joint, a time and an offset in rad/s) makes that joint's velocity read
the offset more for GLITCH_S, its position as measured: a spike of the drive's velocity
estimate, which the host's safety layer must take for no motion of the arm either. An encoder offset
(`encoder_offset`: a joint and an offset) makes that joint's position read the offset more
all along: a mis-homed encoder, which reads the arm where it is not. An inverted encoder
(`encoder_inverted`: a joint index) reports that joint's position and velocity negated: an
encoder (or a motor) wired the other way round, so that a positive torque moves the joint
negative as the host sees it. A scaled encoder (`encoder_scale`: a joint index and a factor)
reports that joint's position and velocity times the factor: a gear ratio or a decoding off
by it, so that the joint moves 1 / factor as far as the host sees.
"""
from __future__ import annotations

import math
import random
import select
import socket
import time
from dataclasses import dataclass
from typing import Callable, Sequence

from neural_block_control.loop import drive_protocol as proto
from neural_block_control.loop.stamps import period_ns
from sim_plant.actuator import HoldingBrake


@dataclass(frozen=True)
class LinkFaults:
    loss: float = 0.0      # probability a packet is lost
    delay: float = 0.0     # s, one way
    jitter: float = 0.0    # s, uniform in [0, jitter) on top of delay

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"loss = {self.loss!r}: must be in [0, 1)")
        if not (self.delay >= 0.0 and self.jitter >= 0.0 and math.isfinite(self.delay + self.jitter)):
            raise ValueError("delay and jitter must be finite numbers >= 0")


class Link:
    """One direction of the lossy link: put(packet, now), then due(now) hands out what has
    arrived, in order of arrival time."""

    def __init__(self, faults: LinkFaults, rng: random.Random) -> None:
        self.faults, self.rng = faults, rng
        self.queue: list[tuple[float, int, bytes]] = []
        self.lost = 0
        self._n = 0

    def put(self, data: bytes, now: float) -> None:
        f = self.faults
        if f.loss and self.rng.random() < f.loss:
            self.lost += 1
            return
        due = now + f.delay + (self.rng.random() * f.jitter if f.jitter else 0.0)
        self._n += 1
        self.queue.append((due, self._n, data))
        if f.jitter:
            self.queue.sort()

    def due(self, now: float) -> list[bytes]:
        out = []
        while self.queue and self.queue[0][0] <= now:
            out.append(self.queue.pop(0)[2])
        return out


class Plant:
    """What the drive integrates: ArmPlant's step(tau) -> applied and measured() -> (q, dq)."""

    sample_time: float

    def step(self, tau: Sequence[float]) -> Sequence[float]: ...

    def hold(self, segments: Sequence[tuple[float, Sequence[float]]]) -> Sequence[float]: ...

    def measured(self) -> tuple[list[float], list[float]]: ...


#: how long an encoder glitch lasts (s): two of the bridge's samples at 400 Hz, so that the
#: newest state it reads at one of them shows it, whatever the state's rate
GLITCH_S = 0.005


class DriveEmulator:
    """The drive's rules without a socket: receive(command bytes), cycle() -> state bytes."""

    def __init__(self, plant: Plant, effort_limits: Sequence[float], *, watchdog_s: float = 0.05,
                 brake: Sequence[float] = (10.0,), encoder_fault: tuple[int, float] | None = None,
                 encoder_glitch: tuple[int, float, float] | None = None,
                 velocity_glitch: tuple[int, float, float] | None = None,
                 encoder_offset: tuple[int, float] | None = None, encoder_inverted: int | None = None,
                 encoder_scale: tuple[int, float] | None = None,
                 holding_brake: bool = False, brake_engage_time: float = 0.05) -> None:
        self.plant = plant
        self.holding_brakes = HoldingBrake(holding_brake, brake_engage_time)   # on at power-up
        self.braked_cycles = 0
        self.n = len(effort_limits)
        if encoder_fault is not None and not (0 <= encoder_fault[0] < self.n and encoder_fault[1] >= 0.0):
            raise ValueError(f"encoder_fault = {encoder_fault!r}: must be (a joint index below {self.n}, a time >= 0)")
        self.encoder_fault = encoder_fault
        for name, glitch in (("encoder_glitch", encoder_glitch), ("velocity_glitch", velocity_glitch)):
            if glitch is not None and not (0 <= glitch[0] < self.n and glitch[1] >= 0.0 and math.isfinite(glitch[2])):
                raise ValueError(f"{name} = {glitch!r}: must be (a joint index below {self.n}, a time >= 0, "
                                 "a finite offset)")
        self.encoder_glitch = encoder_glitch
        self.velocity_glitch = velocity_glitch
        if encoder_offset is not None and not (0 <= encoder_offset[0] < self.n and math.isfinite(encoder_offset[1])):
            raise ValueError(f"encoder_offset = {encoder_offset!r}: must be (a joint index below {self.n}, "
                             "a finite offset)")
        self.encoder_offset = encoder_offset
        if encoder_inverted is not None and not 0 <= encoder_inverted < self.n:
            raise ValueError(f"encoder_inverted = {encoder_inverted!r}: must be a joint index below {self.n}")
        self.encoder_inverted = encoder_inverted
        if encoder_scale is not None and not (0 <= encoder_scale[0] < self.n and math.isfinite(encoder_scale[1])
                                              and encoder_scale[1] != 0.0):
            raise ValueError(f"encoder_scale = {encoder_scale!r}: must be (a joint index below {self.n}, "
                             "a finite factor other than 0)")
        self.encoder_scale = encoder_scale
        self.limits = tuple(float(x) for x in effort_limits)
        self.period = plant.sample_time
        self.period_ns = period_ns(self.period)
        if not watchdog_s > self.period:
            raise ValueError(f"watchdog_s = {watchdog_s!r}: must exceed the servo period {self.period}")
        self.watchdog_s = float(watchdog_s)
        self.brake = tuple(brake) * self.n if len(brake) == 1 else tuple(brake)
        self.status = proto.DISABLED
        self.session = 0
        self.newest_seq: int | None = None
        self.echo_ns = 0
        self.command = [0.0] * self.n
        self.applied = [0.0] * self.n
        self.impulse = [0.0] * self.n
        self.cycles = 0
        self.state_seq = 0
        self.last_command_cycle: int | None = None
        self.counts = {"commands": 0, "refused": 0, "out_of_order": 0, "watchdog_trips": 0,
                       "resets": 0, "sessions": 0}
        self.events: list[str] = []

    @property
    def time(self) -> float:
        """The drive's clock: s since it started (servo cycles x period)."""
        return self.cycles * self.period

    def receive(self, data: bytes) -> bool:
        """A datagram from the host; True if it was accepted as the newest command."""
        try:
            c = proto.decode_command(data)
        except proto.ProtocolError as error:
            self.counts["refused"] += 1
            if self.counts["refused"] == 1:
                self.events.append(f"refused a packet: {error}")
            return False
        if len(c.tau) != self.n:
            self.counts["refused"] += 1
            self.events.append(f"refused a command for {len(c.tau)} joints (this drive has {self.n})")
            return False
        if c.session != self.session or self.newest_seq is None:
            self.counts["sessions"] += 1
            self.events.append(f"host session {c.session:#010x} (seq {c.seq})")
            self.session = c.session
        elif not proto.newer(c.seq, self.newest_seq):
            self.counts["out_of_order"] += 1
            return False
        self.newest_seq, self.echo_ns = c.seq, c.host_time_ns
        self.last_command_cycle = self.cycles
        self.counts["commands"] += 1
        if c.flags & proto.RESET and self.status == proto.FAULT:
            self.counts["resets"] += 1
            self.events.append("fault reset by the host")
            self._set_status(proto.DISABLED)
        if self.status != proto.FAULT:
            self._set_status(proto.ENABLED if c.flags & proto.ENABLE else proto.DISABLED)
        self.command = [min(lim, max(-lim, t)) for t, lim in zip(c.tau, self.limits)]
        return True

    def _set_status(self, status: int) -> None:
        """Enabled releases the holding brakes; disabled starts closing them."""
        if status != self.status:
            if status == proto.ENABLED:
                self.holding_brakes.release()
            elif status == proto.DISABLED:
                self.holding_brakes.engage(self.time)
        self.status = status

    def _torque(self) -> list[float]:
        if self.status == proto.ENABLED:
            return list(self.command)
        if self.status == proto.FAULT:
            _, dq = self.plant.measured()
            return [min(lim, max(-lim, -kd * v)) for kd, v, lim in zip(self.brake, dq, self.limits)]
        return [0.0] * self.n

    def cycle(self) -> bytes:
        """One servo cycle: the watchdog, the torque held over the cycle, the state packet
        (measured at the cycle's end)."""
        silent = self.last_command_cycle is None or \
            (self.cycles - self.last_command_cycle) * self.period > self.watchdog_s
        if self.status == proto.ENABLED and silent:
            self.status = proto.FAULT
            self.counts["watchdog_trips"] += 1
            self.events.append(f"watchdog: no command for {self.watchdog_s} s: braking (latched)")
        tau = self._torque()
        if self.status == proto.DISABLED and self.holding_brakes.holds(self.time):
            self.applied = [float(x) for x in self.plant.hold([(0.0, tau)])]   # on the brakes
            self.braked_cycles += 1
        else:
            self.applied = [float(x) for x in self.plant.step(tau)]
            self.events += self.plant.drain_end_stop_events()   # the emulated arm at its end stops
        for i, t in enumerate(self.applied):
            self.impulse[i] += t * self.period
        self.cycles += 1
        self.state_seq = (self.state_seq + 1) % proto.SEQ_MOD
        q, dq = self._encoders(*self.plant.measured())
        return proto.encode_state(proto.State(
            self.status, self.session, self.state_seq, self.newest_seq or 0,
            self.counts["watchdog_trips"], self.cycles * self.period_ns, self.echo_ns,
            q, dq, tuple(self.applied), tuple(self.impulse)))

    def _encoders(self, q: Sequence[float], dq: Sequence[float]) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """What the encoders report of the arm's (q, dq) now, with their faults (module text),
        in this order: failed (NaN from then on), a glitch (of the position or the velocity),
        scaled, an offset, inverted."""
        q, dq = list(q), list(dq)
        fault, offset, inverted = self.encoder_fault, self.encoder_offset, self.encoder_inverted
        if fault is not None and self.time >= fault[1]:
            q[fault[0]] = dq[fault[0]] = math.nan
        for glitch, reading in ((self.encoder_glitch, q), (self.velocity_glitch, dq)):
            if glitch is not None and glitch[1] <= self.time < glitch[1] + GLITCH_S:
                reading[glitch[0]] += glitch[2]
        if self.encoder_scale is not None:
            i, factor = self.encoder_scale
            q[i], dq[i] = factor * q[i], factor * dq[i]
        if offset is not None:
            q[offset[0]] += offset[1]
        if inverted is not None:
            q[inverted], dq[inverted] = -q[inverted], -dq[inverted]
        return tuple(q), tuple(dq)


def serve(drive: DriveEmulator, sock: socket.socket, *, faults: LinkFaults = LinkFaults(),
          seed: int = 0, state_every: int = 1, duration: float = 0.0,
          state_outage: tuple[float, float] | None = None,
          stop: Callable[[], bool] = lambda: False, log: Callable[[str], None] = print) -> dict[str, int]:
    """Run the drive on `sock` (bound) until `stop()` or `duration` s (0: forever): the servo
    cycles on the steady clock (several back to back after a stall: the arm follows the
    wall clock), each fed with the commands that have arrived through the link. Replies go
    to the address of the newest command; none during `state_outage` (start, length on the
    drive's clock). Returns the counts."""
    rng = random.Random(seed)
    inbound, outbound = Link(faults, rng), Link(faults, rng)
    sock.setblocking(False)
    peer = None
    P = drive.period
    t0 = time.perf_counter()
    late = lost_states = 0
    outage = (state_outage[0], state_outage[0] + state_outage[1]) if state_outage else None
    while not stop() and not (duration and drive.time >= duration):
        due = t0 + (drive.cycles + 1) * P
        now = time.perf_counter()
        if due > now:
            select.select([sock], [], [], due - now)   # wakes early for a datagram
        while True:  # the network card's buffer, into the link
            try:
                data, peer_ = sock.recvfrom(2048)
            except BlockingIOError:
                break
            peer = peer_
            inbound.put(data, time.perf_counter() - t0)
        now = time.perf_counter()
        if now < due:
            continue
        if now - due > P:
            late += 1
        for data in inbound.due(now - t0):
            drive.receive(data)
        state = drive.cycle()
        if outage is not None and outage[0] <= drive.time < outage[1]:
            lost_states += 1
        elif drive.cycles % state_every == 0:
            outbound.put(state, now - t0)
        for data in outbound.due(now - t0):
            if peer is not None:
                try:
                    sock.sendto(data, peer)
                except OSError:
                    pass
        for event in drive.events:
            log(f"drive: {event}")
        drive.events.clear()
    return {**drive.counts, "cycles": drive.cycles, "late_cycles": late,
            "lost_inbound": inbound.lost, "lost_outbound": outbound.lost, "states_in_outage": lost_states}
