"""The conformance kit (`nbc conform`, app/conform.py) against real bridges over DDS: plant_sim,
the UDP bridge with its drive emulator and the ros2_control adapter with its stand-in (the
stand-in reproduces ros2_control's documented behaviours; ros2_control itself is not
installable here) pass every rule; a deliberately broken bridge (test/broken_bridge.py) fails
with the broken rule named. Each test: the bridge (realtime, starting disarmed) as processes,
the kit as `python -m neural_block_control conform` (SCHED_FIFO as the loop's controllers).

The good bridges' latency is reported, not judged (`--report-only latency`): its p99 is the
host's stalls as much as the bridge's, and a timing is a benchmark here, not an assertion;
the broken bridge that adds 8 ms is still judged and must fail it."""
from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Sequence

import pytest

from neural_block_control.app.bridges import free_udp_port
from neural_block_control.app.conform import ARM_CLOCK_FACTOR, REFUSAL_SAMPLES, RULES

from ros_helpers import CONFIG, PAPER_FILES, Processes, drive_argv, nbc, node_argv, ros_env

pytestmark = [pytest.mark.ros, pytest.mark.timing]

HERE = Path(__file__).resolve().parent


def bridge_file(tmp_path: Path) -> Path:
    """plant_sim's section (every bridge runs as plant_sim): realtime, disarmed, no end."""
    path = tmp_path / "bridge.yaml"
    path.write_text("plant_sim:\n  ros__parameters:\n    mode: realtime\n    auto_arm: false\n    duration: 0.0\n")
    return path


@pytest.fixture
def procs(tmp_path):
    processes = Processes(tmp_path)
    try:
        yield processes
    finally:
        processes.stop_all()


KIT = ("conform", "--node", "plant_sim", "--start-timeout", "30")


def rule_lines(stdout: str) -> dict[str, str]:
    """rule -> its PASS / FAIL / INFO line."""
    return {line.split()[1].rstrip(":"): line for line in stdout.splitlines()
            if line.startswith(("PASS ", "FAIL ", "INFO "))}


def conform(env, *args: str) -> tuple[int, dict[str, str], str]:
    """Run the kit; (exit code, rule -> its line, the whole output)."""
    result = nbc(*KIT, *args, env=env, timeout=120)
    return result.returncode, rule_lines(result.stdout), result.stdout + result.stderr


def start(procs, tmp_path, executable: str, *params: str, env=None, script: Path | None = None):
    env = env or ros_env()
    files = [*PAPER_FILES, bridge_file(tmp_path)]
    argv = node_argv(executable, "plant_sim", *params, files=files)
    if script is not None:
        argv = [sys.executable, str(script), *argv[1:]]
    procs.start(argv, env, "bridge")
    return env, files


def start_udp(procs, tmp_path, *faults: str) -> tuple[dict[str, str], subprocess.Popen]:
    """The drive emulator (with its fault options) and the UDP bridge on it; (the environment,
    the bridge's process)."""
    env = ros_env()
    port = free_udp_port()
    procs.start(drive_argv(port, [*PAPER_FILES, bridge_file(tmp_path)], *faults), env, "drive_emulator")
    start(procs, tmp_path, "udp_bridge", f"drive.port:={port}", env=env)
    return env, procs.procs[-1][0]


def assert_all_pass(code: int, lines: dict[str, str], output: str, rules=RULES) -> None:
    """Every rule judged passes; latency is reported with its figures."""
    assert code == 0, output
    assert set(lines) == set(rules), output
    assert all(line.startswith("PASS") for rule, line in lines.items() if rule != "latency"), output
    assert lines["latency"].startswith("INFO latency: state to applied torque p50 "), output
    assert "p99" in lines["latency"] and "reported, not judged: latency" in output, output
    # the p50 (s) as the value a delay-aware controller expects: a sample instant to its torque, under 2 T
    expected = float(lines["latency"].rsplit("--expected-delay ", 1)[1])
    assert 0.0 < expected < 0.005, output


def test_plant_sim_conforms(procs, tmp_path):
    from neural_block_control.app.supervisor import made_since, orphaned

    env, _ = start(procs, tmp_path, "plant_sim")
    since = time.time()
    code, lines, output = conform(env, "--report-only", "latency")
    assert_all_pass(code, lines, output)
    # the controller process watchdog_kill killed (SIGKILL) left no shared-memory segment
    # behind: none made since the kit started is without its live owner (a port file is
    # made again by the bridge sending to the dead process until discovery drops it: those the
    # test's own clean-up removes, ros_helpers.release_domains)
    assert orphaned(made_since(since - 1.0), None) == [], output
    # armed with the elbow silent: disarmed after safety.arm_periods (40) published samples
    assert "published samples armed (safety.arm_periods 40)" in lines["arm_timeout"], lines["arm_timeout"]
    assert "max |echoed torque| 0 N m; safety: armed -> disarmed: armed for 40 samples" in lines["arm_timeout"]
    print("\n" + lines["arm_timeout"] + "\n" + lines["directions"])


#: the phases the host pauses the probe in, once each (the bridge is active throughout them)
PAUSED = ("steps", "clamp", "refusals", "estop")


def test_the_kit_judges_every_rule_although_the_host_pauses_the_probe(procs, tmp_path):
    """The host pauses the probe (SIGSTOP by its pid) for 60 ms, longer than the bridge's
    watchdog (10 periods, 25 ms), once as each of PAUSED begins: the bridge latches damping,
    as it must; the kit names why, re-arms it and judges the rule on another try. (Before,
    one such pause failed every rule after it, as a stall of the CI host did.)"""
    env, _ = start(procs, tmp_path, "plant_sim")
    kit = subprocess.Popen([sys.executable, "-m", "neural_block_control", *KIT, "--report-only", "latency"],
                           env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    paused: list[str] = []
    errors: list[str] = []

    def pause_at_phases() -> None:
        for line in kit.stderr:
            errors.append(line)
            phase = line.strip().removeprefix("conform: ")
            if phase in PAUSED:
                os.kill(kit.pid, signal.SIGSTOP)
                try:
                    time.sleep(0.06)
                finally:
                    os.kill(kit.pid, signal.SIGCONT)
                paused.append(phase)

    reader = threading.Thread(target=pause_at_phases, daemon=True)
    reader.start()
    overrun = threading.Timer(120.0, lambda: os.killpg(kit.pid, signal.SIGKILL))
    overrun.start()
    try:
        stdout = kit.stdout.read()
        kit.wait(10)
    finally:
        overrun.cancel()
        if kit.poll() is None:
            os.killpg(kit.pid, signal.SIGKILL)
            kit.wait()
    reader.join(5)
    output = stdout + "".join(errors)
    assert paused == list(PAUSED), output
    assert_all_pass(kit.returncode, rule_lines(stdout), output)
    # the pauses were seen as what they were (the bridge's watchdog latched, or the probe's
    # commands came late) and the tries repeated; a pause that comes as a short phase ends
    # lands in the next one, or after the E-stop went out, where it changes nothing
    lines = rule_lines(stdout)
    tried_again = {phase for phase, rule in (("steps", "effort_echo"), ("clamp", "clamp"), ("refusals", "stale"),
                                             ("estop", "estop")) if re.search(r"\(try \d of|rounds interrupted", lines[rule])}
    assert len(tried_again) >= 2, output
    assert "(safety: active -> damping: watchdog: no valid command for 10 periods" in output, output


#: the paper arm's effort limits (config/robots/itl_2dof.yaml), which the operator of a bridge
#: to a real arm allows the kit to apply (a bridge that does not say simulated_drive: true)
MAX_EFFORT = ("--max-effort", "150,15")


def test_the_udp_bridge_over_the_drive_emulator_conforms(procs, tmp_path):
    env, bridge = start_udp(procs, tmp_path)
    code, lines, output = conform(env, "--report-only", "latency", *MAX_EFFORT)
    assert_all_pass(code, lines, output)
    # the bridge does not say its drive is simulated: probed as a real arm, within --max-effort
    assert "drives a real arm: effort limits [150.0, 15.0] N m, within --max-effort [150.0, 15.0]" in output, output
    # the bridge carried the drive's mean torque (impulses): the echo is the command exactly
    assert "to 0.0e+00" in lines["effort_echo"] or "e-1" in lines["effort_echo"]
    # given the robot's table (config/robots/itl_2dof.yaml), not a URDF: its inertias check the damping
    log = procs.output(bridge)
    assert "safety: no inertias known" not in log and "soft limits missing" not in log, log[-2000:]


def test_a_joint_wired_the_wrong_way_fails_directions_and_the_kit_stops(procs, tmp_path):
    """The UDP bridge over a drive whose elbow encoder is wired the other way round: the
    directions rule names the elbow as moving against its torque, the shoulder passes, and the
    kit stops there (every later rule would hold the arm with a PD on the elbow's states,
    which would push it on) and disarms the bridge. (Before the rule, every rule passed: the
    kit's torques are a few % of the limits and its hold a weak PD.)"""
    env, bridge = start_udp(procs, tmp_path, "--encoder-inverted", "elbow")
    code, lines, output = conform(env, "--report-only", "latency", *MAX_EFFORT)
    assert code == 1, output
    assert lines["directions"].startswith("FAIL directions: moves against its torque: elbow (-"), output
    assert "shoulder" not in lines["directions"], lines["directions"]
    assert "its encoder or its motor is wired the other way round" in lines["directions"], output
    later = [r for r in RULES[RULES.index("directions") + 1:] if r not in ("stamps", "safety_state")]
    assert all(lines[r].split(": ", 1)[1].startswith("not reached: a joint moves against its torque")
               for r in later), output   # latency's line is INFO (reported only), the others FAIL
    # disarmed at the kit's end, from whatever state a stall of the host left it in
    assert re.search(r"safety: \w+ -> disarmed: disarm request", procs.output(bridge)), procs.output(bridge)[-2000:]
    print("\n" + lines["directions"])


def test_an_encoder_that_reads_half_the_motion_fails_scale_naming_the_joint(procs, tmp_path):
    """The UDP bridge over a drive whose elbow encoder reads half the elbow's motion (a gear
    ratio or a decoding off by 2): the directions rule passes, as the elbow moves the way its
    torque pushes it, but the scale rule names it, reading about half the bump the bridge's
    model of the arm predicts under the torques applied. (Before the rule, nothing caught it:
    in process, the paper's experiment drove that elbow twice as far as its reference, into its
    end stop three times at up to 9 rad/s, the safety layer active throughout.)"""
    env, _ = start_udp(procs, tmp_path, "--encoder-scale", "elbow", "0.5")
    code, lines, output = conform(env, "--rules", "directions,scale", *MAX_EFFORT)
    assert code == 1 and lines["directions"].startswith("PASS directions:"), output
    match = re.search(r"FAIL scale: elbow reads (\d\.\d+) x the bump its model predicts \(its controller would "
                      r"drive it ([\d.]+) x as far as its reference\)", lines["scale"])
    assert match and 0.4 < float(match.group(1)) < 0.6 and 1.6 < float(match.group(2)) < 2.5, output
    assert "shoulder reads" not in lines["scale"], output
    print("\n" + lines["scale"])


def start_robot(procs, tmp_path, robot: str, posture: Sequence[float] = ()) -> dict[str, str]:
    """plant_sim on a robot of config/robots/ given its file alone (its URDF and overlay, from
    its home posture or `posture`), as a user starts a bridge for an arm: its joints and its
    limits are its URDF's, not parameters of their own."""
    env = ros_env()
    files = [CONFIG / "robots" / f"{robot}.yaml", bridge_file(tmp_path)]
    if posture:
        files.append(tmp_path / "posture.yaml")
        files[-1].write_text(f"plant_sim:\n  ros__parameters:\n    initial_positions: {list(map(float, posture))}\n")
    procs.start(node_argv("plant_sim", "plant_sim", files=files), env, "bridge")
    return env


def test_a_light_arm_still_swinging_moves_as_its_model_predicts(procs, tmp_path):
    """The double pendulum (0.6 kg in all, little friction): the second joint is still swinging
    from the first one's doublets when its own begin, and bumps against its torque; so does the
    bridge's model of the arm under the same torques, and the rule passes. (Before, it failed
    "moves against its torque: joint2 (-24.9 mrad)" and the kit stopped: a healthy arm called
    wired the wrong way. And before that, the kit could not probe it: the bridge's `joints`
    parameter read shoulder, elbow, not its URDF's joints, and its limits were not parameters.)"""
    env = start_robot(procs, tmp_path, "double_pendulum")
    code, lines, output = conform(env, "--rules", "directions,scale")
    assert code == 0, output
    match = re.search(r"joint2 (-[\d.]+) mrad under doublets of [\d., ]+ N m, as its model predicts: "
                      r"\+[\d.]+, (-[\d.]+)\)", lines["directions"])
    assert match and float(match.group(1)) < -2.0 and float(match.group(2)) < -2.0, output
    assert lines["scale"].startswith("PASS scale: each joint reads its motion at its model's scale (joint1 "), output
    print("\n" + lines["directions"] + "\n" + lines["scale"])


def test_a_six_joint_arm_is_probed_with_the_torques_its_model_chose(procs, tmp_path):
    """The UR5 upright (gravity needs nothing of the hold): the kit chooses each joint's
    doublet torque on the bridge's model, at most 20 % of its limit, less where that would
    move the joint further than twice 10 mrad. Its last wrist joint gets about a quarter of
    20 % (1.44 of 5.6 N m), where 20 % moves it 0.18 rad in the model. Every joint moves as its
    model predicts, at its model's scale."""
    env = start_robot(procs, tmp_path, "ur5", [0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0])
    code, lines, output = conform(env, "--rules", "directions,scale")
    assert code == 0, output
    said = re.search(r"under doublets of ([\d., ]+) N m, as its model predicts: ([-+\d., ]+)\)", lines["directions"])
    assert said, output
    efforts = [float(x) for x in said.group(1).split(", ")]
    limits = [150.0, 150.0, 150.0, 28.0, 28.0, 28.0]
    assert len(efforts) == 6 and all(0.0 < a <= 0.2 * lim + 1e-9 for a, lim in zip(efforts, limits)), output
    assert efforts[5] < 0.3 * 0.2 * limits[5], output
    bumps = [float(x) for x in re.findall(r"_joint ([-+][\d.]+) mrad", lines["directions"])]
    assert len(bumps) == 6 and all(2.0 <= b <= 40.0 for b in bumps), output   # about 10-20 mrad in the model
    print("\n" + lines["directions"] + "\n" + lines["scale"])


def test_an_arm_gravity_would_pull_from_the_kits_hold_is_not_armed(procs, tmp_path):
    """The Panda at its home posture: its model says gravity needs 22 of joint 4's 87 N m, more
    than the kit's hold gives (10 % of each limit). The kit says so, naming the joints, and
    does not arm the bridge. (Before, it armed it, and joint 4 fell onto its lower stop under
    the hold: the directions rule then found it not moving.) It names a posture where the model
    says gravity needs at most 5 % of each limit."""
    env = start_robot(procs, tmp_path, "panda")
    code, lines, output = conform(env, "--rules", "directions,scale,effort_echo")
    assert code == 1 and set(lines) == {"directions", "scale", "effort_echo"}, output
    for line in lines.values():
        assert ": not reached: not armed: the kit holds each joint with at most 10 % of its limit" in line, output
        weak, _, lighter = line.partition("; in the model it needs at most ")
        assert "panda_joint4 +22 of its 87 N m" in weak and "panda_joint1" not in weak, output
        share, _, posture = lighter.partition(" % of each limit at ")
        assert float(share) <= 5.0 and re.match(r"(panda_joint\d [-+]\d\.\d\d(, )?)+ rad", posture), output
    print("\n" + lines["directions"])
    log = procs.output(procs.procs[-1][0])
    assert "safety: disarmed -> armed" not in log, log[-2000:]


def test_a_bridge_to_a_real_arm_is_probed_only_within_the_operators_max_effort(procs, tmp_path):
    """The UDP bridge, not told its drive is simulated, is a real arm to the kit: its clamp and
    chatter rules would drive each joint at the bridge's effort limit, here the arm's full 150
    and 15 N m. Without --max-effort, or with one below a limit, the kit refuses before it
    publishes anything, names the limits or the joint, and the bridge is never armed. (Before,
    the kit ran every rule at the full limits; its docs only said to set them low.)"""
    env, bridge = start_udp(procs, tmp_path)
    for args, said in (((), "drives a real arm (it does not say simulated_drive: true): the kit drives each "
                            "joint at its effort limit (shoulder 150, elbow 15 N m;"),
                       (("--max-effort", "150,10"), "drives a real arm with effort limits above --max-effort (elbow 15 > 10 N m)")):
        code, lines, output = conform(env, "--report-only", "latency", *args)
        assert code == 1 and set(lines) == set(RULES), output
        assert all(f": not reached: /plant_sim {said}" in line for line in lines.values()), output
    log = procs.output(bridge)
    assert "safety: disarmed -> armed" not in log and "refused a command" not in log, log[-2000:]


def _child_with(pid: int, argument: bytes) -> int | None:
    """A child of process `pid` (started by its main thread) with `argument` on its command
    line, or None: Linux's /proc/PID/task/PID/children, cheap enough to poll (a scan of all
    of /proc every 10 ms took a core from the loop)."""
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return None
    for child in children:
        try:
            if argument in Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0"):
                return int(child)
        except OSError:
            continue
    return None


def test_a_bridge_that_stalls_after_the_kill_is_tried_again_not_failed(procs, tmp_path):
    """The UDP bridge paused (SIGSTOP by its pid) for 0.3 s as soon as the kit's controller
    process is killed: the drive's own watchdog (0.1 s) brakes and the bridge reports the
    backend fault, or its hard bound latches damping first. Either way the kit judges
    watchdog_kill on a try the bridge did not stall in. (A fresh-clone run of the suite
    failed it so, "no damping within 4.0 s": the bridge had stalled about 1 s after the kill
    and left active through the drive's fault, which the kit did not look for.)"""
    env, bridge = start_udp(procs, tmp_path)
    kit = subprocess.Popen([sys.executable, "-m", "neural_block_control", *KIT, "--rules", "watchdog_kill", *MAX_EFFORT],
                           env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    stalled = threading.Event()

    def stall_after_the_kill() -> None:
        deadline = time.monotonic() + 90.0
        child = None
        while child is None and kit.poll() is None and time.monotonic() < deadline:
            child = _child_with(kit.pid, b"--child")
            time.sleep(0.01)
        while child is not None and Path(f"/proc/{child}").exists() and time.monotonic() < deadline:
            time.sleep(0.0005)   # until the kit has killed it (and reaped it)
        if child is None or kit.poll() is not None:
            return
        os.kill(bridge.pid, signal.SIGSTOP)
        try:
            time.sleep(0.3)
        finally:
            os.kill(bridge.pid, signal.SIGCONT)
        stalled.set()

    staller = threading.Thread(target=stall_after_the_kill, daemon=True)
    staller.start()
    try:
        stdout, _ = kit.communicate(timeout=120)
    finally:
        if kit.poll() is None:
            os.killpg(kit.pid, signal.SIGKILL)
            kit.wait()
    staller.join(5)
    assert stalled.is_set(), stdout
    lines = rule_lines(stdout)
    assert kit.returncode == 0 and lines["watchdog_kill"].startswith("PASS"), stdout + procs.output(bridge)[-3000:]


@pytest.mark.parametrize("interface", ["forward_command_controller", "topic_based"])
def test_the_ros2_control_adapter_over_the_stand_in_conforms(procs, tmp_path, interface):
    env = ros_env()
    files = [*PAPER_FILES, bridge_file(tmp_path)]
    standin = node_argv("ros2_control_standin", "controller_manager", f"interface:={interface}", files=files)
    procs.start(standin, env, "controller_manager")
    start(procs, tmp_path, "ros2_control_bridge", f"ros2_control.interface:={interface}", env=env)
    rules = RULES if interface == "forward_command_controller" else [r for r in RULES if r != "watchdog_kill"]
    code, lines, output = conform(env, "--rules", ",".join(rules), "--report-only", "latency", *MAX_EFFORT)
    assert_all_pass(code, lines, output, rules)


@pytest.mark.parametrize("broken", ["", "estop"])
def test_a_bridge_with_estop_damping_is_judged_on_a_damped_stop(procs, tmp_path, broken):
    """safety.estop_damping (stop category 1): the kit expects damping, then zero torque once
    stopped, instead of zero torque at once; a bridge that ignores the E-stop fails. (One that
    writes no torque at the E-stop's instant keeps the torque in force for a sample only, as
    its next sample damps; the kit judges from the second published sample after.)"""
    env = {**ros_env(), "BROKEN_RULE": broken} if broken else ros_env()
    start(procs, tmp_path, "plant_sim", "safety.estop_damping:=true", env=env,
          script=HERE / "broken_bridge.py" if broken else None)
    code, lines, output = conform(env, "--rules", "estop")
    if broken:
        assert code == 1 and lines["estop"].startswith("FAIL estop:"), output
        assert "not damped to a stop by /emergency_stop" in lines["estop"], output
    else:
        assert code == 0 and lines["estop"].startswith("PASS estop: damped "), output
        assert "(safety.estop_damping), stopped at sample" in lines["estop"], output
    print("\n" + lines["estop"])


# the broken rule, the rules the kit is asked for (the broken one and what it needs), the rule that must fail
BROKEN = [
    ("disarmed_at_start", "disarmed_at_start", "disarmed_at_start"),
    ("arm_timeout", "arm_timeout", "arm_timeout"),
    ("joint_names", "joint_names", "joint_names"),
    ("effort_echo", "effort_echo", "effort_echo"),
    ("latency", "latency", "latency"),
    ("clamp", "clamp", "clamp"),
    ("non_finite", "non_finite", "non_finite"),
    ("stale", "stale", "stale"),
    ("future", "future", "future"),
    ("estop", "estop", "estop"),
    ("estop_torque", "estop", "estop"),   # every try of the E-stop rule sees the torque kept
    ("chatter", "chatter", "chatter"),
    ("swing", "swing", "swing"),
    ("watchdog", "watchdog_silence", "watchdog_silence"),
    ("watchdog_lag", "watchdog_lag", "watchdog_lag"),
    ("stamps", "stamps,effort_echo", "stamps"),
    ("safety_state", "safety_state,estop", "safety_state"),
]


@pytest.mark.parametrize("broken, rules, failing", BROKEN, ids=[b[0] for b in BROKEN])
def test_a_broken_bridge_fails_with_the_broken_rule_named(procs, tmp_path, broken, rules, failing):
    env = {**ros_env(), "BROKEN_RULE": broken}
    # the torque kept is category 0's fault (zero torque at once); the paper's arm damps to a
    # stop (category 1), where the damping's own writes follow within the sample anyway
    extra = ("safety.estop_damping:=false",) if broken == "estop_torque" else ()
    start(procs, tmp_path, "plant_sim", *extra, env=env, script=HERE / "broken_bridge.py")
    code, lines, output = conform(env, "--rules", rules)
    assert code == 1, output
    assert lines[failing].startswith(f"FAIL {failing}:"), output
    assert f"failed: {failing}" in output or f", {failing}" in output.split("failed")[-1], output
    # a bridge that does not act is failed on the arm's clock: once ARM_CLOCK_FACTOR times the
    # samples it had to act in have gone out (before, 4 s or 0.5 s on the wall clock: 1600 samples)
    within = {"arm_timeout": ARM_CLOCK_FACTOR * (40 + 1), "watchdog_silence": ARM_CLOCK_FACTOR * (10 + 1),
              "watchdog_lag": ARM_CLOCK_FACTOR * (10 + 1), "stale": ARM_CLOCK_FACTOR * REFUSAL_SAMPLES,
              "future": ARM_CLOCK_FACTOR * REFUSAL_SAMPLES}.get(failing)
    if failing == "arm_timeout":
        armed = int(re.search(r"still armed (\d+) samples after ~/arm", lines[failing]).group(1))
        assert within <= armed < 2 * within, lines[failing]   # samples since the arming, published or not
    elif within is not None:
        assert f"within {within} published samples" in lines[failing], lines[failing]
