"""`nbc`: run, compare, record and report the paper's experiment.

    nbc simulate --experiment paper --controller neural --out results/paper
    nbc run      --experiment paper --controller neural --mode lockstep --out results/ros
    nbc compare  --experiment paper --out results/compare
    nbc tune     --plant ur5 --out results/ur5_gains

A bad configuration is reported (node, key, value, what is allowed) with exit status 2
before anything runs.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from neural_block_control.app.output import metrics_table, write_json
from neural_block_control.app.progress import Progress
from neural_block_control.params import files as cfg
from neural_block_control.app.bridges import BRIDGES
from neural_block_control.params.experiment import available, comparison, compose
from neural_block_control.params.schema import MODES



def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--experiment", default="paper", help="name in config/experiments or a .yaml path")
    parser.add_argument("--plant", default=None, help="robot name in config/robots or a .yaml path")
    parser.add_argument("--duration", type=float, default=None, help="override the experiment length (s)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override one parameter, e.g. shoulder_controller.k1=0.4 (repeatable)")
    parser.add_argument("--scenario", dest="scenarios", action="append", default=[],
                        help=f"scenario overlay from config/scenarios ({', '.join(available('scenarios'))}) or a path")
    parser.add_argument("--out", type=Path, required=True, help="output folder")


def _overrides(args: argparse.Namespace) -> list[str]:
    extra = [] if args.duration is None else [f"plant_sim.duration={args.duration!r}"]
    return [*args.overrides, *extra]


def cmd_simulate(args: argparse.Namespace) -> int:
    exp = compose(args.experiment, args.controller, plant=args.plant,
                  scenarios=args.scenarios, overrides=_overrides(args))
    # the in-process runner and the figures (numpy's plant, matplotlib) for this command only
    from neural_block_control.app.feasibility import announce
    from neural_block_control.app.simulate import run_in_process, write_figures, write_trajectory_csv

    announce(exp)
    args.out.mkdir(parents=True, exist_ok=True)
    log, metrics = run_in_process(exp, Progress(f"{exp.name}/{exp.controller}") if not args.quiet else None)
    write_json(args.out / "metrics.json", metrics)
    write_trajectory_csv(log, args.out / "trajectory.csv")
    (args.out / "parameters.yaml").write_text(cfg.dump(exp.params))
    print(metrics_table(metrics))
    written = [args.out / "metrics.json", args.out / "trajectory.csv", args.out / "parameters.yaml"]
    if not args.no_figures:
        figures = write_figures(exp, log, metrics, args.out)
        written.append(args.out / "report.html")
        print(f"figures: {', '.join(f'{f}.png' for f in figures)}")
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from neural_block_control.app.compare import compare

    controllers, scenarios = comparison(args.experiment)  # the experiment file's defaults
    scenarios = args.scenarios or (["nominal"] if args.delays else scenarios)
    compare(args.experiment, args.out, controllers=args.controllers or controllers, scenarios=scenarios,
            plant=args.plant, overrides=_overrides(args), delays=args.delays)
    return 0


def _launch_arg(text: str) -> tuple[str, str]:
    if "=" not in text:
        raise ValueError(f"--launch-arg {text!r}: expected NAME=VALUE")
    name, value = text.split("=", 1)
    return name, value


def cmd_run(args: argparse.Namespace) -> int:
    """Over ROS 2: every node its own process (neural_block_control/app/runner.py)."""
    from neural_block_control.app.bridges import BridgeOptions
    from neural_block_control.app.isolation import describe
    from neural_block_control.app.runner import RunError, RunOptions, run

    options = RunOptions(experiment=args.experiment, controller=args.controller, mode=args.mode,
                         out=args.out, duration=args.duration, scenarios=args.scenarios,
                         overrides=args.overrides, plant=args.plant, domain_id=args.domain_id,
                         timeout=args.timeout, launch_file=args.launch_file, record=not args.no_bag,
                         launch_arguments=dict(_launch_arg(a) for a in args.launch_args),
                         rt_priority=args.rt_priority, expected_delay=args.expected_delay,
                         bridge=BridgeOptions(args.bridge, args.drive_loss, args.drive_delay,
                                              state_every=args.drive_state_every),
                         hosts=args.hosts, allow_domain_0=args.allow_domain_0,
                         keep_env=args.keep_env, allow_network=args.allow_network,
                         live_monitor=args.live_monitor)
    label = f"{args.experiment}/{args.controller}/{args.mode}" + ("" if args.bridge == "sim" else f"/{args.bridge}")
    try:
        metrics = run(options, None if args.quiet else Progress(label))
    except RunError as error:
        print(f"nbc run: error: {error}", file=sys.stderr)
        print(f"logs in {args.out / 'logs'}; partial results in {args.out}", file=sys.stderr)
        return 130 if str(error).startswith("interrupted") else 1
    except OSError as error:  # the output folder failed during the run (full, gone read-only)
        where = "" if error.filename else f"{args.out}: "
        print(f"nbc run: error: cannot write the run's output: {where}{describe(error)}", file=sys.stderr)
        return 1
    print(metrics_table(metrics))
    timing = metrics["timing"]
    p50, p99 = timing["latency_p50_s"], timing["latency_p99_s"]
    print(f"commands late or missing: {timing['late_or_missing_commands']}, fresh samples "
          f"{100 * timing['fresh_command_fraction']:.3f} %, latency p50 {1e3 * p50:.3f} ms, "
          f"p99 {1e3 * p99:.3f} ms (state published -> command received)")
    bag = "" if args.no_bag else f", the bag {args.out / 'bag'} (nbc report {args.out / 'bag'} --out DIR draws it)"
    print(f"wrote {args.out / 'metrics.json'}, {args.out / 'trajectory.csv'}, "
          f"{args.out / 'parameters.yaml'}{bag}, logs in {args.out / 'logs'}")
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    """Controller parameter files for an arm (neural_block_control/app/tune.py)."""
    from neural_block_control.app.tune import TuneOptions, tune

    options = TuneOptions(plant=args.plant, out=args.out, experiment=args.experiment, duration=args.duration,
                          scenarios=args.scenarios, overrides=args.overrides, from_bag=args.from_bag,
                          kinematics=args.kinematics, check=not args.no_check,
                          expected_delay=args.expected_delay)
    tune(options, None if args.quiet else (lambda label: Progress(f"check {label}")))
    return 0


def cmd_launch(args: argparse.Namespace) -> int:
    """A launch file for the robot's joints and the composed parameters it needs."""
    from neural_block_control.app.launch_file import generate

    exp = compose(args.experiment, args.controller, plant=args.plant, scenarios=args.scenarios,
                  overrides=_overrides(args))
    robot = str(exp.runner["robot"])
    args.out.mkdir(parents=True, exist_ok=True)
    parameters = args.out / f"{robot}.parameters.yaml"
    parameters.write_text(cfg.dump(exp.params))
    launch = args.out / f"{robot}.launch.yaml"
    launch.write_text(generate(exp.joints, robot=robot, experiment=exp.name,
                               parameters=f"$(dirname)/{parameters.name}",
                               note=f"; {parameters.name}: the composed experiment for controller "
                                    f"{exp.controller} (its references and gains), every node's last layer"))
    print(f"wrote {launch} and {parameters}: ros2 launch {launch} (nbc run --launch-file {launch} ...)")
    return 0


def cmd_urdf(args: argparse.Namespace) -> int:
    """The URDF of an arm given by a parameter table (config/robots), e.g. urdf/itl_2dof.urdf."""
    from sim_plant.params import ArmParams
    from sim_plant.urdf import make_urdf

    path = args.plant if args.plant.endswith((".yaml", ".yml")) else cfg.config_dir() / "robots" / f"{args.plant}.yaml"
    params = cfg.for_node(cfg.read_parameter_file(path), "plant_sim")
    if not params:
        raise ValueError(f"{path}: no 'plant_sim: ros__parameters:' (or '/**') section")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(make_urdf(ArmParams.from_parameters(params), args.payload), encoding="utf-8")
    print(f"wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nbc", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("simulate", help="closed loop in one process (no DDS)")
    _common(sim)
    sim.add_argument("--controller", default="neural",
                     help=f"a file of config/controllers ({', '.join(available('controllers'))}) or a .yaml path")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.add_argument("--no-figures", action="store_true", help="skip the figures and report.html")
    sim.set_defaults(func=cmd_simulate)

    ros = sub.add_parser("run", help="over ROS 2: plant, reference generators and controllers as processes")
    _common(ros)
    ros.add_argument("--controller", default="neural",
                     help=f"a file of config/controllers ({', '.join(available('controllers'))}) or a .yaml path")
    ros.add_argument("--mode", default="lockstep", choices=MODES,
                     help="lockstep: the plant waits for every command; realtime: wall-clock steps")
    ros.add_argument("--domain-id", type=int, default=None,
                     help="ROS_DOMAIN_ID of the run, 1-101 or 215-232 and free on this host (default: "
                          "a free one of 1-101, derived from the pid)")
    ros.add_argument("--allow-domain-0", action="store_true",
                     help="allow --domain-id 0, the default ROS domain (where robots live)")
    ros.add_argument("--keep-env", action="append", default=[], metavar="NAME",
                     help="keep this variable in the run's environment although it could route DDS off "
                          "the machine or change the middleware (e.g. FASTDDS_DEFAULT_PROFILES_FILE; repeatable)")
    ros.add_argument("--allow-network", action="store_true",
                     help="discovery beyond localhost: keep ROS_DISCOVERY_SERVER, ROS_STATIC_PEERS, "
                          "ROS_SUPER_CLIENT, ROS_LOCALHOST_ONLY and ROS_AUTOMATIC_DISCOVERY_RANGE")
    ros.add_argument("--timeout", type=float, default=None,
                     help="wall-clock limit in s, at most 86400 (default 60 + 10 x the simulated duration)")
    ros.add_argument("--launch-file", type=Path, default=None,
                     help="launch file to interpret (default: one generated for the robot's joints "
                          "into OUT/launch/, as `nbc launch` writes it)")
    ros.add_argument("--launch-arg", dest="launch_args", action="append", default=[], metavar="NAME=VALUE",
                     help="an argument of the launch file, e.g. controllers_use_sim_time=false (repeatable)")
    ros.add_argument("--rt-priority", type=int, default=None, metavar="N",
                     help="realtime: SCHED_FIFO priority of the plant and the controllers (their "
                          "thread_priority parameter, 50 by default; 0: the default scheduler); the "
                          "reference generators get N - 10 (40 by default)")
    ros.add_argument("--expected-delay", default=None, metavar="auto|SECONDS",
                     help="the neural controllers' expected_delay: seconds, or auto = plant_sim's "
                          "actuation_delay plus, in realtime, the typical p50 from the sample instant "
                          "to the command's arrival and the --bridge's own delay (docs/delay.md)")
    ros.add_argument("--quiet", action="store_true", help="no progress bar")
    ros.add_argument("--no-bag", action="store_true", help="do not record the run into OUT/bag")
    ros.add_argument("--bridge", default="sim", choices=BRIDGES,
                     help="the plant side: sim (plant_sim), udp (udp_bridge + drive_emulator) or "
                          "ros2_control (the adapter + a controller_manager stand-in); not sim: realtime only")
    ros.add_argument("--hosts", action="store_true",
                     help="each controller on a host of its own: network namespaces joined by veth, DDS over "
                          "UDPv4 (needs root; docs/hardware_bridge.md, 'Several hosts')")
    ros.add_argument("--drive-loss", type=float, default=0.0, metavar="P",
                     help="--bridge udp: probability of losing each packet, both ways")
    ros.add_argument("--drive-delay", type=float, default=0.0, metavar="S",
                     help="--bridge udp: one-way delay of each packet (s)")
    ros.add_argument("--drive-state-every", type=int, default=1, metavar="N",
                     help="--bridge udp: the drive sends its state every N servo cycles of 4 kHz (default 1; "
                          "10: at the loop's 400 Hz, 20: at half of it; docs/hardware_bridge.md, "
                          "\"The drive's state rate\")")
    ros.add_argument("--live-monitor", action="store_true",
                     help="recording: take the run's topics live too and write OUT/metrics_live.json "
                          "(a check of the record; costs CPU on every sample)")
    ros.set_defaults(func=cmd_run)

    comp = sub.add_parser("compare", help="every controller on every scenario, no retuning")
    _common(comp)
    comp.add_argument("--controllers", nargs="+", default=None,
                      help="controller files to compare (default: the experiment file's "
                           "nbc.compare_controllers); FILE@delay: adapted "
                           "to each of --delays (a PID retuned, a neural controller expecting it)")
    comp.add_argument("--delays", nargs="+", type=float, default=None, metavar="SECONDS",
                      help="repeat at each actuation delay (plant_sim.actuation_delay), e.g. 0 0.5e-3 "
                           "1e-3 2.5e-3: one table and delay.png against the delay (scenario: nominal "
                           "unless given)")
    comp.set_defaults(func=cmd_compare)

    tun = sub.add_parser("tune", help="derive neural and PID gains for an arm (model or bag), check them")
    _common(tun)
    tun.add_argument("--from-bag", type=Path, default=None, metavar="BAG",
                     help="estimate each joint from a recorded excitation run instead of the model: "
                          "record it with `nbc run --plant ARM --scenario excitation --controller pid` (a "
                          "chirp on the reference and a known multisine added to each joint's torque, "
                          "excitation.fraction of its limit; docs/robots.md section 5)")
    tun.add_argument("--kinematics", default=None, metavar="ARM",
                     help="with --from-bag: the arm (config/robots name or .yaml) whose URDF gives the "
                          "kinematics; its inertial parameters and friction are identified from the bag "
                          "(the URDF's are not used) and the gains are for its experiment's references "
                          "(docs/robots.md section 5)")
    tun.add_argument("--expected-delay", type=float, default=0.0, metavar="SECONDS",
                     help="gains for an arm whose torque acts this long after each sample instant (what "
                          "`nbc conform`'s latency rule measures, p50; about 1.7 ms behind ros2_control): the "
                          "neural controller's delay-aware law and the PID's bandwidth for the delayed loop, "
                          "checked in simulation with that actuation delay (docs/robots.md, \"Gains for a delay\")")
    tun.add_argument("--no-check", action="store_true", help="skip the check in simulation")
    tun.add_argument("--quiet", action="store_true", help="no progress bar")
    tun.set_defaults(func=cmd_tune)

    lau = sub.add_parser("launch", help="write a launch file for a robot's joints (and its composed parameters)")
    _common(lau)
    lau.add_argument("--controller", default="neural", help="the controller file whose gains the parameters carry")
    lau.set_defaults(func=cmd_launch)

    urdf = sub.add_parser("urdf", help="write the URDF generated from an arm's parameter table")
    urdf.add_argument("--plant", default="itl_2dof", help="robot name in config/robots or a .yaml path")
    urdf.add_argument("--payload", type=float, default=0.0, help="tip payload mass, kg")
    urdf.add_argument("--out", type=Path, required=True, help="URDF file to write")
    urdf.set_defaults(func=cmd_urdf)

    from neural_block_control.app import bag_cli

    bag_cli.add_commands(sub)  # record, bag repair/info, play, identify, report
    from neural_block_control.app import conform, fault_probe

    conform.add_command(sub)   # the conformance kit of a bridge
    fault_probe.add_command(sub)  # faults (docs/robustness.md)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as error:
        print(f"nbc: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("nbc: interrupted", file=sys.stderr)
        return 130
