"""The torque excitation of an excitation run (core/excitation.py): bounded, a function of the
sample index alone, the joints on different frequencies, and the estimate it makes possible
(bag/estimate.py) on an arm without a model."""
from __future__ import annotations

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


@pytest.mark.slow   # composing the UR5's experiment derives its PID (8 s here)
def test_the_excitation_scenario_gives_every_joint_its_own_share() -> None:
    exp = compose("paper", "pid", plant="ur5", scenarios=["excitation"])
    shares = [(exp.controllers[j]["excitation.index"], exp.controllers[j]["excitation.joints"]) for j in exp.joints]
    assert shares == [(i, 6) for i in range(6)]
    assert all(exp.controllers[j]["excitation.fraction"] == pytest.approx(0.1) for j in exp.joints)
    built = [factory.joint_controller(exp.controllers[j], controller_node(j)).excitation for j in exp.joints]
    assert [b.amplitude for b in built] == pytest.approx([0.1 * exp.effort_limits[j] for j in exp.joints])


@pytest.mark.slow
def test_the_estimate_on_the_double_pendulum_is_the_models(tmp_path) -> None:
    """An excitation run of the double pendulum (12 s, in process): each joint's input gain
    (median and 90 % quantile over the windows) and inertia within 20 % of the model's, and
    so w2' and the PID's kd; its friction that of the arm."""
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
        assert eb.inertia == pytest.approx(em.inertia, rel=0.2), eb.joint
        assert eb.coulomb_friction == pytest.approx(0.02, rel=0.2), eb.joint
        assert bagged.neural[eb.joint]["w2_prime"] == pytest.approx(modelled.neural[eb.joint]["w2_prime"], rel=0.2)
        assert bagged.pid[eb.joint]["pid"]["kd"] == pytest.approx(modelled.pid[eb.joint]["pid"]["kd"], rel=0.2)
