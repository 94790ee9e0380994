"""Each joint's input gain, inertia and friction from a recorded excitation run, for an arm
without a model (`nbc tune --from-bag`, docs/robots.md "Tuning from a bag").

The samples are read as `nbc identify` reads them (bag/identify.py: position, measured or
differenced velocity, the torque applied over each sample). Over windows of WINDOW seconds,
per joint i, least squares on

    v_i(k+1) - v_i(k) = sum_j (B_ij + sum_l B'_ijl (q_l - mean q_l)) u_j(k)
                                                      the input gains, B = T M^-1 at the
                                                      window's mean posture, and how they
                                                      change with the posture across it
                        + sum_j (G_ij q_j(k) + D_ij v_j(k)) gravity, coupling and viscous
                                                            friction, linearized over the window
                        + sum_a<=b C_iab v_a v_b       Coriolis and centrifugal torques
                        + sum_j F'_ij sign(v_j(k))     Coulomb friction, every joint's
                        + a_i + b_i t + c_i t^2         what drifts slowly

over the samples where no joint is near a velocity reversal (its Coulomb torque switches
within the sample there), so B is the whole input-gain matrix of the window's posture (the
excitation shakes every joint at its own frequency, so their torques can be told apart). The
torque the excitation scenario adds to the command (core/excitation.py), a function of time
alone, is what identifies B: the closed loop's own torque is a function of the state the fit
also regresses on. The terms are those of the rigid arm M(q) dv/dt + C(q, v) v + g(q) + D v +
F sign(v) = u multiplied by T M^-1: each joint's friction acts on every joint through the
off-diagonal of M^-1, and what the regressors leave out is what the PID's torque (against
friction, against the Coriolis torques) shares with the residual, the bias of B (with only the
own joint's sign and no v_a v_b: J 7 % low on the double pendulum, 24 % high on the UR5's
shoulder lift, negative viscous coefficients). B is the sampled model's; over a sample the
velocity-dependent torques already act on what the torque builds up, so T M^-1 = (I - D/2 +
D^2/3 - ...) B (`sampled_to_continuous`: 13 % on the double pendulum, whose M is nearly
singular). Then M = T B^-1, the viscous friction -(B^-1 D)_ii, the Coulomb friction
-(B^-1 F')_ii (B sampled). The windows are 1 s long (0.25 s ones scattered: a 20 % bias from
what the loop's torque shares with the linearization's residual); they sweep the workspace
the excitation covers. A window's B is the mean over its postures, which smears the brief
postures where the coupling peaks (those set the PID's coupled margin): where it predicts the
windows, a posture model fitted across them (BagEstimate.posture_model) gives B at the run's
postures instead, as from_model's postures are on the model; else the windows stand for them.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from neural_block_control.bag.identify import read_joints
from neural_block_control.params.tuning import JointEstimate

WINDOW = 1.0            # s
HOP = 0.25             # s
TRIM = 0.1              # the input gain range: the 10 % and 90 % quantiles over the windows
BLOCK = 2               # windows whose median is one posture's input-gain matrix
OUTLIER = 1.5           # blocks whose input gain leaves [q25 / 1.5, q75 * 1.5] are left out
MIN_TIME = 0.5          # s: the start (envelope still flat) is left out
REVERSAL_VELOCITY = 0.05  # rad/s: rows where a joint is slower than this, or reverses, are left out
POSTURE_STEP = 0.1      # s: the run's postures at which the posture model gives B (the PID's margin)


def posture_features(q: np.ndarray) -> np.ndarray:
    """The posture model's basis at postures q (N, n): 1, cos q_l, sin q_l for l >= 2. A rigid
    arm's M(q) is a sum of cosines and sines of the joint angles (and of their sums): these are
    its leading terms, and B = T M^-1 is as smooth. The first joint's angle is not among them:
    turning the whole chain about the first axis changes no inertia the joints see, M does
    not depend on q_1 (gravity does, and is not in B)."""
    return np.column_stack([np.ones(len(q)), np.cos(q[:, 1:]), np.sin(q[:, 1:])])


@dataclass
class BagEstimate:
    """Per-window input-gain matrices and the joints' figures."""

    joints: list[str]
    sample_time: float
    gains: np.ndarray        # (windows, n, n): B = T M^-1 per window, symmetrized
    viscous: np.ndarray      # (n,) median over the windows
    coulomb: np.ndarray      # (n,)
    windows: int
    fit_rms: np.ndarray      # (n,) RMS residual of the fits, rad/s
    features: np.ndarray | None = None   # (windows, p): posture_features averaged over each window's rows
    postures: np.ndarray | None = None   # (P, n): the run's postures, every POSTURE_STEP

    def posture_model(self) -> np.ndarray | None:
        """B at the run's postures (P, n, n), or None where the posture model does not hold.

        A window's least squares gives B averaged over its rows' postures (the regression is
        linear in B(q_k) u_k), so 1 s windows smear the postures where the coupling peaks: on
        the double pendulum the model's own PID rule gives wn 6 % higher on the windows' mean
        postures than on the references'. Each entry of B is fitted over the windows as
        sum_m theta_m phi_m(q) with phi (posture_features) averaged over the window's rows, which
        takes the smear out for a B in the basis's span; then B is evaluated at the run's
        postures. Per entry, by leave-one-window-out cross-validation: the fit where it
        predicts the windows left out better than their mean does, else the mean (an entry
        that does not change with the posture beyond the windows' scatter: on the UR5 most
        off-diagonal entries). None if no entry is the fit's, or too few windows."""
        if self.features is None or self.postures is None or len(self.gains) < 3 * self.features.shape[1]:
            return None
        n = len(self.joints)
        upper = np.triu_indices(n)
        Y = self.gains[:, upper[0], upper[1]]                         # (windows, entries)
        F = self.features
        hat = F @ np.linalg.pinv(F)
        leverage = np.clip(np.diag(hat), 0.0, 0.99)
        loo = (Y - hat @ Y) / (1.0 - leverage)[:, None]
        count = len(Y)
        constant = (Y - Y.mean(axis=0)) * count / (count - 1.0)     # the mean's error on a window left out
        fitted = np.sqrt(np.mean(loo ** 2, axis=0)) < np.sqrt(np.mean(constant ** 2, axis=0))
        if not fitted.any():
            return None
        theta, *_ = np.linalg.lstsq(F, Y, rcond=None)
        theta[:, ~fitted] = 0.0
        theta[0, ~fitted] = Y[:, ~fitted].mean(axis=0)                  # the basis's first function is 1
        values = posture_features(self.postures) @ theta              # (P, entries)
        B = np.zeros((len(self.postures), n, n))
        B[:, upper[0], upper[1]] = values
        B[:, upper[1], upper[0]] = values
        positive = np.all(np.linalg.eigvalsh(B) > 0.0, axis=1)
        return B[positive] if positive.any() else None

    def masses(self) -> list[np.ndarray]:
        """M = T B^-1 for the PID's coupled margin: at the run's postures from the posture
        model where it holds; else B as the entry-wise median of BLOCK consecutive windows,
        kept where every joint's input gain is inside its trimmed range (one badly excited
        window must not set the bandwidth of every joint)."""
        posed = self.posture_model()
        if posed is not None:
            return [self.sample_time * np.linalg.inv(B) for B in posed]
        n = len(self.joints)
        q1, q3 = np.quantile(self.gains[:, range(n), range(n)], [0.25, 0.75], axis=0)
        low, high = q1 / OUTLIER, q3 * OUTLIER  # a block outside: a badly excited one
        out = []
        for start in range(0, len(self.gains) - BLOCK + 1, BLOCK):
            B = np.median(self.gains[start:start + BLOCK], axis=0)
            B = 0.5 * (B + B.T)
            d = np.diag(B)
            if np.all(d >= low) and np.all(d <= high) and np.all(np.linalg.eigvalsh(B) > 0.0):
                out.append(self.sample_time * np.linalg.inv(B))
        if not out:
            raise ValueError("no block of windows gives a consistent input-gain matrix: excite longer")
        return out

    def estimates(self, effort_limits: Sequence[float]) -> list[JointEstimate]:
        """Per joint the input gain's range (TRIM quantiles) and median and the median
        inertia, over the run's postures from the posture model where it holds, else over
        the windows."""
        T = self.sample_time
        posed = self.posture_model()
        gains = self.gains if posed is None else posed
        where = (f"{self.windows} windows of {WINDOW} s" if posed is None else
                 f"{len(posed)} postures of the run, B fitted over {self.windows} windows of {WINDOW} s")
        diag = gains[:, range(len(self.joints)), range(len(self.joints))]
        inertia = np.array([np.diag(self.sample_time * np.linalg.inv(B)) for B in gains])
        out = []
        for i, joint in enumerate(self.joints):
            b = diag[:, i]
            low, high = np.quantile(b, [TRIM, 1.0 - TRIM])
            out.append(JointEstimate(
                joint=joint, sample_time=T, input_gain=(float(low), float(np.median(b)), float(high)),
                inertia=float(np.median(inertia[:, i])), effort_limit=float(effort_limits[i]),
                viscous_friction=float(self.viscous[i]), coulomb_friction=float(self.coulomb[i]),
                source="bag",
                notes=[f"{where}; fit residual {self.fit_rms[i]:.3g} rad/s"]))
        return out


def estimate(bag: Path | str, joints: Sequence[str], sample_time: float | None = None) -> BagEstimate:
    """The windows' least squares over the joints' recorded samples (module docstring)."""
    T, k, q, v, u = read_joints(bag, joints, sample_time)
    return estimate_samples(joints, T, k, q, v, u, source=f"bag {bag}")


def estimate_samples(joints: Sequence[str], T: float, k: np.ndarray, q: np.ndarray, v: np.ndarray,
                     u: np.ndarray, *, source: str = "the samples") -> BagEstimate:
    """The windows' least squares (module docstring) on arrays: sample indices k (sorted),
    positions, velocities (NaN: not measured, differenced) and applied torques, (N, n)."""
    n = len(joints)
    if not np.isfinite(v).all():  # no measured velocity: the backward difference, as the controllers do
        v = np.vstack([np.zeros((1, n)), np.diff(q, axis=0) / T])
    # consecutive samples only: a gap (a lost state) would mix two samples' differences; and no
    # velocity reversal within the sample: there the Coulomb torque switches between +-fc in
    # a way no regressor at the sample's start describes
    moving = (np.abs(v[:-1]) > REVERSAL_VELOCITY) & (np.sign(v[:-1]) == np.sign(v[1:]))  # (k, n)
    ok = (np.diff(k) == 1) & np.isfinite(u[:-1]).all(axis=1)
    dv = np.diff(v, axis=0)
    t = k[:-1] * T
    width, hop = int(round(WINDOW / T)), int(round(HOP / T))
    starts = range(int(np.searchsorted(t, MIN_TIME)), t.size - width + 1, hop)
    minimum = max(width // 4, 2 * (4 * n + 3 + n * n + n * (n + 1) // 2))
    gains, viscous, coulomb, residual, features = [], [], [], [], []
    for start in starts:
        window = np.arange(start, start + width)
        # every joint out of its stick band over the whole row: within it Coulomb friction
        # holds the joint, and no linear relation between torque and acceleration holds
        rows = window[ok[window] & moving[window].all(axis=1)]
        if rows.size < minimum:
            continue
        fit = _fit_window(rows, t, q, v, u, dv)
        if fit is not None:  # else: not a mass matrix's inverse (too little excitation)
            gains.append(fit[0])
            features.append(posture_features(q[rows]).mean(axis=0))
            viscous.append(fit[1])
            coulomb.append(fit[2])
            residual.append(fit[3])
    if not gains:
        raise ValueError(f"{source}: no window of {WINDOW} s gave an input-gain estimate; is it an "
                         "excitation run (nbc run --experiment excitation) with every joint moving?")
    step = max(1, int(round(POSTURE_STEP / T)))
    return BagEstimate(joints=list(joints), sample_time=T, gains=np.array(gains),
                       viscous=np.median(viscous, axis=0), coulomb=np.median(coulomb, axis=0),
                       windows=len(gains), fit_rms=np.median(residual, axis=0),
                       features=np.array(features), postures=q[int(np.searchsorted(k * T, MIN_TIME))::step])


def _design(rows: np.ndarray, t: np.ndarray, q: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The window's regressors, one row per sample, in the order _fit_window unpacks them:
    u (n), q (n), v (n), 1, tau, tau^2, sign(v) (n), u_j (q_l - mean q_l) (n x n, l-major),
    v_a v_b (a <= b). Every joint's Coulomb sign enters every joint's equation: the arm
    answers F sign(v) through the whole of M^-1, so on a coupled arm the other joints'
    friction accelerates joint i too (T (M^-1)_ij F_j sign(v_j)); left out, it is what the
    PID's torque against friction shares with the residual, and B's small eigenvalue came out
    ~10 % high on the double pendulum (J 7 % low). The products v_a v_b are the Coriolis and
    centrifugal torques, quadratic in the velocities (without them the viscous coefficients
    take them). u_j (q_l - mean q_l): the input gain changes with the posture within the window
    (B(q) = B0 + sum_l B1_l (q_l - mean q_l), first order), so B0 is the window's mean posture's
    and the rest is not left to bias it."""
    n = q.shape[1]
    tau = (t[rows] - t[rows].mean()) / WINDOW
    dq = q[rows] - q[rows].mean(axis=0)
    vv = [v[rows, a] * v[rows, b] for a in range(n) for b in range(a, n)]
    return np.column_stack([u[rows], q[rows], v[rows], np.ones(rows.size), tau, tau * tau, np.sign(v[rows]),
                            *(u[rows] * dq[:, [l]] for l in range(n)), *vv])


def _fit_window(rows: np.ndarray, t: np.ndarray, q: np.ndarray, v: np.ndarray, u: np.ndarray,
                dv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """One window's least squares (module docstring, _design): T M^-1 at the window's mean
    posture (symmetrized), the viscous and Coulomb friction, the fit's RMS residual; None when
    the estimate is not positive definite (not a mass matrix's inverse: too little excitation)."""
    n = q.shape[1]
    X = _design(rows, t, q, v, u)
    scale = np.maximum(np.max(np.abs(X), axis=0), 1e-300)
    theta, *_ = np.linalg.lstsq(X / scale, dv[rows], rcond=None)   # every joint's equation at once
    theta = theta / scale[:, None]                                 # (regressors, n)
    B_d, V = theta[:n].T, theta[2 * n:3 * n].T
    signs = theta[3 * n + 3:4 * n + 3].T                           # -B_d F: the sampled Coulomb torques
    res = np.sqrt(np.mean((X @ theta - dv[rows]) ** 2, axis=0))
    B = sampled_to_continuous(B_d, V)
    B = 0.5 * (B + B.T)
    if not np.all(np.linalg.eigvalsh(B) > 0.0):
        return None
    # dv = B_d (u - F sign(v)) + V v + ...: the sign coefficients are -B_d F and V = -B D (to first
    # order in T), through the whole matrices (a joint's friction moves the others too)
    fc = -np.diag(np.linalg.solve(B_d, signs))
    return B, -np.diag(np.linalg.solve(B, V)), fc, res


def sampled_to_continuous(B_d: np.ndarray, V: np.ndarray) -> np.ndarray:
    """T M^-1 from the sampled model's input gain B_d and velocity coefficients V (dv = B_d u
    + V v + ...). Over one sample the velocity-dependent torques (viscous friction, the
    linearized Coriolis) already act on the velocity the torque builds up: with A = I + V =
    e^(-T M^-1 D), B_d = (M^-1 D)^-1 (I - A) M^-1, so T M^-1 = -log(I + V) (-V)^-1 B_d =
    (I - V/2 + V^2/3 - ...) B_d. On the double pendulum (light links, M nearly singular,
    0.05 N m s/rad of damping: a 10 ms mode) B_d is 13 % below T M^-1; on the ITL arm 0.3 %."""
    n = V.shape[0]
    series = np.eye(n) - V / 2.0 + V @ V / 3.0 - V @ V @ V / 4.0
    return series @ B_d


def bag_joints(bag: Path | str) -> tuple[list[str], dict[str, float]]:
    """The joints of a run's bag and their effort limits, from metadata.yaml's custom_data
    (`nbc run` writes joints= and effort_limit.<joint>=)."""
    from neural_block_control.bag import reader

    custom = reader.custom_data(bag)
    joints = [j for j in str(custom.get("joints", "")).split(",") if j]
    if not joints:
        raise ValueError(f"bag {bag}: its metadata names no joints (custom_data joints=...); record it "
                         "with nbc run, or give the joints")
    limits = {j: float(custom[f"effort_limit.{j}"]) for j in joints if f"effort_limit.{j}" in custom}
    missing = [j for j in joints if j not in limits]
    if missing:
        raise ValueError(f"bag {bag}: no effort_limit.<joint> in its metadata for {', '.join(missing)}")
    return joints, limits

