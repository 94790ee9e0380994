"""The realtime plant's deadline logic, on a real PlantNode (rclpy, no graph needed): a tick
decides per joint whether the command of the sample that ended is fresh, and a state that
went out late (a delayed tick) still gets its full period."""
from __future__ import annotations

import time

import pytest

from neural_block_control.loop import codec as wire

from ros_helpers import PAPER_FILES, in_this_process, ros_env

pytestmark = pytest.mark.ros


@pytest.fixture
def plant():
    """A realtime plant_sim node, started (as after the graph check) but not spun: the test
    calls its tick and command callbacks itself."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from neural_block_control.nodes.plant_node import PlantNode

    args = ["plant_sim", "--ros-args", *(a for f in PAPER_FILES for a in ("--params-file", str(f))),
            "-p", "mode:=realtime", "-p", "thread_priority:=0"]
    with in_this_process(ros_env()):
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        node = PlantNode()
        node.destroy_timer(node._start_timer)
        node._running = True
        node._t_start = node._t_tick = time.perf_counter()
        node._publish_sample()
        yield node
        node.destroy_node()
        rclpy.try_shutdown()


def command(node, joint_index: int, k: int, effort: float) -> None:
    joint = node.joints[joint_index]
    node._on_command(joint_index, wire.encode_joint_state(k * node.t_ns, (joint,), (), (), (effort,)))


def test_fresh_commands_are_applied_and_the_sample_advances(plant):
    command(plant, 0, 0, 1.0)
    command(plant, 1, 0, 0.5)
    plant._t_publish -= plant.sample_time  # the tick comes one period after the state
    plant._tick()
    assert plant.k == 1 and plant.counts["late_or_missing"] == 0 and plant.counts["deferred"] == 0
    assert plant._applied == [1.0, 0.5]


def test_a_missing_command_after_a_full_period_is_held_and_counted(plant):
    command(plant, 0, 0, 1.0)
    command(plant, 1, 0, 0.5)
    plant._t_publish -= plant.sample_time
    plant._tick()
    command(plant, 0, 1, 2.0)  # the elbow's answer to sample 1 does not come
    plant._t_publish -= plant.sample_time
    plant._tick()
    assert plant.k == 2 and plant.counts["late_or_missing"] == 1 and plant.counts["deferred"] == 0
    assert plant._applied == [2.0, 0.5]  # zero-order hold of the elbow's newest command


def test_a_state_that_went_out_late_gets_its_full_period(plant):
    """The tick comes early relative to the state (the previous tick was delayed): the sample
    waits for its commands, and is integrated as soon as the last one arrives."""
    command(plant, 0, 0, 1.0)
    plant._tick()  # at once after publishing: the elbow still has most of its period
    assert plant.k == 0 and plant.counts["deferred"] == 1 and plant._deadline_timer is not None
    command(plant, 1, 0, 0.5)
    assert plant.k == 1 and plant._deadline_timer is None
    assert plant.counts["late_or_missing"] == 0 and plant._applied == [1.0, 0.5]


def test_a_deferred_sample_is_integrated_at_its_deadline_without_the_command(plant):
    command(plant, 0, 0, 1.0)
    plant._tick()
    assert plant.counts["deferred"] == 1
    plant._deadline()  # one period after the state went out: the elbow's command never came
    assert plant.k == 1 and plant._deadline_timer is None
    assert plant.counts["late_or_missing"] == 1 and plant._applied == [1.0, 0.0]
