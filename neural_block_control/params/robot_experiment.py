"""A paper-like experiment for any arm: one reference per joint from the paper's family, scaled
to the joint's range and limits, and the check that a reference is feasible at all
(docs/robots.md, "References" and "Feasibility").

The family, section V.C, moved to start from the joint's home posture h:

    x_d(t) = h + (1 - e^{d t^3}) (b + c sin(omega t))

For each joint, on the side of h with more room: amplitude A = 0.8 of that room (at most
1 rad), b = 0.6 A, c = 0.4 A, so x_d stays between h and h +- A; omega cycles through 5, 1, 3,
2, 4, 1.5, 2.5 rad/s over the joints (the paper's 5 and 1 first) so the joints do not move in
step. Each joint's side is the one where the input gains T (M^-1)_ii vary least over the
motion (away from postures where axes line up), and the amplitudes shrink until no joint's
gain varies more than MAX_GAIN_SPREAD times. Then, on the nominal model (Pinocchio RNEA plus
the friction), the trajectory is slowed and shrunk until every joint needs at most TORQUE_SHARE of its effort limit and moves at
most at VELOCITY_SHARE of its velocity limit: what is left is the controller's margin.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from neural_block_control.core.references import PaperReference, Reference
from neural_block_control.loop.safety import SafetyConfig
from sim_plant.model import ArmModel
from sim_plant.robot import Robot

OMEGAS = (5.0, 1.0, 3.0, 2.0, 4.0, 1.5, 2.5)   # rad/s, cycled over the joints
ENVELOPE_D = -2.0                                # 1/s^3, the paper's shoulder
ROOM_SHARE = 0.8          # of the room between home and the nearer limit on the chosen side
MAX_AMPLITUDE = 1.0       # rad (m for a prismatic joint: 0.05)
UNLIMITED_ROOM = math.pi  # rad: the room of a joint without position limits
TORQUE_SHARE = 0.6        # of the effort limit the reference may need (inverse dynamics)
VELOCITY_SHARE = 0.5      # of the velocity limit
CHECK_STEP = 4            # samples between the points the design checks
MAX_GAIN_SPREAD = 2.5     # max / min of a joint's input gain T (M^-1)_ii over the motion
TORQUE_TOLERANCE = 1e-9   # N m: a torque this close to the safety controller's bound is within it


@dataclass
class Need:
    """What a reference needs of one joint along a run (inverse dynamics, friction included)."""

    joint: str
    peak_torque: float        # N m
    peak_time: float          # s
    effort_limit: float       # N m
    over_fraction: float      # of the samples with |tau| > the limit
    first_over_time: float    # s, NaN if never over
    peak_velocity: float      # rad/s
    velocity_limit: float
    position_range: tuple[float, float] = (-math.inf, math.inf)   # rad: the joint's end stops
    farthest_out: float = math.nan      # rad: the reference's value farthest beyond them, NaN if never
    first_out_time: float = math.nan    # s, NaN if never out
    # the safety layer's safety controller (loop/safety.py safety_controller_bounds) along the reference:
    bounded_fraction: float = 0.0       # of the samples whose torque it would bound
    first_bounded_time: float = math.nan   # s, NaN if never
    bounded_torque: float = math.nan    # N m needed then ...
    bounded_to: float = math.nan        # ... and the most it allows there

    @property
    def within_torque(self) -> bool:
        return self.peak_torque <= self.effort_limit

    @property
    def within_range(self) -> bool:
        return math.isnan(self.first_out_time)

    @property
    def within_safety_controller(self) -> bool:
        return math.isnan(self.first_bounded_time)

    @property
    def feasible(self) -> bool:
        return self.within_torque and self.within_range and self.within_safety_controller

    def warning(self) -> str:
        """What the reference asks that the joint cannot give, and when."""
        parts = []
        if not self.within_torque:
            parts.append(f"needs {self.peak_torque:.3g} N m at t = {self.peak_time:.3f} s against its "
                         f"{self.effort_limit:.3g} N m limit (over it for {100 * self.over_fraction:.2g} % of "
                         f"the run, first at t = {self.first_over_time:.3f} s)")
        if not self.within_range:
            lo, hi = self.position_range
            parts.append(f"leaves the joint's range [{lo:.4g}, {hi:.4g}] rad at t = {self.first_out_time:.3f} s "
                         f"(to {self.farthest_out:.4g} rad), where the arm has its end stops")
        if not self.within_safety_controller:
            parts.append(f"needs {self.bounded_torque:.3g} N m at t = {self.first_bounded_time:.3f} s where the "
                         f"safety layer's safety controller allows {self.bounded_to:.3g} N m (too fast toward a "
                         f"soft limit or past it; bounded on {100 * self.bounded_fraction:.2g} % of the run)")
        return f"joint {self.joint}: the reference " + " and ".join(parts) + ": no controller can track it there"


def _room(robot: Robot, i: int) -> tuple[float, float]:
    j, h = robot.joints[i], robot.home_positions[i]
    up = j.position_upper - h if math.isfinite(j.position_upper) else UNLIMITED_ROOM
    down = h - j.position_lower if math.isfinite(j.position_lower) else UNLIMITED_ROOM
    return up, down


def trajectory(refs: Sequence[Reference], times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, velocities, accelerations of every reference at `times`: arrays (t, n)."""
    values = np.stack([r.evaluate_many(times) for r in refs], axis=1)  # (t, n, 3)
    return values[:, :, 0], values[:, :, 1], values[:, :, 2]


def inverse_dynamics(model: ArmModel, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                     viscous: np.ndarray, coulomb: np.ndarray, coulomb_velocity: float) -> np.ndarray:
    """tau(t) = RNEA(q, dq, ddq) + fv dq + fc tanh(dq / eps) at each row: what the actuators
    must give to follow the trajectory exactly (the plant's friction model)."""
    tau = np.array([model.rnea(a, b, c) for a, b, c in zip(q, dq, ddq)])
    return tau + viscous * dq + coulomb * np.tanh(dq / coulomb_velocity)


def _bounded(safety: SafetyConfig | None, i: int, q: np.ndarray, dq: np.ndarray, tau: np.ndarray,
             gains: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the safety controller would bound joint i's torque tau along q, dq (a mask), with
    its velocity gain at each row's posture (`gains`), and the bound it would set there (NaN
    elsewhere)."""
    bound = np.full(tau.shape, math.nan)
    if safety is None or safety.per_joint["k_velocity"][i] == 0.0:
        return np.zeros(tau.shape, dtype=bool), bound
    for k, (a, b, t, kv) in enumerate(zip(q.tolist(), dq.tolist(), tau.tolist(), gains.tolist())):
        lo, hi = safety.controller_bounds(i, a, b, kv)
        if t < lo - TORQUE_TOLERANCE or t > hi + TORQUE_TOLERANCE:
            bound[k] = lo if t < lo else hi
    return ~np.isnan(bound), bound


def needs(robot: Robot, refs: Sequence[Reference], sample_time: float, duration: float, *,
          payload_mass: float = 0.0, friction_scale: float = 1.0, coulomb_velocity: float = 0.01,
          every: int = 1, safety: SafetyConfig | None = None) -> list[Need]:
    """Per joint, the torque and speed the references need on the plant's own model (payload
    and friction scale included), every `every`-th sample of the run; with the bridge's
    safety settings, also where its safety controller would bound that torque."""
    steps = max(1, int(round(duration / sample_time)))
    times = np.arange(0, steps, every) * sample_time
    q, dq, ddq = trajectory(refs, times)
    model = ArmModel.from_robot(robot, payload_mass)
    signed = inverse_dynamics(model, q, dq, ddq, friction_scale * robot.array("viscous_friction"),
                              friction_scale * robot.array("coulomb_friction"), coulomb_velocity)
    tau = np.abs(signed)
    gains = (np.array([safety.velocity_gains(row) for row in q.tolist()]) if safety is not None
             and any(safety.per_joint["k_velocity"]) else np.zeros(q.shape))
    out = []
    for i, joint in enumerate(robot.joints):
        bounded, bound = _bounded(safety, i, q[:, i], dq[:, i], signed[:, i], gains[:, i])
        b = int(np.argmax(bounded))
        over = tau[:, i] > joint.effort_limit
        k = int(np.argmax(tau[:, i]))
        lo, hi = joint.position_lower, joint.position_upper
        beyond = np.maximum(q[:, i] - hi, lo - q[:, i])   # > 0 where the reference is past a stop
        out_of_range = beyond > 0.0
        far = int(np.argmax(beyond))
        out.append(Need(joint=joint.name, peak_torque=float(tau[k, i]), peak_time=float(times[k]),
                        effort_limit=joint.effort_limit, over_fraction=float(np.mean(over)),
                        first_over_time=float(times[np.argmax(over)]) if over.any() else math.nan,
                        peak_velocity=float(np.max(np.abs(dq[:, i]))), velocity_limit=joint.velocity_limit,
                        position_range=(lo, hi),
                        farthest_out=float(q[far, i]) if out_of_range.any() else math.nan,
                        first_out_time=float(times[np.argmax(out_of_range)]) if out_of_range.any() else math.nan,
                        bounded_fraction=float(np.mean(bounded)),
                        first_bounded_time=float(times[b]) if bounded.any() else math.nan,
                        bounded_torque=float(signed[b, i]) if bounded.any() else math.nan,
                        bounded_to=float(bound[b]) if bounded.any() else math.nan))
    return out


def _references(home: Sequence[float], b: np.ndarray, c: np.ndarray, d: np.ndarray,
                omega: np.ndarray) -> list[PaperReference]:
    return [PaperReference(float(bi), float(ci), float(di), float(wi), float(h))
            for h, bi, ci, di, wi in zip(home, b, c, d, omega)]


def paper_like(robot: Robot, sample_time: float, duration: float, *,
               coulomb_velocity: float = 0.01) -> dict[str, dict[str, Any]]:
    """Reference-generator parameters (type paper with offset) for every joint of `robot`,
    scaled to its range, velocity and torque limits (module docstring)."""
    n = robot.n
    sign, amplitude = np.ones(n), np.zeros(n)
    for i, joint in enumerate(robot.joints):
        up, down = _room(robot, i)
        sign[i] = 1.0 if up >= down else -1.0
        cap = 0.05 if joint.prismatic else MAX_AMPLITUDE
        amplitude[i] = min(ROOM_SHARE * max(up, down), cap)
    omega = np.array([OMEGAS[i % len(OMEGAS)] for i in range(n)])
    d = np.full(n, ENVELOPE_D)
    horizon = min(duration, 20.0)
    vmax = robot.array("velocity_limit")
    tmax = robot.array("effort_limit")
    model = ArmModel.from_robot(robot)
    sign, amplitude = _away_from_singular(model, robot, sign, amplitude)
    fv, fc = robot.array("viscous_friction"), robot.array("coulomb_friction")
    times = np.arange(0.0, horizon, CHECK_STEP * sample_time)
    for _ in range(30):
        refs = _references(robot.home_positions, sign * 0.6 * amplitude, 0.4 * amplitude, d, omega)
        q, dq, ddq = trajectory(refs, times)
        speed = np.max(np.abs(dq), axis=0) / (VELOCITY_SHARE * vmax)
        torque = np.max(np.abs(inverse_dynamics(model, q, dq, ddq, fv, fc, coulomb_velocity)), axis=0)
        load = torque / (TORQUE_SHARE * tmax)
        if np.all(speed <= 1.0) and np.all(load <= 1.0):
            break
        # too fast: slow the joint down (frequency, and the envelope by the same time scale);
        # too strong: slow down every joint (the coupling) and shrink the joint that is over
        slow = np.where(speed > 1.0, 1.0 / np.maximum(speed, 1.0), 1.0)
        if np.any(load > 1.0):
            slow = np.minimum(slow, 0.85)
            amplitude = np.where(load > 1.0, 0.85 * amplitude, amplitude)
        omega = omega * slow
        d = d * slow ** 3
    return {joint.name: {"joint": joint.name, "type": "paper", "b": float(sign[i] * 0.6 * amplitude[i]),
                         "c": float(0.4 * amplitude[i]), "d": float(d[i]), "omega": float(omega[i]),
                         "offset": float(robot.home_positions[i])}
            for i, joint in enumerate(robot.joints)}


def gain_spread(model: ArmModel, home: Sequence[float], sign: np.ndarray, amplitude: np.ndarray,
                points: int = 9) -> float:
    """max over joints of max / min of (M^-1)_ii over the box the references sweep (every
    joint from home to home + sign A, on a grid along the diagonal and the corners' mix):
    how much a joint's input gain changes across the motion. Near a posture where two axes
    line up (the Panda's joints 1 and 3 at q2 = 0) it grows without bound."""
    h = np.asarray(home, dtype=float)
    rng = np.random.default_rng(0)
    fractions = np.vstack([np.linspace(0.0, 1.0, points)[:, None] * np.ones(h.size),
                           rng.uniform(0.0, 1.0, (3 * points, h.size))])
    gains = np.array([np.diag(np.linalg.inv(model.mass_matrix(h + f * sign * amplitude))) for f in fractions])
    return float(np.max(gains.max(axis=0) / gains.min(axis=0)))


def _away_from_singular(model: ArmModel, robot: Robot, sign: np.ndarray, amplitude: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's side chosen (greedily, base to tip) so the input gains vary least, then
    every amplitude shrunk until no joint's gain varies more than MAX_GAIN_SPREAD times: a
    controller tuned for one input gain must hold over the whole motion."""
    home = robot.home_positions
    for i, joint in enumerate(robot.joints):
        up, down = _room(robot, i)
        options = []
        for side, room in ((1.0, up), (-1.0, down)):
            if room <= 0.0:
                continue
            trial_sign, trial_amp = sign.copy(), amplitude.copy()
            trial_sign[i] = side
            trial_amp[i] = min(ROOM_SHARE * room, 0.05 if joint.prismatic else MAX_AMPLITUDE)
            options.append((gain_spread(model, home, trial_sign, trial_amp), -trial_amp[i], side, trial_amp[i]))
        if options:
            _, _, sign[i], amplitude[i] = min(options)
    for _ in range(20):
        if gain_spread(model, home, sign, amplitude) <= MAX_GAIN_SPREAD:
            break
        amplitude = 0.8 * amplitude
    return sign, amplitude


CHIRP_BAND = (3.0, 60.0)    # rad/s: where the inertia, not gravity or friction, shapes the response
CHIRP_TORQUE_SHARE = 0.3   # of the effort limit the chirp's acceleration may take
CHIRP_SHARE = 0.1           # of the joint's amplitude, at most


def excitation(robot: Robot, references: Mapping[str, Mapping[str, Any]], duration: float
               ) -> dict[str, dict[str, Any]]:
    """paper_chirp references: each paper-like reference with a chirp on top, sweeping
    CHIRP_BAND over the run, up on even joints and down on odd ones so that no two joints are
    shaken at the same frequency at the same time (the estimator tells their torques apart).
    Amplitude: at most CHIRP_SHARE of the motion, and small enough that the chirp's peak
    acceleration times the largest M_ii takes at most CHIRP_TORQUE_SHARE of the limit."""
    model = ArmModel.from_robot(robot)
    refs = [PaperReference(**{k: v for k, v in references[j].items() if k in ("b", "c", "d", "omega", "offset")})
            for j in robot.joint_names]
    postures = np.array([[r.position(float(t)) for r in refs] for t in np.linspace(0.0, min(duration, 20.0), 40)])
    inertia = np.max([np.diag(model.mass_matrix(q)) for q in postures], axis=0)
    low, high = CHIRP_BAND
    out = {}
    for i, joint in enumerate(robot.joints):
        base = dict(references[joint.name])
        span = abs(base["b"]) + abs(base["c"])
        amplitude = min(CHIRP_SHARE * span, CHIRP_TORQUE_SHARE * joint.effort_limit / (inertia[i] * high**2),
                        0.3 * joint.velocity_limit / high)
        omega0, omega1 = (low, high) if i % 2 == 0 else (high, low)
        out[joint.name] = {**base, "type": "paper_chirp", "amplitude": float(amplitude), "omega0": omega0,
                           "omega1": omega1, "duration": float(duration)}
    return out


def check(robot: Robot, refs: Mapping[str, Reference], plant: Mapping[str, Any],
          safety: SafetyConfig | None = None) -> list[Need]:
    """needs() for an experiment's plant parameters and its references, every sample."""
    return needs(robot, [refs[j] for j in robot.joint_names], float(plant["sample_time"]),
                 float(plant["duration"]) or 20.0, payload_mass=float(plant["payload_mass"]),
                 friction_scale=float(plant["friction_scale"]),
                 coulomb_velocity=float(plant["coulomb_velocity"]), safety=safety)
