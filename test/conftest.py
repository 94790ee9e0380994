"""Shared set-up of the test suite: its two layers, and the helpers' folder on sys.path.

- The unit layer (no marker): no rclpy, no processes, milliseconds per test. `make
  test-fast` runs it: `pytest -m "not ros and not slow"`.
- `ros`: starts nodes as processes over real DDS or uses rclpy in the test process. Each test
  runs in its own ROS_DOMAIN_ID with localhost-only, UDPv4-only discovery (ros_helpers.ros_env)
  and stops what it started by pid.
- `slow`: no ROS, but whole experiments, reports with figures, the command line or other
  processes started and waited for (a fresh interpreter, the supervisor's children).

`make test` runs everything. Every test writes under its `tmp_path`, never into the tree.
"""
from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:  # ros_helpers, bag_helpers
    sys.path.insert(0, str(HERE))

ROOT = HERE.parent


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "ros: starts ROS nodes or uses rclpy (the ROS layer)")
    config.addinivalue_line("markers", "slow: a whole experiment, report, CLI run or other process, without ROS")
    _hypothesis_outside_the_tree(config)


def _hypothesis_outside_the_tree(config: pytest.Config) -> None:
    """hypothesis (test_codec_fuzz.py) keeps files in ./.hypothesis by default: a temporary
    directory instead, removed at the end of the session."""
    try:
        from hypothesis.configuration import set_hypothesis_home_dir
    except ImportError:
        return
    home = tempfile.mkdtemp(prefix="nbc-hypothesis-")
    set_hypothesis_home_dir(home)
    config.add_cleanup(lambda: shutil.rmtree(home, ignore_errors=True))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The source tree (read-only for tests)."""
    return ROOT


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
