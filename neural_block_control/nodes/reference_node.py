"""`reference_generator`: one joint's desired trajectory as a preview window per sample.

    reference_generator --ros-args -r __node:=shoulder_reference --params-file ...

On every /clock tick t it publishes on `/<joint>/reference` (trajectory_msgs/JointTrajectory)
the window starting at sample k = round(t / T): `preview_points` points, point i at
time_from_start i T with positions [x_d((k+i) T)], velocities and accelerations. Positions
come from Reference.preview, which forms each time from the sample index, so a controller
over ROS sees bit-identical values to the in-process run; velocities and accelerations come
from Reference.evaluate (the computed-torque feedforward). A repeated tick (the lockstep
plant re-publishing a sample) re-publishes the same window.
"""
from __future__ import annotations

from typing import Any

from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from neural_block_control import factory
from neural_block_control.nodes import wire
from neural_block_control.nodes.common import (CLOCK_QOS, REFERENCE_QOS, LoopNode, ParameterError,
                                               declare_from_schema, main_for, period_ns, sample_index)


class ReferenceNode(LoopNode):
    """Publishes the preview window of one joint's reference on each /clock tick."""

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
        self.sample_time: float = p["sample_time"]
        self.t_ns = period_ns(self.sample_time)
        self.points: int = p["preview_points"]
        self._derivatives: dict[int, tuple[float, float]] = {}
        self._last: tuple[int, bytes] | None = None
        self.published = 0
        topic = p["topic"] or f"/{self.joint}/reference"
        # the tick subscription first: once the plant sees this node's publisher, it is
        # announced too (the plant also checks that every /clock subscriber is matched)
        # messages travel as CDR bytes (nodes/wire.py): a third of the CPU per message
        self.create_subscription(Clock, "/clock", self._on_clock, CLOCK_QOS, raw=True)
        self._pub = self.create_publisher(JointTrajectory, topic, REFERENCE_QOS)
        self.get_logger().info(f"{p['type']} reference of joint {self.joint!r}: {self.points} points "
                               f"every T = {self.sample_time} s on {topic}")

    def _derivative(self, sample: int) -> tuple[float, float]:
        """(velocity, acceleration) at sample `sample`, each computed once."""
        cached = self._derivatives.get(sample)
        if cached is None:
            _, velocity, acceleration = self.reference.evaluate(sample * self.sample_time)
            cached = self._derivatives[sample] = (velocity, acceleration)
        return cached

    def window(self, k: int) -> bytes:
        """The (serialized) message of the window starting at sample k."""
        positions = self.reference.preview(k, self.sample_time, self.points)
        derivatives = [self._derivative(k + i) for i in range(self.points)]
        if len(self._derivatives) > 4 * self.points:
            self._derivatives = {s: v for s, v in self._derivatives.items() if s >= k}
        return wire.encode_trajectory(k * self.t_ns, self.joint, positions, [d[0] for d in derivatives],
                                      [d[1] for d in derivatives], self.t_ns)

    def _on_clock(self, data: bytes) -> None:
        k = sample_index(wire.decode_clock(data), self.t_ns)
        if self._last is not None and self._last[0] == k:
            self._pub.publish(self._last[1])
            return
        self.count_sample()
        window = self.window(k)
        self._pub.publish(window)
        self._last = (k, window)
        self.published += 1

    def on_shutdown(self) -> None:
        self.get_logger().info(f"{self.joint}: {self.published} windows published")


def main(args: Any = None) -> int:
    return main_for(ReferenceNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
