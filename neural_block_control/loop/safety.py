"""The safety layer between the controllers' commands and an actuator (docs/hardware_bridge.md,
"Safety layer"). ROS-free; every bridge has one, so nothing reaches a motor without it.

States of the arm (one for all joints: a joint that loses its controller is coupled to the
others through the dynamics, so the whole arm goes to the safe state):

    disarmed  zero torque; commands refused. The start state, and after ~/disarm or the
              E-stop (with estop_damping, the E-stop takes a driven arm to damping
              instead). Left only by an arm request (arm()).
    armed     zero torque until every joint has sent a valid command (each one's newest
              is kept), then all of them act at once: active. A joint that has sent none
              (or is not measured) after `arm_periods` published samples disarms the arm,
              naming it: meanwhile the trajectories run on and the laws that are up wind up
              against an arm that does not follow, and the arm would meet both at once.
    active    valid commands are applied (clamped, the optional rate limit, then the soft
              limits and the safety controller's braking toward them, last). The
              watchdog runs: a joint without a valid command for `watchdog_periods` whole
              periods (samples whose state went out) latches damping. Only a command at most
              `watchdog_max_lag` samples old when it arrives feeds it: an older one still
              acts (counted `lagging`), but a controller steadily later than that is taken
              for a dead one, since its torques answer states that are gone. The hard bound
              latches damping too for a joint whose newest command is WATCHDOG_HARD_FACTOR
              x watchdog_periods samples old on the arm's clock once two published states
              went unanswered (a bridge that stalls
              and catches up again and again must not stretch the time a dead controller's
              torque acts; one stall, after which the controllers answer, does not trip it).
              A joint braked at its effort limit that speeds up all the same, WRONG_WAY_SAMPLES
              samples in a row, is driven the wrong way (its encoder or motor wired the
              other way round): stopped at once, since damping would drive it on too.
              A backend that did not renew its state (the same time on its clock) on more
              than unrenewed_share of the last RENEWAL_WINDOW published samples is slower than
              the loop: damping (and arming is refused), since every controller here answers
              one new state per sample.
    damping   latched: tau = -Kd dq per joint, |tau| <= damping_limit; commands refused.
              Kd is capped so that the sampled damper overshoots no joint and reverses no
              mode of the coupled arm anywhere in its range (SafetyConfig.mobility).
              Once every joint has been still (|dq| < still_velocity) for still_periods
              samples: stopped. An arm with holding brakes (`holding_brake`, its backend's)
              is stopped after `brake_after` s of damping too, still or not: damping holds
              no gravity, and a loaded arm sinks through it (the UR5 at home: its shoulder
              2.9 rad in the 4.8 s damping took to find it still). Latched also from active
              when a joint chatters: at its torque limit, saturated on chatter_share of the
              last chatter_window samples, its sign reversing chatter_reversals times; or
              anywhere in its range, its torque varying by chatter_variation effort limits
              over those samples (ChatterWatch).
    stopped   latched: zero torque (an arm with holding brakes on them: BRAKED). Re-armed
              only on request.

What a measurement must be: a finite position, and a finite velocity or NaN (not measured:
differenced from the positions, over the time between two stamped states), within
IMPLAUSIBLE_FACTOR (4) times the joint's velocity_max: the velocity measured, and, between
states the backend stamps (a drive's, ros2_control's; after a stall the time it took is
known), the position's step. A joint without both (an encoder or a drive that reports NaN
or inf, or a motion no arm makes: counted `implausible` too) is `unmeasured` for that sample,
counted per joint: active, it latches damping
at once (the arm's state is unknown, so are the controllers' answers to it, and no soft
limit can be judged); armed, the arm does not go active; in damping that joint gets zero
torque (a damper with no velocity has nothing to act on: -Kd NaN must not become the
damping bound) and the arm is not still.

What a command must be, in this order (the first failure is the one counted): bytes that
decode (`malformed`), name = [this joint] (`wrong_joint`: an empty or missing name is no
joint), exactly one effort (`no_effort`), a finite one (`non_finite`); then the stamp rules of
loop/gate.py; then the state: `while_disarmed`, `while_latched`. An applied command is clamped
to the effort limit exactly as sim_plant.plant.ArmPlant clips (counted `clamped`), so a valid
command is never changed and lockstep over DDS stays equal to the in-process run.

Every transition is an event (logged once by the node, counted `to_<state>`); the first
refusal of each kind is an event too, later ones are summed up by `refusal_summary()`.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence

import numpy as np

INF = math.inf
DISARMED, ARMED, ACTIVE, DAMPING, STOPPED = "disarmed", "armed", "active", "damping", "stopped"
STATES = (DISARMED, ARMED, ACTIVE, DAMPING, STOPPED)
#: the number a state has on /plant_sim/step_timing (`safety_state`)
STATE_CODES = {state: float(code) for code, state in enumerate(STATES)}


def state_name(code: float) -> str:
    """The state a step_timing `safety_state` code stands for (the code itself as text when it
    is none: NaN, out of range)."""
    return STATES[int(code)] if math.isfinite(code) and 0 <= code < len(STATES) else str(code)


#: the states in which the arm takes the controllers' commands (armed: is about to). In any
#: other a controller is suspended (follow_arm) and a trajectory stands (hold_trajectory): a
#: law that ran on against an arm that did not follow would meet it, when armed, with a
#: wound-up state and a reference that moved on (docs/hardware_bridge.md, "Re-arming")
TAKES_COMMANDS = (ARMED, ACTIVE)
#: the states in which an arm with holding brakes has them on: no controller torque reaches
#: the joints (disarmed, armed and waiting for every joint's first command, stopped); released
#: while the controllers drive the arm or the layer damps it
BRAKED = (DISARMED, ARMED, STOPPED)
#: refusal reasons of the command's content and the arm's state (the stamp's are gate's)
CONTENT_REASONS = ("malformed", "wrong_joint", "no_effort", "non_finite")
STATE_REASONS = ("while_disarmed", "while_latched")

Writes = list[tuple[int, float]]
#: the largest Kd T / J the damping is given (J: the joint's least inertia over its range): the
#: sampled damper then takes at most half a joint's velocity per sample and never reverses it
DAMPING_SHARE = 0.5
#: the largest share of the coupled arm: lambda_max(T Kd^1/2 M(q)^-1 Kd^1/2) at any posture. At
#: 1 a mode of the arm loses all its velocity in a sample; above it the sampled damper reverses
#: the mode each sample, and above 2 it pumps it up against the damping bound
MODE_SHARE = 1.0
#: the largest k_position T the safety controller is given: the velocity it allows toward a
#: soft limit then closes at most the distance left in one sample
POSITION_SHARE = 1.0
#: the watchdog's hard bound, in multiples of watchdog_periods, on the arm's own clock: a
#: joint's newest command this many samples old latches damping at the next published sample
#: left unanswered, even if the bridge's stalls kept most of those states from going out
WATCHDOG_HARD_FACTOR = 4
#: what SafetyConfig.unguarded names a joint for lacking, and the parameters that give it; the
#: first two leave nothing between a torque and the joint's hard stops
UNGUARDED = {
    "position range": "safety.position_min/max",
    "velocity limit": "safety.velocity_max",
    "safety controller": "safety.k_velocity, k_position, soft_lower/upper_limit",
    "inertias": "the arm's URDF (urdf_path or robot_description), whose inertias cap safety.damping "
                "and k_velocity",
}
#: a torque at this share of the effort limit or more counts as saturated (ChatterWatch)
SATURATED_SHARE = 0.98
#: the most a torque that goes one way within its limits (-limit .. +limit) varies by, in
#: effort limits: ChatterWatch's variation rule must ask for more
MONOTONE_VARIATION = 2.0
#: a measured velocity beyond this many times the joint's velocity_max is no motion of the
#: arm but a drive or an encoder gone wrong (an overflowed counter, a bit error): the joint is
#: unmeasured for that sample. (The safety controller would answer it with up to k_velocity
#: times it, its whole effort limit, for as long as it lasts.)
IMPLAUSIBLE_FACTOR = 4.0
#: an active joint whose torque has braked it at its effort limit (SATURATED_SHARE) for this
#: many samples in a row while it sped up each sample, faster than WRONG_WAY_SPEED (a state not
#: renewed, the same velocity again, neither counts nor breaks the row), is driven
#: the wrong way: its encoder or its motor counts the other way round, so every torque meant to
#: slow it (the controllers', the safety controller's, the damping's) speeds it up. The arm is
#: stopped (zero torque) at once, not damped (SafetyLayer._wrong_way).
WRONG_WAY_SAMPLES = 8
WRONG_WAY_SPEED = 0.1   # rad/s
#: the published samples over which SafetyConfig.unrenewed_share is judged: a backend that did
#: not renew its measurement (its time unchanged) on more than that share of them is slower
#: than the loop, whose every controller answers one new state per sample
RENEWAL_WINDOW = 40
#: what to do about a backend slower than the loop (SafetyLayer._slow)
SLOW_REMEDY = ("every controller here answers one new state per sample: give the drive a state rate "
               "of several times the loop's (or one synchronized with it), or run the loop at the "
               "drive's rate with gains made for it (docs/hardware_bridge.md, \"The drive's state rate\")")
#: what to check when a joint was driven the wrong way
WRONG_WAY_REMEDY = ("a positive torque must move the joint positive: check its encoder's and its motor's "
                    "directions (or a load heavier than its effort limit holds), then arm")
#: what to do about a joint measured outside its range (SafetyLayer.arm, the armed wait)
OUTSIDE_REMEDY = "move it inside by hand, or check the encoder's offset, then arm"


def safety_controller_bounds(q: float, dq: float, effort_limit: float, velocity_max: float, k_position: float,
                             k_velocity: float, soft_lower: float, soft_upper: float) -> tuple[float, float]:
    """The torque interval the safety controller allows a joint at position q and velocity dq
    (the URDF's <safety_controller>; ros_control's effort soft limits, docs/hardware_bridge.md,
    "Safety layer"): the velocity allowed toward a soft limit falls with the distance to it
    (k_position), and a torque that would exceed that velocity is bounded to one that brakes
    the joint toward it (k_velocity). The effort limit where the rule is off (k_velocity 0) or
    the joint is not measured (the unmeasured rule latches damping)."""
    limit = effort_limit
    if k_velocity == 0.0 or not math.isfinite(q + dq):
        return -limit, limit
    if k_position > 0.0:
        v_lo = min(velocity_max, max(-velocity_max, -k_position * (q - soft_lower)))
        v_hi = min(velocity_max, max(-velocity_max, -k_position * (q - soft_upper)))
    else:
        v_lo, v_hi = -velocity_max, velocity_max
    return (min(limit, max(-limit, -k_velocity * (dq - v_lo))),
            min(limit, max(-limit, -k_velocity * (dq - v_hi))))


class Suspendable(Protocol):
    """What follow_arm needs of a controller (core.controllers.JointController)."""

    suspended: str

    def suspend(self, why: str) -> None: ...

    def resume(self) -> None: ...


def follow_arm(controller: Suspendable, state: str) -> bool:
    """Suspend `controller` while the arm is in a state that does not take commands, resume
    it when the arm does again (TAKES_COMMANDS); True when this changed whether it is
    suspended. A state that is not one of STATES is no news."""
    if state in TAKES_COMMANDS:
        if controller.suspended:
            controller.resume()
            return True
        return False
    if state not in STATES:
        return False
    changed = not controller.suspended
    controller.suspend(f"the arm is {state}: its bridge does not take commands")
    return changed


class Holdable(Protocol):
    """What hold_trajectory needs (core.references.TrajectoryClock)."""

    def hold(self, k: int) -> None: ...

    def run(self, k: int) -> None: ...


def hold_trajectory(clock: Holdable, state: str, k: int) -> None:
    """A reference generator's trajectory stands from sample k on while the arm takes no
    commands and goes on when it does again (as follow_arm suspends the controllers)."""
    if state in TAKES_COMMANDS:
        clock.run(k)
    elif state in STATES:
        clock.hold(k)


class EmergencyStopFeed:
    """Which messages of the E-stop topic count. A bridge reads the topic twice: volatile, so
    that any publisher matches (`ros2 topic pub`), and transient local, so that a latched
    publisher's state reaches a bridge started after it was engaged (else a bridge restarted
    while a supervisor's soft E-stop is engaged could be armed). A latched publisher's
    messages then arrive on both, and not always in order; a message is known by its
    publisher's source timestamp and sequence number:
      - one already taken (its copy on the other subscription) is dropped;
      - a release older than the newest message taken is dropped (a late copy of an
        earlier `false` cannot undo a newer `true`);
      - an engagement is never dropped but as a copy: between publishers with skewed clocks
        the E-stop errs on the stopped side."""

    def __init__(self, remember: int = 64) -> None:
        self._seen: deque[tuple[int, int]] = deque(maxlen=remember)
        self._newest = -1

    def take(self, engaged: bool, source_ns: int, sequence: int) -> bool:
        """Whether this message (its state, source timestamp and sequence number) is acted on."""
        identity = (int(source_ns), int(sequence))
        if identity in self._seen:
            return False
        self._seen.append(identity)
        if not engaged and source_ns < self._newest:
            return False
        self._newest = max(self._newest, int(source_ns))
        return True


def _per_joint(name: str, values: Sequence[float], n: int) -> tuple[float, ...]:
    """One value for every joint, or one per joint."""
    values = tuple(float(v) for v in values)
    if len(values) == 1:
        return values * n
    if len(values) != n:
        raise ValueError(f"{name} = {list(values)}: give one value for all {n} joints or one per joint")
    return values


@dataclass(frozen=True)
class SafetyConfig:
    """Limits and gains of the safety layer; sequences hold one value for all joints or one
    per joint (docs/hardware_bridge.md lists the parameters these come from)."""

    joints: tuple[str, ...]
    effort_limit: tuple[float, ...]
    sample_time: float
    watchdog_periods: int = 10
    watchdog_max_lag: int = 1                      # samples: older commands act, unwatched
    arm_periods: int = 40                          # published samples armed before a silent joint disarms
    damping: Sequence[float] = (10.0,)             # Kd, N m s/rad
    damping_limit: Sequence[float] = (INF,)        # |tau| in damping, N m (also <= effort_limit)
    still_velocity: float = 0.05                   # rad/s
    still_periods: int = 20
    holding_brake: bool = False                    # the arm has holding brakes (its backend says)
    brake_after: float = 0.05                      # s of damping before such an arm is stopped
    estop_damping: bool = False                    # the E-stop damps a moving arm first (category 1)
    position_min: Sequence[float] = (-INF,)        # soft limits, rad
    position_max: Sequence[float] = (INF,)
    velocity_max: Sequence[float] = (INF,)         # rad/s
    soft_lower_limit: Sequence[float] = (-INF,)    # the safety controller (safety_controller_bounds), rad
    soft_upper_limit: Sequence[float] = (INF,)
    k_position: Sequence[float] = (0.0,)           # 1/s, 0: no position part
    k_velocity: Sequence[float] = (0.0,)           # N m s/rad, 0: off
    torque_rate_limit: float = 0.0                 # N m/s, 0: off
    chatter_window: int = 40                       # samples, 0: off (ChatterWatch)
    chatter_share: float = 0.5                     # of them saturated ...
    chatter_reversals: int = 2                     # ... with this many sign reversals: damping
    chatter_variation: float = 16.0                # effort limits the torque varies by over the window, 0: off
    unrenewed_share: float = 0.25                  # of RENEWAL_WINDOW published samples not renewed, 0: off
    #: M(q)^-1 over the arm's range (ArmModel.mobility_over; empty: unknown), caps Kd
    mobility: Sequence[Any] = field(default=(), repr=False, compare=False)
    #: each joint's inertia 1 / (M^-1)_ii at a posture (ArmModel.joint_inertia; None: unknown):
    #: caps k_velocity at every measurement, where the arm is
    inertia_at: Callable[[Sequence[float]], Sequence[float]] | None = field(default=None, repr=False,
                                                                            compare=False)
    #: the soft limits given beyond the robot's own range or rated velocity and set to its own
    #: (factory.safety_config), one line each, for the log
    tightened: Sequence[str] = field(default=(), repr=False, compare=False)
    per_joint: dict[str, tuple[float, ...]] = field(init=False, repr=False, compare=False)
    #: each joint's least inertia over those postures, 1 / (M^-1)_ii, kg m^2 (empty: unknown): the
    #: damping's cap (k_velocity's is the first posture's, home)
    inertia: tuple[float, ...] = field(init=False, repr=False, compare=False)
    #: the gains the joints' inertias lowered, one line each, for the log
    capped: tuple[str, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = len(self.joints)
        if n < 1 or not all(isinstance(j, str) and j for j in self.joints):
            raise ValueError(f"joints = {list(self.joints)}: must be non-empty names")
        if len(self.effort_limit) != n or not all(x > 0.0 and math.isfinite(x) for x in self.effort_limit):
            raise ValueError(f"effort_limit = {list(self.effort_limit)}: one finite value > 0 per joint")
        if not (math.isfinite(self.sample_time) and self.sample_time > 0.0):
            raise ValueError(f"sample_time = {self.sample_time!r}: must be > 0")
        if self.watchdog_periods < 1 or self.still_periods < 1 or self.arm_periods < 1:
            raise ValueError("watchdog_periods, still_periods and arm_periods must be >= 1")
        if not 0 <= self.watchdog_max_lag <= self.watchdog_periods:
            raise ValueError(f"watchdog_max_lag = {self.watchdog_max_lag!r}: must be in 0..watchdog_periods "
                             f"({self.watchdog_periods}); older commands are refused as too_old anyway")
        if not (math.isfinite(self.brake_after) and self.brake_after >= 0.0):
            raise ValueError(f"brake_after = {self.brake_after!r}: must be a finite number >= 0")
        if not self.still_velocity > 0.0 or not self.torque_rate_limit >= 0.0:
            raise ValueError("still_velocity must be > 0 and torque_rate_limit >= 0")
        if self.chatter_window < 0 or not 0.0 < self.chatter_share <= 1.0 or self.chatter_reversals < 1:
            raise ValueError("chatter_window must be >= 0 (0: off), chatter_share in (0, 1] and "
                             "chatter_reversals >= 1")
        if not (math.isfinite(self.chatter_variation)
                and (self.chatter_variation == 0.0 or self.chatter_variation > MONOTONE_VARIATION)):
            raise ValueError(f"chatter_variation = {self.chatter_variation!r}: must be 0 (off) or more than "
                             f"{MONOTONE_VARIATION:g} (a torque going one way within its limits varies by that much)")
        if not 0.0 <= self.unrenewed_share < 1.0:
            raise ValueError(f"unrenewed_share = {self.unrenewed_share!r}: must be in [0, 1) (0: off)")
        table = {name: _per_joint(name, getattr(self, name), n)
                 for name in ("damping", "damping_limit", "position_min", "position_max", "velocity_max",
                              "soft_lower_limit", "soft_upper_limit", "k_position", "k_velocity")}
        if any(x < 0.0 for x in table["damping"]) or any(not x > 0.0 for x in table["damping_limit"]):
            raise ValueError("damping must be >= 0 and damping_limit > 0")
        if any(not lo < hi for lo, hi in zip(table["position_min"], table["position_max"])):
            raise ValueError(f"position_min {list(table['position_min'])} must be below "
                             f"position_max {list(table['position_max'])}")
        if any(not v > 0.0 for v in table["velocity_max"]):
            raise ValueError("velocity_max must be > 0")
        if any(not (math.isfinite(k) and k >= 0.0) for k in table["k_position"] + table["k_velocity"]):
            raise ValueError("k_position and k_velocity must be finite and >= 0 (0: off)")
        if any(kp > 0.0 and not lo < hi for kp, lo, hi in
               zip(table["k_position"], table["soft_lower_limit"], table["soft_upper_limit"])):
            raise ValueError(f"soft_lower_limit {list(table['soft_lower_limit'])} must be below "
                             f"soft_upper_limit {list(table['soft_upper_limit'])} where k_position > 0")
        table["damping_limit"] = tuple(min(a, b) for a, b in zip(table["damping_limit"], self.effort_limit))
        capped: list[str] = []
        # the velocity allowed toward a soft limit closes at most the whole distance in a sample:
        # beyond, the sampled position loop overshoots the limit and buzzes about it
        bound = POSITION_SHARE / self.sample_time
        for joint, kp in zip(self.joints, table["k_position"]):
            if kp > bound:
                capped.append(f"{joint}: k_position {kp:g} lowered to {bound:.3g} 1/s, the most a sample of "
                              f"{self.sample_time:g} s takes without overshooting its soft limits")
        table["k_position"] = tuple(min(kp, bound) for kp in table["k_position"])
        inertia: tuple[float, ...] = ()
        if len(self.mobility):
            mobility = np.asarray(self.mobility, dtype=float)
            if mobility.ndim != 3 or mobility.shape[1:] != (n, n) or not np.all(np.isfinite(mobility)):
                raise ValueError(f"mobility: finite {n} x {n} matrices M(q)^-1, one per posture")
            joint_inertia = 1.0 / np.diagonal(mobility, axis1=1, axis2=2)
            inertia = tuple(joint_inertia.min(axis=0).tolist())
            # the watchdog's damper acts alone wherever a fault finds the arm: its gains hold over
            # the whole range, every mode of the coupled arm too. The safety controller's gain
            # bounds a controller's torque (at rest mid-range +-k_velocity v_max): capped over the
            # range it would take the torque a run needs (the Panda's joint 3: 8 of 87 N m), so it
            # is capped at home (the first posture) here, and where the arm is with inertia_at
            table["damping"] = self._cap("damping", table["damping"], inertia, mobility, table["velocity_max"],
                                         capped)
            table["k_velocity"] = self._cap("k_velocity", table["k_velocity"], tuple(joint_inertia[0].tolist()),
                                            None, table["velocity_max"], capped)
        object.__setattr__(self, "per_joint", table)
        object.__setattr__(self, "inertia", inertia)
        object.__setattr__(self, "capped", tuple(capped))

    def _cap(self, key: str, gains: tuple[float, ...], inertia: tuple[float, ...], mobility: np.ndarray | None,
             velocity_max: tuple[float, ...], lines: list[str]) -> tuple[float, ...]:
        """Velocity gains a sampled damper takes without overshooting: each joint's K T / J <=
        DAMPING_SHARE on its inertia J (the least over the range, or at home), then, given M^-1
        over the range, every mode of the coupled arm within MODE_SHARE (all gains scaled
        alike); a line for each gain lowered."""
        T = self.sample_time
        what = "damper" if key == "damping" else "safety controller"
        where = "its least inertia over its range" if mobility is not None else "its inertia at home"
        out = []
        for i, (joint, k, j) in enumerate(zip(self.joints, gains, inertia)):
            bound = DAMPING_SHARE * j / T
            if k > bound:
                line = (f"{joint}: {key} {k:g} lowered to {bound:.3g} N m s/rad, the most {where} "
                        f"({j:.3g} kg m^2) takes at T = {T:g} s without the sampled {what} overshooting")
                at_rest = bound * velocity_max[i]
                if key == "k_velocity" and at_rest < self.effort_limit[i]:
                    line += (f"; at rest mid-range it allows {at_rest:.3g} N m of the "
                             f"{self.effort_limit[i]:g} N m limit (k_velocity x velocity_max)")
                lines.append(line)
            out.append(min(k, bound))
        if mobility is None or not any(out):
            return tuple(out)
        root = np.sqrt(np.asarray(out))
        share = float(np.linalg.eigvalsh(T * root[:, None] * mobility * root[None, :]).max())
        if share > MODE_SHARE:
            scale = MODE_SHARE / share
            lines.append(f"{key} of every joint scaled by {scale:.3g} to {[round(k * scale, 3) for k in out]} "
                         f"N m s/rad: the coupled arm's sampled {what} reached {share:.3g} of a mode's velocity "
                         f"per sample (at most {MODE_SHARE:g}: none reverses)")
            out = [k * scale for k in out]
        return tuple(out)

    def controller_bounds(self, joint: int, q: float, dq: float, k_velocity: float | None = None
                          ) -> tuple[float, float]:
        """The torque interval the safety controller allows `joint` at q, dq
        (safety_controller_bounds with this joint's settings, the inertia cap applied; or
        with `k_velocity`, the posture's: velocity_gains)."""
        t = self.per_joint
        kv = t["k_velocity"][joint] if k_velocity is None else k_velocity
        return safety_controller_bounds(q, dq, self.effort_limit[joint], t["velocity_max"][joint],
                                        t["k_position"][joint], kv,
                                        t["soft_lower_limit"][joint], t["soft_upper_limit"][joint])

    def velocity_gains(self, q: Sequence[float]) -> tuple[float, ...]:
        """The safety controller's k_velocity at posture q: each joint's capped so that K T / J(q)
        <= DAMPING_SHARE on its inertia there. Where the bound binds it is a sampled velocity
        loop of gain K T / J: the Panda's joint 3, stretched out (J 0.019 kg m^2), with the
        URDF's 40 N m s/rad (5.3) ran away to 10 rad/s against a velocity limit of 2.2.
        Without inertia_at, or at a posture not finite: the gains as configured."""
        gains = self.per_joint["k_velocity"]
        if self.inertia_at is None or not all(math.isfinite(x) for x in q):
            return gains
        share = DAMPING_SHARE / self.sample_time
        return tuple(min(k, share * j) for k, j in zip(gains, self.inertia_at(q)))

    def unguarded(self) -> dict[str, list[str]]:
        """What the soft limits leave unguarded: for each kind of UNGUARDED (no finite position
        range, no velocity limit, no safety controller, no inertias to check the velocity gains
        against) the joints without it, kinds with none left out. A bridge to hardware without
        the arm's URDF knows only its parameters."""
        t = self.per_joint
        absent = {
            "position range": lambda i: not (math.isfinite(t["position_min"][i]) and math.isfinite(t["position_max"][i])),
            "velocity limit": lambda i: not math.isfinite(t["velocity_max"][i]),
            "safety controller": lambda i: t["k_velocity"][i] == 0.0,
            "inertias": lambda i: not self.inertia and (t["damping"][i] > 0.0 or t["k_velocity"][i] > 0.0),
        }
        found = {kind: [joint for i, joint in enumerate(self.joints) if absent[kind](i)] for kind in UNGUARDED}
        return {kind: joints for kind, joints in found.items() if joints}


class WindowSum:
    """The sum of the last `size` values added: a sliding window kept as the values come, for
    the rules that judge a window of samples (ChatterWatch's variation, a backend's renewals)."""

    __slots__ = ("values", "total")

    def __init__(self, size: int) -> None:
        self.values: deque[float] = deque(maxlen=size)
        self.total = 0.0

    def __len__(self) -> int:
        return len(self.values)

    def add(self, value: float) -> float:
        """Add the newest value (the oldest leaves a full window); the window's sum."""
        values = self.values
        oldest = values[0] if len(values) == values.maxlen else 0.0
        values.append(value)
        self.total = self.total + value - oldest
        return self.total


class ChatterWatch:
    """A joint whose torque oscillates, by two rules over the last `window` samples.

    - At its limits: saturated (|tau| at SATURATED_SHARE of the limit or more) on at least
      `share` of them, the sign of its saturated torque reversing `reversals` times among them.
      A delay of two samples or more for a while makes the paper's law do so, full torque one
      way then the other (docs/delay.md, "Limits"); a torque saturated one way (a reference the
      arm cannot follow) does not count.
    - Anywhere in its range: its total variation, the sum of |tau(k) - tau(k-1)|, at least
      `variation` effort limits. A torque that goes one way within its limits varies by at
      most MONOTONE_VARIATION, so more is a swing back and forth; gains made for a longer
      delay than the loop's swung 0.4-1.8 limits each sample on the UR5, below saturation on
      most samples, for 10 s before the first rule caught them. Healthy runs vary by at most
      5.7 limits over 40 samples (the excitation scenario; tools/torque_variation.py)."""

    def __init__(self, window: int, share: float, reversals: int, limits: Sequence[float],
                 variation: float = 0.0) -> None:
        self.window, self.reversals = window, reversals
        self.need = max(1, math.ceil(share * window))
        self.limits = tuple(limits)
        self.at = [SATURATED_SHARE * x for x in limits]   # |tau| from which a joint is saturated
        self.swing_at = [variation * x for x in limits] if variation > 0.0 else None   # N m over the window
        self.reset()

    def reset(self) -> None:
        n = len(self.at)
        self.saturated: list[deque[tuple[int, bool]]] = [deque() for _ in range(n)]   # (k, reversed)
        self._reversed = [0] * n
        self._sign = [0] * n
        self._steps = [WindowSum(self.window) for _ in range(n)]   # |tau(k) - tau(k-1)| over the window
        self._last: list[float | None] = [None] * n

    def swing(self, joint: int, tau: float) -> str:
        """The torque in force over the sample just ended; '' or why the joint swings (the
        second rule: off where no variation was given)."""
        if self.swing_at is None:
            return ""
        last, self._last[joint] = self._last[joint], tau
        if last is None:
            return ""
        steps = self._steps[joint]
        total = steps.add(abs(tau - last))
        if total >= self.swing_at[joint]:
            return (f"with its torque varying by {total / self.limits[joint]:.3g} times its effort limit over the "
                    f"last {len(steps)} samples (safety.chatter_variation {self.swing_at[joint] / self.limits[joint]:g})")
        return ""

    def observe(self, joint: int, k: int, tau: float) -> str:
        """The torque in force over sample k; '' or why the joint chatters."""
        ring = self.saturated[joint]
        while ring and ring[0][0] <= k - self.window:
            self._reversed[joint] -= ring.popleft()[1]
        if abs(tau) < self.at[joint]:
            return ""
        sign = 1 if tau > 0.0 else -1
        reversed_ = self._sign[joint] == -sign
        self._sign[joint] = sign
        ring.append((k, reversed_))
        self._reversed[joint] += reversed_
        if len(ring) >= self.need and self._reversed[joint] >= self.reversals:
            return (f"at its torque limit on {len(ring)} of the last {self.window} samples, "
                    f"reversing {self._reversed[joint]} times")
        return ""


class SafetyLayer:
    """Arming, command checks, clamping, soft limits, watchdog and chatter to damping, E-stop;
    counts."""

    def __init__(self, config: SafetyConfig) -> None:
        self.config = config
        n = len(config.joints)
        t = config.per_joint
        self._kd, self._damp_max = t["damping"], t["damping_limit"]
        self._qmin, self._qmax, self._vmax = t["position_min"], t["position_max"], t["velocity_max"]
        self._v_plausible = tuple(IMPLAUSIBLE_FACTOR * v for v in self._vmax)   # inf: no velocity limit
        self._saturated_at = tuple(SATURATED_SHARE * x for x in config.effort_limit)
        self._wrong = [0] * n                # active: samples in a row braked at the limit yet faster
        self._kv = t["k_velocity"]   # 0: no safety controller (config.controller_bounds)
        #: ... capped at the newest measurement's posture (velocity_gains), when a bound first
        #: needs them after it (None: not yet); the configured ones without the arm's model
        self._kv_now: tuple[float, ...] | None = None if config.inertia_at is not None else self._kv
        self._limit = config.effort_limit
        self._rate_step = config.torque_rate_limit * config.sample_time
        self._chatter = (ChatterWatch(config.chatter_window, config.chatter_share, config.chatter_reversals,
                                      config.effort_limit, config.chatter_variation)
                         if config.chatter_window else None)
        self.state = DISARMED
        self.reason = "start"
        self.estop_engaged = False
        self.output = [0.0] * n              # the torque last written per joint
        self.last_k = [-1] * n               # sample answered by the newest applied command
        self.silent = [0] * n                # published samples closed since then (watchdog)
        self._k = 0                          # the current sample (on_sample's)
        self._first: list[tuple[int, float] | None] = [None] * n   # armed: each joint's first command
        self._armed_for = 0                  # armed: published samples since the arming
        self._armed_at = 0                   # ... and the sample it came at (the hard bound)
        self._q: list[float] | None = None   # the newest sample's measurement
        self._dq: list[float] = [0.0] * n    # its velocity (NaN: unmeasured)
        #: each joint's last plausible position, its time on the backend's clock (NaN: not stamped)
        #: and sample: what the next is differenced and judged against
        self._seen_q, self._seen_t, self._seen_k = [math.nan] * n, [math.nan] * n, [0] * n
        #: the newest sample's time on the backend's clock, and the last RENEWAL_WINDOW
        #: published samples that did not renew it (1) or did (0)
        self._time = math.nan
        self._renewals = WindowSum(RENEWAL_WINDOW)
        #: more than this many of them not renewed: slower than the loop (None: off)
        self._unrenewed_max = (math.floor(config.unrenewed_share * RENEWAL_WINDOW)
                               if config.unrenewed_share > 0.0 else None)
        self._still = 0                      # damping: samples in a row with the arm still
        self._damped_from = 0                # damping: the sample it latched at
        # an arm with holding brakes: the samples of damping after which it is stopped on them
        self._brake_samples = (math.ceil(config.brake_after / config.sample_time - 1e-9)
                               if config.holding_brake else None)
        self.counts: dict[str, int] = {}
        self.events: list[str] = []          # transitions and first refusals, for the log
        self._unreported: dict[str, int] = {}

    # ---------------------------------------------------------------------------- bookkeeping
    @property
    def code(self) -> float:
        return STATE_CODES[self.state]

    def tally(self, key: str) -> None:
        """Count an occurrence of `key` (a refusal, a clamp, a transition)."""
        self.counts[key] = self.counts.get(key, 0) + 1

    def count(self, key: str) -> int:
        return self.counts.get(key, 0)

    @property
    def refused(self) -> int:
        """Commands refused so far, every reason together."""
        return sum(v for k, v in self.counts.items() if k.startswith("refused_"))

    def _transition(self, state: str, why: str) -> None:
        if state == self.state:
            return
        self.events.append(f"safety: {self.state} -> {state}: {why}")
        self.tally(f"to_{state}")
        self.state, self.reason = state, why
        if state == DAMPING:
            self._still, self._damped_from = 0, self._k
        elif state == ACTIVE:
            self._wrong = [0] * len(self._wrong)   # counted afresh from each arming

    def refuse(self, reason: str, joint: int | None = None, detail: str = "") -> None:
        """Count a refused command; the first of each reason is an event."""
        key = f"refused_{reason}"
        first = key not in self.counts
        self.tally(key)
        if first:
            where = f" for {self.config.joints[joint]}" if joint is not None else ""
            self.events.append(f"refused a command{where} ({reason}{': ' + detail if detail else ''}); "
                               "further ones are counted")
        else:
            self._unreported[reason] = self._unreported.get(reason, 0) + 1

    def refusal_summary(self) -> str:
        """Refusals since the last summary (after the first of each kind), '' if none."""
        if not self._unreported:
            return ""
        text = ", ".join(f"{reason} {n}" for reason, n in sorted(self._unreported.items()))
        self._unreported.clear()
        return f"refused commands since the last report: {text}"

    def drain_events(self) -> list[str]:
        events, self.events = self.events, []
        return events

    def _zero(self) -> Writes:
        writes = [(i, 0.0) for i, tau in enumerate(self.output) if tau != 0.0]
        self.output = [0.0] * len(self.output)
        return writes

    # ---------------------------------------------------------------------------- arming
    def arm(self, why: str = "arm request") -> tuple[bool, str]:
        """Arm (from disarmed or stopped): zero torque until every joint's first valid
        command is in."""
        if self.estop_engaged:
            return False, "the emergency stop is engaged: release it (publish false) first"
        if self.state == DAMPING:
            return False, f"damping ({self.reason}): wait until the arm is still (stopped), or disarm"
        if self.state in (ARMED, ACTIVE):
            return True, f"already {self.state}"
        slow = self._slow()
        if slow:
            return False, f"{slow}: not armed. {SLOW_REMEDY[0].upper()}{SLOW_REMEDY[1:]}"
        outside = self._outside()
        if outside:
            return False, (f"{'; '.join(outside)}: not armed (its controller would drive it from there, and a "
                           f"mis-homed encoder reads the arm where it is not). {OUTSIDE_REMEDY.capitalize()}")
        self._transition(ARMED, why)
        self._first = [None] * len(self.output)
        self._armed_for, self._armed_at = 0, self._k
        return True, "armed: torque follows once every joint has sent a valid command"

    def _outside(self) -> list[str]:
        """Each joint the newest measurement puts outside its range (position_min/max), with
        its position and range. Armed there, the first commands would meet a joint beyond its
        range, or an encoder that reads one: a mis-homed or offset encoder reads the arm
        anywhere, and its controller would drive it from there toward its reference, the
        safety controller letting it return at up to velocity_max, into whatever is really
        there."""
        if self._q is None:
            return []
        return [f"{name} at {q:.6g} rad, outside its range [{lo:g}, {hi:g}] (safety.position_min/max)"
                for name, q, lo, hi in zip(self.config.joints, self._q, self._qmin, self._qmax)
                if q < lo or q > hi]

    def _count_renewal(self, time: float, published: bool) -> None:
        """Whether the backend renewed its measurement for this sample (a time on its clock
        other than the last sample's), judged on published samples only: the samples a bridge
        catches up after a stall of its own are read at once, and none of them goes out."""
        before, self._time = self._time, time
        if self._unrenewed_max is None or not published or not (math.isfinite(time) and math.isfinite(before)):
            return
        repeated = time == before
        self._renewals.add(1.0 if repeated else 0.0)
        if repeated:
            self.tally("unrenewed")

    def _slow(self) -> str:
        """Why the backend is slower than the loop ('' if it is not)."""
        unrenewed = self._renewals.total
        if self._unrenewed_max is None or unrenewed <= self._unrenewed_max:
            return ""
        return (f"measurement: the backend renewed its state on only {len(self._renewals) - unrenewed:.0f} of the "
                f"last {len(self._renewals)} published samples (safety.unrenewed_share "
                f"{self.config.unrenewed_share:g}): its state rate is below the loop's "
                f"({1.0 / self.config.sample_time:g} Hz)")

    def disarm(self, why: str = "disarm request") -> Writes:
        """Disarm at once: zero torque, commands refused until armed again."""
        self._transition(DISARMED, why)
        return self._zero()

    def emergency_stop(self, engaged: bool) -> Writes:
        """The E-stop topic: engaged, it blocks arming until released, and stops the arm: at
        once to zero torque (disarmed; IEC 60204-1 stop category 0), or, with estop_damping
        and the arm driven or damped, through damping to zero torque once still (stopped, or
        on the holding brakes after brake_after; category 1): a brakeless vertical arm is
        then not dropped from where its controllers held it."""
        if engaged and not self.estop_engaged:
            self.tally("emergency_stops")
        self.estop_engaged = engaged
        if not engaged:
            return []
        if self.config.estop_damping and self.state in (ACTIVE, DAMPING):
            self._transition(DAMPING, "emergency stop (safety.estop_damping): damped, then zero torque once still")
            return self._damping_torques()
        self._transition(DISARMED, "emergency stop")
        return self._zero()

    # ---------------------------------------------------------------------------- commands
    def check(self, joint: int, names: Sequence[str], efforts: Sequence[float]) -> float | None:
        """The effort of a decoded command for `joint`, or None (refused, counted)."""
        name = self.config.joints[joint]
        if len(names) != 1 or names[0] != name:
            self.refuse("wrong_joint", joint, f"name {list(names)!r}, expected [{name!r}]")
            return None
        if len(efforts) != 1:
            self.refuse("no_effort", joint, f"{len(efforts)} effort values, expected 1")
            return None
        value = float(efforts[0])
        if not math.isfinite(value):
            self.refuse("non_finite", joint, repr(value))
            return None
        return value

    def apply(self, joint: int, k: int, value: float) -> Writes | None:
        """A checked command for sample k with an accepted stamp: the torques to write now,
        or None (refused in this state). Armed, a joint's first command waits until every
        joint has sent one (then all are written at once and the arm is active): no joint
        is driven while another's controller is not up yet."""
        state = self.state
        if state == DISARMED:
            self.refuse("while_disarmed", joint, "arm first (~/arm)")
            return None
        if state in (DAMPING, STOPPED):
            self.refuse("while_latched", joint, f"{state}; re-arm on request only")
            return None
        limit = self._limit[joint]
        tau = limit if value > limit else (-limit if value < -limit else value)  # as ArmPlant clips
        if tau != value:
            self.tally("clamped")
        if self._rate_step > 0.0:
            previous = self.output[joint]
            bounded = min(previous + self._rate_step, max(previous - self._rate_step, tau))
            if bounded != tau:
                self.tally("rate_limited")
            tau = bounded
        # the soft limits last: a rate limit (an actuator's comfort) must not slow their braking
        tau = self._soft_limit(joint, tau)
        if state == ARMED:
            self._first[joint] = (k, tau)
            waiting = [j for j, first in zip(self.config.joints, self._first) if first is None]
            # not active on an arm that cannot be seen, or that is outside its range
            if waiting or any(v != v for v in self._dq) or self._outside():
                return []
            self._transition(ACTIVE, f"every joint's first valid command is in (the last: "
                                     f"{self.config.joints[joint]}, sample {k})")
            writes = [(i, first[1]) for i, first in enumerate(self._first)]  # type: ignore[index]
            self.last_k = [first[0] for first in self._first]  # type: ignore[index]
            self.output = [first[1] for first in self._first]  # type: ignore[index]
            self.silent = [0] * len(self.silent)   # the watchdog counts from here
            if self._chatter is not None:
                self._chatter.reset()
            return writes
        self.last_k[joint] = k
        lag = self._k - k
        if lag <= self.config.watchdog_max_lag:
            self.silent[joint] = 0
        else:   # it acts (the newest torque there is), but does not count as an answer
            self._lagging(joint, k, lag)
        self.output[joint] = tau
        return [(joint, tau)]

    def _lagging(self, joint: int, k: int, lag: int) -> None:
        """Count a command that came `lag` samples after its sample's; the first is an event."""
        if "lagging" not in self.counts:
            self.events.append(f"a command for {self.config.joints[joint]} arrived {lag} samples after its "
                               f"sample {k} (watchdog_max_lag {self.config.watchdog_max_lag}): applied, "
                               "not counted as an answer by the watchdog; further ones are counted")
        self.tally("lagging")

    def _pushes_out(self, joint: int, tau: float) -> bool:
        """tau drives the joint further beyond a soft position or velocity limit."""
        if self._q is None or tau == 0.0:
            return False
        q, dq = self._q[joint], self._dq[joint]
        if tau > 0.0:
            return q >= self._qmax[joint] or dq >= self._vmax[joint]
        return q <= self._qmin[joint] or dq <= -self._vmax[joint]

    def soft_bounds(self, joint: int) -> tuple[float, float]:
        """The torque interval the safety controller allows `joint` at the newest measurement
        (safety_controller_bounds); the effort limit before the first one."""
        if self._kv[joint] == 0.0 or self._q is None:
            limit = self._limit[joint]
            return -limit, limit
        if self._kv_now is None:
            self._kv_now = self.config.velocity_gains(self._q)
        return self.config.controller_bounds(joint, self._q[joint], self._dq[joint], self._kv_now[joint])

    def _soft_limit(self, joint: int, tau: float) -> float:
        """tau with the soft limits applied: none that pushes further out, then within the
        safety controller's bounds (soft_bounds); each change counted `soft_limited`, the
        first one said."""
        bounded = 0.0 if self._pushes_out(joint, tau) else tau
        if self._kv[joint] != 0.0:
            lo, hi = self.soft_bounds(joint)
            bounded = lo if bounded < lo else (hi if bounded > hi else bounded)
        if bounded != tau:
            if "soft_limited" not in self.counts:
                q, dq = (self._q[joint], self._dq[joint]) if self._q is not None else (math.nan, math.nan)
                self.events.append(f"soft limit: {self.config.joints[joint]}'s torque {tau:.4g} N m became "
                                   f"{bounded:.4g} at q = {q:.4g} rad, dq = {dq:.4g} rad/s (safety.position_min/"
                                   "max, velocity_max, the safety controller); further ones are counted")
            self.tally("soft_limited")
        return bounded

    # ---------------------------------------------------------------------------- samples
    def on_sample(self, k: int, q: Sequence[float], dq: Sequence[float], published: bool = True,
                  time: float = math.nan) -> Writes:
        """Sample instant k with its measurement (dq NaN: not measured, differenced over the
        time since the previous measurement, `time` on the backend's clock; NaN: a sample):
        the watchdog, damping and the soft limits on the held torque. Returns the torques to
        write at the instant.

        `published`: the sample that just ended (k - 1) had its state sent. The watchdog
        counts only those: a sample the bridge itself never published (it stalled and
        caught up) could not be answered; its own stalls are counted as overruns."""
        T = self.config.sample_time
        self._k = k
        q = [float(x) for x in q]
        velocity = []
        unmeasured = []
        implausible = []
        seen_q, seen_t, seen_k = self._seen_q, self._seen_t, self._seen_k
        for i, v in enumerate(dq):
            v = float(v)
            known = seen_q[i] == seen_q[i]   # a plausible position of this joint before
            stamped = known and math.isfinite(time) and math.isfinite(seen_t[i])
            # the time since that one: between stamps (over a stall too, which the first state read
            # after it spans), else in samples (the simulated arm's, exact)
            since = time - seen_t[i] if stamped else (k - seen_k[i]) * T
            if v != v:   # NaN: not measured, differenced
                if not known:
                    v = 0.0
                elif since > 0.0:
                    v = (q[i] - seen_q[i]) / since
                elif since == 0.0:   # the same state again (a catch-up): its velocity as it was
                    v = self._dq[i]
                else:   # a new timeline (the stamps went back)
                    v = (q[i] - seen_q[i]) / T
            bound = self._v_plausible[i]   # beyond it no motion of an arm: a drive or an encoder gone wrong
            if math.isfinite(v) and abs(v) > bound and dq[i] == dq[i]:
                implausible.append((i, f"velocity of {self.config.joints[i]} at sample {k}: dq = {v!r} rad/s"))
                v = math.inf
            elif stamped and since > 0.0 and math.isfinite(q[i]) and abs(q[i] - seen_q[i]) > bound * since:
                step = q[i] - seen_q[i]   # from the last plausible position: a glitch is judged once
                implausible.append((i, f"position of {self.config.joints[i]} at sample {k}: it moved {step:.4g} rad "
                                       f"in {since:.4g} s ({step / since:.4g} rad/s)"))
                v = math.inf
            if not math.isfinite(q[i] + v):   # NaN and inf propagate through the sum
                unmeasured.append(i)
                v = math.nan
            else:
                seen_q[i], seen_t[i], seen_k[i] = q[i], float(time), k
            velocity.append(v)
        self._count_renewal(float(time), published)
        if self.state == ACTIVE:
            self._count_wrong_way(velocity)
        self._q, self._dq = q, velocity
        if self.config.inertia_at is not None:
            self._kv_now = None   # this posture's, when a bound needs them (soft_bounds)
        if unmeasured:
            self._count_unmeasured(k, unmeasured, dq, implausible)
            if self.state == ACTIVE:
                who = ", ".join(f"{self.config.joints[i]} (q = {q[i]!r}, dq = {float(dq[i])!r})" for i in unmeasured)
                what = ("no finite position and velocity" if not implausible else
                        f"no finite, plausible position and velocity (within {IMPLAUSIBLE_FACTOR:g} x velocity_max)")
                self._transition(DAMPING, f"measurement: {what} at sample {k} from {who}")
        if self.state == ACTIVE and max(self._wrong) >= WRONG_WAY_SAMPLES:
            return self._wrong_way(k)
        if self.state == ACTIVE and (slow := self._slow()):
            self._transition(DAMPING, f"{slow}, at sample {k}; {SLOW_REMEDY}")
        if self.state == ACTIVE:
            periods = self.config.watchdog_periods
            if published:
                for i, last in enumerate(self.last_k):
                    if last < k - 1:
                        self.silent[i] += 1
            hard = WATCHDOG_HARD_FACTOR * periods
            silent = [i for i, n in enumerate(self.silent) if n >= periods]
            # the hard bound: only once two published states went unanswered, so that one stall
            # of the bridge's own, after which the controllers answer at once, does not trip it
            stalled = [i for i, last in enumerate(self.last_k)
                       if published and self.silent[i] >= 2 and k - 1 - last >= hard and i not in silent]
            if silent or stalled:
                who = ", ".join(f"{self.config.joints[i]} (last sample {self.last_k[i]})" for i in silent + stalled)
                self.tally("watchdog")
                lag = self.config.watchdog_max_lag
                lagging = silent and all(k - 1 - self.last_k[i] < periods for i in silent)
                why = (f"every command for {periods} periods more than {lag} sample{'s' if lag != 1 else ''} "
                       "late (watchdog_max_lag)" if lagging else
                       f"no valid command for {periods} periods" if silent else
                       f"the newest command {hard} samples old (the hard bound; the bridge stalled)")
                self._transition(DAMPING, f"watchdog: {why} from {who}")
            elif self._chatter is not None:
                chatter = self._chatter
                for i, tau in enumerate(self.output):   # the torque in force over sample k - 1
                    why = chatter.swing(i, tau)
                    if not why:
                        if not chatter.saturated[i] and -chatter.at[i] < tau < chatter.at[i]:
                            continue   # nothing to age out, nothing to add: the common case
                        why = chatter.observe(i, k - 1, tau)
                    if why:
                        self.tally("chatter")
                        self._transition(DAMPING, f"chatter: {self.config.joints[i]} {why}")
                        break
        elif self.state == ARMED and k > 0:   # (k 0: the start, nothing published yet)
            self._armed_for += published
            # the hard bound, as the watchdog's: a bridge that stalls and catches up again and
            # again publishes few states, but the arm's clock runs on
            if (self._armed_for >= self.config.arm_periods
                    or k - self._armed_at >= WATCHDOG_HARD_FACTOR * self.config.arm_periods):
                return self._arm_timeout()
        if self.state == DAMPING:
            return self._damp()
        if self.state == ACTIVE:
            writes = []
            for i, tau in enumerate(self.output):   # the held torques, against the new measurement
                bounded = self._soft_limit(i, tau)
                if bounded != tau:
                    self.output[i] = bounded
                    writes.append((i, bounded))
            return writes
        return []

    def _count_wrong_way(self, velocity: Sequence[float]) -> None:
        """Each joint's samples in a row whose torque (the one in force over the sample that
        just ended) braked it at its effort limit while it sped up (a NaN velocity: not).

        A velocity equal to the one before is a state the drive did not renew (a drive slower
        than the loop, a catch-up): it neither adds to the count nor ends it, so that a drive
        renewing every other sample cannot hide a joint driven the wrong way."""
        at, before, wrong = self._saturated_at, self._dq, self._wrong
        for i, v in enumerate(velocity):
            tau = self.output[i]
            braking = (tau >= at[i] and v < -WRONG_WAY_SPEED) or (tau <= -at[i] and v > WRONG_WAY_SPEED)
            if not braking:
                wrong[i] = 0
            elif abs(v) > abs(before[i]):
                wrong[i] += 1
            elif v != before[i]:
                wrong[i] = 0

    def _wrong_way(self, k: int) -> Writes:
        """A joint braked at its effort limit for WRONG_WAY_SAMPLES samples while it sped up:
        zero torque at once (damping, -Kd dq, would drive it on too), naming it."""
        who = ", ".join(f"{self.config.joints[i]} (to {abs(self._dq[i]):.3g} rad/s against "
                        f"{self.output[i]:+.3g} N m)" for i, n in enumerate(self._wrong) if n >= WRONG_WAY_SAMPLES)
        self.tally("wrong_way")
        self._transition(STOPPED, f"wrong way: braked at the effort limit for {WRONG_WAY_SAMPLES} samples and "
                                  f"faster at each, at sample {k}: {who}; zero torque: {WRONG_WAY_REMEDY}")
        return self._zero()

    def _arm_timeout(self) -> Writes:
        """Armed for arm_periods published samples and still not every joint's first command
        (or not every joint measured, or one outside its range): disarm, naming them. Waiting
        on, the trajectories would run on and the other joints' laws wind up against an arm
        that does not follow, and the arm would meet both at once when the last controller
        came up."""
        names = self.config.joints
        silent = [names[i] for i, first in enumerate(self._first) if first is None]
        unseen = [names[i] for i, v in enumerate(self._dq) if v != v]
        what = []
        if silent:
            what.append(f"no valid command from {', '.join(silent)} (a controller, or its reference, is "
                        "not up)")
        if unseen:
            what.append(f"no finite measurement of {', '.join(unseen)}")
        slow = self._slow()
        if slow:
            what.append(slow)
        outside = self._outside()
        if outside:
            what.append("; ".join(outside))
        self.tally("arm_timeout")
        stalls = "" if self._armed_for >= self.config.arm_periods else (
            f" ({self._k - self._armed_at} on the arm's clock: the hard bound, the bridge stalled)")
        again = OUTSIDE_REMEDY if outside and not (silent or unseen) else "arm again once it is"
        self._transition(DISARMED, f"armed for {self._armed_for} samples{stalls} (safety.arm_periods) with "
                                   f"{' and '.join(what)}: {again}")
        return self._zero()

    def _count_unmeasured(self, k: int, joints: Sequence[int], dq: Sequence[float],
                          implausible: Sequence[tuple[int, str]] = ()) -> None:
        """Count each unmeasured joint of sample k (and each implausible one, with what was
        implausible); the first of each is an event."""
        if "unmeasured" not in self.counts:
            i = joints[0]
            self.events.append(f"no finite measurement of {self.config.joints[i]} at sample {k} (q = "
                               f"{self._q[i]!r}, dq = {float(dq[i])!r}); further ones are counted")  # type: ignore[index]
        if implausible and "implausible" not in self.counts:
            i, what = implausible[0]
            self.events.append(f"implausible {what}, beyond {IMPLAUSIBLE_FACTOR:g} x its velocity_max "
                               f"{self._vmax[i]:g}; further ones are counted")
        for _ in joints:
            self.tally("unmeasured")
        for _ in implausible:
            self.tally("implausible")

    def _damp(self) -> Writes:
        """tau = -Kd dq, bounded; zero torque (stopped) once the arm has been still, or, on an
        arm with holding brakes, once it has been damped for brake_after. An unmeasured joint
        (dq NaN) gets zero torque and is not still."""
        still = all(abs(v) < self.config.still_velocity for v in self._dq)
        self._still = self._still + 1 if still else 0
        damped = self._k - self._damped_from   # samples on the arm's clock, stalls included
        if self._still >= self.config.still_periods:
            self._transition(STOPPED, f"still for {self._still} samples after damping: zero torque")
            return self._zero()
        if self._brake_samples is not None and damped >= self._brake_samples:
            self._transition(STOPPED, f"damped for {damped} samples ({damped * self.config.sample_time:g} s, "
                                      "safety.brake_after): stopped on the holding brakes")
            return self._zero()
        return self._damping_torques()

    def _damping_torques(self) -> Writes:
        """tau = -Kd dq per joint at the newest measurement, within its bound (an unmeasured
        joint: 0); the changed ones."""
        writes = []
        for i, v in enumerate(self._dq):
            bound = self._damp_max[i]
            tau = min(bound, max(-bound, -self._kd[i] * v)) if v == v else 0.0
            if tau != self.output[i]:
                self.output[i] = tau
                writes.append((i, tau))
        return writes
