"""Gains for an arm from what is known of each joint (docs/robots.md, "Tuning"): the neural block
controller's fixed weights, EKF settings and k1, and the PID by pole placement with a 6 dB gain
margin of the coupled sampled loop. The rules are those the shipped ITL gains follow
(config/controllers/neural.yaml and pid.yaml, docs/tuning.md), written so that they need only
per-joint quantities: the input gain b_i = T (M^-1)_ii over the workspace, the inertia M_ii,
the friction and the torque limit. Those come from the model along the references
(`from_model`) or from a recorded run (app/tune_bag.py).

This module derives; app/tune.py writes the files and checks them in simulation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterator, Sequence

import numpy as np

from neural_block_control.core.pid_loop import closed_loop_matrices
from neural_block_control.core.references import Reference
from sim_plant.model import ArmModel
from sim_plant.robot import Robot

BETA = 0.001            # tanh(beta x): near-linear over any joint's range (docs/tuning.md)
LOOP_GAIN = 0.5         # true input gain / w2' at the workspace's largest gain
K1 = 0.6                # block-1 pole, eq. (20): the shipped shoulder's
P0_BETA2 = 0.9          # p0 beta^2 of block 1 (the shipped 9e5 at beta = 0.001)
P0_BETA2_BLOCK2 = 9e-4  # p0 beta^2 of block 2: small, the initial weights are the kinematic model
Q1_BETA2 = 1.0e-8       # q beta^2 of block 1 (the shipped shoulder's 0.01)
R1 = 1.0e-6             # block-1 innovation covariance (rad^2)
R2 = 1.0e-2             # block-2 innovation covariance ((rad/s)^2)
Q2_GAIN_PRODUCT = 1.5e-3 * 0.452 / 3.0  # q2 beta^2 times b/T: a third of the shipped ITL product
# the delay-aware law [D4]-[D8] (docs/delay.md, "Gains for the delay"; derived arms: docs/robots.md,
# "Gains for a delay")
DELAY_W2_MARGIN = 1.1   # w2' / the workspace's largest input gain: the predictor's gain, near the true one
DELAY_K1 = 0.7          # block-1 pole (20) under delay: neural_delay.yaml's
DELAY_K2 = 0.5          # block-2 pole (23) instead of the dead-beat (25): neural_delay.yaml's
DELAY_Q2_SHARE = 1.0 / 3.0  # block-2 learning (ekf2.q) a third of the delay-free rule's: on a light,
                            # coupled arm faster learning diverged within 20 s (docs/robots.md)
GAIN_MARGIN = 2.0       # every PID gain doubled: 6 dB
FILTER_SHARE = 0.2      # derivative filter T/5
POSTURES = 60           # workspace samples for the gains and the margin
WN_RANGE = (1.0, 2000.0)


@dataclass
class JointEstimate:
    """What tuning needs of one joint. input_gain: T (M^-1)_ii (rad/s per N m over one
    sample) at the workspace samples (min, median, max); inertia: M_ii (kg m^2), median."""

    joint: str
    sample_time: float
    input_gain: tuple[float, float, float]
    inertia: float
    effort_limit: float
    viscous_friction: float = 0.0
    coulomb_friction: float = 0.0
    source: str = "model"
    notes: list[str] = field(default_factory=list)


def workspace(refs: Sequence[Reference], duration: float, points: int = POSTURES) -> np.ndarray:
    """Postures along the references: `points` times spread over the run, (points, n)."""
    times = np.linspace(0.0, duration, points)
    return np.array([[r.position(float(t)) for r in refs] for t in times])


def from_model(robot: Robot, refs: Sequence[Reference], sample_time: float, duration: float
               ) -> tuple[list[JointEstimate], list[np.ndarray]]:
    """Per joint, the input gain and inertia over the references' workspace on the nominal
    model (no payload); also M at each posture, for the coupled PID margin."""
    model = ArmModel.from_robot(robot)
    masses = [model.mass_matrix(q) for q in workspace(refs, duration)]
    return from_masses(robot.joint_names, [j.effort_limit for j in robot.joints], masses, sample_time,
                       [j.viscous_friction for j in robot.joints], [j.coulomb_friction for j in robot.joints]), masses


def from_masses(joints: Sequence[str], effort_limits: Sequence[float], masses: Sequence[np.ndarray],
                sample_time: float, viscous: Sequence[float], coulomb: Sequence[float], source: str = "model",
                notes: Sequence[str] = ()) -> list[JointEstimate]:
    """Per joint, the input gain T (M^-1)_ii (min, median, max) and the inertia M_ii (median)
    over M at the workspace's postures, from a model or from an identified one."""
    gains = np.array([np.diag(np.linalg.inv(M)) for M in masses]) * sample_time
    inertia = np.array([np.diag(M) for M in masses])
    out = []
    for i, joint in enumerate(joints):
        b = gains[:, i]
        out.append(JointEstimate(joint=joint, sample_time=sample_time,
                                 input_gain=(float(b.min()), float(np.median(b)), float(b.max())),
                                 inertia=float(np.median(inertia[:, i])), effort_limit=float(effort_limits[i]),
                                 viscous_friction=float(viscous[i]), coulomb_friction=float(coulomb[i]),
                                 source=source, notes=list(notes)))
    return out


# ------------------------------------------------------------------------------ neural
def neural(est: JointEstimate, expected_delay: float = 0.0) -> tuple[dict[str, Any], list[str]]:
    """joint_controller parameters of the neural block controller, and the comment lines
    that say where each comes from. The velocity source is the experiment's (`/**`).

    expected_delay > 0 (s): gains for the delay-aware law instead, which acts on a torque that
    arrives that long after the sample instant: w2' near the true input gain (the predictor
    applies the committed torque with it), k1 0.7 and k2 0.5 as in neural_delay.yaml, block 2
    learning a third as fast as without delay. The paper's gains with expected_delay set are
    not this: their w2' (twice the true gain) puts the predictor off by the difference, and the
    loop diverges at a delay they would survive with expected_delay 0 (docs/robots.md, "Gains
    for a delay")."""
    if not (math.isfinite(expected_delay) and expected_delay >= 0.0):
        raise ValueError(f"expected_delay {expected_delay!r}: must be a finite number of seconds >= 0")
    T = est.sample_time
    b_min, b_med, b_max = est.input_gain
    delayed = expected_delay > 0.0
    w2 = b_max * DELAY_W2_MARGIN if delayed else b_max / LOOP_GAIN
    q2 = Q2_GAIN_PRODUCT / (b_med / T) / BETA**2 * (DELAY_Q2_SHARE if delayed else 1.0)
    params = {
        "joint": est.joint, "controller_type": "neural", "tau_max": est.effort_limit,
        "activation": "tanh", "beta": BETA,
        "block1_terms": ["S(chi1)"], "block2_terms": ["S(chi1)", "S(chi2)"],
        "w1_prime": T, "w2_prime": w2,
        "w1_initial": [1.0 / BETA], "w2_initial": [0.0, 1.0 / BETA],
        "ekf1": {"p0": P0_BETA2 / BETA**2, "q": Q1_BETA2 / BETA**2, "r": R1, "eta": 1.0},
        "ekf2": {"p0": P0_BETA2_BLOCK2 / BETA**2, "q": q2, "r": R2, "eta": 1.0},
        "k1": DELAY_K1 if delayed else K1, "k2": DELAY_K2 if delayed else 0.0,
    }
    if delayed:
        params["expected_delay"] = float(expected_delay)
    w2_line = (f"w2_prime = {w2 / T:.4g} T = {DELAY_W2_MARGIN} x the largest input gain: the delay-aware "
               f"law's predictor applies the committed torque with it, so near the true gain, not below it"
               if delayed else
               f"w2_prime = {w2 / T:.4g} T = the largest input gain / {LOOP_GAIN}: the loop gain g = true / w2' "
               f"stays in {LOOP_GAIN * b_min / b_max:.2f} .. {LOOP_GAIN}, clear of the chattering mode near z = -1")
    k_line = (f"k1 = {DELAY_K1}, k2 = {DELAY_K2} (neural_delay.yaml's: the velocity block converges in a few "
              f"samples instead of dead-beat), expected_delay = {1e3 * expected_delay:.3g} ms; tau_max = the "
              "effort limit"
              if delayed else
              f"k1 = {K1}, k2 = 0 (the paper's dead-beat sliding manifold (25)); tau_max = the effort limit")
    comments = [
        f"input gain T (M^-1)_ii over the workspace ({est.source}): {b_min / T:.4g} .. {b_max / T:.4g} T "
        f"(median {b_med / T:.4g} T)",
        f"w1_prime = T: block 1 is the kinematics q(k+1) = q + T dq",
        w2_line,
        f"beta = {BETA}, tanh: S is near-linear, so only q beta^2 and p0 beta^2 matter (hence the large q, p0)",
        f"block 1: p0 beta^2 = {P0_BETA2}, q beta^2 = {Q1_BETA2:g}, r = {R1:g} (the shipped ITL values)",
        f"block 2: p0 beta^2 = {P0_BETA2_BLOCK2:g} (the initial weights are the kinematic model: a large p0 "
        "made the first samples' updates large, a 10-40 mrad start on an arm whose home is far from 0)",
        f"block 2: q = {q2:.4g}, so that q beta^2 x (b / T) = {q2 * BETA**2 * b_med / T:.3g}: a third of the product "
        "the shipped ITL gains have (1500 at 0.452 T, 50 at 10.6 T)"
        + (", and a third of that under the delay" if delayed else "")
        + "; the learning rate times the loop gain is what chatters, so a joint with a larger input gain "
        f"learns more slowly; r = {R2:g}",
        k_line,
        "initial weights 1/beta: the identifier starts as the kinematic model",
    ]
    return params, comments


# ------------------------------------------------------------------------------ PID
def pid(est: JointEstimate, wn: float) -> dict[str, Any]:
    """Pole placement (s + wn)^3 on J: kp = 3 J wn^2, ki = J wn^3, kd = 3 J wn; derivative
    filter T/5; back-calculation anti-windup sqrt(Ti Td) = sqrt(3) / wn."""
    J = est.inertia
    return {"joint": est.joint, "controller_type": "pid", "tau_max": est.effort_limit,
            "pid": {"kp": 3.0 * J * wn**2, "ki": J * wn**3, "kd": 3.0 * J * wn,
                    "derivative_filter": FILTER_SHARE * est.sample_time,
                    "antiwindup_time": math.sqrt(3.0) / wn}}


#: postures whose closed loops are built and solved at once by _radii: a batch solves each in
#: about half the time alone, and a check that stops at the first unstable posture solves at
#: most this many more than it needs
RADII_BATCH = 16


def _radii(masses: Sequence[np.ndarray], inertia: np.ndarray, wn: np.ndarray | float, T: float,
           scale: float, delay: float) -> Iterator[float]:
    """The sampled closed loop's largest |eigenvalue| at each posture, in order, RADII_BATCH
    postures at a time (see pid_loop)."""
    n = inertia.size
    wn = np.broadcast_to(np.asarray(wn, dtype=float), (n,))
    kp, ki, kd = scale * 3.0 * inertia * wn**2, scale * inertia * wn**3, scale * 3.0 * inertia * wn
    filters = np.full(n, FILTER_SHARE * T)
    for first in range(0, len(masses), RADII_BATCH):
        loops = closed_loop_matrices(masses[first:first + RADII_BATCH], kp, ki, kd, filters, T, delay)
        yield from np.max(np.abs(np.linalg.eigvals(loops)), axis=1).tolist()


def pid_loop(masses: Sequence[np.ndarray], inertia: np.ndarray, wn: np.ndarray | float, T: float,
             scale: float, delay: float = 0.0) -> float:
    """The largest |eigenvalue| over the postures of the sampled closed loop: the arm M q'' =
    u (frozen M, friction left out: it only damps) under the PIDs of core.controllers (derivative
    filtered on the position difference), joint i placed at wn_i, with every gain times
    `scale`, each command acting `delay` after its sample instant (core/pid_loop.py)."""
    return max(_radii(masses, inertia, wn, T, scale, delay))


def stable(masses: Sequence[np.ndarray], inertia: np.ndarray, wn: np.ndarray | float, T: float,
           scale: float, delay: float = 0.0) -> bool:
    """pid_loop(...) < 1, stopping at the first posture that is not."""
    return all(r < 1.0 for r in _radii(masses, inertia, wn, T, scale, delay))


def stable_with_margin(masses: Sequence[np.ndarray], inertia: np.ndarray, wn: np.ndarray | float,
                       T: float, margin: float = GAIN_MARGIN, delay: float = 0.0) -> bool:
    """Stable for every gain scale in [1 / margin, margin] (checked at 0.5, 1, 1.5 and margin):
    a (s + wn)^3 PID is only conditionally stable, a plant 9x heavier than J destabilizes it,
    so a gain margin downwards is checked too. Stops at the first posture and scale that is
    not."""
    return all(stable(masses, inertia, wn, T, s, delay) for s in (margin, 1.0, 1.5, 1.0 / margin))


def bracket(ok: Any, low: float, high: float, ratio: float = 1.005) -> tuple[float, float]:
    """Where ok(x) stops holding in [low, high], by geometric bisection until high / low <=
    ratio: (the largest x found ok, the smallest found not ok or high). ok(low) assumed."""
    while high / low > ratio:
        mid = math.sqrt(low * high)
        low, high = (mid, high) if ok(mid) else (low, mid)
    return low, high


def _bisect(ok: Any, low: float, high: float) -> float:
    """The largest x in [low, high] with ok(x) (to 0.5 %), ok(low) assumed."""
    return bracket(ok, low, high)[0]


#: largest_wn's results by their inputs' bytes: composing an experiment for a URDF arm derives
#: its PID, and the same arm is composed again and again (nbc tune, compare, the tests)
_WN_CACHE: dict[tuple, np.ndarray] = {}
_WN_CACHE_MAX = 1000


def largest_wn(masses: Sequence[np.ndarray], inertia: np.ndarray, T: float,
               margin: float = GAIN_MARGIN, per_joint: bool = True, delay: float = 0.0) -> np.ndarray:
    """Per joint the largest wn (rad/s) that keeps the gain margin of the coupled sampled
    loop at every posture: first each joint alone (M_ii over the postures), then the
    largest common fraction of those that the coupled loop takes, then each joint raised in
    turn as far as the coupled loop allows. per_joint=False: one wn for all (bisection).
    `delay`: each command acts that long after its sample instant (docs/delay.md)."""
    inertia = np.asarray(inertia, dtype=float)
    masses = [np.asarray(M, dtype=float) for M in masses]
    key = (tuple((M.shape, M.tobytes()) for M in masses), inertia.tobytes(), float(T), float(margin),
           bool(per_joint), float(delay))
    if key not in _WN_CACHE:
        if len(_WN_CACHE) >= _WN_CACHE_MAX:  # a long-lived process tuning many arms
            _WN_CACHE.clear()
        _WN_CACHE[key] = _largest_wn(masses, inertia, T, margin, per_joint, delay)
    return _WN_CACHE[key].copy()


def _largest_wn(masses: Sequence[np.ndarray], inertia: np.ndarray, T: float, margin: float,
                per_joint: bool, delay: float) -> np.ndarray:
    n = inertia.size
    low, high = WN_RANGE
    if not stable_with_margin(masses, inertia, low, T, margin, delay):
        raise ValueError(f"no PID bandwidth above {low} rad/s keeps a {20 * math.log10(margin):.0f} dB "
                         f"gain margin at T = {T}")
    if not per_joint:
        return np.full(n, _bisect(lambda w: stable_with_margin(masses, inertia, w, T, margin, delay), low, high))
    alone = np.array([_bisect(lambda w, i=i: stable_with_margin([np.array([[M[i, i]]]) for M in masses],
                                                               inertia[i:i + 1], w, T, margin, delay), low, high)
                      for i in range(n)])
    share = _bisect(lambda s: stable_with_margin(masses, inertia, s * alone, T, margin, delay), low / high, 1.0)
    wn = share * alone
    for i in range(n):
        def raised(w: float, i: int = i) -> bool:
            trial = wn.copy()
            trial[i] = w
            return stable_with_margin(masses, inertia, trial, T, margin, delay)
        wn[i] = _bisect(raised, wn[i], alone[i])
    return wn


def decoupled_masses(estimates: Sequence[JointEstimate]) -> list[np.ndarray]:
    """Without a model (a bag), each joint alone: M = diag(1 / b) at the largest and the
    median input gain (the coupling is then unknown: see app/tune_bag.py)."""
    T = estimates[0].sample_time
    return [np.diag([T / e.input_gain[k] for e in estimates]) for k in (1, 2)]
