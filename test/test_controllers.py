"""Per-joint controllers: refusal of bad samples, the PID baseline, computed torque."""
from __future__ import annotations

import math

import numpy as np
import pytest

from neural_block_control.core.controllers import COMMON_SIGNALS, PIDController, PIDGains
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose, controller_node

T = 0.0025


def _neural(joint: str = "shoulder"):
    exp = compose("paper", "neural")
    c = factory.joint_controller(exp.controllers[joint], controller_node(joint))
    c.reset(0.0, 0.0)
    return c


@pytest.mark.parametrize("q,dq,preview", [
    (math.nan, 0.0, [0.0, 0.0, 0.0]), (0.0, math.inf, [0.0, 0.0, 0.0]),
    (0.0, 0.0, [0.0, math.nan, 0.0]), (0.0, 0.0, [0.0, 0.0]),
])
def test_a_bad_sample_is_refused_with_zero_effort_and_counted(q, dq, preview):
    c = _neural()
    good = c.step(0.001, 0.1, [0.001, 0.0012, 0.0014])
    weights = list(c.identifier.w1) + list(c.identifier.w2)
    bad = c.step(q, dq, preview)
    assert bad.refused and bad.effort == 0.0 and c.refused == 1
    assert list(c.identifier.w1) + list(c.identifier.w2) == weights  # nothing learned from it
    assert len(bad.signals) == len(c.signal_names) and bad.signals[5] == 1.0
    assert not good.refused and math.isfinite(good.effort)


def test_signals_are_named_and_start_with_the_common_ones():
    c = _neural()
    cmd = c.step(0.0, 0.0, [0.0, 1e-6, 4e-6])
    names = c.signal_names
    assert names[:len(COMMON_SIGNALS)] == COMMON_SIGNALS
    values = cmd.signal_dict(names)
    assert values["effort"] == cmd.effort
    assert values["tracking_error"] == values["reference"] - values["position"]
    assert {"x1", "identification_error", "z1", "z2", "w1_0", "w2_1"} <= set(names)


def test_pid_by_hand_and_antiwindup():
    gains = PIDGains(kp=100.0, ki=50.0, kd=2.0, derivative_filter=0.0, antiwindup_time=0.1, tau_max=10.0)
    pid = PIDController("j", gains, T)
    first = pid.step(0.0, 0.0, [0.05, 0.0, 0.0])
    assert first.effort == pytest.approx(100 * 0.05)  # no derivative kick on the first sample
    second = pid.step(0.01, 0.0, [0.05, 0.0, 0.0])
    # e = 0.04, de/dt = -0.01/T, integral = T*0.05 after the first sample
    assert second.effort == pytest.approx(100 * 0.04 + 50 * T * 0.05 + 2 * (-0.01 / T))


def test_pid_derivative_from_the_measured_velocity_by_hand():
    """pid.derivative velocity: the reference's velocity over the sample less the measured one,
    through the filter; a state a servo cycle old moves position and velocity together, so
    unlike the error's difference it kicks by kp times the lag only."""
    gains = PIDGains(kp=100.0, ki=0.0, kd=2.0, derivative_filter=0.0, antiwindup_time=0.1, tau_max=1e3,
                     derivative="velocity")
    pid = PIDController("j", gains, T)
    assert pid.uses_measured_velocity
    first = pid.step(0.0, 0.3, [0.0, 1e-3, 2e-3])
    assert first.effort == pytest.approx(2.0 * (1e-3 / T - 0.3))   # a rate at the first sample too
    # the same joint, its state 0.25 ms late (position 1.1 mrad behind at 4.4 rad/s): the error's
    # difference makes it a kick of kd x 0.44 rad/s; the measured velocity makes it none
    late = {}
    for derivative in ("error", "velocity"):
        c = PIDController("j", PIDGains(kp=0.0, ki=0.0, kd=21.0, derivative_filter=0.0, antiwindup_time=0.1,
                                        tau_max=1e3, derivative=derivative), T)
        c.step(0.0, 4.4, [0.0, 4.4 * T, 8.8 * T])
        late[derivative] = c.step(4.4 * T - 1.1e-3, 4.4, [4.4 * T, 8.8 * T, 13.2 * T]).effort
    assert late["error"] == pytest.approx(21.0 * 1.1e-3 / T) and late["velocity"] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="derivative: 'position' is not one of error, velocity"):
        PIDGains(kp=1.0, ki=0.0, kd=0.0, derivative_filter=0.0, antiwindup_time=0.1, tau_max=1.0,
                 derivative="position")


def test_a_pid_differencing_its_velocity_refuses_a_state_without_one():
    """A state without a finite velocity is refused when the derivative needs it (zero
    effort, counted); with the error's difference, the velocity is not read."""
    for derivative, refused in (("velocity", True), ("error", False)):
        gains = PIDGains(kp=100.0, ki=0.0, kd=2.0, derivative_filter=0.0, antiwindup_time=0.1, tau_max=10.0,
                         derivative=derivative)
        pid = PIDController("j", gains, T)
        pid.step(0.0, 0.0, [0.0, 0.0, 0.0])
        cmd = pid.step(0.01, math.nan, [0.05, 0.05, 0.05])
        assert cmd.refused == refused, (derivative, cmd)


@pytest.mark.parametrize("antiwindup_time,recovers", [(0.05, True), (1e9, False)])
def test_pid_back_calculation_unwinds_the_integrator(antiwindup_time, recovers):
    gains = PIDGains(kp=20.0, ki=50.0, kd=0.0, derivative_filter=0.0,
                     antiwindup_time=antiwindup_time, tau_max=10.0)
    pid = PIDController("j", gains, T)
    for _ in range(4000):  # 10 s held 0.2 rad below the reference: the integrator drives u to the bound
        out = pid.step(0.8, 0.0, [1.0, 1.0, 1.0])
    assert out.effort == 10.0 and out.saturated
    for _ in range(20):  # a small overshoot: the output must leave the bound at once
        out = pid.step(1.01, 0.0, [1.0, 1.0, 1.0])
    assert (not out.saturated) is recovers


@pytest.mark.slow   # the in-process runner end to end: an experiment composed, run and measured
def test_computed_torque_on_the_exact_model_tracks_to_micro_radians():
    from neural_block_control.app.simulate import run_in_process

    exp = compose("paper", "computed_torque", overrides=["plant_sim.duration=2.0"])
    log, metrics = run_in_process(exp)
    for joint in ("shoulder", "elbow"):
        assert metrics["joints"][joint]["rms_tracking_error_rad"] < 1e-4
    assert np.all(np.abs(log.effort[:, 0]) <= 150.0) and np.all(np.abs(log.effort[:, 1]) <= 15.0)


def _run_with_a_lost_state(lost: int, pass_k: bool, controller: str = "neural"):
    """The paper experiment in process, with state `lost` of both joints never reaching the
    controllers (the plant holds the previous torque over it, as a realtime plant does).
    Returns the efforts and the tracking errors per sample."""
    import numpy as np

    from neural_block_control.params import factory
    from neural_block_control.params.experiment import compose, controller_node

    exp = compose("paper", controller, overrides=["plant_sim.duration=1.5"])
    T, joints = exp.sample_time, exp.joints
    _, plant = factory.plant(exp.plant)
    refs = [factory.reference(exp.references[j]) for j in joints]
    ctrls = [factory.joint_controller(exp.controllers[j], controller_node(j)) for j in joints]
    q0 = plant.measured_position()
    for i, c in enumerate(ctrls):
        c.reset(float(q0[i]), float(plant.dq[i]))
    applied, tau = [0.0, 0.0], [0.0, 0.0]
    efforts, errors = [], []
    for k in range(exp.steps):
        q, dq = plant.measured()
        if k != lost:
            tau = []
            for i, c in enumerate(ctrls):
                preview = refs[i].preview(k, T)
                tau.append(c.step(q[i], dq[i], preview, applied[i], k if pass_k else None).effort)
        efforts.append(list(tau))
        errors.append([refs[i].preview(k, T)[0] - q[i] for i in range(len(joints))])
        applied = plant.step(tau).tolist()
    return np.array(efforts), np.array(errors)


@pytest.mark.parametrize("controller", ["neural", "pid"])
def test_a_lost_state_is_stepped_across_not_taken_for_the_next_one(controller):
    """A state that never arrives (best-effort DDS) must not turn into a wrong torque: with
    the sample index the controller knows a sample is missing. Taking the next state for the
    one it expected gave the neural elbow 13 N m of wrong torque (observed in a realtime run)."""
    import numpy as np

    lost = 337
    clean_u, clean_e = _run_with_a_lost_state(-1, True, controller)
    u, e = _run_with_a_lost_state(lost, True, controller)
    # the torque after the gap is about the undisturbed one, and the error stays small
    # (the held torque over the lost sample is the only disturbance)
    np.testing.assert_allclose(u[lost + 1], clean_u[lost + 1], atol=1.0)
    assert np.abs(e[lost:lost + 200] - clean_e[lost:lost + 200]).max() < 1e-4  # 0.1 mrad
    if controller == "neural":  # what the gap did before it was known to the controller
        u_blind, e_blind = _run_with_a_lost_state(lost, False, controller)
        assert np.abs(u_blind[lost + 1] - clean_u[lost + 1]).max() > 5.0
        assert np.abs(e_blind[lost:lost + 200] - clean_e[lost:lost + 200]).max() > 1e-3


def _computed_torque_on(states, velocity_source: str = "measured", *overrides: str):
    """The paper's computed-torque baseline on the nominal arm, stepped on `states`, a list of
    (q, dq) of both joints against a slow sine reference; its torques, per sample."""
    exp = compose("paper", "computed_torque", overrides=[f"computed_torque_controller.velocity_source={velocity_source}",
                                                         *(f"computed_torque_controller.{o}" for o in overrides)])
    robot, _, _ = factory.simulated_bridge(exp.plant)
    ct = factory.computed_torque(exp.computed_torque, robot)
    ct.reset(states[0][0])
    out = []
    for k, (q, dq) in enumerate(states):
        ref = [(0.1 * math.sin(k * 0.01), 0.0, 0.0), (0.05, 0.0, 0.0)]
        out.append(ct.step(q, dq, ref, k)[0].tolist())
    return out, ct


@pytest.mark.parametrize("glitch", [(100.0, 0.0), (0.0, 1e4), (0.3, 0.0), (1e300, 0.0)])
def test_the_computed_torque_baseline_refuses_an_implausible_state(glitch):
    """A state at q = 100 rad, a velocity of 1e4 rad/s, a jump of 0.3 rad in a sample, or
    1e300 at sample 5 (the shoulder): zero torque, counted with the reason, and every other
    sample's torque is the run's without it. (Before, the model's torque for that error,
    clipped: full torque on both joints.)"""
    states = [((0.01 * k, 0.02), (0.4, 0.0)) for k in range(12)]
    clean, _ = _computed_torque_on(states)
    states[5] = ((glitch[0], 0.02), (glitch[1], 0.0))
    got, ct = _computed_torque_on(states)
    assert got[5] == [0.0, 0.0] and ct.refused == 1 and "joint 0:" in ct.last_refusal
    assert got[:5] == clean[:5] and got[6:] == clean[6:]
    assert max(abs(t) for t in clean[5]) > 0.0


def test_a_differenced_velocity_spans_a_refused_sample():
    """velocity_source difference: the glitch is not fed to the difference, and the next
    sample's difference spans the two periods since the last good one (the arm moving at
    constant speed: the same torque as without the glitch)."""
    states = [((0.001 * k, 0.02), (math.nan, math.nan)) for k in range(12)]
    clean, _ = _computed_torque_on(states, "difference")
    states[5] = ((100.0, 0.02), (math.nan, math.nan))
    got, ct = _computed_torque_on(states, "difference")
    assert got[5] == [0.0, 0.0] and ct.refused == 1
    np.testing.assert_allclose(got[6:], clean[6:], rtol=1e-12, atol=1e-12)


def test_the_computed_torque_baselines_margins_are_its_parameters():
    """computed_torque_controller's guard margins widen what it takes: 200 rad beyond the
    limits and a jump of 200 rad let a state at q = 100 rad through; with the position margin
    alone widened, the jump check still refuses it."""
    states = [((0.01 * k, 0.02), (0.4, 0.0)) for k in range(12)]
    states[5] = ((100.0, 0.02), (0.4, 0.0))
    got, ct = _computed_torque_on(states, "measured", "guard.position_margin=200.0", "guard.jump_margin=200.0")
    assert ct.refused == 0 and got[5] != [0.0, 0.0]
    _, ct = _computed_torque_on(states, "measured", "guard.position_margin=200.0")
    assert ct.refused == 1 and "jumped" in ct.last_refusal
