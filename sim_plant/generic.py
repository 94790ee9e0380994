"""The sampled plant's integrators for any number of joints (numpy and Pinocchio): the scheme of
sim_plant.plant's 2-joint float path, written on arrays (docs/robots.md, "The plant").

Semi-implicit Euler with M frozen at the start of the sample and the friction implicit:
v+ = v + h (M + h D)^-1 M a(q, v), q+ = q + h v+, a = ABA(q, v, tau - tau_f(v)), D = d tau_f /
d dq (diagonal). (M + h D) has the sparsity of M, so its solve is Pinocchio's sparse
Cholesky (cholesky.decompose / solve on a data of its own), cheaper than numpy's dense one.

Karnopp stick-slip for N joints: the Coulomb torques of the joints in the stick set solve the
box QP  min 0.5 lam' W_ss lam - b_s' lam, |lam_i| <= fc_i  (W = h (M + h D)^-1), whose KKT
conditions are "the joint stops with |lam| <= fc, or slips with lam = fc sign(v+)"; it is
solved by projected Gauss-Seidel (exact for one joint, converging for any W positive
definite), started from the unconstrained solution. The outer loop is the 2-joint path's: a
slipping joint whose velocity would reverse within the sub-step joins the stick set.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

PGS_TOLERANCE = 1e-15   # relative change of the torques at which PGS stops
PGS_MAX_SWEEPS = 500


def box_qp_pgs(W: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """argmin 0.5 x' W x - b' x over |x_i| <= c_i (W symmetric positive definite)."""
    n = b.size
    x = np.linalg.solve(W, b)
    if np.all(np.abs(x) <= c):
        return x  # every joint sticks
    x = np.clip(x, -c, c)
    diag = np.diag(W).copy()
    for _ in range(PGS_MAX_SWEEPS):
        change = 0.0
        for i in range(n):
            r = b[i] - W[i] @ x + diag[i] * x[i]
            new = min(c[i], max(-c[i], r / diag[i]))
            change = max(change, abs(new - x[i]))
            x[i] = new
        if change <= PGS_TOLERANCE * max(1.0, float(np.max(np.abs(x)))):
            break
    return x



class Integrator:
    """Sub-steps of one sample on arrays: q, v are numpy vectors of the controlled joints.
    It keeps work arrays of its own (one thread at a time steps it, as its plant)."""

    def __init__(self, model: pin.Model, *, viscous: np.ndarray, coulomb: np.ndarray,
                 coulomb_velocity: float) -> None:
        self.model = model
        self.data = model.createData()
        self._chol = model.createData()  # holds M + h D and its factor
        self.fv = np.asarray(viscous, dtype=float)
        self.fc = np.asarray(coulomb, dtype=float)
        self.eps = float(coulomb_velocity)
        # views into the Cholesky data's M (Eigen column-major, shared memory): written in place
        self._chol_M = self._chol.M
        self._chol_diag = self._chol_M.reshape(-1, order="F")[:: model.nv + 1]
        if not (np.shares_memory(self._chol_M, self._chol.M) and np.shares_memory(self._chol_diag, self._chol_M)):
            raise RuntimeError("Pinocchio's data.M is not a view: this build's bindings copy matrices")
        n = model.nv
        self._strictly_lower = np.tril(np.ones((n, n), dtype=bool), -1)
        self._tanh_work(n)

    def _tanh_work(self, n: int) -> None:
        """Work arrays of the tanh scheme, written in place. At 6 joints a numpy call costs
        more than its arithmetic (and one that allocates its result more again), so the
        products of a sub-step are stacked, three vectors to a call: with rows
        W = [v, y, y] and C = [fv, s, fc] (y = tanh(v / eps), s = h fc / eps), C * W holds
        fv v, s y and fc y at once."""
        self._W = np.empty((3, n))
        self._v, self._y, self._y2 = self._W   # the velocity (updated in place), y, y again
        self._C = np.empty((3, n))
        self._C[0], self._C[2] = self.fv, self.fc
        self._P = np.empty((3, n))            # C * W
        self._P01, self._P1, self._P2 = self._P[:2], self._P[1], self._P[2]
        self._L = np.empty((2, n))            # [tau, s]
        self._S = np.empty((2, n))            # L - [fv v, s y y] = [tau - fv v, s - s y y]
        self._S0, self._S1 = self._S[0], self._S[1]
        self._q = np.empty(n)
        self._t = np.empty(n)
        self._A_diag = np.empty(n)
        self._inv_eps = np.full(n, 1.0 / self.eps)
        # what depends on the sub-step length h, made again when h changes (in realtime the
        # partial sub-steps end where commands arrive, each of its own length)
        self._h_rows = math.nan      # the sub-step length C[1], L[1], _hh and _h_fv hold
        self._hh = np.empty(n)       # h in every entry
        self._h_fv = np.zeros((n, n))  # diag(h fv), the viscous part of h D

    def mass(self, q: np.ndarray) -> np.ndarray:
        """M(q), full symmetric (CRBA fills the upper triangle; the lower one is copied from it)."""
        M = pin.crba(self.model, self.data, q).copy()
        np.copyto(M, M.T, where=self._strictly_lower)
        return M

    def accel(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        return pin.aba(self.model, self.data, q, v, tau)

    def tanh(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, substeps: int, h: float,
             M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Semi-implicit Euler with implicit viscous and tanh-Coulomb friction (module
        docstring). Each sub-step, with y = tanh(v / eps), s = h fc / eps:
            a  = ABA(q, v, tau - fv v - fc y)
            v += h (M + h D)^-1 M a,  h D = diag(h fv) + s - s y y
            q += h v
        Every expression is evaluated with the same operations in the same order as written
        here, on the work arrays (_tanh_work). M + h D is written into the Cholesky data's
        diagonal only: decompose reads data.M and leaves it as it is, so the rest stays
        M + diag(h fv). Returns new arrays; q, v and M are not modified."""
        model, data, aba = self.model, self.data, pin.aba
        decompose, solve = pin.cholesky.decompose, pin.cholesky.solve
        multiply, subtract, add, tanh = np.multiply, np.subtract, np.add, np.tanh
        chol, diag = self._chol, self._chol_diag
        qk, vk, y, y2 = self._q, self._v, self._y, self._y2
        C, W, P, P01, P1, P2 = self._C, self._W, self._P, self._P01, self._P1, self._P2
        L, S, S0, S1, t, A_diag, inv_eps = self._L, self._S, self._S0, self._S1, self._t, self._A_diag, self._inv_eps
        if h != self._h_rows:
            multiply(h * self.fc, inv_eps, out=C[1])    # s = h fc / eps, the Coulomb slope at 0
            L[1] = C[1]
            self._hh.fill(h)
            np.fill_diagonal(self._h_fv, h * self.fv)
            self._h_rows = h
        add(M, self._h_fv, out=self._chol_M)            # M + h D without the Coulomb slope
        A_diag[:] = diag
        L[0] = tau
        hh = self._hh
        qk[:] = q
        vk[:] = v
        for _ in range(substeps):  # (the last argument of each ufunc is its out=, positional: cheaper)
            tanh(multiply(vk, inv_eps, y), y)            # y = tanh(v / eps)
            y2[:] = y
            multiply(C, W, P)                            # fv v, s y, fc y
            multiply(P1, y, P1)                          # s y y
            subtract(L, P01, S)                          # tau - fv v, s - s y y
            a = aba(model, data, qk, vk, subtract(S0, P2, t))   # tau - fv v - fc y
            add(A_diag, S1, diag)                        # M + h D
            decompose(model, chol)
            dv = solve(model, chol, M.dot(a))
            add(vk, multiply(hh, dv, dv), vk)            # v + h (M + h D)^-1 M a
            add(qk, multiply(hh, vk, t), qk)             # q + h v
        return qk.copy(), vk.copy()

    def karnopp(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, substeps: int, h: float,
                M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Semi-implicit Euler with implicit viscous friction and stick-slip Coulomb friction
        solved at the velocity level in every sub-step (module docstring)."""
        model, data, aba = self.model, self.data, pin.aba
        fv, c, eps = self.fv, self.fc, self.eps
        W = h * np.linalg.inv(M + np.diag(h * fv))
        W = 0.5 * (W + W.T)  # torque -> velocity change, exactly symmetric
        for _ in range(substeps):
            a = aba(model, data, q, v, tau - fv * v)
            u = v + W @ (M @ a)  # velocity at the end of the sub-step without Coulomb
            stick = np.abs(v) < eps
            slip_torque = np.copysign(c, v)
            for _ in range(v.size + 1):  # each pass adds at least one joint to the stick set
                lam = np.where(stick, 0.0, slip_torque)
                if stick.any():
                    s = np.flatnonzero(stick)
                    b = u - W @ lam
                    lam[s] = box_qp_pgs(W[np.ix_(s, s)], b[s], c[s])
                new = u - W @ lam
                reverse = ~stick & (new * v < 0.0)  # would reverse within h: sticks instead
                if not reverse.any():
                    break
                stick = stick | reverse
            new[stick & (np.abs(lam) < c)] = 0.0  # stuck: exactly at rest
            v = new
            q = q + h * v
        return q, v

    def rk4(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, substeps: int, h: float,
            M: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Classical RK4 with explicit tanh friction (the reference integrator)."""
        model, data, aba, tanh = self.model, self.data, pin.aba, np.tanh
        fv, fc, inv_eps = self.fv, self.fc, 1.0 / self.eps

        def f(qq: np.ndarray, vv: np.ndarray) -> np.ndarray:
            return aba(model, data, qq, vv, tau - fv * vv - fc * tanh(vv * inv_eps)).copy()

        hh = 0.5 * h
        for _ in range(substeps):
            a1 = f(q, v)
            p, u = v, v + hh * a1
            a2 = f(q + hh * p, u)
            w = v + hh * a2
            a3 = f(q + hh * u, w)
            z = v + h * a3
            a4 = f(q + h * w, z)
            q = q + h / 6.0 * (p + 2.0 * u + 2.0 * w + z)
            v = v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return q, v


def friction(fv: np.ndarray, fc: np.ndarray, v: np.ndarray, eps: float, model: str) -> np.ndarray:
    """tau_f(v): viscous plus tanh-smoothed or (outside the stick band) signed Coulomb."""
    if model == "tanh":
        coulomb = np.tanh(v / eps)
    else:
        coulomb = np.where(np.abs(v) < eps, 0.0, np.sign(v))
    return fv * v + fc * coulomb

