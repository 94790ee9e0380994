"""Tests of sim_plant: parameters, closed form vs Pinocchio, URDF artifact, the sampled plant."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from neural_block_control.app.cli import main as nbc_main
from neural_block_control.params import files as cfg
from sim_plant import closed_form as cf
from sim_plant.actuator import DelayLine
from sim_plant.model import ArmModel
from sim_plant.params import ArmParams, LinkParams
from sim_plant.plant import ArmPlant, _box_qp
from sim_plant.urdf import make_urdf

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "config" / "robots" / "itl_2dof.yaml"
T = 0.0025  # the paper's sample time (section V.C)




@pytest.fixture(scope="module")
def table() -> dict[str, Any]:
    return cfg.for_node(cfg.read_parameter_file(TABLE), "plant_sim")


@pytest.fixture(scope="module")
def arm(table: dict[str, Any]) -> ArmParams:
    return ArmParams.from_parameters(table)


@pytest.fixture(scope="module")
def model(arm: ArmParams) -> ArmModel:
    return ArmModel.from_params(arm)


def random_states(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-math.pi, math.pi, 2), rng.uniform(-4.0, 4.0, 2)) for _ in range(n)]


def reference(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's desired trajectories (section V.C, docs/method.md "References") and their derivatives."""
    out = []
    for b, c, d, w in ((math.pi / 4, math.pi / 18, -2.0, 5.0), (math.pi / 3, 25 * math.pi / 36, -1.8, 1.0)):
        e = math.exp(d * t**3)
        s, ds, dds = 1.0 - e, -3.0 * d * t * t * e, -(6.0 * d * t + 9.0 * d * d * t**4) * e
        sn, cs = math.sin(w * t), math.cos(w * t)
        out.append((
            b * s + c * s * sn,
            b * ds + c * (ds * sn + s * w * cs),
            b * dds + c * (dds * sn + 2.0 * ds * w * cs - s * w * w * sn),
        ))
    x, dx, ddx = (np.array(v) for v in zip(*out))
    return x, dx, ddx


def velocities(plant: ArmPlant, tau: Any, steps: int) -> np.ndarray:
    """Hold tau for `steps` samples; the velocity after each."""
    out = np.zeros((steps, 2))
    for k in range(steps):
        plant.step(tau)
        out[k] = plant.dq
    return out


def track(plant: ArmPlant, steps: int) -> np.ndarray:
    """Closed-loop computed-torque tracking of the paper's reference; positions per sample."""
    th = plant.theta
    positions = np.zeros((steps + 1, 2))
    for k in range(steps):
        qd, dqd, ddqd = reference(k * plant.sample_time)
        q, dq = plant.q, plant.dq
        positions[k] = q
        u = ddqd + 30.0 * (dqd - dq) + 225.0 * (qd - q)
        tau = (cf.mass_matrix(th, q) @ u + cf.coriolis_matrix(th, q, dq) @ dq
               + cf.gravity_vector(th, q) + plant.friction_torque(dq))
        plant.step(tau)
    positions[steps] = plant.q
    return positions


# ------------------------------------------------------------------------------ parameters
def test_theta_matches_the_published_values(arm: ArmParams) -> None:
    # docs/method.md, "The plant": th1..th5 of the published table, to 4 significant digits
    assert arm.theta() == pytest.approx((2.3516, 0.0838, 0.1019, 38.466, 1.827), rel=5e-4)
    assert arm.joints == ("shoulder", "elbow")
    assert arm.links[1].encoder_counts == 655360 and arm.urdf_file == "itl_2dof.urdf"


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("elbow.mass", -1.0),
        ("shoulder.length", 0.0),
        ("elbow.inertia", float("nan")),
        ("shoulder.viscous_friction", -0.1),
        ("elbow.coulomb_friction", "1.7"),
        ("shoulder.effort_limit", 0),
        ("elbow.encoder_counts", 1.5),
        ("shoulder.encoder_counts", True),
        ("elbow.com", 0.5),  # > elbow.length
        ("gravity", -9.81),
        ("elbow.mas", 3.0),  # typo under a joint prefix
    ],
)
def test_parameter_errors_name_the_key(table: dict[str, Any], key: str, value: Any) -> None:
    bad = {**table, key: value}
    with pytest.raises(ValueError, match=key.replace(".", r"\.")) as info:
        ArmParams.from_parameters(bad)
    assert repr(value) in str(info.value) and "must" in str(info.value)


def test_parameter_errors_missing_and_joints(table: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match="gravity"):
        ArmParams.from_parameters({k: v for k, v in table.items() if k != "gravity"})
    with pytest.raises(ValueError, match=r"elbow\.inertia"):
        ArmParams.from_parameters({k: v for k, v in table.items() if k != "elbow.inertia"})
    with pytest.raises(ValueError, match="joints"):
        ArmParams.from_parameters({**table, "joints": ["shoulder", "elbow", "wrist"]})
    with pytest.raises(ValueError, match=r"LinkParams\.mass"):
        LinkParams(0.0, 1.0, 0.5, 1.0, 0.0, 0.0, 1.0, 100)


def test_payload_shifts_link2_and_theta(arm: ArmParams) -> None:
    mp = 2.0
    loaded = arm.with_payload(mp)
    m2, l2, lc2, i2 = 3.880, 0.45, 0.048, 0.093
    lc2_new = (m2 * lc2 + mp * l2) / (m2 + mp)
    assert loaded.links[1].mass == pytest.approx(5.88)
    assert loaded.links[1].com == pytest.approx(lc2_new)
    assert loaded.links[1].inertia == pytest.approx(
        i2 + m2 * (lc2 - lc2_new) ** 2 + mp * (l2 - lc2_new) ** 2)
    assert loaded.links[0] == arm.links[0] and arm.with_payload(0.0) == arm
    # hand-computed: th1 += mp (l1^2 + l2^2), th2 += mp l1 l2, th3 += mp l2^2,
    # th4 += mp l1 g, th5 += mp l2 g
    delta = np.subtract(loaded.theta(), arm.theta())
    assert delta == pytest.approx([0.81, 0.405, 0.405, 8.829, 8.829], rel=1e-12)
    with pytest.raises(ValueError, match="payload_mass"):
        arm.with_payload(-1.0)


# ------------------------------------------------------------------------------ URDF and model
def test_committed_urdf_is_generated(arm: ArmParams, tmp_path: Path) -> None:
    committed = (ROOT / "urdf" / "itl_2dof.urdf").read_text(encoding="utf-8")
    assert committed == make_urdf(arm)
    out = tmp_path / "arm.urdf"
    assert nbc_main(["urdf", "--out", str(out), "--plant", str(TABLE)]) == 0
    assert out.read_text(encoding="utf-8") == committed


def test_frames_hang_down(model: ArmModel) -> None:
    tip = model.model.getFrameId("tip_link")
    for q, expected in (((0.0, 0.0), (0.0, 0.0, -0.9)), ((math.pi / 2, 0.0), (0.9, 0.0, 0.0)),
                        ((0.0, math.pi / 2), (0.45, 0.0, -0.45))):
        pin.framesForwardKinematics(model.model, model.data, np.array(q))
        np.testing.assert_allclose(model.data.oMf[tip].translation, expected, atol=1e-12)
    assert tuple(model.model.names)[1:] == ("shoulder", "elbow")
    np.testing.assert_allclose(model.gravity([0.0, 0.0]), [0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("payload", [0.0, 1.5])
def test_pinocchio_matches_closed_form(arm: ArmParams, payload: float) -> None:
    model = ArmModel.from_params(arm, payload)
    th = arm.with_payload(payload).theta()
    for q, dq in random_states(50):
        np.testing.assert_allclose(model.mass_matrix(q), cf.mass_matrix(th, q), rtol=0, atol=1e-9)
        # Pinocchio's C is the Christoffel form, identical to the C of docs/method.md, "The plant"
        np.testing.assert_allclose(model.coriolis_matrix(q, dq), cf.coriolis_matrix(th, q, dq),
                                   rtol=0, atol=1e-9)
        np.testing.assert_allclose(model.gravity(q), cf.gravity_vector(th, q), rtol=0, atol=1e-9)


def test_model_uses_arm_gravity(arm: ArmParams) -> None:
    mars = dataclasses.replace(arm, gravity=3.71)
    q = (0.5, 0.2)
    np.testing.assert_allclose(ArmModel.from_params(mars).gravity(q),
                               cf.gravity_vector(mars.theta(), q), rtol=0, atol=1e-12)
    assert mars.theta()[3] == pytest.approx(arm.theta()[3] * 3.71 / 9.81)


def test_rnea_inverts_aba(model: ArmModel, arm: ArmParams) -> None:
    rng = np.random.default_rng(3)
    th = arm.theta()
    for q, dq in random_states(50, seed=1):
        tau = rng.uniform(-50.0, 50.0, 2)
        ddq = model.aba(q, dq, tau)
        np.testing.assert_allclose(model.rnea(q, dq, ddq), tau, rtol=0, atol=1e-9)
        np.testing.assert_allclose(ddq, cf.forward_dynamics(th, q, dq, tau), rtol=0, atol=1e-9)


# ------------------------------------------------------------------------------ plant
@pytest.mark.parametrize("coulomb_model", ["tanh", "karnopp"])
def test_pinocchio_and_closed_form_plants_agree(arm: ArmParams, coulomb_model: str) -> None:
    rng = np.random.default_rng(7)
    torques = rng.uniform(-1.0, 1.0, (400, 2)) * [60.0, 8.0]  # 1 s
    plants = [ArmPlant(arm, sample_time=T, dynamics=d, coulomb_model=coulomb_model)
              for d in ("pinocchio", "closed_form")]
    for plant in plants:
        plant.reset((0.3, -0.4), (0.5, -1.0))
    for tau in torques:
        for plant in plants:
            plant.step(tau)
        np.testing.assert_allclose(plants[0].q, plants[1].q, rtol=0, atol=1e-9)
        np.testing.assert_allclose(plants[0].dq, plants[1].dq, rtol=0, atol=1e-9)
    assert np.abs(plants[0].q - (0.3, -0.4)).max() > 0.1  # it did move


def test_integrator_accuracy_against_rk4_reference(arm: ArmParams) -> None:
    """Default scheme (semi-implicit Euler, 10 sub-steps) vs RK4 with 20 sub-steps on the
    paper's tracking task, same controller in the loop. Over 2 s the difference peaks at 5.8e-5
    (shoulder) and 1.7e-4 rad (elbow), in the start-up transient; the full 20 s has the same
    maximum and ends at ~5e-5 rad. First order: 20 sub-steps halve it. (The reference is RK4's
    with 100 sub-steps to 1.5e-9 rad over these 2 s.)"""
    steps = 800
    ref = track(ArmPlant(arm, sample_time=T, dynamics="closed_form", integrator="rk4", substeps=20), steps)
    got = track(ArmPlant(arm, sample_time=T, dynamics="closed_form"), steps)
    assert np.abs(got - ref).max() < 3e-4
    assert np.abs(ref[-1]).max() > 0.5  # the arm followed the reference


@pytest.mark.parametrize(("integrator", "tolerance"), [("semi_implicit", 2e-3), ("rk4", 1e-8)])
def test_energy_conserved_without_friction(arm: ArmParams, integrator: str, tolerance: float) -> None:
    """No friction, no torque: the energy stays put (symplectic Euler: a bounded O(h) error of
    ~7e-4 relative that does not drift, also over 20 s; RK4: ~1e-14)."""
    plant = ArmPlant(arm, sample_time=T, friction_scale=0.0, integrator=integrator)
    q0, dq0 = (0.8, -0.5), (1.0, 2.0)
    plant.reset(q0, dq0)
    th = plant.theta
    e0 = cf.total_energy(th, q0, dq0)
    energies = []
    for _ in range(800):  # 2 s
        plant.step((0.0, 0.0))
        energies.append(cf.total_energy(th, plant.q, plant.dq))
    assert np.abs(np.array(energies) - e0).max() < tolerance * e0
    assert abs(plant.q[0] - q0[0]) > 1e-2  # it moved
    # With friction the energy must fall.
    plant = ArmPlant(arm, sample_time=T, integrator=integrator)
    plant.reset(q0, dq0)
    for _ in range(400):
        plant.step((0.0, 0.0))
    assert cf.total_energy(th, plant.q, plant.dq) < 0.5 * e0


def test_friction_scale_doubles_friction(arm: ArmParams) -> None:
    dq = (0.7, -1.3)
    f1 = ArmPlant(arm, sample_time=T).friction_torque(dq)
    f2 = ArmPlant(arm, sample_time=T, friction_scale=2.0).friction_torque(dq)
    np.testing.assert_allclose(f2, 2.0 * f1, rtol=1e-12)
    expected = [2.288 * 0.7 + 7.17 * math.tanh(70.0), -0.175 * 1.3 - 1.734 * math.tanh(130.0)]
    np.testing.assert_allclose(f1, expected, rtol=1e-12)
    # in the dynamics: the velocity lost to friction over one sample doubles
    lost = []
    for scale in (0.0, 1.0, 2.0):
        plant = ArmPlant(arm, sample_time=T, friction_scale=scale, dynamics="closed_form")
        plant.reset((0.0, 0.0), dq)
        plant.step((0.0, 0.0))
        lost.append(plant.dq)
    np.testing.assert_allclose(lost[0] - lost[2], 2.0 * (lost[0] - lost[1]), rtol=1e-2)


def test_quantized_measurement(arm: ArmParams) -> None:
    counts = np.array([1024000, 655360])
    r = 2.0 * math.pi / counts
    rng = np.random.default_rng(5)
    exact = ArmPlant(arm, sample_time=T)
    quant = ArmPlant(arm, sample_time=T, quantize=True)
    for _ in range(200):
        q = rng.uniform(-4.0, 4.0, 2)
        for plant in (exact, quant):
            plant.reset(q, (0.0, 0.0))
        assert np.array_equal(exact.measured_position(), q)
        m = quant.measured_position()
        k = m / r
        np.testing.assert_allclose(k, np.round(k), rtol=0, atol=1e-6)  # a whole number of counts
        err = q - m
        assert np.all(err >= -1e-12) and np.all(err < r)  # floor: within one count
        assert np.array_equal(quant.q, q)  # the true state is untouched


@pytest.mark.parametrize("coulomb_model", ["tanh", "karnopp"])
def test_no_chatter_below_coulomb(arm: ArmParams, coulomb_model: str) -> None:
    """At rest with gravity compensated and half the Coulomb torque added: no motion for
    stick-slip, a slow creep (dq -> eps atanh(1/2)) for tanh; never an oscillation."""
    eps = 0.01
    plant = ArmPlant(arm, sample_time=T, coulomb_model=coulomb_model, coulomb_velocity=eps)
    q0 = np.array([0.3, -0.2])
    plant.reset(q0, (0.0, 0.0))
    fc = np.array([7.17, 1.734])
    tau = cf.gravity_vector(plant.theta, q0) + 0.5 * fc
    v = velocities(plant, tau, 400)  # 1 s
    if coulomb_model == "karnopp":
        assert np.all(v == 0.0) and np.array_equal(plant.q, q0)
    else:
        creep = eps * math.atanh(0.5)
        assert np.all(v >= 0.0) and np.all(v < 1.1 * creep)  # never reverses, stays in the band
        # It rises to the creep speed, then slows a little as gravity builds up with the creep:
        # the acceleration changes sign at most once per joint (no oscillation).
        for dv in np.diff(v, axis=0).T:
            signs = np.sign(dv[np.abs(dv) > 1e-12])
            assert np.count_nonzero(signs[1:] != signs[:-1]) <= 1
        np.testing.assert_allclose(v[-1], creep, rtol=0.1)


@pytest.mark.parametrize("coulomb_model", ["tanh", "karnopp"])
def test_coming_to_rest_does_not_chatter(arm: ArmParams, coulomb_model: str) -> None:
    """Moving joints, gravity compensated, no other torque: friction stops them without the
    velocity flipping sign back and forth (at most one overshoot through the coupling)."""
    plant = ArmPlant(arm, sample_time=T, coulomb_model=coulomb_model)
    plant.reset((0.3, -0.2), (0.3, -0.5))
    v = np.zeros((400, 2))
    for k in range(400):
        plant.step(cf.gravity_vector(plant.theta, plant.q))
        v[k] = plant.dq
    for j in range(2):
        moving = v[:, j][np.abs(v[:, j]) > 1e-12]
        assert np.count_nonzero(np.diff(np.sign(moving))) <= 1
    if coulomb_model == "karnopp":  # stuck for good once stopped
        first = [int(np.argmax(v[:, j] == 0.0)) for j in range(2)]
        assert all(0 < i < 100 for i in first)
        assert all(np.all(v[i:, j] == 0.0) for j, i in enumerate(first))
    else:
        assert np.abs(v[-1]).max() < 0.01


def test_box_qp_is_the_stick_slip_solution() -> None:
    """The 2-joint stick-slip torques minimise 0.5 l'Wl - b'l over the box (checked against
    projected Gauss-Seidel run to convergence) and satisfy the stick/slip conditions."""
    rng = np.random.default_rng(11)
    for _ in range(200):
        a = rng.normal(size=(2, 2))
        w = a @ a.T + 0.1 * np.eye(2)
        b = rng.normal(size=2)
        c = rng.uniform(0.0, 1.0, 2)
        lam = np.array(_box_qp(w[0, 0], w[0, 1], w[1, 1], b[0], b[1], c[0], c[1], True, True))
        ref = np.zeros(2)
        for _ in range(20000):
            last = ref.copy()
            for i in range(2):
                j = 1 - i
                ref[i] = np.clip((b[i] - w[i, j] * ref[j]) / w[i, i], -c[i], c[i])
            if np.abs(ref - last).max() < 1e-13:
                break
        np.testing.assert_allclose(lam, ref, atol=1e-8)
        v_plus = b - w @ lam
        for i in range(2):
            if abs(lam[i]) < c[i] - 1e-9:
                assert abs(v_plus[i]) < 1e-9  # sticks
            else:
                assert lam[i] * v_plus[i] >= -1e-12  # slips, friction opposes the motion


@pytest.mark.parametrize("coulomb_model", ["tanh", "karnopp"])
def test_above_coulomb_accelerates(arm: ArmParams, coulomb_model: str) -> None:
    plant = ArmPlant(arm, sample_time=T, coulomb_model=coulomb_model)
    q0 = np.array([0.3, -0.2])
    plant.reset(q0, (0.0, 0.0))
    tau = cf.gravity_vector(plant.theta, q0) + 1.5 * np.array([7.17, 1.734])
    v = velocities(plant, tau, 40)  # 0.1 s
    assert np.all(v[-1] > 0.05)
    assert np.all(np.diff(v[5:], axis=0) > 0.0)


def test_payload_makes_plant_heavier(arm: ArmParams) -> None:
    tau = (20.0, 5.0)
    speeds = []
    for payload in (0.0, 2.0):
        plant = ArmPlant(arm, sample_time=T, payload_mass=payload)
        plant.step(tau)
        speeds.append(plant.dq)
        assert plant.theta == pytest.approx(arm.with_payload(payload).theta())
    assert np.all(speeds[1] < speeds[0]) and np.all(speeds[1] > 0.0)
    q = (0.4, 0.3)
    assert np.all(ArmModel.from_params(arm, 2.0).gravity(q) > ArmModel.from_params(arm).gravity(q))


def test_torque_is_clipped(arm: ArmParams) -> None:
    a = ArmPlant(arm, sample_time=T)
    b = ArmPlant(arm, sample_time=T)
    np.testing.assert_array_equal(a.step((1e3, -1e3)), [150.0, -15.0])
    np.testing.assert_array_equal(b.step((150.0, -15.0)), [150.0, -15.0])
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.dq, b.dq)
    np.testing.assert_array_equal(a.step(np.array([3.0, -2.0])), [3.0, -2.0])
    assert a.steps == 2 and a.time == pytest.approx(2 * T)


@pytest.mark.parametrize("tau", [(float("nan"), 0.0), (0.0, float("inf")), (1.0, 2.0, 3.0)])
def test_bad_torque_raises(arm: ArmParams, tau: tuple[float, ...]) -> None:
    plant = ArmPlant(arm, sample_time=T)
    with pytest.raises(ValueError, match="tau"):
        plant.step(tau)
    assert plant.steps == 0


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("sample_time", 0.0),
        ("substeps", 0),
        ("substeps", 2.5),
        ("payload_mass", -1.0),
        ("friction_scale", float("inf")),
        ("coulomb_model", "sign"),
        ("coulomb_velocity", 0.0),
        ("quantize", 1),
        ("dynamics", "mujoco"),
        ("integrator", "euler"),
    ],
)
def test_plant_argument_errors(arm: ArmParams, name: str, value: Any) -> None:
    kwargs: dict[str, Any] = {"sample_time": T, name: value}
    with pytest.raises(ValueError, match=name) as info:
        ArmPlant(arm, **kwargs)
    assert repr(value) in str(info.value)


@pytest.mark.parametrize("quantize", [False, True])
def test_measured_floats_equal_the_array_accessors(arm: ArmParams, quantize: bool):
    plant = ArmPlant(arm, sample_time=T, quantize=quantize)
    plant.reset((0.3, -1.2), (0.5, -0.25))
    for _ in range(5):
        plant.step([10.0, -2.0])
    q, dq = plant.measured()
    assert q == plant.measured_position().tolist() and dq == plant.dq.tolist()


@pytest.mark.parametrize("coulomb_model", ["tanh", "karnopp"])
def test_piecewise_on_the_grid_with_one_torque_equals_step(arm: ArmParams, coulomb_model: str) -> None:
    """Splitting a sample at sub-step boundaries without changing the torque changes nothing:
    zero actuation delay is today's zero-order hold, bit for bit."""
    a = ArmPlant(arm, sample_time=T, coulomb_model=coulomb_model)
    b = ArmPlant(arm, sample_time=T, coulomb_model=coulomb_model)
    for k in range(200):
        tau = [40.0 * math.sin(0.01 * k), 3.0 * math.cos(0.02 * k)]
        applied = a.step(tau)
        mean = b.step_piecewise([(0.0, tau), (0.5e-3, tau), (1.25e-3, tau)])
        np.testing.assert_allclose(mean, applied, rtol=1e-14)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.dq, b.dq)


@pytest.mark.parametrize("switch", [0.25e-3, 0.7e-3, 1.0e-3, 2.4e-3])
def test_a_torque_step_acts_from_its_switch_time(arm: ArmParams, switch: float) -> None:
    """Holding the arm against gravity, then adding dtau at t_s within the sample: the
    velocity gained over the sample is M^-1 dtau (T - t_s), also between sub-step boundaries;
    the reported effort is the mean torque over the sample."""
    q0 = (0.6, 0.4)
    hold = ArmModel.from_params(arm).gravity(q0)
    dtau = np.array([30.0, 3.0])
    plant = ArmPlant(arm, sample_time=T, friction_scale=0.0, substeps=10)
    plant.reset(q0, (0.0, 0.0))
    mean = plant.step_piecewise([(0.0, hold), (switch, hold + dtau)])
    expected = np.linalg.solve(ArmModel.from_params(arm).mass_matrix(q0), dtau) * (T - switch)
    np.testing.assert_allclose(plant.dq, expected, rtol=2e-3)
    np.testing.assert_allclose(mean, hold + dtau * (T - switch) / T, rtol=1e-12)


def test_a_sample_at_the_limit_split_in_two_reports_the_limit(arm: ArmParams) -> None:
    """The torque at its limit over both parts of a sample split at 2 us: the mean reported is
    the limit, not 15.000000000000002 (summed in floating point it was; a reader that checks
    the reported torque against the limit saw one that no motor applied). Also on the brakes."""
    at_limit = [(0.0, (1e3, -1e3)), (2e-6, (1e3, -1e3))]
    assert (15.0 * 2e-6 + 15.0 * (T - 2e-6)) / T > 15.0   # what the sum gives
    np.testing.assert_array_equal(ArmPlant(arm, sample_time=T).step_piecewise(at_limit), [150.0, -15.0])
    np.testing.assert_array_equal(ArmPlant(arm, sample_time=T).hold(at_limit), [150.0, -15.0])
    # between two torques the mean is the time-weighted one
    mean = ArmPlant(arm, sample_time=T).step_piecewise([(0.0, (10.0, 1.0)), (1e-3, (20.0, 2.0))])
    np.testing.assert_allclose(mean, [16.0, 1.6], rtol=1e-12)


def test_piecewise_rejects_bad_segments(arm: ArmParams) -> None:
    plant = ArmPlant(arm, sample_time=T)
    for segments in ([], [(0.1e-3, (0.0, 0.0))], [(0.0, (0.0, 0.0)), (T, (1.0, 1.0))],
                     [(0.0, (0.0, 0.0)), (1e-3, (1.0, 1.0)), (1e-3, (2.0, 2.0))]):
        with pytest.raises(ValueError, match="segment"):
            plant.step_piecewise(segments)
    assert plant.steps == 0


# ------------------------------------------------------------------------------ actuator timing
def test_delay_line_without_delay_is_one_segment_per_sample() -> None:
    line = DelayLine(2, T)
    for k in range(5):
        line.push(0, k * T, 1.0 + k)
        line.push(1, k * T, -1.0 - k)
        assert line.segments(k * T) == [(0.0, [1.0 + k, -1.0 - k])]


def test_delay_line_holds_the_previous_torque_until_the_command_acts() -> None:
    """Delay 0.7 ms: command k acts 0.7 ms into sample k; 2.5 ms (one sample): it acts over the
    whole next sample; a joint without a new command keeps its torque."""
    line = DelayLine(2, T)
    line.push(0, 0.7e-3, 5.0)
    line.push(1, 0.0, 2.0)
    assert line.segments(0.0) == [(0.0, [0.0, 2.0]), (pytest.approx(0.7e-3), [5.0, 2.0])]
    line.push(0, T + T, 6.0)                       # one sample late: acts from sample 2
    assert line.segments(T) == [(0.0, [5.0, 2.0])]
    assert line.pending(0) == 1
    assert line.segments(2 * T) == [(0.0, [6.0, 2.0])]
    assert line.pending(0) == 0


def test_delay_line_takes_the_newest_command() -> None:
    line = DelayLine(1, T)
    line.push(0, 1.0e-3, 1.0)
    line.push(0, 0.5e-3, 2.0)                      # newer, acts earlier: replaces the first
    assert line.segments(0.0) == [(0.0, [0.0]), (pytest.approx(0.5e-3), [2.0])]


def test_a_delayed_command_moves_the_plant_later(arm: ArmParams) -> None:
    """The plant driven through the delay line: the effect of a torque step appears exactly
    the delay later (here 1 ms: at 1 ms the velocity is still that of the held torque)."""
    q0 = (0.6, 0.4)
    hold = list(ArmModel.from_params(arm).gravity(q0))
    plant = ArmPlant(arm, sample_time=T, friction_scale=0.0)
    plant.reset(q0, (0.0, 0.0))
    line = DelayLine(2, T, hold)
    line.push(0, 1.0e-3, hold[0] + 30.0)
    line.push(1, 1.0e-3, hold[1] + 3.0)
    segments = line.segments(0.0)
    assert [s for s, _ in segments] == [0.0, pytest.approx(1.0e-3)]
    plant.step_piecewise(segments)
    expected = np.linalg.solve(ArmModel.from_params(arm).mass_matrix(q0), [30.0, 3.0]) * (T - 1.0e-3)
    np.testing.assert_allclose(plant.dq, expected, rtol=2e-3)
