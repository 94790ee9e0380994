"""Discrete-time block control with a torque-bounded sliding-mode law, eqs. (19)-(25).

With the identifier's blocks f1 = w1 . z1(S(chi1)) and f2 = w2 . z2(S(chi1), S(chi2)):

    z1(k)   = x1(k) - x1d(k)                                       (19)
    x2d(k)  = [ -f1(chi1(k)) + x1d(k+1) + k1 z1(k) ] / w1'          (21), 1/w1' (not 1/w11)
    z2(k)   = x2(k) - x2d(k)                                       (22)
    ueq(k)  = [ -f2(chi(k)) + x2d(k+1) + k2 z2(k) ] / w2'           (23); k2 = 0 is (25)
    u(k)    = ueq if |ueq| <= tau_max else tau_max ueq/|ueq|        (24)

x2d(k+1) is made causal (docs/method.md [M2]) from the identifier's own prediction x1(k+1) and the
reference two samples ahead:

    x2d(k+1) = [ -f1(x1(k+1)) + x1d(k+2) + k1 (x1(k+1) - x1d(k+1)) ] / w1'

Under an actuation delay d (u(k) acts from k T + d, docs/delay.md) the same law runs on the
grid k T + d: at the identifier's prediction of the state there, against the reference one
delay later (`delay_aware_block_control`). With d = 0 it is the law above, unchanged.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

from neural_block_control.core.delay import CommandHistory, preview_at
from neural_block_control.core.identifier import RHONNIdentifier


@dataclass(frozen=True)
class BlockGains:
    """k1, k2 place the poles of the sliding-mode dynamics (|k| < 1); tau_max bounds u, (24)."""

    k1: float
    k2: float
    tau_max: float

    def __post_init__(self) -> None:
        for name in ("k1", "k2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and abs(value) < 1.0):
                raise ValueError(f"{name}: {value!r} must satisfy |{name}| < 1 (stable block dynamics)")
        if not (math.isfinite(self.tau_max) and self.tau_max > 0.0):
            raise ValueError(f"tau_max: {self.tau_max!r} must be a finite number > 0")


class BlockControlOutput(NamedTuple):
    """One sample of the law (a named tuple: the loop makes one a joint a sample)."""

    u: float          # applied (bounded) torque, (24)
    u_eq: float       # equivalent control, (23)/(25)
    z1: float         # (19)
    z2: float         # (22)
    x2d: float        # desired velocity, (21)
    x1_next: float    # identifier's x1(k+1) used for the causal x2d(k+1)
    saturated: bool
    f1: float = math.nan   # the blocks w1 . z1, w2 . z2 at the state the law ran at, which
    f2: float = math.nan   # the prediction (18) reuses when that is chi(k)


def block_control(
    ident: RHONNIdentifier,
    gains: BlockGains,
    chi1: float,
    chi2: float,
    xd0: float,
    xd1: float,
    xd2: float,
    regressors: tuple[tuple[float, float], list[float], list[float]] | None = None,
    neural_state: tuple[float, float] | None = None,
) -> BlockControlOutput:
    """u(k) from the trained identifier, the plant state chi(k) and the reference at k, k+1, k+2.
    `regressors` = ident.regressors(chi1, chi2) when the caller already has them;
    `neural_state` = the x of (19), (22) (None: the identifier's, ident.x1 and ident.x2)."""
    w1p, w2p, k1 = ident.w1_prime, ident.w2_prime, gains.k1
    s, H1, H2 = regressors if regressors is not None else ident.regressors(chi1, chi2)
    f1, f2 = ident.weighted(H1, H2)
    x1, x2 = (ident.x1, ident.x2) if neural_state is None else neural_state
    z1 = x1 - xd0                                              # (19)
    x2d = (-f1 + xd1 + k1 * z1) / w1p                          # (21)
    x1_next = f1 + w1p * chi2                                  # (18), block 1 one step ahead
    f1_next = ident.block1((ident.S(x1_next), s[1]))
    x2d_next = (-f1_next + xd2 + k1 * (x1_next - xd1)) / w1p   # causal x2d(k+1), [M2]
    z2 = x2 - x2d                                              # (22)
    u_eq = (-f2 + x2d_next + gains.k2 * z2) / w2p              # (23); (25) when k2 = 0
    tau_max = gains.tau_max
    if abs(u_eq) <= tau_max:                                   # (24)
        u, saturated = u_eq, False
    else:
        u, saturated = math.copysign(tau_max, u_eq), True
    return BlockControlOutput(u, u_eq, z1, z2, x2d, x1_next, saturated, f1, f2)


def state_at_actuation(ident: RHONNIdentifier, chi1: float, chi2: float, history: CommandHistory,
                       regressors: tuple[tuple[float, float], list[float], list[float]] | None = None,
                       ) -> tuple[float, float]:
    """The identifier's prediction of the joint state at k T + d, when u(k) starts to act
    (docs/delay.md [D4], [D5]): (18) run m whole samples ahead from chi(k) with the mean
    torques u_bar of the commands already sent [D1], then the fraction alpha of a sample
    with u(k-1), along the constant-acceleration arc that ends at the whole-step prediction."""
    split = history.split
    w1p, w2p = ident.w1_prime, ident.w2_prime
    p1, p2 = chi1, chi2
    _, H1, H2 = regressors if regressors is not None else ident.regressors(chi1, chi2)
    for j in range(split.m):                                   # [D4]
        f1, f2 = ident.weighted(H1, H2)
        p1, p2 = f1 + w1p * p2, f2 + w2p * history.mean_over(j)
        _, H1, H2 = ident.regressors(p1, p2)
    a = split.alpha
    if a > 0.0:                                                # [D5]
        f1, f2 = ident.weighted(H1, H2)
        n1, n2 = f1 + w1p * p2, f2 + w2p * history.before(1)
        p1 = p1 + a * (n1 - p1) - 0.5 * a * (1.0 - a) * split.sample_time * (n2 - p2)
        p2 = p2 + a * (n2 - p2)
    return p1, p2


def delay_aware_block_control(
    ident: RHONNIdentifier,
    gains: BlockGains,
    chi1: float,
    chi2: float,
    preview: Sequence[float],
    history: CommandHistory,
    regressors: tuple[tuple[float, float], list[float], list[float]] | None = None,
) -> BlockControlOutput:
    """u(k) when it acts from k T + d (docs/delay.md [D6]): the block law (19)-(25) on the
    grid k T + d, at the predicted state there and the reference at k T + d + i T (i = 0, 1,
    2, between samples when d is not whole). `preview` = x_d(k), x_d(k+1), ...: at least
    history.split.preview_points of them (fewer: the last three are extrapolated).
    (With d = 0 the controller runs `block_control` itself: the paper's law, bit for bit.)"""
    split = history.split
    p1, p2 = state_at_actuation(ident, chi1, chi2, history, regressors)
    shift = split.m + split.alpha
    xd = [preview_at(preview, shift + i) for i in range(3)]
    # series-parallel at the predicted instant: the prediction stands for the plant state
    # and is the neural state of (19), (22)
    return block_control(ident, gains, p1, p2, xd[0], xd[1], xd[2], ident.regressors(p1, p2),
                         neural_state=(p1, p2))
