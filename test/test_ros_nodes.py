"""The nodes as processes: graph introspection, parameter validation, clean shutdown."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from neural_block_control.app import launch_file
from neural_block_control.app.runner import RunOptions, compose_run, launch_arguments
from neural_block_control.params import files as cfg
from ros_helpers import CONFIG, PAPER_FILES, Probe, node_argv, ros_env

pytestmark = pytest.mark.ros

CT_FILES = [CONFIG / "robots" / "itl_2dof.yaml", CONFIG / "controllers" / "computed_torque.yaml",
            CONFIG / "experiments" / "paper.yaml"]


def test_a_joint_controller_subscribes_only_to_its_own_joint(procs):
    env = ros_env()
    for joint in ("shoulder", "elbow"):
        procs.start(node_argv("joint_controller", f"{joint}_controller", "use_sim_time:=true"), env,
                    f"{joint}_controller")
    probe = Probe(env)
    try:
        probe.wait_for_nodes(["shoulder_controller", "elbow_controller"])
        deadline = time.monotonic() + 10
        # the node's endpoints arrive after the node, one by one (a loaded host: seconds apart)
        expected = {j: {f"/{j}/state", f"/{j}/reference", "/clock", "/plant_sim/safety_state"}
                    for j in ("shoulder", "elbow")}
        published = {j: {f"/{j}/effort_command", f"/{j}/controller_signals"} for j in ("shoulder", "elbow")}
        while time.monotonic() < deadline:
            subs = {j: probe.subscriptions(f"{j}_controller") for j in ("shoulder", "elbow")}
            pubs = {j: probe.publications(f"{j}_controller") for j in ("shoulder", "elbow")}
            if all(expected[j] <= subs[j] and published[j] <= pubs[j] for j in subs):
                break
            time.sleep(0.05)
        for joint, other in (("shoulder", "elbow"), ("elbow", "shoulder")):
            # beside its own joint's topics only the bridge's safety state (no other joint's data)
            assert subs[joint] <= {f"/{joint}/state", f"/{joint}/reference", "/clock", "/parameter_events",
                                   "/plant_sim/safety_state"}
            assert expected[joint] <= subs[joint]
            assert published[joint] <= pubs[joint]
            assert not any(other in topic for topic in subs[joint] | pubs[joint])
    finally:
        probe.close()


BAD_PARAMETERS = [
    ("joint_controller", "shoulder_controller", ["tau_max:=-1.0"], PAPER_FILES, "tau_max"),
    ("joint_controller", "shoulder_controller", ["controller_type:=lqr"], PAPER_FILES, "controller_type"),
    ("joint_controller", "shoulder_controller", ["k2:=1"], PAPER_FILES, "k2"),
    ("joint_controller", "joint_controller", [], PAPER_FILES, "joint"),  # no section: joint empty
    ("reference_generator", "shoulder_reference", ["duration:=0.0"], PAPER_FILES, "duration"),
    ("plant_sim", "plant_sim", ["substeps:=0"], PAPER_FILES, "substeps"),
    ("plant_sim", "plant_sim", ["shoulder.mass:=-3.0"], PAPER_FILES, "shoulder.mass"),
    ("computed_torque_controller", "computed_torque_controller", ["kp:=[1.0]"], CT_FILES, "kp"),
]


def test_a_bad_parameter_exits_2_and_names_the_key(procs):
    env = ros_env()
    started = [(procs.start(node_argv(exe, name, *params, files=files), env, f"bad{i}"), key, params)
               for i, (exe, name, params, files, key) in enumerate(BAD_PARAMETERS)]
    for proc, key, params in started:
        code = proc.wait(timeout=60)
        text = procs.output(proc)
        assert code == 2, (params, text)
        assert f"parameter {key}" in text or f"{key} " in text or f"{key} =" in text, (key, text)
        assert any(word in text for word in ("not allowed", "must", "needs")), text


def test_a_window_too_short_for_its_publish_period_exits_2(procs, tmp_path):
    """A window published every M samples must cover M + 2 more samples. (A node-specific
    value from a parameter file beats `-p`, which applies to every node as /** does: so the
    override is a file of its own, appended last.)"""
    override = tmp_path / "short_window.yaml"
    override.write_text("shoulder_reference:\n  ros__parameters:\n    publish_period: 50\n"
                        "    preview_points: 52\n")
    proc = procs.start(node_argv("reference_generator", "shoulder_reference",
                                 files=[*PAPER_FILES, override]), ros_env(), "short_window")
    assert proc.wait(timeout=60) == 2
    text = procs.output(proc)
    assert "preview_points = 52" in text and "publish_period = 50" in text and "at least" in text, text


NODES = [
    ("plant_sim", "plant_sim", [], PAPER_FILES),
    ("joint_controller", "shoulder_controller", ["use_sim_time:=true"], PAPER_FILES),
    ("reference_generator", "shoulder_reference", ["use_sim_time:=true"], PAPER_FILES),
    ("computed_torque_controller", "computed_torque_controller", ["use_sim_time:=true"], CT_FILES),
]


@pytest.mark.timing
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_every_node_exits_within_2_s_of_the_signal(procs, signum, tmp_path):
    """Each node idles (the plant waits for its controllers), then gets the signal."""
    env = ros_env()
    started = [(exe, procs.start(node_argv(exe, name, *params, files=files), env, exe))
               for exe, name, params, files in NODES]
    probe = Probe(env)
    try:
        probe.wait_for_nodes([name for _, name, _, _ in NODES])
    finally:
        probe.close()
    time.sleep(0.3)
    times = {}
    for exe, proc in started:
        t0 = time.monotonic()
        proc.send_signal(signum)
        code = proc.wait(timeout=10)
        times[exe] = time.monotonic() - t0
        assert code == 0, (exe, procs.output(proc))
    print(f"\nexit after {signal.Signals(signum).name}: " + ", ".join(f"{k} {v:.3f} s" for k, v in times.items()))
    (tmp_path / "exit_times.json").write_text(json.dumps(times))
    assert all(t < 2.0 for t in times.values()), times


def _policies(pid: int) -> set[int]:
    import os

    return {os.sched_getscheduler(int(tid)) for tid in os.listdir(f"/proc/{pid}/task")}


@pytest.mark.timing
@pytest.mark.parametrize("executable, name, ready", [("joint_controller", "shoulder_controller", "controller of joint"),
                                                     ("reference_generator", "shoulder_reference", "reference of joint")])
@pytest.mark.parametrize("mode, priority", [("realtime", 10), ("realtime", 0), ("lockstep", 10)])
def test_a_realtime_loop_node_runs_every_thread_at_its_thread_priority(procs, executable, name, ready, mode, priority):
    """SCHED_FIFO for every thread (rclpy's and Fast DDS's) in realtime only, of a controller
    and of a reference generator (its windows are in the realtime loop's chain); where the
    machine does not permit it the node says so and keeps the default scheduler."""
    import os

    proc = procs.start(node_argv(executable, name, f"mode:={mode}", f"thread_priority:={priority}"),
                       ros_env(), f"prio_{executable}_{mode}_{priority}")
    deadline = time.monotonic() + 30
    text = ""
    while time.monotonic() < deadline and ready not in text:
        time.sleep(0.1)
        text = procs.output(proc)
    time.sleep(0.5)
    text = procs.output(proc)
    policies = _policies(proc.pid)
    if mode == "realtime" and priority > 0:
        if "not permitted" in text:
            pytest.skip("SCHED_FIFO is not permitted on this machine (the warning was given)")
        assert "SCHED_FIFO priority 10" in text, text
        assert policies == {os.SCHED_FIFO}, policies
        assert os.sched_getparam(proc.pid).sched_priority == 10
    else:
        assert policies == {os.SCHED_OTHER}, policies


_PRECEDENCE = r"""
import sys
import rclpy
from rclpy.context import Context
from rclpy.node import Node

for files in sys.argv[1:]:
    context = Context()
    args = ["probe", "--ros-args"] + [a for f in files.split(",") for a in ("--params-file", f)]
    rclpy.init(args=args, context=context)
    node = Node("probe", context=context)
    print(node.declare_parameter("x", 0).value)
    node.destroy_node()
    rclpy.shutdown(context=context)
"""


def test_rclpy_resolves_wildcard_and_node_entries_in_the_order_they_first_appear(tmp_path):
    """The rule docs/ros_interface.md ("Parameters") states: rclpy lets whichever of a node's
    own entry and `/**` first appears later win, where compose (and rclcpp) let the node's own
    win; config/wildcards_first.yaml first, which every launched node takes, makes rclpy do so
    too. Should rclpy change, the file and its docs must be looked at again."""
    def write(name: str, text: str) -> str:
        path = tmp_path / name
        path.write_text(text)
        return str(path)

    node = write("node.yaml", "probe:\n  ros__parameters:\n    x: 1\n")
    wild = write("wild.yaml", "/**:\n  ros__parameters:\n    x: 2\n")
    node_first = write("node_first.yaml", "probe:\n  ros__parameters:\n    x: 3\n/**:\n  ros__parameters:\n    x: 4\n")
    wild_first = write("wild_first.yaml", "/**:\n  ros__parameters:\n    x: 5\nprobe:\n  ros__parameters:\n    x: 6\n")
    order = str(CONFIG.parent / launch_file.WILDCARDS_FIRST)
    cases = [f"{node},{wild}", f"{wild},{node}", node_first, wild_first,
             f"{order},{node},{wild}", f"{order},{node_first}"]
    result = subprocess.run([sys.executable, "-c", _PRECEDENCE, *cases], env=ros_env(), capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["2", "1", "4", "6", "1", "3"]


def test_a_launched_plant_takes_its_own_duration_over_a_wildcard_one_as_compose_does(procs, tmp_path):
    """`--set /**.duration=5` on the paper experiment, whose file sets plant_sim.duration = 20:
    compose gives the plant 20 s (its own entry wins), and so must the plant started from the
    launch file with the run's parameters.yaml. It ran 5 s before every node took
    config/wildcards_first.yaml first, and the run, expecting 8000 samples, failed at its end."""
    exp = compose_run(RunOptions(experiment="paper", controller="neural", overrides=["/**.duration=5"]))
    assert exp.steps == 8000 and exp.references["shoulder"]["duration"] == 5   # /** reaches the others
    parameters = tmp_path / "parameters.yaml"
    parameters.write_text(cfg.dump(exp.params))
    plant = next(s for s in launch_file.load(CONFIG.parent / "launch" / "paper_experiment.launch.yaml",
                                             launch_arguments(exp, "lockstep"), params_dir=tmp_path)
                 if s.name == "plant_sim")
    proc = procs.start([*plant.argv, "--params-file", str(parameters)], ros_env(), "plant_sim")
    out = procs.wait_for_output(proc, " steps (")
    assert "8000 steps (20.0 s)" in out, out


def udp_bound_addresses(pid: int) -> set[str]:
    """The local IPv4 addresses of the UDP sockets process `pid` holds (/proc/net/udp)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    bound = set()
    for line in Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            address = fields[1].split(":")[0]
            bound.add(".".join(str(int(address[i:i + 2], 16)) for i in (6, 4, 2, 0)))
    return bound


def test_a_node_with_the_runs_transport_maps_no_shared_memory(procs):
    """With `nbc run`'s profile (ros_env) a node's participant maps no Fast DDS shared-memory
    file, where under rmw's LOCALHOST range (shm_env) it does: the transport the profile
    gives is the one the middleware uses (docs/hardware_bridge.md, "A participant killed
    beside a running loop"). Its UDP sockets are bound to 127.0.0.1 alone: without the
    profile's interface whitelist Fast DDS bound them to 0.0.0.0 and to each interface."""
    import ros_helpers
    from neural_block_control.app.supervisor import mapped_segments

    mapped, bound = {}, {}
    for label, env in (("profile", ros_env()), ("shm", ros_helpers.shm_env())):
        proc = procs.start(node_argv("joint_controller", "shoulder_controller"), env, f"controller_{label}")
        out = procs.wait_for_output(proc, "controller of joint")
        assert "controller of joint" in out, out
        mapped[label] = mapped_segments(proc.pid)
        bound[label] = udp_bound_addresses(proc.pid)
    assert mapped["profile"] == set() and mapped["shm"], mapped
    assert bound["profile"] == {"127.0.0.1"}, bound


@pytest.mark.timing
def test_a_realtime_bridge_says_when_its_participant_has_shared_memory(procs, tmp_path):
    """plant_sim in realtime: with rmw's LOCALHOST range (which adds shared memory) it warns
    at its start, naming the cause and the fix; with `nbc run`'s profile (UDPv4 on
    127.0.0.1) it does not. With that profile asking for socket buffers twice the host's caps
    it says what the host cuts."""
    import ros_helpers
    from neural_block_control.app.isolation import loop_profile
    from neural_block_control.nodes.transport import host_buffer_limits

    cap = host_buffer_limits()["receiveBufferSize"]
    big = tmp_path / "big_buffers.xml"
    big.write_text(loop_profile().read_text().replace("<receiveBufferSize>4194304<", f"<receiveBufferSize>{2 * cap}<"))
    said = {}
    for label, env in (("shm", ros_helpers.shm_env()), ("profile", ros_env()),
                       ("big", {**ros_env(), "FASTRTPS_DEFAULT_PROFILES_FILE": str(big)})):
        proc = procs.start(node_argv("plant_sim", "plant_sim", "mode:=realtime"), env, f"plant_{label}")
        said[label] = procs.wait_for_output(proc, " steps (")
        assert " steps (" in said[label], said[label]
        proc.send_signal(signal.SIGINT)
        proc.wait(10)
    assert "participant has shared memory: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in said["shm"], said["shm"]
    assert "loop_profile.xml and ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT" in said["shm"]
    assert "shared memory" not in said["profile"], said["profile"]
    assert "cuts the socket buffers" not in said["profile"] + said["shm"]
    assert f"cuts the socket buffers of the bridge's profile: receiveBufferSize {2 * cap} > net.core.rmem_max {cap}" \
        in said["big"], said["big"]


_ANNOUNCER = """
import time, rclpy
rclpy.init()
node = rclpy.create_node("announcer", start_parameter_services=False)
time.sleep(8.0)
"""


def test_what_a_killed_node_leaves_in_shared_memory_is_removed_after_the_test(procs):
    """A node killed with SIGKILL leaves its domain's Fast DDS shared-memory files in /dev/shm;
    the test's clean-up (ros_helpers.remove_left_behind, after every test) removes them, and
    only files no live process holds: a live node's stay. (Shared memory in use: rmw's
    localhost range, as a user's own shell may have it; `nbc run`'s profile has none.)"""
    import ros_helpers
    from neural_block_control.app.isolation import SHM_DIR, domain_ports, shm_ports
    from neural_block_control.app.supervisor import orphaned

    env = ros_helpers.shm_env()
    domain = int(env["ROS_DOMAIN_ID"])
    killed = procs.start(node_argv("joint_controller", "shoulder_controller"), env, "killed")
    live = procs.start(node_argv("joint_controller", "elbow_controller"), env, "live")
    for proc in (killed, live):
        assert "controller of joint" in procs.wait_for_output(proc, "controller of joint"), procs.output(proc)
    ports = lambda: sorted(p for p in shm_ports() if p in domain_ports(domain))   # noqa: E731
    time.sleep(1.0)   # both have found each other (and opened each other's ports)
    held = ports()
    killed.send_signal(signal.SIGKILL)
    killed.wait(5)
    time.sleep(1.0)
    assert orphaned(set(), domain), f"the killed node left nothing: {held}, now {ports()}"
    ros_helpers.remove_left_behind()
    assert orphaned(set(), domain) == []
    left = ports()
    assert left and set(left) < set(held), (held, left)   # the live node's ports stay
    assert all((SHM_DIR / f"fastrtps_port{p}_el").exists() for p in left)


def test_a_participant_of_the_loop_announces_itself_as_its_profile_says(procs):
    """With config/fastdds/loop_profile.xml, as every process of `nbc run` has it, a participant
    announces itself (SPDP DATA(p)) every 0.1 s for its first 3 s, then every 0.5 s: counted
    at the port of the 32nd participant of the domain on localhost, where its announcements go
    (rmw_fastrtps's localhost range: 32 participants). Fast DDS's own timing (5 in the first
    0.5 s, then every 3 s) gives 7, one of them after 3.3 s: the processes of a run found each
    other at the next 3 s announcement."""
    import socket

    from neural_block_control.app.isolation import DOMAIN_GAIN, PORT_BASE

    env = ros_env()
    port = PORT_BASE + DOMAIN_GAIN * int(env["ROS_DOMAIN_ID"]) + 10 + 2 * 31   # metatraffic unicast, id 31
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", port))
        sock.settimeout(0.2)
        procs.start([sys.executable, "-c", _ANNOUNCER], env, "announcer")
        announcements: list[float] = []
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and (not announcements or time.monotonic() < announcements[0] + 5.5):
            try:
                data = sock.recv(65536)
            except socket.timeout:
                continue
            if data.startswith(b"RTPS") and b"\x00\x01\x00\xc2" in data:   # from the SPDP writer
                announcements.append(time.monotonic())
    assert announcements, "no announcement reached the port"
    span = [t for t in announcements if t <= announcements[0] + 5.5]
    late = [t for t in span if t > announcements[0] + 3.3]   # after the first 3 s: every 0.5 s
    print(f"\n{len(span)} announcements in 5.5 s, {len(late)} after the first 3.3 s")
    assert len(span) >= 20, len(span)
    assert len(late) >= 3, len(late)
