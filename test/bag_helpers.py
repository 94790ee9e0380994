"""Helpers of the bag tests: isolated ROS processes (own domain, localhost discovery, UDP
transport so a killed process leaves nothing in /dev/shm), each stopped by its own pid."""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
PUBLISHER = ROOT / "test" / "bag_publisher.py"

_used_domains: set[int] = set()


def ros_env(**extra: str) -> dict[str, str]:
    """An environment of its own for one test: a random ROS domain in 120..229 (other
    suites on this machine tend to use low ones), localhost only, UDPv4 only."""
    domain = random.Random(os.getpid() * 7919 + time.time_ns()).randrange(120, 230)
    while domain in _used_domains:
        domain = 120 + (domain - 119) % 110
    _used_domains.add(domain)
    env = dict(os.environ)
    env.update({"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "PYTHONUNBUFFERED": "1",
                "RCUTILS_LOGGING_BUFFERED_STREAM": "0"})
    env.pop("ROS_LOCALHOST_ONLY", None)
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
