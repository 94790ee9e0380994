"""Helpers of the tests that start ROS nodes: an isolated environment per test (a free
ROS_DOMAIN_ID, `nbc run`'s Fast DDS profile: UDPv4 on 127.0.0.1 without shared memory, so
that a killed process leaves no Fast DDS files in /dev/shm), processes started in their own process
group and always stopped by their own pid, and a probe node for graph introspection."""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator, Sequence

from neural_block_control.app.launch_file import find_executable
from neural_block_control.app.isolation import DomainClaim, claim_domain, isolated_env
from neural_block_control.nodes.transport import BUILTIN_VARIABLE, PROFILE_VARIABLE, RANGE_VARIABLE

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
PAPER_FILES = [CONFIG / "robots" / "itl_2dof.yaml", CONFIG / "controllers" / "neural.yaml",
               CONFIG / "experiments" / "paper.yaml"]
_seed = [os.getpid() * 31]
#: the domains this test process holds (ros_env), and since when: released after each test
#: (conftest)
_claims: list[tuple[DomainClaim, float]] = []


#: what a participant reads from the environment (the profile once, by the process's first)
PARTICIPANT_VARIABLES = (RANGE_VARIABLE, BUILTIN_VARIABLE, "ROS_DOMAIN_ID", PROFILE_VARIABLE, "SKIP_DEFAULT_XML_FILE")


def take_participant_env(env: dict[str, str]) -> None:
    """This process's PARTICIPANT_VARIABLES as env has them (one env lacks: removed)."""
    for k in PARTICIPANT_VARIABLES:
        if k in env:
            os.environ[k] = env[k]
        else:
            os.environ.pop(k, None)


@contextlib.contextmanager
def in_this_process(env: dict[str, str]) -> Iterator[None]:
    """Run rclpy in the test process with env's discovery, transport, domain and Fast DDS
    profile, restored afterwards."""
    saved = {k: os.environ[k] for k in PARTICIPANT_VARIABLES if k in os.environ}
    take_participant_env(env)
    try:
        yield
    finally:
        take_participant_env(saved)


def ros_env(hold: bool = True) -> dict[str, str]:
    """A fresh environment: its own free domain (1..101) and what `nbc run` gives its
    processes, from the same function (isolation.isolated_env): the Fast DDS profile's UDPv4
    on 127.0.0.1 only, applied as it is (the SYSTEM_DEFAULT discovery range). The domain is locked as
    `nbc run` locks its own (isolation.claim_domain) until the test ends: a test running beside
    this one, or a run it starts, takes another, even before this one's processes bind ports.
    hold=False: free but not locked, for a test that gives it to `nbc run --domain-id` (which
    refuses a locked domain and locks it itself)."""
    _seed[0] += 17
    claim = claim_domain(None, seed=_seed[0])
    if hold:
        _claims.append((claim, time.time()))
    else:
        claim.release()
    env, _ = isolated_env(claim.domain)
    return env


def shm_env() -> dict[str, str]:
    """ros_env() as a user's own `ros2 run` in a LOCALHOST shell has it: rmw_fastrtps's
    localhost range, which adds Fast DDS's shared-memory transport (the package's profile
    without its own transport), for the tests of what shared memory leaves behind."""
    from neural_block_control.app.isolation import network_profile

    env = ros_env()
    env.update({RANGE_VARIABLE: "LOCALHOST", PROFILE_VARIABLE: str(network_profile())})
    env.pop(BUILTIN_VARIABLE, None)   # one the shell set: Fast DDS's own built-in transports
    return env


def release_domains() -> None:
    """Free every domain ros_env claimed (after a test, its processes stopped), once what they
    left in shared memory is removed (remove_left_behind)."""
    remove_left_behind()
    while _claims:
        _claims.pop()[0].release()


def remove_left_behind() -> None:
    """Remove the Fast DDS shared-memory files the processes of this test's domains left in
    /dev/shm, as `nbc run`'s supervisor does for a run: each domain's ports and the segments
    made since it was claimed, where no live process holds the lock. A process killed with
    SIGKILL leaves its own, and a port of a dead process is made again by the others' sends
    to it until discovery drops it (the tests of shm_env(), and a test process's own
    participant where another of its tests set the environment otherwise)."""
    from neural_block_control.app.supervisor import clean_since

    for claim, since in _claims:
        clean_since(since, claim.domain)


def node_argv(executable: str, name: str, *params: str, files: Sequence[Path] = PAPER_FILES) -> list[str]:
    """argv of one of the package's executables with the paper's parameter files."""
    argv = [str(find_executable("neural_block_control", executable)), "--ros-args", "-r", f"__node:={name}"]
    for f in files:
        argv += ["--params-file", str(f)]
    for p in params:
        argv += ["-p", p]
    return argv


def drive_argv(port: int, files: Sequence[Path], *options: str) -> list[str]:
    """argv of the drive emulator on `port` with parameter files and its fault options."""
    argv = [str(find_executable("neural_block_control", "drive_emulator")), "--port", str(port), *options]
    for f in files:
        argv += ["--params-file", str(f)]
    return argv


class Processes:
    """Processes of one test; stop_all() ends those still running, by pid (SIGINT, then
    SIGKILL of their own process group)."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.procs: list[tuple[subprocess.Popen, Path]] = []

    def start(self, argv: Sequence[str], env: dict[str, str], name: str) -> subprocess.Popen:
        log = self.logs / f"{name}.log"
        with open(log, "wb") as handle:
            proc = subprocess.Popen(list(argv), env=env, stdout=handle, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True, cwd=ROOT)
        self.procs.append((proc, log))
        return proc

    def output(self, proc: subprocess.Popen) -> str:
        return next(log for p, log in self.procs if p is proc).read_text(errors="replace")

    def wait_for_output(self, proc: subprocess.Popen, text: str = "", timeout: float = 30.0) -> str:
        """Until `proc`'s output holds `text` ("": any line), it exits, or `timeout` s pass;
        its output then (the caller asserts on it)."""
        deadline = time.monotonic() + timeout
        while True:
            out = self.output(proc)
            if (out and text in out) or proc.poll() is not None or time.monotonic() >= deadline:
                return out
            time.sleep(0.02)

    def stop_all(self) -> None:
        for proc, _ in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 3.0
        for proc, _ in self.procs:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)


class Probe:
    """An rclpy node in the test process, in the test's domain, for graph queries."""

    def __init__(self, env: dict[str, str]) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        take_participant_env(env)   # (kept: later participants of this process share them)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("test_probe", context=self.context, start_parameter_services=False)

    def wait_for_nodes(self, names: Sequence[str], timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if set(names) <= set(self.node.get_node_names()):
                return
            time.sleep(0.05)
        raise TimeoutError(f"nodes {sorted(set(names) - set(self.node.get_node_names()))} did not appear")

    def subscriptions(self, node: str) -> set[str]:
        return {name for name, _ in self.node.get_subscriber_names_and_types_by_node(node, "/")}

    def publications(self, node: str) -> set[str]:
        return {name for name, _ in self.node.get_publisher_names_and_types_by_node(node, "/")}

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def nbc(*args: str, env: dict[str, str] | None = None, timeout: float = 300.0, cwd: Path | None = None
        ) -> subprocess.CompletedProcess:
    """`python -m neural_block_control ARGS` (the tests' one way to run the command line) in its
    own process group, stopped by pid if it overruns; `env` None: this process's."""
    proc = subprocess.Popen([sys.executable, "-m", "neural_block_control", *args], env=env, cwd=cwd or ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # nbc stops its nodes on SIGINT
        try:
            out, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
        raise AssertionError(f"nbc {' '.join(args)} did not finish in {timeout} s:\n{out}\n{err}")
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def read_csv(path: Path) -> dict[str, Any]:
    import csv

    import numpy as np

    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    return {key: np.array([float(r[key]) if r[key] != "" else np.nan for r in rows]) for key in rows[0]}


def iter_lines(text: str) -> Iterator[str]:
    yield from text.splitlines()


def counts_in_log(text: str) -> dict[str, int]:
    """The plant's end-of-run counts line: 'plant_sim: steps 1200, ..., refused_future 1; safety ...'."""
    line = next(line for line in text.splitlines() if "plant_sim: steps " in line)
    body = line.split("plant_sim: ", 1)[1].split(";")[0]
    return {key: int(value) for key, value in (item.rsplit(" ", 1) for item in body.split(", "))}


def safety_exits(plant_log: str) -> list[str]:
    """The lines of a bridge's log where its safety layer left `active` (the reason follows
    the arrow: "safety: active -> damping: watchdog: ...")."""
    return [line for line in plant_log.splitlines() if "safety: active -> " in line]


def host_stall(exits: list[str], silent: Sequence[str] = ()) -> bool:
    """Whether a run's first exit from `active` is its watchdog naming a controller that the
    test never silences (not in `silent`): a stall of the host longer than the watchdog's span
    (10 periods, 25 ms at 400 Hz) silenced it, and the bridge rightly latched damping."""
    if not exits or "active -> damping: watchdog: no valid command" not in exits[0]:
        return False
    return not any(f"from {joint} " in exits[0] for joint in silent)


def middleware_teardown_hang(log: str) -> bool:
    """Whether a node's log shows it hung in rclpy's teardown after its work was done: its
    CPU summary (the last line main_for logs before the teardown), then the traceback that
    loop/teardown.py dumps when the teardown has not returned within TEARDOWN_DUMP_S, whose
    innermost frame is in rclpy (destroying the node or the context), not in this package."""
    summary = log.rfind(" samples, CPU ") if " samples, CPU " in log else log.rfind(" windows, CPU ")
    dump = log.find("Timeout (0:00:0")
    if summary < 0 or dump < summary:
        return False
    frames = [line.strip() for line in log[dump:].splitlines() if line.strip().startswith("File ")]
    return bool(frames) and "/rclpy/" in frames[0] and frames[0].endswith(("in destroy_node", "in try_shutdown",
                                                                            "in shutdown", "in destroy"))
