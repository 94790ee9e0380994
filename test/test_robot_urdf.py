"""Any arm from its URDF (sim_plant.robot) and the N-joint plant path (sim_plant.generic):
limits, friction and locked joints against Pinocchio's own numbers, clear refusals, the ITL arm
from its URDF equal to the parameter table's to the bit, and the array path equal to the
2-joint float path on the same model."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from neural_block_control.params import files as cfg
from sim_plant.generic import box_qp_pgs
from sim_plant.model import ArmModel
from sim_plant.params import ArmParams
from sim_plant.plant import ArmPlant, _box_qp
from sim_plant.robot import load_robot, resolve_package_uri

ROOT = Path(__file__).resolve().parents[1]
T = 0.0025
UR5 = "package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"
PANDA = "package://example-robot-data/robots/panda_description/urdf/panda.urdf"
Z1 = "package://example-robot-data/robots/z1_description/urdf/z1.urdf"
PENDULUM = "package://example-robot-data/robots/double_pendulum_description/urdf/"


def overlay(name: str) -> dict:
    return cfg.for_node(cfg.read_parameter_file(ROOT / "config" / "robots" / f"{name}.yaml"), "plant_sim")


@pytest.fixture(scope="module")
def arm() -> ArmParams:
    return ArmParams.from_parameters(overlay("itl_2dof"))


def test_limits_and_friction_are_pinocchios(tmp_path: Path) -> None:
    """Effort, velocity and position limits, damping and friction as Pinocchio parses them."""
    for uri in (UR5, PANDA, Z1):
        full = pin.buildModelFromUrdf(str(resolve_package_uri(uri)))
        locked = [n for n in full.names[1:] if "finger" in n or n == "jointGripper"]
        robot = load_robot({"urdf_path": uri, "locked_joints": locked})
        assert robot.joint_names == tuple(n for n in full.names[1:] if n not in locked)
        for joint in robot.joints:
            jid = full.getJointId(joint.name)
            iv, iq = full.joints[jid].idx_v, full.joints[jid].idx_q
            assert joint.effort_limit == full.effortLimit[iv]
            assert joint.velocity_limit == full.velocityLimit[iv]
            assert (joint.position_lower, joint.position_upper) == (full.lowerPositionLimit[iq],
                                                                    full.upperPositionLimit[iq])
            assert joint.viscous_friction == full.damping[iv]
            assert joint.coulomb_friction == full.friction[iv]
    z1 = load_robot({"urdf_path": Z1, "locked_joints": ["jointGripper"]})
    assert z1.array("viscous_friction").tolist() == [1.0, 2.0, 1.0, 1.0, 1.0, 1.0]  # URDF <dynamics>
    assert z1.array("coulomb_friction").tolist() == [1.0, 2.0, 1.0, 1.0, 1.0, 1.0]


def test_a_urdf_from_a_string_and_the_overlay_wins() -> None:
    text = resolve_package_uri(UR5).read_text()
    robot = load_robot({"robot_description": text, "elbow_joint.coulomb_friction": 3.5,
                        "elbow_joint.effort_limit": 100.0, "wrist_3_joint.encoder_counts": 4096,
                        "gravity": 3.71})
    elbow = robot.joints[robot.joint_names.index("elbow_joint")]
    assert (elbow.coulomb_friction, elbow.effort_limit) == (3.5, 100.0)
    assert robot.joints[-1].encoder_counts == 4096 and robot.source == "robot_description"
    model = robot.build_model()
    assert model.gravity.linear.tolist() == [0.0, 0.0, -3.71]


def test_locked_fingers_are_pinocchios_reduced_model() -> None:
    """The Panda's fingers locked: 7 joints, and M, g equal buildReducedModel's own."""
    robot = load_robot(overlay("panda"))
    assert robot.n == 7 and robot.joint_names[-1] == "panda_joint7"
    full = pin.buildModelFromUrdf(str(resolve_package_uri(PANDA)))
    ids = [full.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    reference = pin.buildReducedModel(full, ids, pin.neutral(full))
    ours = ArmModel.from_robot(robot)
    data = reference.createData()
    q = np.array(robot.home_positions) + 0.1
    np.testing.assert_array_equal(ours.mass_matrix(q), ArmModel(reference, gravity=9.81,
                                                                 joints=robot.joint_names).mass_matrix(q))
    reference.gravity.linear = np.array([0.0, 0.0, -9.81])
    np.testing.assert_array_equal(ours.gravity(q), pin.computeGeneralizedGravity(reference, data, q))


def test_the_mobility_over_the_range_is_m_inverse_at_home_then_at_postures_in_the_range() -> None:
    """What the safety layer's gains are checked against (SafetyConfig.mobility): M^-1 at home
    first, then at drawn postures (the same ones each time); the UR5's ranges of 4 pi are taken
    as the turn about home, M being 2 pi periodic."""
    ur5 = load_robot(overlay("ur5"))
    model = ArmModel.from_robot(ur5)
    lower, upper, home = ur5.array("position_lower"), ur5.array("position_upper"), ur5.home_positions
    mobility = model.mobility_over(lower, upper, home, count=16)
    assert mobility.shape == (17, 6, 6)
    np.testing.assert_allclose(mobility[0], np.linalg.inv(model.mass_matrix(home)), rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(mobility, mobility.transpose(0, 2, 1))
    np.testing.assert_array_equal(mobility, model.mobility_over(lower, upper, home, count=16))
    rng = np.random.default_rng(0)   # the draws, as mobility_over makes them
    turn = np.maximum(lower, np.array(home) - math.pi), np.minimum(upper, np.array(home) + math.pi)
    q = [rng.uniform(*turn) for _ in range(16)]
    np.testing.assert_allclose(mobility[5], np.linalg.inv(model.mass_matrix(q[4])), rtol=1e-9, atol=1e-9)
    assert all(np.all(np.abs(p - home) <= math.pi) for p in q) and upper[0] - lower[0] > 2 * math.pi



@pytest.mark.parametrize("params, message", [
    ({"urdf_path": PENDULUM + "double_pendulum.urdf"}, "joint1.effort_limit"),
    ({"urdf_path": PENDULUM + "double_pendulum_continuous.urdf", "joint1.effort_limit": 1.0},
     "joint 'joint1' .*continuous.*locked_joints"),
    ({"urdf_path": UR5, "elbow_joint.mas": 1.0}, "elbow_joint.mas"),
    ({"urdf_path": UR5, "locked_joints": ["elbow"]}, "locked_joints: 'elbow'"),
    ({"urdf_path": UR5, "locked_joints": ["elbow_joint"], "elbow_joint.coulomb_friction": 1.0}, "is locked"),
    ({"urdf_path": UR5, "wrist_1_joint.encoder_counts": 1.5}, "wrist_1_joint.encoder_counts"),
    ({"urdf_path": UR5, "home_positions": [0.0] * 5}, "home_positions"),
    ({"urdf_path": UR5, "payload_frame": "hand"}, "payload_frame"),
    ({"urdf_path": "package://example-robot-data/robots/nothing.urdf"}, "share/example-robot-data"),
    ({}, "urdf_path"),
])
def test_refusals_name_the_key(params: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        load_robot(params)


def test_itl_arm_from_its_urdf_is_the_tables_plant_to_the_bit(arm: ArmParams) -> None:
    """config/robots/itl_2dof_urdf.yaml: the committed URDF through the generic loader gives
    the 2-joint fast path the same model, limits and friction: identical trajectories."""
    robot = load_robot(overlay("itl_2dof_urdf"), base_dir=ROOT)
    assert robot.joint_names == arm.joints
    for quantize in (False, True):
        a = ArmPlant(arm, sample_time=T, quantize=quantize)
        b = ArmPlant(robot, sample_time=T, quantize=quantize)
        for k in range(400):
            tau = [60.0 * math.sin(0.01 * k), 6.0 * math.cos(0.013 * k)]
            assert a.step(tau).tolist() == b.step(tau).tolist()
            assert a.measured() == b.measured()


@pytest.mark.parametrize("coulomb_model, integrator", [("tanh", "semi_implicit"), ("karnopp", "semi_implicit"),
                                                       ("tanh", "rk4")])
def test_array_path_equals_the_float_path(arm: ArmParams, coulomb_model: str, integrator: str) -> None:
    """The N-joint path on the 2-DOF arm: the same scheme as the float path, to rounding
    (stick-slip episodes included: the torques pass through the friction band)."""
    kw = dict(sample_time=T, coulomb_model=coulomb_model, integrator=integrator)
    fast, generic = ArmPlant(arm, **kw), ArmPlant(arm, fast_path=False, **kw)
    assert fast._fast and not generic._fast
    worst = speed = 0.0
    for k in range(400):  # 1 s: a whole period of both torques
        tau = [9.0 * math.sin(0.02 * k), 2.2 * math.sin(0.031 * k)]  # below and above fc
        if k % 5 == 2:
            segments = [(0.0, tau), (0.9e-3, [0.3 * x for x in tau])]  # off the sub-step grid
            np.testing.assert_allclose(fast.step_piecewise(segments), generic.step_piecewise(segments),
                                       rtol=0, atol=1e-12)
        else:
            np.testing.assert_array_equal(fast.step(tau), generic.step(tau))
        worst = max(worst, float(np.max(np.abs(fast.q - generic.q))), float(np.max(np.abs(fast.dq - generic.dq))))
        speed = max(speed, float(np.max(np.abs(fast.dq))))
    assert worst < 1e-11
    assert speed > 0.1  # it moved


def test_pgs_box_qp_is_the_exact_two_joint_solution() -> None:
    rng = np.random.default_rng(3)
    for _ in range(300):
        L = rng.normal(size=(2, 2))
        W = L @ L.T + 0.05 * np.eye(2)
        b, c = rng.normal(size=2) * 3, rng.uniform(0.1, 2.0, 2)
        exact = _box_qp(W[0, 0], W[0, 1], W[1, 1], b[0], b[1], c[0], c[1], True, True)
        np.testing.assert_allclose(box_qp_pgs(W, b, c), exact, rtol=0, atol=1e-10)


def test_n_joint_karnopp_holds_below_coulomb_and_slips_above() -> None:
    """UR5 with every wrist locked (3 joints): with gravity compensated and a torque below
    fc on top the arm stays exactly at rest; 1.5 fc makes it move."""
    params = {"urdf_path": UR5, "locked_joints": ["wrist_1_joint", "wrist_2_joint", "wrist_3_joint"],
              **{f"{j}.coulomb_friction": 4.5 for j in ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint")}}
    robot = load_robot(params)
    q0 = np.array([0.2, -1.2, 1.0])
    hold = ArmModel.from_robot(robot).gravity(q0)
    for factor, moves in ((0.6, False), (1.5, True)):
        plant = ArmPlant(robot, sample_time=T, coulomb_model="karnopp")
        plant.reset(q0, np.zeros(3))
        for _ in range(100):
            plant.step(hold + factor * 4.5 * np.array([1.0, -1.0, 1.0]))
        if moves:
            assert np.all(np.abs(plant.dq) > 0.05)
        else:
            np.testing.assert_array_equal(plant.q, q0)
            np.testing.assert_array_equal(plant.dq, np.zeros(3))


def test_n_joint_piecewise_one_segment_is_step_and_switch_time_is_exact() -> None:
    robot = load_robot(overlay("ur5"))
    a, b = ArmPlant(robot, sample_time=T), ArmPlant(robot, sample_time=T)
    q0 = np.array(robot.home_positions)
    a.reset(q0)
    b.reset(q0)
    hold = ArmModel.from_robot(robot).gravity(q0)
    for _ in range(20):
        np.testing.assert_array_equal(a.step(hold), b.step_piecewise([(0.0, hold)]))
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.dq, b.dq)
    # friction off, from rest: the velocity gained is M^-1 dtau (T - t_s), off the grid too
    plant = ArmPlant(robot, sample_time=T, friction_scale=0.0)
    for switch in (0.7e-3, 2.4e-3):
        plant.reset(q0)
        dtau = np.array([10.0, 10.0, 10.0, 2.0, 2.0, 2.0])
        mean = plant.step_piecewise([(0.0, hold), (switch, hold + dtau)])
        expected = np.linalg.solve(ArmModel.from_robot(robot).mass_matrix(q0), dtau) * (T - switch)
        np.testing.assert_allclose(plant.dq, expected, rtol=5e-3, atol=1e-5)
        np.testing.assert_allclose(mean, hold + dtau * (T - switch) / T, rtol=1e-12)


def test_payload_at_the_tool_adds_its_weight() -> None:
    """A 2 kg point mass at tool0: g(q) grows by J(q)' m g of that frame."""
    robot = load_robot(overlay("ur5"))
    q = np.array(robot.home_positions) + 0.2
    bare, loaded = ArmModel.from_robot(robot), ArmModel.from_robot(robot, payload_mass=2.0)
    model, data = bare.model, bare.model.createData()
    frame = model.getFrameId("tool0")
    J = pin.computeFrameJacobian(model, data, q, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    expected = J[:3].T @ np.array([0.0, 0.0, 2.0 * 9.81])
    np.testing.assert_allclose(loaded.gravity(q) - bare.gravity(q), expected, rtol=1e-9, atol=1e-9)


def test_wrongly_sized_state_and_torque_name_the_joints() -> None:
    plant = ArmPlant(load_robot(overlay("ur5")), sample_time=T)
    with pytest.raises(ValueError, match="6 finite numbers.*shoulder_pan_joint"):
        plant.reset([0.0, 0.0])
    with pytest.raises(ValueError, match="6 values"):
        plant.step([0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        plant.step([0.0] * 5 + [math.nan])
    with pytest.raises(ValueError, match="closed_form"):
        ArmPlant(load_robot(overlay("ur5")), sample_time=T, dynamics="closed_form")
    np.testing.assert_array_equal(plant.step([1e6] * 6), [150.0] * 3 + [28.0] * 3)


def test_a_realtime_plants_switch_times_do_not_grow_its_memory() -> None:
    """In realtime each command acts from its arrival, so the partial sub-steps of every
    sample have lengths of their own: 500 samples with a switch at a fresh time each keep
    the N-joint plant's memory flat (what it keeps per sub-step length is bounded)."""
    import tracemalloc

    robot = load_robot({"urdf_path": UR5, "locked_joints": ["wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]})
    plant = ArmPlant(robot, sample_time=T)
    hold = ArmModel.from_robot(robot).gravity(plant.q).tolist()
    rng = np.random.default_rng(5)

    def run(samples: int) -> None:
        for _ in range(samples):
            plant.step_piecewise([(0.0, hold), (float(rng.uniform(0.05, 0.95)) * T, hold)])

    run(100)  # every lazily made array exists
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    run(500)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 50_000, f"{grown} bytes kept by 500 samples"
