"""The bag commands of `nbc` (registered by cli.build_parser):

    nbc record  [--out BAG] [--joints J ...] [--topics NAME[:TYPE] ...] [--discover]
    nbc bag repair BAG [--force]          a killed recorder's bag made whole
    nbc bag info BAG                      topics, counts, QoS, times
    nbc play BAG [--rate R] [--topics T ...] [--clock] [--fast]
    nbc identify BAG --joint J [--out DIR] [--set KEY=VALUE] [--params-file F]
    nbc report BAG [BAG ...] --out DIR    metrics.json, Figs. 3-7, report.html

Imports are deferred to the command that needs them (report needs no ROS, record and play
need rclpy).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from neural_block_control.app.progress import Progress


def _progress(label: str) -> Any:
    return Progress(label, "figures" if label == "figures" else "messages")


def cmd_record(args: argparse.Namespace) -> int:
    from neural_block_control.nodes import recorder_node

    ros = ["nbc-record", "--ros-args"]
    if args.out:
        ros += ["-p", f"output:={args.out}"]
    if args.joints:
        ros += ["-p", f"joints:=[{', '.join(args.joints)}]"]
    if args.topics:
        ros += ["-p", f"topics:=[{', '.join(args.topics)}]"]
    if args.discover:
        ros += ["-p", "discover:=true"]
    if args.max_duration:
        ros += ["-p", f"max_duration:={args.max_duration}"]
    if args.custom_data:
        ros += ["-p", "custom_data:=[" + ", ".join(f'"{c}"' for c in args.custom_data) + "]"]
    return recorder_node.main(ros + list(args.ros_args or []))


def cmd_bag_repair(args: argparse.Namespace) -> int:
    from neural_block_control.bag.repair import repair

    report = repair(args.bag, force=args.force)
    print(report.summary())
    return 0


def cmd_bag_info(args: argparse.Namespace) -> int:
    from neural_block_control.bag import metadata as meta
    from neural_block_control.bag import reader
    from neural_block_control.bag.repair import needs_repair

    bag = Path(args.bag)
    try:
        info = meta.read(bag)
    except FileNotFoundError:
        print(f"{bag}: no metadata.yaml (run `nbc bag repair {bag}`)")
        for topic, (msgtype, _) in reader.channels(bag).items():
            print(f"  {topic} [{msgtype}]")
        return 1
    start = info["starting_time"]["nanoseconds_since_epoch"] / 1e9
    print(f"bag {bag}: version {info['version']}, storage {info['storage_identifier']}, "
          f"files {', '.join(info['relative_file_paths'])}")
    print(f"  {info['message_count']} messages, start {start:.6f} s, duration "
          f"{info['duration']['nanoseconds'] / 1e9:.3f} s")
    if needs_repair(bag):
        print(f"  the data file has no summary: run `nbc bag repair {bag}`")
    for t in meta.topics_of(info):
        rel = {p.get("reliability") for p in t.offered_qos_profiles} or {"?"}
        print(f"  {t.name:<34} {t.type:<38} {t.message_count:>8}  {'/'.join(sorted(rel))}")
    if info.get("custom_data"):
        print("  custom_data: " + ", ".join(f"{k}={v}" for k, v in info["custom_data"].items()))
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    from neural_block_control.nodes import player_node

    params: dict[str, Any] = {"bag": str(args.bag), "rate": float(args.rate), "clock": bool(args.clock),
                              "fast": bool(args.fast), "wait_for_subscribers": int(args.wait_subscribers),
                              "start_offset": float(args.start_offset)}
    if args.topics:
        params["topics"] = list(args.topics)
    if args.exclude:
        params["exclude"] = list(args.exclude)
    return player_node.run(params, ["nbc-play", "--ros-args", *(args.ros_args or [])])


def cmd_identify(args: argparse.Namespace) -> int:
    from neural_block_control.bag import identify as ident

    params = ident.controller_parameters(args.joint, args.params_file, args.overrides)
    samples, T = ident.read_samples(args.bag, args.joint, args.sample_time, args.effort_source)
    result = ident.identify(samples, params, T, metrics_from=args.metrics_from)
    out = args.out or Path(f"identify_{Path(args.bag).name}")
    files = ident.write_outputs(result, out, args.bag)
    keys = ("joint", "samples", "gaps", "effort_source", "velocity_source", "rms_identification_error_rad",
            "max_abs_identification_error_rad", "rms_velocity_identification_error_rad_s",
            "max_abs_velocity_identification_error_rad_s", "final_weights",
            "max_abs_difference_to_online_identification_error_rad")
    print(json.dumps({k: result[k] for k in keys if k in result}, indent=1))
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from neural_block_control.bag.report import write_report

    result = write_report(args.bags, args.out, progress=_progress if not args.quiet else None)
    from neural_block_control.app.output import metrics_table

    for run in result["runs"]:
        print(f"{run.label}:")
        print(metrics_table(run.metrics))
    print(f"wrote {args.out}/metrics.json, report.html and {len(result['figures'])} figures "
          f"(PNG, SVG) in {result['seconds']:.2f} s")
    return 0


def add_commands(sub: Any) -> None:
    rec = sub.add_parser("record", help="record a run's topics into a bag (the recorder node)")
    rec.add_argument("--out", help="bag directory to create (default rosbag2_<date>-<time>)")
    rec.add_argument("--joints", nargs="+", help="joints of the run (default shoulder elbow)")
    rec.add_argument("--topics", nargs="+", help="more topics, NAME or NAME:TYPE")
    rec.add_argument("--discover", action="store_true", help="also record every other topic that appears")
    rec.add_argument("--max-duration", type=float, default=0.0, help="stop after this many seconds")
    rec.add_argument("--custom-data", nargs="+", default=[], metavar="KEY=VALUE",
                     help="run description stored in metadata.yaml custom_data")
    rec.add_argument("--ros-args", nargs=argparse.REMAINDER, help="further ROS arguments")
    rec.set_defaults(func=cmd_record)

    bag = sub.add_parser("bag", help="bag tools: repair, info")
    bag_sub = bag.add_subparsers(dest="bag_command", required=True)
    rep = bag_sub.add_parser("repair", help="make a killed recorder's bag whole (MCAP summary, metadata.yaml)")
    rep.add_argument("bag", type=Path)
    rep.add_argument("--force", action="store_true", help="rebuild the MCAP even when it has a summary")
    rep.set_defaults(func=cmd_bag_repair)
    info = bag_sub.add_parser("info", help="topics, message counts, QoS, start and duration")
    info.add_argument("bag", type=Path)
    info.set_defaults(func=cmd_bag_info)

    play = sub.add_parser("play", help="publish a bag's messages again (the player node)")
    play.add_argument("bag", type=Path)
    play.add_argument("--rate", type=float, default=1.0, help="playback rate (2: twice as fast)")
    play.add_argument("--topics", nargs="+", help="only these topics")
    play.add_argument("--exclude", nargs="+", help="not these topics")
    play.add_argument("--clock", action="store_true", help="publish /clock from the bag's time")
    play.add_argument("--fast", action="store_true", help="as fast as the subscribers take them")
    play.add_argument("--start-offset", type=float, default=0.0, help="skip this many seconds")
    play.add_argument("--wait-subscribers", type=int, default=0, metavar="N",
                      help="wait until every topic has N subscribers")
    play.add_argument("--ros-args", nargs=argparse.REMAINDER, help="further ROS arguments")
    play.set_defaults(func=cmd_play)

    ide = sub.add_parser("identify", help="the RHONN + EKF identifier run offline on a bag")
    ide.add_argument("bag", type=Path)
    ide.add_argument("--joint", required=True)
    ide.add_argument("--out", type=Path, help="output folder (default identify_<bag>)")
    ide.add_argument("--params-file", type=Path, help="controller parameter file "
                     "(default config/controllers/neural.yaml, section <joint>_controller)")
    ide.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override one controller parameter, e.g. ekf1.q=0.02 (repeatable)")
    ide.add_argument("--effort-source", choices=("auto", "state", "command"), default="auto",
                     help="u(k): the state's applied effort (of sample k+1) or the command stamped k")
    ide.add_argument("--sample-time", type=float, default=None, help="T (s); default: bag custom_data or stamps")
    ide.add_argument("--metrics-from", type=float, default=0.5, help="errors count from this time (s)")
    ide.set_defaults(func=cmd_identify)

    rpt = sub.add_parser("report", help="metrics.json, the paper's figures and report.html from bags")
    rpt.add_argument("bags", nargs="+", type=Path)
    rpt.add_argument("--out", type=Path, required=True)
    rpt.add_argument("--quiet", action="store_true", help="no progress bar")
    rpt.set_defaults(func=cmd_report)
