"""Any fixed-base arm from its URDF: joints, limits, friction and the Pinocchio model the plant
integrates (docs/robots.md).

A URDF gives the rigid-body dynamics (masses, inertias, frames), each joint's effort, velocity
and position limits and `<dynamics damping friction>` (viscous and Coulomb friction). What a
URDF lacks comes from an overlay: the flattened `plant_sim` parameters of a file in
config/robots/ (`<joint>.coulomb_friction`, `<joint>.encoder_counts`, `locked_joints`, ...; the
keys are OVERLAY_KEYS and JOINT_KEYS below). Joints that do not take part (grippers, fingers)
are locked by name: Pinocchio's reduced model (buildReducedModel) folds their bodies into their
parents at a fixed position.

Every controlled joint must have one configuration and one velocity coordinate (revolute with
limits, prismatic): a continuous joint (nq = 2, nv = 1), a spherical or floating one is refused
with the joint's name and what to do. This module imports neither rclpy nor the rest of the
project.
"""
from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from sim_plant.params import ArmParams
from sim_plant.urdf import POSITION_LIMIT as _URDF_POSITION
from sim_plant.urdf import VELOCITY_LIMIT as _URDF_VELOCITY
from sim_plant.urdf import make_urdf

#: per-joint overlay keys (`<joint>.<key>`); each replaces what the URDF says
JOINT_KEYS: tuple[str, ...] = (
    "viscous_friction",   # N m s/rad (URDF <dynamics damping>)
    "coulomb_friction",   # N m (URDF <dynamics friction>)
    "effort_limit",       # N m (URDF <limit effort>)
    "velocity_limit",     # rad/s (URDF <limit velocity>)
    "position_lower",     # rad (URDF <limit lower>)
    "position_upper",     # rad (URDF <limit upper>)
    "encoder_counts",     # counts per revolution (not in a URDF)
    "soft_lower_limit",   # rad (URDF <safety_controller soft_lower_limit>)
    "soft_upper_limit",   # rad (<safety_controller soft_upper_limit>)
    "k_position",         # 1/s (<safety_controller k_position>; 0: no soft position limits)
    "k_velocity",         # N m s/rad (<safety_controller k_velocity>; 0: no safety controller)
)
#: robot-wide overlay keys
OVERLAY_KEYS: tuple[str, ...] = (
    "urdf_path", "robot_description", "robot_name", "gravity", "locked_joints",
    "locked_positions", "payload_frame", "home_positions",
)
DEFAULT_ENCODER_COUNTS = 1 << 20  # a 20-bit absolute encoder, when the overlay gives none
DEFAULT_GRAVITY = 9.81


@dataclass(frozen=True)
class JointSpec:
    """One controlled joint: SI units (rad or m), limits as the actuator and the URDF give
    them (inf where there is none), friction as the plant applies it. The last four are the
    URDF's `<safety_controller>`, which the safety layer applies (docs/hardware_bridge.md,
    "Safety layer"); a joint without one has k_velocity 0: none."""

    name: str
    effort_limit: float
    velocity_limit: float
    position_lower: float
    position_upper: float
    viscous_friction: float
    coulomb_friction: float
    encoder_counts: int
    prismatic: bool = False
    soft_lower_limit: float = -math.inf
    soft_upper_limit: float = math.inf
    k_position: float = 0.0
    k_velocity: float = 0.0

    def __post_init__(self) -> None:
        where = f"joint {self.name!r}: "
        if not (math.isfinite(self.effort_limit) and self.effort_limit > 0.0):
            raise ValueError(f"{where}effort_limit = {self.effort_limit!r}: must be a finite number > 0 "
                             f"(the URDF's <limit effort> is missing or 0: give {self.name}.effort_limit "
                             "in the robot's overlay)")
        if not self.velocity_limit > 0.0:
            raise ValueError(f"{where}velocity_limit = {self.velocity_limit!r}: must be > 0 "
                             f"(give {self.name}.velocity_limit in the overlay)")
        if not self.position_lower < self.position_upper:
            raise ValueError(f"{where}position limits [{self.position_lower!r}, {self.position_upper!r}]: "
                             "the lower must be below the upper")
        for key in ("viscous_friction", "coulomb_friction"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{where}{key} = {value!r}: must be a finite number >= 0")
        if isinstance(self.encoder_counts, bool) or not isinstance(self.encoder_counts, int) \
                or self.encoder_counts <= 0:
            raise ValueError(f"{where}encoder_counts = {self.encoder_counts!r}: must be an integer > 0")
        for key in ("k_position", "k_velocity"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{where}{key} = {value!r}: must be a finite number >= 0 (0: off)")
        if self.k_position > 0.0 and not self.soft_lower_limit < self.soft_upper_limit:
            raise ValueError(f"{where}<safety_controller> soft limits [{self.soft_lower_limit!r}, "
                             f"{self.soft_upper_limit!r}] with k_position {self.k_position!r}: the lower must be "
                             f"below the upper (give {self.name}.soft_lower_limit and .soft_upper_limit in the "
                             f"overlay, or {self.name}.k_position: 0)")

    @property
    def resolution(self) -> float:
        """One encoder count in rad (2 pi / counts)."""
        return 2.0 * math.pi / self.encoder_counts


@dataclass(frozen=True, eq=False)
class Robot:
    """A fixed-base arm: the URDF text, the joints that are controlled (in Pinocchio's order,
    base to tip), the locked ones and their positions, gravity (m/s^2 along -z) and the frame
    a payload is attached to; `home` is the posture experiments start from (zero where the
    overlay gives none). `arm` is set when the URDF was generated from the 2-DOF
    parameter table (sim_plant.params): the plant then keeps that table's exact path
    (closed-form dynamics, the payload lumped into link 2)."""

    name: str
    urdf_xml: str
    joints: tuple[JointSpec, ...]
    gravity: float = DEFAULT_GRAVITY
    locked: tuple[tuple[str, float], ...] = ()
    payload_frame: str = ""
    home: tuple[float, ...] = ()
    source: str = ""
    arm: ArmParams | None = field(default=None, repr=False)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def n(self) -> int:
        return len(self.joints)

    @property
    def home_positions(self) -> tuple[float, ...]:
        return self.home or (0.0,) * self.n

    def array(self, key: str) -> np.ndarray:
        """One JointSpec field of every joint, e.g. robot.array("effort_limit")."""
        return np.array([float(getattr(j, key)) for j in self.joints])

    def build_model(self, payload_mass: float = 0.0) -> pin.Model:
        """The Pinocchio model of the controlled joints (locked ones folded in), gravity set,
        and a point mass `payload_mass` (kg) at the origin of `payload_frame`."""
        if self.arm is not None:
            model = pin.buildModelFromXML(make_urdf(self.arm, payload_mass))
        else:
            model = _reduced(pin.buildModelFromXML(self.urdf_xml), dict(self.locked))
            if payload_mass:
                _add_point_mass(model, self.payload_frame, payload_mass)
        model.gravity.linear = np.array([0.0, 0.0, -float(self.gravity)])
        names = tuple(model.names)[1:]
        if names != self.joint_names:
            raise ValueError(f"{self.name}: the model's joints {names} differ from {self.joint_names}")
        return model

    def with_joints(self, **changes: Mapping[str, float]) -> Robot:
        """A copy with some JointSpec fields changed per joint: with_joints(coulomb_friction=
        {"elbow": 2.0})."""
        joints = []
        for joint in self.joints:
            values = {key: by_name[joint.name] for key, by_name in changes.items() if joint.name in by_name}
            joints.append(replace(joint, **values) if values else joint)
        return replace(self, joints=tuple(joints))

    @classmethod
    def from_arm(cls, arm: ArmParams) -> Robot:
        """The 2-DOF arm of the parameter table, through the URDF generated from it."""
        joints = tuple(
            JointSpec(name=name, effort_limit=link.effort_limit, velocity_limit=_URDF_VELOCITY,
                      position_lower=-_URDF_POSITION, position_upper=_URDF_POSITION,
                      viscous_friction=link.viscous_friction, coulomb_friction=link.coulomb_friction,
                      encoder_counts=link.encoder_counts)
            for name, link in zip(arm.joints, arm.links))
        return cls(name=Path(arm.urdf_file).stem or "arm", urdf_xml=make_urdf(arm), joints=joints,
                   gravity=arm.gravity, payload_frame="tip_link", source="parameter table", arm=arm)


def _safety_controllers(text: str) -> dict[str, dict[str, float]]:
    """Each joint's `<safety_controller>` of a URDF, with the URDF's defaults for an absent
    attribute (soft limits and k_position 0; k_velocity is required). Pinocchio does not read
    it."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text)
    except ET.ParseError as error:   # Pinocchio read it: its soft limits must not be lost unsaid
        raise ValueError(f"the URDF's <safety_controller> elements cannot be read: {error}") from None
    found = {}
    for joint in root.iter("joint"):
        element = joint.find("safety_controller")
        name = joint.get("name")
        if element is None or not name:
            continue
        values = {}
        for key, default in (("soft_lower_limit", "0"), ("soft_upper_limit", "0"), ("k_position", "0"),
                             ("k_velocity", None)):
            raw = element.get(key, default)
            try:
                values[key] = float(raw)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise ValueError(f"joint {name!r}: <safety_controller {key}={raw!r}>: must be a number"
                                 + (" (k_velocity is required)" if raw is None else "")) from None
        found[name] = values
    return found


def _reduced(model: pin.Model, locked: Mapping[str, float]) -> pin.Model:
    """`model` with the joints of `locked` fixed at their given positions."""
    if not locked:
        return model
    q = pin.neutral(model)
    ids = []
    for name, value in locked.items():
        jid = model.getJointId(name)
        joint = model.joints[jid]
        q[joint.idx_q] = value
        ids.append(jid)
    return pin.buildReducedModel(model, ids, q)


def _add_point_mass(model: pin.Model, frame: str, mass: float) -> None:
    """Add a point mass at the origin of `frame` to the body that carries it."""
    if not model.existFrame(frame):
        raise ValueError(f"payload_frame = {frame!r}: no such frame in the model "
                         f"(frames: {', '.join(f.name for f in model.frames)})")
    f = model.frames[model.getFrameId(frame)]
    point = pin.Inertia(float(mass), np.zeros(3), np.zeros((3, 3)))
    model.inertias[f.parentJoint] = model.inertias[f.parentJoint] + f.placement.act(point)


def resolve_package_uri(uri: str) -> Path:
    """A `package://<package>/<path>` URI (as URDFs and ROS launch files write them) to a file:
    searched in <prefix>/share/<package> for every prefix of AMENT_PREFIX_PATH, the Python
    environment and its cmeel prefix (where example-robot-data installs). Plain paths pass."""
    if not uri.startswith("package://"):
        return Path(uri)
    package, _, rest = uri[len("package://"):].partition("/")
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    for entry in sys.path:  # site-packages/cmeel.prefix
        if entry.endswith("site-packages"):
            prefixes.append(os.path.join(entry, "cmeel.prefix"))
    for prefix in prefixes:
        candidate = Path(prefix) / "share" / package / rest
        if candidate.is_file():
            return candidate
    hint = " (pip install example-robot-data)" if package == "example-robot-data" else ""
    raise ValueError(f"urdf_path = {uri!r}: no share/{package}/{rest} under {', '.join(prefixes)}{hint}")


def _number(key: str, value: Any, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value < 0.0 or (positive and value == 0.0):
        raise ValueError(f"{key} = {value!r}: must be a finite number {'>' if positive else '>='} 0")
    return float(value)


def _names(key: str, value: Any) -> list[str]:
    if isinstance(value, str) or not isinstance(value, Sequence) \
            or not all(isinstance(v, str) and v for v in value):
        raise ValueError(f"{key} = {value!r}: must be a list of joint names")
    return list(value)


def _controlled(model: pin.Model, locked: Sequence[str]) -> list[int]:
    """Joint ids of the controlled joints; ValueError for a joint that cannot be one."""
    out = []
    for jid in range(1, model.njoints):
        name, joint = model.names[jid], model.joints[jid]
        if name in locked:
            continue
        if joint.nq != 1 or joint.nv != 1:
            kind = joint.shortname()
            what = ("a continuous joint (Pinocchio stores cos/sin: nq = 2, nv = 1): give it "
                    "<limit lower upper> and type 'revolute' in the URDF" if joint.nq == 2 and joint.nv == 1
                    else f"not a 1-DOF joint (nq = {joint.nq}, nv = {joint.nv})")
            raise ValueError(f"joint {name!r} ({kind}) is {what}, or lock it with "
                             f"locked_joints: [{name}]; only revolute and prismatic joints can be controlled")
        out.append(jid)
    return out


def load_robot(overlay: Mapping[str, Any], *, base_dir: Path | None = None) -> Robot:
    """A Robot from the flattened overlay parameters: `robot_description` (URDF text, as ROS
    nodes take it) or `urdf_path` (a file; relative to `base_dir`; or package://...), then the
    keys of OVERLAY_KEYS and `<joint>.<key>` for JOINT_KEYS. Every error names the key."""
    text = overlay.get("robot_description") or ""
    path_text = overlay.get("urdf_path") or ""
    if not isinstance(text, str) or not isinstance(path_text, str):
        raise ValueError("robot_description and urdf_path must be strings")
    if text and path_text:
        raise ValueError("give either robot_description (URDF text) or urdf_path, not both")
    if path_text:
        path = resolve_package_uri(path_text)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        if not path.is_file():
            raise ValueError(f"urdf_path = {path_text!r}: {path} is not a file")
        text, source = path.read_text(), str(path)
    elif text:
        source = "robot_description"
    else:
        raise ValueError("no robot: give urdf_path (a URDF file) or robot_description (URDF text)")
    try:
        full = pin.buildModelFromXML(text)
    except Exception as error:  # Pinocchio raises a plain ValueError/RuntimeError on bad XML
        raise ValueError(f"{source}: not a URDF Pinocchio can read ({error})") from None
    names = list(full.names)[1:]
    locked_names = _names("locked_joints", overlay.get("locked_joints", []))
    for name in locked_names:
        if name not in names:
            raise ValueError(f"locked_joints: {name!r} is not a joint of {source} (joints: {', '.join(names)})")
    positions = overlay.get("locked_positions", [])
    if isinstance(positions, (int, float)) or not isinstance(positions, Sequence) \
            or len(positions) not in (0, len(locked_names)):
        raise ValueError(f"locked_positions = {positions!r}: one position per locked joint "
                         f"({len(locked_names)}), or none (each at 0 clipped into its limits)")
    ids = _controlled(full, locked_names)
    if not ids:
        raise ValueError(f"{source}: no joint left to control")
    locked = []
    for i, name in enumerate(locked_names):
        jid = full.getJointId(name)
        iq = full.joints[jid].idx_q
        lo, hi = float(full.lowerPositionLimit[iq]), float(full.upperPositionLimit[iq])
        value = float(positions[i]) if positions else (min(max(0.0, lo), hi) if lo < hi else 0.0)
        locked.append((name, value))
    joint_names = [full.names[jid] for jid in ids]
    for key in overlay:
        head, dot, tail = str(key).partition(".")
        if dot and head in names and (head in locked_names or tail not in JOINT_KEYS):
            why = "is locked" if head in locked_names else f"unknown key; one of {', '.join(JOINT_KEYS)}"
            raise ValueError(f"{key} = {overlay[key]!r}: {head} {why}")
    joints = []
    safety = _safety_controllers(text)
    for jid in ids:
        name, joint = full.names[jid], full.joints[jid]
        iv, iq = joint.idx_v, joint.idx_q
        lo, hi = float(full.lowerPositionLimit[iq]), float(full.upperPositionLimit[iq])
        if not lo < hi:  # <limit lower="0" upper="0"> or none: no position limit
            lo, hi = -math.inf, math.inf
        urdf = {"viscous_friction": float(full.damping[iv]), "coulomb_friction": float(full.friction[iv]),
                "effort_limit": float(full.effortLimit[iv]), "velocity_limit": float(full.velocityLimit[iv]),
                "position_lower": lo, "position_upper": hi, **safety.get(name, {})}
        if not urdf["velocity_limit"] > 0.0:
            urdf["velocity_limit"] = math.inf
        values: dict[str, Any] = {}
        for key in JOINT_KEYS:
            full_key = f"{name}.{key}"
            if full_key not in overlay:
                if key in urdf or key == "encoder_counts":
                    values[key] = urdf.get(key, DEFAULT_ENCODER_COUNTS)
                continue
            value = overlay[full_key]
            if key == "encoder_counts":
                if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                    raise ValueError(f"{full_key} = {value!r}: must be an integer > 0 (counts per revolution)")
                values[key] = value
            elif key.startswith(("position_", "soft_")):
                if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
                    raise ValueError(f"{full_key} = {value!r}: must be a number (rad)")
                values[key] = float(value)
            else:
                values[key] = _number(full_key, value, positive=key in ("effort_limit", "velocity_limit"))
        prismatic = joint.shortname().startswith("JointModelP")  # PX, PY, PZ, PrismaticUnaligned
        joints.append(JointSpec(name=name, prismatic=prismatic, **values))
    gravity = _number("gravity", overlay.get("gravity", DEFAULT_GRAVITY))
    frame = overlay.get("payload_frame") or ""
    reduced = _reduced(full, dict(locked))
    if not frame:  # the last body frame: the tip of a serial arm
        bodies = [f.name for f in reduced.frames if f.type == pin.FrameType.BODY]
        frame = bodies[-1] if bodies else ""
    elif not reduced.existFrame(frame):
        raise ValueError(f"payload_frame = {frame!r}: no such frame in {source}")
    home = overlay.get("home_positions", [])
    if isinstance(home, (int, float)) or not isinstance(home, Sequence) or len(home) not in (0, len(joints)) \
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in home):
        raise ValueError(f"home_positions = {home!r}: one finite position per controlled joint "
                         f"({', '.join(joint_names)}), or none")
    if not home:  # zero, or the nearest limit where zero is outside the range
        home = [min(max(0.0, j.position_lower), j.position_upper) for j in joints]
    for j, x in zip(joints, home):
        if not j.position_lower <= x <= j.position_upper:
            raise ValueError(f"home_positions: {j.name} = {x!r} is outside its limits "
                             f"[{j.position_lower}, {j.position_upper}]")
    name = overlay.get("robot_name") or full.name or "robot"
    return Robot(name=str(name), urdf_xml=text, joints=tuple(joints), gravity=gravity,
                 locked=tuple(locked), payload_frame=frame, home=tuple(float(x) for x in home),
                 source=source)


