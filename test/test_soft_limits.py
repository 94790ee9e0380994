"""The safety controller of the safety layer (loop/safety.py SafetyLayer.soft_bounds; the URDF's
<safety_controller>, ros_control's effort soft limits; docs/hardware_bridge.md, "Safety
layer"): the bounds by hand, a held torque against each new measurement, the inertia cap, the
URDF read, and a runaway joint that struck its end stop at 3 rad/s before and now stops short
of it."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from neural_block_control.loop.backend import SimulatedArm
from neural_block_control.loop.bridge import BridgeCore
from neural_block_control.loop.safety import ACTIVE, SafetyConfig, SafetyLayer
from neural_block_control.params import files as cfg
from neural_block_control.params import factory
from neural_block_control.params.schema import validate
from sim_plant.model import ArmModel
from sim_plant.params import ArmParams
from sim_plant.plant import ArmPlant
from sim_plant.robot import Robot, load_robot, resolve_package_uri

T = 0.0025
PANDA = "package://example-robot-data/robots/panda_description/urdf/panda.urdf"
#: one joint as the Panda's URDF gives its first: 87 N m, 2.175 rad/s, soft limits +-2.8973 rad,
#: k_position 100 1/s, k_velocity 40 N m s/rad
JOINT = dict(joints=("j",), effort_limit=(87.0,), sample_time=T, position_min=(-2.8973,), position_max=(2.8973,),
             velocity_max=(2.175,), soft_lower_limit=(-2.8973,), soft_upper_limit=(2.8973,), k_position=(100.0,),
             k_velocity=(40.0,), chatter_window=0)


def active(**overrides) -> SafetyLayer:
    s = SafetyLayer(SafetyConfig(**{**JOINT, **overrides}))
    s.arm()
    s.on_sample(0, [0.0], [0.0])
    assert s.apply(0, 0, 0.0) == [(0, 0.0)] and s.state == ACTIVE
    return s


BOUNDS = [  # q, dq, the allowed torque interval (worked by hand from the rule)
    (0.0, 0.0, (-87.0, 87.0)),             # at rest mid-range: 40 x 2.175 = 87, the whole limit
    (0.0, 1.0, (-87.0, 47.0)),             # moving up at 1 rad/s: -40 (1 - 2.175) = 47 up at most
    (0.0, -1.0, (-47.0, 87.0)),
    (2.8873, 1.5, (-87.0, -20.0)),         # 0.01 rad short of the soft limit: 1 rad/s allowed, so brake
    (2.8873, 0.5, (-87.0, 20.0)),          # slower than that: still some push
    (2.9073, 0.0, (-87.0, -40.0)),         # 0.01 rad past it, at rest: pulled back at least 40 N m
    (-2.9073, 0.0, (40.0, 87.0)),
    (0.0, 3.0, (-87.0, -33.0)),            # beyond the velocity limit: braked, -40 (3 - 2.175)
    (0.0, math.nan, (-87.0, 87.0)),        # not measured: the unmeasured rule's to judge
]


@pytest.mark.parametrize("q, dq, bounds", BOUNDS)
def test_the_bounds_are_the_safety_controllers(q, dq, bounds):
    s = active()
    s.on_sample(1, [q], [dq])
    assert s.soft_bounds(0) == pytest.approx(bounds, abs=1e-9)


def test_k_position_zero_keeps_only_the_velocity_part_and_k_velocity_zero_turns_it_off():
    s = active(k_position=(0.0,))
    s.on_sample(1, [2.89], [1.5])
    assert s.soft_bounds(0) == pytest.approx((-87.0, 27.0))   # no braking toward the limit, 0.0073 rad away
    s = active(k_velocity=(0.0,))
    s.on_sample(1, [2.89], [2.0])
    assert s.soft_bounds(0) == (-87.0, 87.0)


def test_a_command_beyond_the_bounds_is_bounded_counted_and_said_once():
    s = active()
    s.drain_events()
    assert s.apply(0, 0, 60.0) == [(0, 60.0)]          # at rest mid-range: untouched
    s.on_sample(1, [2.8873], [1.5])                    # the held 60 N m, braked at the new instant
    assert s.output == [pytest.approx(-20.0)] and s.count("soft_limited") == 1
    assert s.apply(0, 1, 60.0) == [(0, pytest.approx(-20.0))]
    assert s.apply(0, 1, -30.0) == [(0, -30.0)]          # within: untouched
    assert s.count("soft_limited") == 2
    events = s.drain_events()
    assert len(events) == 1 and events[0].startswith("soft limit: j's torque 60 N m became -20 at q = 2.887"), events


def test_a_rate_limit_does_not_hold_a_torque_outside_the_safety_controllers_bounds():
    """The rate limit (1 N m a sample here) bounds each change from the torque in force; the
    soft limits come after it. A joint armed while running at its soft limit (bounds -87 ..
    -20 N m) gets -20 with its first command, not the -1 N m a rate-limited step from the zero
    torque of armed gives, which would still push it on (before, the bound came first)."""
    s = SafetyLayer(SafetyConfig(**{**JOINT, "torque_rate_limit": 400.0}))
    s.arm()
    s.on_sample(0, [2.8873], [1.5])
    assert s.apply(0, 0, 5.0) == [(0, pytest.approx(-20.0))] and s.state == ACTIVE
    assert s.count("rate_limited") == 1 and s.count("soft_limited") == 1
    s.on_sample(1, [0.0], [0.0])                      # mid-range, at rest: the rate limit alone
    assert s.apply(0, 1, 5.0) == [(0, pytest.approx(-19.0))]


def test_a_held_torque_is_bounded_against_each_new_measurement():
    """Realtime: no new command came; the torque held from the last one brakes the joint as
    soon as a measurement shows it running at its soft limit."""
    s = active()
    s.apply(0, 0, 50.0)
    assert s.on_sample(1, [0.0], [0.5]) == []                       # within (-87, 66.5)
    assert s.on_sample(2, [2.8873], [1.5]) == [(0, pytest.approx(-20.0))]
    assert s.output == [pytest.approx(-20.0)] and s.count("soft_limited") == 1


def test_a_velocity_gain_the_joints_inertia_cannot_take_is_lowered_and_said():
    """A sampled bound -k_v dq with k_v T / J above 1/2 overshoots (the Panda's wrist, J = 0.0065
    kg m^2 at home, with the URDF's 40 N m s/rad: k_v T / J = 15): capped as the damping is, but
    on the joint's inertia at home, where the damping's cap takes its least over the range."""
    config = SafetyConfig(**{**JOINT, "mobility": [[[1 / 0.0065]]], "damping": (1.0,)})
    assert config.per_joint["k_velocity"] == pytest.approx((0.5 * 0.0065 / T,))
    assert len(config.capped) == 1 and config.capped[0].startswith("j: k_velocity 40 lowered to 1.3 N m s/rad")
    assert config.capped[0].endswith("; at rest mid-range it allows 2.83 N m of the 87 N m limit "
                                     "(k_velocity x velocity_max)")
    damped = SafetyConfig(**{**JOINT, "mobility": [[[1 / 0.0065]]], "k_velocity": (0.0,)})   # the damping's cap, said too
    assert damped.capped == (config.capped[0].replace("k_velocity 40", "damping 10").replace(
        "safety controller", "damper").replace("its inertia at home", "its least inertia over its range")
        .split(";")[0],)
    assert SafetyConfig(**{**JOINT, "mobility": [[[0.5]]]}).capped == ()
    # heavy at home, light elsewhere: the damper (alone, wherever a fault finds the arm) is
    # capped on the light posture, the bound on a controller's torque at home
    both = SafetyConfig(**{**JOINT, "mobility": [[[0.5]], [[1 / 0.0065]]]})
    assert both.per_joint["k_velocity"] == (40.0,)
    assert both.per_joint["damping"] == pytest.approx((0.5 * 0.0065 / T,))


def test_the_velocity_gain_follows_the_inertia_where_the_arm_is():
    """With the arm's model (inertia_at) the bound is capped at each measurement's posture: a
    joint heavy at q < 0 and light (the Panda's wrist) at q > 0 keeps the URDF's 40 N m s/rad
    and its whole 87 N m at rest on one side, and gets 1.3 N m s/rad, 2.83 N m, on the other."""
    asked = []

    def inertia_at(q):
        asked.append(q[0])
        return [0.0065 if q[0] > 0.0 else 2.0]

    config = SafetyConfig(**{**JOINT, "inertia_at": inertia_at})
    assert config.velocity_gains([-1.0]) == (40.0,)
    assert config.velocity_gains([1.0]) == pytest.approx((0.5 * 0.0065 / T,))
    assert config.velocity_gains([math.nan]) == (40.0,)          # unmeasured: the unmeasured rule acts
    s = SafetyLayer(config)
    asked.clear()
    s.on_sample(0, [-1.0], [0.0])
    assert asked == []                                          # disarmed: no bound asked for, no model call
    assert s.soft_bounds(0) == pytest.approx((-87.0, 87.0))
    s.on_sample(1, [1.0], [0.0])
    assert s.soft_bounds(0) == pytest.approx((-2.83, 2.83), abs=0.01)
    assert s.soft_bounds(0) == pytest.approx((-2.83, 2.83), abs=0.01)
    assert asked == [-1.0, 1.0]                                 # once a measurement


@pytest.mark.parametrize("change, message", [
    ({"k_velocity": (-1.0,)}, "k_position and k_velocity"),
    ({"k_position": (math.inf,)}, "k_position and k_velocity"),
    ({"soft_lower_limit": (1.0,), "soft_upper_limit": (1.0,)}, "soft_lower_limit"),
])
def test_bad_gains_and_limits_are_refused(change, message):
    with pytest.raises(ValueError, match=message):
        SafetyConfig(**{**JOINT, **change})


# ------------------------------------------------------------------------------ from the URDF
def test_the_urdfs_safety_controller_is_read_and_the_overlay_wins():
    robot = load_robot({"urdf_path": PANDA, "locked_joints": ["panda_finger_joint1", "panda_finger_joint2"],
                        "panda_joint7.k_velocity": 5.0, "panda_joint6.soft_upper_limit": 3.0})
    assert robot.array("k_position").tolist() == [100.0] * 7
    assert robot.array("k_velocity").tolist() == [40.0] * 6 + [5.0]
    assert robot.array("soft_lower_limit").tolist() == [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
    assert robot.array("soft_upper_limit")[5] == 3.0
    ur5 = load_robot({"urdf_path": "package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"})
    assert ur5.array("k_velocity").tolist() == [0.0] * 6      # none in its URDF: off


@pytest.mark.parametrize("text, message", [
    ("<robot name='r'><joint name='j' type='revolute'><safety_controller k_velocity='x'/></joint></robot>",
     "joint 'j': <safety_controller k_velocity='x'>: must be a number"),
    ("<robot name='r'><joint name='j' type='revolute'><safety_controller/></joint></robot>",
     "k_velocity is required"),
    ("<robot name='r'><joint name='j'>", "the URDF's <safety_controller> elements cannot be read"),
])
def test_a_safety_controller_that_cannot_be_read_is_an_error_not_a_missing_one(text, message):
    """The element is read apart from Pinocchio (which ignores it): what it cannot read is said,
    never taken for an arm without a safety controller."""
    from sim_plant.robot import _safety_controllers

    with pytest.raises(ValueError, match=re.escape(message)):
        _safety_controllers(text)


def test_a_safety_controller_without_soft_limits_is_refused_by_name():
    """The URDF's defaults for absent soft limits are 0 and 0: with k_position > 0 that would
    pull the joint toward 0 wherever it is."""
    text = resolve_package_uri(PANDA).read_text().replace(
        'soft_lower_limit="-2.8973" soft_upper_limit="2.8973"/>', "/>", 1)
    with pytest.raises(ValueError, match="joint 'panda_joint1': <safety_controller> soft limits"):
        load_robot({"robot_description": text, "locked_joints": ["panda_finger_joint1", "panda_finger_joint2"]})


def test_the_bridge_takes_the_robots_safety_controller_unless_its_parameters_say_otherwise(repo_root):
    files = [repo_root / "config" / "robots" / "panda.yaml"]
    p, robot, _ = factory.plant_from_files(files, T, "plant_sim")
    config = factory.safety_config(p, robot.joint_names, robot.array("effort_limit").tolist(), robot)
    assert config.per_joint["k_position"] == (100.0,) * 7
    assert config.per_joint["k_velocity"][:4] == (40.0,) * 4              # heavy joints: as the URDF says
    assert all(k < 40.0 for k in config.per_joint["k_velocity"][4:])       # the wrist's: capped at home
    assert [line.split(":")[0] for line in config.capped if "k_velocity" in line] == \
        ["panda_joint5", "panda_joint6", "panda_joint7"]
    off = factory.safety_config({**p, "safety.k_velocity": [0.0]}, robot.joint_names,
                                robot.array("effort_limit").tolist(), robot)
    assert off.per_joint["k_velocity"] == (0.0,) * 7
    with pytest.raises(ValueError, match="safety.k_velocity"):
        validate("plant_sim", {**p, "safety.k_velocity": [1.0, 2.0]})


# ------------------------------------------------------------------------------ a runaway joint
@pytest.fixture(scope="module")
def arm(repo_root) -> Robot:
    """The paper's arm, its shoulder's range (and end stops) cut to +-1 rad."""
    table = cfg.for_node(cfg.read_parameter_file(repo_root / "config" / "robots" / "itl_2dof.yaml"), "plant_sim")
    return Robot.from_arm(ArmParams.from_parameters(table)).with_joints(
        position_lower={"shoulder": -1.0}, position_upper={"shoulder": 1.0})


def _runaway(arm: Robot, k_velocity: float, samples: int = 800):
    """A shoulder commanded its full 150 N m up for 2 s (a controller gone wrong), through the
    bridges' own plant side (BridgeCore over the simulated arm, lockstep), soft limits at
    +-0.9 rad: the shoulder's positions and velocities, its strikes, the layer."""
    plant = ArmPlant(arm, sample_time=T)
    mobility = ArmModel.from_robot(arm).mobility_over(arm.array("position_lower"), arm.array("position_upper"),
                                                      arm.home_positions)
    config = SafetyConfig(joints=arm.joint_names, effort_limit=(150.0, 15.0), sample_time=T,
                          position_min=tuple(arm.array("position_lower")),
                          position_max=tuple(arm.array("position_upper")), velocity_max=(3.0, 8.0),
                          soft_lower_limit=(-0.9, -math.inf), soft_upper_limit=(0.9, math.inf),
                          k_position=(20.0, 0.0), k_velocity=(k_velocity, 0.0), mobility=mobility,
                          chatter_window=0)
    core = BridgeCore(SimulatedArm(plant, arm.joint_names, [150.0, 15.0]), config, realtime=False)
    core.start(arm=True)
    q, dq = [], []
    for k in range(samples):
        for i, tau in enumerate((150.0, 0.0)):
            core.on_decoded(i, k * core.gate.t_ns, (arm.joint_names[i],), (tau,), k * T)
        sample = core.advance().sample
        q.append(sample.q[0])
        dq.append(sample.dq[0])
    return np.array(q), np.array(dq), plant.end_stop_strikes[0], core.safety


def test_a_runaway_joint_is_braked_short_of_its_end_stop(arm):
    """Without a safety controller the soft limit only cuts the push at the range's end: the
    shoulder struck its stop at 3 rad/s, then fell back and was pushed onto it again, every few
    samples. With one it is braked to rest inside its soft limit and never touches the stop."""
    q, dq, strikes, layer = _runaway(arm, k_velocity=0.0)
    assert strikes > 100 and q.max() == 1.0
    assert dq[np.argmax(q >= 1.0) - 1] > 2.9     # the sample before the first strike
    q, dq, strikes, layer = _runaway(arm, k_velocity=100.0)
    assert strikes == 0 and 0.85 < q.max() < 0.9
    assert abs(dq[-1]) < 1e-3 and 0.85 < q[-1] < 0.9   # at rest, held against the runaway torque
    assert layer.state == ACTIVE and layer.count("soft_limited") > 700


#: the Panda stretched out (joint 4 at -0.23 rad): joint 3's inertia 0.019 kg m^2, 0.54 at home
STRETCHED = [-1.57, 0.13, -0.75, -0.23, 1.48, 2.9, 1.61]
PANDA_EFFORT = np.array([87.0] * 4 + [12.0] * 3)   # N m, its URDF's


def _panda_runaway(repo_root, over: np.ndarray, samples: int, start=None, **parameters):
    """The Panda through the bridges' plant side (lockstep), gravity compensated and pushed
    `over` N m more per joint (controllers gone wrong), from `start` (home), plant_sim's
    `parameters` changed: the robot, the core, and the positions and velocities (sample, joint)."""
    p, robot, plant = factory.plant_from_files([repo_root / "config" / "robots" / "panda.yaml"], T, "plant_sim")
    config = factory.safety_config({**p, **parameters}, robot.joint_names, robot.array("effort_limit").tolist(),
                                   robot)
    plant.reset(start or list(robot.home_positions), [0.0] * robot.n)
    core = BridgeCore(SimulatedArm(plant, robot.joint_names, robot.array("effort_limit").tolist()), config,
                      realtime=False)
    core.start(arm=True)
    model = ArmModel.from_robot(robot)
    q, dq = [], []
    for k in range(samples):
        tau = model.gravity(core.sample.q) + over
        for i, x in enumerate(tau):
            core.on_decoded(i, k * core.gate.t_ns, (robot.joint_names[i],), (float(x),), k * T)
        core.advance()
        q.append(core.sample.q)
        dq.append(core.sample.dq)
    return robot, core, np.array(q), np.array(dq)


def _on(joint: int, torque: float) -> np.ndarray:
    over = np.zeros(7)
    over[joint] = torque
    return over


def test_a_runaway_joint_of_the_stretched_out_panda_keeps_to_its_velocity_limit(repo_root):
    """The Panda stretched out (joint 4 at -0.23 rad), its third joint commanded 30 N m over
    gravity for 1 s. Its inertia there is 0.019 kg m^2 (0.54 at home): with the URDF's
    k_velocity of 40 N m s/rad the bound is a sampled velocity loop of gain 5.3, which reversed
    the torque every sample and ran the joint up to 10 rad/s against its 2.175 rad/s limit,
    until the chatter guard latched damping. Capped where the arm is (SafetyConfig.inertia_at):
    the joint runs at its velocity limit and no faster, and the arm stays active."""
    robot, core, _, dq = _panda_runaway(repo_root, _on(2, 30.0), 400, start=STRETCHED)
    dq = dq[:, 2]
    assert core.safety.state == ACTIVE, core.safety.reason
    assert max(np.abs(dq)) <= robot.joints[2].velocity_limit
    assert max(np.abs(dq[200:])) > 0.9 * robot.joints[2].velocity_limit   # it runs, at the limit


@pytest.mark.parametrize("start", ["home", "stretched"])
def test_a_whole_panda_gone_wrong_is_held_near_its_velocity_limits(repo_root, start):
    """Every joint of the Panda pushed half its effort limit over gravity for 2 s (every
    controller gone wrong). Per joint the bound cannot stop the others' torques reaching a
    joint through the dynamics, so some overshoot their limits; with the velocity gains capped
    at home only, from home joints 1 and 3 reached about 3 times their limits (the bound
    chattering: 2.96 / 3.16 and 3.43 / 2.95 in two builds equal to rounding), and stretched
    out joint 3 5 times before the chatter guard latched. Capped where the arm is: at most 1.7
    times (1.06-1.48 from home, 1.06-1.65 stretched out), and the arm active."""
    robot, core, _, dq = _panda_runaway(repo_root, 0.5 * PANDA_EFFORT, 800,
                                        start=STRETCHED if start == "stretched" else None)
    assert robot.array("effort_limit").tolist() == PANDA_EFFORT.tolist()
    assert core.safety.state == ACTIVE, core.safety.reason
    ratio = np.abs(dq).max(axis=0) / robot.array("velocity_limit")
    assert ratio.max() <= 1.7, ratio


def test_a_position_gain_too_large_for_the_period_is_lowered_so_the_joint_rests_on_its_soft_limit(repo_root):
    """The Panda's joint 1 pushed 20 N m over gravity against a soft limit of 1 rad. With
    k_position 1600 1/s (k_position T = 4) the velocity allowed toward the limit overshot it
    each sample and the joint buzzed about it, 23 mrad peak to peak; lowered to 1 / T, the
    most a sample takes, it rests on the limit."""
    assert SafetyConfig(**{**JOINT, "k_position": (1600.0,)}).per_joint["k_position"] == (400.0,)
    _, core, q, _ = _panda_runaway(repo_root, _on(0, 20.0), 600,
                                   **{"safety.k_position": [1600.0], "safety.soft_upper_limit": [1.0]})
    assert core.safety.config.capped[0] == ("panda_joint1: k_position 1600 lowered to 400 1/s, the most a sample "
                                            "of 0.0025 s takes without overshooting its soft limits")
    rest = q[-200:, 0]
    assert rest.max() - rest.min() < 1e-4 and rest[-1] == pytest.approx(1.0, abs=1e-3)   # 23 mrad before


def test_a_joint_the_soft_limits_do_not_guard_is_named():
    """A bridge to hardware has no robot model to take limits from: it says at the start which
    joint its parameters leave unguarded, and by what."""
    assert SafetyConfig(**JOINT, mobility=[[[1.0]]]).unguarded() == {}
    assert SafetyConfig(**JOINT).unguarded() == {"inertias": ["j"]}   # its gains checked against nothing
    bare = SafetyConfig(joints=("a", "b"), effort_limit=(1.0, 1.0), sample_time=T, position_min=(-1.0, -math.inf),
                        position_max=(1.0, 1.0), velocity_max=(2.0,), damping=(0.0,))
    assert bare.unguarded() == {"position range": ["b"], "safety controller": ["a", "b"]}


# ------------------------------------------------------------------------------ bridges to hardware
def test_a_bridge_to_hardware_takes_its_limits_from_the_urdf(repo_root):
    """udp_bridge and ros2_control_bridge with a URDF (the overlay files plant_sim takes): the
    URDF's joints, effort limits (the overlay's where it has them), ranges, velocity limits,
    safety controller and inertias. Without one, as before: `<joint>.effort_limit` of `joints`
    and the safety.* parameters alone."""
    raw = cfg.for_node(cfg.read_parameter_file(repo_root / "config" / "robots" / "panda.yaml"), "plant_sim")
    keys = factory.hardware_bridge_keys(raw)
    assert "panda_joint7.k_velocity" in keys and "panda_joint1.effort_limit" in keys
    p = factory.validate_hardware_bridge({k: v for k, v in raw.items() if k in keys or k in (
        "urdf_path", "locked_joints", "locked_positions", "home_positions")} | {"panda_joint1.effort_limit": 60.0},
        "plant_sim", "udp_bridge")
    assert p["joints"] == [f"panda_joint{i}" for i in range(1, 8)]
    assert [p[f"panda_joint{i}.effort_limit"] for i in range(1, 8)] == [60.0] + [87.0] * 3 + [12.0] * 3
    robot = factory.hardware_robot(p, "plant_sim")
    config = factory.safety_config(p, p["joints"], [p[f"{j}.effort_limit"] for j in p["joints"]], robot)
    assert config.per_joint["position_max"][3] == -0.0698 and config.per_joint["velocity_max"][6] == 2.61
    assert config.per_joint["k_position"] == (100.0,) * 7 and config.unguarded() == {}
    with pytest.raises(ValueError, match="the URDF's controlled joints are"):
        factory.validate_hardware_bridge({"urdf_path": raw["urdf_path"], "locked_joints": raw["locked_joints"],
                                          "joints": ["a", "b"]}, "plant_sim", "udp_bridge")
    table = factory.validate_hardware_bridge({"shoulder.effort_limit": 150.0, "elbow.effort_limit": 15.0},
                                             "plant_sim", "udp_bridge")
    assert factory.hardware_robot(table, "plant_sim") is None and table["joints"] == ["shoulder", "elbow"]
    assert factory.hardware_safety_config(table, table["joints"], [150.0, 15.0], "plant_sim").unguarded()["inertias"]


def test_a_bridge_to_hardware_given_the_robots_table_caps_its_gains_on_the_tables_inertias(repo_root):
    """udp_bridge and ros2_control_bridge with the whole 2-DOF table (config/robots/itl_2dof.yaml,
    the files `nbc run --bridge` gives them): its damping is capped on the table's inertias, as
    plant_sim's (before, checked against none, with a warning); the table's +-2 pi rad and
    10 rad/s are the simulated arm's, so the limits stay the safety.* parameters'. A table
    edited for a light elbow (0.005 kg m^2) gets its damping lowered, not a damper that shakes it."""
    from neural_block_control.params.experiment import compose

    raw = cfg.for_node(cfg.read_parameter_file(repo_root / "config" / "robots" / "itl_2dof.yaml"), "plant_sim")
    given = {k: v for k, v in raw.items() if k in factory.hardware_bridge_keys(raw) or k.startswith("safety.")}

    def layer(values):
        p = factory.validate_hardware_bridge(values, "plant_sim", "udp_bridge")
        return factory.hardware_safety_config(p, p["joints"], [p[f"{j}.effort_limit"] for j in p["joints"]],
                                              "plant_sim")

    config = layer(given)
    _, _, simulated = factory.simulated_bridge(compose("paper", "neural").plant)
    assert config.inertia == pytest.approx(simulated.inertia) and config.per_joint == simulated.per_joint
    assert "inertias" not in config.unguarded() and not config.capped
    bare = layer({k: v for k, v in given.items() if not k.startswith("safety.")})
    assert bare.per_joint["position_max"] == (math.inf, math.inf) and bare.per_joint["velocity_max"] == (math.inf,) * 2
    assert set(bare.unguarded()) == {"position range", "velocity limit", "safety controller"}
    light = layer({**given, "elbow.mass": 0.5, "elbow.inertia": 0.005, "safety.damping": [20.0, 10.0]})
    assert light.per_joint["damping"][1] <= 0.5 * light.inertia[1] / T + 1e-9 and light.per_joint["damping"][1] < 10.0
    assert light.capped[0].startswith("elbow: damping 10 lowered to ")
    with pytest.raises(ValueError, match="elbow.effort_limit"):
        factory.validate_hardware_bridge({"shoulder.effort_limit": 150.0}, "plant_sim", "udp_bridge")


def test_a_bridge_given_part_of_the_tables_model_is_refused_naming_what_is_missing(repo_root):
    """Part of the 2-DOF table's model (a mass, an inertia) without the rest was ignored: the
    bridge ran with no model, its damping checked against no inertia, its conformance kit's
    directions judged by sign alone. Now it does not start, and says what is missing."""
    raw = cfg.for_node(cfg.read_parameter_file(repo_root / "config" / "robots" / "itl_2dof.yaml"), "plant_sim")
    given = {k: v for k, v in raw.items() if k in factory.hardware_bridge_keys(raw)}
    assert factory.partial_table(given) == "" and factory.hardware_robot(given, "plant_sim") is not None
    without = {k: v for k, v in given.items() if k != "elbow.com"}
    with pytest.raises(ValueError, match=r"plant_sim: shoulder.mass, .* given, elbow.com not: the bridge's model"):
        factory.validate_hardware_bridge(without, "plant_sim", "udp_bridge")
    limits = {"shoulder.effort_limit": 150.0, "elbow.effort_limit": 15.0}
    assert factory.partial_table({**limits, "shoulder.coulomb_friction": 1.0}) == ""   # no model asked for
    with pytest.raises(ValueError, match=r"elbow.inertia given, .*shoulder.mass.*not"):
        factory.validate_hardware_bridge({**limits, "elbow.inertia": 0.1}, "plant_sim", "ros2_control_bridge")
    three = {"joints": ["a", "b", "c"], "a.effort_limit": 1.0, "b.effort_limit": 1.0, "c.effort_limit": 1.0,
             "b.mass": 2.0}
    with pytest.raises(ValueError, match=r"b.mass: the parameter table models a 2-joint arm"):
        factory.validate_hardware_bridge(three, "plant_sim", "udp_bridge")
