"""Re-arming (docs/hardware_bridge.md, "Re-arming"): a controller is suspended while its arm
does not take commands and restarts from the joint's state when it does again, so that arming
a loop whose trajectory ran on is gentle. The rule (loop/safety.follow_arm), the controller's
side (core/controllers.py) and the in-process loop over the bridges' plant side."""
from __future__ import annotations

import math

import numpy as np
import pytest

from neural_block_control.app.simulate import run_in_process
from neural_block_control.core import guards
from neural_block_control.core.references import PreviewWindow, TrajectoryClock
from neural_block_control.loop.bridge import BridgeCore
from neural_block_control.loop.safety import STATES, follow_arm
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose, controller_node

T = 0.0025


def _controller(kind: str, joint: str = "elbow"):
    exp = compose("paper", kind)
    c = factory.joint_controller(exp.controllers[joint], controller_node(joint))
    c.reset(0.0, 0.0)
    return c


@pytest.mark.parametrize("states, suspended, changes", [
    (["armed", "active"], "", 0),                        # a start: nothing to suspend
    (["disarmed"], "disarmed", 1),                       # a bridge that starts disarmed
    (["active", "damping", "stopped"], "stopped", 1),    # a latch: suspended once, the why updated
    (["active", "damping", "stopped", "armed"], "", 2),  # re-armed: resumed
    (["disarmed", "armed", "active", "disarmed", "armed", "active"], "", 4),   # E-stop and back
    (["active", "bogus", "ACTIVE", ""], "", 0),          # not a state: no news
])
def test_follow_arm_suspends_while_the_arm_takes_no_commands(states, suspended, changes):
    c = _controller("pid")
    changed = sum(follow_arm(c, s) for s in states)
    assert changed == changes and (suspended in c.suspended if suspended else c.suspended == "")
    assert set(s for s in states if s in STATES) <= set(STATES)


@pytest.mark.parametrize("kind", ["pid", "neural"])
def test_a_suspended_controller_refuses_every_sample_and_learns_nothing(kind):
    c = _controller(kind)
    for k in range(40):
        c.step(0.01 * k / 40, 0.0, [0.02, 0.02, 0.02], 0.0, k)
    before = (c._integral,) if kind == "pid" else (list(c.identifier.w1 + c.identifier.w2),
                                                    [row[:] for row in c.identifier.ekf2.P])
    follow_arm(c, "damping")
    for k in range(40, 440):   # 1 s far from a reference that runs on
        command = c.step(0.0, 0.0, [1.0 + k * T] * 3, -3.0, k)
        values = command.signal_dict(c.signal_names)
        assert command.refused and command.effort == 0.0 and values["guard_reason"] == guards.SUSPENDED
    after = (c._integral,) if kind == "pid" else (list(c.identifier.w1 + c.identifier.w2),
                                                   [row[:] for row in c.identifier.ekf2.P])
    assert after == before and c.refusals == {"suspended": 400} and c.suspensions == 1
    assert "the arm is damping" in c.last_refusal


@pytest.mark.parametrize("kind", ["pid", "neural"])
def test_armed_again_the_law_restarts_from_the_joint_and_joins_the_reference_gently(kind):
    c = _controller(kind)
    for k in range(400):        # wind the law up: the joint held 0.3 rad off its reference
        c.step(0.0, 0.0, [0.3, 0.3, 0.3], 0.0, k)
    follow_arm(c, "stopped")
    for k in range(400, 800):
        c.step(0.0, 0.0, [0.5, 0.5, 0.5], 0.0, k)
    follow_arm(c, "armed")
    applied = 0.0               # stopped: zero torque
    first = c.step(0.0, 0.0, [0.5, 0.5, 0.5], applied, 800)
    values = first.signal_dict(c.signal_names)
    assert not first.refused and c.recoveries >= 2
    assert abs(first.effort - applied) <= c.tau_max * T / 0.02 + 1e-12          # the ramp from the applied torque
    assert values["reference_offset"] == pytest.approx(-0.5, abs=1e-9)        # the law's reference at the joint
    if kind == "neural":
        assert c.identifier.w1 == [1000.0] and c.identifier.w2 == [0.0, 1000.0]   # its initial weights
        return   # (a joint that never moves, as here, trips its divergence guard: no blend to follow)
    assert values["integral"] == 0.0      # cleared: the restart's first sample integrates an error of 0
    offsets = [c.step(0.0, 0.0, [0.5, 0.5, 0.5], 0.0, k).signal_dict(c.signal_names)["reference_offset"]
               for k in range(801, 801 + 2 * 400 + 2)]
    # the resume's blend: 2 s (recovery.resume_blend_time), not the 0.5 s of a short recovery
    assert offsets[398] == pytest.approx(-0.25, abs=0.01) and offsets[-1] == 0.0


def test_a_latch_of_the_controllers_own_stays_through_a_re_arm():
    c = _controller("neural")
    c.latched = "latched after 3 divergence resets within 10 s"
    follow_arm(c, "damping")
    follow_arm(c, "armed")
    command = c.step(0.0, 0.0, [0.0, 0.0, 0.0], 0.0, 0)
    assert command.refused and c.refusals == {"latched": 1}


def _hardware_path(kind: str, follow: bool, disarm: int | None = None, arm: int = 800, seconds: float = 3.0):
    """The paper's loop in process over BridgeCore, started disarmed (a bridge to hardware)
    and armed at sample `arm` (disarmed before at `disarm`); the torques and velocities of
    the second after arming."""
    exp = compose("paper", kind, overrides=[f"plant_sim.duration={seconds}"])
    _, arm_model, safety = factory.simulated_bridge(exp.plant)
    core = BridgeCore(arm_model, safety, realtime=False)
    joints = exp.joints
    sample = core.start(arm=disarm is not None)
    cs = [factory.joint_controller(exp.controllers[j], controller_node(j)) for j in joints]
    for i, c in enumerate(cs):
        c.reset(float(sample.q[i]), float(sample.dq[i]))
    windows = [PreviewWindow(factory.reference(exp.references[j]), T, c.preview_points) for j, c in zip(joints, cs)]
    tau, dq = [], []
    for k in range(exp.steps):
        if k == disarm:
            core.disarm(k * T, "test")
        if k == arm:
            assert core.arm("test")[0]
        for i, c in enumerate(cs):
            effort = c.step(sample.q[i], sample.dq[i], windows[i](k), sample.effort[i], k).effort
            core.on_decoded(i, k * core.gate.t_ns, (joints[i],), (effort,), k * T)
        sample = core.advance().sample
        if follow:
            for c in cs:
                follow_arm(c, core.safety.state)
        if arm <= k < arm + 400:
            tau.append(sample.effort)
            dq.append(sample.dq)
    return np.abs(np.array(tau)).max(axis=0), np.abs(np.array(dq)).max(axis=0), np.array(list(exp.effort_limits.values()))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["pid", "neural"])
@pytest.mark.parametrize("disarm", [None, 400])
def test_arming_the_running_loop_in_process_is_gentle(kind, disarm):
    """Started disarmed and armed 2 s in, or disarmed 1 s in (the unpowered arm swings) and
    armed again 1 s later: within the second after arming at most 30 % of every effort
    limit and 2.5 rad/s. A PID that ran on (not following the arm) takes both joints to
    100 % of their limits."""
    peak_tau, peak_dq, limits = _hardware_path(kind, follow=True, disarm=disarm)
    assert np.all(peak_tau < 0.3 * limits) and np.all(peak_dq < 2.5), (peak_tau, peak_dq)
    if kind == "pid" and disarm is None:
        wound_up, _, _ = _hardware_path(kind, follow=False)
        assert np.all(wound_up >= 0.99 * limits), wound_up


@pytest.mark.slow   # the in-process runner end to end: an experiment composed, run and measured
def test_in_process_a_latch_suspends_the_controllers_from_the_next_sample():
    """The in-process loop follows the layer it runs over (app/simulate.py): the paper's law
    under a delay chatters, the layer latches, and from the sample after the latch every
    sample of both controllers is refused as suspended; the trajectory is the layer's."""
    exp = compose("paper", "neural", overrides=["plant_sim.duration=1.0", f"plant_sim.actuation_delay={T}"])
    log, metrics = run_in_process(exp)
    latched_at = metrics["safety"]["left_active_at_s"]
    k = int(round(latched_at / T))
    for joint in exp.joints:
        reason = log.signals[joint]["guard_reason"]
        assert np.all(reason[k + 1:] == guards.SUSPENDED) and np.all(reason[:k] != guards.SUSPENDED), (
            joint, k, reason[k - 2:k + 3])
    assert math.isfinite(latched_at)


def test_armed_again_an_excitation_fades_in_anew():
    """The excitation run's known torque e(k) (core/excitation.py) restarts its fade at the
    sample the law restarts: armed late, it does not come in at full amplitude at once."""
    exp = compose("paper", "pid", scenarios=["excitation"])
    c = factory.joint_controller(exp.controllers["elbow"], controller_node("elbow"))
    c.reset(0.0, 0.0)
    full = [c.excitation(k) for k in range(2000, 2400)]      # faded in since sample 0
    assert c.excitation.amplitude > 0.0 and max(map(abs, full)) > 0.5 * c.excitation.amplitude
    follow_arm(c, "stopped")
    c.step(0.0, 0.0, [0.0, 0.0, 0.0], 0.0, 1999)
    follow_arm(c, "armed")
    c.step(0.0, 0.0, [0.0, 0.0, 0.0], 0.0, 2000)             # the restart: the fade begins here
    fade = round(exp.controllers["elbow"]["excitation.fade_time"] / T)
    anew = [c.excitation(k) for k in range(2000, 2400)]
    assert anew == pytest.approx([e * min(1.0, (n + 1) / fade) for n, e in enumerate(full)], abs=1e-12)
    assert c.excitation(1999) == 0.0


# ------------------------------------------------------------------------ the trajectory's clock
def test_the_trajectory_clock_is_the_sample_index_until_it_holds():
    clock = TrajectoryClock(resume_samples=400)
    assert clock.identity and [clock(k) for k in (0, 7, 1000)] == [0.0, 7.0, 1000.0]
    clock.hold(100)
    assert not clock.identity and clock(99) == 99.0 and clock(100) == clock(5000) == 100.0
    assert clock.standing(100) and not clock.standing(99)
    clock.run(300)                                   # goes on from 100, from rest
    j = [clock(k) for k in range(300, 800)]
    rates = np.diff(j)
    assert j[0] == 100.0 and rates[0] < 1e-4 and np.all(np.diff(rates) > -1e-12)   # the pace rises
    assert rates[-1] == pytest.approx(1.0) and j[-1] == pytest.approx(100.0 + 200.0 + 99.0)
    clock.hold(900)
    clock.hold(950)                                  # already held: from 900 still
    assert clock(1000) == clock(900)


def test_held_at_its_start_the_trajectory_starts_as_designed():
    clock = TrajectoryClock(resume_samples=400)
    clock.hold(0)
    clock.run(840)
    assert [clock(k) for k in (840, 841, 1000)] == [0.0, 1.0, 160.0]   # no slow start: a start


def test_the_clock_scales_the_derivatives_of_the_reference():
    """velocity and acceleration by the chain rule, against central differences."""
    ref = factory.reference(compose("paper", "pid").references["shoulder"])
    clock = TrajectoryClock(resume_samples=400)
    clock.hold(800)
    clock.run(1000)
    for k in (1100, 1300, 1500, 1700):
        _, v, a = clock.evaluate(ref, k, T)
        x = [clock.evaluate(ref, k + d, T)[0] for d in (-1, 0, 1)]
        assert v == pytest.approx((x[2] - x[0]) / (2 * T), rel=1e-3, abs=1e-6)
        assert a == pytest.approx((x[2] - 2 * x[1] + x[0]) / T ** 2, rel=2e-2, abs=1e-3)
    assert clock.evaluate(ref, 900, T)[1:] == (0.0, 0.0)
    assert clock.evaluate(ref, 700, T) == ref.evaluate(700 * T)


@pytest.mark.slow   # the in-process runner end to end: an experiment composed, run and measured
def test_in_process_the_trajectory_stands_from_a_latch_on():
    exp = compose("paper", "neural", overrides=["plant_sim.duration=1.0", f"plant_sim.actuation_delay={T}"])
    log, metrics = run_in_process(exp)
    k = int(round(metrics["safety"]["left_active_at_s"] / T))
    for joint in exp.joints:
        reference = log.signals[joint]["reference"]
        assert np.all(reference[k + 1:] == reference[k + 1]) and reference[k - 1] != reference[k - 2]


# ------------------------------------------------------------------------ the computed-torque baseline
def _ct():
    exp = compose("paper", "computed_torque")
    robot, _, _ = factory.simulated_bridge(exp.plant)
    ct = factory.computed_torque(exp.computed_torque, robot)
    ct.reset([0.0, 0.0])
    return ct


def test_the_computed_torque_baseline_is_suspended_and_joins_from_the_arm():
    """Suspended: zero torque; armed again, the first step's reference is the arm's own state
    (so only gravity and friction are asked for), and the offset is gone after
    resume_blend_time (2 s): the baseline pulls no error back at once."""
    ct = _ct()
    far = [[0.5, 0.0, 0.0], [-0.3, 0.0, 0.0]]                 # the reference 0.5 / 0.3 rad away
    follow_arm(ct, "stopped")
    tau, _ = ct.step([0.0, 0.0], [0.0, 0.0], far)
    assert list(tau) == [0.0, 0.0] and ct.suspended_samples == 1 and ct.refused == 0
    follow_arm(ct, "armed")
    joined, _ = ct.step([0.0, 0.0], [0.0, 0.0], far)
    at_rest, _ = _ct().step([0.0, 0.0], [0.0, 0.0], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert np.allclose(joined, at_rest, atol=1e-9)            # the reference where the arm is
    pulled, _ = _ct().step([0.0, 0.0], [0.0, 0.0], far)
    assert np.all(np.abs(pulled) > 10 * np.abs(joined) + 1.0)  # without the join: pulled at once
    for _ in range(799):
        ct.step([0.0, 0.0], [0.0, 0.0], far)
    after, _ = ct.step([0.0, 0.0], [0.0, 0.0], far)
    assert np.allclose(after, pulled)                         # joined: the baseline's own law again
