"""Each joint's input gain, inertia and friction from a recorded excitation run, for an arm
without a model (`nbc tune --from-bag`, docs/robots.md "Tuning from a bag").

The samples are read as `nbc identify` reads them (bag/identify.py: position, measured or
differenced velocity, the torque applied over each sample). Over windows of WINDOW seconds,
per joint i, least squares on

    v_i(k+1) - v_i(k) = sum_j B_ij u_j(k)                 the input gains, B = T M^-1
                        + sum_j (G_ij q_j(k) + D_ij v_j(k)) gravity, coupling and viscous
                                                            friction, linearized over the window
                        + F_i sign(v_i(k))                  Coulomb friction
                        + a_i + b_i t + c_i t^2             what drifts slowly

over the samples where no joint is near a velocity reversal (its Coulomb torque switches
within the sample there), so B is the whole input-gain matrix of the window's posture (the
excitation shakes every joint at its own frequency, so their torques can be told apart). The
torque the excitation scenario adds to the command (core/excitation.py), a function of time
alone, is what identifies B: the closed loop's own torque is a function of the state the fit
also regresses on. B is the sampled model's; over a sample the velocity-dependent torques
already act on what the torque builds up, so T M^-1 = (I - D/2 + D^2/3 - ...) B
(`sampled_to_continuous`: 13 % on the double pendulum, whose M is nearly singular). Then
M = T B^-1, the viscous and Coulomb friction -D_ii / B_ii and -F_i / B_ii. The windows are 1 s
long (0.25 s ones scattered: a 20 % bias from what the loop's torque shares with the
linearization's residual); they sweep the workspace the excitation covers, their spread is
the input gain's range there, as from_model's postures are on the model.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from neural_block_control.bag.identify import read_samples
from neural_block_control.params.tuning import JointEstimate

WINDOW = 1.0            # s
HOP = 0.25             # s
TRIM = 0.1              # the input gain range: the 10 % and 90 % quantiles over the windows
BLOCK = 2               # windows whose median is one posture's input-gain matrix
OUTLIER = 1.5           # blocks whose input gain leaves [q25 / 1.5, q75 * 1.5] are left out
MIN_TIME = 0.5          # s: the start (envelope still flat) is left out
REVERSAL_VELOCITY = 0.05  # rad/s: rows where a joint is slower than this, or reverses, are left out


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

    def masses(self) -> list[np.ndarray]:
        """M = T B^-1 for the PID's coupled margin: B as the entry-wise median of BLOCK
        consecutive windows, kept where every joint's input gain is inside its trimmed range
        (one badly excited window must not set the bandwidth of every joint)."""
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
        T = self.sample_time
        diag = self.gains[:, range(len(self.joints)), range(len(self.joints))]
        inertia = np.array([np.diag(self.sample_time * np.linalg.inv(B)) for B in self.gains])
        out = []
        for i, joint in enumerate(self.joints):
            b = diag[:, i]
            low, high = np.quantile(b, [TRIM, 1.0 - TRIM])
            out.append(JointEstimate(
                joint=joint, sample_time=T, input_gain=(float(low), float(np.median(b)), float(high)),
                inertia=float(np.median(inertia[:, i])), effort_limit=float(effort_limits[i]),
                viscous_friction=float(self.viscous[i]), coulomb_friction=float(self.coulomb[i]),
                source="bag",
                notes=[f"{self.windows} windows of {WINDOW} s; fit residual {self.fit_rms[i]:.3g} rad/s"]))
        return out


def estimate(bag: Path | str, joints: Sequence[str], sample_time: float | None = None) -> BagEstimate:
    """The windows' least squares over the joints' recorded samples (module docstring)."""
    samples = []
    for joint in joints:
        s, sample_time = read_samples(bag, joint, sample_time)
        samples.append(s)
    assert sample_time is not None
    T = sample_time
    common = set(samples[0].k.tolist())
    for s in samples[1:]:
        common &= set(s.k.tolist())
    k = np.array(sorted(common), dtype=np.int64)

    def column(s: object, name: str) -> np.ndarray:
        index = {int(x): i for i, x in enumerate(s.k.tolist())}  # type: ignore[attr-defined]
        values = getattr(s, name)
        return np.array([values[index[int(x)]] for x in k])

    q = np.column_stack([column(s, "position") for s in samples])
    v = np.column_stack([column(s, "velocity") for s in samples])
    u = np.column_stack([column(s, "applied") for s in samples])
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
    minimum = max(width // 4, 2 * (3 * n + 4))
    gains, viscous, coulomb, residual = [], [], [], []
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
            viscous.append(fit[1])
            coulomb.append(fit[2])
            residual.append(fit[3])
    if not gains:
        raise ValueError(f"{source}: no window of {WINDOW} s gave an input-gain estimate; is it an "
                         "excitation run (nbc run --experiment excitation) with every joint moving?")
    return BagEstimate(joints=list(joints), sample_time=T, gains=np.array(gains),
                       viscous=np.median(viscous, axis=0), coulomb=np.median(coulomb, axis=0),
                       windows=len(gains), fit_rms=np.median(residual, axis=0))


def _fit_window(rows: np.ndarray, t: np.ndarray, q: np.ndarray, v: np.ndarray, u: np.ndarray,
                dv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """One window's least squares, per joint (module docstring): T M^-1 (symmetrized), the
    viscous and Coulomb friction, the fit's RMS residual; None when the estimate is not
    positive definite (not a mass matrix's inverse: too little excitation)."""
    n = q.shape[1]
    tau = (t[rows] - t[rows].mean()) / WINDOW
    common = [u[rows], q[rows], v[rows], np.ones(rows.size), tau, tau * tau]
    B_d, V = np.zeros((n, n)), np.zeros((n, n))
    fc, res = np.zeros(n), np.zeros(n)
    for i in range(n):
        X = np.column_stack([*common, np.sign(v[rows, i])])
        scale = np.maximum(np.max(np.abs(X), axis=0), 1e-300)
        theta, *_ = np.linalg.lstsq(X / scale, dv[rows, i], rcond=None)
        theta = theta / scale
        B_d[i], V[i] = theta[:n], theta[2 * n:3 * n]
        fc[i] = -theta[-1]
        res[i] = float(np.sqrt(np.mean((X @ theta - dv[rows, i]) ** 2)))
    B = sampled_to_continuous(B_d, V)
    B = 0.5 * (B + B.T)
    if not np.all(np.linalg.eigvalsh(B) > 0.0):
        return None
    return B, -np.diag(V) / np.diag(B), fc / np.diag(B), res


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

