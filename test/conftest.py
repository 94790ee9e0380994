"""Shared set-up of the test suite: its two layers, and the helpers' folder on sys.path.

- The unit layer (no marker): no rclpy, no processes, milliseconds per test. `make
  test-fast` runs it: `pytest -m "not ros and not slow"`, without collecting
  test_codec_fuzz.py (all slow) or loading hypothesis's plugin.
- `ros`: starts nodes as processes over real DDS or uses rclpy in the test process. Each test
  runs in its own ROS_DOMAIN_ID with `nbc run`'s transport, UDPv4 on 127.0.0.1 (ros_helpers.ros_env,
  which holds the domain's lock until the test ends, so tests run side by side never share one)
  and stops what it started by pid. `make test` runs two of them at a time, a module to a worker.
- `timing` (with `ros`): the verdict depends on the host keeping up: a realtime loop at its
  period (SCHED_FIFO, a watchdog, a drive's deadline) or a wall-clock bound. These run one at a
  time after the others: beside another test they would measure its load, and a SCHED_FIFO
  loop would take the other test's core.
- `slow`: no ROS, but whole experiments (also a short one, where the test judges what the
  in-process runner did: the parts it joins are the unit layer's; a run that is only data
  for the part under test, a module fixture's, is not), reports with
  figures, the command line, other processes started and waited for (a fresh interpreter,
  the supervisor's children), or a wall clock waited for (a drive served over loopback until
  its watchdog trips).
- `wallclock` (without `ros`): judged on, or sequenced by, the wall clock within a second or
  two (a watchdog, a teardown's deadline, a process's exit in time). The other tests without
  ROS run in the idle scheduling class beside the `timing` phase, on the cores its realtime
  loops leave; these run with the ROS phase instead, where a core is theirs in turn.

`make test` runs everything. Every test writes under its `tmp_path`, never into the tree.
"""
from __future__ import annotations

import gc
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:  # ros_helpers, bag_helpers
    sys.path.insert(0, str(HERE))

ROOT = HERE.parent


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "ros: starts ROS nodes or uses rclpy (the ROS layer)")
    config.addinivalue_line("markers", "timing: a ROS test judged on the host keeping a realtime period or a "
                                       "wall-clock bound: run one at a time, beside no other test")
    config.addinivalue_line("markers", "wallclock: without ROS, but judged on or sequenced by the wall clock: "
                                          "not run in the idle class beside the timing phase")
    config.addinivalue_line("markers", "slow: a whole experiment (also through the in-process runner), report, CLI "
                                     "run, other process or wall-clock wait, without ROS")


def pytest_collection_finish(session: pytest.Session) -> None:
    """What collection made (the modules, the test items, the parsed parameter files) is kept
    for the whole run: moved out of the collector's reach, so that its full collections do not
    walk it again and again (about 0.4 s of the unit layer's 15 s in one process)."""
    gc.freeze()


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The source tree (read-only for tests)."""
    return ROOT


@pytest.fixture(autouse=True)
def _release_ros_domains():
    """The ROS domains a test claimed (ros_helpers.ros_env) are free again after it, once its
    processes are stopped (this fixture is set up first, so torn down last)."""
    yield
    helpers = sys.modules.get("ros_helpers")   # never imported by the unit layer
    if helpers is not None:
        helpers.release_domains()


@pytest.fixture
def procs(tmp_path: Path):
    """The ROS processes of one test (ros_helpers.Processes, logs in tmp_path), stopped at
    its end by their own pids."""
    from ros_helpers import Processes

    processes = Processes(tmp_path)
    try:
        yield processes
    finally:
        processes.stop_all()
