"""`nbc run` over real DDS: every node a process, in an isolated domain.

The lockstep loop must reproduce the in-process run (experiment.run_in_process) to 1e-9 rad
at every sample, and two runs must give identical files."""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from neural_block_control.app import isolation, supervisor
from neural_block_control.app.simulate import run_in_process
from neural_block_control.loop.teardown import EXIT_TEARDOWN_HUNG
from neural_block_control.params.experiment import compose

from ros_helpers import (ROOT, Probe, host_stall, in_this_process, middleware_teardown_hang, nbc, read_csv, shm_env,
                         ros_env, safety_exits)
from test_isolation import mount_tmpfs  # noqa: F401  (a fixture)

pytestmark = pytest.mark.ros

DURATION = 1.0


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    """Two 1 s lockstep runs of the paper experiment with the neural controllers."""
    outs = []
    for i in range(2):
        out = tmp_path_factory.mktemp(f"lockstep{i}")
        result = nbc("run", "--experiment", "paper", "--controller", "neural", "--mode", "lockstep",
                     "--duration", str(DURATION), "--out", str(out), "--quiet", env=ros_env())
        assert result.returncode == 0, result.stdout + result.stderr
        outs.append(out)
    return outs


def test_lockstep_equals_the_in_process_run(lockstep_runs):
    exp = compose("paper", "neural", overrides=[f"plant_sim.duration={DURATION}"])
    log, reference_metrics = run_in_process(exp)
    ros = read_csv(lockstep_runs[0] / "trajectory.csv")
    assert ros["time"].size == log.time.size == exp.steps
    for i, joint in enumerate(exp.joints):
        np.testing.assert_allclose(ros[f"{joint}_position"], log.position[:, i], rtol=0, atol=1e-9)
        np.testing.assert_allclose(ros[f"{joint}_effort"], log.effort[:, i], rtol=0, atol=1e-9)
        np.testing.assert_allclose(ros[f"{joint}_reference"], log.reference[:, i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ros[f"{joint}_x1"], log.signals[joint]["x1"], rtol=0, atol=1e-9)
    metrics = json.loads((lockstep_runs[0] / "metrics.json").read_text())
    for joint, figures in reference_metrics["joints"].items():
        for key, value in figures.items():
            assert metrics["joints"][joint][key] == pytest.approx(value, abs=1e-9), (joint, key)


def test_metrics_json_has_the_design_keys_and_timing(lockstep_runs):
    metrics = json.loads((lockstep_runs[0] / "metrics.json").read_text())
    for key in ("experiment", "controller", "mode", "sample_time_s", "steps", "sim_time_s", "wall_time_s",
                "metrics_from_s", "joints", "timing"):
        assert key in metrics
    assert metrics["mode"] == "lockstep" and metrics["steps"] == 400 and metrics["sim_time_s"] == 1.0
    timing = metrics["timing"]
    assert timing["late_or_missing_commands"] == 0
    assert 0 < timing["latency_p50_s"] <= timing["latency_p99_s"]
    processes = metrics["processes"]
    assert processes["plant_sim"] == {**processes["plant_sim"], "exit_code": 0, "stopped_by": "itself"}
    for name, p in processes.items():
        if name == "plant_sim":
            continue
        if p["exit_code"] == EXIT_TEARDOWN_HUNG:
            # rclpy's node teardown hung after the node's work and summary (seen on 2026-12-23
            # inside destroy_node: docs/benchmarks.md); loop/teardown.py ends the process before
            # nbc run would escalate. Anything else, and any SIGKILL, is this package's fault
            log = (lockstep_runs[0] / "logs" / f"{name}.log").read_text()
            assert p["teardown_hung"] and p["stopped_by"] == "SIGINT", (name, p)
            assert middleware_teardown_hang(log), (name, p, log[-3000:])
            continue
        assert p["exit_code"] == 0 and p["stopped_by"] == "SIGINT", (name, p)
    # the CPU per sample (app/cpu.py): every process read from its first sample on, the plant
    # (which ends by itself) from its last reading; the total with nbc run's own
    cpu = metrics["cpu"]
    assert cpu["cores"] == os.cpu_count() and cpu["load"] == pytest.approx(cpu["per_sample_s"] / (0.0025 * cpu["cores"]))
    per = {name: p["cpu_per_sample_s"] for name, p in processes.items()}
    assert all(v is not None and v >= 0 for v in per.values()), per
    assert all(per[name] > 0 for name in ("plant_sim", "shoulder_controller", "elbow_controller")), per
    assert sum(per.values()) < cpu["per_sample_s"] and processes["plant_sim"]["cpu_s"] > 0
    assert (lockstep_runs[0] / "parameters.yaml").is_file()
    # the supervisor says what it did: every child was gone, nothing killed
    assert "supervisor: killed []; knew " in (lockstep_runs[0] / "logs" / "supervisor.log").read_text()
    assert {p.name for p in (lockstep_runs[0] / "logs").iterdir()} == {
        *(f"{n}.log" for n in ("plant_sim", "shoulder_reference", "elbow_reference", "shoulder_controller",
                               "elbow_controller", "recorder", "supervisor")), "recorder.ready"}


def test_two_lockstep_runs_are_identical(lockstep_runs):
    a, b = lockstep_runs
    assert (a / "trajectory.csv").read_bytes() == (b / "trajectory.csv").read_bytes()
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    assert ma["joints"] == mb["joints"]


def test_a_bad_configuration_exits_2_before_any_process_starts(tmp_path):
    out = tmp_path / "never"
    result = nbc("run", "--experiment", "paper", "--controller", "neural", "--out", str(out),
                 "--set", "shoulder_controller.k1=1.5", env=ros_env(), timeout=60)
    assert result.returncode == 2
    assert "shoulder_controller" in result.stderr and "k1" in result.stderr and "1.5" in result.stderr
    assert not out.exists()


@pytest.mark.timing
def test_a_short_realtime_run_reports_its_timing(tmp_path):
    """Realtime works end to end (its figures are benchmarks, not asserted here)."""
    result = nbc("run", "--controller", "pid", "--mode", "realtime", "--duration", "0.5",
                 "--out", str(tmp_path), "--quiet", env=ros_env())
    assert result.returncode == 0, result.stdout + result.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["mode"] == "realtime" and metrics["steps"] == 200
    assert metrics["timing"]["late_or_missing_commands"] >= 0
    assert metrics["processes"]["plant_sim"]["exit_code"] == 0


def test_every_run_is_recorded_and_its_bag_report_equals_the_live_metrics(lockstep_runs, tmp_path):
    """nbc run records into OUT/bag; `nbc report` of that bag, with no ROS running, gives the
    live run's figures to 1e-9 (the same decoding and the same metrics function)."""
    out = lockstep_runs[0]
    bag = out / "bag"
    assert (bag / "metadata.yaml").is_file() and (bag / "bag_0.mcap").is_file()
    result = nbc("report", str(bag), "--out", str(tmp_path), "--quiet", env=ros_env())
    assert result.returncode == 0, result.stdout + result.stderr
    live = json.loads((out / "metrics.json").read_text())
    offline = json.loads((tmp_path / "metrics.json").read_text())
    assert offline["mode"] == "bag" and offline["steps"] == live["steps"]
    assert offline["experiment"] == live["experiment"] and offline["controller"] == live["controller"]
    for joint, figures in live["joints"].items():
        for key, value in figures.items():
            assert offline["joints"][joint][key] == pytest.approx(value, abs=1e-9), (joint, key)
    for key in ("late_or_missing_commands", "latency_p50_s", "latency_p99_s"):
        assert offline["timing"][key] == pytest.approx(live["timing"][key], abs=1e-9)


def test_the_bag_holds_the_safety_state_the_controllers_followed(lockstep_runs):
    """/plant_sim/safety_state is recorded (std_msgs/String, latched), so a replay into
    controllers suspends and re-arms them where the run's arm did: the states it says are
    the bridge's, in order, ending in the one the step_timing rows end in (active)."""
    from neural_block_control.bag import reader
    from neural_block_control.loop import codec
    from neural_block_control.loop.topics import SAFETY_STATE

    bag = lockstep_runs[0] / "bag"
    assert reader.channels(bag)[SAFETY_STATE][0] == "std_msgs/msg/String"
    said = [codec.decode_string(message.data) for message in reader.iter_messages(bag, [SAFETY_STATE])]
    assert said and said[-1] == "active", said
    order = ["disarmed", "armed", "active"]
    assert said == order[order.index(said[0]):], said   # a late reader gets the latched one first


def test_a_run_into_the_same_folder_keeps_the_previous_bag(tmp_path):
    for _ in range(2):
        result = nbc("run", "--controller", "pid", "--duration", "0.25", "--out", str(tmp_path), "--quiet",
                     env=ros_env())
        assert result.returncode == 0, result.stdout + result.stderr
    kept = [p for p in tmp_path.iterdir() if p.name.startswith("bag.")]
    assert len(kept) == 1 and (kept[0] / "metadata.yaml").is_file() and (tmp_path / "bag" / "metadata.yaml").is_file()
    assert "is kept as" in result.stderr


def test_a_lockstep_run_without_a_bag_gives_the_same_trajectory(lockstep_runs, tmp_path):
    """--no-bag: the monitor takes every topic live instead of reading the bag afterwards."""
    result = nbc("run", "--experiment", "paper", "--controller", "neural", "--mode", "lockstep",
                 "--duration", str(DURATION), "--no-bag", "--out", str(tmp_path), "--quiet", env=ros_env())
    assert result.returncode == 0, result.stdout + result.stderr
    assert not (tmp_path / "bag").exists()
    assert (tmp_path / "trajectory.csv").read_bytes() == (lockstep_runs[0] / "trajectory.csv").read_bytes()
    live = json.loads((tmp_path / "metrics.json").read_text())
    recorded = json.loads((lockstep_runs[0] / "metrics.json").read_text())
    assert live["joints"] == recorded["joints"]


def test_a_relative_out_folder_works(tmp_path):
    """The nodes run inside OUT: every path handed to them must not depend on the caller's cwd."""
    result = nbc("run", "--controller", "pid", "--duration", "0.25", "--no-bag", "--out", "rel/out",
                 "--quiet", env=ros_env(), cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert json.loads((tmp_path / "rel/out/metrics.json").read_text())["steps"] == 100


@pytest.mark.timing
def test_lost_states_are_stepped_across_over_dds(tmp_path):
    """Realtime with every 40th state dropped by the plant (fault injection: a lost
    best-effort message): each controller steps across every gap, and tracking stays near
    lockstep (taking the next state for the lost one gave 13-17 N m of wrong torque)."""
    duration = 3.0
    for attempt in (1, 2):
        out = tmp_path / f"run{attempt}"
        result = nbc("run", "--controller", "neural", "--mode", "realtime", "--duration", str(duration),
                     "--set", "plant_sim.fault.drop_state_every=40", "--out", str(out), "--quiet",
                     env=ros_env())
        assert result.returncode == 0, result.stdout + result.stderr
        exits = safety_exits((out / "logs" / "plant_sim.log").read_text())
        # a lost state costs one command, never 10 in a row: a watchdog latch is a stall of
        # the host, tried once more (CI once failed this test on the shoulder's RMS, 0.58 rad,
        # without saying why: now the bridge's reason is in the message)
        if not host_stall(exits):
            break
    assert not exits, exits  # no safety rule fired: the gaps are stepped across
    exp = compose("paper", "neural", overrides=[f"plant_sim.duration={duration}"])
    _, lockstep = run_in_process(exp)
    metrics = json.loads((out / "metrics.json").read_text())
    for joint in exp.joints:
        log = (out / "logs" / f"{joint}_controller.log").read_text()
        gaps = int(log.split("gaps stepped across ")[1].split()[0])
        assert gaps >= 20, log[-500:]
        rms, reference = (m["joints"][joint]["rms_tracking_error_rad"] for m in (metrics, lockstep))
        assert rms <= 1.5 * reference, (joint, rms, reference)


def test_the_paper_laws_chatter_under_a_delay_latches_the_bridges_damping(tmp_path):
    """Lockstep, the paper's law with every command acting one sample late
    (plant_sim.actuation_delay 2.5 ms): it chatters between its torque limits (docs/delay.md)
    and the bridge's safety layer latches damping on it, then zero torque; with
    safety.chatter_window 0 the same run stays active to its end."""
    logs = {}
    for window in (40, 0):
        out = tmp_path / f"window_{window}"
        result = nbc("run", "--controller", "neural", "--mode", "lockstep", "--duration", "2",
                     "--set", "plant_sim.actuation_delay=0.0025", "--set", f"plant_sim.safety.chatter_window={window}",
                     "--no-bag", "--out", str(out), "--quiet", env=ros_env())
        assert result.returncode == 0, result.stdout + result.stderr
        logs[window] = (out / "logs" / "plant_sim.log").read_text()
    assert "safety: active -> damping: chatter: " in logs[40], logs[40][-2000:]
    assert "chatter 1," in logs[40] and "to_stopped 1" in logs[40], logs[40][-1000:]
    assert "chatter" not in logs[0] and "to_damping" not in logs[0], logs[0][-1000:]
    # in process the same safety layer acts on the same torques (app/simulate.py): the same
    # latch, word for word, and the same trajectory through it (the damping included)
    exp = compose("paper", "neural", overrides=["plant_sim.duration=2", "plant_sim.actuation_delay=0.0025"])
    log, metrics = run_in_process(exp)
    latch = next(line for line in logs[40].splitlines() if "active -> damping: chatter: " in line)
    assert metrics["safety"]["state"] == "stopped" and metrics["safety"]["counts"]["chatter"] == 1, metrics["safety"]
    assert latch.split("]: ", 1)[1] in metrics["safety"]["events"], (latch, metrics["safety"]["events"])
    ros = read_csv(tmp_path / "window_40" / "trajectory.csv")
    for i, joint in enumerate(exp.joints):
        np.testing.assert_allclose(ros[f"{joint}_position"], log.position[:, i], rtol=0, atol=1e-9)
    # and both runs' metrics say when it latched, from step_timing over ROS
    over_ros = {w: json.loads((tmp_path / f"window_{w}" / "metrics.json").read_text()) for w in (40, 0)}
    assert over_ros[40]["safety"] == {key: metrics["safety"][key] for key in ("state", "left_active_at_s")}
    assert "safety" not in over_ros[0], over_ros[0]["safety"]


@pytest.mark.timing
def test_a_reference_gone_wrong_in_realtime_ends_in_the_bridges_damping(tmp_path):
    """Realtime, the real nodes: the elbow's reference is a table that stands at the start for
    1 s, then runs 10 rad away in 0.1 s (faster than the joint's velocity limit, beyond its
    range). The controller refuses each sample from there and sends no command, so the
    bridge's watchdog latches damping within watchdog_periods (10) of the last command, and
    metrics.json says when. (Before, each refusal's zero was a command: the run stayed active
    to its end with the elbow at zero torque.)"""
    table = tmp_path / "elbow.csv"
    table.write_text("time,position\n0.0,0.0\n1.0,0.0\n1.1,10.0\n3.0,10.0\n")
    for attempt in (1, 2):
        out = tmp_path / f"run{attempt}"
        result = nbc("run", "--mode", "realtime", "--duration", "2", "--no-bag", "--out", str(out),
                     "--set", "elbow_reference.type=table", "--set", f"elbow_reference.file={table}",
                     env=ros_env())
        assert result.returncode == 0, result.stdout + result.stderr
        log = (out / "logs" / "plant_sim.log").read_text()
        exits = safety_exits(log)
        if not host_stall(exits, silent=("elbow",)):   # the shoulder's watchdog: a stall of the host
            break
    assert exits and "active -> damping: watchdog: no valid command for 10 periods from elbow" in exits[0], \
        exits or log[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    refusals = metrics["refusals"]["elbow"]
    assert refusals.get("reference_velocity", 0) + refusals.get("reference_jump", 0) >= 10, refusals
    assert metrics["safety"]["state"] in ("damping", "stopped")
    assert 1.0 < metrics["safety"]["left_active_at_s"] < 1.1, metrics["safety"]


def test_the_safety_controller_brakes_over_dds_as_in_process(tmp_path):
    """Lockstep, the elbow's soft limit at 2.9 rad (its reference runs on to 3.23): the
    plant_sim's safety layer brakes it there, sample for sample as in the in-process run,
    and says so once in its log (docs/hardware_bridge.md, "Safety layer")."""
    overrides = ["plant_sim.safety.soft_lower_limit=[-1.5,-2.0]", "plant_sim.safety.soft_upper_limit=[1.5,2.9]",
                 "plant_sim.safety.k_position=[20.0]", "plant_sim.safety.k_velocity=[60.0,15.0]",
                 "plant_sim.duration=1.5"]
    result = nbc("run", "--controller", "neural", "--plant", "itl_2dof_urdf", "--no-bag",
                 *(a for o in overrides for a in ("--set", o)), "--out", str(tmp_path), "--quiet", env=ros_env())
    assert result.returncode == 0, result.stdout + result.stderr
    log, _ = run_in_process(compose("paper", "neural", plant="itl_2dof_urdf", overrides=overrides))
    ros = read_csv(tmp_path / "trajectory.csv")
    np.testing.assert_array_equal(ros["elbow_position"], log.position[:, 1])
    np.testing.assert_array_equal(ros["elbow_effort"], log.effort[:, 1])
    assert 2.85 < ros["elbow_position"].max() < 2.91   # braked at its soft limit, short of the reference
    plant_log = (tmp_path / "logs" / "plant_sim.log").read_text()
    said = [line for line in plant_log.splitlines() if "soft limit: elbow's torque" in line]
    assert len(said) == 1, plant_log[-2000:]


def test_an_end_stop_struck_over_dds_is_reported_as_in_process(tmp_path):
    """Lockstep, the elbow's range cut to 3 rad (its reference peaks at 3.23): the plant logs
    the strike word for word as the in-process run describes it, and metrics.json, from the
    bag's step timing, has the in-process run's end_stops (docs/robots.md, "End stops")."""
    overrides = ["plant_sim.elbow.position_upper=3.0", "plant_sim.duration=1.5"]
    result = nbc("run", "--controller", "neural", "--plant", "itl_2dof_urdf", *(a for o in overrides for a in ("--set", o)),
                 "--out", str(tmp_path), "--quiet", env=ros_env())
    assert result.returncode == 0, result.stdout + result.stderr
    _, expected = run_in_process(compose("paper", "neural", plant="itl_2dof_urdf", overrides=overrides))
    over_ros = json.loads((tmp_path / "metrics.json").read_text())
    events = expected["end_stops"].pop("events")
    assert over_ros["end_stops"] == expected["end_stops"] == {"strikes": {"elbow": 1}, "first_at_s": pytest.approx(1.235)}
    log = (tmp_path / "logs" / "plant_sim.log").read_text()
    assert [line.split("]: ", 1)[1] for line in log.splitlines() if "end stop" in line] == events, log[-2000:]
    # the overlay's soft limit (3.6 rad) is beyond the cut range: the layer's is the range's end, and it says so
    said = "safety: elbow: safety.position_max 3.6 is beyond the robot's position_upper; the layer keeps 3"
    assert said in log, log[-2000:]


def test_dropping_states_in_lockstep_is_refused(tmp_path):
    result = nbc("run", "--controller", "pid", "--mode", "lockstep", "--set", "plant_sim.fault.drop_state_every=40",
                 "--out", str(tmp_path / "never"), env=ros_env(), timeout=60)
    assert result.returncode == 2 and "fault.drop_state_every" in result.stderr, result.stderr


# ------------------------------------------------------------------------------ isolation
def _start_nbc(*args: str, env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "neural_block_control", *args], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _wait_for_start(out: Path, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    """Until the plant has started its run (every node up and matched)."""
    log = out / "logs" / "plant_sim.log"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"nbc run ended early: {proc.communicate()}")
        if log.exists() and "starting" in log.read_text(errors="replace"):
            return
        time.sleep(0.1)
    raise AssertionError(f"the plant did not start within {timeout} s")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


@pytest.mark.timing
def test_kill_9_of_the_runner_leaves_no_node_and_no_shared_memory(tmp_path):
    """SIGKILL of `nbc run`: every node ends within 1 s (parent-death signal), the supervisor
    kills what is left and removes the run's Fast DDS shared-memory files (shared memory in
    use: the environment's LOCALHOST range kept, so not the package's own transport)."""
    env = shm_env()
    proc = _start_nbc("run", "--controller", "neural", "--duration", "120", "--out", str(tmp_path), "--quiet",
                      "--keep-env", "ROS_AUTOMATIC_DISCOVERY_RANGE", env=env)
    try:
        _wait_for_start(tmp_path, proc)
        children = _children(proc.pid)
        nodes = [c for c in children if b"app.supervisor" not in Path(f"/proc/{c}/cmdline").read_bytes()]
        sup = [c for c in children if c not in nodes]
        assert len(nodes) == 6 and len(sup) == 1, children
        segments = set().union(*(supervisor.mapped_segments(c) for c in [proc.pid, *nodes]))
        assert segments, "the run uses no shared memory"
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate()
        time.sleep(1.0)
        alive = [c for c in nodes if supervisor.start_time(c) is not None]
        assert not alive, [Path(f"/proc/{c}/cmdline").read_bytes() for c in alive]
        deadline = time.monotonic() + 10.0
        while supervisor.start_time(sup[0]) is not None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert supervisor.start_time(sup[0]) is None, "the supervisor did not end"
        # what is left is in use by another live process (a port shared with other domains'
        # participants): its lock is held, or was when the supervisor looked (that process
        # may have ended since: seen once in CI); everything of the run's dead processes is gone
        left = sorted(b for b in segments if Path(f"/dev/shm/{b}").exists())
        log = tmp_path / "logs" / "supervisor.log"
        text = log.read_text() if log.exists() else "no supervisor.log"
        in_use = set(text.rsplit("left (in use) ", 1)[-1].split()) if "left (in use) " in text else set()
        assert all(b in in_use or isolation.lock_is_held(Path(f"/dev/shm/{b}_el")) for b in left), (left, text)
        assert len(left) < len(segments), (left, segments)
    finally:
        _stop(proc)


def test_the_environment_is_scrubbed_of_what_routes_dds_elsewhere(tmp_path):
    """A discovery server and another middleware in the user's shell: without the scrub the
    nodes would wait for a server that is not there (or fail to load the middleware)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a port nothing serves
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    profiles = tmp_path / "profiles.xml"
    profiles.write_text("<dds><profiles><participant profile_name='x' is_default_profile='true'><rtps>"
                        "<builtin><discovery_config><discoveryProtocol>CLIENT</discoveryProtocol>"
                        "</discovery_config></builtin></rtps></participant></profiles></dds>")
    env = {**ros_env(), "ROS_DISCOVERY_SERVER": f"127.0.0.1:{port}", "ROS_SUPER_CLIENT": "TRUE",
           "FASTDDS_DEFAULT_PROFILES_FILE": str(profiles), "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp",
           "ROS_LOCALHOST_ONLY": "0", "CYCLONEDDS_URI": "file:///nowhere.xml", "ZENOH_ROUTER_CHECK_ATTEMPTS": "1"}
    out = tmp_path / "out"
    result = nbc("run", "--controller", "pid", "--duration", "0.25", "--timeout", "120", "--out", str(out),
                 "--quiet", env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    line = next(l for l in result.stderr.splitlines() if "removed from the run's environment" in l)
    for name in ("ROS_DISCOVERY_SERVER", "ROS_SUPER_CLIENT", "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION",
                 "ROS_LOCALHOST_ONLY", "CYCLONEDDS_URI", "ZENOH_ROUTER_CHECK_ATTEMPTS"):
        assert name in line
    assert "RMW_IMPLEMENTATION" in json.loads((out / "processes.json").read_text())["environment_removed"]
    # kept on request, the middleware variable breaks the run: the scrub is what made it work
    result = nbc("run", "--controller", "pid", "--duration", "0.25", "--timeout", "60", "--out",
                 str(tmp_path / "kept"), "--keep-env", "RMW_IMPLEMENTATION", "--quiet", env=env)
    assert result.returncode != 0


def test_a_domain_in_use_is_refused_before_the_start(tmp_path):
    """A participant of another program in the domain, or another nbc run given the same
    --domain-id: a clear error, exit status 2, nothing written."""
    env = ros_env(hold=False)   # nbc run --domain-id locks it
    domain = env["ROS_DOMAIN_ID"]
    with in_this_process(env):
        probe = Probe(env)
        try:
            result = nbc("run", "--controller", "pid", "--domain-id", domain, "--out", str(tmp_path / "a"),
                         env=env, timeout=60)
        finally:
            probe.close()
    assert result.returncode == 2 and f"--domain-id {domain}: the domain is in use" in result.stderr, result.stderr
    assert not (tmp_path / "a").exists()
    first = _start_nbc("run", "--controller", "pid", "--duration", "60", "--domain-id", domain, "--out",
                       str(tmp_path / "first"), "--quiet", env=env)
    try:
        _wait_for_start(tmp_path / "first", first)
        result = nbc("run", "--controller", "pid", "--domain-id", domain, "--out", str(tmp_path / "second"),
                     env=env, timeout=60)
        assert result.returncode == 2 and "the domain is in use" in result.stderr, result.stderr
        assert not (tmp_path / "second").exists()
    finally:
        _stop(first)


@pytest.mark.timing
def test_live_and_bag_metrics_agree_with_dropped_and_repeated_samples(tmp_path):
    """Realtime, every 40th state dropped (fault injection) and, from a test publisher, a
    second message for samples already published (controller signals, step timing,
    joint states, with absurd values): the monitor's live series and the bag's give the same
    metrics, and the repeats count for nothing (the first message of a sample counts)."""
    from rclpy.qos import QoSProfile  # noqa: F401  (rclpy is imported by Probe)
    from sensor_msgs.msg import JointState

    from neural_block_control.loop import codec
    from neural_block_control.nodes.common import JOINT_STATES_QOS, RECORD_QOS

    env = ros_env(hold=False)   # nbc run --domain-id locks it
    domain = env["ROS_DOMAIN_ID"]
    proc = _start_nbc("run", "--controller", "neural", "--mode", "realtime", "--duration", "4", "--domain-id", domain,
                      "--set", "plant_sim.fault.drop_state_every=40", "--live-monitor", "--out", str(tmp_path),
                      "--quiet", env=env)
    t_ns = 2_500_000
    try:
        _wait_for_start(tmp_path, proc)
        with in_this_process(env):
            probe = Probe(env)
            try:
                node = probe.node
                signals = node.create_publisher(JointState, "/shoulder/controller_signals", RECORD_QOS)
                timing = node.create_publisher(JointState, "/plant_sim/step_timing", RECORD_QOS)
                states = node.create_publisher(JointState, "/joint_states", JOINT_STATES_QOS)
                deadline = time.monotonic() + 20.0
                while min(p.get_subscription_count() for p in (signals, timing, states)) < 2:
                    assert time.monotonic() < deadline, "the monitor and the recorder did not match"
                    time.sleep(0.05)
                time.sleep(0.3)
                names = ("reference", "position", "tracking_error", "effort", "saturated", "refused", "x1")
                for k in (10, 11, 12):
                    signals.publish(codec.encode_joint_state(k * t_ns, names, [99.0] * len(names)))
                    timing.publish(codec.encode_joint_state(
                        k * t_ns, ("shoulder_latency_s", "elbow_latency_s", "late_or_missing", "wall_time_s"),
                        [5.0, 5.0, 2.0, 0.0]))
                    states.publish(codec.encode_joint_state(k * t_ns, ("shoulder", "elbow"), [9.0, 9.0], [9.0, 9.0],
                                                            [9.0, 9.0]))
                time.sleep(0.5)
            finally:
                probe.close()
        out, err = proc.communicate(timeout=120)
    finally:
        _stop(proc)
    assert proc.returncode == 0, out + err
    recorded = json.loads((tmp_path / "metrics.json").read_text())
    live = json.loads((tmp_path / "metrics_live.json").read_text())
    assert recorded["steps"] == live["steps"] == 1600
    assert recorded["missing_messages"] == live["missing_messages"]
    assert recorded["missing_messages"]["shoulder_controller_signals"] >= 30  # the dropped states
    # 3 samples repeated on 3 topics. The 6 on the reliable topics reach both readers; the 3 on
    # /joint_states (best effort) may be lost, to the recorder and to the monitor each on its own
    assert recorded["repeated_messages"] >= 6 and live["repeated_messages"] >= 6
    assert abs(recorded["repeated_messages"] - live["repeated_messages"]) <= 3
    for joint, figures in recorded["joints"].items():
        for key, value in figures.items():
            assert live["joints"][joint][key] == pytest.approx(value, abs=1e-9, nan_ok=True), (joint, key)
    for key, value in recorded["timing"].items():
        assert live["timing"][key] == pytest.approx(value, abs=1e-9), key
    assert recorded["timing"]["latency_max_s"] < 1.0  # the repeated rows' 5 s latency counted for nothing
    trajectory = read_csv(tmp_path / "trajectory.csv")
    assert np.all(np.abs(trajectory["shoulder_position"][10:13]) < 3.0)


def test_a_disk_that_fills_during_the_run_is_one_line(mount_tmpfs):
    """OUT passes the start's check (a 256 KiB probe) but fills while the run writes: one
    line, exit status 1, no traceback. (A node whose rclpy teardown hung after the run, ended
    by loop/teardown.py's bound, adds its own one-line warning, as on any run: once in a CI
    run an elbow controller's did; docs/benchmarks.md, "Arming a running loop, and a bounded
    node teardown". Its traceback is in its log, which the full disk may have cut.)"""
    point = mount_tmpfs("size=700k")
    result = nbc("run", "--controller", "pid", "--duration", "5", "--out", str(point / "out"), "--quiet",
                 env=ros_env())
    assert result.returncode == 1, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    hung = re.compile(r"nbc run: warning: the middleware's teardown hung in [a-z0-9_, ]+ after the run; ended by "
                      r"its teardown limit \(loop/teardown\.py\), the traceback in logs/")
    assert [line for line in lines if not hung.fullmatch(line)] == [
        f"nbc run: error: cannot write the run's output: {point / 'out'}: no space left on the device"], lines


@pytest.mark.timing
@pytest.mark.parametrize("bridge", ["udp", "ros2_control"])
def test_a_pid_with_the_measured_velocity_in_its_derivative_runs_behind_a_drive(tmp_path, bridge):
    """The paper's PID behind the UDP drive and behind the ros2_control stand-in, in realtime,
    its derivative from the measured velocity (pid.derivative: velocity): the safety layer
    active to the end, tracking within 1 mrad. With the shipped derivative, the position error's
    difference, a state a servo cycle older than its neighbours makes it kick, and the chatter
    guard latched damping 0.64-0.89 s in behind the drive, 0.30 s in behind the stand-in
    (docs/tuning.md, "The PID's derivative")."""
    for attempt in (1, 2):
        out = tmp_path / f"run{attempt}"
        result = nbc("run", "--controller", "pid", "--bridge", bridge, "--mode", "realtime", "--duration", "3",
                     "--set", "shoulder_controller.pid.derivative=velocity",
                     "--set", "elbow_controller.pid.derivative=velocity", "--no-bag", "--out", str(out), "--quiet",
                     env=ros_env())
        assert result.returncode == 0, result.stdout + result.stderr
        exits = safety_exits((out / "logs" / "plant_sim.log").read_text())
        if not host_stall(exits):
            break
    assert exits == [], exits
    used = yaml.safe_load((out / "parameters.yaml").read_text())
    assert used["elbow_controller"]["ros__parameters"]["pid.derivative"] == "velocity"
    metrics = json.loads((out / "metrics.json").read_text())
    assert "safety" not in metrics, metrics.get("safety")
    for joint in ("shoulder", "elbow"):
        assert metrics["joints"][joint]["rms_tracking_error_rad"] < 1e-3, metrics["joints"][joint]
