"""The PID baseline's tuning rule, with the actuation delay in its loop model.

Rule (docs/tuning.md, "The PID"): pole placement (s + wn)^3 on each joint's inertia J_i,

    kp = 3 J wn^2,   ki = J wn^3,   kd = 3 J wn,   derivative filter T/5,
    anti-windup time sqrt(Ti Td) = sqrt(3) / wn,

with wn the largest value for which the coupled sampled loop, every gain doubled (a 6 dB
gain margin), stays stable at every configuration given. The loop model is the one the
PIDController and the plant compute (docs/delay.md, "A PID that is fair under delay"):

- the arm linearised about rest at each configuration: M(q) ddq + Fv dq = tau, the full,
  coupled inertia matrix (the controllers know only their own J_i);
- the torque of command k acting from k T + d (d = (m + alpha) T), the previous one until
  then, integrated exactly over each sample (matrix exponential of the augmented system);
- the discrete PID exactly as `PIDController` runs it: filtered backward-difference
  derivative, integral of the error before this sample's error.

Saturation and anti-windup are left out: the margin is a small-signal property. numpy only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np


@dataclass(frozen=True)
class PIDTuning:
    """Gains of one joint by the (s + wn)^3 rule, in PIDGains' terms."""

    kp: float
    ki: float
    kd: float
    derivative_filter: float
    antiwindup_time: float


def pole_placement(inertia: float, wn: float, sample_time: float) -> PIDTuning:
    """(s + wn)^3 on J ddq = tau; derivative filter T/5, anti-windup sqrt(3)/wn."""
    J = float(inertia)
    return PIDTuning(kp=3.0 * J * wn * wn, ki=J * wn ** 3, kd=3.0 * J * wn,
                     derivative_filter=sample_time / 5.0, antiwindup_time=math.sqrt(3.0) / wn)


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


def _held_torque(A: np.ndarray, B: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{A t}, int_0^t e^{A s} ds B) for t = duration: the state map and the effect of a
    torque held over the interval."""
    n, p = A.shape[0], B.shape[1]
    aug = np.zeros((n + p, n + p))
    aug[:n, :n] = A * duration
    aug[:n, n:] = B * duration
    e = _expm(aug)
    return e[:n, :n], e[:n, n:]


def closed_loop_matrix(mass: np.ndarray, gains: Sequence[PIDTuning], sample_time: float,
                       delay: float = 0.0, viscous: Sequence[float] | None = None,
                       scale: float = 1.0) -> np.ndarray:
    """X(k+1) = A X(k) of the sampled loop: n joints, each with its own PID (gains x
    `scale`), on the arm M ddq + Fv dq = tau with command k acting from k T + delay.
    State X = [q, dq (plant), I(k), D(k-1), e(k-1) (PID), u(k-1) .. u(k-m-1) (on their way)]."""
    M = np.asarray(mass, dtype=float)
    n = M.shape[0]
    T = float(sample_time)
    m = int(math.floor(delay / T + 1e-9))
    alpha = delay / T - m
    if alpha < 1e-9:
        alpha = 0.0
    fv = np.zeros(n) if viscous is None else np.asarray(viscous, dtype=float)
    Minv = np.linalg.inv(M)
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, n:] = -Minv @ np.diag(fv)
    B = np.zeros((2 * n, n))
    B[n:, :] = Minv
    # within a sample: the older command over [0, alpha T), the newer over [alpha T, T)
    phi_a, psi_a = _held_torque(A, B, alpha * T)
    phi_b, psi_b = _held_torque(A, B, (1.0 - alpha) * T)
    phi = phi_b @ phi_a
    gamma_old = phi_b @ psi_a
    gamma_new = psi_b
    nb = m + 1                      # buffered commands u(k-1) .. u(k-m-1)
    size = 2 * n + 3 * n + nb * n
    iq, iv, ii, idd, ie, ib = 0, n, 2 * n, 3 * n, 4 * n, 5 * n
    kp = np.array([g.kp for g in gains]) * scale
    ki = np.array([g.ki for g in gains]) * scale
    kd = np.array([g.kd for g in gains]) * scale
    a = np.array([T / (g.derivative_filter + T) for g in gains])
    eye = np.eye(size)
    # e(k) = -q(k) (reference 0); D(k) = (1 - a) D(k-1) + a (e(k) - e(k-1)) / T
    E = -eye[iq:iq + n]
    D = (1.0 - a)[:, None] * eye[idd:idd + n] + (a / T)[:, None] * (E - eye[ie:ie + n])
    U = kp[:, None] * E + ki[:, None] * eye[ii:ii + n] + kd[:, None] * D   # u(k)
    buffer = [eye[ib + j * n: ib + (j + 1) * n] for j in range(nb)]       # u(k-1-j)
    # over sample k: u(k-m-1) until alpha T, then u(k-m) (u(k) itself when m = 0)
    new = U if m == 0 else buffer[m - 1]
    old = buffer[m]
    x = eye[iq:iv + n]
    out = np.zeros((size, size))
    out[iq:iv + n] = phi @ x + gamma_new @ new + gamma_old @ old
    out[ii:ii + n] = eye[ii:ii + n] + T * E
    out[idd:idd + n] = D
    out[ie:ie + n] = E
    shifted = [U] + buffer[:-1]
    for j in range(nb):
        out[ib + j * n: ib + (j + 1) * n] = shifted[j]
    return out


def spectral_radius(matrix: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


def stable_with_margin(masses: Iterable[np.ndarray], inertias: Sequence[float], wn: float,
                       sample_time: float, delay: float = 0.0, margin: float = 2.0,
                       viscous: Sequence[float] | None = None) -> bool:
    """Whether the loop at wn, every gain times `margin`, is stable at every M given."""
    gains = [pole_placement(J, wn, sample_time) for J in inertias]
    return all(spectral_radius(closed_loop_matrix(M, gains, sample_time, delay, viscous, margin)) < 1.0
               for M in masses)


def largest_wn(masses: Sequence[np.ndarray], inertias: Sequence[float], sample_time: float,
               delay: float = 0.0, margin: float = 2.0, viscous: Sequence[float] | None = None,
               low: float = 1.0, high: float = 1000.0, tolerance: float = 0.05) -> float:
    """The largest wn (rad/s, to `tolerance`) whose loop keeps the gain margin at every
    configuration, by bisection (stability is lost once, as wn grows, for this loop)."""
    if not stable_with_margin(masses, inertias, low, sample_time, delay, margin, viscous):
        raise ValueError(f"the loop is not stable with margin {margin} even at wn = {low} rad/s")
    while high - low > tolerance:
        mid = 0.5 * (low + high)
        if stable_with_margin(masses, inertias, mid, sample_time, delay, margin, viscous):
            low = mid
        else:
            high = mid
    return low
