"""The plant side of the loop without ROS: gate, safety layer and backend put together. A
bridge node (nodes/bridge_node.py) only moves bytes between topics and this class, so every
bridge follows one implementation of the contract (docs/hardware_bridge.md).

Times (`now`) are seconds from sample 0's instant on the bridge's steady clock. The
backend's clock is the same in realtime; in lockstep it is simulated time: a command for
sample k reaches the backend at k T (the loop took no simulated time to compute it).

lockstep: `on_command` returns True when the current sample's commands are all in; then
`advance()` integrates it and measures the next sample.
realtime: `tick(now)` integrates every sample whose period has ended by `now` (several after
a stall: the arm never waits), each with the torques written during it, from when they came.

The held start (realtime over a simulator, armed at the start): before its clock runs, the
bridge holds sample 0 until every joint's controller has answered one publication of it
within the watchdog's span (`holds_start`, `on_start_command`, `restart_answers`): an answer
proves the whole path, the joint's state to its controller and its reference window to it,
where the start check on the graph sees only endpoints, and its promptness that the
controller is not stalled (a participant that joins stalls the others while they discover
it: one such stall, 0.25 s, began with the clock and disarmed the arm). A controller whose
windows did not reach it yet (DDS matching under load) then holds sample 0, not the running
arm: no trajectory runs on meanwhile and no law winds up. Its answers are checked as any
command and not applied; the clock starts from a new sample 0, which the controllers answer
again from their caches. A bridge to hardware starts its clock at once
(its drive needs the keep-alive); there the safety layer's armed wait is bounded instead
(safety.arm_periods).
"""
from __future__ import annotations

import dataclasses
import struct
from dataclasses import dataclass
from typing import Sequence

from neural_block_control.loop import codec as wire
from neural_block_control.loop.backend import Backend, Sample
from neural_block_control.loop.gate import ACCEPTED, DUPLICATE, Row, StepGate
from neural_block_control.loop.safety import ARMED, BRAKED, SafetyConfig, SafetyLayer, Writes
from neural_block_control.loop.stamps import sample_index

#: what a malformed CDR message raises in the decoders (truncated: struct.error or
#: IndexError; a foreign encapsulation or bad UTF-8: ValueError)
DECODE_ERRORS = (ValueError, struct.error, IndexError)


@dataclass(frozen=True)
class Step:
    """One integrated sample: its timing row and the measurement at the next instant."""

    row: Row
    sample: Sample          # at the next instant, after the safety layer acted on it
    safety_state: float     # the state the sample ended in (loop/safety.py STATE_CODES)
    refused: int            # refused commands so far
    clamped: int            # clamped commands so far
    end_stops: tuple[int, ...] = ()   # each joint's end-stop strikes so far (a backend with stops)


class BridgeCore:
    """Gate + safety layer + backend, for lockstep (`advance`) or realtime (`tick`)."""

    def __init__(self, backend: Backend, safety: SafetyConfig, *, realtime: bool) -> None:
        if not realtime and not backend.steps_on_demand:
            raise ValueError("lockstep needs a backend that steps on demand (a simulator)")
        if tuple(safety.joints) != tuple(backend.joints):
            raise ValueError(f"safety joints {list(safety.joints)} differ from the backend's {list(backend.joints)}")
        self.backend = backend
        self.realtime = realtime
        self.joints = tuple(backend.joints)
        self.gate = StepGate(len(self.joints), backend.sample_time, realtime=realtime,
                             max_age=safety.watchdog_periods)
        self._brake = getattr(backend, "brake", None)
        if self._brake is not None and getattr(backend, "holding_brake", False):
            # the arm's brakes are the backend's to know: its damping ends on them (safety.brake_after)
            safety = dataclasses.replace(safety, holding_brake=True)
        self.safety = SafetyLayer(safety)
        self.sample: Sample | None = None
        self._prepare = getattr(backend, "prepare", None)
        self._backend_events = getattr(backend, "drain_events", None)
        #: the backend counts end-stop strikes (the simulated arm): each Step says them
        self.has_end_stops = hasattr(backend, "end_stop_strikes")
        self._braked: bool | None = None   # what the backend was last told
        self._unanswered: set[int] = set()  # the held start: the joints sample 0 waits for

    # ---------------------------------------------------------------------------- time
    def backend_time(self, now: float) -> float:
        """Where `now` is on the backend's clock (lockstep: the current sample instant)."""
        return now if self.realtime else self.gate.instant()

    def _write(self, writes: Writes, t: float) -> None:
        for joint, tau in writes:
            self.backend.write(joint, tau, t)
        self._follow_brakes(t)

    def _follow_brakes(self, t: float) -> None:
        """Tell a backend with holding brakes when the layer's state enters or leaves BRAKED."""
        if self._brake is not None:
            engaged = self.safety.state in BRAKED
            if engaged != self._braked:
                self._braked = engaged
                self._brake(engaged, t)

    # ---------------------------------------------------------------------------- start
    def start(self, *, arm: bool = False) -> Sample:
        """Sample 0's measurement (to publish); arm first if asked (simulation's auto_arm)."""
        if arm:
            self.safety.arm("auto_arm (simulation)")
        self.sample = self.backend.read(0)
        self._write(self.safety.on_sample(0, self.sample.q, self.sample.dq, time=self.sample.time), 0.0)
        return self.sample

    def holds_start(self) -> bool:
        """Whether the start is held (realtime over a simulator, armed at the start); from
        the call on, sample 0 waits for every joint's answer (on_start_command)."""
        held = self.realtime and self.backend.steps_on_demand and self.safety.state == ARMED
        if held:
            self.restart_answers()
        return held

    def waiting_at_start(self) -> list[int]:
        """The joints whose answer to sample 0 the held start still waits for."""
        return sorted(self._unanswered)

    def restart_answers(self) -> None:
        """Sample 0 goes out again (the held start): every joint is to answer this publication."""
        self._unanswered = set(range(len(self.joints)))

    def on_start_command(self, joint: int, data: bytes, now: float) -> bool:
        """A command's bytes at `now` while the start is held: a valid one for sample 0
        (checked as any command: a bad one is refused and counted) answers the newest
        publication of it if it came within the watchdog's span of it, and is not applied.
        True once every joint has answered it: the clock may start."""
        decoded = self._decode(joint, data)
        if decoded is None or self.safety.check(joint, decoded[1], decoded[2]) is None:
            return False
        ns = decoded[0]
        if ns != 0:
            self.safety.refuse("future" if ns > 0 else "stale", joint, f"stamp {ns} ns while sample 0 is held")
            return False
        if now - self.gate.republished_at <= self.safety.config.watchdog_periods * self.gate.sample_time:
            self._unanswered.discard(joint)
        return not self._unanswered

    # ---------------------------------------------------------------------------- commands
    def _decode(self, joint: int, data: bytes) -> tuple[int, Sequence[str], Sequence[float]] | None:
        """A command's (stamp, names, efforts), or None: bytes that are no JointState are
        refused (`malformed`) and counted, never raised."""
        try:
            ns, names, _, _, efforts = wire.decode_joint_state(data)
        except DECODE_ERRORS as error:
            self.safety.refuse("malformed", joint, f"{type(error).__name__}: {error}")
            return None
        return ns, names, efforts

    def on_command(self, joint: int, data: bytes, now: float) -> bool:
        """A command's CDR bytes on `joint`'s topic, received at `now`; True when lockstep's
        current sample is complete. Never raises on bad bytes (refused, counted)."""
        decoded = self._decode(joint, data)
        return decoded is not None and self.on_decoded(joint, *decoded, now)

    def on_decoded(self, joint: int, ns: int, names: Sequence[str], efforts: Sequence[float], now: float) -> bool:
        """A decoded command (stamp, names, efforts) on `joint`'s topic, as `on_command`: the
        in-process loop (app/simulate.py) hands its controllers' torques in here, so its
        plant side is the bridges' own."""
        safety = self.safety
        value = safety.check(joint, names, efforts)
        if value is None:
            return False
        verdict = self.gate.classify(joint, ns, now)
        if verdict not in ACCEPTED:
            if verdict == DUPLICATE:
                safety.tally("duplicates")
            else:
                k = sample_index(ns, self.gate.t_ns)
                safety.refuse(verdict, joint, f"stamp {ns} ns (sample {k}), current sample {self.gate.k}")
            return False
        writes = safety.apply(joint, sample_index(ns, self.gate.t_ns), value)
        if writes:   # (armed -> active writes every joint's first command: the brakes follow)
            self._write(writes, self.backend_time(now))
        if not self.realtime:
            return self.gate.complete()
        if self.gate.complete() and self._prepare is not None:
            self._prepare(self.gate.k + 1)  # the sample's torques are known unless more come
        return False

    # ---------------------------------------------------------------------------- samples
    def advance(self, published: bool = True) -> Step:
        """Close the current sample, integrate it, measure the next instant (and let the
        safety layer act on it: watchdog, damping, soft limits). published=False: the
        closed sample's state never went out (a realtime catch-up)."""
        safety = self.safety
        # the sample's record: the safety state it ended in (a latch at the next instant
        # belongs to the next sample, whose torque it sets)
        ended_in = (safety.code, safety.refused, safety.count("clamped"))
        row = self.gate.close()
        k = self.gate.k
        sample = self.backend.read(k)
        self.sample = sample
        self._write(safety.on_sample(k, sample.q, sample.dq, published, sample.time), self.gate.instant(k))
        strikes = self.backend.end_stop_strikes if self.has_end_stops else ()  # type: ignore[attr-defined]
        return Step(row, sample, *ended_in, strikes)

    def tick(self, now: float, last: int | None = None) -> list[Step]:
        """Realtime: integrate every sample that has ended by `now` (none if the current one
        has not), up to sample instant `last` at most."""
        steps: list[Step] = []
        while self.gate.ended(now) and (last is None or self.gate.k < last):
            steps.append(self.advance(published=not steps))
        return steps

    def drain_backend_events(self) -> list[str]:
        """What the backend said since the last call (the simulated arm's end-stop strikes)."""
        return self._backend_events() if self._backend_events is not None else []

    # ---------------------------------------------------------------------------- arming
    def arm(self, why: str = "arm request") -> tuple[bool, str]:
        return self.safety.arm(why)

    def disarm(self, now: float, why: str = "disarm request") -> None:
        self._write(self.safety.disarm(why), self.backend_time(now))

    def emergency_stop(self, engaged: bool, now: float) -> None:
        self._write(self.safety.emergency_stop(engaged), self.backend_time(now))
