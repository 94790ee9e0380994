"""Whether a process joining the ROS graph stalls a running realtime loop on this host.

    .venv/bin/python tools/join_stall.py [--runs 3] [--kinds echo,controller,node]

Each run is `nbc run --mode realtime --duration 8` (the paper's experiment, its own domain);
about 3 s into the loop a separate process joins the run's domain and stays 2 s:

- `echo`: a node subscribing to /joint_states, as `ros2 topic echo` does (it counts what it got);
- `controller`: a node with a reliable publisher on /elbow/effort_command and a best-effort
  subscription to /elbow/state, as the conformance kit's controller process has (it never
  publishes);
- `node`: a node with no endpoints.

The figures are the plant's own: the largest gaps between consecutive samples' `wall_time_s`
(step_timing; 2.5 ms is on time) and the commands late or missing, from the run's bag
(docs/hardware_bridge.md, "A participant joining a running loop")."""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from neural_block_control.app.isolation import claim_domain, isolated_env
from neural_block_control.bag.loader import load

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
#: s after `nbc run` starts at which the participant joins: its start-up (about 3 s) and 3 s of loop
JOIN_AFTER = 6.0

JOINERS = {
    "echo": """
import rclpy, time
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node("join_stall_echo")
got = []
node.create_subscription(JointState, "/joint_states", lambda m: got.append(m.header.stamp), 10)
end = time.monotonic() + 2.0
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
first = got[0].sec + 1e-9 * got[0].nanosec if got else float("nan")
print(f"received {len(got)} states, the first of t = {first:.3f} s")
""",
    "controller": """
import rclpy, time
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node("join_stall_controller", start_parameter_services=False)
node.create_publisher(JointState, "/elbow/effort_command", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
node.create_subscription(JointState, "/elbow/state", lambda m: None,
                         QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
end = time.monotonic() + 2.0
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
print("joined with a publisher and a subscription")
""",
    "node": """
import rclpy, time
rclpy.init()
node = rclpy.create_node("join_stall_node")
time.sleep(2.0)
print("joined with no endpoints")
""",
}


def one_run(kind: str, out: Path, seed: int) -> str:
    """One run with one participant of `kind` joining; its figures as a line."""
    claim = claim_domain(None, seed=seed)
    domain = claim.domain
    claim.release()   # nbc run locks it itself
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    run = subprocess.Popen([PYTHON, "-m", "neural_block_control", "run", "--mode", "realtime", "--duration", "8",
                            "--domain-id", str(domain), "--quiet", "--out", str(out)],
                           env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)
    time.sleep(JOIN_AFTER)
    joiner_env, _ = isolated_env(domain)   # the run's own transport
    joined = subprocess.run([PYTHON, "-c", JOINERS[kind]], env=joiner_env, capture_output=True, text=True,
                            timeout=60)
    _, err = run.communicate(timeout=120)
    if run.returncode != 0:
        return f"{kind}: nbc run failed ({run.returncode}): {err[-500:]}"
    series = load(out / "bag").series
    gaps = np.diff(series.timing["wall_time_s"])
    top = np.argsort(np.nan_to_num(gaps, nan=0.0))[::-1][:3]
    late = int(np.nansum(series.timing["late_or_missing"] > 0))
    said = (joined.stdout.strip() or joined.stderr.strip()[-200:]).splitlines()[-1:]
    return (f"{kind}: largest gaps {', '.join(f'{1e3 * gaps[i]:.1f} ms before sample {int(series.k[i + 1])}' for i in top)}; "
            f"commands late or missing {late}; the participant: {said[0] if said else '?'}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=3, help="runs of each kind")
    parser.add_argument("--kinds", default=",".join(JOINERS), help=f"comma-separated, of {', '.join(JOINERS)}")
    args = parser.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    unknown = set(kinds) - set(JOINERS)
    if unknown or args.runs < 1:
        parser.error(f"--kinds {sorted(unknown)}: not of {list(JOINERS)}" if unknown else "--runs must be >= 1")
    with tempfile.TemporaryDirectory() as tmp:
        for n in range(args.runs):
            for kind in kinds:
                seed = os.getpid() * 31 + 17 * (n * len(kinds) + kinds.index(kind))
                print(f"run {n + 1}, {one_run(kind, Path(tmp) / f'{kind}{n}', seed)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
