"""N joints over real DDS: the UR5 (6 joints from its URDF) in lockstep, 13 processes (plant, six
reference generators, six joint controllers) from the launch file generated for its joints,
equal to the in-process run at every sample (docs/robots.md); and an arm from its URDF behind
each bridge to hardware (the UDP drive, ros2_control), which takes its limits from that URDF."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest
import yaml

from neural_block_control.app.simulate import run_in_process
from neural_block_control.params.experiment import compose

from ros_helpers import PAPER_FILES, counts_in_log, host_stall, nbc, node_argv, read_csv, ros_env, safety_exits

pytestmark = pytest.mark.ros

DURATION = 1.0


def test_six_joint_lockstep_equals_in_process(tmp_path):
    out = tmp_path / "ur5"
    result = nbc("run", "--plant", "ur5", "--duration", str(DURATION), "--no-bag", "--out", str(out),
                 "--quiet", env=ros_env())
    assert result.returncode == 0, result.stdout + result.stderr
    processes = json.loads((out / "processes.json").read_text())["processes"]
    names = [p["name"] for p in processes]
    exp = compose("paper", "neural", plant="ur5", overrides=[f"plant_sim.duration={DURATION}"])
    assert len(exp.joints) == 6
    assert sorted(names) == sorted(["plant_sim", *(f"{j}_reference" for j in exp.joints),
                                    *(f"{j}_controller" for j in exp.joints)])
    assert (out / "launch" / "ur5.launch.yaml").is_file()
    log, reference = run_in_process(exp)
    ros = read_csv(out / "trajectory.csv")
    assert ros["time"].size == log.time.size == exp.steps
    for i, joint in enumerate(exp.joints):
        np.testing.assert_array_equal(ros[f"{joint}_position"], log.position[:, i])
        np.testing.assert_array_equal(ros[f"{joint}_effort"], log.effort[:, i])
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["timing"]["late_or_missing_commands"] == 0
    for joint, figures in reference["joints"].items():
        assert metrics["joints"][joint]["rms_tracking_error_rad"] == pytest.approx(
            figures["rms_tracking_error_rad"], abs=1e-12)


#: samples after arming by which every joint's first command is in on a normal start; once in
#: CI a controller saw no reference window for its first 345 samples (its generator's first
#: windows did not reach it: DDS matching under load), and the other joint's trajectory ran on
#: while the bridge waited armed, so the arm started 0.86 s behind it; the bridge now disarms
#: after safety.arm_periods (40) instead: tried once more
LATE_START = 40


def _active_from(plant_log: str) -> int:
    """The sample at which the bridge went active (its log line), or a huge number."""
    found = re.search(r"armed -> active: .*sample (\d+)\)", plant_log)
    return int(found.group(1)) if found else 10**9


#: the share of joint-samples whose command came late or not at all above which a realtime run
#: measured the host, not the bridge (in CI once: 932 of 1600 behind the ros2_control stand-in,
#: against 3-6 here; the light double pendulum then swung to 19.5 rad/s and the bridge rightly
#: latched damping): tried once more
LATE_SHARE = 0.1


def _late_share(plant_log: str, joints: int) -> float:
    """late_or_missing over the run's joint-samples (the plant's counts line; 0 without one)."""
    if "plant_sim: steps " not in plant_log:
        return 0.0
    counts = counts_in_log(plant_log)
    return counts["late_or_missing"] / (counts["steps"] * joints)


@pytest.mark.timing
@pytest.mark.parametrize("bridge", ["udp", "ros2_control"])
def test_an_arm_from_its_urdf_runs_behind_a_bridge_to_hardware(tmp_path, bridge):
    """The double pendulum (example-robot-data's URDF, config/robots/double_pendulum.yaml)
    in realtime behind the bridge and its drive or stand-in, with the controllers told the
    delay as a user is (`--expected-delay auto`): the bridge takes the URDF's joints and limits
    (before, it asked for shoulder.effort_limit and exited), its inertias reach the safety
    layer (the damping's cap is logged), the gains are derived for the delay, and the arm
    tracks to the end. (Before, the delay-free gains ran here with no margin: once a loop of
    2.5 ms delay behind ros2_control chattered into 0.17 rad of error; --expected-delay auto
    stopped compose, "parameter joint is empty".)"""
    for attempt in (1, 2):
        out = tmp_path / f"run{attempt}"
        result = nbc("run", "--plant", "double_pendulum", "--bridge", bridge, "--mode", "realtime",
                     "--expected-delay", "auto", "--duration", "2", "--no-bag", "--out", str(out), "--quiet",
                     env=ros_env())
        assert result.returncode == 0, result.stdout + result.stderr
        log = (out / "logs" / "plant_sim.log").read_text()
        if not host_stall(safety_exits(log)) and _active_from(log) <= LATE_START and _late_share(log, 2) <= LATE_SHARE:
            break
    assert _active_from(log) <= LATE_START, log[-2000:]
    assert "safety: joint1: damping 10 lowered to 0.322 N m s/rad" in log, log[-2000:]
    assert "safety: joint2: damping 10 lowered to 0.0958 N m s/rad" in log
    assert "no inertias known" not in log   # its URDF's: the gains are checked
    assert "auto_arm ignored" not in log   # nbc run's drive is simulated (simulated_drive): armed at the start
    used = yaml.safe_load((out / "parameters.yaml").read_text())
    for joint in ("joint1", "joint2"):   # derived for the delay (tuning.neural): the delay-aware law's k2
        section = used[f"{joint}_controller"]["ros__parameters"]
        assert section["k2"] == 0.5 and section["expected_delay"] > 0.6e-3, section
    metrics = json.loads((out / "metrics.json").read_text())
    assert sorted(metrics["joints"]) == ["joint1", "joint2"]
    assert "safety" not in metrics, metrics.get("safety")   # active to the end
    for joint in ("joint1", "joint2"):
        assert metrics["joints"][joint]["rms_tracking_error_rad"] < 5e-3, metrics["joints"][joint]


@pytest.mark.timing   # the bridge runs its realtime loop
def test_a_ros2_control_bridge_on_an_arm_with_brakes_says_it_has_none_to_apply(procs, tmp_path):
    """The robot's overlay says holding_brake (the UR5's and the Panda's do), but the
    ros2_control interfaces have no brake here: the bridge says at its start that zero torque
    is all it commands while disarmed or stopped, and that its damping assumes no brake (it is
    not cut short after safety.brake_after as on a drive that brakes: Ros2ControlBackend has no
    brake())."""
    env = ros_env()
    override = tmp_path / "bridge.yaml"
    override.write_text("plant_sim:\n  ros__parameters:\n    mode: realtime\n    auto_arm: false\n"
                        "    duration: 0.0\n    holding_brake: true\n")
    files = [*PAPER_FILES, override]
    procs.start(node_argv("ros2_control_standin", "controller_manager", files=files), env, "controller_manager")
    bridge = procs.start(node_argv("ros2_control_bridge", "plant_sim", files=files), env, "bridge")
    log = procs.wait_for_output(bridge, "holding_brake: ")   # the warning follows the start's line
    assert "through ros2_control: states from" in log and "starts disarmed" in log, log[-2000:]
    assert "holding_brake: ros2_control has no brake interface here; while disarmed or stopped this bridge " \
           "commands zero torque" in log, log[-2000:]
    assert "its damping assumes no brake and lasts until the arm is still" in log, log[-2000:]
