"""Centralized computed-torque control on the nominal model: the model-based upper bound the
decentralized controllers are compared with. It sees both joints (it is not decentralized).

    tau = RNEA(q, dq, ddq_d + Kd (dq_d - dq) + Kp (q_d - q)) + fv dq + fc tanh(dq / eps)
"""
from __future__ import annotations

import math
from typing import Protocol, Sequence

import numpy as np

from neural_block_control.core.velocity import VelocityEstimator


class InverseDynamics(Protocol):
    def rnea(self, q: Sequence[float], dq: Sequence[float], ddq: Sequence[float]) -> np.ndarray: ...


class ComputedTorqueController:
    kind = "computed_torque"

    def __init__(self, model: InverseDynamics, *, kp: Sequence[float], kd: Sequence[float],
                 tau_max: Sequence[float], viscous: Sequence[float] = (0.0, 0.0),
                 coulomb: Sequence[float] = (0.0, 0.0), coulomb_velocity: float = 0.01,
                 velocity_source: str = "measured", sample_time: float = 0.0025) -> None:
        self.model = model
        self.velocity = [VelocityEstimator(velocity_source, sample_time) for _ in kp]
        self.kp = np.asarray(kp, dtype=float)
        self.kd = np.asarray(kd, dtype=float)
        self.tau_max = np.asarray(tau_max, dtype=float)
        self.fv = np.asarray(viscous, dtype=float)
        self.fc = np.asarray(coulomb, dtype=float)
        self.eps = float(coulomb_velocity)
        n = self.kp.size
        for name, arr in (("kd", self.kd), ("tau_max", self.tau_max), ("viscous", self.fv), ("coulomb", self.fc)):
            if arr.size != n:
                raise ValueError(f"{name}: {arr.tolist()} must have {n} entries (one per joint)")
        self.refused = 0

    def reset(self, q0: Sequence[float]) -> None:
        for estimator, q in zip(self.velocity, q0):
            estimator.reset(float(q))

    def step(self, q: Sequence[float], dq: Sequence[float],
             reference: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
        """(tau, saturated) for joint positions, velocities and per-joint (q_d, dq_d, ddq_d)."""
        q = np.asarray(q, dtype=float)
        dq = np.array([v(float(qi), float(dqi)) for v, qi, dqi in zip(self.velocity, q, dq)])
        ref = np.asarray(reference, dtype=float)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq)) and np.all(np.isfinite(ref))):
            self.refused += 1
            return np.zeros_like(self.tau_max), np.zeros(self.tau_max.shape, dtype=bool)
        ddq = ref[:, 2] + self.kd * (ref[:, 1] - dq) + self.kp * (ref[:, 0] - q)
        tau = self.model.rnea(q, dq, ddq) + self.fv * dq + self.fc * np.tanh(dq / self.eps)
        saturated = np.abs(tau) > self.tau_max
        return np.clip(tau, -self.tau_max, self.tau_max), saturated
