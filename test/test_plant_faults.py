"""The fault probe of the plant side, re-run against plant_sim over real DDS (realtime): each
fault must end in the safe outcome. One plant_sim process per test; the controllers are a
scripted node in this process (it answers every state and sends the probe's commands at
chosen samples) or the real ones (the kill -9 test)."""
from __future__ import annotations

import math
import os
import re
import signal
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import pytest

from neural_block_control.loop import codec as wire
from neural_block_control.loop.safety import STATE_CODES
from neural_block_control.params.schema import PLANT_SIM

from ros_helpers import (PAPER_FILES, ROOT, counts_in_log, drive_argv, host_stall, in_this_process, node_argv,
                         ros_env, safety_exits)

pytestmark = [pytest.mark.ros, pytest.mark.timing]

T = 0.0025
T_NS = 2_500_000
JOINTS = ("shoulder", "elbow")
ACTIVE, DAMPING, STOPPED, DISARMED = (STATE_CODES[s] for s in ("active", "damping", "stopped", "disarmed"))


def plant_file(tmp_path: Path, **values) -> Path:
    """A parameter file for plant_sim, appended last (a node's own section beats `-p`)."""
    lines = ["plant_sim:", "  ros__parameters:"]
    lines += [f"    {k}: {v!r}" if not isinstance(v, str) else f"    {k}: '{v}'" for k, v in values.items()]
    path = tmp_path / "plant_override.yaml"
    path.write_text("\n".join(lines).replace("True", "true").replace("False", "false") + "\n")
    return path


class Recorder:
    """Records step_timing rows and the applied torques of /joint_states as they come."""

    def __init__(self, node) -> None:
        from sensor_msgs.msg import JointState

        from neural_block_control.nodes.common import JOINT_STATES_QOS, RECORD_QOS

        self.rows: dict[int, dict[str, float]] = {}
        self.efforts: dict[int, list[float]] = {}   # sample k -> torque applied over it
        self.velocities: dict[int, list[float]] = {}   # sample k -> velocity at its instant
        self.newest = -1
        node.create_subscription(JointState, "/plant_sim/step_timing", self._on_timing, RECORD_QOS, raw=True)
        node.create_subscription(JointState, "/joint_states", self._on_joint_states, JOINT_STATES_QOS, raw=True)

    def _on_timing(self, data: bytes) -> None:
        ns, names, values, _, _ = wire.decode_joint_state(data)
        self.rows[ns // T_NS] = dict(zip(names, values))
        self.newest = max(self.newest, ns // T_NS)

    def _on_joint_states(self, data: bytes) -> None:
        ns, _, _, velocity, effort = wire.decode_joint_state(data)   # the state of k + 1 carries sample k's
        self.efforts[ns // T_NS - 1] = list(effort)
        self.velocities[ns // T_NS] = list(velocity)

    def state(self) -> float:
        """The safety state in the newest step_timing row (NaN before the first)."""
        return self.rows[self.newest]["safety_state"] if self.newest >= 0 else math.nan


class _Spinning:
    """What the test's own nodes share: waiting on their executor, and calling a service."""

    context: object
    executor: object

    def spin_until(self, condition, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, "timed out"
            self.executor.spin_once(0.01)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(0.01)

    def call(self, service: str, timeout: float = 5.0) -> tuple[bool, str]:
        return call_trigger(self.context, self.executor, service, timeout)


class ScriptedLoop(_Spinning):
    """Both joints' 'controllers' and 'reference generators' as far as the plant's start
    check sees them, answering each state with `policy(joint, k)`, plus a second publisher
    of the elbow's command topic (present before the start) for the probe's faults."""

    def __init__(self, env: dict[str, str], policy) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool
        from trajectory_msgs.msg import JointTrajectory

        from neural_block_control.nodes.common import CLOCK_QOS, REFERENCE_QOS, loop_qos
        from neural_block_control.nodes.executor import LeanExecutor

        self.context = Context()
        with in_this_process(env):
            rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]),
                       signal_handler_options=SignalHandlerOptions.NO)
        qos = loop_qos("realtime", "reliable", 10)  # as the plant's in these tests: nothing lost
        self.node = rclpy.create_node("scripted_loop", context=self.context)
        self.intruder = rclpy.create_node("intruder", context=self.context)
        self.policy = policy
        self.k = -1
        self.commands = [self.node.create_publisher(JointState, f"/{j}/effort_command", qos) for j in JOINTS]
        self.extra = self.intruder.create_publisher(JointState, "/elbow/effort_command", qos)
        self.estop = self.intruder.create_publisher(Bool, "/emergency_stop", 10)
        for i, joint in enumerate(JOINTS):
            self.node.create_subscription(JointState, f"/{joint}/state",
                                          lambda data, i=i: self._on_state(i, data), qos, raw=True)
            self.node.create_subscription(JointTrajectory, f"/{joint}/reference", lambda _d: None,
                                          REFERENCE_QOS, raw=True)
            self.node.create_publisher(JointTrajectory, f"/{joint}/reference", REFERENCE_QOS)
        self.node.create_subscription(Clock, "/clock", lambda _d: None, CLOCK_QOS, raw=True)
        self.recorder = Recorder(self.node)
        self.executor = LeanExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.intruder)

    def _on_state(self, i: int, data: bytes) -> None:
        ns = wire.decode_joint_state(data)[0]
        self.k = max(self.k, ns // T_NS)
        effort = self.policy(JOINTS[i], ns // T_NS)
        if effort is not None:
            self.commands[i].publish(wire.encode_joint_state(ns, (JOINTS[i],), (), (), (effort,)))

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        self.intruder.destroy_node()
        rclpy.try_shutdown(context=self.context)


def call_service(context, loop_executor, srv_type, service: str, request, timeout: float = 5.0):
    """A service's response, called from a node of its own (the lean executor runs no
    clients), spinning `loop_executor` meanwhile so the test's own subscriptions go on."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node("service_client", context=context)
    try:
        client = node.create_client(srv_type, service)
        assert client.wait_for_service(timeout_sec=timeout), service
        future = client.call_async(request)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:   # the loop's answers go on meanwhile
            executor.spin_once(0.0)
            loop_executor.spin_once(0.001)
        executor.shutdown()
        assert future.done(), f"{service} did not answer"
        return future.result()
    finally:
        node.destroy_node()


def call_trigger(context, loop_executor, service: str, timeout: float = 5.0) -> tuple[bool, str]:
    """std_srvs/Trigger: (success, message)."""
    from std_srvs.srv import Trigger

    response = call_service(context, loop_executor, Trigger, service, Trigger.Request(), timeout)
    return response.success, response.message


def get_parameter(context, loop_executor, node: str, name: str):
    """A node's parameter value, over its parameter service (rcl_interfaces/GetParameters)."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    response = call_service(context, loop_executor, GetParameters, f"/{node}/get_parameters",
                            GetParameters.Request(names=[name]))
    return parameter_value_to_python(response.values[0])


def test_the_probes_faults_end_safe_over_dds(procs, tmp_path):
    """Disarmed until armed; then a command stamped 2000 samples ahead, an empty name,
    truncated and foreign-endian bytes and a NaN from a second publisher, +1000 N m from the
    controller: refused or clamped and counted, the plant keeps running; the E-stop disarms
    at once and blocks arming until released. The second publisher was there before the
    start and did not hold it up."""
    from std_msgs.msg import Bool

    env = ros_env()
    plan: dict[str, int] = {}

    def policy(joint: str, k: int) -> float:
        if joint == "elbow" and k >= plan.get("clamp", k + 1) and "clamped_at" not in plan:
            plan["clamped_at"] = k   # once, on the first state from then on
            return 1000.0
        return 5.0 if joint == "shoulder" else 0.5

    loop = ScriptedLoop(env, policy)
    rec = loop.recorder
    # reliable, keep last 10: the probe's messages must all reach the plant (with best effort,
    # keep last 1, a command that follows at once would replace one in the reader's history)
    # the E-stop of category 0 (the paper's arm's overlay damps to a stop, category 1: the
    # conformance kit's estop rule judges that over DDS, test_conform.py)
    override = plant_file(tmp_path, mode="realtime", duration=3.0, auto_arm=False, thread_priority=0,
                          wait_for_subscribers=["/plant_sim/step_timing"], **{"qos.reliability": "reliable",
                                                                              "qos.depth": 10,
                                                                              "safety.estop_damping": False})
    plant = procs.start(node_argv("plant_sim", "plant_sim", files=[*PAPER_FILES, override]), env, "plant_sim")
    try:
        t0 = time.monotonic()
        loop.spin_until(lambda: rec.newest >= 40, timeout=40)
        start_s = time.monotonic() - t0
        assert loop.call("/plant_sim/arm")[0]
        loop.spin_until(lambda: rec.state() == ACTIVE, timeout=5)
        k = loop.k
        faults = [
            wire.encode_joint_state((k + 2000) * T_NS, ("elbow",), (), (), (15.0,)),   # the future
            wire.encode_joint_state(k * T_NS, ("",), (), (), (15.0,)),                 # no joint
            wire.encode_joint_state(k * T_NS, ("elbow",), (), (), (15.0,))[:-6],       # truncated
            b"\x00\x00\x00\x00" + wire.encode_joint_state(k * T_NS, ("elbow",), (), (), (15.0,))[4:],
            wire.encode_joint_state(k * T_NS, ("elbow",), (), (), (math.nan,)),
        ]
        for data in faults:  # spaced: the plant's reader keeps the last 1 (best effort)
            loop.extra.publish(data)
            loop.spin_until(lambda n=loop.k: loop.k >= n + 2, timeout=5)
        plan["clamp"] = loop.k + 10
        loop.spin_until(lambda: loop.k >= plan["clamp"] + 20, timeout=5)
        loop.estop.publish(Bool(data=True))
        loop.spin_until(lambda: rec.state() == DISARMED, timeout=5)
        k_stop = loop.k
        refused_arm = loop.call("/plant_sim/arm")
        loop.estop.publish(Bool(data=False))
        loop.spin_until(lambda: loop.k >= k_stop + 60, timeout=5)
        rearmed = loop.call("/plant_sim/arm")
        loop.spin_until(lambda: plant.poll() is not None, timeout=20)
        assert plant.wait(timeout=5) == 0, procs.output(plant)
        for _ in range(20):
            loop.executor.spin_once(0.01)
    finally:
        loop.close()
    log = procs.output(plant)
    counts = counts_in_log(log)
    rows, efforts = rec.rows, rec.efforts
    print(f"\nstart with a second publisher present: {start_s:.1f} s; counts {counts}")
    assert "intruder publishes /elbow/effort_command but is no controller of the loop" in log
    assert start_s < 15.0  # the probe's extra publisher held the start up for 40 s
    assert counts["refused_future"] == 1 and counts["refused_wrong_joint"] == 1
    assert counts["refused_malformed"] == 2 and counts["refused_non_finite"] == 1
    assert counts["clamped"] == 1 and counts["refused_while_disarmed"] >= 40
    assert not refused_arm[0] and "emergency stop" in refused_arm[1] and rearmed[0]
    # disarmed before the arm request: zero torque although the commands came
    first_active = min(k for k, r in rows.items() if r["safety_state"] == ACTIVE)
    assert first_active >= 40 and all(efforts[k] == [0.0, 0.0] for k in range(first_active) if k in efforts)
    # the command 2000 samples ahead never acted: the elbow kept its controller's 0.5 N m,
    # except the clamped +1000 (15 N m from its arrival) in its one sample
    clamp = plan["clamped_at"]
    # the clamped command acts from its arrival (within the watchdog's span of its sample,
    # else it would be too old) until the next command of the elbow's arrives
    clamped = range(clamp, clamp + 12)
    stop = min(k for k, r in rows.items() if k > first_active and r["safety_state"] == DISARMED)
    for k in range(first_active + 2, stop):
        if k in efforts and k not in clamped:
            assert efforts[k][1] == pytest.approx(0.5, abs=1e-9), (k, efforts[k])
    assert 0.5 < max(efforts[k][1] for k in clamped if k in efforts) <= 15.0
    assert max(abs(e[1]) for e in efforts.values()) <= 15.0
    # the E-stop: zero torque from the sample after it (it acts within its own sample)
    rearm = min(k for k, r in rows.items() if k > stop and r["safety_state"] == ACTIVE)
    assert all(efforts[k] == [0.0, 0.0] for k in range(stop + 1, rearm) if k in efforts)
    assert rearm - stop >= 60


def test_an_emergency_stop_engaged_before_the_bridge_starts_blocks_arming(procs, tmp_path):
    """A supervisor's soft E-stop publisher (latched: transient local) engages before plant_sim
    starts. The bridge, started after, sees it: ~/arm is refused until the supervisor
    releases it, then granted; each is said once (the bridge reads the topic on two
    subscriptions, and drops the copies). (Before, it read the topic volatile only: the
    E-stop was never seen, and the arm request was granted.)"""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Bool

    env = ros_env()
    loop = ScriptedLoop(env, lambda joint, k: 0.0)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    supervisor = loop.intruder.create_publisher(Bool, "/emergency_stop", latched)
    supervisor.publish(Bool(data=True))
    override = plant_file(tmp_path, mode="realtime", duration=0.0, auto_arm=False, thread_priority=0,
                          watchdog_max_lag=10, wait_for_subscribers=["/plant_sim/step_timing"],
                          **{"qos.reliability": "reliable", "qos.depth": 10})
    plant = procs.start(node_argv("plant_sim", "plant_sim", files=[*PAPER_FILES, override]), env, "plant_sim")
    try:
        loop.spin_until(lambda: loop.recorder.newest >= 100, timeout=40)
        refused = loop.call("/plant_sim/arm")
        supervisor.publish(Bool(data=False))
        loop.spin_for(0.3)
        granted = loop.call("/plant_sim/arm")
        loop.spin_until(lambda: loop.recorder.state() == ACTIVE, timeout=5)
    finally:
        loop.close()
    procs.stop_all()
    log = procs.output(plant)
    assert not refused[0] and "the emergency stop is engaged" in refused[1], refused
    assert granted[0], granted
    assert log.count("emergency stop engaged") == 1 and log.count("emergency stop released") == 1, log[-2000:]


#: the drive's clock (s since it started) at which its fault begins: the UDP bridge was
#: active 0.5-4.6 s after the drive started (DDS discovery)
DRIVE_FAULT_S = 5.0


def _up(procs, proc) -> None:
    """Until `proc` has written its first line (its participant is up) or exited. A bridge
    that joined this process's participant found it at once or 2-3 s later (docs/benchmarks.md,
    "Waiting for the graph"); the scripted loop that joins the bridge finds it at once."""
    procs.wait_for_output(proc, timeout=40.0)


def _udp_fault_run(procs, tmp_path: Path, attempt: int, fault: list[str],
                   ended=lambda rec: rec.state() not in (ACTIVE, math.nan), act=None,
                   **parameters) -> tuple[Recorder, str, str]:
    """The UDP bridge over the drive emulator with `fault` (its arguments, starting at
    DRIVE_FAULT_S), commanded by the scripted loop, until `ended(recorder)`; `act(loop)` once
    the loop is active; `parameters` for both (plant_sim's section). Returns what was
    recorded, the bridge's log, the drive's."""
    from neural_block_control.app.bridges import free_udp_port

    env = ros_env()
    run = tmp_path / f"run{attempt}"
    run.mkdir()
    # realtime, disarmed, no end; reliable as the scripted loop's topics; at the default
    # scheduler, as the scripted loop in this process is. That loop (Python, at the default
    # scheduler, beside a drive at SCHED_FIFO 60) answers 2-3 samples late now and then, which
    # the watchdog rightly takes for a dead controller after 10 such periods (in 2 of 4 runs):
    # here every command up to the watchdog's span counts as an answer
    override = plant_file(run, mode="realtime", duration=0.0, auto_arm=False, thread_priority=0,
                          watchdog_max_lag=10,
                          wait_for_subscribers=["/plant_sim/step_timing"],
                          **{"qos.reliability": "reliable", "qos.depth": 10, **parameters})
    files = [*PAPER_FILES, override]
    port = free_udp_port()
    command = drive_argv(port, files, *fault)
    started = time.monotonic()   # before the drive's clock starts
    drive = procs.start(command, env, f"drive_emulator{attempt}")
    bridge = procs.start(node_argv("udp_bridge", "plant_sim", f"drive.port:={port}", files=files), env,
                         f"udp_bridge{attempt}")
    _up(procs, bridge)
    loop = ScriptedLoop(env, lambda joint, k: 5.0 if joint == "shoulder" else 0.5)
    rec = loop.recorder
    try:
        loop.spin_until(lambda: rec.newest >= 200, timeout=40)   # past the start's first messages
        assert loop.call("/plant_sim/arm")[0]
        loop.spin_until(lambda: rec.state() == ACTIVE, timeout=5)
        assert time.monotonic() - started < DRIVE_FAULT_S - 0.5, "the loop went active too late for the fault"
        if act is not None:
            act(loop)
        loop.spin_until(lambda: rec.newest >= 0 and ended(rec), timeout=DRIVE_FAULT_S + 10)
        loop.spin_for(0.5)
    finally:
        loop.close()
    procs.stop_all()
    return rec, procs.output(bridge), procs.output(drive)


def test_a_drive_whose_encoder_fails_ends_in_damping_not_in_torque(procs, tmp_path):
    """The drive reports the elbow's position and velocity as NaN from 5 s on; the scripted
    controllers answer every state, the NaN ones too (no guard of a controller's helps here).
    The bridge latches damping at the first such state and names the elbow; the elbow's torque
    is zero from then on (before, the layer passed the sample, and its damper would have
    written the damping bound for -Kd NaN); the shoulder is damped within its bound; the arm
    stays in damping, latched (an arm that cannot be seen is not still)."""
    fault = ["--encoder-fault", "elbow", repr(DRIVE_FAULT_S)]
    rec, log, _ = _udp_fault_run(procs, tmp_path, 1, fault)
    exits = safety_exits(log)
    if exits and "active -> damping: watchdog: " in exits[0]:
        # the watchdog before the fault: a stall of the host or of this process (which answers
        # the states) longer than its span; once more
        rec, log, _ = _udp_fault_run(procs, tmp_path, 2, fault)
    exits = safety_exits(log)
    assert exits and "active -> damping: measurement: no finite position and velocity" in exits[0], exits or log
    assert "from elbow (q = nan, dq = nan)" in exits[0], exits
    rows, efforts = rec.rows, rec.efforts
    first_active = min(k for k, r in rows.items() if r["safety_state"] == ACTIVE)
    unseen = min(k for k, v in rec.velocities.items() if math.isnan(v[1]))
    assert unseen > first_active + 40
    assert all(math.isfinite(v[1]) for k, v in rec.velocities.items() if k < unseen)
    assert all(r["safety_state"] == ACTIVE for k, r in rows.items() if first_active <= k < unseen)
    assert all(r["safety_state"] == DAMPING for k, r in rows.items() if k >= unseen)   # latched, not stopped
    assert max(rows) > unseen + 100
    for k in range(first_active + 4, unseen):
        if k in efforts:
            assert efforts[k] == [pytest.approx(5.0, abs=1e-9), pytest.approx(0.5, abs=1e-9)], (k, efforts[k])
    after = [efforts[k] for k in range(unseen + 2, max(efforts) + 1) if k in efforts]
    assert len(after) > 100 and all(e[1] == 0.0 for e in after), after[:5]
    assert all(abs(e[0]) <= 0.3 * 150.0 + 1e-9 for e in after)
    print(f"\nencoder fault: first NaN state at sample {unseen}, {exits[0].split('safety: ', 1)[1]}")


@pytest.mark.parametrize(("fault", "said", "implausible"), [
    (["--encoder-glitch", "elbow", repr(DRIVE_FAULT_S), "1.0"], "encoder glitch of elbow at {} s (1.0 rad)",
     r"implausible position of elbow at sample \d+: it moved 1(\.0\d*)? rad in"),
    (["--velocity-glitch", "elbow", repr(DRIVE_FAULT_S), "100.0"], "velocity glitch of elbow at {} s (100.0 rad/s)",
     r"implausible velocity of elbow at sample \d+: dq = 10\d\.\d+ rad/s, beyond 4 x its velocity_max 8"),
], ids=["position", "velocity"])
def test_a_drive_whose_reading_glitches_ends_in_damping_not_in_a_torque_against_it(procs, tmp_path, fault, said,
                                                                                    implausible):
    """The drive reports the elbow's position 1 rad off for 5 ms at 5 s (a bit error), its
    velocity as measured; or its velocity 100 rad/s off (a spike of its velocity estimate), its
    position as measured. Between the drive's stamped states the first is 400 rad/s; both are
    beyond 4 x the elbow's velocity_max of 8, no motion of the arm: the UDP bridge latches
    damping at the first such state and names the elbow; the elbow's torque is zero there, the
    glitch is counted `implausible`, and the loop never goes active again. (Before, the layer
    took the position's reading for where the elbow was; the velocity's bound had been tested
    in process only.)"""
    rec, log, drive_log = _udp_fault_run(procs, tmp_path, 1, fault)
    exits = safety_exits(log)
    if exits and "active -> damping: watchdog: " in exits[0]:   # a stall of the host first; once more
        rec, log, drive_log = _udp_fault_run(procs, tmp_path, 2, fault)
        exits = safety_exits(log)
    assert said.format(DRIVE_FAULT_S) in drive_log, drive_log[-1000:]
    assert exits and "active -> damping: measurement: no finite, plausible position and velocity" in exits[0], \
        exits or log[-2000:]
    assert "from elbow (q = " in exits[0], exits
    assert re.search(implausible, log), log[-2000:]
    damping = min(k for k, r in rec.rows.items() if r["safety_state"] == DAMPING)
    # latched: damped (the elbow seen again after the glitch), then stopped once still; never active
    assert {r["safety_state"] for k, r in rec.rows.items() if k >= damping} <= {DAMPING, STOPPED}
    print(f"\n{fault[0][2:]}: {exits[0].split('safety: ', 1)[1]}")


def test_a_bridge_that_loses_the_drives_states_falls_silent_so_the_drive_brakes(procs, tmp_path):
    """The drive's states stop reaching the bridge for 0.3 s from 5 s on, the commands still
    getting through. The bridge faults (no state for drive.state_timeout), disarms and sends
    the drive nothing more, so the drive's own watchdog latches FAULT and it brakes from its
    own encoders; its states, when they come back, say FAULT. (Before, the bridge's zero-torque
    keep-alives kept the drive enabled: an arm no one could see, undamped.)"""
    fault = ["--state-outage", repr(DRIVE_FAULT_S), "0.3"]
    for attempt in (1, 2):
        rec, log, drive_log = _udp_fault_run(procs, tmp_path, attempt, fault, ended=lambda rec: rec.state() == DISARMED)
        exits = safety_exits(log)
        if not (exits and "active -> damping: watchdog: " in exits[0]):   # not a stall of this host first
            break
    assert exits and "active -> disarmed: backend fault: no state from the drive for" in exits[0], exits or log[-2000:]
    assert "drive: watchdog: no command for 0.1 s: braking (latched)" in drive_log, drive_log[-2000:]
    assert "watchdog_trips 1" in drive_log, drive_log[-1000:]
    assert "commands_withheld" in log and "commands_withheld 0" not in log, log[-1500:]
    assert "the drive's watchdog latched" in log, log[-2000:]   # its states, back, say FAULT
    print(f"\nstate outage: {exits[0].split('safety: ', 1)[1]}")


def test_a_bridge_to_a_real_arm_ignores_auto_arm_and_waits_for_its_operator(procs, tmp_path):
    """The UDP bridge over a drive, given the experiment's files (config/experiments/paper.yaml
    sets auto_arm for the simulated arm) and not simulated_drive: it says auto_arm is ignored
    and stays disarmed, zero torque, while its 'controllers' answer every state; ~/arm then
    arms it and it goes active. (Before, it armed at the start with nobody at the arm.)"""
    from neural_block_control.app.bridges import free_udp_port

    env = ros_env()
    override = plant_file(tmp_path, mode="realtime", duration=0.0, thread_priority=0, watchdog_max_lag=10,
                          wait_for_subscribers=["/plant_sim/step_timing"],
                          **{"qos.reliability": "reliable", "qos.depth": 10})
    files = [*PAPER_FILES, override]
    # the bridge knows the arm by its effort limits only (not the robot's table: no inertias)
    limits_only = tmp_path / "limits.yaml"
    limits_only.write_text("plant_sim:\n  ros__parameters:\n    shoulder: {effort_limit: 150.0}\n"
                           "    elbow: {effort_limit: 15.0}\n")
    assert "auto_arm: true" in (ROOT / "config" / "experiments" / "paper.yaml").read_text()
    port = free_udp_port()
    drive = drive_argv(port, files)
    procs.start(drive, env, "drive_emulator")
    bridge = procs.start(node_argv("udp_bridge", "plant_sim", f"drive.port:={port}",
                                   files=[limits_only, *PAPER_FILES[1:], override]), env, "udp_bridge")
    _up(procs, bridge)
    loop = ScriptedLoop(env, lambda joint, k: 1.0)
    rec = loop.recorder
    try:
        loop.spin_until(lambda: rec.newest >= 400, timeout=40)   # 1 s of samples, every one answered
        assert {r["safety_state"] for r in rec.rows.values()} == {DISARMED}
        assert all(e == [0.0, 0.0] for e in rec.efforts.values())
        auto_arm = get_parameter(loop.context, loop.executor, "plant_sim", "auto_arm")
        assert loop.call("/plant_sim/arm")[0]
        loop.spin_until(lambda: rec.state() == ACTIVE, timeout=5)
    finally:
        loop.close()
    procs.stop_all()
    log = procs.output(bridge)
    assert auto_arm is False   # what it reads is what it does (before: true, though ignored)
    assert "auto_arm ignored: a bridge to a real arm starts disarmed and arms on ~/arm" in log, log[-2000:]
    assert "disarmed -> armed: arm request" in log, log[-2000:]
    # neither a URDF nor the robot's table given: its damping is checked against no inertia, and it says so
    assert "safety: no inertias known, the damping [10.0, 10.0] N m s/rad is not checked" in log, log[-2000:]


NOT_ARMED = [  # the drive's fault options, what the refusal says, the drive's own line of it
    (["--encoder-offset", "elbow", "4.0"], ["elbow at 4", "outside its range [-2, 3.6] (safety.position_min/max)"],
     "encoder offset of elbow (4.0 rad)"),
    (["--state-every", "20"], ["measurement: the backend renewed its state on only ",
                               "of the last 40 published samples (safety.unrenewed_share 0.25): its state rate is "
                               "below the loop's (400 Hz): not armed"], "a state every 20 servo cycles (200 Hz)"),
]


@pytest.mark.parametrize("options, refusal, drive_says", NOT_ARMED, ids=["encoder_offset", "state_at_half_rate"])
def test_a_drive_that_cannot_be_trusted_is_not_armed(procs, tmp_path, options, refusal, drive_says):
    """The UDP bridge over a drive whose elbow encoder reads 4 rad more than the arm is (a
    mis-homed encoder: 4 rad, beyond the elbow's 3.6), or over a drive that sends its state at
    200 Hz, half the loop's rate. ~/arm is refused, naming the elbow, its position and its
    range, or what the backend renewed; the bridge stays disarmed, zero torque, while its
    'controllers' answer every state. (Before, it armed: the elbow's controller would have
    driven it 4 rad toward its reference; behind the slow drive every controller chattered at
    the effort limits until the chatter guard latched, 0.17-0.25 s in.)"""
    from neural_block_control.app.bridges import free_udp_port

    env = ros_env()
    override = plant_file(tmp_path, mode="realtime", duration=0.0, thread_priority=0, watchdog_max_lag=10,
                          wait_for_subscribers=["/plant_sim/step_timing"],
                          **{"qos.reliability": "reliable", "qos.depth": 10})
    files = [*PAPER_FILES, override]
    port = free_udp_port()
    drive = drive_argv(port, files, *options)
    emulator = procs.start(drive, env, "drive_emulator")
    bridge = procs.start(node_argv("udp_bridge", "plant_sim", f"drive.port:={port}", files=files), env, "udp_bridge")
    _up(procs, bridge)
    loop = ScriptedLoop(env, lambda joint, k: 1.0)
    rec = loop.recorder
    try:
        loop.spin_until(lambda: rec.newest >= 200, timeout=40)
        answer = loop.call("/plant_sim/arm")
        armed_at = rec.newest
        loop.spin_until(lambda: rec.newest >= armed_at + 200, timeout=10)   # half a second more
    finally:
        loop.close()
    procs.stop_all()
    log = procs.output(bridge)
    assert answer[0] is False, answer
    assert all(part in answer[1] for part in refusal) and "shoulder" not in answer[1], answer
    assert {r["safety_state"] for r in rec.rows.values()} == {DISARMED}
    assert all(e == [0.0, 0.0] for e in rec.efforts.values())
    assert f"arm request: {refusal[0]}" in log, log[-2000:]
    assert drive_says in procs.output(emulator)
    print(f"\narm refused: {answer[1]}")


def _wrong_way_run(procs, tmp_path: Path, attempt: int, state_every: int = 1) -> tuple["Recorder", str, str]:
    """The UDP bridge over a drive whose elbow encoder is inverted, sending its state every
    `state_every` servo cycles of 4000 Hz (1, the drive's default; 12: 333 Hz, a state repeated
    at every sixth 2.5 ms sample), armed, the elbow's
    'controller' at its effort limit: what was recorded, the bridge's log, the drive's."""
    from neural_block_control.app.bridges import free_udp_port

    env = ros_env()
    run = tmp_path / f"run{attempt}"
    run.mkdir()
    override = plant_file(run, mode="realtime", duration=0.0, auto_arm=False, thread_priority=0,
                          watchdog_max_lag=10, wait_for_subscribers=["/plant_sim/step_timing"],
                          **{"qos.reliability": "reliable", "qos.depth": 10})
    files = [*PAPER_FILES, override]
    port = free_udp_port()
    drive = procs.start(drive_argv(port, files, "--encoder-inverted", "elbow", "--state-every", str(state_every)),
                        env, f"drive_emulator{attempt}")
    bridge = procs.start(node_argv("udp_bridge", "plant_sim", f"drive.port:={port}", files=files), env,
                         f"udp_bridge{attempt}")
    _up(procs, bridge)
    loop = ScriptedLoop(env, lambda joint, k: 15.0 if joint == "elbow" else 0.0)
    rec = loop.recorder
    try:
        loop.spin_until(lambda: rec.newest >= 200, timeout=40)
        assert loop.call("/plant_sim/arm")[0]
        loop.spin_until(lambda: rec.state() not in (ACTIVE, DISARMED, STATE_CODES["armed"]), timeout=5)
        latched_at = rec.newest
        loop.spin_until(lambda: rec.newest >= latched_at + 200, timeout=10)   # half a second more
    finally:
        loop.close()
    procs.stop_all()
    return rec, procs.output(bridge), procs.output(drive)


@pytest.mark.parametrize("state_every, stop_within, peak_below, effort_lag",
                         [(1, 0.15, 5.0, 0), (12, 0.15, 6.0, 1)], ids=["state_each_sample", "state_at_333_hz"])
def test_a_drive_whose_encoder_counts_the_wrong_way_is_stopped_before_the_joint_runs_away(procs, tmp_path, state_every,
                                                                                         stop_within, peak_below,
                                                                                         effort_lag):
    """The UDP bridge over a drive whose elbow encoder is wired the other way round; the
    elbow's 'controller' pushes at its effort limit, +15 N m, as a controller does whose joint
    runs from its reference. As the bridge sees it the elbow moves negative, braked at the limit
    and faster at each sample: the bridge stops the arm (zero torque) within 0.15 s of going
    active, names the elbow and says what to check. (Before, it stayed active: in process the
    elbow so ran to 15 rad/s and into its end stop in 0.54 s.) A drive that sends its state at
    333 Hz, below the loop's 400 (a repeated state at every sixth sample: too few for the
    layer's unrenewed_share), is stopped as soon: a repeated state neither counts nor ends the
    rule's row (before, each repeat ended it, and the elbow ran away)."""
    rec, log, drive_log = _wrong_way_run(procs, tmp_path, 1, state_every)
    exits = safety_exits(log)
    if exits and "active -> damping: watchdog: " in exits[0]:   # a stall of the host first; once more
        rec, log, drive_log = _wrong_way_run(procs, tmp_path, 2, state_every)
        exits = safety_exits(log)
    assert "encoder of elbow inverted" in drive_log, drive_log[-1000:]
    assert exits and "active -> stopped: wrong way: braked at the effort limit for 8 samples" in exits[0], \
        exits or log[-2000:]
    assert ": elbow (to " in exits[0] and "check its encoder's and its motor's directions" in exits[0], exits
    active = min(k for k, r in rec.rows.items() if r["safety_state"] == ACTIVE)
    stopped = min(k for k, r in rec.rows.items() if r["safety_state"] == STOPPED)
    assert (stopped - active) * T < stop_within, (active, stopped)
    assert {r["safety_state"] for k, r in rec.rows.items() if k >= stopped} == {STOPPED}   # latched
    # zero torque from the stop on: the drive's mean over the sample the zero reached it in is a part
    # (a drive's state every other sample: a state not renewed repeats the torque it last measured)
    assert all(rec.efforts[k] == [0.0, 0.0] for k in rec.efforts if k > stopped + effort_lag), \
        [(k, e) for k, e in sorted(rec.efforts.items()) if k > stopped and e != [0.0, 0.0]][:5]
    # The elbow gains about 0.3 rad/s a sample at the limit. The rule counts from the first
    # sample faster than 0.1 rad/s, which came at 0.28-0.78 rad/s (the drive's servo time the
    # sample spanned, the torque's first arrival): 2.4-2.8 rad/s at the stop after 8 samples,
    # 3.0-3.1 after 10-11, once 3.54. 5 rad/s is 16 samples' push, a third of the runaway's 15.
    # Its state at 333 Hz: 3.3-3.6 rad/s at the stop, 10-12 samples in; 6 is 20 samples' push. (At 200 Hz,
    # with the layer's unrenewed_share off: 5.5-5.8. Before a repeat held the count, the elbow ran to 32 rad/s.)
    peak = max(abs(v[1]) for v in rec.velocities.values())
    print(f"\nwrong way: stopped {(stopped - active) * T * 1e3:.1f} ms after going active, elbow at most "
          f"{peak:.2f} rad/s; {exits[0].split('safety: ', 1)[1][:160]}")
    assert peak < peak_below, (peak, stopped - active)


def test_an_arm_on_holding_brakes_is_held_by_its_drive_while_the_udp_bridge_is_disarmed(procs, tmp_path):
    """The paper's arm off its hanging rest (q = 0.5, 0.3 rad), with holding brakes, as the
    robot's overlay says them (`holding_brake`, which the drive and the bridge both read; the
    bridge's own drive.holding_brake not given). Disarmed at the start, the drive is never
    enabled: the arm stays on its brakes, velocity exactly 0. Active, it moves. On the E-stop
    the bridge's commands lose ENABLE, the drive disables and its brakes close within their
    0.05 s: the arm is held again. (Before drive.holding_brake, the disarmed bridge's
    keep-alives kept the drive enabled at zero torque: the arm fell, at the start and after the
    E-stop; and until the bridge read the overlay's holding_brake, so it did with only that.)"""
    from std_msgs.msg import Bool

    stopped = {}

    def estop(loop) -> None:
        loop.spin_for(0.5)
        stopped["k"] = loop.recorder.newest
        loop.estop.publish(Bool(data=True))

    def ended(rec) -> bool:
        return "k" in stopped and rec.state() == DISARMED and rec.newest > stopped["k"] + 200

    rec, log, drive_log = _udp_fault_run(procs, tmp_path, 1, [], ended=ended, act=estop,
                                         initial_positions=[0.5, 0.3], holding_brake=True,
                                         **{"safety.estop_damping": False})   # an arm on brakes: category 0
    assert "holding brakes (0.05 s to close)" in drive_log, drive_log[:1000]
    rows, v = rec.rows, rec.velocities
    first_active = min(k for k, r in rows.items() if r["safety_state"] == ACTIVE)
    disarmed = min(k for k, r in rows.items() if k > first_active and r["safety_state"] == DISARMED)
    before = [v[k] for k in range(first_active) if k in v]
    assert len(before) > 100 and all(dq == [0.0, 0.0] for dq in before)       # on its brakes
    assert any(abs(dq[0]) > 0.01 for k, dq in v.items() if first_active < k < disarmed)   # driven
    held = [v[k] for k in range(disarmed + 40, rec.newest) if k in v]   # 0.05 s to close, then 0.05 s
    assert len(held) > 100 and all(dq == [0.0, 0.0] for dq in held), held[:5]
    print(f"\nheld from the start to sample {first_active}, disarmed at {disarmed}, held again after")


def _real_loop(procs, env, watcher, run: Path, generators: Sequence[str] = JOINTS, suffix: str = "",
               **plant_values) -> tuple[dict[str, object], object, list[Path]]:
    """The real controllers of both joints and the reference generators of `generators`,
    then, once every joint has a controller and a reference publisher and their discovery has
    settled, plant_sim in realtime with `plant_values` (its parameter file in `run`): (the
    nodes, the controllers by joint and the generators as `<joint>_reference`, the plant, the
    parameter files). The arm goes last, as
    docs/hardware_bridge.md asks of a real arm: a process that joins while the loop runs
    stalls it for 58-134 ms, and the watchdog rightly latches damping then."""
    override = plant_file(run, mode="realtime", wait_for_subscribers=["/plant_sim/step_timing"], **plant_values)
    files = [*PAPER_FILES, override]
    nodes = {}
    for joint in JOINTS:
        if joint in generators:
            nodes[f"{joint}_reference"] = procs.start(node_argv(
                "reference_generator", f"{joint}_reference", "use_sim_time:=true", "mode:=realtime", files=files),
                env, f"{joint}_reference{suffix}")
        nodes[joint] = procs.start(node_argv("joint_controller", f"{joint}_controller", "mode:=realtime",
                                             files=files), env, f"{joint}_controller{suffix}")
    watcher.spin_until(lambda: all(watcher.node.count_publishers(f"/{j}/{topic}")
                                   for j in JOINTS for topic in ("effort_command", "reference")), timeout=60)
    watcher.spin_for(1.0)
    plant = procs.start(node_argv("plant_sim", "plant_sim", files=files), env, f"plant_sim{suffix}")
    return nodes, plant, files


def _kill_run(procs, tmp_path: Path, attempt: int) -> tuple["Recorder", int] | list[str]:
    """One realtime run of the real nodes whose elbow controller is killed (SIGKILL) 1.5 s
    in: (the recorded rows and torques, the newest sample at the kill), or the plant's lines
    where it left active when it did so before the kill."""
    env = ros_env()
    watcher = _RecorderNode(env)
    rec = watcher.recorder
    run = tmp_path / f"run{attempt}"
    run.mkdir()
    try:
        nodes, plant, _ = _real_loop(procs, env, watcher, run, suffix=str(attempt), duration=6.0)
        watcher.spin_until(lambda: rec.newest >= 600, timeout=60)   # 1.5 s into the run
        armed = min(k for k, r in rec.rows.items() if r["safety_state"] == ACTIVE)
        early = sorted(k for k, r in rec.rows.items() if k > armed and r["safety_state"] != ACTIVE)
        if early:
            procs.stop_all()
            return safety_exits(procs.output(plant)) or [f"sample {early[0]}, no line in the plant's log"]
        os.kill(nodes["elbow"].pid, signal.SIGKILL)
        killed_at = rec.newest
        watcher.spin_until(lambda: plant.poll() is not None, timeout=30)
        assert plant.wait(timeout=5) == 0, procs.output(plant)
        watcher.spin_for(0.3)
    finally:
        watcher.close()
    return rec, killed_at


def _lag_after(rec, killed_at: int) -> np.ndarray:
    """How far each of the plant's samples from the kill on lagged the wall clock (s)."""
    wall = np.array([[k, r["wall_time_s"]] for k, r in sorted(rec.rows.items()) if k >= killed_at]).reshape(-1, 2)
    return wall[:, 1] - (wall[:, 0] + 1) * T


def test_a_killed_controller_ends_in_latched_damping_then_zero_torque(procs, tmp_path):
    """Realtime with the real nodes; kill -9 of the elbow's controller: damping within the
    watchdog's periods of its last command, |tau| within the damping bound, zero torque once
    the arm is still, latched; the arm kept its period while the controller was dead."""
    outcome = _kill_run(procs, tmp_path, 1)
    if isinstance(outcome, list) and host_stall(outcome):
        # nothing stops a controller before the kill: a watchdog latch then is a stall of the
        # host longer than the watchdog's span, not the rule; once more
        outcome = _kill_run(procs, tmp_path, 2)
    assert not isinstance(outcome, list), f"the loop left active before the kill: {outcome}"
    rec, killed_at = outcome
    rows, efforts = rec.rows, rec.efforts
    states = {k: r["safety_state"] for k, r in rows.items()}
    last_fresh = max(k for k, r in rows.items() if math.isfinite(r["elbow_latency_s"]))
    damping = min(k for k, s in states.items() if s == DAMPING)
    stopped = min(k for k, s in states.items() if s == STOPPED)
    # samples the plant itself never published (a stall, caught up) do not count
    unpublished = sum(1 for k in range(last_fresh + 1, damping) if rows[k]["late_or_missing"] == 2)
    periods = next(p.default for p in PLANT_SIM if p.name == "watchdog_periods")
    assert killed_at - 10 <= last_fresh < damping <= last_fresh + periods + 1 + unpublished, (last_fresh, damping)
    assert all(states[k] == DAMPING for k in range(damping, stopped) if k in states)
    assert all(states[k] == STOPPED for k in range(stopped, max(states) + 1) if k in states)  # latched
    bounds = (0.3 * 150.0, 0.3 * 15.0)
    after = [efforts[k] for k in range(damping, max(efforts) + 1) if k in efforts]
    assert all(abs(e[i]) <= bounds[i] + 1e-9 for e in after for i in (0, 1))
    assert all(efforts[k] == [0.0, 0.0] for k in range(stopped, max(efforts) + 1) if k in efforts)
    window = [efforts[k] for k in range(last_fresh, last_fresh + 40) if k in efforts]   # 100 ms
    peak = np.max(np.abs(np.array(window)), axis=0)
    lag = _lag_after(rec, killed_at)
    print(f"\nkill -9 at sample {killed_at}: last fresh elbow command {last_fresh}, damping from {damping} "
          f"({(damping - last_fresh) * T * 1e3:.1f} ms), stopped at {stopped} "
          f"({(stopped - damping) * T:.2f} s later); peak |tau| over the 100 ms after the last command: "
          f"shoulder {peak[0]:.2f} N m, elbow {peak[1]:.3f} N m; wall-clock lag of the samples "
          f"after the kill: max {1e3 * lag.max():.2f} ms")
    # the deferral let the arm fall 0.6 ms behind per sample (a second by the run's end); a
    # stall of the host is a moment of lag that the arm catches up on
    assert np.median(lag) < 0.02, f"the arm fell behind the wall clock: median lag {1e3 * np.median(lag):.1f} ms"


class _RecorderNode(_Spinning):
    """Only the recorder in this process (the loop is real)."""

    def __init__(self, env: dict[str, str]) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        from neural_block_control.nodes.executor import LeanExecutor

        self.context = Context()
        with in_this_process(env):
            rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]),
                       signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("fault_recorder", context=self.context)
        self.recorder = Recorder(self.node)
        self.executor = LeanExecutor(context=self.context, take_limit=100)
        self.executor.add_node(self.node)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


class _SilentGenerator(_RecorderNode):
    """The recorder, and the elbow's 'reference generator' as far as the bridge's start check
    sees one (it subscribes to /clock and advertises /elbow/reference) that never publishes:
    a generator whose windows do not reach the controller."""

    def __init__(self, env: dict[str, str]) -> None:
        from rosgraph_msgs.msg import Clock
        from trajectory_msgs.msg import JointTrajectory

        from neural_block_control.nodes.common import CLOCK_QOS, REFERENCE_QOS

        super().__init__(env)
        self.node.create_publisher(JointTrajectory, "/elbow/reference", REFERENCE_QOS)
        self.node.create_subscription(Clock, "/clock", lambda _d: None, CLOCK_QOS, raw=True)


def _held_for(watcher: _SilentGenerator, procs, plant, seconds: float) -> None:
    """Wait until plant_sim has started (its clock held), then `seconds` more: still held."""
    watcher.spin_until(lambda: "starting" in procs.output(plant), timeout=60)
    watcher.spin_for(seconds)
    assert watcher.recorder.newest < 0, watcher.recorder.newest   # held: no sample integrated


def _to_the_end(watcher: _SilentGenerator, plant) -> None:
    """Until plant_sim exits (status 0), and its last messages are in."""
    watcher.spin_until(lambda: plant.poll() is not None, timeout=60)
    assert plant.wait(timeout=5) == 0
    watcher.spin_for(0.3)


def test_an_armed_bridge_whose_controller_gets_no_reference_disarms_and_says_which(procs, tmp_path):
    """The hardware path in realtime: plant_sim started disarmed, the real controllers, and
    the elbow's reference never reaching its controller (_SilentGenerator), so the elbow's
    controller sends nothing. Armed on ~/arm, the bridge disarms after safety.arm_periods (40)
    published samples, naming the elbow, with zero torque throughout; the shoulder's
    controller is suspended again and its trajectory stands. (Before, it waited armed as long
    as it took, the shoulder's law winding up against an arm that did not follow and its
    trajectory running on, and met the arm with both when the elbow's first window came.)"""
    env = ros_env()
    watcher = _SilentGenerator(env)
    rec = watcher.recorder
    try:
        nodes, plant, _ = _real_loop(procs, env, watcher, tmp_path, ("shoulder",), duration=0.0, auto_arm=False)
        watcher.spin_until(lambda: rec.newest >= 100, timeout=60)
        assert call_trigger(watcher.context, watcher.executor, "/plant_sim/arm")[0]
        armed_at = rec.newest
        watcher.spin_until(lambda: rec.newest >= armed_at + 200, timeout=20)
    finally:
        watcher.close()
    procs.stop_all()
    log = procs.output(plant)
    armed, disarmed = STATE_CODES["armed"], STATE_CODES["disarmed"]
    states = {k: r["safety_state"] for k, r in rec.rows.items()}
    assert ACTIVE not in states.values()
    first_armed = min(k for k, s in states.items() if s == armed)
    left = min(k for k, s in states.items() if k > first_armed and s == disarmed)
    print(f"\nno reference for the elbow: armed at sample {first_armed}, disarmed at sample {left}")
    assert 39 <= left - first_armed <= 80, (first_armed, left)   # 40 published samples (stalls: more)
    assert "armed -> disarmed: armed for 40 samples (safety.arm_periods) with no valid command from elbow" in log, \
        log[-2000:]
    assert all(e == [0.0, 0.0] for e in rec.efforts.values())
    shoulder = procs.output(nodes["shoulder"])
    assert shoulder.count("suspended (every sample refused") == 2, shoulder[-2000:]   # at the start, and again
    generator = procs.output(nodes["shoulder_reference"])
    assert generator.rindex("the trajectory stands from sample") > generator.index("the trajectory goes on"), generator


def test_an_emergency_stop_while_sample_0_is_held_starts_the_clock_disarmed(procs, tmp_path):
    """The held start waits as long as it takes for a controller; an E-stop meanwhile
    disarms the arm, and the clock starts disarmed (zero torque, ~/arm refused while it is
    engaged) instead of waiting on."""
    from std_msgs.msg import Bool

    env = ros_env()
    watcher = _SilentGenerator(env)
    estop = watcher.node.create_publisher(Bool, "/emergency_stop", 10)
    rec = watcher.recorder
    try:
        _, plant, _ = _real_loop(procs, env, watcher, tmp_path, ("shoulder",), duration=0.5)
        _held_for(watcher, procs, plant, 0.5)
        estop.publish(Bool(data=True))
        _to_the_end(watcher, plant)
    finally:
        watcher.close()
    procs.stop_all()
    log = procs.output(plant)
    assert "disarmed while sample 0 was held: the clock starts" in log, log[-2000:]
    assert {r["safety_state"] for r in rec.rows.values()} == {STATE_CODES["disarmed"]}
    assert all(e == [0.0, 0.0] for e in rec.efforts.values()) and max(rec.rows) >= 190


def _late_generator_run(procs, run: Path) -> tuple[str, "Recorder"]:
    """plant_sim armed at the start, realtime, 1 s; the elbow's generator started once the
    plant holds sample 0 for 1 s: (the plant's log, the recorder)."""
    run.mkdir()
    env = ros_env()
    watcher = _SilentGenerator(env)
    try:
        _, plant, files = _real_loop(procs, env, watcher, run, ("shoulder",), suffix=run.name, duration=1.0)
        _held_for(watcher, procs, plant, 1.0)
        procs.start(node_argv("reference_generator", "elbow_reference", "use_sim_time:=true", "mode:=realtime",
                              files=files), env, f"elbow_reference_{run.name}")
        _to_the_end(watcher, plant)
    finally:
        watcher.close()
    procs.stop_all()
    return procs.output(plant), watcher.recorder


def test_a_start_held_until_every_controller_has_its_reference_starts_as_designed(procs, tmp_path):
    """Simulation's path: plant_sim armed at the start (auto_arm), realtime, and the elbow's
    reference generator started 1 s after the plant (as a generator whose first windows DDS
    did not deliver). The plant holds sample 0, re-publishing it, until every joint's
    controller has answered one publication in time; then the clock starts, active at sample
    0, and the run is the paper's start: peak speeds within 10 % of the in-process run's first
    second (0.91 / 4.51 rad/s). Before, the clock ran while the bridge waited armed: a CI run
    so went active 0.86 s late, 0.56 rad behind, and swung to -11.3 rad/s. A host stall after
    the clock started (the armed wait then disarms, rightly; or, active, the watchdog latches
    damping, rightly) is tried once more."""
    log, rec = _late_generator_run(procs, tmp_path / "run1")
    if "armed -> disarmed: armed for" in log or "active -> damping: watchdog: " in log:
        log, rec = _late_generator_run(procs, tmp_path / "run2")
    held = float(re.search(r"the clock starts \(sample 0 held ([0-9.]+) s\)", log).group(1))
    assert held > 1.0, log[-2000:]
    assert "no answer from elbow to sample 0 in time yet: the clock waits" in log, log[-2000:]
    assert re.search(r"armed -> active: every joint's first valid command is in \(the last: .*, sample 0\)", log), \
        log[-2000:]
    # active with the answers to sample 0; a row or two armed where they came after its period
    armed = sorted(k for k, r in rec.rows.items() if r["safety_state"] != ACTIVE)
    assert armed == list(range(len(armed))) and len(armed) <= 2, (armed[:5], safety_exits(log))
    assert all(rec.rows[k]["safety_state"] == STATE_CODES["armed"] for k in armed)
    peak = np.max(np.abs(np.array([v for k, v in rec.velocities.items()])), axis=0)
    print(f"\nelbow's generator 1 s late: sample 0 held {held:.2f} s, then active at sample 0; "
          f"peak speeds {peak.round(2)} rad/s")
    assert peak[0] < 1.1 * 0.91 and peak[1] < 1.1 * 4.51, peak


@pytest.mark.parametrize("controller", ["pid", "computed_torque"])
def test_arming_a_running_loop_restarts_the_controllers_from_the_arm(procs, tmp_path, controller):
    """The hardware path: the bridge starts disarmed (auto_arm false) while the controllers
    and the reference generators already run, and is armed 2 s in, then disarmed and armed
    again. Meanwhile the controllers wait suspended and the trajectory stands; armed, they
    restart from where the arm is and the trajectory goes on from where it stood. The first
    arming starts the experiment as a start would: the second after it takes the torques
    and velocities of the in-process run's first second (within 10 %). The second arming,
    on the unpowered arm that swung meanwhile, stays below half of every effort limit.
    Before the controllers and generators followed the bridge's safety state, the PID had
    wound up against the still arm: 100 % of both limits and 9 rad/s at the elbow
    (docs/hardware_bridge.md, "Re-arming"). The centralized baseline is suspended and joins
    from the arm the same way."""
    env = ros_env()
    watcher = _RecorderNode(env)
    rec = watcher.recorder
    override = plant_file(tmp_path, mode="lockstep", duration=7.0, auto_arm=False,
                          wait_for_subscribers=["/plant_sim/step_timing"])
    files = [PAPER_FILES[0], PAPER_FILES[0].parents[1] / "controllers" / f"{controller}.yaml", PAPER_FILES[2],
             override]
    controllers = {}
    for joint in JOINTS:
        procs.start(node_argv("reference_generator", f"{joint}_reference", "use_sim_time:=true", files=files),
                    env, f"{joint}_reference")
        if controller == "pid":
            controllers[joint] = procs.start(node_argv("joint_controller", f"{joint}_controller", files=files),
                                             env, f"{joint}_controller")
    if controller == "computed_torque":
        controllers["both"] = procs.start(node_argv("computed_torque_controller", "computed_torque_controller",
                                                    files=files), env, "computed_torque_controller")
    plant = procs.start(node_argv("plant_sim", "plant_sim", files=files), env, "plant_sim")
    arms = []
    try:
        for at, disarm_at in ((800, 1600), (2000, None)):
            watcher.spin_until(lambda: rec.newest >= at, timeout=60)
            ok, message = watcher.call("/plant_sim/arm")
            assert ok, message
            watcher.spin_until(lambda: any(r["safety_state"] == ACTIVE for k, r in rec.rows.items() if k > at),
                               timeout=30)
            arms.append(min(k for k, r in rec.rows.items() if k > at and r["safety_state"] == ACTIVE))
            if disarm_at is not None:
                watcher.spin_until(lambda: rec.newest >= disarm_at, timeout=60)
                assert watcher.call("/plant_sim/disarm")[0]
        watcher.spin_until(lambda: plant.poll() is not None, timeout=60)
        watcher.spin_for(0.3)
    finally:
        watcher.close()
    limits = np.array([150.0, 15.0])
    from neural_block_control.app.simulate import run_in_process
    from neural_block_control.params.experiment import compose

    start, _ = run_in_process(compose("paper", controller, overrides=["plant_sim.duration=1.1"]))
    nominal_tau = np.abs(start.effort[:440]).max(axis=0)
    nominal_dq = np.abs(start.velocity[:440]).max(axis=0)
    print(f"\nin process, the first 1.1 s: peak |tau| {np.round(nominal_tau, 2)} N m, peak |dq| "
          f"{np.round(nominal_dq, 3)} rad/s")
    for n, k0 in enumerate(arms):
        window = range(k0, k0 + 400)   # the second after arming
        tau = np.array([rec.efforts[k] for k in window if k in rec.efforts])
        dq = np.array([rec.velocities[k] for k in window if k in rec.velocities])
        before = np.array([rec.velocities[k] for k in range(k0 - 80, k0) if k in rec.velocities])
        assert len(tau) > 390 and len(dq) > 390, (len(tau), len(dq))
        peak_tau, peak_dq, swing = np.abs(tau).max(axis=0), np.abs(dq).max(axis=0), np.abs(before).max(axis=0)
        first = np.abs(tau[:40]).max(axis=0)
        print(f"\narmed at sample {k0}: first 0.1 s peak |tau| {np.round(first, 2)}; peak |tau| {np.round(peak_tau, 2)} N m "
              f"({np.round(100 * peak_tau / limits, 1)} % of the limits), peak |dq| {np.round(peak_dq, 3)} rad/s "
              f"(in the 0.2 s before: {np.round(swing, 3)})")
        assert np.all(peak_tau < 0.5 * limits), (k0, peak_tau)
        if n == 0:   # the experiment starts at the arming
            assert np.all(np.abs(peak_tau - nominal_tau) < 0.1 * nominal_tau), (peak_tau, nominal_tau)
            assert np.all(np.abs(peak_dq - nominal_dq) < 0.1 * nominal_dq), (peak_dq, nominal_dq)
    procs.stop_all()
    suspended, restarted = (("suspended (every sample refused", "the law restarts") if controller == "pid" else
                            ("suspended (zero torque)", "joining the reference from where the arm is"))
    for proc in controllers.values():   # each arming: suspended before, restarted at it
        log = procs.output(proc)
        assert log.count(suspended) == 2 and log.count(restarted) == 2, log[-3000:]
