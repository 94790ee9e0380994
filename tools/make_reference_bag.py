"""Make bags/<name>: a reference bag of the paper experiment (neural controller), recorded by
the recorder node from topics published over DDS.

    .venv/bin/python tools/make_reference_bag.py [--name paper_neural_lockstep]
        [--duration 20] [--rate 2000] [--out bags]

Without `nbc run` (the ROS launch of plant, controllers and references), the closed loop is
run in process (experiment.run_in_process, the same controllers and plant code), and a
publisher process puts its samples on the run's topics, sample by sample in the lockstep
order (/clock, /joint_states, per joint state and reference, then commands and signals,
then step timing) with the run's QoS and stamps k*T; the recorder node records them. The
in-process metrics.json is kept beside the bag as the figures the bag must reproduce.
`--rate` is samples per second of wall time (the stamps are sim time either way).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def publish(args: argparse.Namespace) -> int:
    """The publisher process: the in-process run's messages on their topics."""
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

    from neural_block_control import factory
    from neural_block_control.bag import synthetic
    from neural_block_control.experiment import compose, run_in_process
    from neural_block_control.nodes.recorder_node import message_class

    exp = compose("paper", "neural", overrides=[f"plant_sim.duration={args.duration!r}"])
    log, metrics = run_in_process(exp)
    Path(args.metrics).write_text(json.dumps(metrics, indent=2) + "\n")
    refs = {j: factory.reference(exp.references[j]) for j in exp.joints}
    per_sample = list(synthetic.run_messages(log, refs))
    rclpy.init()
    node = Node("reference_run_publisher")
    pubs = {}
    for topic, msgtype, _, _ in per_sample[:11 * len(exp.joints) + 3]:
        if topic in pubs:
            continue
        deep = topic.endswith(("controller_signals", "step_timing", "joint_states"))
        pubs[topic] = node.create_publisher(message_class(msgtype), topic, QoSProfile(depth=1000 if deep else 10))
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not all(p.get_subscription_count() for p in pubs.values()):
        time.sleep(0.02)
    time.sleep(0.3)
    per = len(per_sample) // log.time.size
    T = 1.0 / args.rate
    t0 = time.perf_counter()
    for k in range(log.time.size):
        target = t0 + k * T
        now = time.perf_counter()
        if now < target:
            time.sleep(target - now)
        for topic, _, _, data in per_sample[k * per:(k + 1) * per]:
            pubs[topic].publish(data)
    for p in pubs.values():
        p.wait_for_all_acked()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--name", default="paper_neural_lockstep")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=2000.0, help="samples per second of wall time")
    ap.add_argument("--out", type=Path, default=ROOT / "bags")
    ap.add_argument("--publish", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--metrics", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.publish:
        return publish(args)
    bag = args.out / args.name
    if bag.exists():
        shutil.rmtree(bag)
    metrics_path = args.out / f"{args.name}.metrics.json"
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randrange(150, 230)),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
    from neural_block_control import factory
    from neural_block_control.experiment import compose

    exp = compose("paper", "neural", overrides=[f"plant_sim.duration={args.duration!r}"])
    limits = {j: link.effort_limit for j, link in zip(exp.joints, factory.arm(exp.plant).links)}
    custom = {"experiment": "paper", "controller": "neural", "mode": "in_process replayed over DDS",
              "sample_time": repr(exp.sample_time), "metrics_from": repr(exp.runner["metrics_from"]),
              "joints": ",".join(exp.joints), "robot": "itl_2dof",
              "made_by": "tools/make_reference_bag.py",
              **{f"effort_limit.{j}": repr(limits[j]) for j in exp.joints}}
    custom_param = "custom_data:=[" + ", ".join(f'"{k}={v}"' for k, v in custom.items()) + "]"
    recorder = subprocess.Popen([sys.executable, "-m", "neural_block_control.nodes.recorder_node",
                                 "--ros-args", "-p", f"output:={bag}", "-p", custom_param], env=env, cwd=ROOT)
    try:
        result = subprocess.run([sys.executable, __file__, "--publish", "--duration", str(args.duration),
                                 "--rate", str(args.rate), "--metrics", str(metrics_path)], env=env, cwd=ROOT)
        time.sleep(0.5)
    finally:
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=30)
    if result.returncode:
        return result.returncode
    size = sum(p.stat().st_size for p in bag.iterdir())
    print(f"{bag}: {size / 1e6:.2f} MB; metrics of the in-process run in {metrics_path}; "
          f"made {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC")
    return 0


if __name__ == "__main__":
    sys.exit(main())
