"""The plant side without ROS (loop/bridge.py with the simulated arm of loop/backend.py): the
realtime arm never waits (a command acts from when it arrives, a late one when it comes, no
sample is deferred, a stall is caught up), lockstep integrates when every command is in,
the actuation delay, and the probe's faults refused at the core. Times are injected, so
these are exact and need no DDS."""
from __future__ import annotations

import numpy as np
import pytest

from neural_block_control.loop import codec as wire
from neural_block_control.loop.bridge import BridgeCore
from neural_block_control.loop.safety import ACTIVE, ARMED, DAMPING, DISARMED, STOPPED
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose
from sim_plant.actuator import DelayLine

T = 0.0025
T_NS = 2_500_000


def make(mode: str = "realtime", *, delay: float = 0.0, arm: bool = True, **overrides):
    """A core over the paper's simulated arm, started (sample 0 published at t = 0), and a
    twin plant stepped by hand for the expected physics."""
    sets = [f"plant_sim.actuation_delay={delay!r}"] + [f"plant_sim.{k}={v!r}" for k, v in overrides.items()]
    exp = compose("paper", "neural", overrides=sets)
    _, backend, safety = factory.simulated_bridge(exp.plant)
    core = BridgeCore(backend, safety, realtime=mode == "realtime")
    core.start(arm=arm)
    core.gate.published(0.0)
    _, twin = factory.plant(exp.plant)
    return core, twin


def command(core: BridgeCore, joint: int, k: int, effort: float, now: float, name: str | None = None) -> bool:
    name = core.joints[joint] if name is None else name
    return core.on_command(joint, wire.encode_joint_state(k * T_NS, (name,), (), (), (effort,)), now)


def positions(core: BridgeCore) -> list[float]:
    return list(core.sample.q)


def near(values: list[float]) -> object:
    """Realtime switch times are sums of floats (k T + offset): equal to rounding."""
    return pytest.approx(values, rel=0, abs=1e-15)


def test_a_command_acts_from_the_moment_it_arrives_within_its_sample():
    core, twin = make()
    command(core, 0, 0, 10.0, 0.0001)    # sample 0: both first commands, the arm goes active
    command(core, 1, 0, 1.0, 0.0001)
    core.tick(T)
    command(core, 0, 1, 20.0, T + 0.0003)   # 0.3 ms into sample 1
    command(core, 1, 1, 2.0, T + 0.0007)
    steps = core.tick(2 * T)
    assert len(steps) == 1 and steps[0].row.late == 0
    twin.step_piecewise([(0.0, [0.0, 0.0]), (0.0001, [10.0, 1.0])])
    applied = twin.step_piecewise([(0.0, [10.0, 1.0]), ((T + 0.0003) - T, [20.0, 1.0]),
                                   ((T + 0.0007) - T, [20.0, 2.0])])
    assert positions(core) == twin.measured()[0]                    # exact: same switch times
    assert core.sample.effort == applied.tolist()                   # the mean applied torque
    assert core.sample.effort[0] == pytest.approx(10.0 + 10.0 * (T - 0.0003) / T)
    assert steps[0].row.arrival == pytest.approx((0.0003, 0.0007))


def test_no_sample_waits_for_a_missing_command():
    """The tick at (k + 1) T integrates sample k with what has come (the held torque), at once."""
    core, twin = make()
    command(core, 0, 0, 20.0, 0.0001)
    command(core, 1, 0, 2.0, 0.0001)
    core.tick(T)
    command(core, 0, 1, 30.0, T + 0.0002)          # the elbow's answer to sample 1 does not come
    steps = core.tick(2 * T)
    assert core.gate.k == 2 and steps[0].row.late == 1
    twin.step_piecewise([(0.0, [0.0, 0.0]), (0.0001, [20.0, 2.0])])
    twin.step_piecewise([(0.0, [20.0, 2.0]), (0.0002, [30.0, 2.0])])   # the elbow holds 2 N m
    assert positions(core) == near(twin.measured()[0])


def test_a_late_command_acts_when_it_comes_in_the_next_sample():
    core, twin = make()
    command(core, 0, 0, 20.0, 0.0001)
    command(core, 1, 0, 2.0, 0.0001)
    core.tick(T)
    command(core, 0, 1, 30.0, T + 0.0001)
    steps = core.tick(2 * T)                        # sample 1 ends without the elbow's command
    command(core, 1, 1, 3.0, 2 * T + 0.0004)        # ... which comes 0.4 ms into sample 2: late
    command(core, 0, 2, 31.0, 2 * T + 0.0005)
    steps += core.tick(3 * T)
    assert [s.row.late for s in steps] == [1, 1]    # the elbow's command for 2 never came
    for segments in ([(0.0, [0.0, 0.0]), (0.0001, [20.0, 2.0])],
                     [(0.0, [20.0, 2.0]), (0.0001, [30.0, 2.0])],
                     [(0.0, [30.0, 2.0]), (0.0004, [30.0, 3.0]), (0.0005, [31.0, 3.0])]):
        twin.step_piecewise(segments)
    assert positions(core) == near(twin.measured()[0])


def test_a_stall_is_caught_up_on_the_wall_clock_and_does_not_trip_the_watchdog():
    """The arm does not wait for its bridge either: a tick 10 periods late integrates the
    ten samples (the held torque), publishes only the newest; the unpublished samples could
    not be answered, so they do not count for the watchdog."""
    core, twin = make()
    command(core, 0, 0, 20.0, 0.0001)
    command(core, 1, 0, 2.0, 0.0001)
    steps = core.tick(10 * T + 0.0001)
    assert len(steps) == 10 and core.gate.k == 10 and core.safety.state == ACTIVE
    twin.step_piecewise([(0.0, [0.0, 0.0]), (0.0001, [20.0, 2.0])])
    for _ in range(9):
        twin.step([20.0, 2.0])
    assert positions(core) == near(twin.measured()[0])
    assert core.tick(10 * T + 0.0002) == []          # the next sample has not ended yet


def test_a_dead_controller_latches_damping_within_the_watchdogs_periods():
    core, _ = make(watchdog_periods=4)
    for k in range(20):
        command(core, 0, k, 5.0, k * T + 0.0002)
        if k <= 10:
            command(core, 1, k, 0.5, k * T + 0.0002)   # the elbow's controller dies after 10
        core.tick((k + 1) * T)
        if core.safety.state == DAMPING:
            break
    assert core.gate.k == 15   # the command of sample 10 held over samples 11..14, damping from 15
    assert "elbow (last sample 10)" in core.safety.reason
    limit = core.safety.config.per_joint["damping_limit"]
    for k in range(15, 400):                           # the shoulder still commands: refused
        command(core, 0, k, 5.0, k * T + 0.0002)
        core.tick((k + 1) * T)
        assert all(abs(e) <= b + 1e-12 for e, b in zip(core.sample.effort, limit)), k
    assert core.safety.count("refused_while_latched") > 300


def test_the_actuation_delay_adds_to_the_arrival_in_realtime():
    core, twin = make(delay=0.001)
    command(core, 0, 0, 20.0, 0.0003)
    command(core, 1, 0, 2.0, 0.0003)
    core.tick(T)
    twin.step_piecewise([(0.0, [0.0, 0.0]), (0.0013, [20.0, 2.0])])
    assert positions(core) == near(twin.measured()[0])


@pytest.mark.parametrize("delay", [0.0, 0.0011, 0.0025, 0.004])
def test_lockstep_integrates_when_every_command_is_in_with_the_delay_on_simulated_time(delay):
    """Command k acts at k T + actuation_delay (the DelayLine's rule, as the in-process loop
    applies it); with no delay each sample is ArmPlant.step of the commands, bit for bit."""
    core, twin = make("lockstep", delay=delay)
    line = DelayLine(2, T)
    rng = np.random.default_rng(3)
    for k in range(40):
        tau = [float(rng.uniform(-40, 40)), float(rng.uniform(-4, 4))]
        assert not command(core, 1, k, tau[1], 1e3)   # wall time is irrelevant in lockstep
        assert command(core, 0, k, tau[0], 1e3)       # the last one completes the sample
        step = core.advance()
        for j in (0, 1):
            line.push(j, k * T + delay, tau[j])
        applied = twin.step_piecewise(line.segments(k * T))
        if delay == 0.0:
            assert len(line.segments((k + 1) * T)) == 1
        assert positions(core) == twin.measured()[0] and core.sample.effort == applied.tolist()
        assert step.row.late == 0 and step.row.k == k


def test_lockstep_with_no_delay_is_the_plants_zero_order_hold():
    core, twin = make("lockstep")
    for k in range(5):
        command(core, 0, k, 10.0 + k, 0.0)
        command(core, 1, k, 1.0 - k, 0.0)
        core.advance()
        assert core.sample.effort == twin.step([10.0 + k, 1.0 - k]).tolist()
        assert positions(core) == twin.measured()[0]


PROBE = [  # the fault probe's commands, sent in realtime while the arm is active
    ("future", lambda k: wire.encode_joint_state((k + 2000) * T_NS, ("elbow",), (), (), (15.0,))),
    ("wrong_joint", lambda k: wire.encode_joint_state(k * T_NS, ("",), (), (), (15.0,))),
    ("malformed", lambda k: wire.encode_joint_state(k * T_NS, ("elbow",), (), (), (15.0,))[:-5]),
    ("malformed", lambda k: b"\x00\x00\x00\x00" + wire.encode_joint_state(k * T_NS, ("elbow",), (), (), (1.0,))[4:]),
    ("malformed", lambda k: b""),
    ("non_finite", lambda k: wire.encode_joint_state(k * T_NS, ("elbow",), (), (), (float("nan"),))),
    ("off_grid", lambda k: wire.encode_joint_state(k * T_NS + 7, ("elbow",), (), (), (15.0,))),
]


@pytest.mark.parametrize("reason, make_bytes", PROBE, ids=[p[0] for p in PROBE])
def test_the_probes_commands_are_refused_and_do_not_block_the_real_ones(reason, make_bytes):
    core, _ = make()
    command(core, 0, 0, 0.0, 0.0001)
    command(core, 1, 0, -1.0, 0.0001)
    core.tick(T)
    assert not core.on_command(1, make_bytes(1), T + 0.0001)
    assert core.safety.count(f"refused_{reason}") == 1
    command(core, 0, 1, 0.0, T + 0.0002)
    command(core, 1, 1, -2.0, T + 0.0002)            # the real controller's command still acts
    core.tick(2 * T)
    assert core.safety.output[1] == -2.0 and core.gate.newest[1] == 1


def test_an_excessive_command_is_clamped_and_counted():
    core, _ = make()
    command(core, 0, 0, 0.0, 0.0001)
    command(core, 1, 0, 1000.0, 0.0001)
    core.tick(T)
    assert core.sample.effort[1] == pytest.approx(15.0 * (T - 0.0001) / T)
    assert core.safety.count("clamped") == 1


def test_a_bridge_that_is_not_armed_applies_nothing():
    core, twin = make(arm=False)
    assert core.safety.state == DISARMED
    command(core, 0, 0, 50.0, 0.0001)
    command(core, 1, 0, 5.0, 0.0001)
    core.tick(T)
    twin.step([0.0, 0.0])
    assert core.sample.effort == [0.0, 0.0] and positions(core) == twin.measured()[0]
    assert core.safety.count("refused_while_disarmed") == 2
    assert core.arm()[0]
    command(core, 0, 1, 50.0, T + 0.0001)
    assert core.safety.state == ARMED                  # until the elbow's first command is in
    command(core, 1, 1, 5.0, T + 0.0003)
    assert core.safety.state == ACTIVE
    core.tick(2 * T)
    twin.step_piecewise([(0.0, [0.0, 0.0]), (0.0003, [50.0, 5.0])])   # both from the activation
    assert positions(core) == near(twin.measured()[0])


def test_lockstep_needs_a_backend_that_steps_on_demand():
    core, _ = make()

    class Drive:
        joints, effort_limits, sample_time, steps_on_demand = core.joints, (150.0, 15.0), T, False

    with pytest.raises(ValueError, match="lockstep"):
        BridgeCore(Drive(), core.safety.config, realtime=False)


def test_a_sample_is_integrated_once_its_commands_are_in_and_again_if_a_write_follows():
    """Once every fresh command of a sample is in, the simulated arm integrates it ahead (the
    tick then only measures, as a drive does); a write that acts later in the same sample
    (here the E-stop, category 0: zero torque at once) makes it integrate again: the physics
    is the same either way."""
    core, twin = make(**{"safety.estop_damping": False})
    command(core, 0, 0, 10.0, 0.0001)
    command(core, 1, 0, 1.0, 0.0001)
    assert core.backend._k == 1                     # integrated ahead
    core.tick(T)
    command(core, 0, 1, 20.0, T + 0.0003)
    command(core, 1, 1, 2.0, T + 0.0003)
    assert core.backend._k == 2
    core.emergency_stop(True, T + 0.001)
    assert core.backend._k == 1 and core.backend.undone == 1
    core.tick(2 * T)
    twin.step_piecewise([(0.0, [0.0, 0.0]), (0.0001, [10.0, 1.0])])
    twin.step_piecewise([(0.0, [10.0, 1.0]), ((T + 0.0003) - T, [20.0, 2.0]), ((T + 0.001) - T, [0.0, 0.0])])
    assert positions(core) == near(twin.measured()[0]) and core.safety.state == DISARMED


def ur5(**overrides):
    """A realtime core over the simulated UR5 (its overlay: holding brakes), armed and started
    at its home posture, where gravity loads every joint but the first and last."""
    sets = [f"plant_sim.{k}={v!r}" for k, v in overrides.items()]
    exp = compose("paper", "neural", plant="ur5", overrides=sets)
    robot, backend, safety = factory.simulated_bridge(exp.plant)
    core = BridgeCore(backend, safety, realtime=True)
    core.start(arm=True)
    core.gate.published(0.0)
    from sim_plant.model import ArmModel
    return core, ArmModel.from_robot(robot).gravity(np.array(robot.home_positions)), exp


def test_an_arm_on_its_brakes_does_not_move_until_the_bridge_is_active():
    """Realtime, the arm is sampled from t = 0 whether or not the loop is up: armed and waiting
    for every joint's first command, the UR5 at home fell at zero torque (wrist_1 at 0.3 rad/s
    in 20 ms), and the controllers, when they came, met an arm already falling; one start in
    three latched the chatter guard. On its brakes it stays put until the bridge is active,
    and from then on the physics is the brakeless arm's."""
    core, gravity, exp = ur5()
    home = list(core.sample.q)
    for k in range(1, 9):
        core.tick(k * T)
    assert core.safety.state == ARMED and core.backend.braked_samples == 8
    assert core.sample.q == home and core.sample.dq == [0.0] * 6
    free, _, _ = ur5(holding_brake=False)
    for k in range(1, 9):
        free.tick(k * T)
    assert free.backend.braked_samples == 0 and max(abs(a - b) for a, b in zip(free.sample.q, home)) > 1e-3
    # every joint's first command at sample 8 (holding gravity): active, and the physics from then
    for i, tau in enumerate(gravity):
        command(core, i, 8, float(tau), 8 * T + 0.0004)
    assert core.safety.state == ACTIVE
    core.tick(9 * T)
    _, twin = factory.plant(exp.plant)
    twin.step_piecewise([(0.0, [0.0] * 6), (0.0004, gravity.tolist())])
    assert core.backend.braked_samples == 8
    assert core.sample.q == near(twin.measured()[0])


@pytest.mark.parametrize("holding_brake", [True, False])
def test_a_dead_controller_leaves_an_arm_with_brakes_on_them_not_sinking_through_damping(holding_brake):
    """Damping holds no gravity. The UR5 at home, its controllers silent after one command
    holding gravity: the watchdog latches damping at 0.0275 s. With brakes, the layer stops it
    brake_after (0.05 s) later and the brakes hold brake_engage_time after that: its elbow
    moves 0.06 rad in all. Before, damping lasted until the arm was still, 4.8 s later, with
    the shoulder fallen 2.9 rad; and so it does still on an arm without brakes."""
    core, gravity, _ = ur5(holding_brake=holding_brake)
    home = np.array(core.sample.q)
    for i, tau in enumerate(gravity):
        command(core, i, 0, float(tau), 0.0001)
    states = {}
    for k in range(1, 401):                       # 1 s
        core.tick(k * T)
        states.setdefault(core.safety.state, k)
    travel = np.abs(np.array(core.sample.q) - home)
    assert states[DAMPING] == 11                  # watchdog_periods = 10
    if holding_brake:
        assert states[STOPPED] == 11 + 20 and "brake_after" in core.safety.reason
        assert core.backend.braked_samples >= 400 - 31 - 20 and core.sample.dq == [0.0] * 6
        assert travel.max() < 0.1
    else:
        assert STOPPED not in states and core.backend.braked_samples == 0
        assert travel.max() > 1.0                 # the shoulder, falling through the damping


#: the Panda stretched out (joint 4 at -0.23 rad): its third joint's inertia 0.019 kg m^2 of the
#: 0.54 at home, and its fastest damped mode that of joints 1, 3 and 5 together
STRETCHED = [-1.57, 0.13, -0.75, -0.23, 1.48, 2.9, 1.61]
THROUGH = [0.19, 0.0, -0.41, 0.0, 0.35, 0.0, 0.0]    # rad/s, along that mode


def test_the_damping_of_a_panda_moving_through_its_stretched_posture_slows_it_without_shaking_it():
    """The Panda without brakes, its controllers silent while it moves through its stretched
    posture. With the gains capped at home the damper reversed joints 1, 3, 5 and 7 on 118-119
    of the first 120 samples of damping and shook joint 3 from 0.40 up to 0.98 rad/s, joint 5
    from 0.38 to 1.05: a limit cycle against the damping bound, the arm never still. Capped over
    the arm's range: at most 3 reversals, and none of those joints faster than it came in."""
    exp = compose("paper", "neural", plant="panda", overrides=["plant_sim.holding_brake=false"])
    robot, backend, safety = factory.simulated_bridge(exp.plant)
    backend.plant.reset(STRETCHED, THROUGH)
    core = BridgeCore(backend, safety, realtime=True)
    core.start(arm=True)
    core.gate.published(0.0)
    from sim_plant.model import ArmModel

    model = ArmModel.from_robot(robot)
    coulomb, viscous = robot.array("coulomb_friction"), robot.array("viscous_friction")
    dq = []
    for k in range(1, 30 + 120):
        if k <= 20:   # gravity and friction held: the arm coasts through the posture
            q, v = np.array(core.sample.q), np.array(core.sample.dq)
            for i, tau in enumerate(model.gravity(q) + coulomb * np.sign(v) + viscous * v):
                command(core, i, k - 1, float(tau), (k - 1) * T + 0.0001)
        core.tick(k * T)
        if core.safety.state == DAMPING:
            dq.append(core.sample.dq)
    dq = np.array(dq)
    assert len(dq) == 120                              # from sample 30 (watchdog_periods = 10) on
    reversals = (np.sign(dq[1:]) != np.sign(dq[:-1])).sum(axis=0)
    assert reversals.max() <= 5, reversals
    mode = [0, 2, 4, 6]            # joint 2 falls through the damping, as on any brakeless arm
    peak = np.abs(dq[:, mode]).max(axis=0)
    assert (peak <= np.abs(dq[0, mode]) + 0.01).all(), (peak, dq[0])   # none sped up by the damper


def test_the_brakes_hold_again_their_engage_time_after_a_disarm():
    """Disarmed while driving: zero torque at once, and the arm moves at zero torque until the
    brakes have closed (brake_engage_time, 0.05 s: 20 samples), then it is held where it is."""
    core, gravity, _ = ur5()
    for i, tau in enumerate(gravity):
        command(core, i, 0, float(tau), 0.0001)
    core.tick(T)
    core.disarm(T + 0.0002)
    assert core.safety.state == DISARMED
    trace = []
    for k in range(2, 30):
        core.tick(k * T)
        trace.append((core.backend.braked_samples, list(core.sample.q), list(core.sample.dq)))
    # trace[i] ends sample i + 1; samples 1..21 start before 0.0027 + 0.05 s: free (the arm
    # falls), sample 22 on: held
    assert [braked for braked, _, _ in trace][:21] == [0] * 21
    assert trace[20][2][3] != 0.0 and abs(trace[20][1][3] - trace[0][1][3]) > 1e-3   # wrist_1 fell
    held = trace[21:]
    assert all(braked >= 1 for braked, _, _ in held)
    assert all(q == held[0][1] and dq == [0.0] * 6 for _, q, dq in held)
    # armed again: still on the brakes until every joint's first command
    assert core.arm()[0]
    core.tick(31 * T)
    assert core.sample.q == held[0][1] and core.safety.state == ARMED


HELD = [  # what the joints send while sample 0 is held; whether the clock may start; refusals
    ([(0, 0, "shoulder", 1.0), (1, 0, "elbow", 0.5)], True, 0),
    ([(0, 0, "shoulder", 1.0)], False, 0),                                  # the elbow's is not in
    ([(0, 0, "shoulder", 1.0), (1, 0, "shoulder", 0.5)], False, 1),         # misnamed
    ([(0, 0, "shoulder", 1.0), (1, 0, "elbow", float("nan"))], False, 1),   # non-finite
    ([(0, 0, "shoulder", 1.0), (1, 3, "elbow", 0.5)], False, 1),            # ahead of sample 0
]


@pytest.mark.parametrize("sent, starts, refused", HELD)
def test_a_held_start_waits_for_a_valid_answer_to_sample_0_from_every_joint_and_applies_none(sent, starts, refused):
    """Realtime over the simulated arm, armed at the start: the start is held until every
    joint has answered sample 0 (proving its state and reference reach its controller); the
    answers are checked as any command, refused ones counted, and none acts."""
    core, _ = make()
    assert core.holds_start() and core.waiting_at_start() == [0, 1]
    results = [core.on_start_command(i, wire.encode_joint_state(k * T_NS, (name,), (), (), (value,)), 0.001)
               for i, k, name, value in sent]
    assert results[-1] == starts and not any(results[:-1])
    assert core.safety.state == ARMED and core.safety.output == [0.0, 0.0] and core.gate.newest == [-1, -1]
    assert core.safety.refused == refused
    assert core.on_start_command(0, b"\x00\x01", 0.001) is False and core.safety.count("refused_malformed") == 1


def test_a_held_start_counts_only_answers_in_time_for_the_newest_publication():
    """An answer later than the watchdog's span (10 samples, 25 ms) after sample 0 went out is
    a controller that was stalled (a participant joining can stall the others): it does not
    count; after the next publication, prompt answers from every joint start the clock."""
    core, _ = make()
    core.holds_start()
    answer = [wire.encode_joint_state(0, (name,), (), (), (1.0,)) for name in core.joints]
    assert not core.on_start_command(0, answer[0], 0.001)
    assert not core.on_start_command(1, answer[1], 0.030)      # 30 ms after: stalled
    assert core.waiting_at_start() == [1]
    core.restart_answers()
    core.gate.published(0.200, again=True)                      # sample 0 again, 0.2 s on
    assert not core.on_start_command(1, answer[1], 0.201)
    assert core.waiting_at_start() == [0]                       # every joint answers each publication
    assert core.on_start_command(0, answer[0], 0.2249)
    assert core.safety.state == ARMED and core.safety.output == [0.0, 0.0]


@pytest.mark.parametrize("mode, arm", [("lockstep", True), ("realtime", False)])
def test_only_a_realtime_simulator_armed_at_the_start_holds_it(mode, arm):
    core, _ = make(mode, arm=arm)
    assert not core.holds_start() and core.waiting_at_start() == []
