"""The sampled plant: an arm with friction, actuator saturation, zero-order hold and an
optional encoder model (docs/method.md, "The plant"). The simulator node and the in-process runner
both step this class, so it is written for speed: for two joints the inner loop works on
Python floats (a numpy call costs about 1 us, a float operation about 30 ns) and calls the
dynamics once per sub-step; any other number of joints (a Robot from its URDF,
sim_plant.robot) runs the same scheme on arrays (sim_plant.generic), which the tests hold
equal to the float path to 1e-12 on the same model.

Model: M(q) ddq + C(q, dq) dq + g(q) + tau_f(dq) = sat(tau), tau held over each sample T,
tau_f,i = friction_scale (fv_i dq_i + fc_i coulomb(dq_i)).

Integrator (default "semi_implicit", `substeps` sub-steps of h = T / substeps): semi-implicit
(symplectic) Euler, v+ = v + h a(q, v), q+ = q + h v+, with the friction taken implicitly,
i.e. linearised about v: v+ = v + h (M + h D)^-1 M a, D = d tau_f / d dq (diagonal), M frozen
at the start of the sample (a W-method; M changes little over T). Why:
  * cheap: one dynamics evaluation (Pinocchio ABA, about 1.5 us) per sub-step, against four
    for RK4, which is what the >= 50x real-time budget needs;
  * stable for any Coulomb smoothing: near dq = 0 the tanh friction is a damper of slope
    fc / coulomb_velocity (717 N m s/rad at the shoulder, 173 at the elbow, eigenvalues up to
    ~2000 1/s), which an explicit scheme with h = 0.25 ms only just tolerates and a narrower
    smoothing would make unstable; the implicit friction removes that limit;
  * symplectic: without friction and torque the energy error stays bounded (no drift);
  * accurate enough: first order, but h = 0.25 ms is 1/10 of the sample. Against RK4 with
    100 sub-steps on the paper's 20 s tracking task (computed-torque loop at T = 2.5 ms) the
    joint positions differ by at most 5.8e-5 rad (shoulder) and 1.7e-4 rad (elbow), 5e-5 rad
    at the end; doubling `substeps` halves that. Cost with Pinocchio: ~20 us per sample
    (RK4 x 10 would be ~70 us); with dynamics="closed_form" ~10 us.
integrator="rk4" (classical Runge-Kutta, explicit tanh friction) is kept as the reference.

End stops: a joint with a position range (URDF `<limit lower upper>`) has a rigid, inelastic
stop at each end, as Gazebo enforces a URDF's limits. A joint found past its range at the end
of a sample is put on the stop and its velocity into the stop is taken away; one that rests
against it under a torque pushing out stays there. Each strike (a joint reaching its stop) is
counted and described (`end_stop_strikes`, `drain_end_stop_events`): a real arm would have
struck its hard stop there (docs/robots.md, "End stops"). No shipped run reaches one: the
paper arm's generated URDF gives ±2 pi, and the shipped robots' references stay inside their
ranges.

Coulomb friction (section 3 asks for a treatment that does not chatter at dq = 0):
  * "tanh" (default): fc tanh(dq / coulomb_velocity), smooth; taken implicitly as above, so
    dq settles without oscillating. It cannot hold a load exactly: under a net torque |u| < fc at
    rest the joint creeps at dq = coulomb_velocity atanh(|u| / fc) (5.5 mrad/s at u = fc / 2).
  * "karnopp": stick-slip. For a joint with |dq| < coulomb_velocity (or whose velocity would
    reverse within the sub-step) the Coulomb torque is the one that brings dq to zero at the
    end of the sub-step, limited to +-fc (stick if that suffices, else slip at fc) (a velocity-level, time-stepping form of
    Karnopp's model; both joints stuck at once is a 2-variable box QP solved exactly). It
    holds |u| <= fc with dq = 0 exactly and never chatters; outside the band, fc sign(dq).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin

from sim_plant.generic import Integrator, friction
from sim_plant.model import ArmModel
from sim_plant.native import NativeTanh
from sim_plant.params import ArmParams
from sim_plant.robot import Robot

Accel = Callable[[float, float, float, float, float, float], Sequence[float]]
Mass = Callable[[float, float], tuple[float, float, float]]

DYNAMICS = ("pinocchio", "closed_form")
COULOMB_MODELS = ("tanh", "karnopp")
INTEGRATORS = ("semi_implicit", "rk4")


def _pinocchio_dynamics(model: ArmModel) -> tuple[Accel, Mass]:
    """Float-in, float-out wrappers around ABA and CRBA with preallocated arrays."""
    m, d, aba, crba = model.model, model.data, pin.aba, pin.crba
    qa, va, ta = np.zeros(2), np.zeros(2), np.zeros(2)

    def accel(q1: float, q2: float, v1: float, v2: float, t1: float, t2: float) -> list[float]:
        qa[0] = q1
        qa[1] = q2
        va[0] = v1
        va[1] = v2
        ta[0] = t1
        ta[1] = t2
        return aba(m, d, qa, va, ta).tolist()

    def mass(q1: float, q2: float) -> tuple[float, float, float]:
        qa[0] = q1
        qa[1] = q2
        (m11, m12), (_, m22) = crba(m, d, qa).tolist()  # upper triangle is filled
        return m11, m12, m22

    return accel, mass


def _closed_form_dynamics(th: Sequence[float]) -> tuple[Accel, Mass]:
    """The closed form of docs/method.md ("The plant") in floats: ddq = M^-1 (tau - C dq - g), explicit 2x2 inverse."""
    th1, th2, th3, th4, th5 = (float(x) for x in th)
    sin, cos = math.sin, math.cos

    def accel(q1: float, q2: float, v1: float, v2: float, t1: float, t2: float) -> tuple[float, float]:
        c2 = cos(q2)
        h = th2 * sin(q2)
        g12 = th5 * sin(q1 + q2)
        m11 = th1 + 2.0 * th2 * c2
        m12 = th3 + th2 * c2
        b1 = t1 + h * v2 * (2.0 * v1 + v2) - th4 * sin(q1) - g12  # tau - (C dq)_1 - g1
        b2 = t2 - h * v1 * v1 - g12
        det = m11 * th3 - m12 * m12
        return (th3 * b1 - m12 * b2) / det, (m11 * b2 - m12 * b1) / det

    def mass(q1: float, q2: float) -> tuple[float, float, float]:
        c2 = cos(q2)
        return th1 + 2.0 * th2 * c2, th3 + th2 * c2, th3

    return accel, mass


def _box_qp(
    w11: float, w12: float, w22: float, b1: float, b2: float, c1: float, c2: float,
    free1: bool, free2: bool,
) -> tuple[float, float]:
    """Stick-slip Coulomb torques (lam1, lam2) for the joints flagged free (the others keep 0).

    Minimises 0.5 lam' W lam - b' lam over |lam_i| <= c_i, W = h (M + h D)^-1 symmetric positive
    definite, b = the velocity without these torques: its KKT conditions are exactly "the
    joint stops (v+ = b - W lam = 0) with |lam| <= c, or it slips with lam = c sign(v+)".
    """
    if free1 and not free2:
        return min(c1, max(-c1, b1 / w11)), 0.0
    if free2 and not free1:
        return 0.0, min(c2, max(-c2, b2 / w22))
    det = w11 * w22 - w12 * w12
    lam1 = (w22 * b1 - w12 * b2) / det
    lam2 = (w11 * b2 - w12 * b1) / det
    if abs(lam1) <= c1 and abs(lam2) <= c2:
        return lam1, lam2  # both stick
    # The optimum has at least one torque on its bound; the other then solves a 1-D clamped
    # problem. All four candidates are feasible, so the best objective is the optimum.
    best, best_cost = (0.0, 0.0), math.inf
    for fixed1 in (c1, -c1):
        l2 = min(c2, max(-c2, (b2 - w12 * fixed1) / w22))
        cost = 0.5 * (w11 * fixed1 * fixed1 + 2.0 * w12 * fixed1 * l2 + w22 * l2 * l2) - b1 * fixed1 - b2 * l2
        if cost < best_cost:
            best, best_cost = (fixed1, l2), cost
    for fixed2 in (c2, -c2):
        l1 = min(c1, max(-c1, (b1 - w12 * fixed2) / w11))
        cost = 0.5 * (w11 * l1 * l1 + 2.0 * w12 * l1 * fixed2 + w22 * fixed2 * fixed2) - b1 * l1 - b2 * fixed2
        if cost < best_cost:
            best, best_cost = (l1, fixed2), cost
    return best


def _within(mean: Sequence[float], torques: Sequence[Sequence[float]]) -> np.ndarray:
    """The time-weighted mean torque of a sample, kept between the least and the greatest of
    the torques it averages, per joint. Summed in floating point, a sample at the limit split
    in two came out above it (15.000000000000002 of 15 N m), and a reader that checks the
    torque against the limit saw one that no motor applied. (In floats: a sample with a command
    arriving within it, every realtime sample, pays 5 us for it, against 16 us in numpy.)"""
    return np.array([min(max(m, min(parts)), max(parts)) for m, parts in zip(mean, zip(*torques))])


def _substeps(a: float, b: float, h: float) -> list[tuple[int, float]]:
    """The interval [a, b) of a sample on its grid of n sub-steps of length h, as runs of
    (count, length): a partial sub-step up to the first grid point, whole ones, a partial one
    after the last. Times within 1e-9 h of a grid point are on it."""
    def grid(t: float) -> float:
        x = t / h
        return round(x) if abs(x - round(x)) < 1e-9 else x

    ga, gb = grid(a), grid(b)
    first, last = math.ceil(ga), math.floor(gb)
    if last < first:  # a and b inside one sub-step
        return [(1, b - a)]
    runs = []
    if first > ga:
        runs.append((1, (first - ga) * h))
    if last > first:
        runs.append((last - first, h))
    if gb > last:
        runs.append((1, (gb - last) * h))
    return runs


def _check_number(name: str, value: object, *, positive: bool) -> float:
    """`value` as a float if finite and > 0 (positive) or >= 0, else ValueError naming `name`."""
    allowed = "a finite number > 0" if positive else "a finite number >= 0"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} = {value!r}: must be {allowed}")
    x = float(value)
    if not math.isfinite(x) or x < 0.0 or (positive and x == 0.0):
        raise ValueError(f"{name} = {value!r}: must be {allowed}")
    return x


def _check_choice(name: str, value: object, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"{name} = {value!r}: must be one of {', '.join(map(repr, choices))}")
    return str(value)


class ArmPlant:
    """The arm sampled with period `sample_time`: step(tau) holds tau for one sample.

    `arm` is the 2-DOF parameter table (ArmParams) or any Robot (sim_plant.robot). The state
    (q, dq) is the true state; measured_position() is what an encoder reports. payload_mass
    adds a point mass at the tip of link 2 (ArmParams.with_payload) or at the Robot's
    payload_frame; friction_scale multiplies every friction coefficient of every joint.
    fast_path=False runs a 2-joint arm on the N-joint array path (for tests).
    """

    def __init__(
        self,
        arm: ArmParams | Robot,
        *,
        sample_time: float,
        substeps: int = 10,
        payload_mass: float = 0.0,
        friction_scale: float = 1.0,
        coulomb_model: str = "tanh",
        coulomb_velocity: float = 0.01,
        quantize: bool = False,
        dynamics: str = "pinocchio",
        integrator: str = "semi_implicit",
        fast_path: bool = True,
        compiled: bool = True,
    ) -> None:
        if isinstance(arm, ArmParams):
            robot = Robot.from_arm(arm)
        elif isinstance(arm, Robot):
            robot = arm
        else:
            raise ValueError(f"arm = {arm!r}: must be an ArmParams or a Robot")
        self.sample_time = _check_number("sample_time", sample_time, positive=True)
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps = {substeps!r}: must be an integer >= 1")
        self.substeps = substeps
        self.payload_mass = _check_number("payload_mass", payload_mass, positive=False)
        self.friction_scale = _check_number("friction_scale", friction_scale, positive=False)
        self.coulomb_model = _check_choice("coulomb_model", coulomb_model, COULOMB_MODELS)
        self.coulomb_velocity = _check_number("coulomb_velocity", coulomb_velocity, positive=True)
        if not isinstance(quantize, bool):
            raise ValueError(f"quantize = {quantize!r}: must be True or False")
        self.quantize = quantize
        self.dynamics = _check_choice("dynamics", dynamics, DYNAMICS)
        self.integrator = _check_choice("integrator", integrator, INTEGRATORS)
        if self.integrator == "rk4" and self.coulomb_model != "tanh":
            raise ValueError(
                f"integrator = 'rk4' with coulomb_model = {coulomb_model!r}: rk4 supports 'tanh' "
                "only (stick-slip needs the time-stepping 'semi_implicit' integrator)"
            )

        self.robot = robot
        self.arm = robot.arm  # the 2-DOF table, or None for a URDF robot
        self.joints = robot.joint_names
        self.n = robot.n
        if self.arm is not None:
            self.params: ArmParams | None = self.arm.with_payload(self.payload_mass)  # what is simulated
            self.theta: tuple[float, ...] | None = self.params.theta()
        else:
            self.params = self.theta = None
            if self.dynamics == "closed_form":
                raise ValueError(f"dynamics = 'closed_form': only for the 2-DOF parameter table; "
                                 f"{robot.name} needs 'pinocchio'")
        self._fast = self.n == 2 and bool(fast_path)
        if self.dynamics == "pinocchio":
            self.model: ArmModel | None = (ArmModel.from_params(self.arm, self.payload_mass)
                                           if self.arm is not None
                                           else ArmModel.from_robot(robot, self.payload_mass))
        else:
            self.model = None
        s = self.friction_scale
        self._fv = tuple(s * j.viscous_friction for j in robot.joints)
        self._fc = tuple(s * j.coulomb_friction for j in robot.joints)
        self._limit = tuple(j.effort_limit for j in robot.joints)
        self._resolution = tuple(2.0 * math.pi / j.encoder_counts for j in robot.joints)
        self._h = self.sample_time / self.substeps
        self.compiled = False  # the N-joint tanh scheme on the compiled sub-step (sim_plant.native)
        self.compiled_unavailable = ("two joints: Python floats" if self._fast
                                     else "only the semi-implicit tanh scheme is compiled")
        if self._fast:
            if self.model is not None:
                self._accel, self._mass = _pinocchio_dynamics(self.model)
            else:
                self._accel, self._mass = _closed_form_dynamics(self.theta)  # type: ignore[arg-type]
            if self.integrator == "rk4":
                self._advance = self._advance_rk4
            elif self.coulomb_model == "tanh":
                self._advance = self._advance_tanh
            else:
                self._advance = self._advance_karnopp
        else:
            assert self.model is not None
            self._integrator = Integrator(self.model.model, viscous=np.array(self._fv),
                                          coulomb=np.array(self._fc), coulomb_velocity=self.coulomb_velocity)
            self._advance_n = {"rk4": self._integrator.rk4, "tanh": self._integrator.tanh,
                               "karnopp": self._integrator.karnopp}[
                "rk4" if self.integrator == "rk4" else self.coulomb_model]
            self._mass_n = self._integrator.mass
            if self._advance_n == self._integrator.tanh and not compiled:
                self.compiled_unavailable = "compiled=False"
            elif self._advance_n == self._integrator.tanh:
                # the same scheme on Pinocchio's C++, checked against the numpy path (sim_plant.native)
                native, self.compiled_unavailable = NativeTanh.create(
                    self.model.model, viscous=np.array(self._fv), coulomb=np.array(self._fc),
                    coulomb_velocity=self.coulomb_velocity, reference=self._integrator)
                if native is not None:
                    self._advance_n, self._mass_n = native.tanh, native.mass
                    self.compiled = True
            self._limit_array = np.array(self._limit)
            self._negative_limit_array = -self._limit_array
            self._resolution_array = np.array(self._resolution)
        #: each joint's end stops (lower, upper), rad; +-inf: none
        self.end_stops = tuple((j.position_lower, j.position_upper) for j in robot.joints)
        self._stop_list = tuple((i, lo, hi) for i, (lo, hi) in enumerate(self.end_stops)
                                if math.isfinite(lo) or math.isfinite(hi))
        #: strikes per joint so far: samples at whose end the joint reached a stop it was not on
        self.end_stop_strikes = [0] * self.n
        self._on_stop = [False] * self.n
        self._end_stop_events: list[tuple[int, str]] = []   # (step, description)
        self.reset()

    # ---------------------------------------------------------------- state and measurement
    def reset(self, q0: Sequence[float] | None = None, dq0: Sequence[float] | None = None) -> None:
        """Set the true state (rad, rad/s; default zero) and the sample counter to zero."""
        n = self.n
        q0 = (0.0,) * n if q0 is None else q0
        dq0 = (0.0,) * n if dq0 is None else dq0
        values = [float(x) for x in (*q0, *dq0)]
        if len(q0) != n or len(dq0) != n or not all(math.isfinite(x) for x in values):
            raise ValueError(f"reset(q0={q0!r}, dq0={dq0!r}): must be {n} finite numbers each "
                             f"(one per joint of {', '.join(self.joints)})")
        if self._fast:
            self._q1, self._q2, self._v1, self._v2 = values
        else:
            self._qn, self._vn = np.array(values[:n]), np.array(values[n:])
        self.steps = 0
        # a joint set on (or past) its stop rests there: pushed further out, it strikes nothing
        self._on_stop = [not lo < x < hi for x, (lo, hi) in zip(values[:n], self.end_stops)]

    @property
    def integration(self) -> str:
        """How the arm is integrated, for a start line: on the compiled sub-step, or in Python
        and why not compiled."""
        return "compiled sub-step" if self.compiled else f"Python: {self.compiled_unavailable}"

    @property
    def q(self) -> np.ndarray:
        """True joint positions, rad (a copy)."""
        return np.array([self._q1, self._q2]) if self._fast else self._qn.copy()

    @property
    def dq(self) -> np.ndarray:
        """True joint velocities, rad/s (a copy)."""
        return np.array([self._v1, self._v2]) if self._fast else self._vn.copy()

    @property
    def time(self) -> float:
        """Simulated time, s: steps * sample_time."""
        return self.steps * self.sample_time

    def measured_position(self) -> np.ndarray:
        """Joint positions as the encoders report them (rad).

        quantize=False: the true q. quantize=True: floor(q / r) * r with r = 2 pi / counts of
        the joint, i.e. an incremental encoder zeroed at q = 0 reporting the last line it
        passed; always floor (also for q < 0), so the error q - measured is in [0, r).
        """
        if not self.quantize:
            return self.q
        if not self._fast:
            r = self._resolution_array
            return np.floor(self._qn / r) * r
        r1, r2 = self._resolution
        return np.array([math.floor(self._q1 / r1) * r1, math.floor(self._q2 / r2) * r2])

    def measured(self) -> tuple[list[float], list[float]]:
        """(measured_position(), dq) as Python floats: the sample a loop hands to controllers,
        without the cost of two small arrays per sample."""
        if not self._fast:
            return self.measured_position().tolist(), self._vn.tolist()
        if self.quantize:
            r1, r2 = self._resolution
            q = [math.floor(self._q1 / r1) * r1, math.floor(self._q2 / r2) * r2]
        else:
            q = [self._q1, self._q2]
        return q, [self._v1, self._v2]

    def friction_torque(self, dq: Sequence[float]) -> np.ndarray:
        """tau_f(dq) of the model in use (friction_scale included). For "karnopp" this is the
        slipping value; inside the stick band the Coulomb part depends on the applied torque
        (it is whatever holds the joint, up to fc) and is reported here as 0."""
        if not self._fast:
            return friction(np.array(self._fv), np.array(self._fc), np.asarray(dq, dtype=float),
                            self.coulomb_velocity, self.coulomb_model)
        out = []
        for fv, fc, v in zip(self._fv, self._fc, (float(dq[0]), float(dq[1]))):
            if self.coulomb_model == "tanh":
                coulomb = math.tanh(v / self.coulomb_velocity)
            else:
                coulomb = 0.0 if abs(v) < self.coulomb_velocity else math.copysign(1.0, v)
            out.append(fv * v + fc * coulomb)
        return np.array(out)

    # ---------------------------------------------------------------- stepping
    def step(self, tau: Sequence[float]) -> np.ndarray:
        """Apply tau (N m, one value per joint) for one sample and return the torque actually
        applied, tau clipped to each joint's effort_limit (actuator saturation).

        Raises ValueError for a non-finite or wrongly sized tau: callers must never send one.
        """
        if not self._fast:
            clipped = self._clip_n(tau)
            self._qn, self._vn = self._advance_n(self._qn, self._vn, clipped, self.substeps, self._h,
                                                 self._mass_n(self._qn))
            self.steps += 1
            self._end_stops()
            return clipped.copy()
        t1, t2 = self._clip(tau)
        self._advance(t1, t2, self.substeps, self._h)
        self.steps += 1
        self._end_stops()
        return np.array([t1, t2])

    def step_piecewise(self, segments: Sequence[tuple[float, Sequence[float]]]) -> np.ndarray:
        """One sample with a torque that changes within it: `segments` = [(t_0, tau_0), (t_1,
        tau_1), ...], each tau_i applied from t_i (s after the sample instant) until the next
        t or the end of the sample; t_0 = 0 < t_1 < ... < T. This is how a command acts on a
        real arm: the previous torque holds until the new one arrives (computation, transport,
        the drive's cycle). Returns the mean torque applied over the sample (impulse / T,
        after clipping), which is what the next state reports as `effort`.

        A switch between two sub-step boundaries splits that sub-step, so the switch time is
        exact. One segment equals step(tau) bit for bit.
        """
        if len(segments) == 0 or segments[0][0] != 0.0:
            raise ValueError(f"segments = {segments!r}: the first must start at t = 0")
        if len(segments) == 1:
            return self.step(segments[0][1])
        T, h = self.sample_time, self._h
        starts = [float(t) for t, _ in segments]
        if not all(b > a for a, b in zip(starts, starts[1:])) or not starts[-1] < T:
            raise ValueError(f"segment starts {starts!r}: must increase strictly from 0 and stay below T = {T}")
        ends = starts[1:] + [T]
        if not self._fast:
            clipped = [self._clip_n(tau) for _, tau in segments]
            mass_n = self._mass_n(self._qn)  # frozen at the sample's start
            q, v, mean = self._qn, self._vn, np.zeros(self.n)
            for torque, a, b in zip(clipped, starts, ends):
                mean += torque * (b - a)
                for n, length in _substeps(a, b, h):
                    q, v = self._advance_n(q, v, torque, n, length, mass_n)
            self._qn, self._vn = q, v
            self.steps += 1
            self._end_stops()
            return _within(mean / T, clipped)
        torques = [self._clip(tau) for _, tau in segments]
        mass = self._mass(self._q1, self._q2)  # frozen at the sample's start, as in step()
        mean1 = mean2 = 0.0
        for (t1, t2), a, b in zip(torques, starts, ends):
            mean1 += t1 * (b - a)
            mean2 += t2 * (b - a)
            for n, length in _substeps(a, b, h):
                self._advance(t1, t2, n, length, mass)
        self.steps += 1
        self._end_stops()
        return _within((mean1 / T, mean2 / T), torques)

    def hold(self, segments: Sequence[tuple[float, Sequence[float]]]) -> np.ndarray:
        """One sample on the holding brakes: the joints stay where they are, at rest, whatever
        the torque (an ideal brake: it holds any load). `segments` as step_piecewise; returns
        the mean torque the motors applied (after clipping), which the next state reports."""
        if len(segments) == 0 or segments[0][0] != 0.0:
            raise ValueError(f"segments = {segments!r}: the first must start at t = 0")
        T = self.sample_time
        starts = [float(t) for t, _ in segments]
        ends = starts[1:] + [T]
        clip = self._clip_n if not self._fast else (lambda tau: np.array(self._clip(tau)))
        clipped = [clip(tau) for _, tau in segments]
        mean = sum((c * (b - a) for c, a, b in zip(clipped, starts, ends)), np.zeros(self.n))
        if self._fast:
            self._v1 = self._v2 = 0.0
        else:
            self._vn = np.zeros(self.n)
        self.steps += 1
        return _within(mean / T, clipped)

    # ---------------------------------------------------------------- end stops
    def _end_stops(self) -> None:
        """Put a joint that ended the sample past its range on its stop, without its velocity
        into the stop (rigid, inelastic); count and describe a strike."""
        stops = self._stop_list
        if not stops:
            return
        q = [self._q1, self._q2] if self._fast else self._qn.tolist()
        on_stop = self._on_stop
        for i, lo, hi in stops:   # the common case, inside every range: a few float compares
            if not lo < q[i] < hi or on_stop[i]:
                break
        else:
            return
        v = [self._v1, self._v2] if self._fast else self._vn.tolist()
        changed = False
        for i, lo, hi in stops:
            x = q[i]
            if lo < x < hi:
                on_stop[i] = False
                continue
            if x == lo or x == hi:   # on the stop (put there at the end of the sample before)
                continue
            stop = lo if x < lo else hi
            speed = v[i]
            q[i] = stop
            if (speed < 0.0) if x < lo else (speed > 0.0):   # moving into the stop: stopped dead
                v[i] = 0.0
            changed = True
            if not on_stop[i]:
                on_stop[i] = True
                self.end_stop_strikes[i] += 1
                side = "lower" if x < lo else "upper"
                self._end_stop_events.append((self.steps,
                    f"the simulated arm struck {self.joints[i]}'s {side} end stop ({stop:g} rad) at "
                    f"{abs(speed):.3g} rad/s, t = {self.time:.4f} s: a real arm would strike its hard "
                    f"stop there ({self.end_stop_strikes[i]} strike(s) of this joint so far)"))
        if not changed:
            return
        if self._fast:
            self._q1, self._q2 = q
            self._v1, self._v2 = v
        else:
            self._qn, self._vn = np.array(q), np.array(v)

    def drain_end_stop_events(self, upto: int | None = None) -> list[str]:
        """The strikes described since the last call, of samples up to step `upto` (all: None;
        a simulated drive that integrated ahead gives its last sample read)."""
        if not self._end_stop_events:   # every sample of a run without a strike (a bridge asks each)
            return []
        events = [text for step, text in self._end_stop_events if upto is None or step <= upto]
        self._end_stop_events = [(step, text) for step, text in self._end_stop_events
                                 if upto is not None and step > upto]
        return events

    def end_stop_state(self) -> tuple[list[int], list[bool]]:
        """What the end stops remember (to return to when an integration ahead is undone)."""
        return list(self.end_stop_strikes), list(self._on_stop)

    def restore_end_stop_state(self, state: tuple[list[int], list[bool]]) -> None:
        """Back to `state` (end_stop_state), the steps after this one's self.steps forgotten."""
        self.end_stop_strikes, self._on_stop = list(state[0]), list(state[1])
        self._end_stop_events = [(step, text) for step, text in self._end_stop_events if step <= self.steps]

    def _clip_n(self, tau: Sequence[float]) -> np.ndarray:
        """tau as an array clipped to the effort limits; ValueError if not n finite values."""
        if len(tau) != self.n:
            raise ValueError(f"tau = {tau!r}: must have {self.n} values (one per joint)")
        values = np.array(tau, dtype=float)
        if not math.isfinite(sum(values.tolist())):  # NaN and inf propagate through the sum
            raise ValueError(f"tau = {tau!r}: must be finite")
        return np.minimum(np.maximum(values, self._negative_limit_array, out=values), self._limit_array, out=values)

    def _clip(self, tau: Sequence[float]) -> tuple[float, float]:
        """tau as two floats clipped to the effort limits; ValueError if not two finite values."""
        if len(tau) != 2:
            raise ValueError(f"tau = {tau!r}: must have 2 values (one per joint)")
        t1, t2 = float(tau[0]), float(tau[1])
        if not (math.isfinite(t1) and math.isfinite(t2)):
            raise ValueError(f"tau = {tau!r}: must be finite")
        lim1, lim2 = self._limit
        t1 = lim1 if t1 > lim1 else (-lim1 if t1 < -lim1 else t1)
        t2 = lim2 if t2 > lim2 else (-lim2 if t2 < -lim2 else t2)
        return t1, t2

    def _advance_tanh(self, t1: float, t2: float, substeps: int, h: float,
                      mass: tuple[float, float, float] | None = None) -> None:
        """`substeps` sub-steps of length h of semi-implicit Euler with implicit tanh friction
        (module docstring)."""
        accel, tanh = self._accel, math.tanh
        q1, q2, v1, v2 = self._q1, self._q2, self._v1, self._v2
        m11, m12, m22 = self._mass(q1, q2) if mass is None else mass
        fv1, fv2 = self._fv
        fc1, fc2 = self._fc
        inv_eps = 1.0 / self.coulomb_velocity
        a11 = m11 + h * fv1  # M + h D without the Coulomb slope
        a22 = m22 + h * fv2
        s1 = h * fc1 * inv_eps  # h * Coulomb slope at dq = 0
        s2 = h * fc2 * inv_eps
        for _ in range(substeps):
            y1 = tanh(v1 * inv_eps)
            y2 = tanh(v2 * inv_eps)
            d1, d2 = accel(q1, q2, v1, v2, t1 - fv1 * v1 - fc1 * y1, t2 - fv2 * v2 - fc2 * y2)
            r1 = m11 * d1 + m12 * d2  # M a
            r2 = m12 * d1 + m22 * d2
            b11 = a11 + s1 * (1.0 - y1 * y1)  # M + h D
            b22 = a22 + s2 * (1.0 - y2 * y2)
            k = h / (b11 * b22 - m12 * m12)
            v1 += k * (b22 * r1 - m12 * r2)
            v2 += k * (b11 * r2 - m12 * r1)
            q1 += h * v1
            q2 += h * v2
        self._q1, self._q2, self._v1, self._v2 = q1, q2, v1, v2

    def _advance_karnopp(self, t1: float, t2: float, substeps: int, h: float,
                         mass: tuple[float, float, float] | None = None) -> None:
        """`substeps` sub-steps of length h of semi-implicit Euler with implicit viscous
        friction and stick-slip Coulomb friction solved at the velocity level in every
        sub-step (module docstring)."""
        accel, eps = self._accel, self.coulomb_velocity
        q1, q2, v1, v2 = self._q1, self._q2, self._v1, self._v2
        m11, m12, m22 = self._mass(q1, q2) if mass is None else mass
        fv1, fv2 = self._fv
        c1, c2 = self._fc
        a11 = m11 + h * fv1  # M + h D, D = viscous slope
        a22 = m22 + h * fv2
        k = h / (a11 * a22 - m12 * m12)
        w11, w12, w22 = k * a22, -k * m12, k * a11  # W = h (M + h D)^-1: torque -> velocity change
        for _ in range(substeps):
            d1, d2 = accel(q1, q2, v1, v2, t1 - fv1 * v1, t2 - fv2 * v2)
            r1 = m11 * d1 + m12 * d2
            r2 = m12 * d1 + m22 * d2
            u1 = v1 + w11 * r1 + w12 * r2  # velocity at the end of the sub-step without Coulomb
            u2 = v2 + w12 * r1 + w22 * r2
            stick1, stick2 = abs(v1) < eps, abs(v2) < eps
            for _ in range(3):  # at most two joints can join the stick set
                l1 = 0.0 if stick1 else math.copysign(c1, v1)
                l2 = 0.0 if stick2 else math.copysign(c2, v2)
                if stick1 or stick2:
                    s1, s2 = _box_qp(
                        w11, w12, w22, u1 - w11 * l1 - w12 * l2, u2 - w12 * l1 - w22 * l2,
                        c1, c2, stick1, stick2,
                    )
                    l1, l2 = (s1 if stick1 else l1), (s2 if stick2 else l2)
                n1 = u1 - w11 * l1 - w12 * l2
                n2 = u2 - w12 * l1 - w22 * l2
                # A slipping joint whose velocity would reverse within h sticks instead.
                reverse1 = not stick1 and n1 * v1 < 0.0
                reverse2 = not stick2 and n2 * v2 < 0.0
                if not (reverse1 or reverse2):
                    break
                stick1, stick2 = stick1 or reverse1, stick2 or reverse2
            if stick1 and abs(l1) < c1:
                n1 = 0.0  # stuck: exactly at rest (removes rounding residue)
            if stick2 and abs(l2) < c2:
                n2 = 0.0
            v1, v2 = n1, n2
            q1 += h * v1
            q2 += h * v2
        self._q1, self._q2, self._v1, self._v2 = q1, q2, v1, v2

    def _advance_rk4(self, t1: float, t2: float, substeps: int, h: float,
                     mass: tuple[float, float, float] | None = None) -> None:
        """One sample of classical RK4 with explicit tanh friction (the reference integrator:
        4 dynamics evaluations per sub-step; needs h small against coulomb_velocity's slope)."""
        accel, tanh = self._accel, math.tanh
        fv1, fv2 = self._fv
        fc1, fc2 = self._fc
        inv_eps = 1.0 / self.coulomb_velocity

        def f(q1: float, q2: float, v1: float, v2: float) -> Sequence[float]:
            return accel(
                q1, q2, v1, v2,
                t1 - fv1 * v1 - fc1 * tanh(v1 * inv_eps), t2 - fv2 * v2 - fc2 * tanh(v2 * inv_eps),
            )

        q1, q2, v1, v2 = self._q1, self._q2, self._v1, self._v2
        hh = 0.5 * h
        for _ in range(substeps):
            a1, a2 = f(q1, q2, v1, v2)
            p1, p2, u1, u2 = v1, v2, v1 + hh * a1, v2 + hh * a2
            b1, b2 = f(q1 + hh * p1, q2 + hh * p2, u1, u2)
            w1, w2 = v1 + hh * b1, v2 + hh * b2
            c1, c2 = f(q1 + hh * u1, q2 + hh * u2, w1, w2)
            z1, z2 = v1 + h * c1, v2 + h * c2
            e1, e2 = f(q1 + h * w1, q2 + h * w2, z1, z2)
            q1 += h / 6.0 * (p1 + 2.0 * u1 + 2.0 * w1 + z1)
            q2 += h / 6.0 * (p2 + 2.0 * u2 + 2.0 * w2 + z2)
            v1 += h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + e1)
            v2 += h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + e2)
        self._q1, self._q2, self._v1, self._v2 = q1, q2, v1, v2
