"""From validated parameters (params/schema.py) to the core objects. Shared by the ROS nodes and
the in-process runner so both build exactly the same controller from the same YAML."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

from neural_block_control.core.block_control import BlockGains
from neural_block_control.core.computed_torque import ComputedTorqueController
from neural_block_control.core.controllers import (
    JointController,
    NeuralBlockController,
    PIDController,
    PIDGains,
)
from neural_block_control.core.ekf import EKFSettings
from neural_block_control.core.identifier import IdentifierSettings
from neural_block_control.core.references import Reference, make_reference
from neural_block_control.core.regressor import Regressor
from neural_block_control.core.velocity import VelocityEstimator
from neural_block_control.loop.backend import SimulatedArm
from neural_block_control.loop.safety import SafetyConfig
from neural_block_control.params.files import package_share
from neural_block_control.params.schema import MAX_WATCHDOG_S, robot_keys, validate
from sim_plant.params import ArmParams
from sim_plant.plant import ArmPlant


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


def joint_controller(p: Mapping[str, Any], node: str = "joint_controller") -> JointController:
    """A validated joint_controller parameter set to its controller."""
    if not p["joint"]:
        raise ValueError(f"{node}: parameter joint is empty; it must name the joint to control")
    if p["controller_type"] == "pid":
        gains = PIDGains(kp=p["pid.kp"], ki=p["pid.ki"], kd=p["pid.kd"],
                         derivative_filter=p["pid.derivative_filter"],
                         antiwindup_time=p["pid.antiwindup_time"], tau_max=p["tau_max"])
        return PIDController(p["joint"], gains, p["sample_time"])
    ident, gains = _settings(p, node)
    velocity = VelocityEstimator(p["velocity_source"], p["sample_time"])
    return NeuralBlockController(p["joint"], ident, gains, velocity)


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


def plant(p: Mapping[str, Any], node: str = "plant_sim") -> tuple[ArmParams, ArmPlant]:
    """The simulated arm from validated plant_sim parameters (robot table included)."""
    params = arm(p, node)
    try:
        sim = ArmPlant(params, sample_time=p["sample_time"], substeps=p["substeps"],
                       payload_mass=p["payload_mass"], friction_scale=p["friction_scale"],
                       coulomb_model=p["coulomb_model"], coulomb_velocity=p["coulomb_velocity"],
                       quantize=p["quantize_encoders"], dynamics=p["dynamics"])
        sim.reset(p["initial_positions"], p["initial_velocities"])
    except ValueError as error:
        raise ValueError(f"{node}: {error}") from None
    return params, sim


def computed_torque(p: Mapping[str, Any], nominal: ArmParams) -> ComputedTorqueController:
    """The centralized baseline on the nominal model (no payload, nominal friction)."""
    from sim_plant.model import ArmModel

    n = len(nominal.joints)
    for key in ("kp", "kd", "tau_max"):
        if len(p[key]) != n:
            raise ValueError(f"computed_torque_controller: parameter {key}: {p[key]} needs {n} entries")
    model = ArmModel.from_params(nominal)
    fv = [link.viscous_friction for link in nominal.links] if p["friction_compensation"] else [0.0] * n
    fc = [link.coulomb_friction for link in nominal.links] if p["friction_compensation"] else [0.0] * n
    return ComputedTorqueController(model, kp=p["kp"], kd=p["kd"], tau_max=p["tau_max"],
                                    viscous=fv, coulomb=fc, coulomb_velocity=p["coulomb_velocity"],
                                    velocity_source=p["velocity_source"], sample_time=p["sample_time"])


def validate_plant(values: Mapping[str, Any], node: str = "plant_sim") -> dict[str, Any]:
    joints = values.get("joints", ["shoulder", "elbow"])
    if not isinstance(joints, (list, tuple)):
        joints = []
    result = validate("plant_sim", values, node=node, extra_keys=robot_keys(joints))
    if result["fault.drop_state_every"] and result["mode"] != "realtime":
        raise ValueError(f"{node}: parameter fault.drop_state_every = {result['fault.drop_state_every']}: "
                         "states are dropped in realtime only (lockstep would wait for their commands)")
    validate_bridge(result, node)
    return result


def validate_bridge(p: Mapping[str, Any], node: str) -> None:
    """What the schema's ranges cannot say about a bridge's parameters (schema.BRIDGE): the
    watchdog's span in seconds, and per-joint lists of one value or one per joint."""
    span = p["watchdog_periods"] * p["sample_time"]
    if span > MAX_WATCHDOG_S + 1e-12:
        raise ValueError(f"{node}: parameter watchdog_periods = {p['watchdog_periods']}: with sample_time "
                         f"{p['sample_time']} s that is {span:g} s without a command before damping; it must "
                         f"be at most {MAX_WATCHDOG_S} s ({int(MAX_WATCHDOG_S / p['sample_time'] + 1e-9)} periods)")
    try:
        safety_config(p, p["joints"], [1.0] * len(p["joints"]))
    except ValueError as error:
        raise ValueError(f"{node}: safety parameters: {error}") from None


def safety_config(p: Mapping[str, Any], joints: Sequence[str], effort_limits: Sequence[float]) -> SafetyConfig:
    """The safety layer's settings from a bridge's validated parameters (schema.BRIDGE) and
    the arm's joints and effort limits."""
    fraction = p["safety.damping_effort_fraction"]
    return SafetyConfig(
        joints=tuple(joints), effort_limit=tuple(effort_limits), sample_time=p["sample_time"],
        watchdog_periods=p["watchdog_periods"], damping=p["safety.damping"],
        damping_limit=[fraction * limit for limit in effort_limits],
        still_velocity=p["safety.still_velocity"], still_periods=p["safety.still_periods"],
        position_min=p["safety.position_min"], position_max=p["safety.position_max"],
        velocity_max=p["safety.velocity_max"], torque_rate_limit=p["safety.torque_rate_limit"])


def simulated_arm(p: Mapping[str, Any], node: str = "plant_sim") -> tuple[ArmParams, SimulatedArm]:
    """plant_sim's backend: the simulated arm behind its delay line (loop/backend.py)."""
    params, sim = plant(p, node)
    limits = [link.effort_limit for link in params.links]
    return params, SimulatedArm(sim, params.joints, limits, actuation_delay=p["actuation_delay"])


def validate_reference_generator(values: Mapping[str, Any], node: str = "reference_generator") -> dict[str, Any]:
    """The schema, and a window long enough for its period: published every M samples, it
    must cover the previews k..k+2 of every sample until the next one."""
    result = validate("reference_generator", values, node=node)
    points, period = result["preview_points"], result["publish_period"]
    if points < period + 3:
        raise ValueError(
            f"{node}: preview_points = {points} with publish_period = {period}: a window must "
            f"cover the previews k..k+2 of every sample until the next one, so preview_points "
            f"must be at least publish_period + 3 = {period + 3}")
    return result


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


def effort_limit_keys(joints: Sequence[str]) -> list[str]:
    """The robot-table keys a bridge to hardware reads: `<joint>.effort_limit`."""
    return [f"{joint}.effort_limit" for joint in joints]


def validate_hardware_bridge(values: Mapping[str, Any], node: str, kind: str) -> dict[str, Any]:
    """A bridge to hardware (schema.UDP_BRIDGE, ROS2_CONTROL_BRIDGE): its schema, the
    bridge's rules (validate_bridge) and a finite effort limit > 0 for every joint."""
    joints = values.get("joints", ["shoulder", "elbow"])
    joints = joints if isinstance(joints, (list, tuple)) else []
    result = validate(kind, values, node=node, extra_keys=effort_limit_keys(joints))
    for key in effort_limit_keys(result["joints"]):
        value = result.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < float(value) < math.inf:
            raise ValueError(f"{node}: parameter {key} = {value!r}: the joint's effort limit (N m), a finite number > 0 "
                             "(from the robot table, e.g. config/robots/itl_2dof.yaml)")
        result[key] = float(value)
    validate_bridge(result, node)
    return result
