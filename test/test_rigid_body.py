"""Identifying an arm's inertial parameters and friction from an excitation run, given its
kinematics (bag/rigid_body.py, `nbc tune --from-bag BAG --kinematics ARM`): the URDF's inertias
are not read, the identified M(q) is the arm's, a run that cannot identify it is refused, and
on the UR5 the gains tuned from a bag are the model's."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from neural_block_control.app.simulate import run_in_process
from neural_block_control.app.tune import from_identified, from_model
from neural_block_control.bag.rigid_body import identify_samples, kinematic_model, structural_rank
from neural_block_control.params import factory, tuning
from neural_block_control.params.experiment import compose
from sim_plant.model import ArmModel


def _run(plant: str | None, duration: float, scenarios: list[str] | None = None):
    """An excitation run in process (the PID, a chirp on the references, a multisine on the
    torques), and the arm's model."""
    exp = compose("paper", "pid", plant=plant, scenarios=["excitation", *(scenarios or [])],
                  overrides=[f"plant_sim.duration={duration!r}"])
    log, metrics = run_in_process(exp)
    assert all(m["saturated_fraction"] <= 0.01 for m in metrics["joints"].values())
    return exp, log, ArmModel.from_robot(factory.robot(exp.plant))


@pytest.fixture(scope="module")
def itl_run():
    return _run(None, 4.0)


def _relative_error(found, model: ArmModel, postures: np.ndarray) -> float:
    """The largest error of the identified M over the postures, relative to each M's norm."""
    return max(float(np.max(np.abs(found.mass_matrix(q) - model.mass_matrix(q))) / np.linalg.norm(model.mass_matrix(q)))
               for q in postures)


@pytest.mark.slow   # the in-process runner end to end: an experiment composed, run and measured
def test_the_urdf_inertias_are_not_read(itl_run) -> None:
    """The same samples with the arm's model and with one whose every inertia is scrambled
    (its kinematics unchanged): the same estimate, to the bit."""
    exp, log, model = itl_run
    scrambled = pin.Model(model.model)
    for i in range(1, len(scrambled.inertias)):
        scrambled.inertias[i] = pin.Inertia.Random()
    assert not np.allclose(pin.crba(scrambled, scrambled.createData(), np.zeros(2)),
                           model.mass_matrix(np.zeros(2)))
    a = identify_samples(model.model, exp.joints, exp.sample_time, log.k, log.position, log.velocity, log.effort)
    b = identify_samples(scrambled, exp.joints, exp.sample_time, log.k, log.position, log.velocity, log.effort)
    assert np.array_equal(a.parameters, b.parameters) and np.array_equal(a.viscous, b.viscous)
    assert all(float(np.max(np.abs(I.toDynamicParameters()))) == 0.0 for I in kinematic_model(scrambled).inertias)


def test_the_identified_arm_is_the_itl_arm(itl_run) -> None:
    """4 s of excitation: M(q) within 0.5 % at every posture of the references, also those
    the run did not visit; the friction within 2 %; every identifiable combination identified."""
    exp, log, model = itl_run
    found = identify_samples(model.model, exp.joints, exp.sample_time, log.k, log.position, log.velocity, log.effort)
    assert found.rank == found.structural_rank == structural_rank(kinematic_model(model.model))
    refs = [factory.reference(exp.references[j]) for j in exp.joints]
    assert _relative_error(found, model, tuning.workspace(refs, 20.0)) < 0.005
    robot = factory.robot(exp.plant)
    for i, joint in enumerate(robot.joints):
        assert found.viscous[i] == pytest.approx(joint.viscous_friction, rel=0.02), joint.name
        assert found.coulomb[i] == pytest.approx(joint.coulomb_friction, rel=0.02), joint.name
    assert np.all(found.fit_rms < 0.01 * found.torque_rms)


@pytest.mark.slow   # the in-process runner end to end: an experiment composed, run and measured
def test_the_identified_arm_with_quantized_encoders_and_no_tachometer() -> None:
    """The `quantized` scenario (the encoders' counts, no velocity measured): the central
    differences of the positions serve, and M stays within 2 %, the Coulomb friction within 5 %
    (with the backward difference the velocity lags half a sample, and on the UR5 the viscous
    friction came out negative)."""
    exp, log, model = _run(None, 4.0, ["quantized"])
    assert not np.isfinite(log.velocity).any()
    found = identify_samples(model.model, exp.joints, exp.sample_time, log.k, log.position, log.velocity, log.effort)
    refs = [factory.reference(exp.references[j]) for j in exp.joints]
    assert _relative_error(found, model, tuning.workspace(refs, 20.0)) < 0.02
    for i, joint in enumerate(factory.robot(exp.plant).joints):
        assert found.coulomb[i] == pytest.approx(joint.coulomb_friction, rel=0.05), joint.name
        assert found.viscous[i] > 0.0


def test_a_run_too_short_to_identify_the_arm_is_refused_with_the_count(itl_run) -> None:
    exp, log, model = itl_run
    rows = np.flatnonzero(log.k * exp.sample_time >= 2.0)[:4]   # four samples: 8 equations, 11 unknowns
    with pytest.raises(ValueError, match=r"identifies \d+ of the arm's \d+ base parameters"):
        identify_samples(model.model, exp.joints, exp.sample_time, log.k[rows], log.position[rows],
                         log.velocity[rows], log.effort[rows])
    with pytest.raises(ValueError, match="kinematics' joints"):
        identify_samples(model.model, ["a", "b"], exp.sample_time, log.k, log.position, log.velocity, log.effort)


@pytest.mark.slow   # composing the UR5's experiment derives its PID; a 12 s run of 6 joints
def test_the_gains_tuned_from_a_ur5_bag_with_its_kinematics_are_the_models() -> None:
    """12 s of excitation on the UR5: M within 1 % at the references' postures, and every gain
    (w2', kp, kd, ki) within 20 % of `nbc tune --plant ur5`'s (the windowed estimate without
    the kinematics: kp up to +49 %, ki -62 %)."""
    exp, log, model = _run("ur5", 12.0)
    found = identify_samples(model.model, exp.joints, exp.sample_time, log.k, log.position, log.velocity, log.effort)
    nominal = compose("paper", "neural", plant="ur5")
    refs = [factory.reference(nominal.references[j]) for j in nominal.joints]
    assert _relative_error(found, model, tuning.workspace(refs, 20.0)) < 0.01
    bagged = from_identified(found, [exp.effort_limits[j] for j in exp.joints], "ur5", nominal, "test")
    modelled = from_model(nominal)
    for joint in exp.joints:
        assert bagged.neural[joint]["w2_prime"] == pytest.approx(modelled.neural[joint]["w2_prime"], rel=0.2)
        for key in ("kp", "kd", "ki"):
            assert bagged.pid[joint]["pid"][key] == pytest.approx(modelled.pid[joint]["pid"][key], rel=0.2), (joint, key)
