"""The simulated arm's end stops (sim_plant/plant.py, docs/robots.md "End stops"): a joint's
URDF range is a rigid, inelastic stop, each strike is counted and said, also by a simulated
drive that integrates ahead, and an in-process run reports it."""
from __future__ import annotations

import numpy as np
import pytest

from neural_block_control.app.output import metrics_table
from neural_block_control.app.simulate import run_in_process
from neural_block_control.loop.backend import SimulatedArm
from neural_block_control.loop.series import end_stop_summary
from neural_block_control.params import files as cfg
from neural_block_control.params.experiment import compose
from sim_plant.params import ArmParams
from sim_plant.plant import ArmPlant
from sim_plant.robot import Robot

T = 0.0025
STOPS = {"position_lower": {"shoulder": -0.3, "elbow": -0.2}, "position_upper": {"shoulder": 0.3, "elbow": 0.2}}


@pytest.fixture(scope="module")
def robot(repo_root) -> Robot:
    """The paper's arm with a narrow range on both joints."""
    table = cfg.for_node(cfg.read_parameter_file(repo_root / "config" / "robots" / "itl_2dof.yaml"), "plant_sim")
    return Robot.from_arm(ArmParams.from_parameters(table)).with_joints(**STOPS)


def _push(plant: ArmPlant, tau, samples: int) -> np.ndarray:
    """Hold tau for `samples` samples; the positions after each."""
    return np.array([(plant.step(tau), plant.q)[1] for _ in range(samples)])


@pytest.mark.parametrize("fast_path", [True, False], ids=["floats", "arrays"])
def test_a_joint_driven_into_its_stop_stops_dead_on_it_and_one_strike_is_said(robot, fast_path):
    plant = ArmPlant(robot, sample_time=T, fast_path=fast_path)
    q = _push(plant, [30.0, 3.0], 400)   # the shoulder reaches its stop at ~0.29 s, the elbow never
    assert q[:, 0].max() == 0.3 and q[-1, 0] == 0.3 and plant.dq[0] == 0.0   # on it, at rest
    assert q[:, 1].max() < 0.2
    assert plant.end_stop_strikes == [1, 0]   # resting against it under the torque is no new strike
    events = plant.drain_end_stop_events()
    assert len(events) == 1 and "shoulder's upper end stop (0.3 rad) at 1.81 rad/s" in events[0], events
    assert plant.drain_end_stop_events() == []
    q = _push(plant, [-30.0, -3.0], 400)   # pulled away: it leaves the stop and strikes the other
    assert q[0, 0] < 0.3 and q[:, 0].min() == -0.3
    assert plant.end_stop_strikes == [2, 0]
    assert "shoulder's lower end stop (-0.3 rad)" in plant.drain_end_stop_events()[0]


def test_the_float_and_array_paths_strike_alike(robot):
    a, b = (ArmPlant(robot, sample_time=T, fast_path=fast) for fast in (True, False))
    np.testing.assert_allclose(_push(a, [30.0, 3.0], 300), _push(b, [30.0, 3.0], 300), rtol=0, atol=1e-12)
    assert a.end_stop_strikes == b.end_stop_strikes == [1, 0]


def test_an_arm_without_a_range_has_no_stops(robot):
    free = robot.with_joints(position_lower={"shoulder": -np.inf}, position_upper={"shoulder": np.inf})
    plant = ArmPlant(free, sample_time=T)
    assert _push(plant, [30.0, 0.0], 400)[-1, 0] > 1.0 and plant.end_stop_strikes == [0, 0]


def test_a_strike_integrated_ahead_and_undone_counts_once(robot):
    """A simulated drive integrates a sample ahead (realtime) and again when a late command
    changes it: its strike is counted once, and said only once the sample is read."""
    def run(late: bool) -> tuple[list[int], list[str], int]:
        arm = SimulatedArm(ArmPlant(robot, sample_time=T), robot.joint_names, [150.0, 15.0])
        said = []
        for k in range(200):
            arm.read(k)
            said += arm.drain_events()
            for joint, tau in enumerate((30.0, 3.0)):
                arm.write(joint, tau, k * T)
            arm.prepare(k + 1)
            if late:   # the same torque again, 1 ms into the sample: the sample is integrated again
                if arm.drain_events():
                    raise AssertionError("a strike of a sample integrated ahead was said before it was read")
                arm.write(0, 30.0, k * T + 0.001)
        arm.read(200)
        return arm.plant.end_stop_strikes, said + arm.drain_events(), arm.undone

    plain, late = run(False), run(True)
    assert late[2] == 200 and plain[2] == 0
    assert plain[0] == late[0] == [1, 0]
    assert plain[1] == late[1] and len(late[1]) == 1


@pytest.mark.slow   # the in-process runner end to end: an experiment composed, run and measured
def test_an_in_process_run_that_strikes_a_stop_reports_it():
    """The paper's elbow reference reaches 37 pi / 36 rad: with the elbow's range cut to 3 rad the
    guards refuse the reference beyond it, the soft limit cuts the torque pushing out, and
    the elbow still coasts into its stop: metrics.json and the summary say so."""
    exp = compose("paper", "neural", plant="itl_2dof_urdf",
                  overrides=["plant_sim.elbow.position_upper=3.0", "plant_sim.duration=1.5"])
    _, metrics = run_in_process(exp)
    stops = metrics["end_stops"]
    assert stops["strikes"] == {"elbow": 1} and stops["first_at_s"] == pytest.approx(1.235, abs=1e-12), stops
    assert len(stops["events"]) == 1 and "elbow's upper end stop (3 rad)" in stops["events"][0]
    assert "end stops struck (a real arm would strike its hard stops): elbow 1, the first at 1.235 s" \
        in metrics_table(metrics)
    _, untouched = run_in_process(compose("paper", "neural", plant="itl_2dof_urdf",
                                          overrides=["plant_sim.duration=1.5"]))
    assert "end_stops" not in untouched


NAN = float("nan")


@pytest.mark.parametrize("rows, expected", [
    ([[0, 0], [0, 0]], None),                                            # never struck
    ([[0, 0], [0, 1], [0, 1], [1, 1]], {"strikes": {"a": 1, "b": 1}, "first_at_s": 0.005}),
    ([[0, 0], [NAN, NAN], [2, 0]], {"strikes": {"a": 2}, "first_at_s": 0.0075}),   # a row lost
    ([[NAN, NAN]], None),                                                # no row at all
])
def test_the_summary_of_the_strikes_names_each_joint_that_struck_and_the_first_time(rows, expected):
    """metrics.json's end_stops from each sample's strikes so far, in process and from step
    timing alike (loop/series.py): the time is the end of the sample the first came in."""
    assert end_stop_summary(np.array(rows, dtype=float), ("a", "b"), T) == expected


def test_the_drive_emulator_says_a_strike_of_its_arm(robot):
    """The UDP drive emulator's arm (a stand-in for a real one) has the same stops, and its
    log says each strike among the drive's events."""
    from neural_block_control.loop import drive_protocol as proto
    from neural_block_control.loop.drive_emulator import DriveEmulator

    drive = DriveEmulator(ArmPlant(robot, sample_time=T / 4), [150.0, 15.0])
    events = []
    for seq in range(1, 1601):   # 1 s of servo cycles, a fresh command into the stop on each
        assert drive.receive(proto.encode_command(proto.Command(7, seq, 123, (30.0, 3.0), proto.ENABLE)))
        drive.cycle()
        events += drive.events
        drive.events.clear()
    strikes = [e for e in events if "end stop" in e]
    assert drive.plant.q[0] == 0.3 and len(strikes) == 1 and "shoulder's upper end stop" in strikes[0], events


def test_a_joint_started_on_its_stop_rests_there_without_a_strike(robot):
    plant = ArmPlant(robot, sample_time=T)
    plant.reset((0.3, 0.0), (0.0, 0.0))
    q = _push(plant, [30.0, 0.0], 100)
    assert (q[:, 0] == 0.3).all() and plant.end_stop_strikes == [0, 0] and plant.drain_end_stop_events() == []
