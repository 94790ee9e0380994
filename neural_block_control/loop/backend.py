"""What a bridge drives: the backend interface (ROS-free), and the simulated arm behind it.

A bridge (docs/hardware_bridge.md, "Bridges and backends") is a node that owns a StepGate
(loop/gate.py), a SafetyLayer (loop/safety.py) and a backend. The backend is the arm as the
bridge sees it:

    read(k)              the measurement at sample instant k: positions, velocities (NaN
                         when not measured) and the torque actually applied over the sample
                         before it (its mean, when the torque switched within it)
    write(joint, tau, t) from time t (s from sample 0 on the backend's clock) the joint's
                         commanded torque is tau; it holds until the next write
    steps_on_demand      True if the backend integrates when asked (a simulator: lockstep
                         is possible); a drive runs on its own clock (realtime only)
    prepare(k)           optional: get instant k's measurement ready ahead (the simulator
                         integrates early; a write that changes that sample undoes it)
    brake(engaged, t)    optional: the bridge's holding-brake demand from time t (loop/safety.py
                         BRAKED: on unless the controllers drive the arm or the layer damps it)
    holding_brake        optional, with brake(): the arm has holding brakes, so the layer's
                         damping ends on them after safety.brake_after (loop/safety.py)
    drain_events()       optional: what the arm did that the bridge should say, as lines of
                         text since the last call (the simulated arm: its end stops' strikes)
    end_stop_strikes     optional: each joint's end-stop strikes so far (the simulated arm;
                         step_timing's `<joint>_end_stop_strikes`)

Only the safety layer's output is written: nothing reaches an actuator around it.
`SimulatedArm` is sim_plant's ArmPlant behind a DelayLine: the simulated drive, whose
commands act `actuation_delay` after they reach it and which holds the previous torque until
then, and, for an arm with holding brakes (`holding_brake`), its brakes: on from the start,
released from the first sample integrated after a release, holding again from
`brake_engage_time` after an engagement (until then the arm moves at the torque written,
zero: a brake takes time to close; docs/hardware_bridge.md, "Holding brakes"), and its end
stops (sim_plant/plant.py: a strike is said through drain_events). A drive
behind a socket or a ros2_control adapter implements the same three members, and its own
brakes.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol, Sequence

from sim_plant.actuator import EPSILON, DelayLine, HoldingBrake
from sim_plant.plant import ArmPlant


class _Ahead(NamedTuple):
    """What a SimulatedArm was before a prepare() integrated ahead: what _undo returns to."""

    q: list[float]
    dq: list[float]
    steps: int                                 # the plant's samples integrated
    delay_line: DelayLine
    k: int
    effort: list[float]
    braked_samples: int
    end_stops: tuple[list[int], list[bool]]    # ArmPlant.end_stop_state()


@dataclass(frozen=True)
class Sample:
    """The measurement at a sample instant (one value per joint)."""

    q: list[float]        # rad (the encoder's reading)
    dq: list[float]       # rad/s; NaN where the backend does not measure it
    effort: list[float]   # N m applied over the previous sample (mean), after clamping
    #: s on the backend's clock at which q was measured (a state's stamp), NaN where it is the
    #: sample instant itself: a velocity not measured is differenced over the time between two
    #: measurements, not over a sample (after a stall the first state read spans the stall)
    time: float = math.nan


class Backend(Protocol):
    """The arm behind a bridge (see the module docstring)."""

    joints: tuple[str, ...]
    effort_limits: tuple[float, ...]
    sample_time: float
    steps_on_demand: bool

    def read(self, k: int) -> Sample: ...

    def write(self, joint: int, tau: float, t: float) -> None: ...


class SimulatedArm:
    """ArmPlant + DelayLine: the simulated drive. read(k) integrates up to instant k."""

    steps_on_demand = True

    def __init__(self, plant: ArmPlant, joints: Sequence[str], effort_limits: Sequence[float],
                 actuation_delay: float = 0.0, *, holding_brake: bool = False,
                 brake_engage_time: float = 0.05) -> None:
        if not (math.isfinite(actuation_delay) and actuation_delay >= 0.0):
            raise ValueError(f"actuation_delay = {actuation_delay!r}: must be a finite number >= 0")
        self.holding_brakes = HoldingBrake(holding_brake, brake_engage_time)   # a sample that starts while they hold is held
        self.braked_samples = 0            # samples integrated on the brakes
        self.plant = plant
        self.joints = tuple(joints)
        self.effort_limits = tuple(float(x) for x in effort_limits)
        if len(self.effort_limits) != len(self.joints):
            raise ValueError(f"{len(self.effort_limits)} effort limits for {len(self.joints)} joints")
        self.sample_time = plant.sample_time
        self.actuation_delay = float(actuation_delay)
        self.delay_line = DelayLine(len(self.joints), self.sample_time)
        self._k = 0
        self._effort = [0.0] * len(self.joints)
        self._ahead: _Ahead | None = None   # the state before a prepare(), to return to
        self.undone = 0                    # integrations ahead that a later write undid

    @property
    def holding_brake(self) -> bool:
        """The arm has holding brakes (BridgeCore ends the layer's damping on them)."""
        return self.holding_brakes.fitted

    def brake(self, engaged: bool, t: float) -> None:
        """The bridge asks for the holding brakes at t (its state entered or left BRAKED): a
        release acts from the next sample integrated, an engagement from t + brake_engage_time
        (sim_plant.actuator.HoldingBrake). Nothing without holding brakes."""
        if engaged:
            self.holding_brakes.engage(t)
        else:
            self.holding_brakes.release()

    @property
    def end_stop_strikes(self) -> tuple[int, ...]:
        """Each joint's end-stop strikes in the samples read (not in one integrated ahead)."""
        return tuple(self._ahead.end_stops[0] if self._ahead is not None else self.plant.end_stop_strikes)

    def drain_events(self) -> list[str]:
        """What the simulated arm did that a bridge should say: its end stops' strikes, of the
        samples read (not of one integrated ahead, which a late command may still undo)."""
        return self.plant.drain_end_stop_events(None if self._ahead is None else self._ahead.steps)

    def _integrate(self) -> None:
        """Sample self._k with the delay line's torques: on the brakes if it starts when they
        hold, else the physics."""
        plant, segments = self.plant, self.delay_line.segments(self._k * self.sample_time)
        if self.holding_brakes.holds(self._k * self.sample_time):
            self._effort = plant.hold(segments).tolist()
            self.braked_samples += 1
        else:
            self._effort = plant.step_piecewise(segments).tolist()
        self._k += 1

    def write(self, joint: int, tau: float, t: float) -> None:
        """The command reaches the drive at t and acts actuation_delay later (a sample
        integrated ahead that it acts in is integrated again)."""
        act_at = t + self.actuation_delay
        if self._ahead is not None and act_at < self._k * self.sample_time - EPSILON:
            self._undo()
        self.delay_line.push(joint, act_at, tau)

    def read(self, k: int) -> Sample:
        """Integrate every sample before instant k (piecewise torque from the delay line;
        one segment is ArmPlant.step bit for bit) and measure."""
        if k < self._k and self._ahead is not None:
            self._undo()  # integrated ahead further than asked
        if k < self._k:
            raise ValueError(f"read({k}): the arm is at sample {self._k} already")
        self._ahead = None
        while self._k < k:
            self._integrate()
        q, dq = self.plant.measured()
        return Sample(q, dq, list(self._effort))

    def prepare(self, k: int) -> None:
        """Integrate up to instant k ahead of time (realtime: once the current sample's
        commands are all in), so that read(k) at the instant only measures, as a drive
        does; a write that acts before k makes read() integrate again, so the physics is
        unchanged."""
        if self._ahead is not None or k <= self._k:
            return
        plant = self.plant
        self._ahead = _Ahead(plant.q.tolist(), plant.dq.tolist(), plant.steps, _clone(self.delay_line),
                             self._k, self._effort, self.braked_samples, plant.end_stop_state())
        while self._k < k:
            self._integrate()

    def _undo(self) -> None:
        ahead = self._ahead
        assert ahead is not None
        self.plant.reset(ahead.q, ahead.dq)
        self.plant.steps = ahead.steps
        self.plant.restore_end_stop_state(ahead.end_stops)
        self.delay_line, self._k, self._effort = ahead.delay_line, ahead.k, ahead.effort
        self.braked_samples = ahead.braked_samples
        self._ahead = None
        self.undone += 1


def _clone(line: DelayLine) -> DelayLine:
    """A copy of the delay line to return to: its lists (per joint: held torques, queues of
    immutable entries) copied, which costs a tenth of copy.deepcopy; anything else it might
    hold is deep-copied."""
    twin = copy.copy(line)
    for name, value in vars(line).items():
        if isinstance(value, list) and all(isinstance(v, (list, float, int)) for v in value):
            setattr(twin, name, [list(v) if isinstance(v, list) else v for v in value])
        elif not isinstance(value, (bool, int, float, str, tuple)):
            return copy.deepcopy(line)
    return twin
