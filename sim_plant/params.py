"""Physical parameters of the direct-drive 2-DOF arm (docs/method.md, "The plant").

The parameter table lives in config/robots/itl_2dof.yaml (ROS parameter-file form). This module
turns the *flattened* parameter dict ("gravity", "shoulder.mass", ...) into validated, frozen
dataclasses, computes the five base parameters th1..th5 of the closed-form model, and adds a
tip payload. It imports neither rclpy nor Pinocchio, so every layer can use it.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

# Per-link keys of the parameter table, in LinkParams field order.
LINK_KEYS: tuple[str, ...] = (
    "mass",
    "length",
    "com",
    "inertia",
    "viscous_friction",
    "coulomb_friction",
    "effort_limit",
    "encoder_counts",
)
DEFAULT_JOINTS: tuple[str, str] = ("shoulder", "elbow")
DEFAULT_URDF_FILE = "itl_2dof.urdf"

# What each per-link value must satisfy: (predicate, description for the error message).
_POSITIVE = (lambda x: x > 0.0, "a finite number > 0")
_NON_NEGATIVE = (lambda x: x >= 0.0, "a finite number >= 0")
_RULES: dict[str, tuple[Any, str]] = {
    "mass": _POSITIVE,
    "length": _POSITIVE,
    "com": _NON_NEGATIVE,  # plus com <= length, checked with the length
    "inertia": _POSITIVE,
    "viscous_friction": _NON_NEGATIVE,
    "coulomb_friction": _NON_NEGATIVE,
    "effort_limit": _POSITIVE,
}


def _number(key: str, value: Any, rule: tuple[Any, str]) -> float:
    """`value` as a float if it is a real (non-bool) finite number obeying `rule`, else ValueError."""
    ok, allowed = rule
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{key} = {value!r}: must be {allowed}")
    x = float(value)
    if not math.isfinite(x) or not ok(x):
        raise ValueError(f"{key} = {value!r}: must be {allowed}")
    return x


def _counts(key: str, value: Any) -> int:
    """Encoder counts per revolution: a positive integer (ROS INTEGER parameter)."""
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ValueError(f"{key} = {value!r}: must be an integer > 0 (counts per revolution)")
    return int(value)


@dataclass(frozen=True)
class LinkParams:
    """One link and its joint: SI units, com measured along the link from its joint axis,
    inertia about the centre of mass for the rotation axis, torque limit of the actuator."""

    mass: float
    length: float
    com: float
    inertia: float
    viscous_friction: float
    coulomb_friction: float
    effort_limit: float
    encoder_counts: int

    def __post_init__(self) -> None:
        self._validate("LinkParams.")

    def _validate(self, prefix: str) -> None:
        """Raise ValueError naming `prefix + field` for the first value that is not allowed."""
        for key, rule in _RULES.items():
            _number(prefix + key, getattr(self, key), rule)
        _counts(prefix + "encoder_counts", self.encoder_counts)
        if self.com > self.length:
            raise ValueError(
                f"{prefix}com = {self.com!r}: must be <= {prefix}length = {self.length!r} "
                "(the centre of mass lies on the link)"
            )


@dataclass(frozen=True, kw_only=True)
class ArmParams:
    """The vertical two-link arm: joint names (base to tip), one LinkParams per joint,
    gravity (m/s^2, >= 0) and the URDF file name (in urdf/) generated from this table.
    Keyword-only, so that `joints` can keep its default while coming first."""

    joints: tuple[str, ...] = DEFAULT_JOINTS
    links: tuple[LinkParams, ...]
    gravity: float
    urdf_file: str = DEFAULT_URDF_FILE

    def __post_init__(self) -> None:
        if len(self.joints) != 2 or len(set(self.joints)) != 2 or not all(
            isinstance(j, str) and j for j in self.joints
        ):
            raise ValueError(f"joints = {self.joints!r}: must be two distinct non-empty names")
        if len(self.links) != 2 or not all(isinstance(link, LinkParams) for link in self.links):
            raise ValueError(f"links = {self.links!r}: must be two LinkParams (one per joint)")
        _number("gravity", self.gravity, _NON_NEGATIVE)
        if not isinstance(self.urdf_file, str) or not self.urdf_file:
            raise ValueError(f"urdf_file = {self.urdf_file!r}: must be a non-empty file name")

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> ArmParams:
        """Build from the flattened ROS parameters of the plant (see config/robots/*.yaml).

        Required: "gravity" and, for each joint j, "j.<key>" for every key of LINK_KEYS.
        Optional: "joints" (default shoulder, elbow) and "urdf_file". Keys that belong to
        other concerns (robot_name, use_sim_time, ...) are ignored, but an unknown key under
        a joint prefix ("elbow.mas") is an error so that typos do not go unnoticed.
        Every error names the key, the value and what is allowed.
        """
        joints_value = params.get("joints", DEFAULT_JOINTS)
        if (
            isinstance(joints_value, str)
            or not isinstance(joints_value, Sequence)
            or len(joints_value) != 2
            or not all(isinstance(j, str) and j and "." not in j for j in joints_value)
            or joints_value[0] == joints_value[1]
        ):
            raise ValueError(
                f"joints = {joints_value!r}: must be a list of two distinct names without '.'"
            )
        joints = tuple(joints_value)
        for key in params:
            head, dot, tail = str(key).partition(".")
            if dot and head in joints and tail not in LINK_KEYS:
                raise ValueError(
                    f"{key} = {params[key]!r}: unknown link parameter; the key must be one of "
                    + ", ".join(f"{head}.{k}" for k in LINK_KEYS)
                )
        links = []
        for joint in joints:
            values: dict[str, Any] = {}
            for key in LINK_KEYS:
                full = f"{joint}.{key}"
                if full not in params:
                    raise ValueError(f"{full} is missing: required for every joint in {joints}")
                if key == "encoder_counts":
                    values[key] = _counts(full, params[full])
                else:
                    values[key] = _number(full, params[full], _RULES[key])
            if values["com"] > values["length"]:
                raise ValueError(
                    f"{joint}.com = {params[joint + '.com']!r}: must be <= "
                    f"{joint}.length = {params[joint + '.length']!r} (the centre of mass lies on the link)"
                )
            links.append(LinkParams(**values))
        if "gravity" not in params:
            raise ValueError("gravity is missing: required (m/s^2, a finite number >= 0)")
        gravity = _number("gravity", params["gravity"], _NON_NEGATIVE)
        urdf_file = params.get("urdf_file", DEFAULT_URDF_FILE)
        if not isinstance(urdf_file, str) or not urdf_file:
            raise ValueError(f"urdf_file = {urdf_file!r}: must be a non-empty file name")
        return cls(links=tuple(links), gravity=gravity, joints=joints, urdf_file=urdf_file)

    def theta(self) -> tuple[float, float, float, float, float]:
        """Base parameters th1..th5 of the closed-form model (docs/method.md, "The plant"):

        th1 = m1 lc1^2 + m2 (l1^2 + lc2^2) + I1 + I2,  th2 = m2 l1 lc2,  th3 = m2 lc2^2 + I2,
        th4 = (m1 lc1 + m2 l1) g,  th5 = m2 lc2 g.
        """
        l1, l2 = self.links
        g = self.gravity
        th1 = l1.mass * l1.com**2 + l2.mass * (l1.length**2 + l2.com**2) + l1.inertia + l2.inertia
        th2 = l2.mass * l1.length * l2.com
        th3 = l2.mass * l2.com**2 + l2.inertia
        th4 = (l1.mass * l1.com + l2.mass * l1.length) * g
        th5 = l2.mass * l2.com * g
        return (th1, th2, th3, th4, th5)

    def with_payload(self, mass: float) -> ArmParams:
        """The arm carrying a point mass `mass` (kg, >= 0) at the tip of link 2.

        Link 2 becomes the composite body: m2' = m2 + mp, lc2' = (m2 lc2 + mp l2) / m2',
        I2' = I2 + m2 (lc2 - lc2')^2 + mp (l2 - lc2')^2 (parallel-axis theorem about the new
        centre of mass). Hence th1 += mp (l1^2 + l2^2), th2 += mp l1 l2, th3 += mp l2^2,
        th4 += mp l1 g, th5 += mp l2 g. Frictions, limits and encoders are unchanged.
        """
        mp = _number("payload_mass", mass, _NON_NEGATIVE)
        if mp == 0.0:
            return self
        link = self.links[1]
        m2 = link.mass + mp
        lc2 = (link.mass * link.com + mp * link.length) / m2
        inertia = link.inertia + link.mass * (link.com - lc2) ** 2 + mp * (link.length - lc2) ** 2
        heavier = dataclasses.replace(link, mass=m2, com=min(lc2, link.length), inertia=inertia)
        return dataclasses.replace(self, links=(self.links[0], heavier))


def is_urdf_overlay(params: Mapping[str, Any]) -> bool:
    """Whether plant parameters describe a robot by URDF (else: the 2-DOF parameter table)."""
    return bool(params.get("urdf_path") or params.get("robot_description"))
