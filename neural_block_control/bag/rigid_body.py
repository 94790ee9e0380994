"""The arm's inertial parameters and friction from a recorded excitation run, given its
kinematics (`nbc tune --from-bag BAG --kinematics ARM`, docs/robots.md "With the arm's
kinematics").

A rigid arm's equation of motion is linear in its inertial parameters (per body: mass, first
moments, the six entries of the rotational inertia; Pinocchio's joint-torque regressor Y):

    u(k) = Y(q_m, v_m, a_k) pi + D v_m + F sign(v_m)        the rigid arm, with friction

over each sample k: a_k = (v(k+1) - v(k)) / T, the mean acceleration over the sample, answered
by u(k), the torque applied over it (what the state's `effort` echoes); v_m = (v(k) + v(k+1)) /
2 and q_m = q(k) + T/2 v_m, the sample's midpoint, where the mean acceleration is the
acceleration to second order (without a measured velocity, central differences of the
positions between two samples: _states). Y depends only on the kinematics (joint axes and placements,
gravity's direction): the URDF's masses, inertias and friction are not used (the model's
inertias are set to zero here, so nothing can read them). Least squares over every sample
where no joint is near a velocity reversal (within its stick band Coulomb friction holds it,
and no linear relation holds), each joint's equations weighted by the inverse of its residual
(a wrist's torques are a hundredth of a shoulder's); the minimum-norm solution, because only
the base parameters (combinations of pi) are identifiable. M(q) then follows at any posture,
column j = Y(q, 0, e_j) pi - Y(q, 0, 0) pi: not at the run's postures only, but at those of the
references the gains are for, as from the model.

The identifiable combinations are found as the rank of Y over random states (the structural
rank); a run that excites fewer of them is refused, with the count, instead of giving an M
that is wrong somewhere the run did not go.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin

from neural_block_control.bag.identify import read_joints

MIN_TIME = 0.5              # s: the start (the references' envelope still flat) is left out
REVERSAL_VELOCITY = 0.05    # rad/s: rows where a joint is slower than this, or reverses, are left out
RANK_TOLERANCE = 1e-9       # singular values below this share of the largest are not identified
STRUCTURAL_STATES = 400     # random states for the structural rank
WEIGHTING_PASSES = 2        # least squares, then again weighted by each joint's residual


def kinematic_model(model: pin.Model) -> pin.Model:
    """A copy of `model` with every body's inertia zero: its kinematics only."""
    out = pin.Model(model)
    for i in range(len(out.inertias)):
        out.inertias[i] = pin.Inertia.Zero()
    return out


def _rows(model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The regressor of one state, (n, parameters + 2 n): Y(q, v, a), then the viscous and the
    Coulomb friction's columns (diag(v), diag(sign v))."""
    Y = pin.computeJointTorqueRegressor(model, data, q, v, a)
    return np.hstack([Y, np.diag(v), np.diag(np.sign(v))])


def structural_rank(model: pin.Model, seed: int = 0) -> int:
    """How many combinations of the parameters (inertial and friction) any motion can identify:
    the rank of the regressor over random states."""
    rng = np.random.default_rng(seed)
    data = model.createData()
    n = model.nv
    stack = np.vstack([_rows(model, data, pin.randomConfiguration(model, -np.pi * np.ones(n), np.pi * np.ones(n)),
                             rng.normal(size=n), rng.normal(size=n)) for _ in range(STRUCTURAL_STATES)])
    return _rank(stack)


def _rank(A: np.ndarray) -> int:
    scale = np.linalg.norm(A, axis=0)
    A = A[:, scale > 0.0] / scale[scale > 0.0]
    s = np.linalg.svd(A, compute_uv=False)
    return int(np.sum(s > RANK_TOLERANCE * s[0])) if s.size else 0


@dataclass
class RigidBodyEstimate:
    """What the run identified: the parameters (minimum-norm), the friction, how well it fits."""

    joints: list[str]
    sample_time: float
    model: pin.Model = field(repr=False)    # kinematics only (kinematic_model)
    parameters: np.ndarray                   # 10 per body: only their base combinations are meaningful
    viscous: np.ndarray                      # (n,) N m s/rad
    coulomb: np.ndarray                      # (n,) N m
    rank: int                                # combinations the run identified
    structural_rank: int                     # combinations any run can identify
    rows: int                                # samples used
    fit_rms: np.ndarray                      # (n,) N m: the torque the fit leaves unexplained
    torque_rms: np.ndarray                   # (n,) N m: the applied torque's RMS over those samples

    def mass_matrix(self, q: Sequence[float]) -> np.ndarray:
        """M(q) from the identified parameters, symmetric."""
        model, n = self.model, len(self.joints)
        data = model.createData()
        qa, zero = np.asarray(q, dtype=float), np.zeros(n)
        g = pin.computeJointTorqueRegressor(model, data, qa, zero, zero) @ self.parameters
        M = np.column_stack([pin.computeJointTorqueRegressor(model, data, qa, zero, e) @ self.parameters - g
                             for e in np.eye(n)])
        return 0.5 * (M + M.T)


def identify(bag: Path | str, model: pin.Model, joints: Sequence[str],
             sample_time: float | None = None) -> RigidBodyEstimate:
    """The least squares of the module docstring over a bag's recorded samples."""
    sample_time, k, q, v, u = read_joints(bag, joints, sample_time)
    return identify_samples(model, joints, sample_time, k, q, v, u, source=f"bag {bag}")


def identify_samples(model: pin.Model, joints: Sequence[str], T: float, k: np.ndarray, q: np.ndarray,
                     v: np.ndarray, u: np.ndarray, *, source: str = "the samples") -> RigidBodyEstimate:
    """The least squares on arrays: sample indices k (sorted), positions, velocities (NaN: not
    measured, differenced) and applied torques, (N, n); `model`'s joints are `joints`."""
    names = tuple(model.names)[1:]
    if names != tuple(joints) or model.nv != len(joints) or model.nq != len(joints):
        raise ValueError(f"{source}: the kinematics' joints {list(names)} are not the run's {list(joints)}")
    n = len(joints)
    model = kinematic_model(model)
    data = model.createData()
    qs, vs, accels, us = _states(T, k, q, v, u)
    if len(qs) == 0:
        raise ValueError(f"{source}: no sample with every joint moving: is it an excitation run "
                         "(nbc run --scenario excitation)?")
    A = np.vstack([_rows(model, data, *state) for state in zip(qs, vs, accels)])
    b = us.reshape(-1)                                # joint-major within each sample, as A's rows
    which = np.tile(np.arange(n), len(qs))            # the joint each equation is of
    available = structural_rank(model)
    weight = np.ones(n)
    for _ in range(WEIGHTING_PASSES):
        x, rank = _least_squares(A * weight[which, None], b * weight[which])
        residual = (A @ x - b).reshape(-1, n)
        fit_rms = np.sqrt(np.mean(residual ** 2, axis=0))
        weight = 1.0 / np.maximum(fit_rms, 1e-12 * max(float(np.max(fit_rms)), 1e-300))
    if rank < available:
        raise ValueError(f"{source}: the run identifies {rank} of the arm's {available} base parameters "
                         "(inertial and friction): excite longer, or every joint")
    p = x.size - 2 * n
    return RigidBodyEstimate(joints=list(joints), sample_time=T, model=model, parameters=x[:p],
                             viscous=x[p:p + n], coulomb=x[p + n:], rank=rank, structural_rank=available,
                             rows=len(qs), fit_rms=fit_rms,
                             torque_rms=np.sqrt(np.mean(us ** 2, axis=0)))


def _states(T: float, k: np.ndarray, q: np.ndarray, v: np.ndarray, u: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where each equation is taken (q, v, the acceleration, the torque that answers it), (R, n)
    each, over the samples after MIN_TIME where every joint moves without reversing.
    Measured velocity: sample k's midpoint, a = (v(k+1) - v(k)) / T against u(k). Without it
    (NaN), instant k+1 between samples k and k+1: the central differences of the positions,
    v = (q(k+2) - q(k)) / 2T and a = (q(k+2) - 2 q(k+1) + q(k)) / T^2, the mean acceleration
    under a triangle over the two samples, against (u(k) + u(k+1)) / 2, the torque's mean under
    the same triangle (a backward-differenced velocity lags by half a sample, and the friction
    then takes the lag: negative viscous coefficients on the UR5)."""
    consecutive = np.diff(k) == 1
    finite_u = np.isfinite(u).all(axis=1)
    if np.isfinite(v).all():
        v0, v1 = v[:-1], v[1:]
        ok = consecutive & finite_u[:-1]
        vm = 0.5 * (v0 + v1)
        qs, accels, us, t = q[:-1] + 0.5 * T * vm, (v1 - v0) / T, u[:-1], k[:-1] * T
    else:
        v0, v1 = (q[1:-1] - q[:-2]) / T, (q[2:] - q[1:-1]) / T    # over samples k and k+1
        ok = consecutive[:-1] & consecutive[1:] & finite_u[:-2] & finite_u[1:-1]
        vm = 0.5 * (v0 + v1)
        qs, accels, us, t = q[1:-1], (v1 - v0) / T, 0.5 * (u[:-2] + u[1:-1]), k[1:-1] * T
    moving = ((np.abs(v0) > REVERSAL_VELOCITY) & (np.abs(v1) > REVERSAL_VELOCITY)
              & (np.sign(v0) == np.sign(v1))).all(axis=1)
    used = ok & moving & (t >= MIN_TIME)
    return qs[used], vm[used], accels[used], us[used]


def _least_squares(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, int]:
    """The minimum-norm least-squares solution (columns scaled to unit norm first) and the rank."""
    scale = np.linalg.norm(A, axis=0)
    keep = scale > 0.0
    x = np.zeros(A.shape[1])
    solution, _, rank, _ = np.linalg.lstsq(A[:, keep] / scale[keep], b, rcond=RANK_TOLERANCE)
    x[keep] = solution / scale[keep]
    return x, int(rank)
