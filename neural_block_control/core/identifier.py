"""Decentralized RHONN identifier of one joint, eq. (18) (model (3) with configurable terms).

Series-parallel: the network is fed the plant's states chi, not its own, so for joint i

    x1(k+1) = w1(k) . z1(S(chi1(k)))            + w1' chi2(k)     (18), block 1
    x2(k+1) = w2(k) . z2(S(chi1(k)), S(chi2(k))) + w2' u(k)        (18), block 2

with z1 = [S(chi1)] and z2 = [S(chi1), S(chi2)] by default. w1', w2' are the fixed, non-zero
controllability weights; w1, w2 are trained online, one EKF per block, eqs. (4)-(6).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

from neural_block_control.core.activation import make_activation
from neural_block_control.core.ekf import EKFSettings, EKFTrainer
from neural_block_control.core.regressor import PAPER_BLOCK1, PAPER_BLOCK2, Regressor


@dataclass(frozen=True)
class IdentifierSettings:
    """Everything that defines one joint's identifier."""

    w1_prime: float
    w2_prime: float
    ekf1: EKFSettings
    ekf2: EKFSettings
    activation: str = "logistic"
    beta: float = 1.0
    block1_terms: tuple[str, ...] = PAPER_BLOCK1
    block2_terms: tuple[str, ...] = PAPER_BLOCK2
    w1_initial: tuple[float, ...] = ()   # empty: all zeros
    w2_initial: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for name in ("w1_prime", "w2_prime"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value != 0.0):
                raise ValueError(
                    f"{name}: {value!r} must be finite and non-zero (a controllability weight)"
                )


class RHONNIdentifier:
    """One joint's neural identifier. Per sample: `train` with the new plant state (uses the
    prediction made one step earlier), then `predict` the next state once u(k) is known."""

    def __init__(self, settings: IdentifierSettings) -> None:
        self.settings = settings
        self.S = make_activation(settings.activation, settings.beta)
        self.z1 = Regressor.parse(settings.block1_terms, block=1)
        self.z2 = Regressor.parse(settings.block2_terms, block=2)
        self._z1, self._z2 = self.z1.evaluate, self.z2.evaluate   # called every sample
        self._dot1, self._dot2 = _dot_of(len(self.z1)), _dot_of(len(self.z2))
        self.w1_prime = settings.w1_prime
        self.w2_prime = settings.w2_prime
        self.ekf1 = EKFTrainer(settings.ekf1, _initial(settings.w1_initial, len(self.z1), "w1"))
        self.ekf2 = EKFTrainer(settings.ekf2, _initial(settings.w2_initial, len(self.z2), "w2"))
        self.x1 = 0.0
        self.x2 = 0.0
        self._H1: list[float] | None = None
        self._H2: list[float] | None = None
        self._u = 0.0  # the input x2 was predicted with

    # -- state ------------------------------------------------------------------------------
    def reset(self, chi1: float, chi2: float) -> None:
        """Start with the neural state equal to the plant's (the paper's initial condition)."""
        s = self.settings
        self.ekf1 = EKFTrainer(s.ekf1, _initial(s.w1_initial, len(self.z1), "w1"))
        self.ekf2 = EKFTrainer(s.ekf2, _initial(s.w2_initial, len(self.z2), "w2"))
        self.x1, self.x2 = float(chi1), float(chi2)
        self._H1 = self._H2 = None
        self._u = 0.0

    def restart(self, chi1: float, chi2: float, delta: float = 0.0) -> None:
        """Divergence reset (core/guards.py): the initial weights and covariances again, and
        x(k+1) predicted anew from the plant state chi(k) and the torque applied over sample
        k (the one the last prediction used, plus `delta`), so the next sample trains on a
        prediction of the restarted network. The EKFs' counts are kept."""
        s = self.settings
        self.ekf1.restart(_initial(s.w1_initial, len(self.z1), "w1"))
        self.ekf2.restart(_initial(s.w2_initial, len(self.z2), "w2"))
        self.predict(chi1, chi2, self._u + delta)

    def rebase_input(self, delta: float) -> None:
        """The torque applied over sample k differs by `delta` from the one x2(k+1) was
        predicted with (a guard bounded the law's, core/guards.py): x2(k+1) follows, as
        `correct_input` does for the torque a state reports."""
        if self._H2 is not None and delta:
            self.x2 += self.w2_prime * delta
            self._u += delta

    @property
    def w1(self) -> list[float]:
        return self.ekf1.weights

    @property
    def w2(self) -> list[float]:
        return self.ekf2.weights

    @property
    def rejected_samples(self) -> int:
        return self.ekf1.rejected + self.ekf2.rejected

    # -- the network ------------------------------------------------------------------------
    def block1(self, s: Sequence[float]) -> float:
        """w1 . z1(s): block 1 without its fixed-weight term."""
        return self._dot1(self.ekf1.weights, self._z1(s))

    def weighted(self, H1: Sequence[float], H2: Sequence[float]) -> tuple[float, float]:
        """(w1 . H1, w2 . H2) for regressors already evaluated."""
        return self._dot1(self.ekf1.weights, H1), self._dot2(self.ekf2.weights, H2)

    # -- per sample -------------------------------------------------------------------------
    def resync(self, chi1: float, chi2: float) -> None:
        """Samples were lost since the last one (a state that never came, a refused one): the
        prediction x(k) was made for another sample, so it is neither trained on nor used.
        The neural state restarts from the plant's, as at the start; the weights and the EKF
        covariances carry on."""
        self.x1, self.x2 = float(chi1), float(chi2)
        self._H1 = self._H2 = None

    def correct_input(self, u_applied: float) -> None:
        """Re-base the prediction x2(k) on the torque the actuator really applied over the
        last sample, when it differs from the u(k-1) it was predicted with (a late command
        held by the drive, a watchdog stop, a clipped torque): series-parallel means fed with
        the plant's signals, its input included. Unknown (NaN) leaves x2 as predicted."""
        if self._H2 is not None and math.isfinite(u_applied) and u_applied != self._u:
            self.x2 += self.w2_prime * (u_applied - self._u)
            self._u = u_applied

    def train(self, chi1: float, chi2: float) -> tuple[float, float]:
        """EKF step with e(k) = chi(k) - x(k), eq. (5); returns (e1, e2)."""
        e1 = chi1 - self.x1
        e2 = chi2 - self.x2
        if self._H1 is not None and self._H2 is not None:
            # H = dx(k)/dw = the regressor that produced x(k), eq. (6)
            self.ekf1.update(self._H1, e1)
            self.ekf2.update(self._H2, e2)
        return e1, e2

    def regressors(self, chi1: float, chi2: float) -> tuple[tuple[float, float], list[float], list[float]]:
        """(S(chi), z1, z2) at the plant state: shared by the control law and `predict`."""
        S = self.S
        s = (S(chi1), S(chi2))
        return s, self._z1(s), self._z2(s)

    def predict(self, chi1: float, chi2: float, u: float,
                H: tuple[list[float], list[float]] | None = None,
                blocks: tuple[float, float] | None = None) -> tuple[float, float]:
        """x(k+1) from the plant state chi(k) and the applied input u(k), eq. (18).
        `H` = (z1, z2) at chi(k) when the caller already has them, and `blocks` = (w1 . z1,
        w2 . z2) there with the present weights (the control law's f1, f2: the same products)."""
        H1, H2 = H if H is not None else self.regressors(chi1, chi2)[1:]
        self._H1, self._H2 = H1, H2
        f1, f2 = blocks if blocks is not None else (self._dot1(self.ekf1.weights, H1), self._dot2(self.ekf2.weights, H2))
        self.x1 = f1 + self.w1_prime * chi2
        self.x2 = f2 + self.w2_prime * u
        self._u = u
        return self.x1, self.x2


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    """a . b summed left to right from 0.0."""
    total = 0.0
    for x, y in zip(a, b):
        total += x * y
    return total


def _dot_1(a: Sequence[float], b: Sequence[float]) -> float:
    return 0.0 + a[0] * b[0]


def _dot_2(a: Sequence[float], b: Sequence[float]) -> float:
    return 0.0 + a[0] * b[0] + a[1] * b[1]


def _dot_of(n: int) -> Callable[[Sequence[float], Sequence[float]], float]:
    """_dot for n entries; the paper's blocks (1 and 2 weights) written out, with the same
    additions in the same order (0.0 + x is x bit for bit, but for x = -0.0: as _dot)."""
    return _dot_1 if n == 1 else _dot_2 if n == 2 else _dot


def _initial(values: Sequence[float], n: int, name: str) -> list[float]:
    if len(values) == 0:
        return [0.0] * n
    if len(values) != n:
        raise ValueError(f"{name}_initial: {list(values)} has {len(values)} entries, the regressor {n}")
    return [float(v) for v in values]
