"""The safety layer's rules (loop/safety.py), table-driven, no DDS."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

import pytest

from neural_block_control.loop.safety import (
    ACTIVE,
    ARMED,
    DAMPING,
    DISARMED,
    STOPPED,
    EmergencyStopFeed,
    SafetyConfig,
    SafetyLayer,
    WATCHDOG_HARD_FACTOR,
)
from sim_plant.params import ArmParams
from sim_plant.plant import ArmPlant
from walk_helpers import hostile_value

T = 0.0025
JOINTS = ("shoulder", "elbow")
LIMITS = (150.0, 15.0)


def layer(**overrides) -> SafetyLayer:
    settings = dict(joints=JOINTS, effort_limit=LIMITS, sample_time=T, watchdog_periods=4,
                    damping=(20.0, 2.0), damping_limit=(45.0, 4.5), still_velocity=0.05, still_periods=3,
                    position_min=(-1.5, -2.0), position_max=(1.5, 3.6), velocity_max=(3.0, 8.0))
    settings.update(overrides)
    return SafetyLayer(SafetyConfig(**settings))


def active(**overrides) -> SafetyLayer:
    s = layer(**overrides)
    s.arm()
    s.on_sample(0, [0.0, 0.0], [0.0, 0.0])
    assert s.apply(0, 0, 1.0) == [] and s.state == ARMED      # kept until the elbow's is in too
    assert s.apply(1, 0, 0.5) == [(0, 1.0), (1, 0.5)] and s.state == ACTIVE
    return s


CHECKS = [  # names, efforts, result (a value or the reason it is refused)
    (["elbow"], [2.0], 2.0),
    (["elbow"], [-15.0], -15.0),
    ([""], [2.0], "wrong_joint"),                  # an empty name is no joint
    ([], [2.0], "wrong_joint"),
    (["shoulder"], [2.0], "wrong_joint"),
    (["elbow", "elbow"], [2.0], "wrong_joint"),
    (["elbow"], [], "no_effort"),
    (["elbow"], [1.0, 2.0], "no_effort"),
    (["elbow"], [math.nan], "non_finite"),
    (["elbow"], [math.inf], "non_finite"),
    (["elbow"], [-math.inf], "non_finite"),
]


@pytest.mark.parametrize("names, efforts, result", CHECKS)
def test_a_commands_content_is_checked(names, efforts, result):
    s = layer()
    value = s.check(1, names, efforts)
    if isinstance(result, str):
        assert value is None and s.count(f"refused_{result}") == 1 and s.refused == 1
        assert s.drain_events()[0].startswith("refused a command for elbow (" + result)
    else:
        assert value == result and s.refused == 0


@pytest.mark.parametrize("value", [1000.0, -1000.0, 15.0000001, -15.0000001, 14.999, -7.5, 0.0, 1e300])
def test_clamping_is_the_plants_own_clip_and_counted(value):
    """The layer clamps exactly as ArmPlant clips, so a valid command passes unchanged (lockstep
    over DDS stays equal to nbc simulate) and an excessive one is clamped and counted."""
    s = active()
    [(_, tau)] = s.apply(1, 1, value)
    plant = ArmPlant(_arm(), sample_time=T)
    assert tau == plant.step([0.0, value])[1]
    assert s.count("clamped") == (abs(value) > 15.0)


def _arm() -> ArmParams:
    from neural_block_control.params import factory
    from neural_block_control.params.experiment import compose

    return factory.arm(compose("paper", "neural").plant)


STATE_CASES = [  # how the layer was brought to a state, what a valid command then writes
    ("start", DISARMED, None, "while_disarmed"),
    ("armed", ARMED, [], None),                     # kept: the shoulder has sent nothing yet
    ("disarmed", DISARMED, None, "while_disarmed"),
    ("estop", DISARMED, None, "while_disarmed"),
    ("damping", DAMPING, None, "while_latched"),
    ("stopped", STOPPED, None, "while_latched"),
]


def bring(s: SafetyLayer, how: str) -> None:
    if how == "armed":
        s.arm()
    elif how == "disarmed":
        s.arm()
        s.disarm()
    elif how == "estop":
        s.arm()
        s.emergency_stop(True)
    elif how in ("damping", "stopped"):
        s.arm()
        s.on_sample(0, [0.0, 0.0], [1.0, 1.0])
        s.apply(0, 0, 1.0)
        s.apply(1, 0, 1.0)
        for k in range(1, 6):
            s.on_sample(k, [0.0, 0.0], [1.0, 1.0])
        assert s.state == DAMPING
        if how == "stopped":
            for k in range(6, 9):
                s.on_sample(k, [0.0, 0.0], [0.0, 0.0])


@pytest.mark.parametrize("how, state, tau, reason", STATE_CASES)
def test_only_an_armed_layer_passes_commands(how, state, tau, reason):
    s = layer()
    bring(s, how)
    assert s.state == state
    assert s.apply(1, 10, 2.0) == tau
    if reason:
        assert s.count(f"refused_{reason}") == 1
    else:
        assert s.state == ARMED and s.apply(0, 10, 3.0) == [(0, 3.0), (1, 2.0)] and s.state == ACTIVE


def test_the_watchdog_latches_damping_after_its_periods_and_then_stops_when_still():
    s = active()                     # commands for sample 0
    for k in range(1, 5):            # samples 1..3 closed without a command: still active
        s.on_sample(k, [0.5, 0.5], [1.0, -10.0])
        assert s.state == ACTIVE, k
    writes = s.on_sample(5, [0.5, 0.5], [1.0, -10.0])   # the 4th period without one
    assert s.state == DAMPING and s.count("watchdog") == 1
    # tau = -Kd dq, bounded by damping_limit: shoulder -20 * 1, elbow +2 * 10 -> 4.5
    assert writes == [(0, -20.0), (1, 4.5)]
    assert s.apply(0, 5, 3.0) is None and s.count("refused_while_latched") == 1
    assert s.on_sample(6, [0.5, 0.5], [0.01, 0.02]) == [(0, -0.2), (1, -0.04)]
    s.on_sample(7, [0.5, 0.5], [0.01, 0.02])
    assert s.state == DAMPING
    writes = s.on_sample(8, [0.5, 0.5], [0.01, 0.02])      # still for still_periods = 3
    assert s.state == STOPPED and sorted(writes) == [(0, 0.0), (1, 0.0)]
    assert s.on_sample(9, [0.5, 0.5], [0.5, 0.5]) == [] and s.state == STOPPED  # latched
    assert s.output == [0.0, 0.0]
    events = s.drain_events()
    assert [e.split(":")[1].strip() for e in events if e.startswith("safety")] == [
        "disarmed -> armed", "armed -> active", "active -> damping", "damping -> stopped"]
    assert s.arm()[0] and s.state == ARMED


@pytest.mark.parametrize("holding_brake", [True, False])
def test_an_arm_with_holding_brakes_is_stopped_on_them_after_brake_after_still_or_not(holding_brake):
    """Damping holds no gravity: a loaded arm sinks through it and is never still. With holding
    brakes the layer stops it after brake_after (0.01 s: 4 samples on the arm's clock, a
    stall's skipped samples included), so its brakes hold it; without, it damps on."""
    s = active(holding_brake=holding_brake, brake_after=0.01)
    for k in range(1, 6):
        s.on_sample(k, [0.5, 0.5], [0.5, -0.5])          # sinking: never still
    assert s.state == DAMPING                            # latched at sample 5
    s.on_sample(6, [0.5, 0.5], [0.5, -0.5])
    s.on_sample(8, [0.5, 0.5], [0.5, -0.5])              # sample 7 skipped: a stall
    assert s.state == DAMPING and s.output == [-10.0, 1.0]
    writes = s.on_sample(9, [0.5, 0.5], [0.5, -0.5])     # 4 samples after the latch
    if holding_brake:
        assert s.state == STOPPED and sorted(writes) == [(0, 0.0), (1, 0.0)]
        assert "safety.brake_after" in s.reason and "holding brakes" in s.reason
    else:
        assert s.state == DAMPING and writes == []
        for k in range(10, 400):
            s.on_sample(k, [0.5, 0.5], [0.5, -0.5])
        assert s.state == DAMPING and s.output == [-10.0, 1.0]


def test_brake_after_zero_stops_an_arm_with_brakes_at_the_latch():
    s = active(holding_brake=True, brake_after=0.0)
    for k in range(1, 6):
        s.on_sample(k, [0.5, 0.5], [0.5, -0.5])
    assert s.state == STOPPED and s.output == [0.0, 0.0] and s.count("to_damping") == 1


def test_one_silent_joint_latches_the_whole_arm():
    s = active()
    for k in range(1, 6):
        s.apply(0, k - 1, 1.0)       # the shoulder keeps answering
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0])
    assert s.state == DAMPING and "elbow (last sample 0)" in s.reason and "shoulder" not in s.reason


def test_samples_the_bridge_never_published_do_not_count_for_the_watchdog():
    s = active()
    for k in range(1, 10):
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0], published=False)
    assert s.state == ACTIVE
    for k in range(10, 14):
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0])
    assert s.state == DAMPING


@pytest.mark.parametrize("every, latched, hard", [(2, 8, False), (5, 20, False), (10, 20, True), (25, 50, True)])
def test_a_bridge_that_keeps_stalling_still_latches_within_the_hard_bound(every, latched, hard):
    """Only every `every`-th sample's state goes out (the bridge stalls and catches up, again
    and again): the watchdog counts those (4 periods), but a command WATCHDOG_HARD_FACTOR x
    watchdog_periods = 16 samples old latches damping at the second unanswered publication."""
    s = active()                     # watchdog_periods 4; the command of sample 0
    assert WATCHDOG_HARD_FACTOR * 4 == 16
    k = 0
    while s.state == ACTIVE:
        k += 1
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0], published=k % every == 0)
    assert k == latched
    assert ("hard bound" in s.reason) == hard


def test_one_stall_of_the_bridge_does_not_trip_the_hard_bound():
    """50 samples integrated in one catch-up, then the controllers answer the newest state."""
    s = active()
    for k in range(1, 51):
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0], published=k == 1)
    for k in range(51, 60):
        s.apply(0, k - 1, 1.0)
        s.apply(1, k - 1, 1.0)
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0])
    assert s.state == ACTIVE


LAG_CASES = [  # lag of every command (samples after its sample's instant), watchdog_max_lag, latched at
    (0, 1, None),          # fresh: before its sample ended
    (1, 1, None),          # after the end of its sample, during the next one
    (2, 1, 5),             # as a controller dead after sample 0: 4 periods (watchdog_periods)
    (3, 1, 5),             # of states whose answers all came later than watchdog_max_lag
    (2, 2, None),
    (3, 3, None),          # a controller behind a slow link, the bridge told how slow
    (1, 0, 5),             # watchdog_max_lag 0: only a command before its sample's end feeds it
]


@pytest.mark.parametrize("lag, max_lag, latched", LAG_CASES)
def test_a_controller_steadily_later_than_watchdog_max_lag_latches_damping(lag, max_lag, latched):
    """Every command of the elbow answers the state `lag` samples before the current one (the
    shoulder answers at once): each still acts, but beyond watchdog_max_lag none feeds the
    watchdog, so a controller that is always that late latches damping after
    watchdog_periods, as a dead one would; within it, the arm stays active."""
    s = active(watchdog_max_lag=max_lag)   # watchdog_periods 4; both commands for sample 0
    for k in range(1, 40):
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0])
        if s.state != ACTIVE:
            break
        assert s.apply(0, k, 1.0) == [(0, 1.0)]
        if k - lag >= 1:
            assert s.apply(1, k - lag, 0.5) == [(1, 0.5)]   # it acts: the newest torque there is
    if latched is None:
        assert s.state == ACTIVE and s.count("lagging") == 0
        return
    assert (s.state, k) == (DAMPING, latched)
    assert "elbow" in s.reason and "shoulder" not in s.reason and "watchdog_max_lag" in s.reason
    assert s.count("lagging") >= 1 and s.count("watchdog") == 1
    assert any("watchdog_max_lag" in e and "elbow" in e for e in s.drain_events())


def test_one_late_command_after_a_stall_acts_and_the_next_in_time_feeds_the_watchdog():
    """A controller that stalled 3 samples answers its old state, then the newest: the old
    answer is applied (lagging), and the watchdog counts the stall's samples only."""
    s = active()                                          # watchdog_periods 4, watchdog_max_lag 1
    for k in range(1, 4):
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0])
        s.apply(0, k, 1.0)
    assert s.apply(1, 1, 0.7) == [(1, 0.7)] and s.count("lagging") == 1
    s.apply(1, 3, 0.6)                                   # in time: the watchdog starts again
    for k in range(4, 7):
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0])
        s.apply(0, k, 1.0)
        s.apply(1, k, 0.5)
    assert s.state == ACTIVE and s.count("lagging") == 1


def drive(s: SafetyLayer, torques, start: int = 1) -> int | None:
    """Command each joint's torque of `torques` (rows: samples) and close the samples; the
    sample at which the layer left active, or None."""
    for k, row in enumerate(torques, start):
        for i, tau in enumerate(row):
            s.apply(i, k - 1, tau)
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0])
        if s.state != ACTIVE:
            return k
    return None


def limit_cycle(period: int, samples: int, joint: int = 0, level: float = 1.0):
    """joint saturated (level x its limit) in a square wave of `period` samples, the other at 0."""
    rows = []
    for k in range(samples):
        tau = [0.0, 0.0]
        tau[joint] = (1.0 if (k // (period // 2)) % 2 == 0 else -1.0) * level * LIMITS[joint]
        rows.append(tau)
    return rows


CHATTER = [  # torques (rows: samples), the sample damping latches at (None: stays active)
    (limit_cycle(12, 200), 40),                  # 40 of the last 80 saturated; reversed 6 times
    (limit_cycle(12, 200, joint=1), 40),
    (limit_cycle(12, 200, level=3.0), 40),        # over the limit: clamped to it, the same
    (limit_cycle(12, 200, level=0.95), None),     # below 98 % of the limit: not saturated
    ([[150.0, 0.0]] * 200, None),                  # saturated one way (an infeasible reference)
    ([[150.0, 0.0]] * 30 + [[-150.0, 0.0]] * 30 + [[0.0, 0.0]] * 100, None),   # one reversal
    ([[150.0, 0.0], [0.0, 0.0]] * 100, None),      # 50 % saturated, never reversing
    (limit_cycle(12, 30) + [[0.0, 0.0]] * 50 + limit_cycle(12, 30), None),   # bursts of 30, 80 apart
]


@pytest.mark.parametrize("torques, latched", CHATTER)
def test_chatter_at_the_torque_limits_latches_damping(torques, latched):
    """Saturated on half of the last 80 samples, reversing twice (the variation rule off: the
    95 % square wave would trip it)."""
    s = active(chatter_window=80, chatter_share=0.5, chatter_reversals=2, chatter_variation=0.0)
    at = drive(s, torques)
    assert at == latched
    if latched is not None:
        assert s.state == DAMPING and s.count("chatter") == 1 and s.reason.startswith("chatter: ")


def sine(samples: int, period: int, level: float, joint: int = 0):
    """joint at level x its limit in a sine of `period` samples, the other at 0."""
    return [[level * LIMITS[i] * math.sin(2 * math.pi * k / period) if i == joint else 0.0 for i in range(2)]
            for k in range(samples)]


SWINGS = [  # torques (rows: samples), the sample damping latches at (None: stays active)
    # +-0.25 of the limit every other sample, never saturated: 0.5 a step, 16 limits after 32
    # steps (the first, from 0, is 0.25: the 33rd step reaches 16.25)
    ([[(0.25 if k % 2 else -0.25) * LIMITS[0], 0.0] for k in range(200)], 33),
    ([[0.0, (0.25 if k % 2 else -0.25) * LIMITS[1]] for k in range(200)], 33),   # the elbow's own limit
    ([[(0.19 if k % 2 else -0.19) * LIMITS[0], 0.0] for k in range(200)], None),   # 0.38 a step: 15.2
    (sine(400, 40, 1.0), None),      # the whole range and back in 0.1 s: 4 limits a window
    (sine(400, 8, 1.0), 33),         # ... in 8 samples (50 Hz): 4 limits every 8 samples, 16 after 32
]


@pytest.mark.parametrize("torques, latched", SWINGS)
def test_a_torque_swinging_back_and_forth_within_its_limits_latches_damping(torques, latched):
    """The variation rule: a joint whose torque in force varies by 16 effort limits over the
    last 40 samples (the sum of |tau(k) - tau(k-1)|) chatters, saturated or not; a torque that
    goes through its whole range and back in a window varies by 4. Before, only the saturated
    samples counted: gains made for 1.7 ms on the UR5 at no delay swung 0.4-1.8 limits a sample
    for 10 s (tools/torque_variation.py)."""
    s = active(chatter_window=40)
    at = drive(s, torques)
    assert at == latched
    if latched is not None:
        assert s.state == DAMPING and s.count("chatter") == 1
        assert "with its torque varying by" in s.reason and "(safety.chatter_variation 16)" in s.reason, s.reason
    # none is saturated on half of the window: without the variation rule each stays active
    assert drive(active(chatter_window=40, chatter_variation=0.0), torques) is None


def test_the_variation_counts_from_each_arming():
    s = active(chatter_window=40)
    swing = [[(0.25 if k % 2 else -0.25) * LIMITS[0], 0.0] for k in range(32)]
    assert drive(s, swing) is None   # 15.75 limits so far: one step short
    s.disarm()
    assert s.arm()[0]
    s.apply(0, 32, 0.0)
    s.apply(1, 32, 0.0)
    assert s.state == ACTIVE
    assert drive(s, swing, start=34) is None   # counted from the arming again


def test_chatter_is_off_with_a_window_of_zero_and_counts_from_each_arming():
    s = active(chatter_window=0)
    assert drive(s, limit_cycle(12, 400)) is None
    s = active(chatter_window=80)
    assert drive(s, limit_cycle(12, 39)) is None   # 39 saturated so far: one short
    s.disarm()
    assert s.arm()[0]
    s.apply(0, 39, 0.0)
    s.apply(1, 39, 0.0)
    assert s.state == ACTIVE
    assert drive(s, limit_cycle(12, 39), start=41) is None   # the window starts again


@pytest.mark.parametrize("periods", [1, 2, 4, 8])
def test_damping_latches_within_the_configured_periods(periods):
    s = active(watchdog_periods=periods)
    k = 0
    while s.state == ACTIVE:
        k += 1
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0])
    assert k == periods + 1   # the command of sample 0 held over samples 1..periods


def test_damping_differences_the_position_without_a_measured_velocity():
    s = active()
    for k in range(1, 5):
        s.on_sample(k, [0.0, 0.0], [math.nan, math.nan])
    writes = s.on_sample(5, [0.001, -0.0025], [math.nan, math.nan])   # 0.4 and -1 rad/s
    assert s.state == DAMPING
    assert writes == [(0, pytest.approx(-8.0)), (1, pytest.approx(2.0))]


UNMEASURED = [  # the elbow's (q, dq) at sample 1: no finite position and velocity
    (math.nan, 0.0),
    (math.nan, math.nan),
    (math.inf, 0.0),
    (0.0, math.inf),
    (0.0, -math.inf),
]


@pytest.mark.parametrize("q, dq", UNMEASURED)
def test_an_unmeasured_joint_latches_damping_at_once_and_is_counted(q, dq):
    """A drive or encoder that reports NaN or inf: the arm's state is unknown, so are the
    controllers' answers to it; the layer latches damping at that sample, names the joint,
    counts it. (Before, the sample passed: the soft limits compare False with NaN.)"""
    s = active()
    s.on_sample(1, [0.0, q], [0.0, dq])
    assert s.state == DAMPING and s.reason.startswith("measurement: ") and "elbow" in s.reason
    assert s.count("unmeasured") == 1
    assert any("no finite measurement of elbow at sample 1" in e for e in s.drain_events())
    assert s.apply(0, 1, 10.0) is None and s.count("refused_while_latched") == 1


def test_a_velocity_no_arm_reaches_is_a_measurement_gone_wrong_not_a_call_for_full_torque():
    """A drive reports the shoulder at 100 rad/s for one sample, the arm at rest (its
    velocity_max 3 rad/s: an overflowed counter, a bit error). The safety controller (k_velocity
    50) answers a velocity with a torque against it: here its whole effort limit, 150 N m,
    on a joint that is not moving, for as long as the reading lasts. Beyond 4 times velocity_max
    the layer takes it for what it is: the shoulder unmeasured for that sample, damping latched,
    zero torque on it, counted `implausible` and said once. At 4 times it is a measurement."""
    controller = dict(soft_lower_limit=(-1.4, -1.9), soft_upper_limit=(1.4, 3.5), k_position=(20.0,),
                      k_velocity=(50.0, 5.0))
    s = active(**controller)
    assert s.config.controller_bounds(0, 0.0, 100.0) == (-150.0, -150.0)   # what the reading would get
    writes = s.on_sample(1, [0.0, 0.0], [100.0, 0.0])
    assert s.state == DAMPING and s.reason.startswith("measurement: no finite, plausible position and velocity")
    assert "shoulder (q = 0.0, dq = 100.0)" in s.reason, s.reason
    assert dict(writes)[0] == 0.0 and s.output[0] == 0.0
    assert s.count("implausible") == 1 and s.count("unmeasured") == 1
    assert any("implausible velocity of shoulder at sample 1: dq = 100.0 rad/s, beyond 4 x its velocity_max 3;"
               in e for e in s.drain_events())
    edge = active(**controller)
    edge.on_sample(1, [0.0, 0.0], [12.0, -32.0])   # 4 x (3, 8) rad/s
    assert edge.state == ACTIVE and edge.count("implausible") == 0
    unlimited = active(velocity_max=(math.inf,))   # no velocity limit, no plausible bound either
    unlimited.on_sample(1, [0.0, 0.0], [1e6, 0.0])
    assert unlimited.state == ACTIVE


def test_a_position_step_no_arm_makes_between_stamped_states_is_a_measurement_gone_wrong():
    """States stamped by the backend (a drive's clock, ros2_control's stamps): the elbow's
    encoder reads 1 rad on from one state to the next, 2.5 ms apart, the drive's velocity
    still 0 (its velocity_max 8 rad/s: 400 rad/s is no motion of the arm). The elbow is
    unmeasured for that sample: damping latched, its torque zero, counted `implausible`. A
    step over a stall is judged over the time the stall took (0.1 rad in 0.1 s passes), and
    each step against the last plausible position (the state after the glitch, back where the
    arm is, is none); the simulated arm's states, not stamped, are exact and not judged."""
    def stamped(steps) -> SafetyLayer:
        s = layer()
        s.arm()
        s.on_sample(0, [0.0, 0.0], [0.0, 0.0], time=5.0)
        s.apply(0, 0, 1.0)
        s.apply(1, 0, 0.5)
        for k, (q, t) in enumerate(steps, start=1):
            s.on_sample(k, [0.0, q], [0.0, 0.0], time=t)
        return s

    glitch = stamped([(0.0, 5.0025), (1.0, 5.005), (0.0, 5.0075)])   # out, and back at the next state
    assert glitch.state == DAMPING and "elbow (q = 1.0, dq = 0.0)" in glitch.reason, glitch.reason
    assert glitch.reason.startswith("measurement: no finite, plausible position and velocity")
    # judged against the last plausible position: the way back is no second glitch
    assert glitch.output[1] == 0.0 and glitch.count("implausible") == 1 and glitch.count("unmeasured") == 1
    assert any("implausible position of elbow at sample 2: it moved 1 rad in 0.0025 s (400 rad/s), beyond 4 x "
               "its velocity_max 8" in e for e in glitch.drain_events())
    stall = stamped([(0.0, 5.0025), (0.1, 5.1025), (0.1, 5.1025)])   # then the catch-up reads it again
    assert stall.state == ACTIVE and stall.count("implausible") == 0
    unstamped = layer()
    unstamped.arm()
    unstamped.on_sample(0, [0.0, 0.0], [0.0, 0.0])
    unstamped.apply(0, 0, 1.0)
    unstamped.apply(1, 0, 0.5)
    unstamped.on_sample(1, [0.0, 1.0], [0.0, 0.0])
    assert unstamped.state == ACTIVE


def test_a_velocity_not_measured_is_differenced_over_the_time_between_the_states():
    """States without a velocity (a ros2_control broadcaster without one), the shoulder moving
    at 1 rad/s, the layer damping (an E-stop of category 1). The bridge stalls 0.1 s: the first
    state read after it spans the stall, and the catch-up reads it again. Differenced over a
    sample, as before, the shoulder read 40 rad/s (the damper at its bound, 45 N m), then 0 (no
    damping); over the states' stamps (Sample.time), 1 rad/s throughout: -Kd dq = -20 N m."""
    nan = math.nan

    def damped(times: bool) -> list[float]:
        s = layer(estop_damping=True)
        s.arm()
        s.on_sample(0, [0.0, 0.0], [nan, nan], time=10.0 if times else nan)
        s.apply(0, 0, 0.0)
        s.apply(1, 0, 0.0)
        s.emergency_stop(True)
        assert s.state == DAMPING
        out = []
        for k, q, t in ((1, 0.0025, 10.0025), (2, 0.1025, 10.1025), (3, 0.1025, 10.1025), (4, 0.105, 10.105)):
            s.on_sample(k, [q, 0.0], [nan, nan], time=t if times else nan)
            out.append(s.output[0])
        return out

    assert damped(True) == [pytest.approx(-20.0)] * 4
    assert damped(False) == [pytest.approx(-20.0), pytest.approx(-45.0), pytest.approx(0.0), pytest.approx(-20.0)]


def test_damping_gives_an_unmeasured_joint_zero_torque_not_its_bound():
    """In damping, -Kd dq with dq NaN is no torque to apply: the joint gets zero, the measured
    joint is damped as before, and the arm is not still while a joint cannot be seen. (Before,
    min(bound, max(-bound, NaN)) wrote -bound on every joint and held it: 30 % of the effort
    limits one way, for as long as the encoder failed.)"""
    s = active()
    s.on_sample(1, [0.0, 0.0], [0.5, 1.0])
    s.on_sample(2, [0.0, 0.0], [0.5, 1.0])
    for k in range(3, 6):
        s.on_sample(k, [0.0, 0.0], [0.5, 1.0])
    assert s.state == DAMPING and s.output == [-10.0, -2.0]   # -Kd dq (20, 2 N m s/rad)
    writes = s.on_sample(6, [0.0, math.nan], [0.5, math.nan])
    assert writes == [(1, 0.0)] and s.output == [-10.0, 0.0]
    for k in range(7, 7 + 3 * 3):   # still_periods = 3: never stopped while unseen
        s.on_sample(k, [0.0, math.nan], [0.0, math.nan])
        assert s.state == DAMPING and s.output[1] == 0.0 and abs(s.output[0]) < 1e-12
    assert s.count("unmeasured") == 1 + 9
    s.on_sample(16, [0.0, 0.2], [0.0, 0.0])   # the encoder is back: damping as before
    s.on_sample(17, [0.0, 0.2], [0.0, 0.0])
    assert s.output == [0.0, 0.0]   # (-0.0: still, damped to nothing)


def test_an_armed_layer_does_not_go_active_on_an_arm_it_cannot_see():
    s = layer()
    s.arm()
    s.on_sample(0, [0.0, math.nan], [0.0, math.nan])
    assert s.apply(0, 0, 1.0) == [] and s.apply(1, 0, 0.5) == [] and s.state == ARMED
    s.on_sample(1, [0.0, 0.0], [0.0, 0.0])
    assert s.apply(1, 1, 0.5) == [(0, 1.0), (1, 0.5)] and s.state == ACTIVE


ARM_WAITS = [  # which joints answer, whether both are measured, the state after arm_periods 5
    ((0, 1), True, ACTIVE),            # both answer at sample 3: active before the wait ends
    ((0,), True, DISARMED),            # the elbow's controller never answers: disarmed at sample 5
    ((), True, DISARMED),
    ((0, 1), False, DISARMED),         # both answer, the elbow is never measured
]


@pytest.mark.parametrize("answering, measured, state", ARM_WAITS)
def test_an_armed_wait_for_a_silent_or_unseen_joint_ends_disarmed(answering, measured, state):
    """Armed, the trajectories run and the laws that are up wind up against an arm at zero
    torque: a joint that has not commanded (or been measured) within arm_periods published
    samples disarms the arm, naming it, so the arm never meets a late controller's start."""
    s = layer(arm_periods=5)
    s.arm()
    elbow = (0.0, 0.0) if measured else (math.nan, math.nan)
    for k in range(6):
        s.on_sample(k, [0.0, elbow[0]], [0.0, elbow[1]])
        if k == 3:
            for joint in answering:
                s.apply(joint, 3, 1.0)
        if k < 5 and state == DISARMED:
            assert s.state == ARMED, k      # samples 0 (the start) .. 4: 4 published, still waiting
    assert s.state == state
    assert s.output == ([1.0, 1.0] if state == ACTIVE else [0.0, 0.0])
    if state == DISARMED:
        assert s.count("arm_timeout") == 1 and "safety.arm_periods" in s.reason
        silent = [JOINTS[j] for j in (0, 1) if j not in answering]
        assert ("no valid command from" in s.reason) == bool(silent)
        if silent:
            assert f"no valid command from {', '.join(silent)} (" in s.reason, s.reason
        assert ("no finite measurement of elbow" in s.reason) == (not measured)
        assert s.apply(1, 5, 1.0) is None and s.count("refused_while_disarmed") == 1   # a late one acts on nothing
        assert s.arm()[0] and s.state == ARMED   # and it can be armed again


def test_an_arm_read_outside_its_range_is_not_armed_and_says_which_joint_and_where():
    """A mis-homed or offset encoder reads the arm anywhere. Armed there, the first commands
    met an elbow read at 3.7 rad, beyond its 3.6, and its controller and the safety
    controller drove it back toward the range at up to velocity_max, into whatever was
    really there. Now arming is refused, with the joint, its position and its range."""
    s = layer()
    s.on_sample(0, [0.0, 3.7], [0.0, 0.0])             # disarmed: the bridge samples all the same
    ok, message = s.arm()
    assert not ok and s.state == DISARMED
    assert "elbow at 3.7 rad, outside its range [-2, 3.6] (safety.position_min/max)" in message
    assert "shoulder" not in message and "encoder" in message
    assert s.apply(1, 0, 1.0) is None                  # and nothing is applied
    s.on_sample(1, [-1.6, 0.0], [0.0, 0.0])            # the elbow inside, the shoulder now out
    ok, message = s.arm()
    assert not ok and message.startswith("shoulder at -1.6 rad, outside its range [-1.5, 1.5]")
    s.on_sample(2, [1.5, 3.6], [0.0, 0.0])             # on the range's ends is inside
    assert s.arm() == (True, "armed: torque follows once every joint has sent a valid command")


def test_armed_before_the_arm_is_seen_outside_its_range_it_waits_then_disarms_naming_it():
    """Armed at the start (auto_arm, or a request before the first state), a joint read
    outside its range gets no torque: the first commands wait, and arm_periods on the
    arm is disarmed with the joint named. Inside, the same commands make it active."""
    s = layer(arm_periods=5)
    assert s.arm()[0]
    for k in range(6):
        s.on_sample(k, [0.0, -2.5], [0.0, 0.0])
        if k == 1:
            assert s.apply(0, 1, 10.0) == [] and s.apply(1, 1, 5.0) == []
        assert s.output == [0.0, 0.0]
    assert s.state == DISARMED and s.count("arm_timeout") == 1
    assert "elbow at -2.5 rad, outside its range [-2, 3.6]" in s.reason and "no valid command" not in s.reason
    assert s.reason.endswith(": move it inside by hand, or check the encoder's offset, then arm"), s.reason
    inside = layer(arm_periods=5)
    inside.arm()
    inside.on_sample(0, [0.0, -1.9], [0.0, 0.0])
    assert inside.apply(0, 0, 10.0) == [] and inside.apply(1, 0, 5.0) == [(0, 10.0), (1, 5.0)]


def test_samples_the_bridge_never_published_do_not_count_for_the_armed_wait():
    s = layer(arm_periods=3)
    s.arm()
    for k in range(10):
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0], published=k % 4 == 0)   # a bridge stalling
    assert s.state == ARMED                        # published states closed at 4 and 8 only
    s.on_sample(10, [0.0, 0.0], [0.0, 0.0])
    assert s.state == DISARMED and s.count("arm_timeout") == 1 and "hard bound" not in s.reason


def test_an_armed_wait_has_a_hard_bound_on_the_arms_clock():
    """A bridge that stalls again and again publishes few states: the wait ends anyway once
    WATCHDOG_HARD_FACTOR x arm_periods samples have passed on the arm's clock."""
    s = layer(arm_periods=3)
    s.on_sample(0, [0.0, 0.0], [0.0, 0.0])
    s.on_sample(5, [0.0, 0.0], [0.0, 0.0])
    s.arm()                                        # armed at sample 5
    for k in range(6, 17):
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0], published=k == 6)
    assert s.state == ARMED                        # 11 samples on: below 4 x 3
    s.on_sample(17, [0.0, 0.0], [0.0, 0.0], published=False)
    assert s.state == DISARMED and "12 on the arm's clock: the hard bound" in s.reason, s.reason


SOFT = [  # q, dq, commanded, applied (limits: shoulder q in [-1.5, 1.5], |dq| <= 3)
    (0.0, 0.0, 10.0, 10.0),
    (1.5, 0.0, 10.0, 0.0),       # at the upper limit: no torque further out
    (1.6, 0.0, -10.0, -10.0),    # ... but torque back in
    (-1.6, 0.0, -10.0, 0.0),
    (-1.6, 0.0, 10.0, 10.0),
    (0.0, 3.5, 10.0, 0.0),       # beyond the velocity limit: no torque that accelerates
    (0.0, 3.5, -10.0, -10.0),
    (0.0, -3.5, -10.0, 0.0),
]


WRONG_WAY = [  # the torque held over each sample (elbow), the velocity then measured; the sample stopped at
    ([15.0] * 10, [-0.2 * (k + 1) for k in range(10)], 8),       # braked at the limit, faster each sample
    ([-15.0] * 10, [0.2 * (k + 1) for k in range(10)], 8),
    ([14.0] * 10, [-0.2 * (k + 1) for k in range(10)], None),    # below 98 % of the limit: not braked at it
    ([15.0] * 10, [-2.0 + 0.2 * k for k in range(10)], None),    # braked and slowing: the brake works
    ([15.0] * 10, [0.2 * (k + 1) for k in range(10)], None),     # sped up the way it is pushed
    ([15.0] * 15, [-0.2 * (k + 1) for k in range(7)] + [-1.4] + [-0.2 * (k + 8) for k in range(7)], None),  # not in a row
    ([15.0] * 10, [-0.01 * (k + 1) for k in range(10)], None),   # below 0.1 rad/s: at rest, no direction
    ([15.0] * 10, [-0.2 * (k + 1) for k in range(4)] + [math.nan] + [-0.2 * (k + 6) for k in range(5)], None),
    # a drive that renews its state every other sample: a repeat holds the count, a slower state ends it
    ([15.0] * 18, [-0.2 * (k // 2 + 1) for k in range(18)], 15),
    ([15.0] * 18, [-0.2 * (k // 2 + 1) for k in range(7)] + [-0.6] + [-0.2 * (k // 2 + 5) for k in range(10)], None),
]


@pytest.mark.parametrize("torques, velocities, stopped", WRONG_WAY)
def test_a_joint_braked_at_its_limit_that_speeds_up_is_driven_the_wrong_way_and_stopped(torques, velocities,
                                                                                         stopped):
    """A joint whose torque has held it braked at its effort limit for 8 samples while it sped up
    at each: its encoder or motor counts the wrong way round, and every torque that should slow
    it speeds it up. Zero torque at once (stopped: the damping, -Kd dq, would drive it on too)."""
    s = active()
    for k, (tau, v) in enumerate(zip(torques, velocities), 1):
        s.apply(0, k - 1, 0.0)
        s.apply(1, k - 1, tau)   # in force over sample k - 1
        writes = s.on_sample(k, [0.0, 0.0], [0.0, v])
        if s.state != ACTIVE:
            break
    if stopped is None:
        assert s.state == ACTIVE and s.count("wrong_way") == 0, s.reason
        return
    assert (k, s.state, s.count("wrong_way")) == (stopped, STOPPED, 1)
    assert dict(writes) == {1: 0.0} and s.output == [0.0, 0.0]
    assert s.reason.startswith("wrong way: braked at the effort limit for 8 samples and faster at each, at sample "
                               f"{stopped}: elbow (to 1.6 rad/s against {torques[0]:+.3g} N m); zero torque: a positive torque "
                               "must move the joint positive"), s.reason
    assert s.arm()[0] and s.state == ARMED   # re-armed on request, as any stop


def _times(renewed_every: int, samples: int) -> list[float]:
    """A backend's clock at samples 1..samples, its state renewed every `renewed_every` samples."""
    return [T * ((k - 1) // renewed_every) for k in range(1, samples + 1)]


UNRENEWED = [  # the backend's time at samples 1.., whether each sample before went out, the sample latched at
    (_times(1, 80), None, None),                            # a new state each sample
    (_times(2, 80), None, 22),                              # every other sample: the 11th repeat, 10 of 40 allowed
    (_times(4, 80), None, 15),                              # a quarter of the loop's rate
    ([T * k for k in range(20)] + [T * 20] * 10 + [T * (k + 21) for k in range(50)], None, None),   # one stall, 9 repeats
    ([T * k for k in range(20)] + [T * 20] * 12 + [T * (k + 21) for k in range(50)], None, 32),    # 11 repeats
    # a catch-up of the bridge's own: its samples read at once, none published, are not judged
    ([T * k for k in range(20)] + [T * 20] * 15 + [T * (k + 21) for k in range(50)],
     [True] * 20 + [False] * 15 + [True] * 50, None),
    ([math.nan] * 80, None, None),                          # the simulated arm: the sample instant, not judged
]


@pytest.mark.parametrize("times, published, latched", UNRENEWED)
def test_a_backend_slower_than_the_loop_latches_damping(times, published, latched):
    """A backend that did not renew its measurement (the same time on its clock) on more than
    a quarter of the last 40 published samples is slower than the loop, whose controllers
    answer one new state per sample: behind a drive at half the loop's rate they chattered at
    the effort limits until the chatter guard latched. Damping, naming why."""
    s = active()
    for k, t in enumerate(times, 1):
        s.apply(0, k - 1, 0.0)
        s.apply(1, k - 1, 0.0)   # the controllers answer each sample
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0], published=True if published is None else published[k - 1], time=t)
        if s.state != ACTIVE:
            break
    if latched is None:
        assert s.state == ACTIVE, s.reason
        return
    assert (k, s.state) == (latched, DAMPING)
    assert s.reason.startswith("measurement: the backend renewed its state on only "), s.reason
    assert "published samples (safety.unrenewed_share 0.25): its state rate is below the loop's (400 Hz), at sample " \
        f"{latched}; every controller here answers one new state per sample" in s.reason, s.reason
    assert s.count("unrenewed") == 11


def test_a_backend_slower_than_the_loop_is_not_armed_until_it_renews_each_sample():
    """Arming is refused while the last 40 published samples show the backend slower than the
    loop (a disarmed bridge reads its backend every sample); once it renews each sample again,
    the repeats age out of the window and it arms. Off (unrenewed_share 0), nothing is judged."""
    s = layer()
    for k, t in enumerate(_times(2, 41), 1):   # sample 1 has none before it to be judged against
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0], time=t)
    ok, why = s.arm()
    assert not ok and s.state == DISARMED
    assert why.startswith("measurement: the backend renewed its state on only 20 of the last 40 published samples "
                          "(safety.unrenewed_share 0.25): its state rate is below the loop's (400 Hz): not armed. "
                          "Every controller here answers one new state per sample: give the drive a state rate"), why
    start = T * 20
    for k in range(42, 60):   # renewed each sample: every other one takes a repeat out of the window
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0], time=start + T * (k - 41))
    assert not s.arm()[0]     # 11 repeats left of 40
    s.on_sample(60, [0.0, 0.0], [0.0, 0.0], time=start + T * 19)
    assert s.arm()[0] and s.state == ARMED
    off = layer(unrenewed_share=0.0)
    for k, t in enumerate(_times(2, 41), 1):
        off.on_sample(k, [0.0, 0.0], [0.0, 0.0], time=t)
    assert off.arm()[0] and off.count("unrenewed") == 0


def test_an_armed_wait_behind_a_backend_gone_slow_names_it_when_it_disarms():
    """Armed, one joint silent, and the backend slowing to half the loop's rate meanwhile: the
    armed wait's end names both."""
    s = layer(arm_periods=40)
    s.on_sample(0, [0.0, 0.0], [0.0, 0.0], time=0.0)
    assert s.arm()[0]
    for k, t in enumerate(_times(2, 40), 1):
        s.apply(0, k - 1, 0.0)   # the elbow never answers
        s.on_sample(k, [0.0, 0.0], [0.0, 0.0], time=T + t)
    assert s.state == DISARMED, s.reason
    assert "no valid command from elbow" in s.reason and "and measurement: the backend renewed its state on only " \
        in s.reason, s.reason


def _paper_loop_with(inverted: str | None, samples: int = 800):
    """The paper's experiment through the bridges' plant side (BridgeCore over the simulated
    arm, its safety layer) with the neural controllers, joint `inverted` measured the wrong way
    (-q, -dq: its encoder counting the other way round): the core and the arm's true
    positions and speeds (sample, joint)."""
    from neural_block_control.loop.bridge import BridgeCore
    from neural_block_control.params import factory
    from neural_block_control.params.experiment import compose, controller_node

    exp = compose("paper", "neural")
    _, arm, config = factory.simulated_bridge(exp.plant)
    flip = [-1.0 if j == inverted else 1.0 for j in exp.joints]
    read = arm.read

    def wrong_way(k):
        sample = read(k)
        return dataclasses.replace(sample, q=[f * x for f, x in zip(flip, sample.q)],
                                   dq=[f * x for f, x in zip(flip, sample.dq)])

    arm.read = wrong_way
    core = BridgeCore(arm, config, realtime=False)
    sample = core.start(arm=True)
    refs = [factory.reference(exp.references[j]) for j in exp.joints]
    controllers = [factory.joint_controller(exp.controllers[j], controller_node(j)) for j in exp.joints]
    for i, c in enumerate(controllers):
        c.reset(sample.q[i], sample.dq[i])
    q, speed = [], []
    for k in range(samples):
        for i, (c, r, joint) in enumerate(zip(controllers, refs, exp.joints)):
            command = c.step(sample.q[i], sample.dq[i], r.preview(k, T, c.preview_points), sample.effort[i], k)
            core.on_decoded(i, k * core.gate.t_ns, (joint,), (command.effort,), k * T)
        core.advance()
        sample = core.sample
        q.append([f * x for f, x in zip(flip, sample.q)])
        speed.append(np.abs(sample.dq))
    return core, arm, np.array(q), np.array(speed)


@pytest.mark.parametrize("inverted", ["elbow", "shoulder", None])
def test_a_joint_whose_encoder_counts_the_wrong_way_is_stopped_before_it_runs_away(inverted):
    """The paper's arm, one joint's encoder wired the other way round (a commissioning error
    no other rule sees: each assumes a positive torque moves the joint positive). Before, the
    controller pushed it on at its effort limit and the safety layer stayed active: the elbow
    ran to 15.1 rad/s and struck its end stop 0.54 s in, the shoulder to 12.1 rad/s and a full
    turn (its implausible velocity latched damping, which drove it on too). Now it is stopped
    within 0.15 s, under 3.5 rad/s, having moved less than 0.3 rad, and nothing strikes."""
    core, arm, q, speed = _paper_loop_with(inverted)
    if inverted is None:
        assert core.safety.state == ACTIVE and core.safety.count("wrong_way") == 0
        return
    i = ("shoulder", "elbow").index(inverted)
    assert core.safety.state == STOPPED and core.safety.count("wrong_way") == 1
    assert core.safety.reason.startswith(f"wrong way: braked at the effort limit for 8 samples and faster at "
                                         f"each, at sample "), core.safety.reason
    assert f": {inverted} (to " in core.safety.reason
    at = int(core.safety.reason.split("at sample ")[1].split(":")[0])
    assert at * T < 0.15, core.safety.reason
    assert speed[:, i].max() < 3.5 and np.abs(q[:, i] - q[0, i]).max() < 0.3, (speed[:, i].max(), q[:, i])
    assert arm.end_stop_strikes == (0, 0)


@pytest.mark.parametrize("q, dq, tau, applied", SOFT)
def test_soft_limits_refuse_torque_that_pushes_further_out(q, dq, tau, applied):
    s = active()
    s.apply(0, 0, 0.0)
    s.on_sample(1, [q, 0.0], [dq, 0.0])
    assert s.apply(0, 1, tau) == [(0, applied)]
    assert s.count("soft_limited") == (applied != tau)


def test_a_held_torque_is_cut_at_the_instant_the_joint_crosses_a_soft_limit():
    s = active()
    s.apply(0, 0, 10.0)
    assert s.on_sample(1, [1.49, 0.0], [0.1, 0.0]) == []
    assert s.on_sample(2, [1.51, 0.0], [0.1, 0.0]) == [(0, 0.0)] and s.count("soft_limited") == 1


def test_the_emergency_stop_disarms_at_once_and_blocks_arming_until_released():
    s = active()
    s.apply(0, 1, 5.0)
    assert sorted(s.emergency_stop(True)) == [(0, 0.0), (1, 0.0)]
    assert s.state == DISARMED and s.reason == "emergency stop" and s.count("emergency_stops") == 1
    ok, why = s.arm()
    assert not ok and "emergency stop" in why and s.state == DISARMED
    assert s.emergency_stop(False) == [] and s.state == DISARMED   # releasing does not arm
    assert s.arm()[0] and s.state == ARMED


def test_with_estop_damping_the_emergency_stop_damps_a_moving_arm_then_stops_it():
    """Category 1: a brakeless arm moving under its controllers is damped (tau = -Kd dq, within
    the damping bound) instead of dropped, zero torque once still; arming stays blocked until
    the E-stop is released, and a release does not arm."""
    s = active(estop_damping=True)
    s.on_sample(1, [0.5, 0.5], [1.0, -10.0])
    s.apply(0, 1, 5.0)
    assert s.emergency_stop(True) == [(0, -20.0), (1, 4.5)]   # -Kd dq, the elbow's at its 4.5 bound
    assert s.state == DAMPING and "emergency stop (safety.estop_damping)" in s.reason
    assert s.count("emergency_stops") == 1 and s.apply(0, 1, 5.0) is None
    assert not s.arm()[0]
    for k in range(2, 5):
        s.on_sample(k, [0.5, 0.5], [0.01, 0.0])
    assert s.state == STOPPED and s.output == [0.0, 0.0]
    ok, why = s.arm()
    assert not ok and "emergency stop" in why
    assert s.emergency_stop(False) == [] and s.state == STOPPED
    assert s.arm()[0] and s.state == ARMED


@pytest.mark.parametrize("how", ["start", "armed", "stopped"])
def test_with_estop_damping_an_arm_not_driven_is_disarmed_by_the_emergency_stop(how):
    s = layer(estop_damping=True)
    bring(s, how)
    assert s.emergency_stop(True) == [] and s.state == DISARMED
    assert s.reason == ("start" if how == "start" else "emergency stop")


ESTOP_FEEDS = [  # messages (engaged, source ns, sequence) as they arrive, which are taken
    ([(True, 100, 1), (True, 100, 1)], [True, False]),                      # its copy on the other subscription
    ([(True, 100, 1), (False, 200, 2), (True, 100, 1), (False, 200, 2)], [True, True, False, False]),
    ([(False, 200, 2), (True, 100, 1)], [True, True]),                      # an engagement is never dropped
    ([(True, 200, 5), (False, 100, 9)], [True, False]),                     # a release older than it is
    ([(True, 100, 1), (False, 300, 1), (True, 250, 7)], [True, True, True]),  # two publishers
]


@pytest.mark.parametrize("messages, taken", ESTOP_FEEDS)
def test_the_emergency_stop_feed_drops_copies_and_stale_releases(messages, taken):
    """A latched E-stop publisher's messages arrive on both of the bridge's subscriptions, not
    always in order: a copy is dropped, and so is a release older than the newest message
    taken; an engagement is acted on unless it is a copy."""
    feed = EmergencyStopFeed()
    assert [feed.take(*m) for m in messages] == taken


def test_arming_during_damping_is_refused_and_disarming_zeroes():
    s = layer()
    bring(s, "damping")
    ok, why = s.arm()
    assert not ok and "damping" in why and s.state == DAMPING
    assert sorted(s.disarm()) == [(0, 0.0), (1, 0.0)] and s.state == DISARMED


def test_the_torque_rate_limit_bounds_each_change():
    s = active(torque_rate_limit=400.0)   # 1 N m per sample of 2.5 ms
    assert s.apply(1, 1, 10.0) == [(1, pytest.approx(1.5))] and s.count("rate_limited") == 1
    assert s.apply(1, 2, -10.0) == [(1, pytest.approx(0.5))]
    assert s.apply(1, 3, 0.8) == [(1, pytest.approx(0.8))] and s.count("rate_limited") == 2


def test_refusals_after_the_first_are_summed_up():
    s = layer()
    for _ in range(3):
        s.check(0, [""], [1.0])
    assert len([e for e in s.drain_events() if "wrong_joint" in e]) == 1
    assert s.refusal_summary() == "refused commands since the last report: wrong_joint 2"
    assert s.refusal_summary() == ""


BAD_CONFIGS = [
    dict(damping=(1.0, 2.0, 3.0)),
    dict(position_min=(2.0,), position_max=(1.0,)),
    dict(velocity_max=(0.0,)),
    dict(watchdog_periods=0),
    dict(effort_limit=(150.0,)),
    dict(joints=("shoulder", "")),
    dict(chatter_window=-1),
    dict(chatter_share=0.0),
    dict(chatter_share=1.5),
    dict(chatter_reversals=0),
    dict(chatter_variation=2.0),    # a torque going one way within its limits varies by that
    dict(chatter_variation=-1.0),
    dict(chatter_variation=math.nan),
    dict(watchdog_max_lag=-1),
    dict(watchdog_max_lag=5),       # beyond watchdog_periods 4: such commands are too_old
    dict(arm_periods=0),
    dict(unrenewed_share=1.0),      # every state repeated still armed: no rule at all
    dict(unrenewed_share=-0.1),
    dict(unrenewed_share=math.nan),
]


@pytest.mark.parametrize("overrides", BAD_CONFIGS)
def test_a_bad_configuration_is_refused(overrides):
    with pytest.raises(ValueError):
        layer(**overrides)


PLANT_PARAMETERS = [  # overrides of the paper experiment, the error's words (None: valid)
    (["plant_sim.watchdog_periods=40"], None),                        # 0.1 s at 400 Hz
    (["plant_sim.watchdog_periods=41"], "at most 0.1 s"),
    (["/**.sample_time=0.001", "plant_sim.watchdog_periods=100"], None),
    (["/**.sample_time=0.001", "plant_sim.watchdog_periods=101"], "at most 0.1 s"),
    (["plant_sim.command_timeout=10.5"], "command_timeout"),
    (["plant_sim.safety.arm_periods=200"], None),                     # 0.5 s at 400 Hz
    (["plant_sim.safety.arm_periods=201"], "at most 0.5 s"),
    (["plant_sim.safety.arm_periods=0"], "arm_periods"),
    (["plant_sim.watchdog_max_lag=10"], None),
    (["plant_sim.watchdog_max_lag=11"], "must not exceed watchdog_periods"),
    (["plant_sim.watchdog_max_lag=-1"], "watchdog_max_lag"),
    (["plant_sim.safety.damping=[1.0, 2.0, 3.0]"], "damping"),
    (["plant_sim.safety.position_min=[2.0]", "plant_sim.safety.position_max=[1.0]"], "position_min"),
    (["plant_sim.safety.damping_effort_fraction=0.0"], "damping_effort_fraction"),
    (["plant_sim.actuation_delay=-0.001"], "actuation_delay"),
    (["plant_sim.auto_arm=1"], "auto_arm"),
    (["plant_sim.safety.chatter_variation=0"], None),                 # off
    (["plant_sim.safety.chatter_variation=2.5"], None),
    (["plant_sim.safety.chatter_variation=2"], r"must be 0 \(off\) or more than 2,"),
    (["plant_sim.safety.chatter_variation=-1"], "chatter_variation"),
    (["plant_sim.safety.unrenewed_share=0"], None),                   # off
    (["plant_sim.safety.unrenewed_share=1"], "unrenewed_share"),
    (["plant_sim.safety.unrenewed_share=-0.5"], "unrenewed_share"),
]


@pytest.mark.parametrize("overrides, error", PLANT_PARAMETERS)
def test_the_bridge_parameters_are_validated_before_anything_runs(overrides, error):
    from neural_block_control.params.experiment import compose

    if error is None:
        compose("paper", "neural", overrides=overrides)
        return
    with pytest.raises(ValueError, match=error):
        compose("paper", "neural", overrides=overrides)


def test_the_damping_gain_is_capped_by_each_joints_least_inertia_over_its_range():
    """Sampled damping alone must not overshoot: Kd T / J <= 0.5 for each joint, J its least
    inertia 1 / (M^-1)_ii over the postures given, not the first one's (home)."""
    home, folded = np.diag([1 / 2.0, 1 / 0.5]), np.diag([1 / 3.0, 1 / 0.01])
    s = layer(damping=(20.0, 20.0), mobility=[home, folded])
    assert s.config.inertia == (2.0, pytest.approx(0.01))
    assert s.config.per_joint["damping"] == (20.0, pytest.approx(0.5 * 0.01 / T))
    assert len(s.config.capped) == 1 and s.config.capped[0].startswith("elbow: damping 20 lowered to 2 N m s/rad")


def test_a_coupled_arm_whose_mode_the_damper_would_reverse_gets_every_gain_scaled():
    """Three joints of 1 kg m^2 each alone, strongly coupled: each gain passes the per-joint
    rule (Kd T / J = 0.5), but the fast mode of M^-1 (eigenvalue 2.8) would lose 1.4 times its
    velocity per sample. Every gain is scaled alike until no mode reverses."""
    mobility = np.full((3, 3), 0.9) + 0.1 * np.eye(3)
    config = SafetyConfig(joints=("a", "b", "c"), effort_limit=(100.0,) * 3, sample_time=T,
                          damping=(200.0,), mobility=[mobility])
    kd = np.array(config.per_joint["damping"])
    assert kd == pytest.approx([200.0 / 1.4] * 3)
    root = np.sqrt(kd)
    assert np.linalg.eigvalsh(T * root[:, None] * mobility * root[None, :]).max() == pytest.approx(1.0)
    assert config.capped[-1].startswith("damping of every joint scaled by 0.714")
    with pytest.raises(ValueError, match="mobility"):
        SafetyConfig(joints=("a", "b"), effort_limit=(1.0, 1.0), sample_time=T, mobility=[mobility])


def test_the_pandas_damping_is_stable_wherever_the_arm_is_not_only_at_home():
    """The Panda's third joint weighs 0.54 kg m^2 at home and 0.019 with the arm stretched out
    (joint 4 near -0.2 rad). Capped at home, the watchdog's damping (10 N m s/rad) took 2.28 times
    a mode's velocity from it per sample there (the largest eigenvalue): reversed, and 1.28 times
    larger each sample, unstable. On postures drawn apart from those the caps were computed on,
    no mode of the capped damper reverses."""
    from neural_block_control.params import factory
    from neural_block_control.params.experiment import compose
    from sim_plant.model import ArmModel

    robot, _, config = factory.simulated_bridge(compose("paper", "neural", plant="panda").plant)
    model, rng = ArmModel.from_robot(robot), np.random.default_rng(7)
    lower, upper = robot.array("position_lower"), robot.array("position_upper")
    mobility = np.array([np.linalg.inv(model.mass_matrix(rng.uniform(lower, upper))) for _ in range(500)])
    root = np.sqrt(config.per_joint["damping"])
    share = np.linalg.eigvalsh(T * root[:, None] * mobility * root[None, :]).max()
    assert share <= 1.0, share


@pytest.mark.parametrize("plant", ["itl_2dof", "itl_2dof_urdf", "ur5"])
def test_the_paper_arms_e_stop_damps_it_to_a_stop_and_an_arm_with_brakes_is_disarmed(plant):
    """The paper's direct-drive arm has no brakes and gravity loads it: its overlays (the
    table and its URDF) ask for a category-1 E-stop (damped, then zero torque once still);
    the schema's default, category 0, stays for an arm on brakes (the UR5)."""
    from neural_block_control.params import factory
    from neural_block_control.params.experiment import compose

    _, _, config = factory.simulated_bridge(compose("paper", "neural", plant=plant).plant)
    s = SafetyLayer(config)
    s.arm()
    s.on_sample(0, [0.8] * len(config.joints), [0.5] * len(config.joints))
    for i in range(len(config.joints)):
        s.apply(i, 0, 1.0)
    assert s.state == ACTIVE
    s.emergency_stop(True)
    assert s.state == (DISARMED if plant == "ur5" else DAMPING), s.reason


def test_the_paper_arms_two_overlays_give_its_safety_layer_the_same_limits_and_gains():
    """config/robots/itl_2dof_urdf.yaml, the same arm through its URDF (the path to hardware),
    gives the layer the table's soft limits around the paper's trajectories and its damping,
    not the URDF's +-2 pi rad and 10 rad/s (before, a bridge given it let the elbow be driven
    at up to 10 rad/s anywhere in two turns)."""
    from neural_block_control.params import factory
    from neural_block_control.params.experiment import compose

    table, urdf = (factory.simulated_bridge(compose("paper", "neural", plant=plant).plant)[2]
                   for plant in ("itl_2dof", "itl_2dof_urdf"))
    assert urdf.per_joint == table.per_joint
    assert urdf.per_joint["position_min"] == (-1.5, -2.0) and urdf.per_joint["position_max"] == (1.5, 3.6)
    assert urdf.per_joint["velocity_max"] == (3.0, 8.0) and urdf.per_joint["damping"] == (20.0, 2.0)
    assert urdf.estop_damping and table.estop_damping and not urdf.tightened


def test_a_soft_limit_given_beyond_the_arms_own_range_is_the_arms_and_said():
    """The elbow's range cut to 3 rad under the overlay's soft limit of 3.6, and a velocity
    limit of 12 rad/s given over the URDF's 10: the layer takes the arm's own (a controller
    could otherwise hold the elbow against its hard stop at any torque), with a line for the
    bridge's log for each value it did not take."""
    from neural_block_control.params import factory
    from neural_block_control.params.experiment import compose

    exp = compose("paper", "neural", plant="itl_2dof_urdf",
                  overrides=["plant_sim.elbow.position_upper=3.0", "plant_sim.safety.velocity_max=[12.0]"])
    config = factory.simulated_bridge(exp.plant)[2]
    assert config.per_joint["position_max"] == (1.5, 3.0) and config.per_joint["velocity_max"] == (10.0, 10.0)
    assert list(config.tightened) == [
        "elbow: safety.position_max 3.6 is beyond the robot's position_upper; the layer keeps 3",
        "shoulder: safety.velocity_max 12 is beyond the robot's velocity_limit; the layer keeps 10",
        "elbow: safety.velocity_max 12 is beyond the robot's velocity_limit; the layer keeps 10"]
    s = SafetyLayer(config)
    s.arm()
    s.on_sample(0, [0.5, 3.0], [0.0, 0.0])   # the elbow at its stop
    s.apply(0, 0, 0.0)
    assert s.apply(1, 0, 1.0) == [(0, 0.0), (1, 0.0)]   # no torque pushing on into it
    assert s.apply(1, 0, -1.0) == [(1, -1.0)] and s.count("soft_limited") == 1


@pytest.mark.parametrize("robot", ["panda", "itl_2dof"])
def test_soft_limits_default_to_the_robots_and_the_damping_to_a_stable_gain(robot):
    from neural_block_control.params import factory
    from neural_block_control.params.experiment import compose

    exp = compose("paper", "neural", plant=robot)
    arm, _, config = factory.simulated_bridge(exp.plant)
    t = config.per_joint
    if robot == "panda":   # no safety.* given: the URDF's <limit>
        assert list(t["position_min"]) == arm.array("position_lower").tolist()
        assert list(t["position_max"]) == arm.array("position_upper").tolist()
        assert list(t["velocity_max"]) == arm.array("velocity_limit").tolist()
    else:                  # config/robots/itl_2dof.yaml gives its own, around the paper's trajectories
        assert t["position_max"] == (1.5, 3.6) and t["damping"] == (20.0, 2.0)
    assert all(kd * T / j <= 0.5 + 1e-12 for kd, j in zip(t["damping"], config.inertia))


# ------------------------------------------------------------------------------ random walks
def test_any_sequence_of_messages_leaves_the_amplifier_bounded_and_told():
    """Seeded random walks of everything that reaches the layer (samples with NaN, infinite
    and far-out measurements, commands of any value through check() and apply() as BridgeCore
    calls them, arm, disarm, E-stop) against an amplifier that holds each joint's last write.
    After every call: what the amplifier holds is what the layer says it output (no torque
    changed without a write), finite and within the effort limits; zero unless active or
    damping; in damping within the damping bound, against the joint's motion, and zero for a
    joint that cannot be seen; with the E-stop engaged, disarmed; and a latched arm goes
    active again only through a granted arm request."""
    import random

    bound = (45.0, 4.5)   # layer()'s damping_limit
    visited = set()
    for seed in range(60):
        rng = random.Random(seed)
        s = layer(torque_rate_limit=rng.choice((0.0, 2000.0)), chatter_window=rng.choice((0, 8)))
        amplifier = [0.0, 0.0]
        k, granted = 0, False
        q = [0.0, 0.0]
        velocity = [0.0, 0.0]   # what the arm's motion was at the newest sample (NaN: unseen)
        seen, seen_k = [math.nan, math.nan], [0, 0]   # each joint's last plausible position, its sample
        for _ in range(250):
            before = s.state
            granted = False
            op = rng.random()
            if op < 0.35:
                k += rng.choice((1, 1, 1, 2))
                if rng.random() < 0.4:   # the arm at rest
                    q, dq = [x if math.isfinite(x) else 0.0 for x in q], [0.0, 0.0]
                else:
                    q = [hostile_value(rng, 2.5) if rng.random() < 0.3 else rng.uniform(-1.0, 1.0) for _ in JOINTS]
                    dq = [hostile_value(rng, 10.0) if rng.random() < 0.3 else rng.uniform(-1.0, 1.0) for _ in JOINTS]
                # the documented rule: NaN is not measured (differenced from the joint's last plausible
                # position over the samples since), a measured velocity beyond 4 x velocity_max (3, 8)
                # or anything else non-finite unseen
                velocity = []
                for i, (x, v) in enumerate(zip(q, dq)):
                    if v != v:
                        v = 0.0 if seen[i] != seen[i] else (x - seen[i]) / ((k - seen_k[i]) * T)
                    elif math.isfinite(v) and abs(v) > 4.0 * (3.0, 8.0)[i]:
                        v = math.nan
                    if math.isfinite(x + v):
                        seen[i], seen_k[i] = x, k
                    velocity.append(v if math.isfinite(x + v) else math.nan)
                writes = s.on_sample(k, q, dq, published=rng.random() < 0.95)
            elif op < 0.85:
                joint = rng.randrange(2)
                value = s.check(joint, [JOINTS[joint]], [hostile_value(rng, 200.0)])
                writes = (s.apply(joint, k - rng.choice((0, 0, 0, 1, 3)), value) or []) if value is not None else []
            elif op < 0.92:
                granted, _ = s.arm()
                writes = []
            elif op < 0.96:
                writes = s.disarm()
            else:
                writes = s.emergency_stop(rng.random() < 0.6)
            for i, tau in writes:
                amplifier[i] = tau
            where = f"seed {seed}, sample {k}, {before} -> {s.state}"
            assert amplifier == s.output, where
            assert all(math.isfinite(t) and abs(t) <= lim for t, lim in zip(amplifier, LIMITS)), where
            if s.state in (DISARMED, ARMED, STOPPED):
                assert amplifier == [0.0, 0.0], where
            if s.state == DAMPING:
                assert all(abs(t) <= b for t, b in zip(amplifier, bound)), where
                assert all(t == 0.0 if v != v else t * v <= 0.0 for t, v in zip(amplifier, velocity)), where
            visited.add(s.state)
            if s.estop_engaged:
                assert s.state == DISARMED, where
            if before in (DAMPING, STOPPED):
                assert s.state in (before, STOPPED, DISARMED) or (s.state == ARMED and granted), where
    assert visited == {DISARMED, ARMED, ACTIVE, DAMPING, STOPPED}
