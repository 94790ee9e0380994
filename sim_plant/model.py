"""Pinocchio model of the arm: the 2-DOF arm's generated URDF (docs/method.md, "The plant"), or any
arm's URDF through sim_plant.robot.

The simulator integrates this model; tests check it against sim_plant.closed_form (M, C, g to
1e-9). Friction is not in the URDF dynamics Pinocchio uses: the plant adds it as a joint torque.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from sim_plant.params import ArmParams
from sim_plant.robot import Robot
from sim_plant.urdf import make_urdf


def _symmetric(upper: np.ndarray) -> np.ndarray:
    """Pinocchio fills only the upper triangle of M and M^-1; return the full symmetric copy."""
    return np.triu(upper) + np.triu(upper, 1).T


class ArmModel:
    """Rigid-body dynamics of the arm: tau = M(q) ddq + C(q, dq) dq + g(q) (no friction)."""

    def __init__(self, urdf_xml: str | pin.Model, *, gravity: float,
                 joints: Sequence[str] = ("shoulder", "elbow")):
        """Parse `urdf_xml` (fixed base; or take a built model) and set gravity to (0, 0,
        -gravity) m/s^2.

        Raises ValueError when the model's joints are not exactly `joints`, in this order,
        each with one configuration and one velocity coordinate (revolute).
        """
        self.model: pin.Model = (urdf_xml if isinstance(urdf_xml, pin.Model)
                                 else pin.buildModelFromXML(urdf_xml))
        names = tuple(self.model.names)[1:]  # names[0] is "universe"
        if names != tuple(joints) or self.model.nq != len(joints) or self.model.nv != len(joints):
            raise ValueError(
                f"URDF joints {names} (nq={self.model.nq}, nv={self.model.nv}): "
                f"must be the revolute joints {tuple(joints)}"
            )
        self.model.gravity.linear = np.array([0.0, 0.0, -float(gravity)])
        self.data: pin.Data = self.model.createData()
        self.joints = tuple(joints)

    @classmethod
    def from_params(cls, arm: ArmParams, payload_mass: float = 0.0) -> ArmModel:
        """The model of make_urdf(arm, payload_mass) with arm.gravity."""
        return cls(make_urdf(arm, payload_mass), gravity=arm.gravity, joints=arm.joints)

    @classmethod
    def from_robot(cls, robot: Robot, payload_mass: float = 0.0) -> ArmModel:
        """The model of any arm (locked joints folded in, payload at its frame)."""
        return cls(robot.build_model(payload_mass), gravity=robot.gravity, joints=robot.joint_names)

    @property
    def n(self) -> int:
        return len(self.joints)

    def mass_matrix(self, q: Sequence[float]) -> np.ndarray:
        """M(q), n x n symmetric (CRBA)."""
        return _symmetric(pin.crba(self.model, self.data, np.asarray(q, dtype=float)))

    def coriolis_matrix(self, q: Sequence[float], dq: Sequence[float]) -> np.ndarray:
        """C(q, dq) as Pinocchio computes it (Christoffel form, Mdot - 2C skew-symmetric)."""
        qa, va = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
        return pin.computeCoriolisMatrix(self.model, self.data, qa, va).copy()

    def gravity(self, q: Sequence[float]) -> np.ndarray:
        """Generalised gravity g(q)."""
        return pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, dtype=float)).copy()

    def gravity_derivative(self, q: Sequence[float]) -> np.ndarray:
        """dg/dq (n x n, row i: joint i's gravity torque): how the posture changes what gravity
        asks of each joint."""
        return pin.computeGeneralizedGravityDerivatives(self.model, self.data, np.asarray(q, dtype=float)).copy()

    def rnea(self, q: Sequence[float], dq: Sequence[float], ddq: Sequence[float]) -> np.ndarray:
        """Inverse dynamics: tau = M ddq + C dq + g (no friction)."""
        return pin.rnea(
            self.model, self.data, np.asarray(q, dtype=float), np.asarray(dq, dtype=float),
            np.asarray(ddq, dtype=float),
        ).copy()

    def aba(self, q: Sequence[float], dq: Sequence[float], tau: Sequence[float]) -> np.ndarray:
        """Forward dynamics: ddq = M^-1 (tau - C dq - g) (no friction)."""
        return pin.aba(
            self.model, self.data, np.asarray(q, dtype=float), np.asarray(dq, dtype=float),
            np.asarray(tau, dtype=float),
        ).copy()

    def joint_inertia(self, q: Sequence[float]) -> np.ndarray:
        """Each joint's inertia at posture q with the others free, 1 / (M(q)^-1)_ii (kg m^2):
        what a torque on that joint alone accelerates."""
        return 1.0 / np.diag(pin.computeMinverse(self.model, self.data, np.asarray(q, dtype=float)))

    def mobility_over(self, lower: Sequence[float], upper: Sequence[float], home: Sequence[float],
                      count: int = 256, seed: int = 0) -> np.ndarray:
        """M(q)^-1 at `home` and at `count` postures drawn uniformly (a fixed seed) from the
        joints' ranges, shape (count + 1, n, n): what a gain that must be stable wherever the
        arm can be is checked against (loop/safety.py SafetyConfig.mobility). A joint's
        effective inertia 1 / (M^-1)_ii varies over the workspace (the Panda's third joint
        0.018-0.54 kg m^2), so one posture says little. M is 2 pi periodic in every angle: a
        range unbounded or wider than a turn is taken as the turn about home."""
        home_ = np.asarray(home, dtype=float)
        lo = np.maximum(np.asarray(lower, dtype=float), home_ - np.pi)
        hi = np.minimum(np.asarray(upper, dtype=float), home_ + np.pi)
        rng = np.random.default_rng(seed)
        postures = [home_, *rng.uniform(lo, hi, size=(count, len(home_)))]  # row by row, as drawn one at a time
        upper_ = np.array([pin.computeMinverse(self.model, self.data, q) for q in postures])
        return np.triu(upper_) + np.swapaxes(np.triu(upper_, 1), -1, -2)   # _symmetric, stacked
