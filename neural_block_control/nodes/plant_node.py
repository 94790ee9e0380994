"""`plant_sim`: the simulated arm on the ROS graph, a bridge (nodes/bridge_node.py) whose
backend is sim_plant's ArmPlant behind a delay line (loop/backend.py SimulatedArm).

    plant_sim --ros-args --params-file config/robots/itl_2dof.yaml --params-file ...

It honours the contract of docs/hardware_bridge.md as a hardware bridge must, safety layer
included; it runs on system time (it is the clock). The joints come from the robot's
parameters (the robot table, or a URDF and its overlay: docs/robots.md), any number of them.

lockstep: deterministic; the run over DDS equals `nbc simulate` to the bit (a command for
sample k acts at k T + actuation_delay of simulated time). realtime: the arm advances on the
wall clock and a command acts from when it arrives, plus `actuation_delay`; the previous
torque acts until then, so the loop's computation and transport are in the physics.
"""
from __future__ import annotations

from typing import Any

from neural_block_control.nodes.bridge_node import BridgeNode
from neural_block_control.nodes.common import ParameterError, declare_from_schema, main_for
from neural_block_control.params import factory


class PlantNode(BridgeNode):
    """The simulated arm stepped by its joints' effort commands."""

    def __init__(self) -> None:
        super().__init__("plant_sim")
        # the per-joint keys to declare (robot table or URDF overlay) depend on the robot
        p = declare_from_schema(self, "plant_sim", extra=factory.plant_extra_keys,
                                validator=lambda values, node: factory.validate_plant(values, node))
        try:
            self.robot, backend, safety = factory.simulated_bridge(p, self.get_name())
        except ValueError as error:
            raise ParameterError(str(error)) from None
        self.setup(p, backend, safety)
        self.get_logger().info(
            f"{list(backend.joints)} arm, T = {self.sample_time} s, {p['substeps']} substeps, "
            f"{p['dynamics']} dynamics ({backend.plant.integration}), actuation delay {p['actuation_delay']} s, {self.mode}, "
            + (f"{self.steps} steps ({p['duration']} s)" if self.steps else "until stopped")
            + ("; auto_arm" if p["auto_arm"] else "; starts disarmed"))


def main(args: Any = None) -> int:
    return main_for(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
