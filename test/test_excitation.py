"""The torque excitation of an excitation run (core/excitation.py): bounded, a function of the
sample index alone, the joints on different frequencies, and the estimate it makes possible
(bag/estimate.py) on an arm without a model."""
from __future__ import annotations

import math

import numpy as np
import pytest

from neural_block_control.core.excitation import (
    ExcitationSettings,
    TorqueExcitation,
    multisine_period,
    prbs_period,
)
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose, controller_node

T = 0.0025


@pytest.mark.parametrize("signal", ["multisine", "prbs"])
@pytest.mark.parametrize("index", [0, 1, 5])
def test_the_excitation_stays_within_its_fraction_of_tau_max_and_reaches_it(signal: str, index: int) -> None:
    settings = ExcitationSettings(fraction=0.2, signal=signal, index=index, joints=6, period=2.0, fade_time=0.5)
    e = TorqueExcitation(settings, tau_max=150.0, sample_time=T)
    values = np.array([e(k) for k in range(3 * int(2.0 / T))])
    assert np.max(np.abs(values)) <= 0.2 * 150.0 + 1e-9
    assert np.max(np.abs(values[int(0.5 / T):])) == pytest.approx(30.0, rel=1e-6)   # the peak, after the fade
    assert abs(values[0]) <= 30.0 / int(0.5 / T) + 1e-9                              # no step at the start
    # periodic: the same torque a period later
    n = int(2.0 / T)
    assert np.allclose(values[n + 400:2 * n], values[2 * n + 400:3 * n])


def test_the_joints_share_no_frequency_and_their_excitations_are_uncorrelated() -> None:
    tables = [multisine_period(ExcitationSettings(fraction=0.1, index=i, joints=3), T) for i in range(3)]
    spectra = [np.abs(np.fft.rfft(t)) > 1e-6 * np.abs(np.fft.rfft(t)).max() for t in tables]
    for i in range(3):
        for j in range(i + 1, 3):
            assert not np.any(spectra[i] & spectra[j])
            assert abs(np.dot(tables[i], tables[j])) < 1e-9 * len(tables[i])
    a, b = (prbs_period(ExcitationSettings(fraction=0.1, signal="prbs", index=i, joints=2), T) for i in range(2))
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.1


def _pid(fraction: float, kp: float = 400.0):
    """The elbow's PID, proportional only (its output a plain function of the sample)."""
    exp = compose("paper", "pid")
    values = dict(exp.controllers["elbow"], **{"excitation.fraction": fraction, "pid.kp": kp,
                                                "pid.kd": 0.0, "pid.ki": 0.0})
    c = factory.joint_controller(values, controller_node("elbow"))
    c.reset(0.0, 0.0)
    return c


def test_the_excitation_is_added_to_the_command_whatever_the_state() -> None:
    """The command's excess over the law's output is e(k) for any state: it is no feedback."""
    rng = np.random.default_rng(3)
    excited, plain = _pid(0.1), _pid(0.0)
    e = excited.excitation
    for k in range(400, 800):
        q, dq = rng.uniform(-0.004, 0.004), rng.uniform(-1.0, 1.0)   # plausible for the guards
        preview = [0.0, 0.0, 0.0]
        a = excited.step(q, dq, preview, k=k)
        b = plain.step(q, dq, preview, k=k)
        assert not a.refused and a.effort - b.effort == pytest.approx(e(k), abs=1e-9)
        names = excited.signal_names
        assert a.signal_dict(names)["effort_law"] == pytest.approx(b.effort)   # the law's own output
        assert a.signal_dict(names)["effort"] == a.effort                      # what is sent


def test_the_total_command_never_exceeds_tau_max() -> None:
    c = _pid(0.5, kp=1e6)   # a law saturated at +-tau_max, half of it added on top
    efforts = [c.step(0.01, 0.0, [0.0, 0.0, 0.0], k=k) for k in range(2000)]
    assert not any(x.refused for x in efforts)
    assert max(abs(x.effort) for x in efforts) <= c.tau_max
    assert any(x.saturated for x in efforts)


def test_the_schema_bounds_the_excitation() -> None:
    exp = compose("paper", "pid")
    good = exp.controllers["elbow"]
    for key, value in (("excitation.fraction", 0.6), ("excitation.band", [50.0, 10.0]),
                       ("excitation.band", [1.0, 2000.0]), ("excitation.index", 3)):
        with pytest.raises(ValueError, match=key.replace(".", r"\.")):
            compose("paper", "pid", overrides=["elbow_controller.excitation.fraction=0.1",
                                               f"elbow_controller.{key}={value}"])
    assert good["excitation.fraction"] == 0.0   # off unless an excitation run asks for it


def test_the_excitation_scenario_on_the_paper_arm_gives_each_joint_its_share() -> None:
    exp = compose("paper", "pid", scenarios=["excitation"])
    assert [(exp.controllers[j]["excitation.index"], exp.controllers[j]["excitation.joints"])
            for j in exp.joints] == [(0, 2), (1, 2)]
    built = [factory.joint_controller(exp.controllers[j], controller_node(j)).excitation for j in exp.joints]
    assert [b.amplitude for b in built] == pytest.approx([0.1 * exp.effort_limits[j] for j in exp.joints])


def test_a_smaller_chirp_given_with_set_is_the_one_that_runs() -> None:
    """docs/robots.md's advice for a first recording on a real arm, `--set
    <joint>_reference.amplitude=...`: the scenario's designed chirp does not overwrite it
    (it did: the full chirp ran whatever was set), and what is not set stays as designed."""
    designed = compose("paper", "pid", scenarios=["excitation"])
    smaller = compose("paper", "pid", scenarios=["excitation"],
                      overrides=["elbow_reference.amplitude=0.002", "elbow_reference.omega0=30.0"])
    assert (smaller.references["elbow"]["amplitude"], smaller.references["elbow"]["omega0"]) == (0.002, 30.0)
    assert designed.references["elbow"]["amplitude"] > 0.01 and designed.references["elbow"]["omega0"] == 60.0
    assert smaller.references["shoulder"] == designed.references["shoulder"]
    assert smaller.references["elbow"]["type"] == "paper_chirp"


def test_set_on_a_generated_reference_goes_on_top_of_it() -> None:
    """A URDF arm's references are generated (paper-like, scaled to each joint); a --set of one
    of their parameters changes that parameter only (it used to leave a reference of that one
    value, refused for its empty joint name). (The neural controller: composing the PID derives
    its gains along the reference, 0.5 s each, and the references do not depend on the law.)"""
    generated = compose("paper", "neural", plant="double_pendulum")
    changed = compose("paper", "neural", plant="double_pendulum", overrides=["joint2_reference.omega=2.0"])
    assert changed.references["joint2"]["omega"] == 2.0 != generated.references["joint2"]["omega"]
    assert {k: v for k, v in changed.references["joint2"].items() if k != "omega"} == \
        {k: v for k, v in generated.references["joint2"].items() if k != "omega"}
    assert changed.references["joint1"] == generated.references["joint1"]


@pytest.mark.slow   # composing the UR5's experiment derives its PID (8 s here)
def test_the_excitation_scenario_gives_every_joint_its_own_share() -> None:
    exp = compose("paper", "pid", plant="ur5", scenarios=["excitation"])
    shares = [(exp.controllers[j]["excitation.index"], exp.controllers[j]["excitation.joints"]) for j in exp.joints]
    assert shares == [(i, 6) for i in range(6)]
    assert all(exp.controllers[j]["excitation.fraction"] == pytest.approx(0.1) for j in exp.joints)
    built = [factory.joint_controller(exp.controllers[j], controller_node(j)).excitation for j in exp.joints]
    assert [b.amplitude for b in built] == pytest.approx([0.1 * exp.effort_limits[j] for j in exp.joints])


def test_the_estimate_of_a_coupled_arm_with_friction_is_its_inverse_mass_matrix() -> None:
    """A strongly coupled arm of constant M (the double pendulum's at its home, m12^2 / (m11 m22)
    = 0.83) with viscous and Coulomb friction under a PD and the excitation: T M^-1 within 1 %
    and each joint's Coulomb friction within 3 %. Each joint's friction accelerates the other
    through (M^-1)_12: with only the joint's own sign in its equation, M_22 came out 2.4 % high
    and the Coulomb friction 10 % low (what the PD's torque against friction shares with the
    residual)."""
    from neural_block_control.bag.estimate import estimate_samples

    steps, substeps = 8000, 10
    M = np.array([[0.0145, 0.0074], [0.0074, 0.00456]])
    Minv = np.linalg.inv(M)
    viscous, coulomb = [0.05, 0.05], [0.02, 0.02]
    excitation = [TorqueExcitation(ExcitationSettings(fraction=0.1, index=i, joints=2), 4.1, T) for i in range(2)]
    kp, kd = np.array([2.0, 0.7]), np.array([0.08, 0.025])
    q, v, h = np.zeros(2), np.zeros(2), T / substeps
    rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for k in range(steps):
        t = k * T
        r = np.array([0.6 * np.sin(2.0 * t), 0.5 * np.sin(3.1 * t + 1.0)])
        dr = np.array([1.2 * np.cos(2.0 * t), 1.55 * np.cos(3.1 * t + 1.0)])
        u = kp * (r - q) + kd * (dr - v) + np.array([e(k) for e in excitation])
        rows.append((q.copy(), v.copy(), u))
        # the torque held over the sample, as a plant applies it: v += h M^-1 (u - fv v - fc
        # tanh(v / 0.01)), q += h v, on floats (the 2 x 2 arithmetic, 80,000 sub-steps)
        (a11, a12), (a21, a22) = Minv.tolist()
        q1, q2, v1, v2 = (*q.tolist(), *v.tolist())
        u1, u2 = u.tolist()
        for _ in range(substeps):
            f1 = u1 - viscous[0] * v1 - coulomb[0] * math.tanh(v1 / 0.01)
            f2 = u2 - viscous[1] * v2 - coulomb[1] * math.tanh(v2 / 0.01)
            v1, v2 = v1 + h * (a11 * f1 + a12 * f2), v2 + h * (a21 * f1 + a22 * f2)
            q1, q2 = q1 + h * v1, q2 + h * v2
        q, v = np.array([q1, q2]), np.array([v1, v2])
    Q, V, U = (np.array([row[i] for row in rows]) for i in range(3))
    found = estimate_samples(["a", "b"], T, np.arange(steps), Q, V, U)
    estimated = np.median([T * np.linalg.inv(B) for B in found.gains], axis=0)
    assert estimated == pytest.approx(M, rel=0.01)
    assert found.coulomb == pytest.approx(coulomb, rel=0.03)
    assert found.viscous == pytest.approx(viscous, rel=0.1)


@pytest.mark.slow
def test_the_estimate_on_the_double_pendulum_is_the_models(tmp_path) -> None:
    """An excitation run of the double pendulum (12 s, in process): each joint's input gain
    (median and 90 % quantile) within 20 % of the model's, and so w2'; its inertia within 3 %
    (7-11 % low before every joint's Coulomb sign and the velocity products were in the fit);
    the PID's kp, kd and ki within 20 % (kp +31 %, ki +55 % on joint 1 from the windows' own
    postures: the coupled margin needs the brief postures where the coupling peaks, which the
    posture model gives); its friction that of the arm."""
    from neural_block_control.app.simulate import run_in_process
    from neural_block_control.app.tune import from_estimate, from_model
    from neural_block_control.bag.estimate import estimate_samples

    exp = compose("paper", "pid", plant="double_pendulum", scenarios=["excitation"],
                  overrides=["plant_sim.duration=12.0"])
    log, metrics = run_in_process(exp)
    assert all(m["saturated_fraction"] <= 0.01 for m in metrics["joints"].values())
    found = estimate_samples(exp.joints, exp.sample_time, log.k, log.position, log.velocity, log.effort)
    limits = [exp.effort_limits[j] for j in exp.joints]
    bagged = from_estimate(found, limits, "double_pendulum", "test")
    modelled = from_model(compose("paper", "neural", plant="double_pendulum"))
    for eb, em in zip(found.estimates(limits), modelled.estimates):
        assert eb.input_gain[1] == pytest.approx(em.input_gain[1], rel=0.2), eb.joint
        assert eb.inertia == pytest.approx(em.inertia, rel=0.03), eb.joint
        assert eb.coulomb_friction == pytest.approx(0.02, rel=0.05), eb.joint
        assert eb.viscous_friction == pytest.approx(0.05, rel=0.2), eb.joint
        assert bagged.neural[eb.joint]["w2_prime"] == pytest.approx(modelled.neural[eb.joint]["w2_prime"], rel=0.2)
        for key in ("kp", "kd", "ki"):
            assert bagged.pid[eb.joint]["pid"][key] == pytest.approx(modelled.pid[eb.joint]["pid"][key], rel=0.2), key
    assert found.posture_model() is not None


@pytest.mark.slow   # composing the UR5's experiment derives its PID; a 12 s run of 6 joints
def test_the_estimate_on_the_ur5_is_the_models() -> None:
    """An excitation run of the UR5 (12 s, in process): each joint's median input gain within
    5 % and inertia within 10 % of the model's (the shoulder lift's was 24 % high while the
    Coriolis torques and the other joints' friction were left to the linear terms), its
    Coulomb friction within 10 % of the arm's."""
    from neural_block_control.app.simulate import run_in_process
    from neural_block_control.app.tune import from_model
    from neural_block_control.bag.estimate import estimate_samples

    exp = compose("paper", "pid", plant="ur5", scenarios=["excitation"], overrides=["plant_sim.duration=12.0"])
    log, metrics = run_in_process(exp)
    assert all(m["saturated_fraction"] <= 0.01 for m in metrics["joints"].values())
    found = estimate_samples(exp.joints, exp.sample_time, log.k, log.position, log.velocity, log.effort)
    modelled = from_model(compose("paper", "neural", plant="ur5"))
    robot = factory.robot(exp.plant)
    for eb, em, joint in zip(found.estimates([exp.effort_limits[j] for j in exp.joints]), modelled.estimates,
                             robot.joints):
        assert eb.input_gain[1] == pytest.approx(em.input_gain[1], rel=0.05), eb.joint
        assert eb.inertia == pytest.approx(em.inertia, rel=0.1), eb.joint
        assert eb.coulomb_friction == pytest.approx(joint.coulomb_friction, rel=0.1), eb.joint


def test_the_posture_model_takes_the_windows_smear_out_and_stands_down_where_it_predicts_nothing() -> None:
    """Windows whose B is the mean of a B(q) in the basis over their postures (+-0.4 rad): the
    posture model gives B(q) itself at the run's postures, where B at each window's mean posture
    is off by more than 0.02. Windows whose B scatters independently of the posture: no
    posture model."""
    from neural_block_control.bag.estimate import BagEstimate, posture_features

    rng = np.random.default_rng(3)
    theta = np.array([[2.0, -0.9, 1.0], [0.0, 0.6, -0.3], [0.0, 0.1, 0.2]])   # on 1, cos q2, sin q2

    def B_of(features: np.ndarray) -> np.ndarray:
        (a, b, c) = features @ theta
        return np.array([[a, b], [b, c]])

    centres = rng.uniform(-1.0, 1.0, size=(60, 2))
    windows = [c + 0.4 * np.sin(np.linspace(0.0, 6.0, 200))[:, None] * np.array([1.0, -1.0]) for c in centres]
    features = np.array([posture_features(w).mean(axis=0) for w in windows])
    gains = np.array([B_of(f) for f in features])
    postures = np.concatenate(windows)[::37]
    found = BagEstimate(joints=["a", "b"], sample_time=T, gains=gains, viscous=np.zeros(2), coulomb=np.zeros(2),
                        windows=len(gains), fit_rms=np.zeros(2), features=features, postures=postures)
    posed = found.posture_model()
    assert posed is not None and len(posed) == len(postures)
    truth = np.array([B_of(posture_features(q[None])[0]) for q in postures])
    assert posed == pytest.approx(truth, rel=1e-6, abs=1e-9)
    # what the windows alone give: B at a window's mean posture is not its mean over the window
    smear = max(np.max(np.abs(B_of(f) - B_of(posture_features(w.mean(axis=0)[None])[0])))
                for f, w in zip(features, windows))
    assert smear > 0.02
    scattered = BagEstimate(joints=["a", "b"], sample_time=T, gains=gains[rng.permutation(len(gains))],
                            viscous=np.zeros(2), coulomb=np.zeros(2), windows=len(gains), fit_rms=np.zeros(2),
                            features=features, postures=postures)
    assert scattered.posture_model() is None
