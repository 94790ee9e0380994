"""`reference_generator`: one joint's desired trajectory as preview windows.

    reference_generator --ros-args -r __node:=shoulder_reference --params-file ...

It publishes on `/<joint>/reference` (trajectory_msgs/JointTrajectory) the window starting
at sample k = round(t / T) of the /clock time t: `preview_points` points, point i at
time_from_start i T with positions [x_d((k+i) T)], velocities and accelerations. Positions
come from Reference.preview, which forms each time from the sample index, so a controller
over ROS sees bit-identical values to the in-process run; velocities and accelerations come
from Reference.evaluate (the computed-torque feedforward).

publish_period = 1: a window on every /clock tick (the tick of sample k answers sample k).
publish_period = M > 1: a window every M samples, published ahead. The window of k covers
k .. k + preview_points - 1, so with preview_points >= M + 3 it still covers the previews
(k', k'+1, k'+2) of every sample k' before the next window: the reference is off the critical
path of the loop and the controllers wake once per sample, on their state. The slack
preview_points - M - 3 is how many samples the generator may see the clock late (the plant's
clock_decimation included) before a controller has to wait (lockstep) or refuse a sample
(realtime); a tick past the slack is warned about. A repeated tick of the window's own
sample (the lockstep plant re-publishing sample 0) re-publishes it. In realtime it runs at
SCHED_FIFO `thread_priority` (40), below the plant and the controllers (50): a busy core can
hold a process of the default scheduler back for longer than the slack (125 ms was seen with
two CPU-bound jobs beside the loop, against 25 ms of slack in the paper experiment;
docs/ros_interface.md, "Realtime timing"). A /clock message that
does not decode (loop/codec.py), or a time before 0, is counted and warned about, never
answered; a clock that goes back (a restarted plant) gets the window of its sample.

The trajectory follows the bridge's safety state (`arm_state_topic`, latched): from the next
window on it stands while the arm takes no commands (disarmed, damping, stopped) and goes on
from where it stood when the arm is armed again (core.references.TrajectoryClock; in process
the same rule, app/simulate.py). A bridge that starts disarmed thus starts the trajectory
at its arming; one armed at the start (auto_arm) never holds it: every window is as before.
"""
from __future__ import annotations

from typing import Any

from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from neural_block_control.core.references import PreviewWindow, TrajectoryClock
from neural_block_control.loop import codec
from neural_block_control.loop.safety import TAKES_COMMANDS, hold_trajectory
from neural_block_control.loop.stamps import period_ns, sample_index
from neural_block_control.nodes.common import (
    CLOCK_QOS,
    REFERENCE_QOS,
    LoopNode,
    ParameterError,
    declare_from_schema,
    follow_safety_state,
    main_for,
    warn_malformed,
)
from neural_block_control.params import factory


class ReferenceNode(LoopNode):
    """Publishes the preview windows of one joint's reference, driven by /clock."""

    unit = "window"

    def __init__(self) -> None:
        super().__init__("reference_generator")
        p = declare_from_schema(self, "reference_generator")
        if not p["joint"]:
            raise ParameterError(f"{self.get_name()}: parameter joint is empty; it must name the joint")
        try:
            self.reference = factory.reference(p, self.get_name())
        except ValueError as error:
            raise ParameterError(str(error)) from None
        self.joint: str = p["joint"]
        self.mode: str = p["mode"]
        self.thread_priority: int = p["thread_priority"]
        self.sample_time: float = p["sample_time"]
        self.t_ns = period_ns(self.sample_time)
        self.points: int = p["preview_points"]
        self.publish_period: int = p["publish_period"]
        self._derivatives: dict[int, tuple[float, float]] = {}
        self._last: tuple[int, bytes] | None = None
        self.published = 0
        self.late_ticks = 0
        topic = p["topic"] or f"/{self.joint}/reference"
        # the tick subscription first: once the plant sees this node's publisher, it is
        # announced too (the plant also checks that every /clock subscriber is matched)
        # messages travel as CDR bytes (loop/codec.py): a third of the CPU per message
        self.create_subscription(Clock, "/clock", self._on_clock, CLOCK_QOS, raw=True)
        if self.publish_period == 1:
            every = f"every T = {self.sample_time} s"
        else:
            every = (f"every {self.publish_period} samples, ahead (slack "
                     f"{self.points - self.publish_period - 3} samples)")
        self._pub = self.create_publisher(JointTrajectory, topic, REFERENCE_QOS)
        self.clock = TrajectoryClock(round(p["resume_time"] / self.sample_time))
        self._preview = PreviewWindow(self.reference, self.sample_time, self.points, self.clock)
        self._armed_once = False
        follow_safety_state(self, p["arm_state_topic"], self._on_arm_state)
        self.get_logger().info(f"{p['type']} reference of joint {self.joint!r}: {self.points} points "
                               f"{every} on {topic}")

    def _derivative(self, sample: int) -> tuple[float, float]:
        """(velocity, acceleration) at sample `sample`, each computed once."""
        cached = self._derivatives.get(sample)
        if cached is None:
            _, velocity, acceleration = self.reference.evaluate(sample * self.sample_time)
            cached = self._derivatives[sample] = (velocity, acceleration)
        return cached

    def _on_arm_state(self, state: str) -> None:
        """The bridge's safety state: the trajectory stands from the next window on while the
        arm takes no commands, and goes on from there when it does again."""
        standing = self.clock.held_at is not None
        taking = state in TAKES_COMMANDS
        k = self._last[0] + self.publish_period if self._last is not None else 0   # the next window
        if not taking and not self._armed_once:
            # never armed yet: the trajectory stands at its start, whichever window went out
            # first (the windows of a disarmed arm act on nothing: its controllers wait)
            k = 0
        self._armed_once = self._armed_once or taking
        hold_trajectory(self.clock, state, k)
        if (self.clock.held_at is not None) != standing:
            self.get_logger().info(f"the arm is {state}: the trajectory " + (
                f"stands from sample {k} on" if not standing else f"goes on from sample {k}"))

    def window(self, k: int) -> bytes:
        """The (serialized) message of the window starting at sample k."""
        clock = self.clock
        positions = self._preview(k)   # the in-process run's windows, bit for bit
        if clock.identity:   # never held
            derivatives = [self._derivative(k + i) for i in range(self.points)]
        else:
            derivatives = [clock.evaluate(self.reference, k + i, self.sample_time)[1:] for i in range(self.points)]
        if len(self._derivatives) > 4 * self.points:
            self._derivatives = {s: v for s, v in self._derivatives.items() if s >= k}
        return codec.encode_trajectory(k * self.t_ns, self.joint, positions, [d[0] for d in derivatives],
                                      [d[1] for d in derivatives], self.t_ns)

    def _on_clock(self, data: bytes) -> None:
        try:
            ns = codec.decode_clock(data)
            if ns < 0:
                raise codec.CodecError(f"Clock: a time before 0 ({ns} ns)")
        except codec.CodecError as error:
            warn_malformed(self, "/clock", error)
            return
        k = sample_index(ns, self.t_ns)
        last = self._last
        if last is not None:
            if last[0] == k:
                self._pub.publish(last[1])
                return
            if last[0] < k < last[0] + self.publish_period:
                return  # the last window still covers this sample's successors
            if self.publish_period > 1 and k + 2 > last[0] + self.points - 1:
                self.late_ticks += 1
                if self.log_due("late tick"):
                    self.get_logger().warn(
                        f"/clock at sample {k} is past the cover of the last window ({last[0]} .. "
                        f"{last[0] + self.points - 1}): the controllers waited for this one; raise "
                        f"preview_points above publish_period + 3 + the plant's clock_decimation "
                        f"({self.late_ticks} so far)")
        self.count_sample()
        window = self.window(k)
        self._pub.publish(window)
        self._last = (k, window)
        self.published += 1

    def on_shutdown(self) -> None:
        self.get_logger().info(f"{self.joint}: {self.published} windows published, "
                               f"{self.malformed} malformed /clock messages ignored")


def main(args: Any = None) -> int:
    return main_for(ReferenceNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
