"""Centralized computed-torque control on the nominal model: the model-based upper bound the
decentralized controllers are compared with. It sees both joints (it is not decentralized).

    tau = RNEA(q, dq, ddq_d + Kd (dq_d - dq) + Kp (q_d - q)) + fv dq + fc tanh(dq / eps)

Like the joint controllers it is suspended while its arm takes no commands (zero torque, the
joints still watched) and, armed again, joins the reference from where the arm is: the
reference plus an offset that starts at the arm's position and velocity errors and vanishes
after `resume_blend_time` (a quintic Hermite, its derivatives in the feedforward;
docs/hardware_bridge.md, "Re-arming"). Given `inputs` (each joint's InputLimits, the joint
controllers' plausibility rules: core/guards.py), it refuses a sample in which any joint's
position, measured velocity or jump, or any reference position, is implausible, as it
refuses a non-finite one: zero torque, counted, the velocity estimate not fed with it. (A
state at q = 100 rad gave full torque on every joint: the model's torque for a 100 rad error,
clipped.) It has none of their other guards (no recovery ramp, no blend after a refusal).
"""
from __future__ import annotations

import math
from typing import Protocol, Sequence

import numpy as np

from neural_block_control.core.guards import InputLimits, Plausibility
from neural_block_control.core.velocity import VelocityEstimator


class InverseDynamics(Protocol):
    def rnea(self, q: Sequence[float], dq: Sequence[float], ddq: Sequence[float]) -> np.ndarray: ...


class ComputedTorqueController:
    kind = "computed_torque"

    def __init__(self, model: InverseDynamics, *, kp: Sequence[float], kd: Sequence[float],
                 tau_max: Sequence[float], viscous: Sequence[float] = (0.0, 0.0),
                 coulomb: Sequence[float] = (0.0, 0.0), coulomb_velocity: float = 0.01,
                 velocity_source: str = "measured", sample_time: float = 0.0025,
                 resume_blend_time: float = 0.0, inputs: Sequence[InputLimits] = ()) -> None:
        if not (math.isfinite(resume_blend_time) and resume_blend_time >= 0.0):
            raise ValueError(f"resume_blend_time: {resume_blend_time!r} must be a finite number >= 0")
        self.model = model
        self.velocity = [VelocityEstimator(velocity_source, sample_time) for _ in kp]
        self._measured = velocity_source == "measured"   # dq is the law's (and checked), else differenced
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
        if inputs and len(inputs) != n:
            raise ValueError(f"inputs: {len(inputs)} joints' limits, expected {n} (one per joint)")
        self.refused = 0
        self.last_refusal = ""         # what was wrong with the last refused sample
        self.plausibility = [Plausibility(limits, float(sample_time)) for limits in inputs]
        self._k = -1                   # the sample of the last step
        self._velocity_k: int | None = None   # the sample the velocity estimate last saw
        self.suspended = ""            # why the arm does not take commands now (suspend())
        self.suspended_samples = 0
        self.T = float(sample_time)
        self._join_samples = max(1, round(resume_blend_time / self.T)) if resume_blend_time > 0.0 else 0
        self._join: tuple[int, np.ndarray, np.ndarray] | None = None   # (samples since, e0, v0)
        self._joining = False

    def reset(self, q0: Sequence[float]) -> None:
        for estimator, q in zip(self.velocity, q0):
            estimator.reset(float(q))
        for plausibility in self.plausibility:
            plausibility.forget()
        self._k, self._velocity_k = -1, None

    def suspend(self, why: str) -> None:
        """The arm does not take commands: zero torque until resume(), the joints watched."""
        self.suspended = why or "suspended"

    def resume(self) -> None:
        """The arm takes commands again: the next step joins the reference from the arm."""
        if self.suspended:
            self.suspended = ""
            self._joining = self._join_samples > 0

    def _offset(self, e0: np.ndarray, v0: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, dp/dt, d2p/dt2) of the join offset n samples after it began."""
        D = self._join_samples * self.T
        u = n / self._join_samples
        u2, u3, u4, u5 = u * u, u ** 3, u ** 4, u ** 5
        # quintic Hermite bases: no acceleration at either end, so the feedforward starts at 0
        h0, h1 = 1 - 10 * u3 + 15 * u4 - 6 * u5, u - 6 * u3 + 8 * u4 - 3 * u5
        d0, d1 = -30 * u2 + 60 * u3 - 30 * u4, 1 - 18 * u2 + 32 * u3 - 15 * u4
        s0, s1 = -60 * u + 180 * u2 - 120 * u3, -36 * u + 96 * u2 - 60 * u3
        return e0 * h0 + v0 * D * h1, (e0 * d0 + v0 * D * d1) / D, (e0 * s0 + v0 * D * s1) / (D * D)

    def _velocity(self, q: np.ndarray, dq: Sequence[float], k: int) -> np.ndarray:
        """The velocity estimate at sample k (a difference spans the samples since the last one
        it saw)."""
        samples = max(1, k - self._velocity_k) if self._velocity_k is not None else 1
        self._velocity_k = k
        return np.array([v(float(qi), float(dqi), samples) for v, qi, dqi in zip(self.velocity, q, dq)])

    def _implausible(self, q: np.ndarray, dq: Sequence[float], ref: np.ndarray, k: int) -> str:
        """What is wrong with a finite sample ('' if nothing); a plausible one is accepted."""
        for i, plausibility in enumerate(self.plausibility):
            refusal = plausibility.state(float(q[i]), float(dq[i]), self._measured, k)
            why = refusal[1] if refusal is not None else plausibility.position(float(ref[i, 0]))
            if why:
                return f"joint {i}: {why}" if refusal is not None else f"joint {i}: reference {why}"
        for i, plausibility in enumerate(self.plausibility):
            plausibility.accept(float(q[i]), float(ref[i, 0]), k)
        return ""

    def _refuse(self, why: str) -> tuple[np.ndarray, np.ndarray]:
        self.refused += 1
        self.last_refusal = why
        return np.zeros_like(self.tau_max), np.zeros(self.tau_max.shape, dtype=bool)

    def step(self, q: Sequence[float], dq: Sequence[float],
             reference: Sequence[Sequence[float]], k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(tau, saturated) for joint positions, velocities and per-joint (q_d, dq_d, ddq_d)
        at sample k (None: the one after the previous step)."""
        k = self._k + 1 if k is None else k
        self._k = k
        q = np.asarray(q, dtype=float)
        ref = np.asarray(reference, dtype=float)
        if self.suspended:   # the joints still watched
            self._velocity(q, dq, k)
            self.suspended_samples += 1
            return np.zeros_like(self.tau_max), np.zeros(self.tau_max.shape, dtype=bool)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(ref))
                and (not self._measured or all(math.isfinite(float(x)) for x in dq))):
            return self._refuse("a non-finite state or reference")
        why = self._implausible(q, dq, ref, k) if self.plausibility else ""
        if why:
            return self._refuse(why)
        dq = self._velocity(q, dq, k)
        if not np.all(np.isfinite(dq)):
            return self._refuse("a non-finite velocity")
        if self._joining:   # the first step after a resume: the offset starts at the arm's errors
            self._joining = False
            self._join = (0, q - ref[:, 0], dq - ref[:, 1])
        if self._join is not None:
            n, e0, v0 = self._join
            p, dp, ddp = self._offset(e0, v0, n)
            ref = ref + np.column_stack([p, dp, ddp])
            self._join = (n + 1, e0, v0) if n + 1 < self._join_samples else None
        ddq = ref[:, 2] + self.kd * (ref[:, 1] - dq) + self.kp * (ref[:, 0] - q)
        tau = self.model.rnea(q, dq, ddq) + self.fv * dq + self.fc * np.tanh(dq / self.eps)
        saturated = np.abs(tau) > self.tau_max
        return np.clip(tau, -self.tau_max, self.tau_max), saturated
