"""Extended Kalman filter training of a linear-in-weights neural state, eqs. (4)-(6).

The adjustable weights w are the filter's state (a random walk with covariance Q); the
measured plant state is the observation of the neural state x = w . H, so H = dx/dw, eq. (6).
One filter per neural state (per block), as in the paper:

    M = 1 / (R + H' P H)             (5)
    K = P H M                        (4)
    w = w + eta K e                  (4)
    P = P - K H' P + Q               (4)

The paper's prose swaps the names of Q and R; the equations are used as written (docs/method.md, "EKF training"):
Q is added to P, R sits in the innovation.

Written with plain Python floats: a block has a handful of weights, and for that size list
arithmetic is several times cheaper than numpy's per-call overhead (the loop runs at 400 Hz
per joint and must leave time for the ROS layer).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence


@dataclass(frozen=True)
class EKFSettings:
    """P(0) = p0 I, Q = q I, R = r, learning rate 0 < eta <= 1."""

    p0: float
    q: float
    r: float
    eta: float = 1.0

    def __post_init__(self) -> None:
        for name in ("p0", "q", "r"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: {value!r} must be a finite number > 0")
        if not (math.isfinite(self.eta) and 0.0 < self.eta <= 1.0):
            raise ValueError(f"eta: {self.eta!r} must be in (0, 1]")


@dataclass
class EKFTrainer:
    """One EKF over n weights. `update` returns False (and leaves w and P untouched) for a
    sample that is not finite or whose innovation variance is not positive, and counts it."""

    settings: EKFSettings
    weights: list[float]
    P: list[list[float]] = field(init=False)
    rejected: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        self.weights = [float(w) for w in self.weights]
        if not all(math.isfinite(w) for w in self.weights):
            raise ValueError(f"initial weights must be finite, got {self.weights}")
        self.reset_covariance()

    def reset_covariance(self) -> None:
        n = len(self.weights)
        p0 = self.settings.p0
        self.P = [[p0 if i == j else 0.0 for j in range(n)] for i in range(n)]
        # (4)-(5) for this many weights (fixed for the filter's life: P is n x n)
        self._update_n = self._update_scalar if n == 1 else self._update_pair if n == 2 else self._update_vector

    def restart(self, weights: Sequence[float]) -> None:
        """Back to the given weights and P(0) (a divergence reset); the counts are kept."""
        if len(weights) != len(self.weights) or not all(math.isfinite(w) for w in weights):
            raise ValueError(f"restart weights {list(weights)} must be {len(self.weights)} finite numbers")
        self.weights = [float(w) for w in weights]
        self.reset_covariance()

    def max_variance(self) -> float:
        """The largest diagonal entry of P."""
        P = self.P
        largest = P[0][0]
        for i in range(1, len(P)):
            if P[i][i] > largest:
                largest = P[i][i]
        return largest

    def cap_covariance(self, p_max: float) -> float:
        """Keep every diagonal entry of P at most p_max: P <- D P D with D_ii = min(1,
        sqrt(p_max / P_ii)), a congruence, so P stays symmetric and positive definite and
        only the directions beyond the cap shrink. Without it P grows by Q every sample in
        a direction the regressor does not excite (at rest at q = 0 in both blocks).
        Returns the largest variance before the cap (above p_max: it capped)."""
        P = self.P
        if len(P) == 2:  # the common blocks written out: this runs every sample
            largest = P[0][0] if P[0][0] > P[1][1] else P[1][1]
        else:
            largest = self.max_variance()
        if largest > p_max:
            n = len(P)
            scale = [math.sqrt(p_max / P[i][i]) if P[i][i] > p_max else 1.0 for i in range(n)]
            for i in range(n):
                for j in range(n):
                    P[i][j] *= scale[i] * scale[j]
                P[i][i] = min(P[i][i], p_max)  # exact, whatever the rounding of the product
        return largest

    def update(self, H: Sequence[float], e: float) -> bool:
        """One training step with regressor H (= dx/dw) and identification error e."""
        # one test for all: the sum is finite only when every entry is (NaN and inf propagate)
        if not math.isfinite(e + sum(H)):
            self.rejected += 1
            return False
        return self._update_n(H, e)

    def _update_scalar(self, H: Sequence[float], e: float) -> bool:
        """(4)-(5) for one weight: the same equations with scalars (the common case)."""
        h = H[0]
        p = self.P[0][0]
        ph = p * h
        innovation_var = self.settings.r + h * ph
        if not (innovation_var > 0.0 and math.isfinite(innovation_var)):
            self.rejected += 1
            return False
        k = ph / innovation_var                                  # K = P H M
        w = self.weights[0] + k * self.settings.eta * e           # w + eta K e
        if not math.isfinite(w):
            self.rejected += 1
            return False
        self.weights = [w]
        self.P[0][0] = p - k * ph + self.settings.q               # P - K H' P + Q
        return True

    def _update_pair(self, H: Sequence[float], e: float) -> bool:
        """(4)-(5) for two weights, written out (the paper's x2 block)."""
        h0, h1 = H
        P = self.P
        p00, p01, p11 = P[0][0], P[0][1], P[1][1]
        ph0 = p00 * h0 + p01 * h1                                # P H
        ph1 = p01 * h0 + p11 * h1
        innovation_var = self.settings.r + h0 * ph0 + h1 * ph1   # R + H' P H
        if not (innovation_var > 0.0 and math.isfinite(innovation_var)):
            self.rejected += 1
            return False
        k0, k1 = ph0 / innovation_var, ph1 / innovation_var     # K = P H M
        step = self.settings.eta * e
        w0, w1 = self.weights[0] + k0 * step, self.weights[1] + k1 * step
        if not math.isfinite(w0 + w1):
            self.rejected += 1
            return False
        self.weights = [w0, w1]
        q = self.settings.q
        P[0][0] = p00 - k0 * ph0 + q                             # P - K H' P + Q
        P[1][1] = p11 - k1 * ph1 + q
        P[0][1] = P[1][0] = p01 - k0 * ph1
        return True

    def _update_vector(self, H: Sequence[float], e: float) -> bool:
        n = len(self.weights)
        P = self.P
        PH = [sum([P[i][j] * H[j] for j in range(n)]) for i in range(n)]
        innovation_var = self.settings.r + sum([H[i] * PH[i] for i in range(n)])
        if not (innovation_var > 0.0 and math.isfinite(innovation_var)):
            self.rejected += 1
            return False
        M = 1.0 / innovation_var                      # (5)
        K = [ph * M for ph in PH]                     # (4)
        step = self.settings.eta * e
        new_w = [w + k * step for w, k in zip(self.weights, K)]
        if not math.isfinite(sum(new_w)):
            self.rejected += 1
            return False
        self.weights = new_w
        q = self.settings.q
        # P - K H' P = P - K (P H)'  since P is symmetric; computed on the upper triangle and
        # mirrored so P stays exactly symmetric. It stays positive definite: the subtracted
        # term is P H M H' P <= P (Schur complement of R > 0) and Q > 0 is added.
        for i in range(n):
            Ki = K[i]
            row = P[i]
            for j in range(i, n):
                value = row[j] - Ki * PH[j] + (q if i == j else 0.0)
                row[j] = value
                P[j][i] = value
        return True
