"""From validated parameters (params/schema.py) to the core objects. Shared by the ROS nodes and
the in-process runner so both build exactly the same controller from the same YAML."""
from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

from neural_block_control.core.block_control import BlockGains
from neural_block_control.core.computed_torque import ComputedTorqueController
from neural_block_control.core.controllers import (
    JointController,
    NeuralBlockController,
    PIDController,
    PIDGains,
)
from neural_block_control.core.ekf import EKFSettings
from neural_block_control.core.excitation import OFF, ExcitationSettings
from neural_block_control.core.guards import DivergenceSettings, GuardSettings, InputLimits, JointLimits
from neural_block_control.core.identifier import IdentifierSettings
from neural_block_control.core.references import Reference, make_reference
from neural_block_control.core.regressor import Regressor
from neural_block_control.core.velocity import VelocityEstimator
from neural_block_control.loop.safety import SafetyConfig
from neural_block_control.params import files as cfg
from neural_block_control.params.files import package_share
from neural_block_control.params.schema import (GUARD_MARGINS, JOINT_OVERLAY, ROBOT_TABLE, SCHEMAS, Param,
                                                check_rules, per_joint, validate)
from sim_plant.params import ArmParams, is_urdf_overlay

if TYPE_CHECKING:   # imported where used: they load Pinocchio, which a controller's process never needs
    from neural_block_control.loop.backend import SimulatedArm
    from sim_plant.plant import ArmPlant
    from sim_plant.robot import Robot


def _weights(values: list[float], n: int, name: str) -> tuple[float, ...]:
    if len(values) == 1:
        return tuple(values * n)
    if len(values) != n:
        raise ValueError(f"parameter {name}: {values} has {len(values)} entries; the regressor has {n} "
                         "(give one value for all, or one per term)")
    return tuple(values)


def _settings(p: Mapping[str, Any], node: str) -> tuple[IdentifierSettings, BlockGains]:
    try:
        n1 = len(Regressor.parse(p["block1_terms"], block=1))
        n2 = len(Regressor.parse(p["block2_terms"], block=2))
        ekf = [EKFSettings(p[f"ekf{b}.p0"], p[f"ekf{b}.q"], p[f"ekf{b}.r"], p[f"ekf{b}.eta"]) for b in (1, 2)]
        ident = IdentifierSettings(
            w1_prime=p["w1_prime"], w2_prime=p["w2_prime"], ekf1=ekf[0], ekf2=ekf[1],
            activation=p["activation"], beta=p["beta"],
            block1_terms=tuple(p["block1_terms"]), block2_terms=tuple(p["block2_terms"]),
            w1_initial=_weights(p["w1_initial"], n1, "w1_initial"),
            w2_initial=_weights(p["w2_initial"], n2, "w2_initial"),
        )
        gains = BlockGains(k1=p["k1"], k2=p["k2"], tau_max=p["tau_max"])
    except ValueError as error:
        raise ValueError(f"{node}: {error}") from None
    return ident, gains


def joint_controller(p: Mapping[str, Any], node: str = "joint_controller", *,
                     guarded: bool = True) -> JointController:
    """A validated joint_controller parameter set to its controller, guards included.
    `guarded=False` is for what drives no joint (offline identification from a bag): no
    limits needed, finiteness checked only."""
    if not p["joint"]:
        raise ValueError(f"{node}: parameter joint is empty; it must name the joint to control")
    settings = guard_settings(p, node) if guarded else GuardSettings()
    controller: JointController
    if p["controller_type"] == "pid":  # expected_delay > 0 was refused by the schema's rules
        gains = PIDGains(kp=p["pid.kp"], ki=p["pid.ki"], kd=p["pid.kd"],
                         derivative_filter=p["pid.derivative_filter"],
                         antiwindup_time=p["pid.antiwindup_time"], tau_max=p["tau_max"],
                         derivative=p["pid.derivative"])
        controller = PIDController(p["joint"], gains, p["sample_time"])
    else:
        ident, block_gains = _settings(p, node)
        velocity = VelocityEstimator(p["velocity_source"], p["sample_time"])
        controller = NeuralBlockController(p["joint"], ident, block_gains, velocity,
                                           expected_delay=p["expected_delay"],
                                           observer_gain=p["velocity_observer_gain"])
    controller.configure_guards(settings, p["sample_time"])
    controller.configure_excitation(excitation_settings(p, node), p["sample_time"])
    return controller


def excitation_settings(p: Mapping[str, Any], node: str = "joint_controller") -> ExcitationSettings:
    """The known torque an excitation run adds to the command (core/excitation.py); off
    unless excitation.fraction > 0."""
    if p["excitation.fraction"] == 0.0:
        return OFF
    try:
        return ExcitationSettings(fraction=p["excitation.fraction"], signal=p["excitation.signal"],
                                  band=(float(p["excitation.band"][0]), float(p["excitation.band"][-1])),
                                  index=p["excitation.index"], joints=p["excitation.joints"],
                                  period=p["excitation.period"], fade_time=p["excitation.fade_time"])
    except ValueError as error:
        raise ValueError(f"{node}: {error}") from None


def guard_margins(p: Mapping[str, Any]) -> dict[str, float]:
    """InputLimits' margins from a node's validated schema.GUARD_MARGINS (both controllers')."""
    return {param.name.split(".", 1)[1]: p[param.name] for param in GUARD_MARGINS}


def guard_settings(p: Mapping[str, Any], node: str = "joint_controller") -> GuardSettings:
    """The guards of a joint_controller (docs/robustness.md): the joint's limits from the
    parameters or, where they are not set, from urdf_file. A controller with neither does not
    start: an unguarded controller is not a default."""
    limits = joint_limits(p, node)
    try:
        inputs = InputLimits(limits, **guard_margins(p))
        divergence = DivergenceSettings(
            weight_max=p["divergence.weight_max"], covariance_time=p["divergence.covariance_time"],
            position_error_max=p["divergence.position_error_max"],
            velocity_error_max=p["divergence.velocity_error_max"],
            error_time=p["divergence.error_time"], saturation_time=p["divergence.saturation_time"],
            latch_resets=p["divergence.latch_resets"], latch_window=p["divergence.latch_window"])
    except ValueError as error:
        raise ValueError(f"{node}: {error}") from None
    return GuardSettings(inputs=inputs, ramp_time=p["recovery.ramp_time"], blend_time=p["recovery.blend_time"],
                         blend_error=p["recovery.blend_error"], divergence=divergence,
                         resume_blend_time=p["recovery.resume_blend_time"])


def joint_limits(p: Mapping[str, Any], node: str = "joint_controller") -> JointLimits:
    """position_limits and velocity_limit, each from the parameters when set (non-empty, > 0),
    else from the <limit> of the joint in urdf_file."""
    position, velocity = list(p["position_limits"]), float(p["velocity_limit"])
    if position and len(position) != 2:
        raise ValueError(f"{node}: parameter position_limits: {position} must be [lower, upper] (rad)")
    if p["guard.position_unbounded"]:
        if position:
            raise ValueError(f"{node}: parameters position_limits {position} and guard.position_unbounded "
                             "contradict each other: give one")
        position = [-math.inf, math.inf]
    if not (position and velocity > 0.0):
        if not p["urdf_file"]:
            missing = " and ".join(n for n, unset in (("position_limits", not position),
                                                     ("velocity_limit", velocity <= 0.0)) if unset)
            raise ValueError(
                f"{node}: no limits of joint {p['joint']!r}: set {missing}, or urdf_file to read them "
                "from the robot description (the guards need them, docs/robustness.md)")
        urdf = urdf_joint_limits(p["urdf_file"], p["joint"])
        position = position or [urdf.lower, urdf.upper]
        velocity = velocity if velocity > 0.0 else urdf.velocity
    try:
        return JointLimits(position[0], position[1], velocity)
    except ValueError as error:
        raise ValueError(f"{node}: joint {p['joint']!r}: {error}") from None


def urdf_joint_limits(name: str, joint: str) -> JointLimits:
    """The <limit lower upper velocity> of a joint in a URDF (a file in urdf/, or a path). A
    continuous joint has no position limits (infinite)."""
    import xml.etree.ElementTree as ET

    path = Path(name) if Path(name).is_file() else urdf_path(name)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as error:
        raise ValueError(f"urdf_file: {path} is not valid XML ({error})") from None
    element = next((j for j in root.iter("joint") if j.get("name") == joint), None)
    if element is None:
        names = [j.get("name") for j in root.iter("joint") if j.get("type") != "fixed"]
        raise ValueError(f"urdf_file: {path} has no joint {joint!r} (its joints: {names})")
    limit = element.find("limit")
    kind = element.get("type")
    try:
        if limit is None or limit.get("velocity") is None:
            raise ValueError("no <limit velocity=...>")
        velocity = float(limit.get("velocity"))
        if kind == "continuous":
            return JointLimits(-math.inf, math.inf, velocity)
        if limit.get("lower") is None or limit.get("upper") is None:
            raise ValueError(f"a {kind} joint needs <limit lower=... upper=...>")
        return JointLimits(float(limit.get("lower")), float(limit.get("upper")), velocity)
    except ValueError as error:
        raise ValueError(f"urdf_file: joint {joint!r} of {path}: {error}") from None


def reference(p: Mapping[str, Any], node: str = "reference_generator") -> Reference:
    try:
        return make_reference(p, base_dir=package_share())
    except ValueError as error:
        raise ValueError(f"{node}: {error}") from None


def arm(p: Mapping[str, Any], node: str = "plant_sim") -> ArmParams:
    try:
        return ArmParams.from_parameters(p)
    except ValueError as error:
        raise ValueError(f"{node}: {error}") from None


def robot(p: Mapping[str, Any], node: str = "plant_sim") -> Robot:
    """The arm of plant_sim parameters: a URDF with its overlay (urdf_path or
    robot_description, docs/robots.md), else the 2-DOF parameter table through its URDF."""
    from sim_plant.robot import Robot, load_robot

    try:
        if is_urdf_overlay(p):
            return load_robot(p, base_dir=package_share())
        return Robot.from_arm(ArmParams.from_parameters(p))
    except ValueError as error:
        raise ValueError(f"{node}: {error}") from None


def urdf_joint_names(p: Mapping[str, Any]) -> list[str]:
    """Every joint of the URDF that plant parameters name (locked ones too); [] if none."""
    if not is_urdf_overlay(p):
        return []
    import pinocchio as pin

    from sim_plant.robot import resolve_package_uri

    text = p.get("robot_description") or ""
    try:
        if not text:
            path = resolve_package_uri(str(p["urdf_path"]))
            path = path if path.is_absolute() else package_share() / path
            text = path.read_text()
        return list(pin.buildModelFromXML(text).names)[1:]
    except (OSError, ValueError, RuntimeError):
        return []  # robot() reports what is wrong


def plant_extra_keys(values: Mapping[str, Any]) -> dict[str, Param]:
    """The per-joint keys plant_sim takes besides its schema, each checked by its schema
    entry: the robot table's (schema.ROBOT_TABLE) for the 2-DOF arm, the overlay's
    (schema.JOINT_OVERLAY) for every joint of a URDF."""
    urdf_joints = urdf_joint_names(values)
    if urdf_joints:
        return per_joint(urdf_joints, JOINT_OVERLAY)
    joints = values.get("joints", ["shoulder", "elbow"])
    return per_joint(joints if isinstance(joints, (list, tuple)) else [], ROBOT_TABLE)


def plant(p: Mapping[str, Any], node: str = "plant_sim") -> tuple[Robot, ArmPlant]:
    """The simulated arm from validated plant_sim parameters (robot table or URDF)."""
    from sim_plant.plant import ArmPlant

    params = robot(p, node)
    try:
        sim = ArmPlant(params, sample_time=p["sample_time"], substeps=p["substeps"],
                       payload_mass=p["payload_mass"], friction_scale=p["friction_scale"],
                       coulomb_model=p["coulomb_model"], coulomb_velocity=p["coulomb_velocity"],
                       quantize=p["quantize_encoders"], dynamics=p["dynamics"])
        sim.reset(p["initial_positions"], p["initial_velocities"])
    except ValueError as error:
        raise ValueError(f"{node}: {error}") from None
    return params, sim


def plant_from_files(files: Sequence[str | Path], period: float, node: str
                     ) -> tuple[dict[str, Any], Robot, ArmPlant]:
    """plant_sim's validated parameters from parameter files, its robot, and its arm stepped
    every `period` (a drive's servo cycle, a controller_manager's update period: as many
    sub-steps per step as plant_sim's sub-step length gives, at least one). For the
    processes that simulate an arm behind a real transport (the drive emulator, the
    ros2_control stand-in); the returned parameters keep plant_sim's own sample time."""
    raw = cfg.for_node(cfg.load(files), "plant_sim")
    declared = {param.name for param in SCHEMAS["plant_sim"]} | set(plant_extra_keys(raw))
    p = validate_plant({**{k: v for k, v in raw.items() if k in declared}, "mode": "realtime"}, node)
    h = p["sample_time"] / p["substeps"]
    robot_, sim = plant({**p, "sample_time": period, "substeps": max(1, round(period / h))}, node)
    return p, robot_, sim


def computed_torque(p: Mapping[str, Any], nominal: ArmParams | Robot) -> ComputedTorqueController:
    """The centralized baseline on the nominal model (no payload, nominal friction)."""
    from sim_plant.model import ArmModel
    from sim_plant.robot import Robot

    nominal = Robot.from_arm(nominal) if isinstance(nominal, ArmParams) else nominal
    n = nominal.n
    for key in ("kp", "kd", "tau_max"):
        if len(p[key]) != n:
            raise ValueError(f"computed_torque_controller: parameter {key}: {p[key]} needs {n} entries")
    model = ArmModel.from_robot(nominal)
    fv = nominal.array("viscous_friction").tolist() if p["friction_compensation"] else [0.0] * n
    fc = nominal.array("coulomb_friction").tolist() if p["friction_compensation"] else [0.0] * n
    # the joint controllers' plausibility rules, on the nominal robot's limits
    margins = guard_margins(p)
    inputs = [InputLimits(JointLimits(j.position_lower, j.position_upper, j.velocity_limit), **margins)
              for j in nominal.joints]
    return ComputedTorqueController(model, kp=p["kp"], kd=p["kd"], tau_max=p["tau_max"],
                                    viscous=fv, coulomb=fc, coulomb_velocity=p["coulomb_velocity"],
                                    velocity_source=p["velocity_source"], sample_time=p["sample_time"],
                                    resume_blend_time=p["resume_blend_time"], inputs=inputs)


def _given(values: Mapping[str, Any], kind: str) -> dict[str, Any]:
    """The values a node was given: it sees every schema default as given, and those mean
    "not given" here."""
    defaults = {p.name: p.default for p in SCHEMAS[kind]}
    return {k: v for k, v in values.items() if k not in defaults or v != defaults[k]}


def _urdf_joints(given: Mapping[str, Any], loaded: Robot, node: str) -> list[str]:
    """A URDF robot's controlled joints; ValueError if the parameters name other ones."""
    names = list(loaded.joint_names)
    if "joints" in given and list(given["joints"]) != names:
        raise ValueError(f"{node}: parameter joints = {list(given['joints'])}: the URDF's controlled "
                         f"joints are {names} (leave joints out for a URDF robot)")
    return names


def validate_plant(values: Mapping[str, Any], node: str = "plant_sim") -> dict[str, Any]:
    """The schema with the robot's per-joint keys; for a URDF robot also the robot itself:
    `joints` becomes its controlled joints, and the initial state defaults to its home."""
    result = validate("plant_sim", values, node=node, extra_keys=plant_extra_keys(values), rules=False)
    if is_urdf_overlay(result):
        loaded = robot(result, node)
        given = _given(values, "plant_sim")
        names = _urdf_joints(given, loaded, node)
        result["joints"] = names
        for key, default in (("initial_positions", list(loaded.home_positions)),
                             ("initial_velocities", [0.0] * loaded.n)):
            if key not in given:
                result[key] = default
            elif len(result[key]) != loaded.n:
                raise ValueError(f"{node}: parameter {key} = {result[key]}: needs {loaded.n} entries, "
                                 f"one per joint of {', '.join(names)}")
    check_rules("plant_sim", result, node)  # once the joints are the robot's
    validate_bridge(result, node)
    return result


def validate_bridge(p: Mapping[str, Any], node: str) -> None:
    """That the safety layer can be built from a bridge's validated parameters (schema.BRIDGE;
    the schema's rules have checked them)."""
    try:
        safety_config(p, p["joints"], [1.0] * len(p["joints"]))
    except ValueError as error:
        raise ValueError(f"{node}: safety parameters: {error}") from None


def safety_config(p: Mapping[str, Any], joints: Sequence[str], effort_limits: Sequence[float],
                  robot: Robot | None = None, *, robot_limits: bool = True) -> SafetyConfig:
    """The safety layer's settings from a bridge's validated parameters (schema.BRIDGE) and
    the arm's joints and effort limits; soft limits not given are the robot's (its URDF's
    <limit> and <safety_controller>, and overlay), none without a robot or with robot_limits
    false (a real arm known by the parameter table, whose +-2 pi rad and 10 rad/s are the
    simulated arm's, not the real one's: its inertias only). With a robot, the
    damping gains are capped by M(q)^-1 over the joints' ranges (SafetyConfig.mobility): stable
    wherever a fault finds the arm, not only at home; the safety controller's by the inertias
    where the arm is, at every measurement (SafetyConfig.inertia_at)."""
    fraction = p["safety.damping_effort_fraction"]
    mobility: Any = ()
    inertia_at = None
    if robot is not None:
        from sim_plant.model import ArmModel

        model = ArmModel.from_robot(robot)   # the layer's own (its data is not the plant's)
        mobility = model.mobility_over(robot.array("position_lower"), robot.array("position_upper"),
                                       robot.home_positions)
        inertia_at = model.joint_inertia

    tightened: list[str] = []

    def limits(key: str, field: str, fallback: float, within: Callable[[float, float], float] | None = None
               ) -> list[float]:
        """The layer's `key`: given, or the robot's `field` (fallback without a robot). A soft
        limit given beyond the robot's own (`within` the tighter of the two) is the robot's: the
        arm's range and rated velocity are not the user's to widen; one line each, for the log."""
        own = robot.array(field).tolist() if robot is not None and robot_limits else None
        if not p[key]:
            return own if own is not None else [fallback]
        given = list(p[key])
        if own is None or within is None or len(given) not in (1, len(own)):   # a length SafetyConfig names
            return given
        given = given * len(own) if len(given) == 1 else given
        out = [within(g, o) for g, o in zip(given, own)]
        tightened.extend(f"{joint}: {key} {g:g} is beyond the robot's {field}; the layer keeps {o:g}"
                         for joint, g, o in zip(joints, given, out) if g != o)
        return out

    return SafetyConfig(
        joints=tuple(joints), effort_limit=tuple(effort_limits), sample_time=p["sample_time"],
        watchdog_periods=p["watchdog_periods"], watchdog_max_lag=p["watchdog_max_lag"],
        arm_periods=p["safety.arm_periods"], damping=p["safety.damping"],
        damping_limit=[fraction * limit for limit in effort_limits],
        still_velocity=p["safety.still_velocity"], still_periods=p["safety.still_periods"],
        brake_after=p["safety.brake_after"], estop_damping=p["safety.estop_damping"],
        position_min=limits("safety.position_min", "position_lower", -math.inf, max),
        position_max=limits("safety.position_max", "position_upper", math.inf, min),
        velocity_max=limits("safety.velocity_max", "velocity_limit", math.inf, min),
        soft_lower_limit=limits("safety.soft_lower_limit", "soft_lower_limit", -math.inf),
        soft_upper_limit=limits("safety.soft_upper_limit", "soft_upper_limit", math.inf),
        k_position=limits("safety.k_position", "k_position", 0.0),
        k_velocity=limits("safety.k_velocity", "k_velocity", 0.0),
        torque_rate_limit=p["safety.torque_rate_limit"], chatter_window=p["safety.chatter_window"],
        chatter_share=p["safety.chatter_share"], chatter_reversals=p["safety.chatter_reversals"],
        chatter_variation=p["safety.chatter_variation"], unrenewed_share=p["safety.unrenewed_share"],
        mobility=mobility,
        inertia_at=inertia_at, tightened=tuple(tightened))


def simulated_bridge(p: Mapping[str, Any], node: str = "plant_sim") -> tuple[Robot, SimulatedArm, SafetyConfig]:
    """plant_sim's backend (the simulated arm behind its delay line, loop/backend.py) and
    its safety layer's settings."""
    from neural_block_control.loop.backend import SimulatedArm

    robot_, sim = plant(p, node)
    backend = SimulatedArm(sim, robot_.joint_names, robot_.array("effort_limit").tolist(),
                           actuation_delay=p["actuation_delay"], holding_brake=p["holding_brake"],
                           brake_engage_time=p["brake_engage_time"])
    try:
        safety = safety_config(p, backend.joints, backend.effort_limits, robot_)
    except ValueError as error:
        raise ValueError(f"{node}: safety parameters: {error}") from None
    return robot_, backend, safety


def urdf_path(name: str) -> Path:
    path = package_share() / "urdf" / name
    if not path.is_file():
        raise ValueError(f"urdf_file: {name!r} is not in {path.parent}")
    return path


def nominal_arm_from_urdf(name: str, gravity: float, joints: list[str] | tuple[str, ...]) -> ArmParams:
    """The nominal arm a model-based controller knows, read back from the URDF in urdf/
    (sim_plant.urdf.make_urdf's layout: link masses, centres of mass, inertias about the
    rotation axis, lengths from the joint and tip origins, friction and effort limits from
    the joints). The computed-torque node has no access to the plant's parameter table, only
    to the robot description, as on a real robot. Encoder counts are not in a URDF (and
    unused by the controller): 1."""
    import xml.etree.ElementTree as ET

    from sim_plant.params import LinkParams

    path = urdf_path(name)
    try:
        root = ET.parse(path).getroot()
        links = {link.get("name"): link for link in root.findall("link")}
        by_joint = {joint.get("name"): joint for joint in root.findall("joint")}
        tip = next(j for j in root.findall("joint") if j.get("type") == "fixed")
        params = []
        for index, joint_name in enumerate(joints):
            joint = by_joint[joint_name]
            link = links[joint.find("child").get("link")]
            inertial = link.find("inertial")
            if index + 1 < len(joints):
                end = by_joint[joints[index + 1]]
            else:
                end = tip
            length = -float(end.find("origin").get("xyz").split()[2])
            dynamics, limit = joint.find("dynamics"), joint.find("limit")
            params.append(LinkParams(
                mass=float(inertial.find("mass").get("value")),
                length=length,
                com=-float(inertial.find("origin").get("xyz").split()[2]),
                inertia=float(inertial.find("inertia").get("iyy")),
                viscous_friction=float(dynamics.get("damping")),
                coulomb_friction=float(dynamics.get("friction")),
                effort_limit=float(limit.get("effort")),
                encoder_counts=1))
    except (ET.ParseError, KeyError, AttributeError, StopIteration, TypeError) as error:
        raise ValueError(f"urdf_file: {path} does not describe joints {list(joints)} in "
                         f"sim_plant.urdf's layout ({type(error).__name__}: {error})") from None
    return ArmParams(joints=tuple(joints), links=tuple(params), gravity=gravity, urdf_file=name)


def effort_limit_keys(joints: Sequence[str]) -> dict[str, Param]:
    """The robot-table keys a bridge to hardware reads: `<joint>.effort_limit`."""
    return per_joint(joints, [p for p in ROBOT_TABLE if p.name == "effort_limit"])


def _bridge_joints(values: Mapping[str, Any]) -> list[str]:
    joints = values.get("joints", ["shoulder", "elbow"])
    return list(joints) if isinstance(joints, (list, tuple)) else []


def is_whole_table(values: Mapping[str, Any]) -> bool:
    """Whether parameters give the 2-DOF parameter table whole: every key of schema.ROBOT_TABLE
    for each of two joints (config/robots/itl_2dof.yaml), not only the effort limits."""
    joints = _bridge_joints(values)
    return len(joints) == 2 and all(f"{j}.{p.name}" in values for j in joints for p in ROBOT_TABLE)


#: the 2-DOF table's keys that make it a model of the arm (the rest: friction, limits, counts)
TABLE_MODEL_KEYS = ("mass", "length", "com", "inertia")


def partial_table(values: Mapping[str, Any]) -> str:
    """What is wrong where a bridge's parameters give part of the 2-DOF table's model of the
    arm (a link's mass, length, centre of mass or inertia) but not the whole table, which
    hardware_robot would then ignore (no model: the safety layer's gains and the
    conformance kit's directions and scale rules go without one); "" where they give all
    of it or none of its model."""
    joints = _bridge_joints(values)
    model_keys = {f"{j}.{m}" for j in joints for m in TABLE_MODEL_KEYS}
    given = [k for k in values if k in model_keys]
    if not given or is_whole_table(values):
        return ""
    if len(joints) != 2:
        return (f"{', '.join(given)}: the parameter table models a 2-joint arm, these joints are {joints} "
                "(give the arm's URDF: urdf_path or robot_description)")
    missing = [f"{j}.{p.name}" for j in joints for p in ROBOT_TABLE if f"{j}.{p.name}" not in values]
    return (f"{', '.join(given)} given, {', '.join(missing)} not: the bridge's model of the arm is the whole "
            "2-DOF table (config/robots/itl_2dof.yaml) or none, and a part of it would be ignored")


def hardware_bridge_keys(values: Mapping[str, Any]) -> dict[str, Param]:
    """The per-joint keys a bridge to hardware takes besides its schema: with a URDF
    (urdf_path or robot_description), the overlay's for each of its joints (schema.JOINT_OVERLAY),
    as plant_sim takes them; else the 2-DOF parameter table's of its `joints`, of which it needs
    `<joint>.effort_limit` (and the rest, if given whole, for the arm's inertias)."""
    if is_urdf_overlay(values):
        return plant_extra_keys(values)
    return per_joint(_bridge_joints(values), ROBOT_TABLE)


def hardware_robot(p: Mapping[str, Any], node: str) -> Robot | None:
    """The robot a bridge to hardware knows, for its limits, its safety controller and the
    inertias its velocity gains are capped on: from its URDF, or from the whole 2-DOF parameter
    table (its masses and inertias; gravity does not enter the inertias); None with neither,
    its limits are then its parameters alone."""
    if is_urdf_overlay(p):
        return robot(p, node)
    if is_whole_table(p):
        return robot(_table(p), node)
    return None


def _table(p: Mapping[str, Any]) -> dict[str, Any]:
    """A bridge's parameters as the 2-DOF table's (sim_plant.params.ArmParams): a bridge has no
    gravity, which the inertias do not depend on."""
    return {"gravity": 9.81, **p}


def hardware_safety_config(p: Mapping[str, Any], joints: Sequence[str], effort_limits: Sequence[float],
                           node: str) -> SafetyConfig:
    """A bridge to hardware's safety layer: with a URDF its limits, safety controller and
    inertias, as plant_sim's; with the whole parameter table its inertias (its ranges are the
    simulated arm's); else its parameters alone."""
    return safety_config(p, joints, effort_limits, hardware_robot(p, node), robot_limits=is_urdf_overlay(p))


def validate_hardware_bridge(values: Mapping[str, Any], node: str, kind: str) -> dict[str, Any]:
    """A bridge to hardware (schema.UDP_BRIDGE, ROS2_CONTROL_BRIDGE): its schema, the
    bridge's rules (validate_bridge) and a finite effort limit > 0 for every joint. With a
    URDF, `joints` becomes its controlled joints and each effort limit its `<limit effort>`
    (or the overlay's `<joint>.effort_limit`), as for plant_sim."""
    result = validate(kind, values, node=node, extra_keys=hardware_bridge_keys(values), rules=False)
    if is_urdf_overlay(result):
        loaded = robot(result, node)
        result["joints"] = _urdf_joints(_given(values, kind), loaded, node)
        result.update({f"{j.name}.effort_limit": j.effort_limit for j in loaded.joints})
    elif is_whole_table(result):
        arm(_table(result), node)   # the table's own rules, before anything starts (its model: hardware_robot)
    elif wrong := partial_table(result):
        raise ValueError(f"{node}: {wrong}")
    check_rules(kind, result, node)  # once the joints are the robot's
    for key in effort_limit_keys(result["joints"]):
        value = result.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < float(value) < math.inf:
            raise ValueError(f"{node}: parameter {key} = {value!r}: the joint's effort limit (N m), a finite number > 0 "
                             "(from the robot table, e.g. config/robots/itl_2dof.yaml)")
        result[key] = float(value)
    validate_bridge(result, node)
    return result
