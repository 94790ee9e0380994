"""The guards of docs/robustness.md on a real joint_controller node: the elbow's controller
runs as its own process, and the test is its plant over DDS (lockstep: it publishes the
elbow's state and reference window of sample k, waits for the command, integrates the arm;
the shoulder is controlled in the test process). Faults are injected into what the test
publishes: a glitch and an implausible reference, states that do not respond to the torque,
a NaN stretch, a restart of the controller. The node must do what the core does in process
(app/fault_probe.py's loop, the same faults): the efforts are compared to the bit."""
from __future__ import annotations

import math
import re
import signal
import time
from typing import Callable

import numpy as np
import pytest

from neural_block_control.app.fault_probe import Loop
from neural_block_control.core import guards
from neural_block_control.core.controllers import COMMON_SIGNALS
from neural_block_control.loop import codec as wire
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose

from ros_helpers import Processes, in_this_process, node_argv, ros_env

pytestmark = pytest.mark.ros

T = 0.0025
T_NS = 2_500_000
TAU_MAX = 15.0
RAMP_STEP = TAU_MAX * T / 0.02   # recovery.ramp_time 0.02 s: the bound on a step while ramping
JOINT = "elbow"


class Bench:
    """The test's side of the elbow's topics: publishes states and reference windows, keeps
    every command and signals message the node sends, by sample index."""

    def __init__(self, env: dict[str, str], realtime: bool = False) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        self.context = Context()
        with in_this_process(env):
            rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]),
                       signal_handler_options=SignalHandlerOptions.NO)
            self.node = rclpy.create_node("guard_bench", context=self.context, start_parameter_services=False)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # realtime: the node's state and command topics are best effort (docs/ros_interface.md, QoS)
        commands = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT) if realtime else reliable
        self.state_pub = self.node.create_publisher(JointState, f"/{JOINT}/state", reliable)
        self.reference_pub = self.node.create_publisher(JointTrajectory, f"/{JOINT}/reference", reliable)
        self.commands: dict[int, float] = {}
        self.signals: dict[int, dict[str, float]] = {}
        self.node.create_subscription(JointState, f"/{JOINT}/effort_command", self._on_command, commands, raw=True)
        self.node.create_subscription(JointState, f"/{JOINT}/controller_signals", self._on_signals,
                                      QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_command(self, data: bytes) -> None:
        ns, _, _, _, effort = wire.decode_joint_state(data)
        self.commands[ns // T_NS] = effort[0]

    def _on_signals(self, data: bytes) -> None:
        ns, names, values, _, _ = wire.decode_joint_state(data)
        self.signals[ns // T_NS] = dict(zip(names, values))

    def wait_for_controller(self, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if (self.state_pub.get_subscription_count() and self.reference_pub.get_subscription_count()
                    and self.node.count_publishers(f"/{JOINT}/effort_command")
                    and self.node.count_publishers(f"/{JOINT}/controller_signals")):
                settle = time.monotonic() + 0.5  # let the node's endpoints match ours too
                while time.monotonic() < settle:
                    self.executor.spin_once(timeout_sec=0.05)
                return
            self.executor.spin_once(timeout_sec=0.05)
        raise TimeoutError("the joint controller's topics did not appear")

    def exchange(self, k: int, q: float, dq: float, applied: float, window: list[float],
                 command: bool = True) -> float:
        """Publish sample k (its window first), return the node's command for it (`command`
        False: wait for its signals only; NaN when no command came)."""
        messages = [(self.reference_pub, wire.encode_trajectory(k * T_NS, JOINT, window, [0.0] * len(window),
                                                                [0.0] * len(window), T_NS)),
                    (self.state_pub, wire.encode_joint_state(k * T_NS, (JOINT,), (q,), (dq,), (applied,)))]
        for pub, data in messages:
            pub.publish(data)
        deadline = time.monotonic() + 10.0
        retry = time.monotonic() + 1.0
        while (command and k not in self.commands) or k not in self.signals:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no command for sample {k}")
            if k == 0 and time.monotonic() > retry:
                # sample 0 went out before every endpoint matched: again, as plant_sim does (a
                # node that had it answers a repeated stamp with its command again)
                for pub, data in messages:
                    pub.publish(data)
                retry = time.monotonic() + 1.0
            self.executor.spin_once(timeout_sec=0.05)
        return self.commands.get(k, math.nan)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def rig(tmp_path):
    """(env, processes, bench): an isolated domain, the elbow's controller started, the bench."""
    env = ros_env()
    procs = Processes(tmp_path)
    bench = Bench(env)
    try:
        yield env, procs, bench
    finally:
        bench.close()
        procs.stop_all()


def start_controller(procs: Processes, env: dict[str, str], bench: Bench, name: str = "elbow_controller",
                     *params: str):
    proc = procs.start(node_argv("joint_controller", "elbow_controller", *params), env, name)
    bench.wait_for_controller()
    return proc


StateFault = Callable[[int, float, float], "tuple[float, float] | None"]


def closed_loop(bench: Bench, steps: int, *, state: StateFault | None = None,
                reference: Callable[[int, list], "list | None"] | None = None,
                off: Callable[[int], bool] | None = None,
                before: Callable[[int], None] | None = None) -> np.ndarray:
    """The paper experiment, the elbow over DDS with the faults; the elbow's efforts."""
    exp = compose("paper", "neural")
    _, plant = factory.plant(exp.plant)
    refs = [factory.reference(exp.references[j]) for j in exp.joints]
    shoulder = factory.joint_controller(exp.controllers["shoulder"], "shoulder_controller")
    shoulder.reset(0.0, 0.0)
    applied = [0.0, 0.0]
    efforts = []
    for k in range(steps):
        if before is not None:
            before(k)
        q, dq = plant.measured()
        u0 = shoulder.step(q[0], dq[0], refs[0].preview(k, T), applied[0], k).effort
        q1, dq1 = (state(k, q[1], dq[1]) if state else None) or (q[1], dq[1])
        window = refs[1].preview(k, T)
        window = (reference(k, window) if reference else None) or window
        u1 = 0.0 if off is not None and off(k) else bench.exchange(k, q1, dq1, applied[1], window)
        efforts.append(u1)
        applied = plant.step([u0, u1]).tolist()
    return np.array(efforts)


def in_process(steps: int, **faults) -> np.ndarray:
    """The same faults on the core's controller in one process (app/fault_probe.py's loop)."""
    trace = Loop(compose("paper", "neural")).run(steps, **faults)
    return trace.effort[:, 1]


def assert_ramps_back(bench: Bench, efforts: np.ndarray, k0: int) -> None:
    """From sample k0 on (the first after a refused stretch or a restart, whose torque was
    zero) the torque moves at most one ramp step a sample until it reaches the law's."""
    k = k0
    assert bench.signals[k0]["ramp_active"] == 1.0
    previous = 0.0
    while bench.signals[k]["ramp_active"]:
        assert abs(efforts[k] - previous) <= RAMP_STEP + 1e-9, (k, efforts[k], previous)
        previous = efforts[k]
        k += 1
    assert 1 < k - k0 < 40 and efforts[k] == bench.signals[k]["effort_law"]


def glitch(k: int, q: float, dq: float):
    return (100.0, dq) if k == 200 else None


def bad_reference(k: int, window: list):
    return [window[0], 50.0, window[2]] if k == 300 else None


def test_a_glitch_and_an_implausible_reference_are_refused_and_cost_no_torque(rig):
    """One state at q = 100 rad and one window with x_d(k+1) = 50 rad: each sample refused
    (zero effort) with its reason in the signals and the log, the torque back through the
    ramp, nothing at the limit, the efforts those of the core in process (before the guards
    the glitch alone gave 205 samples at the limit)."""
    env, procs, bench = rig
    proc = start_controller(procs, env, bench)
    efforts = closed_loop(bench, 400, state=glitch, reference=bad_reference)
    np.testing.assert_array_equal(efforts, in_process(400, state=glitch, reference=bad_reference))
    assert efforts[200] == 0.0 and efforts[300] == 0.0
    assert bench.signals[200]["guard_reason"] == guards.POSITION
    assert bench.signals[300]["guard_reason"] == guards.REFERENCE_POSITION
    assert bench.signals[399]["guard_refused"] == 2.0 and bench.signals[399]["divergence_resets"] == 0.0
    assert np.abs(efforts).max() < TAU_MAX
    assert_ramps_back(bench, efforts, 201)
    assert_ramps_back(bench, efforts, 301)
    procs.stop_all()
    log = procs.output(proc)
    assert "refused sample 200 (zero effort): position 100.0 rad outside" in log, log[-2000:]
    assert "refused sample 300 (zero effort): reference x_d(k+1) = 50.0 rad outside" in log, log[-2000:]
    assert "sample 201 accepted after 1 refused" in log


def test_states_that_do_not_respond_are_flagged_reset_then_latched(rig):
    """States at rest at exactly q = 0 while the reference moves: the identifier cannot
    learn (its regressor is 0), the law saturates. Flagged and reset within 1 s; after three
    resets within 10 s the controller latches at zero torque; P stays bounded."""
    env, procs, bench = rig
    proc = start_controller(procs, env, bench)
    exp = compose("paper", "neural")
    ref = factory.reference(exp.references[JOINT])
    efforts = []
    for k in range(1200):
        efforts.append(bench.exchange(k, 0.0, 0.0, efforts[-1] if efforts else 0.0, ref.preview(k, T)))
        if bench.signals[k]["guard_reason"] == guards.LATCHED:
            break
    flags = [k for k in sorted(bench.signals) if bench.signals[k]["divergence"] > 0]
    assert flags and flags[0] * T <= 1.0, flags
    assert bench.signals[flags[0]]["divergence"] == guards.SATURATION
    latched = [k for k in sorted(bench.signals) if bench.signals[k]["guard_reason"] == guards.LATCHED]
    assert len(flags) == 3 and latched and latched[0] == flags[2] + 1, (flags, latched)
    assert efforts[-1] == 0.0
    assert max(s["p2_max"] for s in bench.signals.values()) <= 900000.0 + 50.0 * 24000  # 60 s of q
    procs.stop_all()
    log = procs.output(proc)
    assert "divergence (saturated for" in log and "the identifier restarts from its initial weights" in log
    assert "latched after 3 divergence resets within 10 s" in log, log[-2000:]


@pytest.mark.timing
def test_a_latched_realtime_controller_stops_commanding_so_the_plant_damps(tmp_path):
    """In realtime the latch sends no command at all: the plant's watchdog then takes the
    joint to its latched damped state (docs/hardware_bridge.md), which zero torque is not."""
    env = ros_env()
    procs = Processes(tmp_path)
    bench = Bench(env, realtime=True)
    try:
        proc = start_controller(procs, env, bench, "elbow_controller", "mode:=realtime", "thread_priority:=0")
        ref = factory.reference(compose("paper", "neural").references[JOINT])
        latched = None  # the sample of the third divergence flag: it latches
        for k in range(1500):
            bench.exchange(k, 0.0, 0.0, 0.0, ref.preview(k, T), command=False)
            if latched is None and bench.signals[k]["divergence_resets"] == 3:
                latched = k
            if latched is not None and k >= latched + 40:
                break
        assert latched is not None and latched * T < 4.0, latched
        time.sleep(0.2)
        bench.executor.spin_once(timeout_sec=0.1)
        assert latched - 1 in bench.commands and len(bench.commands) > 0.9 * latched  # commanded until then
        assert [k for k in bench.commands if k >= latched] == []   # silent from the latch on
        assert all(bench.signals[k]["guard_reason"] == guards.LATCHED for k in range(latched + 1, latched + 41))
        procs.stop_all()
        log = procs.output(proc)
        assert "no more commands: the plant's watchdog takes the joint to its damped state" in log, log[-2000:]
        assert "latched 41" in log   # the node's count of samples it did not command
    finally:
        bench.close()
        procs.stop_all()


@pytest.mark.timing
def test_a_realtime_controller_that_refuses_its_input_sends_no_command(tmp_path):
    """In realtime a refused sample sends no command: the bridge holds the torque it applies
    and, after watchdog_periods of them, latches damping. A zero would be a valid command the
    watchdog is fed with, and on a vertical arm the joint falls under it for as long as the
    input stays bad. States at q = 100 rad for samples 200-229 (at rest at a standing
    reference otherwise): no command for any of them, each refused with its reason in the
    signals; commanded before, and again after."""
    env = ros_env()
    procs = Processes(tmp_path)
    bench = Bench(env, realtime=True)
    try:
        proc = start_controller(procs, env, bench, "elbow_controller", "mode:=realtime", "thread_priority:=0")
        for k in range(300):
            bench.exchange(k, 100.0 if 200 <= k < 230 else 0.0, 0.0, 0.0, [0.0, 0.0, 0.0], command=False)
        time.sleep(0.2)
        bench.executor.spin_once(timeout_sec=0.1)
        assert [k for k in bench.commands if 200 <= k < 230] == []
        assert all(bench.signals[k]["guard_reason"] == guards.POSITION for k in range(200, 230))
        assert len([k for k in bench.commands if k < 200]) > 0.9 * 200
        assert len([k for k in bench.commands if k >= 230]) > 0.9 * 70
        procs.stop_all()
        log = procs.output(proc)
        assert "refused sample 200 (no command: the bridge holds its torque): position 100.0 rad outside" in log, \
            log[-2000:]
        assert "refused_input 30" in log, log[-2000:]
    finally:
        bench.close()
        procs.stop_all()


def nan_stretch(k: int, q: float, dq: float):
    return (math.nan, math.nan) if 200 <= k < 400 else None


def test_after_a_nan_stretch_the_torque_ramps_back_and_the_law_re_engages(rig):
    """200 NaN states (0.5 s of zero torque: the elbow falls away from its reference): the
    torque comes back at a bounded rate, the law re-engages from where the joint is, nothing
    reaches the limit."""
    env, procs, bench = rig
    start_controller(procs, env, bench)
    efforts = closed_loop(bench, 800, state=nan_stretch)
    np.testing.assert_array_equal(efforts, in_process(800, state=nan_stretch))
    assert np.all(efforts[200:400] == 0.0)
    assert all(bench.signals[k]["guard_reason"] == guards.NON_FINITE for k in range(200, 400))
    assert_ramps_back(bench, efforts, 400)
    offsets = [bench.signals[k]["reference_offset"] for k in range(400, 800)]
    assert abs(offsets[0]) > 1.0 and offsets[-1] == 0.0   # re-engaged 1.9 rad away, joined in 0.75 s
    assert np.abs(efforts).max() < TAU_MAX


def test_a_restarted_controller_ramps_from_the_applied_torque(rig):
    """The elbow's controller is stopped (SIGINT) at sample 200, the drive holds zero torque
    for 0.5 s, a new controller starts from the state it finds: its first command is one
    ramp step from zero, and no sample reaches the limit (before the guards: 135 samples at
    the limit pulling a 0.74 rad error back)."""
    env, procs, bench = rig
    first = start_controller(procs, env, bench)

    def before(k: int) -> None:
        if k == 200:
            first.send_signal(signal.SIGINT)
            first.wait(10)
            bench.commands.clear()
            bench.signals.clear()
        if k == 400:
            start_controller(procs, env, bench, "elbow_controller_2")

    efforts = closed_loop(bench, 800, off=lambda k: 200 <= k < 400, before=before)
    np.testing.assert_array_equal(efforts, in_process(800, off=lambda k: 200 <= k < 400, restart_at=400))
    assert_ramps_back(bench, efforts, 400)
    assert abs(bench.signals[400]["reference_offset"]) > 1.0
    assert np.abs(efforts[400:]).max() < TAU_MAX
    assert set(bench.signals) == set(range(400, 800))
    assert tuple(bench.signals[400])[:len(COMMON_SIGNALS)] == COMMON_SIGNALS


@pytest.mark.timing
def test_a_latched_controller_hands_the_arm_to_the_plants_damping(tmp_path):
    """The whole chain over DDS, realtime: a divergence guard set to flag short saturations
    (0.05 s) latches the elbow's controller on the 2 kg payload run; its silence trips the
    plant's watchdog, which latches damping (docs/hardware_bridge.md). The plant's chatter rule
    is off: the elbow's saturations can latch it too, and once it came first (20 of the last
    40 samples at the limit, before the third reset), which is not the chain under test."""
    from ros_helpers import host_stall, nbc, safety_exits

    for attempt in (1, 2):
        out = tmp_path / f"run{attempt}"
        result = nbc("run", "--mode", "realtime", "--scenario", "payload_2kg", "--duration", "2.0", "--no-bag",
                     "--set", "elbow_controller.divergence.saturation_time=0.05",
                     "--set", "plant_sim.safety.chatter_window=0", "--quiet", "--out", str(out),
                     env=ros_env(), timeout=120)
        assert result.returncode == 0, result.stdout + result.stderr
        elbow = (out / "logs" / "elbow_controller.log").read_text()
        plant = (out / "logs" / "plant_sim.log").read_text()
        # the shoulder's controller never stops here: a watchdog latch that names it is a stall
        # of the host that silenced the whole loop (seen once, 70 ms into a run), not the rule
        if not host_stall(safety_exits(plant), silent=("elbow",)):
            break
    assert "latched after 3 divergence resets within 10 s" in elbow, elbow[-2000:]
    assert "active -> damping: watchdog: no valid command for 10 periods from elbow" in plant, plant[-2000:]
    # suspended in realtime, the shoulder's controller sends nothing the damped bridge would
    # refuse (before, each of its zero commands was refused and counted: ~550 in this run)
    refused = re.search(r"refused_while_latched (\d+)", plant)
    assert refused is None or int(refused.group(1)) <= 3, plant[-2000:]   # (in flight at the latch)
    shoulder = (out / "logs" / "shoulder_controller.log").read_text()
    assert int(re.search(r"suspended (\d+),", shoulder).group(1)) > 100, shoulder[-2000:]
