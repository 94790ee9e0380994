"""Control under an actuation delay (docs/delay.md): the delay in the in-process loop, the
delay-aware block-control law by hand and on a plant it identifies exactly, the paper's law
unchanged at zero delay, the PID's tuning rule with the delay in its loop model."""
from __future__ import annotations

import math

import numpy as np
import pytest

from neural_block_control.app.simulate import run_in_process
from neural_block_control.core.block_control import (
    BlockGains,
    delay_aware_block_control,
    state_at_actuation,
)
from neural_block_control.core.controllers import PIDController, PIDGains
from neural_block_control.core.delay import CommandHistory, DelaySplit, preview_at
from neural_block_control.core.ekf import EKFSettings
from neural_block_control.core.identifier import IdentifierSettings, RHONNIdentifier
from neural_block_control.core.pid_loop import closed_loop_matrices, closed_loop_matrix, held_torque
from neural_block_control.params import tuning
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose, controller_node

T = 0.0025


def _identifier(**overrides) -> RHONNIdentifier:
    settings = dict(w1_prime=T, w2_prime=0.01, ekf1=EKFSettings(1.0, 1e-3, 0.1), ekf2=EKFSettings(1.0, 1e-3, 0.1),
                    activation="tanh", beta=1.0, w1_initial=(0.9,), w2_initial=(0.1, 0.2))
    settings.update(overrides)
    return RHONNIdentifier(IdentifierSettings(**settings))


# ------------------------------------------------------------------------- bookkeeping [D1]
def test_a_delay_splits_into_whole_samples_and_a_fraction():
    s = DelaySplit.of(0.0, T)
    assert (s.m, s.alpha, s.preview_points) == (0, 0.0, 3)
    s = DelaySplit.of(1e-3, T)
    assert (s.m, s.alpha, s.preview_points) == (0, pytest.approx(0.4), 4)
    s = DelaySplit.of(2.5e-3, T)  # one sample, whatever the rounding of 2.5e-3 / 0.0025
    assert (s.m, s.alpha, s.preview_points) == (1, 0.0, 4)
    s = DelaySplit.of(6e-3, T)
    assert (s.m, s.alpha, s.preview_points) == (2, pytest.approx(0.4), 6)
    with pytest.raises(ValueError, match="expected_delay"):
        DelaySplit.of(-1e-3, T)


def test_the_mean_torque_of_a_sample_is_split_at_the_delay():
    """[D1]: u_bar(k) = alpha u(k-m-1) + (1 - alpha) u(k-m)."""
    h = CommandHistory(DelaySplit.of(1e-3, T))      # m = 0, alpha = 0.4
    h.push(2.0)                                     # u(k-1)
    assert h.mean_with(5.0) == pytest.approx(0.4 * 2.0 + 0.6 * 5.0)
    h = CommandHistory(DelaySplit.of(3.5e-3, T))    # m = 1, alpha = 0.4
    for u in (1.0, 2.0):                            # u(k-2) = 1, u(k-1) = 2
        h.push(u)
    assert h.mean_over(0) == pytest.approx(0.4 * 1.0 + 0.6 * 2.0)  # over sample k: committed
    assert h.mean_with(7.0) == pytest.approx(0.4 * 1.0 + 0.6 * 2.0)  # u(k) does not act yet
    h.hold(1)                                       # a lost sample: the drive held u = 2
    assert (h.before(1), h.before(2)) == (2.0, 2.0)


def test_the_reference_between_samples_is_exact_on_a_parabola():
    xd = [0.1 + 0.2 * i - 0.03 * i * i for i in range(5)]
    for index in (0.0, 0.4, 1.0, 2.4, 3.0, 3.7, 4.5):  # 4.5: beyond the window, extrapolated
        assert preview_at(xd, index) == pytest.approx(0.1 + 0.2 * index - 0.03 * index ** 2, abs=1e-14)
    assert preview_at(xd, 2.0) == xd[2]


# ------------------------------------------------------------------------- the law [D4]-[D6]
def test_the_state_at_actuation_by_hand():
    """[D5] with m = 0, alpha = 0.4: one step of (18) with u(k-1), then the arc of constant
    acceleration that ends there; [D4] with m = 1: (18) with the committed u(k-1)."""
    ident = _identifier()
    S = math.tanh
    chi1, chi2, u_prev = 0.2, 0.5, 3.0
    h = CommandHistory(DelaySplit.of(1e-3, T))
    h.push(u_prev)
    n1 = 0.9 * S(chi1) + T * chi2
    n2 = 0.1 * S(chi1) + 0.2 * S(chi2) + 0.01 * u_prev
    a = 0.4
    p1 = chi1 + a * (n1 - chi1) - 0.5 * a * (1 - a) * T * (n2 - chi2)
    p2 = chi2 + a * (n2 - chi2)
    assert state_at_actuation(ident, chi1, chi2, h) == pytest.approx((p1, p2), rel=1e-13)
    h = CommandHistory(DelaySplit.of(T, T))
    h.push(u_prev)
    assert state_at_actuation(ident, chi1, chi2, h) == pytest.approx((n1, n2), rel=1e-13)


def test_the_delay_aware_law_is_the_block_law_one_delay_ahead_by_hand():
    """[D6]: (19)-(25) at the predicted state, against the reference 0.4 samples later
    (interpolated), the prediction standing for both the plant and the neural state."""
    ident = _identifier()
    ident.reset(0.0, 0.0)
    gains = BlockGains(k1=0.3, k2=0.2, tau_max=1e5)
    h = CommandHistory(DelaySplit.of(1e-3, T))
    h.push(-1.0)
    chi1, chi2 = 0.1, 1.0
    preview = [0.12, 0.125, 0.13, 0.136]
    p1, p2 = state_at_actuation(ident, chi1, chi2, h)
    S = math.tanh
    xd = [preview_at(preview, 0.4 + i) for i in range(3)]
    z1 = p1 - xd[0]                                                   # (19)
    x2d = (-0.9 * S(p1) + xd[1] + 0.3 * z1) / T                       # (21)
    x1n = 0.9 * S(p1) + T * p2
    x2d_next = (-0.9 * S(x1n) + xd[2] + 0.3 * (x1n - xd[1])) / T      # [M2]
    z2 = p2 - x2d                                                     # (22)
    ueq = (-(0.1 * S(p1) + 0.2 * S(p2)) + x2d_next + 0.2 * z2) / 0.01  # (23)
    out = delay_aware_block_control(ident, gains, chi1, chi2, preview, h)
    assert (out.z1, out.x2d, out.z2, out.u_eq) == pytest.approx((z1, x2d, z2, ueq), rel=1e-12)


@pytest.mark.parametrize("m,k1,k2", [(1, 0.3, 0.0), (1, 0.5, 0.6), (2, 0.4, 0.3)])
def test_with_a_plant_the_identifier_equals_the_block_dynamics_hold_one_delay_ahead(m, k1, k2):
    """Plant = the RHONN with fixed weights, its input m samples late: with the torque really
    applied fed to it the identifier predicts exactly (e = 0), the predicted state at k + m is
    the plant's, and (13) holds on that grid: z1(k+1) = k1 z1(k) + w1' z2(k), z2(k+1) = k2 z2(k)."""
    w1, w2, w1p, w2p = (0.8,), (0.3, 0.5), T, 0.01
    S = math.tanh
    ident = _identifier(w1_initial=w1, w2_initial=w2, w2_prime=w2p)
    chi1, chi2 = 0.05, 0.0
    ident.reset(chi1, chi2)
    h = CommandHistory(DelaySplit.of(m * T, T))
    gains = BlockGains(k1, k2, tau_max=1e9)
    xd = lambda k: 0.3 * math.sin(0.01 * k) + 0.1
    sent: list[float] = []
    states, zs, predicted = [], [], []
    for k in range(200):
        e1, e2 = ident.train(chi1, chi2)
        assert abs(e1) < 1e-12 and abs(e2) < 1e-9
        states.append((chi1, chi2))
        predicted.append(state_at_actuation(ident, chi1, chi2, h))
        out = delay_aware_block_control(ident, gains, chi1, chi2, [xd(k + i) for i in range(3 + m)], h)
        zs.append((out.z1, out.z2))
        ident.predict(chi1, chi2, h.mean_with(out.u))
        h.push(out.u)
        sent.append(out.u)
        applied = sent[k - m] if k >= m else 0.0
        chi1, chi2 = (w1[0] * S(chi1) + w1p * chi2, w2[0] * S(chi1) + w2[1] * S(chi2) + w2p * applied)
    for k in range(len(predicted) - m):
        assert predicted[k] == pytest.approx(states[k + m], abs=1e-12)
    for (z1, z2), (z1n, z2n) in zip(zs[m:], zs[m + 1:]):
        assert z1n == pytest.approx(k1 * z1 + w1p * z2, abs=1e-10)
        assert z2n == pytest.approx(k2 * z2, abs=1e-8)


# ------------------------------------------------------------------------- the loop
def _exp(controller: str, *sets: str, scenario: str | None = None, duration: float = 0.5):
    return compose("paper", controller, scenarios=[scenario] if scenario else [],
                   overrides=[f"plant_sim.duration={duration}", *sets])


@pytest.mark.slow   # the in-process runner end to end: an experiment composed, run and measured
def test_zero_delay_is_the_paper_law_bit_for_bit():
    """actuation_delay = 0 and expected_delay = 0 (the defaults, given explicitly) are today's
    loop and law: identical trajectories, torques and signals."""
    base, _ = run_in_process(_exp("neural"))
    zero, _ = run_in_process(_exp("neural", "plant_sim.actuation_delay=0.0",
                                  "shoulder_controller.expected_delay=0.0", "elbow_controller.expected_delay=0.0"))
    assert np.array_equal(base.position, zero.position) and np.array_equal(base.effort, zero.effort)
    for joint in base.joints:
        for name, values in base.signals[joint].items():
            assert np.array_equal(values, zero.signals[joint][name], equal_nan=True), name


@pytest.mark.slow   # the in-process runner end to end: an experiment composed, run and measured
def test_in_process_a_delay_of_one_sample_applies_each_command_one_sample_later():
    """The loop with actuation_delay = T against a loop written out here: the PID's command
    k is held over sample k + 1 (zero before the first), bit for bit."""
    exp = _exp("pid", f"plant_sim.actuation_delay={T}", duration=0.25)
    log, _ = run_in_process(exp)
    _, plant = factory.plant(exp.plant)
    pids = [factory.joint_controller(exp.controllers[j], controller_node(j)) for j in exp.joints]
    refs = [factory.reference(exp.references[j]) for j in exp.joints]
    previous = [0.0, 0.0]
    for k in range(exp.steps):
        q, _ = plant.measured()
        assert q == list(log.position[k])
        u = [c.step(q[i], math.nan, refs[i].preview(k, T), math.nan, k).effort for i, c in enumerate(pids)]
        assert u == list(log.effort[k])
        plant.step(previous)
        previous = u


def test_in_process_a_torque_step_acts_exactly_the_delay_later():
    """A step of the command at sample k0 under a 1 ms delay, through the simulated drive the
    in-process loop and plant_sim share (loop/backend.SimulatedArm): the arm moves as under
    the old torque until k0 T + 1 ms, then as under the new one (two plants, integrated
    piecewise by hand: segment boundaries on the plant's exact switch time)."""
    from neural_block_control.loop.backend import SimulatedArm

    exp = _exp("pid", "plant_sim.actuation_delay=0.001", duration=0.05)
    _, delayed = factory.plant(exp.plant)
    _, by_hand = factory.plant(exp.plant)
    arm = SimulatedArm(delayed, exp.joints, [150.0, 15.0], actuation_delay=1e-3)
    commands = [[0.0, 0.0]] * 5 + [[30.0, 3.0]] * 5
    applied = []
    for k, u in enumerate(commands):
        for j, value in enumerate(u):
            arm.write(j, value, k * T)
        applied.append(arm.read(k + 1).effort)
    previous = [0.0, 0.0]
    for k, u in enumerate(commands):
        switch = (k * T + 1e-3) - k * T  # the loop's clock: the command's time minus the sample's
        mean = by_hand.step_piecewise([(0.0, previous), (switch, u)])
        previous = u
        assert list(mean) == pytest.approx(applied[k], abs=0.0)
    assert delayed.q.tolist() == by_hand.q.tolist() and delayed.dq.tolist() == by_hand.dq.tolist()
    assert applied[5] == pytest.approx([0.6 * 30.0, 0.6 * 3.0])   # 1.5 ms of the 2.5 ms sample
    assert applied[4] == [0.0, 0.0] and applied[6] == pytest.approx([30.0, 3.0], rel=1e-15)


@pytest.mark.slow   # the in-process runner end to end: an experiment composed, run and measured
@pytest.mark.parametrize("window", [40, 0])
def test_in_process_the_safety_layer_latches_the_paper_laws_chatter_under_a_delay(window):
    """The in-process loop's plant side is the bridges' (loop/bridge.BridgeCore): the paper's
    law with every command one sample late chatters between its limits, and the safety layer
    latches damping, then zero torque, as plant_sim does over ROS; with the chatter guard off
    (window 0) the layer lets it through, and the metrics say nothing of it."""
    _, metrics = run_in_process(_exp("neural", f"plant_sim.actuation_delay={T}",
                                     f"plant_sim.safety.chatter_window={window}", duration=2.0))
    if window:
        record = metrics["safety"]
        assert record["state"] == "stopped" and record["counts"]["chatter"] == 1, record
        assert 0.25 < record["left_active_at_s"] < 0.5, record   # it chatters from ~0.24 s
        assert any(e.startswith("safety: active -> damping: chatter: ") for e in record["events"]), record
    else:
        assert "safety" not in metrics, metrics["safety"]
    _, nominal = run_in_process(_exp("neural", duration=0.5))
    assert "safety" not in nominal   # a nominal run goes through it untouched


# ------------------------------------------------------------------------- the PID's rule
def test_the_pid_rule_gives_the_shipped_bandwidth_and_less_under_delay():
    """(s + wn)^3 on M_ii(q2 = pi/2), 6 dB margin of the coupled loop: 69 rad/s without delay
    (config/controllers/pid.yaml), 96 rad/s for a joint alone, and less with the delay."""
    th1, th2, th3 = 2.3516, 0.0838, 0.1019
    masses = [np.array([[th1 + 2 * th2 * math.cos(q2), th3 + th2 * math.cos(q2)],
                        [th3 + th2 * math.cos(q2), th3]]) for q2 in np.linspace(-1.134, 3.229, 12)]
    J = np.array([th1, th3])
    wn = lambda masses, d=0.0: float(tuning.largest_wn(masses, J, T, per_joint=False, delay=d)[0])
    assert wn(masses) == pytest.approx(69.0, abs=0.3)
    assert wn([np.diag(J)]) == pytest.approx(96.4, abs=0.5)
    under = [wn(masses, d) for d in (0.5e-3, 1e-3, 2.5e-3)]
    assert 69.0 > under[0] > under[1] > under[2] > 25.0
    assert under[2] == pytest.approx(30.4, abs=0.3)  # config/controllers/pid_delay.yaml


def test_the_pid_loop_model_is_the_pid_and_the_delayed_plant():
    """closed_loop_matrix against the PIDController stepping one joint (J ddq = tau, exact
    sampling) whose command acts 1 ms late: the same trajectory."""
    J, d, wn = 0.1019, 1e-3, 40.0
    kp, ki, kd, tf = 3 * J * wn ** 2, J * wn ** 3, 3 * J * wn, T / 5
    A_cl = closed_loop_matrix(np.array([[J]]), [kp], [ki], [kd], [tf], T, d)
    x = np.zeros(A_cl.shape[0])
    x[0], x[4] = 0.01, -0.01  # q(0), and e(-1) = e(0) as the PID starts (no derivative kick)
    pid = PIDController("j", PIDGains(kp, ki, kd, tf, 1.0, 1e9), T)
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0 / J]])
    phi_a, psi_a = held_torque(A, B, d)
    phi_b, psi_b = held_torque(A, B, T - d)
    state, previous = np.array([0.01, 0.0]), 0.0
    for _ in range(60):
        u = pid.step(state[0], 0.0, [0.0, 0.0, 0.0]).effort
        state = phi_b @ (phi_a @ state + psi_a[:, 0] * previous) + psi_b[:, 0] * u
        previous = u
        x = A_cl @ x
        assert x[:2] == pytest.approx(state, rel=1e-9, abs=1e-15)


def test_the_postures_closed_loops_are_solved_in_batches_each_its_own():
    """The gain-margin check builds and solves the closed loops RADII_BATCH postures at a
    time: each posture's loop is its own (its arm's rows from its own inertia), and the radii
    come in the postures' order across the batches, the first unstable one where it is."""
    rng = np.random.default_rng(3)
    masses = []
    for _ in range(tuning.RADII_BATCH + 5):
        a = 0.2 * rng.normal(size=(2, 2))
        masses.append(np.diag([0.8, 0.12]) + a @ a.T)
    masses[tuning.RADII_BATCH + 2] = masses[tuning.RADII_BATCH + 2] / 40.0   # a light arm: unstable
    gains = ([40.0, 6.0], [300.0, 40.0], [2.0, 0.3], [T / 5] * 2)
    stacked = closed_loop_matrices(masses, *gains, T, 1e-3, [0.1, 0.05])
    for M, loop in zip(masses, stacked):
        np.testing.assert_array_equal(loop, closed_loop_matrix(M, *gains, T, 1e-3, [0.1, 0.05]))
    inertia = np.array([0.8, 0.12])
    radii = list(tuning._radii(masses, inertia, 40.0, T, 1.0, 1e-3))
    alone = [max(abs(np.linalg.eigvals(closed_loop_matrix(M, *_pid_gains(inertia, 40.0), T, 1e-3))))
             for M in masses]
    assert radii == pytest.approx(alone, rel=1e-12, abs=0)
    assert [k for k, r in enumerate(radii) if r >= 1.0] == [tuning.RADII_BATCH + 2]
    assert not tuning.stable(masses, inertia, 40.0, T, 1.0, 1e-3)
    assert tuning.stable(masses[:tuning.RADII_BATCH + 2], inertia, 40.0, T, 1.0, 1e-3)


def _pid_gains(inertia: np.ndarray, wn: float) -> tuple:
    """kp, ki, kd and the derivative filter of params/tuning's (s + wn)^3 rule."""
    return 3.0 * inertia * wn**2, inertia * wn**3, 3.0 * inertia * wn, np.full(inertia.size, tuning.FILTER_SHARE * T)


# ------------------------------------------------------------------------- end to end
@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["quantized", "nominal"])
def test_one_sample_of_delay_the_delay_aware_law_does_not_chatter(scenario):
    """2.5 ms of actuation delay (one sample), 5 s of the paper's experiment: the paper's law
    chatters against its bounds; config/controllers/neural_delay.yaml stays off them
    (saturated <= 1 %) and tracks better than the PID without any delay."""
    sets = ("plant_sim.actuation_delay=0.0025",)
    # the law alone, as docs/delay.md measures it: with the chatter guard on, the layer latches
    # the paper's law within 0.5 s and its controllers are suspended from then on
    _, paper = run_in_process(_exp("neural", *sets, "plant_sim.safety.chatter_window=0", scenario=scenario,
                                   duration=5.0))
    _, aware = run_in_process(_exp("neural_delay", *sets, scenario=scenario, duration=5.0))
    assert max(j["saturated_fraction"] for j in paper["joints"].values()) > 0.05
    for joint, pid_rms in (("shoulder", 0.091e-3), ("elbow", 0.215e-3)):
        j = aware["joints"][joint]
        assert j["saturated_fraction"] <= 0.01
        assert j["rms_tracking_error_rad"] < pid_rms


def _derived(*sets: str, controller: str = "neural", duration: float = 4.0):
    return compose("paper", controller, plant="double_pendulum", overrides=[f"plant_sim.duration={duration}", *sets])


def test_gains_derived_for_a_delay_are_the_delay_aware_laws():
    """tuning.neural with an expected delay: w2' near the largest true input gain (1.1x, not
    the paper rule's 2x), k1 0.7 and k2 0.5 as in neural_delay.yaml, the delay itself, block 2
    learning a third as fast; block 1 as without delay. Without one, the paper's rule."""
    est = tuning.JointEstimate("j", 0.0025, (0.4 * 0.0025, 0.45 * 0.0025, 0.5 * 0.0025), 2.4, 150.0)
    plain, _ = tuning.neural(est)
    aware, comments = tuning.neural(est, 0.0017)
    assert plain["w2_prime"] == pytest.approx(0.5 * 0.0025 / tuning.LOOP_GAIN)
    assert (plain["k1"], plain["k2"]) == (tuning.K1, 0.0) and "expected_delay" not in plain
    assert aware["w2_prime"] == pytest.approx(1.1 * 0.5 * 0.0025)
    assert (aware["k1"], aware["k2"], aware["expected_delay"]) == (0.7, 0.5, 0.0017)
    assert aware["ekf2"]["q"] == pytest.approx(plain["ekf2"]["q"] / 3.0)
    assert {k: v for k, v in aware["ekf2"].items() if k != "q"} == {k: v for k, v in plain["ekf2"].items() if k != "q"}
    assert aware["ekf1"] == plain["ekf1"]
    assert any("expected_delay = 1.7 ms" in line for line in comments)
    for bad in (-1e-3, math.nan, math.inf):
        with pytest.raises(ValueError, match="expected_delay"):
            tuning.neural(est, bad)


@pytest.mark.parametrize("sets, controller, delay", [
    ((), "neural", 0.0),
    ((), "neural_delay", 0.0025),   # the file's delay, on an arm its sections are not for
    (("joint1_controller.expected_delay=0.0017", "joint2_controller.expected_delay=0.0017"), "neural", 0.0017),
    (("/**.expected_delay=0.002",), "neural", 0.002),
])
def test_an_arm_without_gains_gets_them_derived_for_the_delay_its_controllers_expect(sets, controller, delay):
    """compose derives a generated arm's gains for the expected delay --set gives its
    controllers (what `nbc run --expected-delay` passes) or, without one, its controller
    file's: `--controller neural_delay --plant double_pendulum` is the delay-aware law at 2.5
    ms (before, the paper's gains with expected_delay 0: the file's delay was dropped with its
    sections), and `--expected-delay` no longer puts the paper's gains behind a predictor."""
    exp = _derived(*sets, controller=controller)
    for joint, values in exp.controllers.items():
        assert values["expected_delay"] == delay
        assert (values["k1"], values["k2"]) == ((0.7, 0.5) if delay else (tuning.K1, 0.0)), joint
    assert ("for the delay-aware law" in exp.notes[-1]) == (delay > 0), exp.notes[-1]


@pytest.mark.slow   # the in-process runner end to end: two runs composed, run and measured
def test_on_a_light_arm_the_gains_derived_for_its_delay_keep_it_tracking():
    """The double pendulum (about 500 and 1500 /(kg m^2) of input gain, its joints' inertia
    coupled at 0.9) with 2.5 ms of actuation delay, the whole 20 s: the paper's rule with
    expected_delay 0 chatters into its error (more than 20 mrad RMS); derived for the 2.5 ms
    it expects, the delay-aware law tracks within 10 mrad and the safety layer never latches
    (docs/robots.md, "Gains for a delay"; with block 2 learning as fast as without delay it
    ran away after 7 s)."""
    delay = "plant_sim.actuation_delay=0.0025"
    _, paper = run_in_process(_derived(delay, "plant_sim.safety.chatter_window=0", duration=20.0))
    _, aware = run_in_process(_derived(delay, "/**.expected_delay=0.0025", duration=20.0))
    assert max(j["rms_tracking_error_rad"] for j in paper["joints"].values()) > 20e-3
    assert max(j["rms_tracking_error_rad"] for j in aware["joints"].values()) < 10e-3
    assert "safety" not in aware, aware.get("safety")
    assert max(j["saturated_fraction"] for j in aware["joints"].values()) == 0.0


@pytest.mark.slow   # the in-process runner on the six-joint arm
def test_gains_for_a_delay_the_loop_does_not_have_are_stopped_within_a_tenth_of_a_second():
    """The UR5 with the delay-aware gains derived for 1.7 ms on a loop without delay: the
    predictor applies torques the arm already has, and the wrists' torques swing 0.4-1.8
    effort limits a sample, saturated on few samples. The chatter guard took that to damping
    only 10.3 s in, when a wrist saturated on half of its window; its variation rule (16
    limits over the 40 samples) does within 0.1 s (tools/torque_variation.py; docs/robots.md,
    "Gains for a delay")."""
    exp = compose("paper", "neural", plant="ur5", overrides=["/**.expected_delay=0.0017", "plant_sim.duration=1.0"])
    assert exp.plant["actuation_delay"] == 0.0
    _, metrics = run_in_process(exp)
    safety = metrics["safety"]
    assert safety["left_active_at_s"] < 0.1, safety
    assert "active -> damping: chatter: " in safety["events"][0] and "with its torque varying by" in safety["events"][0]


# ------------------------------------------------------------------------- configuration
def test_the_delays_are_validated_and_nbc_run_sets_the_expected_one():
    from neural_block_control.app.runner import ARRIVAL_P50_S, expected_delay_overrides

    with pytest.raises(ValueError, match="actuation_delay"):
        _exp("neural", "plant_sim.actuation_delay=-0.001")
    with pytest.raises(ValueError, match="expected_delay"):
        _exp("neural", "elbow_controller.expected_delay=-0.001")
    exp = _exp("neural", "plant_sim.actuation_delay=0.002")
    assert expected_delay_overrides(exp, "auto", "lockstep") == [
        "shoulder_controller.expected_delay=0.002", "elbow_controller.expected_delay=0.002"]
    assert expected_delay_overrides(exp, "auto", "realtime")[0] == \
        f"shoulder_controller.expected_delay={0.002 + ARRIVAL_P50_S!r}"
    assert expected_delay_overrides(exp, "0.0025", "realtime")[1] == "elbow_controller.expected_delay=0.0025"
    # a bridge's own delay is added in realtime: ros2_control's update cycle, the drive's link
    from neural_block_control.app.bridges import BridgeOptions, declared_delay

    assert declared_delay(BridgeOptions("sim")) == 0.0
    assert declared_delay(BridgeOptions("ros2_control", update_rate=500.0)) == pytest.approx(2.1e-3)
    assert declared_delay(BridgeOptions("udp", drive_delay=1e-3)) == pytest.approx(1.2e-3)
    # a drive sending its state every 10 servo cycles of 4 kHz: each state 1.125 ms older on average
    assert declared_delay(BridgeOptions("udp", state_every=10)) == pytest.approx(0.2e-3 + 1.125e-3)
    r2c = declared_delay(BridgeOptions("ros2_control"))
    assert expected_delay_overrides(exp, "auto", "realtime", r2c)[0] == \
        f"shoulder_controller.expected_delay={0.002 + ARRIVAL_P50_S + r2c!r}"
    assert expected_delay_overrides(exp, "auto", "lockstep", r2c)[0] == "shoulder_controller.expected_delay=0.002"
    with pytest.raises(ValueError, match="--expected-delay"):
        expected_delay_overrides(exp, "soon", "realtime")


def test_nbc_run_warns_when_the_expected_delay_outruns_the_watchdogs_lag():
    """A realtime run whose controllers expect their commands to reach the bridge more samples
    late than watchdog_max_lag lets count is warned about (it would latch damping), naming the
    value to set; the arm's and the bridge's declared delays act after the arrival and do not
    count; lockstep has no such lag."""
    from neural_block_control.app.bridges import BridgeOptions, declared_delay
    from neural_block_control.app.runner import RunOptions, compose_run, watchdog_lag_warning

    assert watchdog_lag_warning(_exp("neural_delay", "elbow_controller.expected_delay=0.0049"), "realtime") is None
    late = _exp("neural_delay", "elbow_controller.expected_delay=0.006")
    says = watchdog_lag_warning(late, "realtime")
    assert says is not None and says.startswith("elbow_controller: ") and "6 ms (2 samples)" in says
    assert "raise plant_sim.watchdog_max_lag to 2," in says and "watchdog_periods" not in says.split("(docs")[0]
    assert watchdog_lag_warning(late, "lockstep") is None
    assert watchdog_lag_warning(_exp("neural_delay", "elbow_controller.expected_delay=0.006",
                                     "plant_sim.watchdog_max_lag=2"), "realtime") is None
    assert watchdog_lag_warning(_exp("neural_delay", "elbow_controller.expected_delay=0.006",
                                     "plant_sim.actuation_delay=0.0025"), "realtime") is None
    r2c = declared_delay(BridgeOptions("ros2_control"))
    assert watchdog_lag_warning(_exp("neural_delay", f"elbow_controller.expected_delay={0.0048 + r2c}"),
                                "realtime", r2c) is None
    assert watchdog_lag_warning(_exp("neural_delay", f"elbow_controller.expected_delay={0.0052 + r2c}"),
                                "realtime", r2c) is not None
    far = watchdog_lag_warning(_exp("neural_delay", "elbow_controller.expected_delay=0.04"), "realtime")
    assert "raise plant_sim.watchdog_max_lag to 16 and watchdog_periods to 16 or more" in far
    # nbc run says it before anything starts, among compose's notes
    exp = compose_run(RunOptions(controller="neural_delay", mode="realtime", duration=1.0,
                                 overrides=["elbow_controller.expected_delay=0.006"]))
    assert [n for n in exp.notes if n.startswith("warning: elbow_controller: expected_delay")]


@pytest.mark.slow   # three experiments composed for the sweep, and nbc tune's derivation with its margin
def test_compare_retunes_a_derived_pid_for_a_delay_by_the_rule_that_derived_it():
    """`nbc compare --plant double_pendulum --controllers pid@delay`: the arm's PIDs are derived
    from its model (exp.derived), so each delay retunes them by that rule, each joint's wn the
    largest that keeps the margin with the delay in the loop (what `nbc tune --expected-delay`
    writes); at no delay they are the derived PIDs themselves. Before, the ITL arm's rule (one wn,
    J at q2 = pi/2) gave another PID, 47.3 / 32.6 mrad at no delay against the derived 43.9 / 47.3."""
    from neural_block_control.app.compare import plan_at_delay
    from neural_block_control.app.tune import from_model

    derived = _derived(controller="pid")
    assert derived.derived == ["joint1", "joint2"] and compose("paper", "pid").derived == []
    at_zero = plan_at_delay("paper", "pid@delay", "nominal", 0.0, plant="double_pendulum",
                            overrides=["plant_sim.duration=4.0"])
    assert at_zero.controllers == derived.controllers
    delayed = plan_at_delay("paper", "pid@delay", "nominal", 0.0025, plant="double_pendulum",
                            overrides=["plant_sim.duration=4.0"])
    tuned = from_model(derived, 0.0025)
    for joint in ("joint1", "joint2"):
        for key in ("kp", "ki", "kd"):
            assert delayed.controllers[joint][f"pid.{key}"] == pytest.approx(tuned.pid[joint]["pid"][key], rel=1e-12)
        assert delayed.controllers[joint]["pid.kp"] < derived.controllers[joint]["pid.kp"]


def test_a_delay_files_gains_on_another_arm_are_derived_for_its_delay():
    """config/controllers/pid_delay.yaml and neural_delay.yaml say what they are made for
    (nbc.tuned_for_delay 2.5 ms): on an arm they have no sections for, the PIDs are derived for
    that delay (each wn the largest that keeps the margin with it, as `nbc tune
    --expected-delay` derives them), not for none (before: pid_delay on the double pendulum was
    the delay-free PID); and tools/tune_pid.py writes the file as it is, that section with it."""
    from neural_block_control.app.tune import from_model
    from neural_block_control.app.tune_pid import controller_file, retune

    plain, delayed = _derived(controller="pid"), _derived(controller="pid_delay")
    assert delayed.runner["tuned_for_delay"] == 0.0025 and plain.runner["tuned_for_delay"] == 0.0
    tuned = from_model(plain, 0.0025)
    for joint in ("joint1", "joint2"):
        assert delayed.controllers[joint]["pid.kp"] == pytest.approx(tuned.pid[joint]["pid"]["kp"], rel=1e-12)
        assert delayed.controllers[joint]["pid.kp"] < plain.controllers[joint]["pid.kp"]
    assert "for a delay of 2.5 ms" in delayed.notes[-1]
    itl = compose("paper", "pid_delay")
    from pathlib import Path

    shipped = (Path(__file__).resolve().parents[1] / "config" / "controllers" / "pid_delay.yaml").read_text()
    assert controller_file(itl, retune(itl, 0.0025)) == shipped


def test_nbc_run_warns_when_an_expected_delay_meets_gains_made_for_none():
    """--expected-delay on gains made for no delay (k2 0: neural.yaml, `nbc tune` without
    --expected-delay) is warned about, naming the controllers and the way to gains for it;
    neural_delay.yaml's, and a generated arm's (derived for the delay it is given), are not."""
    from neural_block_control.app.runner import RunOptions, compose_run, undelayed_gains_warning

    assert undelayed_gains_warning(_exp("neural")) is None   # no delay expected
    says = undelayed_gains_warning(_exp("neural", "elbow_controller.expected_delay=0.0017"))
    assert says is not None and says.startswith("elbow_controller: expected_delay set on gains made for no delay")
    assert "nbc tune --plant ARM --expected-delay SECONDS" in says
    assert undelayed_gains_warning(_exp("neural_delay")) is None
    assert undelayed_gains_warning(_derived("/**.expected_delay=0.0017")) is None
    exp = compose_run(RunOptions(controller="neural", mode="realtime", duration=1.0, expected_delay="auto"))
    assert [n for n in exp.notes if n.startswith("warning: shoulder_controller, elbow_controller: expected_delay set")]
    exp = compose_run(RunOptions(controller="neural", plant="double_pendulum", mode="realtime", duration=1.0,
                                 expected_delay="auto"))
    assert not [n for n in exp.notes if "gains made for no delay" in n], exp.notes
    assert {v["k2"] for v in exp.controllers.values()} == {tuning.DELAY_K2}


def test_nbc_run_warns_when_the_expected_delay_is_far_from_the_loops():
    """An expected_delay more than 1 ms off the delay the loop is estimated to have (the arm's
    actuation_delay, in realtime plus the arrival over DDS and the bridge's declared delay) is
    warned about: neural_delay.yaml (2.5 ms) on an arm without delay chatters at its limits.
    Within 1 ms (the README's realtime run of neural_delay on one sample of delay: 3.1 ms
    estimated) it is not. So is the paper's law (expected_delay 0) on a loop estimated above
    1.5 ms (behind ros2_control: 1.7 ms)."""
    from neural_block_control.app.bridges import BridgeOptions, declared_delay
    from neural_block_control.app.runner import ARRIVAL_P50_S, delay_mismatch_warning, estimated_delay

    exp = _exp("neural_delay")
    says = delay_mismatch_warning(exp, "lockstep")
    assert says is not None and says.startswith("shoulder_controller, elbow_controller: expected_delay 2.5 ms")
    assert "lockstep loop is estimated at 0 ms" in says
    assert delay_mismatch_warning(exp, "realtime") is not None   # 0.6 ms: 1.9 ms short
    one_sample = _exp("neural_delay", "plant_sim.actuation_delay=0.0025")
    assert delay_mismatch_warning(one_sample, "lockstep") is None
    assert estimated_delay(one_sample, "realtime") == pytest.approx(0.0025 + ARRIVAL_P50_S)
    assert delay_mismatch_warning(one_sample, "realtime") is None
    r2c = declared_delay(BridgeOptions("ros2_control"))
    assert delay_mismatch_warning(exp, "realtime", r2c) is None       # 0.6 + 1.1 ms: within 1 ms of 2.5
    told = _exp("neural", "elbow_controller.expected_delay=0.004")
    assert "elbow_controller: expected_delay 4 ms" in delay_mismatch_warning(told, "realtime", r2c)
    # the paper's law (expected_delay 0): over DDS (0.6 ms) and the UDP drive, not behind ros2_control
    assert delay_mismatch_warning(_exp("neural"), "realtime") is None
    assert delay_mismatch_warning(_exp("neural"), "realtime", declared_delay(BridgeOptions("udp"))) is None
    free = delay_mismatch_warning(_exp("neural"), "realtime", r2c)
    assert free.startswith("shoulder_controller, elbow_controller: the paper's law (expected_delay 0) on a "
                           "realtime loop estimated at 1.7 ms"), free
    # nbc run says it before anything starts
    from neural_block_control.app.runner import RunOptions, compose_run

    exp = compose_run(RunOptions(controller="neural_delay", mode="lockstep", duration=1.0))
    assert [n for n in exp.notes if n.startswith("warning: shoulder_controller, elbow_controller: expected_delay 2.5")]
    exp = compose_run(RunOptions(controller="neural_delay", mode="lockstep", duration=1.0,
                                 scenarios=["delay_one_sample"]))
    assert not [n for n in exp.notes if "is estimated at" in n], exp.notes


def test_a_controller_asks_for_the_reference_points_its_law_needs():
    exp = _exp("neural_delay")
    c = factory.joint_controller(exp.controllers["elbow"], controller_node("elbow"))
    assert c.preview_points == 4  # 2.5 ms: x_d(k) .. x_d(k+3)
    exp = _exp("neural", "elbow_controller.expected_delay=0.001")
    assert factory.joint_controller(exp.controllers["elbow"], controller_node("elbow")).preview_points == 4
    assert factory.joint_controller(_exp("neural").controllers["elbow"], "elbow_controller").preview_points == 3


@pytest.mark.slow
def test_compare_sweeps_the_delay_with_a_table_and_a_figure(tmp_path):
    from neural_block_control.app.compare import compare

    doc = compare("paper", tmp_path, controllers=["neural", "pid@delay"], scenarios=["nominal"],
                  overrides=["plant_sim.duration=0.6"], delays=[0.0, 2.5e-3])
    by_delay = doc["results_by_delay"]
    assert set(by_delay) == {"0.0", "0.0025"}
    paper = by_delay["0.0"]["nominal"]["neural"]["joints"]["shoulder"]
    late = by_delay["0.0025"]["nominal"]["neural"]["joints"]["shoulder"]
    assert late["rms_tracking_error_rad"] > paper["rms_tracking_error_rad"]
    text = (tmp_path / "compare.md").read_text()
    assert "| 2.5 ms |" in text and "pid@delay" in text
    assert (tmp_path / "delay.png").stat().st_size > 10000
    # the paper's law chatters one sample late: the safety layer latched it, and the table says so
    rows = {line.split(" | ")[0]: line for line in text.splitlines() if line.startswith("| ")}
    neural_late, pid_late = rows["| 2.5 ms"].split(" | ")[1:3]
    assert "latched at 0." in neural_late and "(chatter)" in neural_late and "latched" not in pid_late, rows["| 2.5 ms"]
    assert "latched" not in rows["| 0 ms"], rows["| 0 ms"]


def test_a_pid_is_retuned_for_a_delay_not_told_it():
    from neural_block_control.app.runner import expected_delay_overrides

    with pytest.raises(ValueError, match="tune_pid"):
        _exp("pid", "elbow_controller.expected_delay=0.0025")
    assert expected_delay_overrides(_exp("pid"), "auto", "realtime") == []


def _transient_delay_tool():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "tools" / "transient_delay.py"
    spec = importlib.util.spec_from_file_location("transient_delay", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.parametrize("width, lag, latched", [(100, 2, (430, 470)), (400, 2, (430, 470)), (100, 3, (430, 480)),
                                                 (400, 1, None), (40, 2, None), (0, 0, None)])
def test_the_safety_layer_latches_the_chatter_of_a_transient_delay(width, lag, latched):
    """The paper's law with its commands acting `lag` samples late for `width` samples from
    sample 400 (tools/transient_delay.py, in process): its applied torques through the
    bridges' safety layer with the shipped parameters. It chatters between its torque limits
    with two samples or more, and the layer latches damping within ~0.1 s (the sample range
    given); one sample late, a short window or no delay at all it passes untouched."""
    from neural_block_control.loop.safety import ACTIVE, ARMED, DAMPING, SafetyLayer

    tool = _transient_delay_tool()
    exp = compose("paper", "neural", overrides=[f"plant_sim.duration={tool.DURATION_S}"])
    _, _, torque = tool.run_late(set(range(400, 400 + width)), lag)
    robot = factory.robot(exp.plant)
    layer = SafetyLayer(factory.safety_config(exp.plant, exp.joints, robot.array("effort_limit").tolist(), robot))
    layer.arm()
    at = None
    for k, row in enumerate(torque):
        for i, tau in enumerate(row):
            layer.apply(i, k, float(tau))
        layer.on_sample(k + 1, [0.0] * len(row), [0.0] * len(row))
        if layer.state not in (ACTIVE, ARMED):
            at = k + 1
            break
    if latched is None:
        assert at is None and layer.state == ACTIVE, layer.reason
    else:
        assert layer.state == DAMPING and layer.reason.startswith("chatter: "), layer.reason
        assert latched[0] <= at <= latched[1], (at, layer.reason)


def test_a_drive_with_a_state_rate_of_its_own_is_a_udp_option_passed_to_the_drive():
    """`nbc run --drive-state-every N` reaches the drive emulator's argv; it needs the UDP
    bridge and N >= 1."""
    from neural_block_control.app.bridges import BridgeOptions, check, with_bridge
    from neural_block_control.app.launch_file import ProcessSpec

    plant = ProcessSpec(name="plant_sim", argv=["plant_sim", "--ros-args", "--params-file", "arm.yaml"])
    drive, bridge = with_bridge([plant], BridgeOptions("udp", state_every=20))
    assert drive.name == "drive_emulator" and drive.argv[drive.argv.index("--state-every") + 1] == "20"
    assert drive.argv[drive.argv.index("--params-file") + 1] == "arm.yaml" and bridge.executable == "udp_bridge"
    check(BridgeOptions("udp", state_every=20), "realtime")
    with pytest.raises(ValueError, match="--drive-state-every need --bridge udp"):
        check(BridgeOptions("sim", state_every=20), "realtime")
    with pytest.raises(ValueError, match="--drive-state-every 0: must be >= 1"):
        check(BridgeOptions("udp", state_every=0), "realtime")
