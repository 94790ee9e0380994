"""The ROS-free rules of the ros2_control adapter (loop/ros2_control.py): joint order between
the bridge and a ForwardCommandController, and the samples the bridge reads from a stream of
joint states stamped at update times (joint_state_broadcaster's behaviour: its own joint order,
stamps at the controller_manager's update times). No DDS."""
from __future__ import annotations

import math

import pytest

from neural_block_control.loop.ros2_control import RESYNC_S, JointOrder, StateStream

MS = 1_000_000   # ns


def test_our_values_go_to_their_order_and_their_other_joints_get_the_fill():
    order = JointOrder(("shoulder", "elbow"), ("gripper", "elbow", "shoulder"))
    assert order.to_theirs([1.5, -2.0]) == [0.0, -2.0, 1.5]
    assert math.isnan(order.to_theirs([1.5, -2.0], fill=math.nan)[0])
    for theirs in (("shoulder",), ("shoulder", "elbow", "elbow")):
        with pytest.raises(ValueError, match="not each exactly once"):
            JointOrder(("shoulder", "elbow"), theirs)


def test_a_state_is_read_in_our_order_and_its_effort_is_the_mean_since_the_last_sample():
    """Each reported effort is held over the update period before its stamp: 2 N m for 1 ms,
    then 4 N m for 3 ms is a mean of 3.5 N m over the 4 ms between two samples."""
    s = StateStream(("shoulder", "elbow"))
    assert math.isnan(s.sample().q[0])                    # nothing yet
    assert s.add(10 * MS, ("elbow", "shoulder"), (0.2, 0.1), (2.0, 1.0), (-1.0, 0.0))
    first = s.sample()
    assert (first.q, first.dq, first.effort) == ([0.1, 0.2], [1.0, 2.0], [0.0, -1.0])
    assert s.add(11 * MS, ("elbow", "shoulder"), (0.2, 0.1), (2.0, 1.0), (0.0, 2.0))
    assert s.add(14 * MS, ("elbow", "shoulder"), (0.3, 0.15), (), (0.0, 4.0))
    second = s.sample()
    assert second.q == [0.15, 0.3] and all(math.isnan(v) for v in second.dq)   # no velocity reported
    assert second.effort == [pytest.approx(3.5), pytest.approx(0.0)]
    # each sample carries its state's stamp: the layer differences a velocity not reported over it
    assert (first.time, second.time) == (pytest.approx(0.010), pytest.approx(0.014))


def test_a_state_without_our_joints_or_not_newer_is_refused():
    s = StateStream(("shoulder", "elbow"))
    assert s.add(10 * MS, ("shoulder", "elbow"), (0.1, 0.2), (), ())
    assert not s.add(11 * MS, ("shoulder",), (0.1,), (), ())              # the elbow missing
    assert not s.add(12 * MS, ("shoulder", "elbow"), (0.1,), (), ())      # positions missing
    assert not s.add(10 * MS, ("shoulder", "elbow"), (0.5, 0.5), (), ())  # a duplicate
    assert not s.add(9 * MS, ("shoulder", "elbow"), (0.5, 0.5), (), ())   # came late
    assert (s.received, s.refused, s.resyncs) == (1, 4, 0) and s.sample().q == [0.1, 0.2]


def test_stamps_that_restart_far_back_are_a_new_timeline_not_late_states():
    """A controller_manager restarted on sim time stamps from 0 again: every state is then
    older than the newest, and was refused for ever (the bridge faulted and could not be armed
    again). One RESYNC_S or more older starts the stream again from it, counted; its effort
    integral with it (the first sample after is the state's own effort)."""
    s = StateStream(("shoulder", "elbow"))
    for t in (5000, 5001, 5002):
        assert s.add(t * MS, ("shoulder", "elbow"), (0.1, 0.2), (), (1.0, 1.0))
    s.sample()
    assert not s.add(int((5002 - 1000 * RESYNC_S + 1) * MS), ("shoulder", "elbow"), (0.0, 0.0), (), (0.0, 0.0))
    assert s.add(3 * MS, ("shoulder", "elbow"), (0.3, 0.4), (), (2.0, -2.0))
    assert (s.resyncs, s.refused) == (1, 1)
    after = s.sample()
    assert after.q == [0.3, 0.4] and after.effort == [2.0, -2.0]
    assert s.add(4 * MS, ("shoulder", "elbow"), (0.3, 0.4), (), (4.0, -2.0))
    assert s.sample().effort == [pytest.approx(4.0), pytest.approx(-2.0)]


def test_an_effort_not_reported_is_unknown_for_its_interval_not_a_torque_of_zero():
    """A reported effort that is NaN, inf or missing was read as 0 N m: the controllers took
    it for the torque applied, and the neural identifier was corrected with a torque no one
    applied. Now the sample whose interval holds it says NaN for that joint (the contract's
    "not known"), the other joint keeps its mean, and the next interval is known again."""
    s = StateStream(("shoulder", "elbow"))
    joints = ("shoulder", "elbow")
    assert s.add(10 * MS, joints, (0.1, 0.2), (), (1.0, 3.0))
    s.sample()
    assert s.add(11 * MS, joints, (0.1, 0.2), (), (1.0, math.nan))
    assert s.add(12 * MS, joints, (0.1, 0.2), (), (1.0, 3.0))
    held = s.sample()
    assert held.effort[0] == pytest.approx(1.0) and math.isnan(held.effort[1])
    assert s.add(13 * MS, joints, (0.1, 0.2), (), (2.0, 5.0))
    assert s.sample().effort == [pytest.approx(2.0), pytest.approx(5.0)]   # known again
    assert s.add(14 * MS, joints, (0.1, 0.2), (), (math.inf, -4.0))
    assert s.add(15 * MS, joints, (0.1, 0.2), (), ())                     # no efforts at all
    unknown = s.sample()
    assert all(math.isnan(e) for e in unknown.effort)
    assert s.efforts_unknown == 3 and s.received == 6
    # a state alone, its own effort unknown: NaN too (it was 0.0)
    fresh = StateStream(joints)
    assert fresh.add(10 * MS, joints, (0.1, 0.2), (), (math.nan, 3.0))
    first = fresh.sample()
    assert math.isnan(first.effort[0]) and first.effort[1] == 3.0
    assert all(math.isnan(e) for e in StateStream(joints).sample().effort)   # nothing yet
