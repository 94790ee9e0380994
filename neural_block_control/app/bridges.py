"""`nbc run --bridge`: which bridge stands at the plant side of the run (docs/hardware_bridge.md).

    sim           plant_sim (the default): the simulated arm in the bridge node itself
    udp           udp_bridge + drive_emulator: the arm behind a UDP socket, with a servo cycle,
                  watchdog, (--drive-loss, --drive-delay) a lossy link of its own and
                  (--drive-state-every) a state rate of its own
    ros2_control  ros2_control_bridge + ros2_control_standin: the adapter to ros2_control's
                  topics, and a stand-in for controller_manager with the arm behind it

Every bridge runs as the node `plant_sim` (its step_timing is what the run records), with the
experiment's plant_sim parameters; the drive or stand-in gets the same parameter files, so it
simulates the same arm. A drive runs on its own clock: udp and ros2_control are realtime only.
"""
from __future__ import annotations

import socket
from dataclasses import dataclass, replace
from typing import Sequence

from neural_block_control.app.launch_file import ProcessSpec, find_executable

BRIDGES = ("sim", "udp", "ros2_control")
PACKAGE = "neural_block_control"
PLANT = "plant_sim"
#: udp: the link's own share of a command's way to the drive (s), beyond its one-way delay
#: and half a servo cycle (measured: +0.2 ms in all at 4 kHz)
UDP_LINK_S = 0.075e-3
#: ros2_control: the reported efforts' share beyond the update cycle (measured: +1.1 ms in all
#: at 1 kHz)
ROS2_CONTROL_REPORT_S = 0.1e-3


@dataclass(frozen=True)
class BridgeOptions:
    kind: str = "sim"
    drive_loss: float = 0.0       # udp: packet loss each way
    drive_delay: float = 0.0      # udp: one-way delay (s)
    servo_rate: float = 4000.0    # udp: the drive's servo cycles per second
    state_every: int = 1          # udp: the drive sends its state every this many servo cycles
    update_rate: float = 1000.0   # ros2_control: the controller_manager stand-in's update rate (Hz)
    seed: int = 0


def declared_delay(options: BridgeOptions) -> float:
    """The delay this bridge adds to a command beyond the DDS loop's (s), what `--expected-delay
    auto` adds for it (docs/delay.md, "Choosing expected_delay"): the drive's link and servo
    cycle, or ros2_control's update cycle and its reported efforts. Measured here (nbc conform,
    state to applied p50): plant_sim 0.55 ms, udp_bridge 0.75 ms (+0.2), ros2_control_bridge
    1.65 ms (+1.1)."""
    if options.kind == "udp":
        # a state sent every N servo cycles is on average (N - 1) / 2 cycles older when read
        # than one sent every cycle (what UDP_LINK_S was measured with)
        age = 0.5 * (options.state_every - 1) / options.servo_rate
        return options.drive_delay + 0.5 / options.servo_rate + UDP_LINK_S + age
    if options.kind == "ros2_control":
        return 1.0 / options.update_rate + ROS2_CONTROL_REPORT_S
    return 0.0


def check(options: BridgeOptions, mode: str) -> None:
    """ValueError for a bridge that cannot run in `mode`, or an unknown one."""
    if options.kind not in BRIDGES:
        raise ValueError(f"--bridge {options.kind!r}: must be one of {', '.join(BRIDGES)}")
    if options.kind != "sim" and mode != "realtime":
        raise ValueError(f"--bridge {options.kind}: a drive runs on its own clock; use --mode realtime")
    if options.kind != "udp" and (options.drive_loss or options.drive_delay or options.state_every != 1):
        raise ValueError("--drive-loss, --drive-delay and --drive-state-every need --bridge udp")
    if not 0.0 <= options.drive_loss < 1.0 or options.drive_delay < 0.0:
        raise ValueError("--drive-loss must be in [0, 1) and --drive-delay >= 0")
    if options.state_every < 1:
        raise ValueError(f"--drive-state-every {options.state_every}: must be >= 1")


def free_udp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _plant_files(spec: ProcessSpec) -> list[str]:
    """The --params-file arguments of the plant's argv, in order."""
    argv = spec.argv
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--params-file"]


def with_bridge(specs: Sequence[ProcessSpec], options: BridgeOptions, drive_host: str = "127.0.0.1"
                ) -> list[ProcessSpec]:
    """The run's processes with the plant replaced by the chosen bridge (and its drive or
    stand-in started first). Call it once every spec has its parameter files."""
    if options.kind == "sim":
        return list(specs)
    out: list[ProcessSpec] = []
    for spec in specs:
        if spec.name != PLANT:
            out.append(spec)
            continue
        files = [x for f in _plant_files(spec) for x in ("--params-file", f)]
        if options.kind == "udp":
            port = free_udp_port()
            drive_argv = [str(find_executable(PACKAGE, "drive_emulator")), *files, "--host", drive_host,
                          "--port", str(port), "--servo-rate", repr(options.servo_rate),
                          "--loss", repr(options.drive_loss), "--delay", repr(options.drive_delay),
                          "--seed", str(options.seed), "--state-every", str(options.state_every)]
            out.append(ProcessSpec(name="drive_emulator", argv=drive_argv, package=PACKAGE,
                                   executable="drive_emulator", param_files=list(spec.param_files)))
            # `-p NODE:NAME:=VALUE`: a `-p` without a node is a `/**` entry, which loses to the
            # node's own entries after config/wildcards_first.yaml (docs/ros_interface.md, "Parameters")
            executable, extra = "udp_bridge", ["-p", f"{PLANT}:drive.host:={drive_host}",
                                               "-p", f"{PLANT}:drive.port:={port}"]
        else:
            standin_argv = [str(find_executable(PACKAGE, "ros2_control_standin")), "--ros-args",
                            "-r", "__node:=controller_manager", *files,
                            "-p", f"controller_manager:update_rate:={options.update_rate!r}"]
            out.append(ProcessSpec(name="controller_manager", argv=standin_argv, package=PACKAGE,
                                   executable="ros2_control_standin", param_files=list(spec.param_files)))
            executable, extra = "ros2_control_bridge", []
        argv = [str(find_executable(PACKAGE, executable)), *spec.argv[1:]]
        if "--ros-args" not in argv:
            argv.append("--ros-args")
        # what is behind it is simulated: the experiment's auto_arm is honoured (a bridge to a
        # real arm ignores it and waits for ~/arm)
        extra = [*extra, "-p", f"{PLANT}:simulated_drive:=true"]
        out.append(replace(spec, argv=argv + extra, executable=executable))
    return out
