"""Closed-form rigid-body model of the 2-DOF arm in the base parameters th1..th5.

docs/method.md, "The plant": M(q) ddq + C(q, dq) dq + g(q) + fv dq + fc sign(dq) = tau, with

    M11 = th1 + 2 th2 cos q2,  M12 = M21 = th3 + th2 cos q2,  M22 = th3,
    C   = th2 sin q2 [[-dq2, -(dq1 + dq2)], [dq1, 0]]   (Christoffel form: Mdot - 2C is skew),
    g1  = th4 sin q1 + th5 sin(q1 + q2),  g2 = th5 sin(q1 + q2),

q = 0 hanging straight down. Friction is not part of these terms (see sim_plant.plant). This is
the reference the Pinocchio model is tested against and the plant's "closed_form" dynamics.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Theta = Sequence[float]  # (th1, th2, th3, th4, th5), e.g. ArmParams.theta()


def mass_matrix(th: Theta, q: Sequence[float]) -> np.ndarray:
    """Inertia matrix M(q) (2x2, symmetric positive definite)."""
    c2 = math.cos(q[1])
    m12 = th[2] + th[1] * c2
    return np.array([[th[0] + 2.0 * th[1] * c2, m12], [m12, th[2]]])


def coriolis_matrix(th: Theta, q: Sequence[float], dq: Sequence[float]) -> np.ndarray:
    """Coriolis/centrifugal matrix C(q, dq) in the Christoffel form of docs/method.md, "The plant"."""
    h = th[1] * math.sin(q[1])
    return np.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0]])


def gravity_vector(th: Theta, q: Sequence[float]) -> np.ndarray:
    """Gravity torques g(q) = dV/dq (what the motors must supply to hold the arm still)."""
    s12 = math.sin(q[0] + q[1])
    return np.array([th[3] * math.sin(q[0]) + th[4] * s12, th[4] * s12])


def forward_dynamics(
    th: Theta, q: Sequence[float], dq: Sequence[float], tau: Sequence[float]
) -> np.ndarray:
    """ddq = M(q)^-1 (tau - C(q, dq) dq - g(q)), frictionless."""
    rhs = np.asarray(tau, dtype=float) - coriolis_matrix(th, q, dq) @ np.asarray(dq, dtype=float)
    return np.linalg.solve(mass_matrix(th, q), rhs - gravity_vector(th, q))


def potential_energy(th: Theta, q: Sequence[float]) -> float:
    """V(q) = th4 (1 - cos q1) + th5 (1 - cos(q1 + q2)), zero hanging down; g = dV/dq."""
    return th[3] * (1.0 - math.cos(q[0])) + th[4] * (1.0 - math.cos(q[0] + q[1]))


def total_energy(th: Theta, q: Sequence[float], dq: Sequence[float]) -> float:
    """Kinetic plus potential energy, 0.5 dq' M(q) dq + V(q): conserved without friction and torque."""
    v = np.asarray(dq, dtype=float)
    return 0.5 * float(v @ mass_matrix(th, q) @ v) + potential_energy(th, q)
