"""The sampled loop of decentralized PIDs on an arm whose torque acts late: the model the
PID's tuning rule checks its gain margin on (params/tuning.py; docs/delay.md, "A PID that is
fair under delay").

- the arm linearised about rest at one posture: M ddq + Fv dq = tau, the full, coupled
  inertia matrix (each PID knows only its own joint);
- command k acts from k T + d (d = (m + alpha) T), the previous one until then, integrated
  exactly over each sample (matrix exponential of the system augmented with the torque);
- the PIDs exactly as `PIDController` runs them: filtered backward-difference derivative,
  the integral of the errors before this sample's.

Saturation and anti-windup are left out: the margin is a small-signal property. numpy only.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices)."""
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    scaled = a / (2.0 ** squarings)
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for i in range(1, 20):
        term = term @ scaled / i
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def held_torque(A: np.ndarray, B: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{A t}, int_0^t e^{A s} ds B) for t = duration: the state map over the interval and
    the effect of a torque held over it."""
    n, p = A.shape[0], B.shape[1]
    aug = np.zeros((n + p, n + p))
    aug[:n, :n] = A * duration
    aug[:n, n:] = B * duration
    e = _expm(aug)
    return e[:n, :n], e[:n, n:]


#: the arm's sampled maps by (M, Fv, T, alpha): a tuning rule checks many gains on the same
#: postures, and these do not depend on the gains
_ARM_MAPS: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
_ARM_MAPS_MAX = 100_000


def _arm_over_a_sample(M: np.ndarray, fv: np.ndarray, T: float, alpha: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Phi, Gamma_old, Gamma_new) of the arm over one sample: the state map, the effect of
    the older command held over [0, alpha T) and of the newer one over [alpha T, T)."""
    key = (M.shape, M.tobytes(), fv.tobytes(), T, alpha)
    maps = _ARM_MAPS.get(key)
    if maps is None:
        n = M.shape[0]
        Minv = np.linalg.inv(M)
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, n:] = -Minv @ np.diag(fv)
        B = np.zeros((2 * n, n))
        B[n:, :] = Minv
        phi_a, psi_a = held_torque(A, B, alpha * T)
        phi_b, psi_b = held_torque(A, B, (1.0 - alpha) * T)
        maps = (phi_b @ phi_a, phi_b @ psi_a, psi_b)
        if len(_ARM_MAPS) >= _ARM_MAPS_MAX:
            _ARM_MAPS.clear()
        _ARM_MAPS[key] = maps
    return maps


def closed_loop_matrix(mass: np.ndarray, kp: Sequence[float], ki: Sequence[float], kd: Sequence[float],
                       derivative_filter: Sequence[float], sample_time: float, delay: float = 0.0,
                       viscous: Sequence[float] | None = None) -> np.ndarray:
    """X(k+1) = A X(k) of the loop at one posture (reference 0), n joints. State X = [q, dq
    (the arm), I(k), D(k-1), e(k-1) (the PIDs), u(k-1) .. u(k-m-1) (commands on their way)]."""
    return closed_loop_matrices([mass], kp, ki, kd, derivative_filter, sample_time, delay, viscous)[0]


def closed_loop_matrices(masses: Sequence[np.ndarray], kp: Sequence[float], ki: Sequence[float],
                         kd: Sequence[float], derivative_filter: Sequence[float], sample_time: float,
                         delay: float = 0.0, viscous: Sequence[float] | None = None) -> np.ndarray:
    """closed_loop_matrix at each of the postures `masses`, stacked (P, size, size): only the
    arm's rows depend on the posture, the PIDs' and the command buffer's are the gains'."""
    Ms = [np.asarray(M, dtype=float) for M in masses]
    n = Ms[0].shape[0]
    T = float(sample_time)
    m = int(math.floor(delay / T + 1e-9))
    alpha = delay / T - m
    if alpha < 1e-9:
        alpha = 0.0
    fv = np.zeros(n) if viscous is None else np.asarray(viscous, dtype=float)
    maps = [_arm_over_a_sample(M, fv, T, alpha) for M in Ms]
    phi, gamma_old, gamma_new = (np.stack([x[i] for x in maps]) for i in range(3))
    nb = m + 1                      # buffered commands u(k-1) .. u(k-m-1)
    size = 5 * n + nb * n
    iq, ii, idd, ie, ib = 0, 2 * n, 3 * n, 4 * n, 5 * n
    kp, ki, kd = (np.asarray(x, dtype=float) for x in (kp, ki, kd))
    a = T / (np.asarray(derivative_filter, dtype=float) + T)
    eye = np.eye(size)
    # e(k) = -q(k); D(k) = (1 - a) D(k-1) + a (e(k) - e(k-1)) / T; u(k) = kp e + ki I + kd D
    E = -eye[iq:iq + n]
    D = (1.0 - a)[:, None] * eye[idd:idd + n] + (a / T)[:, None] * (E - eye[ie:ie + n])
    U = kp[:, None] * E + ki[:, None] * eye[ii:ii + n] + kd[:, None] * D
    buffer = [eye[ib + j * n: ib + (j + 1) * n] for j in range(nb)]       # u(k-1-j)
    # over sample k: u(k-m-1) until alpha T, then u(k-m) (u(k) itself when m = 0)
    new = U if m == 0 else buffer[m - 1]
    out = np.zeros((len(Ms), size, size))
    out[:, iq:iq + 2 * n] = phi @ eye[iq:iq + 2 * n] + gamma_new @ new + gamma_old @ buffer[m]
    out[:, ii:ii + n] = eye[ii:ii + n] + T * E
    out[:, idd:idd + n] = D
    out[:, ie:ie + n] = E
    for j, row in enumerate([U] + buffer[:-1]):
        out[:, ib + j * n: ib + (j + 1) * n] = row
    return out
