"""Whether the SIGKILL of a participant stalls a running realtime loop on this host.

    .venv/bin/python tools/kill_stall.py [--kills 40] [--duration 120]

One `nbc run --mode realtime` (the paper's experiment, its own domain, no bag). Once it runs, a
separate process joins its domain again and again, subscribes to both joints' states,
/joint_states and the step timing (what the plant publishes each sample), and is killed with SIGKILL at a random moment 0-0.3 s
after it has received 20 states: a controller that crashes. This process subscribes to
/plant_sim/step_timing and reports the plant's own gaps (`wall_time_s` between consecutive
samples; 2.5 ms is on time) over 20 ms, each with the join or kill it followed
(docs/hardware_bridge.md, "A participant killed beside a running loop"). The run's safety layer
latches at the first join stall; the loop keeps its period after that, so later stalls count."""
from __future__ import annotations

import argparse
import os
import random
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from neural_block_control.app.isolation import claim_domain, isolated_env, network_profile, with_parent_death_signal

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
#: a gap between the plant's consecutive samples beyond which it is reported (s)
GAP_S = 0.020
#: the paper's sample time (s)
SAMPLE_TIME = 0.0025
#: s after `nbc run` starts at which this process joins its domain
START_S = 3.0

VICTIM = """
import rclpy, sys
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node("kill_stall_victim", start_parameter_services=False)
got = [0]
def on(msg):
    got[0] += 1
    if got[0] == 20:
        print("ready", flush=True)
node.create_subscription(JointState, "/elbow/state", on, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
node.create_subscription(JointState, "/shoulder/state", lambda m: None, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
for topic in ("/joint_states", "/plant_sim/step_timing"):
    node.create_subscription(JointState, topic, lambda m: None, 10)
while True:
    rclpy.spin_once(node, timeout_sec=0.05)
"""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=40, help="participants killed")
    parser.add_argument("--duration", type=float, default=120.0, help="the run's duration (s)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--transport", choices=("profile", "shm"), default="profile",
                        help="profile: nbc run's own (config/fastdds/loop_profile.xml: UDPv4 on 127.0.0.1); "
                             "shm: rmw_fastrtps's LOCALHOST range, which adds shared memory (the profile "
                             "without its transport)")
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    claim = claim_domain(None, seed=os.getpid())
    domain = claim.domain
    claim.release()   # nbc run locks it itself
    env, _ = isolated_env(domain)
    keep = []
    if args.transport == "shm":
        env.update({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTRTPS_DEFAULT_PROFILES_FILE": str(network_profile())})
        keep = ["--keep-env", "ROS_AUTOMATIC_DISCOVERY_RANGE"]
    os.environ.update(env)

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState

    run = subprocess.Popen([*with_parent_death_signal([PYTHON]), "-m", "neural_block_control", "run", "--mode", "realtime",
                            "--duration", str(args.duration), "--domain-id", str(domain), "--quiet", "--no-bag", *keep,
                            "--out", f"/tmp/kill_stall_{os.getpid()}"],
                           env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)
    time.sleep(START_S)   # nbc run refuses a domain another participant is in
    rclpy.init(domain_id=domain)
    node = rclpy.create_node("kill_stall_watch", start_parameter_services=False)
    samples: list[tuple[float, int, float]] = []   # (received, k, wall_time_s)

    def on_timing(msg: JointState) -> None:
        k = round((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec) / SAMPLE_TIME)
        samples.append((time.perf_counter(), k, float(msg.position[list(msg.name).index("wall_time_s")])))

    node.create_subscription(JointState, "/plant_sim/step_timing", on_timing, 1000)
    events: list[tuple[float, str]] = []
    victim = None
    try:
        deadline = time.monotonic() + 60.0
        while not samples and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        if not samples:
            print(f"no step_timing within 60 s; nbc run: {run.poll()}", file=sys.stderr)
            return 1
        for n in range(args.kills):
            if run.poll() is not None:
                break
            # the parent-death signal: a victim never outlives this process, even killed with SIGKILL
            victim = subprocess.Popen(with_parent_death_signal([PYTHON, "-c", VICTIM]), env=env,
                                      stdout=subprocess.PIPE, text=True, start_new_session=True)
            events.append((time.perf_counter(), f"join {n}"))
            ready = False
            end = time.monotonic() + 20.0
            while time.monotonic() < end and not ready and victim.poll() is None:
                rclpy.spin_once(node, timeout_sec=0.01)
                if select.select([victim.stdout], [], [], 0)[0]:
                    ready = victim.stdout.readline().strip() == "ready"
            t_kill = time.perf_counter() + rng.uniform(0.0, 0.3)
            while time.perf_counter() < t_kill:
                rclpy.spin_once(node, timeout_sec=0.005)
            os.kill(victim.pid, signal.SIGKILL)
            events.append((time.perf_counter(), f"kill {n}{'' if ready else ' (not ready)'}"))
            victim.wait()
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.01)
            if (n + 1) % 10 == 0:
                print(f"{n + 1} of {args.kills} killed", file=sys.stderr, flush=True)
        run.send_signal(signal.SIGINT)
        end = time.monotonic() + 30.0
        while run.poll() is None and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        print("interrupted: the figures so far", file=sys.stderr)
    finally:
        if victim is not None and victim.poll() is None:
            victim.kill()
            victim.wait()
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGTERM)
            run.wait(timeout=30)
        node.destroy_node()
        rclpy.try_shutdown()
    report(samples, events)
    return 0


def report(samples: list[tuple[float, int, float]], events: list[tuple[float, str]]) -> None:
    """Every gap over GAP_S, with the event before it."""
    samples.sort(key=lambda s: s[1])
    big = []
    for (r0, k0, w0), (r1, k1, w1) in zip(samples, samples[1:]):
        gap = w1 - w0
        if gap > GAP_S:
            # the sample before the gap was received at r0: the event nearest before r1
            before = [e for e in events if e[0] <= r1]
            last = before[-1] if before else (float("nan"), "start")
            big.append(f"{1e3 * gap:7.1f} ms before sample {k1}, {1e3 * (r1 - gap - last[0]):+.0f} ms after {last[1]}")
    kills = sum(1 for _, e in events if e.startswith("kill"))
    print(f"{len(samples)} samples, {kills} kills; gaps over {1e3 * GAP_S:.0f} ms: {len(big)}")
    for line in big:
        print("  " + line)


if __name__ == "__main__":
    raise SystemExit(main())
