"""Test helper (a script, not a test): publishes the topic set of a two-joint run at a given
rate, with the run's QoS, and writes what it published as JSON.

    python test/bag_publisher.py --rate 400 --duration 2 --out published.json
        [--joints shoulder elbow] [--mode lockstep|realtime] [--wait-subscribers 1]

Sample k of period T = 1/rate is stamped k*T exactly (ros_interface.md). The JSON holds the
per-topic counts and, per sample, the wall time at which its messages were published.
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time

import rclpy
from builtin_interfaces.msg import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from neural_block_control.loop.stamps import period_ns

SIGNALS = ["reference", "position", "tracking_error", "effort", "saturated", "refused", "x1", "x2",
           "identification_error", "velocity_identification_error", "z1", "z2", "x2d", "u_eq", "chi2",
           "w1_0", "w2_0", "w2_1"]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, default=400.0)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--joints", nargs="+", default=["shoulder", "elbow"])
    ap.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    ap.add_argument("--wait-subscribers", type=int, default=1)
    ap.add_argument("--wait-timeout", type=float, default=20.0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    rclpy.init()
    node = Node("bag_test_publisher")
    deep = QoSProfile(depth=1000)
    loop_qos = QoSProfile(depth=10) if args.mode == "lockstep" else \
        QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    pubs = {"/clock": node.create_publisher(Clock, "/clock", QoSProfile(depth=10)),
            "/joint_states": node.create_publisher(JointState, "/joint_states", deep),
            "/plant_sim/step_timing": node.create_publisher(JointState, "/plant_sim/step_timing", deep)}
    for j in args.joints:
        pubs[f"/{j}/state"] = node.create_publisher(JointState, f"/{j}/state", loop_qos)
        pubs[f"/{j}/effort_command"] = node.create_publisher(JointState, f"/{j}/effort_command", loop_qos)
        pubs[f"/{j}/reference"] = node.create_publisher(JointTrajectory, f"/{j}/reference", QoSProfile(depth=10))
        pubs[f"/{j}/controller_signals"] = node.create_publisher(JointState, f"/{j}/controller_signals", deep)
    deadline = time.monotonic() + args.wait_timeout
    while args.wait_subscribers and time.monotonic() < deadline:
        if all(p.get_subscription_count() >= args.wait_subscribers for p in pubs.values()):
            break
        time.sleep(0.02)
    else:
        if args.wait_subscribers:
            print("bag_publisher: subscribers missing", file=sys.stderr)
    time.sleep(0.2)  # matched on our side; give the other side's discovery a moment too
    print("publishing", flush=True)
    T = 1.0 / args.rate
    T_ns = period_ns(T)
    steps = int(round(args.duration * args.rate))
    counts = {name: 0 for name in pubs}
    wall = []
    t0 = time.perf_counter()
    for k in range(steps):
        if stop["now"]:
            break
        target = t0 + k * T
        now = time.perf_counter()
        if now < target:
            time.sleep(target - now)
        ns = k * T_ns
        sec, nsec = divmod(ns, 1_000_000_000)
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = sec, nsec
        pubs["/clock"].publish(clock)
        counts["/clock"] += 1
        js = JointState()
        js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
        js.name = list(args.joints)
        js.position = [math.sin(k * T + i) for i in range(len(args.joints))]
        js.velocity = [math.cos(k * T + i) for i in range(len(args.joints))]
        js.effort = [float(k % 7) for _ in args.joints]
        pubs["/joint_states"].publish(js)
        counts["/joint_states"] += 1
        for i, j in enumerate(args.joints):
            st = JointState()
            st.header.stamp = js.header.stamp
            st.name, st.position, st.velocity, st.effort = [j], [js.position[i]], [js.velocity[i]], [js.effort[i]]
            pubs[f"/{j}/state"].publish(st)
            ref = JointTrajectory()
            ref.header.stamp = js.header.stamp
            ref.joint_names = [j]
            for m in range(3):
                pt = JointTrajectoryPoint()
                pt.positions = [math.sin((k + m) * T)]
                pt.velocities = [0.0]
                pt.accelerations = [0.0]
                pt.time_from_start = Duration(sec=0, nanosec=m * T_ns)
                ref.points.append(pt)
            pubs[f"/{j}/reference"].publish(ref)
            cmd = JointState()
            cmd.header.stamp = js.header.stamp
            cmd.name, cmd.effort = [j], [0.5 * k]
            pubs[f"/{j}/effort_command"].publish(cmd)
            sig = JointState()
            sig.header.stamp = js.header.stamp
            sig.name = SIGNALS
            sig.position = [float(k) + 0.01 * n for n in range(len(SIGNALS))]
            pubs[f"/{j}/controller_signals"].publish(sig)
            for what in ("state", "reference", "effort_command", "controller_signals"):
                counts[f"/{j}/{what}"] += 1
        timing = JointState()
        timing.header.stamp = js.header.stamp
        timing.name = [f"{j}_latency_s" for j in args.joints] + ["late_or_missing"]
        timing.position = [1e-4] * len(args.joints) + [0.0]
        pubs["/plant_sim/step_timing"].publish(timing)
        counts["/plant_sim/step_timing"] += 1
        wall.append(time.time())
    elapsed = time.perf_counter() - t0
    time.sleep(0.5)  # let reliable readers acknowledge
    with open(args.out, "w") as handle:
        json.dump({"counts": counts, "rate": args.rate, "steps": len(wall), "elapsed_s": elapsed,
                   "wall": wall, "T_ns": T_ns}, handle)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
