"""`udp_bridge`: the bridge node (nodes/bridge_node.py) over a drive on UDP (loop/udp_drive.py,
docs/hardware_bridge.md, "UDP drive protocol"). The same node class as plant_sim: only the
backend differs, and the bridge cannot tell a simulated drive (drive_emulator) from a real one.

    udp_bridge --ros-args -r __node:=plant_sim --params-file config/robots/itl_2dof.yaml \\
               -p drive.port:=47100

Realtime only (a drive runs on its own clock). At start-up it waits for the drive's first
state (drive.connect_timeout). While running, a drive that is silent for drive.state_timeout
or reports its own watchdog's FAULT disarms the safety layer, and the bridge sends the drive
nothing more, so that the drive's own watchdog latches FAULT and it brakes by itself (the
bridge cannot damp an arm it cannot see): the reason is logged and in /diagnostics. An arm
request resets a latched drive fault and sends again.
"""
from __future__ import annotations

from typing import Any

from neural_block_control.loop.udp_drive import DriveUnavailable, UdpDrive
from neural_block_control.nodes.bridge_node import BridgeNode
from neural_block_control.nodes.common import ParameterError, declare_from_schema, log_kind, main_for, settle_parameter
from neural_block_control.params import factory


class HardwareBridgeNode(BridgeNode):
    """A bridge whose backend reports its health (`fault()`): a fault disarms the safety
    layer, and a backend with `on_fault()` is told (the UDP drive then falls silent, so that
    the drive brakes by itself)."""

    kind = ""

    def declare(self) -> dict[str, Any]:
        """This kind's validated parameters, the joints' effort limits included."""
        return declare_from_schema(
            self, self.kind, extra=factory.hardware_bridge_keys,
            validator=lambda values, node: factory.validate_hardware_bridge(values, node, self.kind))

    def start_bridge(self, p: dict[str, Any], backend: Any) -> None:
        limits = [p[key] for key in factory.effort_limit_keys(p["joints"])]
        try:   # with a URDF its limits, safety controller and inertias, as plant_sim's; with the table its inertias
            safety = factory.hardware_safety_config(p, backend.joints, limits, self.get_name())
        except ValueError as error:
            raise ParameterError(f"{self.get_name()}: {error}") from None
        self.backend = backend
        self._fault = ""
        if p["auto_arm"] and not p["simulated_drive"]:
            # the experiment files set auto_arm for simulation; a real arm is armed by its operator
            self.get_logger().warn("auto_arm ignored: a bridge to a real arm starts disarmed and arms on ~/arm "
                                   "(std_srvs/Trigger); simulated_drive: true honours it, for a simulated drive "
                                   "(docs/hardware_bridge.md, \"Arming in simulation\")")
            p = {**p, "auto_arm": False}
            settle_parameter(self, "auto_arm", False)
        self.setup(p, backend, safety)

    def _tick(self) -> None:
        super()._tick()
        why = self.backend.fault()
        # said when it begins or becomes another, then at most once a second while it lasts
        # (its figures change every tick: the age of the newest state), and when it clears
        if why and (self.log_due("backend fault") or log_kind(why) != log_kind(self._fault)):
            self.get_logger().error(f"backend: {why}")
        elif self._fault and not why:
            self.get_logger().info(f"backend: the fault cleared (it was: {self._fault})")
        self._fault = why
        if why and self.core.safety.state != "disarmed":
            self.core.disarm(self.now(), f"backend fault: {why}")
            self._after()
        if why and hasattr(self.backend, "on_fault"):
            self.backend.on_fault()

    def _on_arm(self, request: Any, response: Any) -> Any:
        self.backend.reset()
        return super()._on_arm(request, response)


class UdpBridgeNode(HardwareBridgeNode):
    kind = "udp_bridge"

    def __init__(self) -> None:
        super().__init__("udp_bridge")
        p = self.declare()
        limits = [p[key] for key in factory.effort_limit_keys(p["joints"])]
        address = (p["drive.host"], p["drive.port"])
        # the robot's overlay says whether the arm has brakes (holding_brake, as plant_sim takes
        # it); a drive that has them applies them when disabled
        drive = UdpDrive(p["joints"], limits, p["sample_time"], address, state_timeout=p["drive.state_timeout"],
                         holding_brake=p["drive.holding_brake"] or p["holding_brake"])
        try:
            first = drive.connect(p["drive.connect_timeout"])
        except DriveUnavailable as error:
            drive.close()
            raise ParameterError(f"{self.get_name()}: {error}") from None
        self.start_bridge(p, drive)
        self.get_logger().info(
            f"{list(drive.joints)} over UDP to {address[0]}:{address[1]}, session {drive.session:#010x}, "
            f"T = {self.sample_time} s; the drive's clock at {first.drive_time_ns * 1e-9:.3f} s; starts disarmed"
            + ("" if not p["auto_arm"] else " (auto_arm)"))

    def on_shutdown(self) -> None:
        super().on_shutdown()
        self.get_logger().info("drive: " + ", ".join(f"{k} {v}" for k, v in self.backend.counts.items()))
        self.backend.close()


def main(args: Any = None) -> int:
    return main_for(UdpBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
