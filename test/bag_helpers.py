"""Helpers of the bag tests: isolated ROS processes (a claimed domain of their own, localhost
discovery: ros_helpers.ros_env), each stopped by its own pid."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
PUBLISHER = ROOT / "test" / "bag_publisher.py"

def ros_env(**extra: str) -> dict[str, str]:
    """ros_helpers.ros_env (a domain of its own, claimed and locked for the test, the loop's
    Fast DDS profile: UDPv4 on 127.0.0.1; what its processes leave in /dev/shm removed when
    the test ends), with the processes' logging unbuffered. (The bag tests drew a random domain
    of 120..229 of their own, unlocked; a recorder killed with SIGKILL left its shared-memory
    ports there, which no clean-up took, when rmw_fastrtps's localhost range added shared
    memory.)"""
    from ros_helpers import ros_env as claimed

    env = claimed()
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"
    env.update(extra)
    return env


class Processes:
    """The processes one test started; `cleanup` kills whatever is still running, by pid."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[str]] = []

    def start(self, args: Sequence[str], env: dict[str, str], log: Path) -> subprocess.Popen[str]:
        handle = open(log, "w")
        proc = subprocess.Popen(list(args), env=env, stdout=handle, stderr=subprocess.STDOUT, text=True,
                                cwd=ROOT)
        handle.close()
        self.procs.append(proc)
        return proc

    def cleanup(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)


def recorder(procs: Processes, bag: Path, env: dict[str, str], log: Path, *params: str,
             ready_timeout: float = 30.0) -> subprocess.Popen[str]:
    """Start the recorder node and wait until it is up (its first log line). It subscribes
    to a topic once a publisher of it appears; bag_publisher.py waits for those matches."""
    args = [PYTHON, "-m", "neural_block_control.nodes.recorder_node", "--ros-args",
            "-p", f"output:={bag}", *sum((["-p", p] for p in params), [])]
    proc = procs.start(args, env, log)
    deadline = time.monotonic() + ready_timeout
    while time.monotonic() < deadline:
        if "recording into" in log.read_text():
            return proc
        if proc.poll() is not None:
            raise AssertionError(f"recorder exited: {log.read_text()}")
        time.sleep(0.05)
    raise AssertionError(f"recorder did not start: {log.read_text()}")


def publisher(procs: Processes, out: Path, env: dict[str, str], log: Path, *, rate: float = 400.0,
              duration: float = 2.0, mode: str = "lockstep") -> subprocess.Popen[str]:
    return procs.start([PYTHON, str(PUBLISHER), "--rate", str(rate), "--duration", str(duration),
                        "--mode", mode, "--out", str(out)], env, log)


def stop(proc: subprocess.Popen[str], sig: int = signal.SIGINT, timeout: float = 10.0) -> float:
    """Send sig; return the seconds until the process exited."""
    start = time.monotonic()
    proc.send_signal(sig)
    proc.wait(timeout=timeout)
    return time.monotonic() - start


def published(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())
