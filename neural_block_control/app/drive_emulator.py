"""`drive_emulator`: the simulated arm behind a UDP socket, a drive as the bridge sees one
(loop/drive_emulator.py; the protocol: docs/hardware_bridge.md, "UDP drive protocol"). No ROS.

    drive_emulator --params-file config/robots/itl_2dof.yaml --params-file config/experiments/paper.yaml \\
                   --port 47100 --servo-rate 4000 --loss 0.01

The arm is plant_sim's (the `plant_sim` section of the parameter files: robot table,
initial state, friction, payload), integrated at the servo period instead of T. It serves
until SIGINT/SIGTERM (or --duration s of its own clock) and prints its counts at the end.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import sys
from pathlib import Path
from typing import Any, Sequence

from neural_block_control.loop.drive_emulator import DriveEmulator, LinkFaults, serve
from neural_block_control.params import factory


def plant_parameters(files: Sequence[Path], servo_period: float) -> tuple[dict[str, Any], Any, list[float]]:
    """plant_sim's validated parameters from the files, the arm at the servo period, and the
    joints' effort limits."""
    p, robot, plant = factory.plant_from_files(files, servo_period, "drive_emulator")
    return p, plant, robot.array("effort_limit").tolist()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drive_emulator", description=__doc__.split("\n\n")[0])
    parser.add_argument("--params-file", dest="files", action="append", type=Path, required=True,
                        help="ROS parameter file with a plant_sim section (repeatable, later wins)")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback)")
    parser.add_argument("--port", type=int, required=True, help="UDP port to serve")
    parser.add_argument("--servo-rate", type=float, default=4000.0, help="servo cycles per second (Hz)")
    parser.add_argument("--watchdog", type=float, default=0.1,
                        help="s without an accepted command before the drive latches FAULT and brakes")
    parser.add_argument("--brake", type=float, nargs="+", default=[10.0],
                        help="braking gain Kd in FAULT, N m s/rad (one value or one per joint)")
    parser.add_argument("--loss", type=float, default=0.0, help="probability of losing a packet (each way)")
    parser.add_argument("--delay", type=float, default=0.0, help="one-way delay added to every packet (s)")
    parser.add_argument("--jitter", type=float, default=0.0, help="uniform extra delay in [0, jitter) (s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the loss and jitter")
    parser.add_argument("--state-every", type=int, default=1, help="send a state every N servo cycles")
    parser.add_argument("--rt-priority", type=int, default=60, metavar="N",
                        help="SCHED_FIFO priority of the drive (0: the default scheduler); above the bridge's "
                             "50, as a drive is hardware of its own that the host's load does not stall")
    parser.add_argument("--encoder-fault", nargs=2, metavar=("JOINT", "SECONDS"), default=None,
                        help="from this time on the drive's clock, report the joint's position and velocity "
                             "as NaN (a failed encoder; the host's safety layer must latch damping)")
    parser.add_argument("--encoder-glitch", nargs=3, metavar=("JOINT", "SECONDS", "RAD"), default=None,
                        help="at this time on the drive's clock, report the joint's position RAD off for 5 ms, "
                             "its velocity as measured (a bit error; the host's safety layer must take it for no "
                             "motion of the arm)")
    parser.add_argument("--velocity-glitch", nargs=3, metavar=("JOINT", "SECONDS", "RAD_PER_S"), default=None,
                        help="at this time on the drive's clock, report the joint's velocity RAD_PER_S off for "
                             "5 ms, its position as measured (a spike of the drive's velocity estimate; the host's "
                             "safety layer must take it for no motion of the arm)")
    parser.add_argument("--encoder-offset", nargs=2, metavar=("JOINT", "RAD"), default=None,
                        help="report the joint's position RAD off all along, its velocity as measured (a "
                             "mis-homed encoder; read outside its range, the host's safety layer must not arm)")
    parser.add_argument("--encoder-inverted", metavar="JOINT", default=None,
                        help="report the joint's position and velocity negated (an encoder or a motor wired the "
                             "other way round; the host's safety layer must stop the joint its torque speeds up)")
    parser.add_argument("--encoder-scale", nargs=2, metavar=("JOINT", "FACTOR"), default=None,
                        help="report the joint's position and velocity times FACTOR (a gear ratio or a decoding "
                             "off by it: 0.5 reads half the motion; nbc conform's scale rule must name it)")
    parser.add_argument("--state-outage", nargs=2, type=float, metavar=("START", "SECONDS"), default=None,
                        help="lose every state packet from START for SECONDS on the drive's clock, commands "
                             "still getting through (the bridge must fall silent so that the drive brakes)")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after this long (s; 0: until signalled)")
    return parser


def encoder_fault(value: Sequence[str] | None, joints: Sequence[str], option: str = "--encoder-fault"
                  ) -> tuple[int, float] | None:
    """--encoder-fault JOINT SECONDS as (the joint's index, the time); ValueError naming the joints."""
    if value is None:
        return None
    joint, seconds = value
    index = _joint_index(option, joint, joints)
    try:
        at = float(seconds)
    except ValueError:
        raise ValueError(f"{option} time {seconds!r}: must be a number of seconds") from None
    if not (math.isfinite(at) and at >= 0.0):
        raise ValueError(f"{option} time {seconds!r}: must be a finite number >= 0")
    return index, at


def _joint_index(option: str, joint: str, joints: Sequence[str]) -> int:
    if joint not in joints:
        raise ValueError(f"{option} {joint!r}: not a joint of this arm ({', '.join(joints)})")
    return list(joints).index(joint)


def encoder_glitch(value: Sequence[str] | None, joints: Sequence[str], option: str = "--encoder-glitch",
                   unit: str = "radians") -> tuple[int, float, float] | None:
    """--encoder-glitch JOINT SECONDS RAD (or --velocity-glitch JOINT SECONDS RAD_PER_S) as (the
    joint's index, the time, the offset)."""
    if value is None:
        return None
    index, at = encoder_fault(value[:2], joints, option)   # type: ignore[misc]
    return index, at, _radians(option, value[2], unit)


def encoder_offset(value: Sequence[str] | None, joints: Sequence[str]) -> tuple[int, float] | None:
    """--encoder-offset JOINT RAD as (the joint's index, the offset)."""
    if value is None:
        return None
    return _joint_index("--encoder-offset", value[0], joints), _radians("--encoder-offset", value[1])


def encoder_scale(value: Sequence[str] | None, joints: Sequence[str]) -> tuple[int, float] | None:
    """--encoder-scale JOINT FACTOR as (the joint's index, the factor: finite, not 0)."""
    if value is None:
        return None
    index = _joint_index("--encoder-scale", value[0], joints)
    try:
        factor = float(value[1])
    except ValueError:
        raise ValueError(f"--encoder-scale factor {value[1]!r}: must be a number") from None
    if not math.isfinite(factor) or factor == 0.0:
        raise ValueError(f"--encoder-scale factor {value[1]!r}: must be finite and not 0")
    return index, factor


def _radians(option: str, text: str, unit: str = "radians") -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{option} offset {text!r}: must be a number of {unit}") from None
    if not math.isfinite(value):
        raise ValueError(f"{option} offset {text!r}: must be finite")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if not args.servo_rate > 0 or args.state_every < 1:
            raise ValueError("--servo-rate must be > 0 and --state-every >= 1")
        if args.state_outage is not None and not all(math.isfinite(x) and x >= 0.0 for x in args.state_outage):
            raise ValueError(f"--state-outage {args.state_outage}: START and SECONDS must be finite numbers >= 0")
        p, plant, limits = plant_parameters(args.files, 1.0 / args.servo_rate)
        drive = DriveEmulator(plant, limits, watchdog_s=args.watchdog, brake=args.brake,
                              encoder_fault=encoder_fault(args.encoder_fault, plant.joints),
                              encoder_glitch=encoder_glitch(args.encoder_glitch, plant.joints),
                              velocity_glitch=encoder_glitch(args.velocity_glitch, plant.joints, "--velocity-glitch",
                                                             "rad/s"),
                              encoder_offset=encoder_offset(args.encoder_offset, plant.joints),
                              encoder_inverted=(None if args.encoder_inverted is None else
                                                _joint_index("--encoder-inverted", args.encoder_inverted,
                                                             plant.joints)),
                              encoder_scale=encoder_scale(args.encoder_scale, plant.joints),
                              holding_brake=p["holding_brake"], brake_engage_time=p["brake_engage_time"])
        faults = LinkFaults(args.loss, args.delay, args.jitter)
    except ValueError as error:
        print(f"drive_emulator: error: {error}", file=sys.stderr)
        return 2
    stop = {"flag": False}

    def on_signal(_signum: int, _frame: Any) -> None:
        stop["flag"] = True

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    if args.rt_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
        except (PermissionError, OSError, AttributeError) as error:
            print(f"drive_emulator: SCHED_FIFO {args.rt_priority} not permitted ({error}): the default "
                  "scheduler; expect a late servo cycle now and then", flush=True)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((args.host, args.port))
    print(f"drive_emulator: {len(limits)} joints, servo {args.servo_rate:g} Hz, watchdog {args.watchdog} s, "
          f"loss {args.loss}, delay {args.delay} s, jitter {args.jitter} s, on {args.host}:{args.port}"
          + (f", a state every {args.state_every} servo cycles ({args.servo_rate / args.state_every:g} Hz)"
             if args.state_every != 1 else "")
          + (f", encoder fault of {args.encoder_fault[0]} at {args.encoder_fault[1]} s" if args.encoder_fault else "")
          + (f", encoder glitch of {args.encoder_glitch[0]} at {args.encoder_glitch[1]} s ({args.encoder_glitch[2]} rad)"
             if args.encoder_glitch else "")
          + (f", velocity glitch of {args.velocity_glitch[0]} at {args.velocity_glitch[1]} s "
             f"({args.velocity_glitch[2]} rad/s)" if args.velocity_glitch else "")
          + (f", encoder offset of {args.encoder_offset[0]} ({args.encoder_offset[1]} rad)" if args.encoder_offset else "")
          + (f", encoder of {args.encoder_inverted} inverted" if args.encoder_inverted else "")
          + (f", encoder of {args.encoder_scale[0]} scaled by {args.encoder_scale[1]}" if args.encoder_scale else "")
          + (f", holding brakes ({p['brake_engage_time']} s to close)" if p["holding_brake"] else "")
          + (f", no states for {args.state_outage[1]} s from {args.state_outage[0]} s" if args.state_outage else ""),
          flush=True)
    counts = serve(drive, sock, faults=faults, seed=args.seed, state_every=args.state_every,
                   duration=args.duration, stop=lambda: stop["flag"],
                   state_outage=tuple(args.state_outage) if args.state_outage else None,
                   log=lambda text: print(text, flush=True))
    sock.close()
    print("drive_emulator: " + ", ".join(f"{k} {v}" for k, v in counts.items()), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
