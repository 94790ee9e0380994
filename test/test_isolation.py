"""What keeps `nbc run` to itself (app/isolation.py, app/supervisor.py; ROS-free): its
environment, its domain, its output folder, its children and their shared memory."""
from __future__ import annotations

import fcntl
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from neural_block_control.app import isolation, supervisor
from neural_block_control.app.isolation import OutputError

from ros_helpers import nbc


# ------------------------------------------------------------------------------ environment
ROUTING = {"ROS_DISCOVERY_SERVER": "127.0.0.1:11811", "ROS_STATIC_PEERS": "192.0.2.1", "ROS_SUPER_CLIENT": "TRUE",
           "ROS_LOCALHOST_ONLY": "0", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
           "FASTDDS_DEFAULT_PROFILES_FILE": "/x.xml", "FASTRTPS_DEFAULT_PROFILES_FILE": "/y.xml",
           "FASTDDS_ENVIRONMENT_FILE": "/z.json", "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp",
           "CYCLONEDDS_URI": "file:///c.xml", "ZENOH_ROUTER_CONFIG_URI": "/r.json5",
           "RMW_ZENOH_CONFIG": "x", "NDDS_DISCOVERY_PEERS": "udpv4://192.0.2.2"}


def test_every_variable_that_routes_dds_off_the_machine_is_removed():
    env, removed = isolation.isolated_env(7, {**ROUTING, "PATH": "/bin", "HOME": "/root"})
    assert removed == sorted(ROUTING)
    assert not set(ROUTING) - {"ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE"} & set(env)
    # the package's own profile instead of the one given (a heartbeat every 0.1 s, UDPv4 on
    # 127.0.0.1 without shared memory), applied as it is: rmw_fastrtps's LOCALHOST range
    # would add shared memory to it
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT" and env["ROS_DOMAIN_ID"] == "7"
    assert env["SKIP_DEFAULT_XML_FILE"] == "1"  # no DEFAULT_FASTRTPS_PROFILES.xml from OUT
    profile = Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"])
    assert profile == isolation.loop_profile() and profile.is_file()
    text = profile.read_text()
    assert "<heartbeatPeriod>" in text and "<nanosec>100000000</nanosec>" in text
    assert "<useBuiltinTransports>false</useBuiltinTransports>" in text and "<type>UDPv4</type>" in text
    assert "SHM" not in text.split("-->", 1)[1]
    assert env["PATH"] == "/bin" and env["HOME"] == "/root"


def test_a_variable_is_kept_when_asked_for_and_the_network_when_allowed():
    env, removed = isolation.isolated_env(7, dict(ROUTING), keep=["FASTDDS_DEFAULT_PROFILES_FILE"])
    assert env["FASTDDS_DEFAULT_PROFILES_FILE"] == "/x.xml" and "FASTDDS_DEFAULT_PROFILES_FILE" not in removed
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in env   # one's own profile kept: not ours beside it
    env, _ = isolation.isolated_env(7, {"PATH": "/bin"}, keep=["FASTRTPS_DEFAULT_PROFILES_FILE"])
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(isolation.loop_profile())   # nothing to keep: ours
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    env, _ = isolation.isolated_env(7, dict(ROUTING), keep=["FASTRTPS_DEFAULT_PROFILES_FILE"])
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"   # one's own profile: rmw's localhost range
    env, removed = isolation.isolated_env(7, dict(ROUTING), allow_network=True)
    for name in isolation.DISCOVERY_VARIABLES:
        assert env[name] == ROUTING[name] and name not in removed
    assert "RMW_IMPLEMENTATION" in removed and "RMW_IMPLEMENTATION" not in env
    # the discovery range the environment's: the profile without the localhost transport
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(isolation.network_profile())
    env, _ = isolation.isolated_env(7, dict(ROUTING), keep=["ROS_AUTOMATIC_DISCOVERY_RANGE"])
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(isolation.network_profile())
    network = isolation.network_profile().read_text()
    assert "<heartbeatPeriod>" in network and "Transport" not in network.split("-->", 1)[1]


def test_a_clean_environment_reports_nothing_removed():
    _, removed = isolation.isolated_env(3, {"PATH": "/bin", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    assert removed == []


# ------------------------------------------------------------------------------ domain
@pytest.mark.parametrize("domain", [1, 50, 101, 215, 232])
def test_valid_domains_are_accepted(domain):
    isolation.check_domain(domain)


@pytest.mark.parametrize("domain", [-1, 102, 150, 214, 233, 300])
def test_out_of_range_domains_are_refused(domain):
    with pytest.raises(ValueError, match="1-101 or 215-232"):
        isolation.check_domain(domain)


def test_domain_0_needs_an_explicit_option():
    with pytest.raises(ValueError, match="default ROS domain"):
        isolation.check_domain(0)
    isolation.check_domain(0, allow_zero=True)


def test_a_bound_port_of_the_domain_makes_it_in_use():
    domain = isolation.free_domain_id(seed=os.getpid() * 7)
    port = isolation.domain_ports(domain)[123]  # any participant's port, not only the first's
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        assert f"port {port}" in isolation.domain_in_use(domain)
        with pytest.raises(ValueError, match="in use"):
            isolation.claim_domain(domain)
    assert isolation.domain_in_use(domain) == ""


def test_a_claimed_domain_cannot_be_claimed_twice_and_is_skipped():
    first = isolation.claim_domain(None, seed=os.getpid() * 11)
    try:
        assert isolation.domain_in_use(first.domain) == "another nbc run holds it"
        with pytest.raises(ValueError, match="another nbc run holds it"):
            isolation.claim_domain(first.domain)
        second = isolation.claim_domain(None, seed=first.domain - 1)  # would start at first.domain
        assert second.domain != first.domain
        second.release()
    finally:
        first.release()
    isolation.claim_domain(first.domain).release()


# ------------------------------------------------------------------------------ output folder
def test_an_out_that_is_a_file_is_one_clear_error(tmp_path):
    path = tmp_path / "file"
    path.write_text("x")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        isolation.prepare_out(path)
    with pytest.raises(OutputError, match="a part of the path is a file"):
        isolation.prepare_out(path / "below")


@pytest.fixture
def mount_tmpfs(tmp_path):
    """mount(8) of a small tmpfs (root, as on this machine and in CI); skipped where mounting
    is not permitted."""
    mounted = []

    def mount(options: str) -> Path:
        point = tmp_path / f"mnt{len(mounted)}"
        point.mkdir()
        result = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(point)],
                                capture_output=True, text=True)
        if result.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {result.stderr.strip()}")
        mounted.append(point)
        return point

    yield mount
    for point in mounted:
        subprocess.run(["umount", str(point)], capture_output=True)


def test_a_read_only_out_is_one_clear_error(mount_tmpfs):
    point = mount_tmpfs("size=1m,ro")
    with pytest.raises(OutputError, match="read-only file system"):
        isolation.prepare_out(point / "out")


def test_a_full_disk_is_one_clear_error(mount_tmpfs):
    point = mount_tmpfs("size=64k")
    with pytest.raises(OutputError, match="no space left on the device"):
        isolation.prepare_out(point / "out")


@pytest.mark.slow
@pytest.mark.parametrize("args,message", [
    (["--domain-id", "300"], "--domain-id 300: must be 1-101 or 215-232"),
    (["--domain-id", "0"], "default ROS domain"),
    (["--timeout", "1e9"], "at most 86400"),
    (["--timeout", "0"], "must be > 0"),
])
def test_nbc_run_refuses_bad_isolation_options_before_anything(tmp_path, args, message):
    out = tmp_path / "never"
    result = nbc("run", "--controller", "pid", "--out", str(out), *args, timeout=60)
    assert result.returncode == 2 and message in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert not out.exists()


@pytest.mark.slow
def test_nbc_run_into_a_file_is_one_line(tmp_path):
    path = tmp_path / "file"
    path.write_text("x")
    result = nbc("run", "--controller", "pid", "--out", str(path), timeout=60)
    assert result.returncode == 2 and "is a file, not a folder" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


# ------------------------------------------------------------------------------ shared memory
def fake_segment(shm: Path, base: str, lock: bool = False):
    (shm / base).write_bytes(b"\0" * 64)
    handle = open(shm / f"{base}_el", "ab")
    if lock:  # as Fast DDS does while the owner lives
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    return handle


def test_only_dead_owners_files_of_the_run_are_removed(tmp_path):
    shm = tmp_path
    domain = 20
    port = isolation.domain_ports(domain)[11]
    other_port = isolation.domain_ports(domain + 1)[11]
    handles = [fake_segment(shm, "fastrtps_0123456789abcdef"),          # the run's, owner dead
               fake_segment(shm, "fastrtps_fedcba9876543210", lock=True),  # the run's, owner alive
               fake_segment(shm, "fastrtps_aaaaaaaaaaaaaaaa"),          # not the run's
               fake_segment(shm, f"fastrtps_port{port}"),               # the run's domain, dead
               fake_segment(shm, f"fastrtps_port{other_port}")]         # another domain
    (shm / f"sem.fastrtps_port{port}_mutex").write_bytes(b"\0")
    removed = supervisor.clean({"fastrtps_0123456789abcdef", "fastrtps_fedcba9876543210"}, domain, shm)
    assert sorted(removed) == sorted(["fastrtps_0123456789abcdef", "fastrtps_0123456789abcdef_el",
                                      f"fastrtps_port{port}", f"fastrtps_port{port}_el",
                                      f"sem.fastrtps_port{port}_mutex"])
    assert (shm / "fastrtps_fedcba9876543210").exists() and (shm / "fastrtps_aaaaaaaaaaaaaaaa").exists()
    assert (shm / f"fastrtps_port{other_port}").exists()
    for handle in handles:
        handle.close()


@pytest.mark.wallclock
@pytest.mark.slow   # starts processes and waits for them
def test_the_supervisor_kills_the_children_when_the_runner_is_gone(tmp_path):
    """The pipe closes (the runner died): a child that ignores its parent-death SIGTERM is
    killed with SIGKILL, by its own process group."""
    child = subprocess.Popen([sys.executable, "-c", "import signal,time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                              "time.sleep(60)"], start_new_session=True)
    try:
        read, write = os.pipe()
        os.write(write, f"{child.pid} {supervisor.start_time(child.pid)}\n".encode())
        os.close(write)
        with os.fdopen(read, "rb") as stream:
            start = time.monotonic()
            result = supervisor.supervise(os.getpid(), None, stream, shm_dir=tmp_path)
        assert result["killed"] == [child.pid]
        assert child.wait(5) == -signal.SIGKILL and time.monotonic() - start < 3.0
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()


@pytest.mark.wallclock
@pytest.mark.slow   # starts processes and waits for them
def test_the_supervisor_sees_a_segment_made_after_its_maker_settled(tmp_path, monkeypatch):
    """A segment mapped later than SETTLED_AFTER_S (a participant that started late on a
    loaded machine) is seen when the directory's names change, and removed after its maker
    died, though the supervisor's slow reads would not have come before that death."""
    monkeypatch.setattr(supervisor, "SNAPSHOT_S", 0.1)
    monkeypatch.setattr(supervisor, "SETTLED_AFTER_S", 0.2)
    monkeypatch.setattr(supervisor, "SETTLED_SNAPSHOT_S", 600.0)
    segment = tmp_path / "fastrtps_0123456789abcdef"
    child = subprocess.Popen([sys.executable, "-c",
                              "import mmap,sys,time\nsys.stdin.readline()\n"
                              f"f = open({str(segment)!r}, 'w+b'); f.write(bytes(4096)); f.flush()\n"
                              "m = mmap.mmap(f.fileno(), 4096)\nprint('mapped', flush=True)\ntime.sleep(60)\n"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, start_new_session=True)
    read, write = os.pipe()
    result: dict = {}
    try:
        os.write(write, f"{child.pid} {supervisor.start_time(child.pid)}\n".encode())
        with os.fdopen(read, "rb") as stream:
            thread = threading.Thread(target=lambda: result.update(
                supervisor.supervise(os.getpid(), None, stream, shm_dir=tmp_path)))
            thread.start()
            time.sleep(0.5)  # settled: the slow reads only
            child.stdin.write("go\n")
            child.stdin.flush()
            assert child.stdout.readline().strip() == "mapped"
            time.sleep(2 * supervisor.SNAPSHOT_S + 0.2)
            os.killpg(child.pid, signal.SIGKILL)
            child.wait(5)
            os.close(write)
            write = -1
            thread.join(30)
    finally:
        if write >= 0:
            os.close(write)
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()
    assert segment.name in result["removed"] and not segment.exists()


@pytest.mark.wallclock
def test_the_supervisor_also_removes_what_was_made_during_the_run_and_nothing_older(tmp_path, monkeypatch):
    """The fallback: a dead segment made while the run ran, which no read of a child's maps
    saw, is removed (and reported as unseen); one made before the run, one whose lock a
    live process holds, and a port (of no domain of the run's) are kept."""
    monkeypatch.setattr(supervisor, "START_MARGIN_S", 0.0)
    monkeypatch.setattr(supervisor, "SETTLED_FILE_S", 0.0)
    older, made, held = "fastrtps_00000000000000aa", "fastrtps_00000000000000bb", "fastrtps_00000000000000cc"
    handles = [fake_segment(tmp_path, older)]
    time.sleep(0.05)
    read, write = os.pipe()
    result: dict = {}
    with os.fdopen(read, "rb") as stream:
        thread = threading.Thread(target=lambda: result.update(
            supervisor.supervise(os.getpid(), None, stream, shm_dir=tmp_path)))
        thread.start()
        time.sleep(0.05)
        handles += [fake_segment(tmp_path, made), fake_segment(tmp_path, held, lock=True),
                    fake_segment(tmp_path, "fastrtps_port7777")]
        time.sleep(0.05)
        os.close(write)
        thread.join(30)
    for handle in handles:
        handle.close()
    assert result["unseen"] == [made, held]
    assert not (tmp_path / made).exists() and f"{made}_el" in result["removed"]
    assert (tmp_path / older).exists() and (tmp_path / held).exists() and result["left"] == [held]
    assert (tmp_path / "fastrtps_port7777").exists()


@pytest.mark.wallclock
@pytest.mark.slow   # starts processes and waits for them
def test_a_child_dies_with_its_parent_even_on_sigkill():
    """The exec wrapper's parent-death signal: SIGKILL of the parent ends the child at once."""
    parent = subprocess.Popen([sys.executable, "-c",
                               "import subprocess,sys,time\n"
                               "from neural_block_control.app.isolation import with_parent_death_signal\n"
                               "child = subprocess.Popen(with_parent_death_signal(['sleep', '60']))\n"
                               "print(child.pid, flush=True)\ntime.sleep(60)\n"],
                              stdout=subprocess.PIPE, text=True, start_new_session=True)
    child = int(parent.stdout.readline())
    time.sleep(0.3)  # the wrapper has exec'd sleep
    assert Path(f"/proc/{child}/cmdline").read_bytes().startswith(b"sleep")
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 1.0
    while supervisor.start_time(child) is not None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert supervisor.start_time(child) is None  # gone, or a zombie waiting for its reaper
