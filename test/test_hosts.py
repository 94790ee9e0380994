"""`nbc run --hosts` (app/hosts.py): the plant, each joint's controller and nbc on network
namespaces of their own, DDS over UDPv4 across veth links. Lockstep over the link is the
single-host run to the bit; the namespaces are gone afterwards. Skips where network
namespaces are not permitted (it needs root and iproute2)."""
from __future__ import annotations

import subprocess

import pytest

from neural_block_control.app.hosts import available

from ros_helpers import nbc, ros_env

pytestmark = pytest.mark.ros

OK, WHY = available()


def namespaces() -> set[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


@pytest.mark.skipif(not OK, reason=f"--hosts needs network namespaces: {WHY}")
def test_lockstep_across_hosts_equals_the_single_host_run(tmp_path):
    before = namespaces()
    env = ros_env()
    runs = {}
    for name, extra in (("one", []), ("hosts", ["--hosts"])):
        out = tmp_path / name
        result = nbc("run", "--experiment", "paper", "--controller", "neural", "--mode", "lockstep",
                     "--duration", "0.5", "--no-bag", "--quiet", "--out", str(out), *extra, env=env, timeout=180)
        assert result.returncode == 0, result.stdout + result.stderr
        runs[name] = (out / "trajectory.csv").read_bytes()
    assert runs["hosts"] == runs["one"]
    assert namespaces() == before   # every namespace (and with it every veth) removed


@pytest.mark.skipif(not OK, reason=f"--hosts needs network namespaces: {WHY}")
def test_a_failing_run_across_hosts_leaves_no_namespace(tmp_path):
    before = namespaces()
    # 20 s of lockstep cannot end within a 2 s limit: the run fails on it (a 0.5 s run once did
    # end within 2 s on a fast host, since the processes find each other within 0.4 s)
    result = nbc("run", "--experiment", "paper", "--mode", "lockstep", "--duration", "20", "--no-bag", "--quiet",
                 "--hosts", "--timeout", "2", "--out", str(tmp_path / "x"), env=ros_env(), timeout=120)
    assert result.returncode != 0, result.stdout + result.stderr
    assert namespaces() == before
