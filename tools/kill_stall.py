"""Whether the SIGKILL of a participant stalls a running realtime loop on this host.

    .venv/bin/python tools/kill_stall.py [--kills 40] [--duration 120] [--victim states|commands]

One `nbc run --mode realtime` (the paper's experiment, its own domain, no bag). Once it runs, a
separate process joins its domain again and again and is killed with SIGKILL at a random moment
0-0.3 s after it has received 20 messages: a process that crashes. `--victim states` (the
default) subscribes to what the plant publishes each sample (both joints' states,
/joint_states, the step timing): a stall of the plant's writers; `--victim commands` subscribes
to both joints' effort commands and controller signals, as a recorder does: a stall of the
controllers' writers. This process subscribes to /plant_sim/step_timing and reports the plant's own gaps
(`wall_time_s` between consecutive samples; 2.5 ms is on time) and each joint's runs of samples
without a fresh command while the safety layer is active (its `<joint>_latency_s` NaN: a
controller that fell silent; while the arm is damped the controllers are suspended), both over
20 ms, each with the join or kill it followed (docs/hardware_bridge.md, "A participant killed
beside a running loop"). The run's safety layer latches at the first stall; the loop keeps its
period after that, so the plant's later gaps count (the controllers' silences do not: they are
suspended while the arm is damped)."""
from __future__ import annotations

import argparse
import math
import os
import random
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

from neural_block_control.app.isolation import claim_domain, isolated_env, network_profile, with_parent_death_signal
from neural_block_control.loop.safety import ACTIVE, STATE_CODES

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
best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
if sys.argv[1] == "states":
    node.create_subscription(JointState, "/elbow/state", on, best_effort)
    node.create_subscription(JointState, "/shoulder/state", lambda m: None, best_effort)
    for topic in ("/joint_states", "/plant_sim/step_timing"):
        node.create_subscription(JointState, topic, lambda m: None, 10)
else:
    for joint in ("elbow", "shoulder"):   # (signals go out while the arm is damped, commands do not)
        node.create_subscription(JointState, f"/{joint}/effort_command", lambda m: None, best_effort)
        node.create_subscription(JointState, f"/{joint}/controller_signals", on if joint == "elbow" else
                                 lambda m: None, 10)
while True:
    rclpy.spin_once(node, timeout_sec=0.05)
"""
#: what a joint's silence that begins where the plant resumed is: the samples of its gap
PLANT_GAP = "the plant's gap"
#: the joints whose commands the step timing accounts for
JOINTS = ("shoulder", "elbow")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=40, help="participants killed")
    parser.add_argument("--duration", type=float, default=120.0, help="the run's duration (s)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--victim", choices=("states", "commands"), default="states",
                        help="what the killed process subscribes to: the plant's states and timing, or "
                             "the controllers' effort commands and signals")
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
    samples: list[Sample] = []

    def on_timing(msg: JointState) -> None:
        k = round((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec) / SAMPLE_TIME)
        names = list(msg.name)
        active = msg.position[names.index("safety_state")] == STATE_CODES[ACTIVE]
        samples.append(Sample(time.perf_counter(), k, float(msg.position[names.index("wall_time_s")]),
                              tuple(active and math.isnan(msg.position[names.index(f"{j}_latency_s")])
                                    for j in JOINTS)))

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
            victim = subprocess.Popen(with_parent_death_signal([PYTHON, "-c", VICTIM, args.victim]), env=env,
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


class Sample(NamedTuple):
    """One row of the plant's step timing, as this process received it."""

    received: float             # perf_counter at its arrival here
    k: int                      # its sample index
    wall_time: float            # the plant's wall_time_s: s since sample 0
    silent: tuple[bool, ...]    # per joint of JOINTS: no fresh command for it (latency NaN) while
                                # the safety layer is active (damping, the controllers are suspended)


def report(samples: list[Sample], events: list[tuple[float, str]]) -> None:
    """Every gap of the plant and every joint's silence over GAP_S, with the event before it."""
    samples.sort(key=lambda s: s.k)

    def after(received: float, span: float) -> str:
        start = received - span   # the event nearest before the span began
        before = [e for e in events if e[0] <= start]
        last = before[-1] if before else (float("nan"), "start")
        return f"{1e3 * (start - last[0]):+.0f} ms after {last[1]}"

    gaps, resumed = [], set()
    for a, b in zip(samples, samples[1:]):
        gap = b.wall_time - a.wall_time
        if gap > GAP_S:
            gaps.append(f"{1e3 * gap:7.1f} ms before sample {b.k}, {after(b.received, gap)}")
            resumed.add(b.k)
    silences = []
    for j, joint in enumerate(JOINTS):
        start = None
        for a, b in zip(samples, samples[1:] + [None]):
            if a.silent[j] and start is None:
                start = a
            if start is not None and (b is None or not b.silent[j] or b.k != a.k + 1):
                span = (a.k - start.k + 1) * SAMPLE_TIME
                if span > GAP_S:   # one that begins where the plant resumed: the samples of its gap
                    silences.append(f"{1e3 * span:7.1f} ms without {joint}'s command from sample {start.k}, "
                                    + (PLANT_GAP if start.k in resumed else after(a.received, span)))
                start = None
    kills = sum(1 for _, e in events if e.startswith("kill"))
    print(f"{len(samples)} samples, {kills} kills; gaps over {1e3 * GAP_S:.0f} ms: {len(gaps)}; "
          f"silences over {1e3 * GAP_S:.0f} ms: {len(silences)} "
          f"({sum(line.endswith(PLANT_GAP) for line in silences)} of them the plant's gaps)")
    for line in gaps + silences:
        print("  " + line)

if __name__ == "__main__":
    raise SystemExit(main())
