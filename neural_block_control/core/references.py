"""Desired joint trajectories x_d(t). Each gives position, velocity and acceleration at any
time, so a controller can preview x_d(k+1), x_d(k+2) (docs/method.md, "Block control") and the computed-torque
baseline gets its feedforward.

The paper's trajectory, section V.C, with the cube on kT (docs/method.md, "References": read literally, e^{d k T^3}
keeps the arm still for 20 s):

    x_d(t) = (1 - e^{d t^3}) (b + c sin(w t)),   t = kT
"""
from __future__ import annotations

import csv
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np


class Reference(ABC):
    """x_d(t) and its first two derivatives."""

    @abstractmethod
    def evaluate(self, t: float) -> tuple[float, float, float]:
        """(position rad, velocity rad/s, acceleration rad/s^2) at time t >= 0."""

    def position(self, t: float) -> float:
        return self.evaluate(t)[0]

    def evaluate_many(self, times: np.ndarray) -> np.ndarray:
        """evaluate() at each of `times`, as an array (len(times), 3): a whole run's samples at
        once, for the checks made before a run (feasibility). Equal to evaluate() to rounding."""
        return np.array([self.evaluate(float(t)) for t in np.asarray(times, dtype=float)]).reshape(-1, 3)

    def preview(self, k: int, sample_time: float, n: int = 3) -> list[float]:
        """Positions at samples k, k+1, ..., k+n-1, i.e. at times (k+i) T: what the block
        controller needs (n = 3). Times are formed from the sample index, so any window that
        covers sample k gives bit-identical values (in-process and over ROS alike)."""
        return [self.position((k + i) * sample_time) for i in range(n)]


class TrajectoryClock:
    """The trajectory's own sample index j (a float) for the loop's sample k: j = k until the
    first hold. A hold stands j still from its sample on; a run lets it go on from there,
    its rate rising smoothly from 0 to 1 over `resume_samples` (s(u) = 3u^2 - 2u^3 of
    u = (k - k_run) / resume_samples), so the reference starts again from rest instead of
    at the speed it had when it stopped; held at j = 0 it starts as designed, at once. A reference generator holds while its arm takes no
    commands (docs/hardware_bridge.md, "Re-arming"): an arm armed late meets its trajectory
    where it was left, at its start when the bridge started disarmed."""

    HELD, RUNNING, RESUMING = "held", "running", "resuming"

    def __init__(self, resume_samples: int = 0) -> None:
        if resume_samples < 0:
            raise ValueError(f"resume_samples = {resume_samples!r}: must be >= 0")
        self.resume_samples = resume_samples
        self.identity = True                        # j = k everywhere (never held)
        self._segments = [(0, 0.0, self.RUNNING)]   # (from loop sample, j there, mode), in order

    @property
    def held_at(self) -> int | None:
        """The loop's sample from which the trajectory stands, if it does."""
        k0, _, mode = self._segments[-1]
        return k0 if mode == self.HELD else None

    def _segment(self, k: int) -> tuple[int, float, str]:
        for segment in reversed(self._segments):
            if k >= segment[0]:
                return segment
        return self._segments[0]

    def _rate(self, k: int) -> tuple[float, float, float]:
        """(j, dj/dk, d2j/dk2) at the loop's sample k."""
        k0, j0, mode = self._segment(k)
        n = k - k0
        if mode == self.HELD:
            return j0, 0.0, 0.0
        R = self.resume_samples
        if mode == self.RESUMING and n < R:
            u = n / R
            return j0 + R * (u ** 3 - 0.5 * u ** 4), 3.0 * u * u - 2.0 * u ** 3, (6.0 * u - 6.0 * u * u) / R
        if mode == self.RESUMING:
            return j0 + 0.5 * R + (n - R), 1.0, 0.0
        return j0 + n, 1.0, 0.0

    def _add(self, segment: tuple[int, float, str]) -> None:
        """A new segment from its sample on (the oldest beyond 64 are dropped: a window asks
        for samples a little before the newest change at most)."""
        self._segments = [*self._segments[-63:], segment]

    def hold(self, k: int) -> None:
        """From sample k on, j stays at j(k) (already held: no change)."""
        if self.held_at is None:
            self.identity = False
            self._add((k, self._rate(k)[0], self.HELD))

    def run(self, k: int) -> None:
        """From sample k on, j goes on from where it stood (running: no change)."""
        held_at = self.held_at
        if held_at is not None:
            j = self._segments[-1][1]   # held at its very start (j = 0): a start, as designed
            mode = self.RESUMING if self.resume_samples and j > 0.0 else self.RUNNING
            self._add((max(k, held_at), j, mode))

    def __call__(self, k: int) -> float:
        return float(k) if self.identity else self._rate(k)[0]

    def standing(self, k: int) -> bool:
        """The trajectory stands still at sample k (its velocity and acceleration are 0)."""
        return not self.identity and self._segment(k)[2] == self.HELD

    def evaluate(self, reference: Reference, k: int, sample_time: float) -> tuple[float, float, float]:
        """(position, velocity, acceleration) of `reference` at the loop's sample k: the
        trajectory's own, scaled by the clock's rate (chain rule)."""
        if self.identity:
            return reference.evaluate(k * sample_time)
        j, rate, rate_change = self._rate(k)
        if rate == 0.0 and rate_change == 0.0:
            return reference.position(j * sample_time), 0.0, 0.0
        position, velocity, acceleration = reference.evaluate(j * sample_time)
        return position, velocity * rate, acceleration * rate * rate + velocity * rate_change / sample_time


class PreviewWindow:
    """`reference.preview(k, sample_time, n)` for a loop that asks for one sample after the
    other: the window at k + 1 shares n - 1 points with the one at k, so only its last point
    is evaluated. Each point is position((k + i) T) of the same integer k + i, so the windows
    are bit-identical to preview's (any other k is evaluated afresh). With a TrajectoryClock
    that has held, point i is position(j(k + i) T) instead."""

    def __init__(self, reference: Reference, sample_time: float, n: int = 3,
                 clock: TrajectoryClock | None = None) -> None:
        self.reference = reference
        self.sample_time = sample_time
        self.n = n
        self.clock = clock
        self._k: int | None = None
        self._points: list[float] = []

    def __call__(self, k: int) -> list[float]:
        """x_d(k), ..., x_d(k + n - 1), a list of the caller's (to keep or change)."""
        clock = self.clock
        if clock is not None and not clock.identity:
            self._k = None
            T, position = self.sample_time, self.reference.position
            return [position(clock(k + i) * T) for i in range(self.n)]
        if k - 1 == self._k:
            points = self._points[1:]
            points.append(self.reference.position((k + self.n - 1) * self.sample_time))
        else:
            points = self.reference.preview(k, self.sample_time, self.n)
        self._k, self._points = k, points
        return points[:]


@dataclass(frozen=True)
class PaperReference(Reference):
    """Section V.C: x_d = (1 - e^{d t^3})(b + c sin(omega t)); d < 0 for a smooth rise.
    `offset` moves it to start from a joint's home posture (any arm but the paper's)."""

    b: float
    c: float
    d: float
    omega: float
    offset: float = 0.0

    def __post_init__(self) -> None:
        if not self.d < 0.0:
            raise ValueError(f"d: {self.d!r} must be < 0 (the envelope 1 - e^(d t^3) must rise)")

    def position(self, t: float) -> float:
        g = 1.0 - math.exp(self.d * t * t * t)
        x = g * (self.b + self.c * math.sin(self.omega * t))
        return x + self.offset if self.offset else x

    def evaluate(self, t: float) -> tuple[float, float, float]:
        d, w = self.d, self.omega
        e = math.exp(d * t ** 3)
        g, g1, g2 = 1.0 - e, -3.0 * d * t * t * e, -(6.0 * d * t + 9.0 * d * d * t ** 4) * e
        s, c = math.sin(w * t), math.cos(w * t)
        h, h1, h2 = self.b + self.c * s, self.c * w * c, -self.c * w * w * s
        x = g * h
        return (x + self.offset if self.offset else x), g1 * h + g * h1, g2 * h + 2.0 * g1 * h1 + g * h2

    def evaluate_many(self, times: np.ndarray) -> np.ndarray:
        """evaluate() over an array of times, the same products in numpy."""
        t = np.asarray(times, dtype=float)
        d, w = self.d, self.omega
        e = np.exp(d * t ** 3)
        g, g1, g2 = 1.0 - e, -3.0 * d * t * t * e, -(6.0 * d * t + 9.0 * d * d * t ** 4) * e
        s, c = np.sin(w * t), np.cos(w * t)
        h, h1, h2 = self.b + self.c * s, self.c * w * c, -self.c * w * w * s
        return np.stack([g * h + self.offset, g1 * h + g * h1, g2 * h + 2.0 * g1 * h1 + g * h2], axis=1)


@dataclass(frozen=True)
class ConstantReference(Reference):
    value: float

    def evaluate(self, t: float) -> tuple[float, float, float]:
        return self.value, 0.0, 0.0


@dataclass(frozen=True)
class SmoothStepReference(Reference):
    """From `initial` to `final` between `start` and `start + duration` with a quintic
    (zero velocity and acceleration at both ends)."""

    initial: float
    final: float
    start: float
    duration: float

    def __post_init__(self) -> None:
        if not self.duration > 0.0:
            raise ValueError(f"duration: {self.duration!r} must be > 0")

    def evaluate(self, t: float) -> tuple[float, float, float]:
        s = min(max((t - self.start) / self.duration, 0.0), 1.0)
        span = self.final - self.initial
        p = 10 * s**3 - 15 * s**4 + 6 * s**5
        if s <= 0.0 or s >= 1.0:
            return self.initial + span * p, 0.0, 0.0
        dp = (30 * s**2 - 60 * s**3 + 30 * s**4) / self.duration
        ddp = (60 * s - 180 * s**2 + 120 * s**3) / self.duration**2
        return self.initial + span * p, span * dp, span * ddp


@dataclass(frozen=True)
class SinusoidReference(Reference):
    """offset + amplitude sin(omega t + phase)."""

    offset: float
    amplitude: float
    omega: float
    phase: float = 0.0

    def evaluate(self, t: float) -> tuple[float, float, float]:
        a, w = self.amplitude, self.omega
        arg = w * t + self.phase
        return (self.offset + a * math.sin(arg), a * w * math.cos(arg), -a * w * w * math.sin(arg))


@dataclass(frozen=True)
class ChirpReference(Reference):
    """offset + amplitude sin(phi(t)), frequency sweeping linearly from omega0 to omega1
    (rad/s) over `duration` seconds, then held: for identification and bandwidth tests."""

    offset: float
    amplitude: float
    omega0: float
    omega1: float
    duration: float

    def __post_init__(self) -> None:
        if not self.duration > 0.0:
            raise ValueError(f"duration: {self.duration!r} must be > 0")

    def evaluate(self, t: float) -> tuple[float, float, float]:
        rate = (self.omega1 - self.omega0) / self.duration
        if t <= self.duration:
            phi, w, dw = self.omega0 * t + 0.5 * rate * t * t, self.omega0 + rate * t, rate
        else:
            T = self.duration
            phi = self.omega0 * T + 0.5 * rate * T * T + self.omega1 * (t - T)
            w, dw = self.omega1, 0.0
        a = self.amplitude
        return (self.offset + a * math.sin(phi), a * w * math.cos(phi),
                a * (dw * math.cos(phi) - w * w * math.sin(phi)))


@dataclass(frozen=True)
class PaperChirpReference(Reference):
    """The paper's family with a chirp on top: an excitation run for identification
    (`nbc tune --from-bag`, docs/robots.md). The paper part moves the joint across the
    workspace the experiment will cover, the chirp shakes it at every frequency from omega0 to
    omega1 so the input gain shows in the torque-to-acceleration response."""

    paper: PaperReference
    chirp: ChirpReference

    def evaluate(self, t: float) -> tuple[float, float, float]:
        a, b = self.paper.evaluate(t), self.chirp.evaluate(t)
        return a[0] + b[0], a[1] + b[1], a[2] + b[2]


class TableReference(Reference):
    """A sampled trajectory (time, position) from a CSV file, interpolated linearly; velocity
    and acceleration by finite differences of the interpolant. Held at the ends."""

    def __init__(self, times: np.ndarray, positions: np.ndarray) -> None:
        times = np.asarray(times, dtype=float)
        positions = np.asarray(positions, dtype=float)
        if times.ndim != 1 or times.shape != positions.shape or times.size < 2:
            raise ValueError("table reference: needs at least two (time, position) rows")
        if not np.all(np.isfinite(times)) or not np.all(np.isfinite(positions)):
            raise ValueError("table reference: every time and position must be finite")
        if not np.all(np.diff(times) > 0.0):
            raise ValueError("table reference: times must increase strictly")
        self.times, self.positions = times, positions
        self._h = float(np.min(np.diff(times))) / 2.0

    @classmethod
    def from_csv(cls, path: str | Path, column: str | None = None) -> "TableReference":
        """CSV with a header; first column time (s), then `column` (or the second) in rad."""
        with open(path, newline="") as handle:
            rows = list(csv.reader(handle))
        if len(rows) < 3:
            raise ValueError(f"table reference {path}: needs a header and two rows at least")
        header = [h.strip() for h in rows[0]]
        index = 1 if column is None else header.index(column) if column in header else -1
        if index < 1:
            raise ValueError(f"table reference {path}: no column {column!r} in {header}")
        data = np.array([[float(r[0]), float(r[index])] for r in rows[1:] if r], dtype=float)
        return cls(data[:, 0], data[:, 1])

    def position(self, t: float) -> float:
        return float(np.interp(t, self.times, self.positions))

    def evaluate(self, t: float) -> tuple[float, float, float]:
        h = self._h
        p0, pm, pp = self.position(t), self.position(t - h), self.position(t + h)
        return p0, (pp - pm) / (2 * h), (pp - 2 * p0 + pm) / (h * h)


REFERENCE_TYPES = ("paper", "constant", "smooth_step", "sinusoid", "chirp", "paper_chirp", "table")


def make_reference(params: Mapping[str, Any], base_dir: Path | None = None) -> Reference:
    """Build a reference from a node's parameters (`type` plus that type's keys)."""
    kind = params.get("type", "paper")

    def need(key: str) -> float:
        if key not in params:
            raise ValueError(f"reference type {kind!r} needs parameter {key!r}")
        value = params[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"reference parameter {key}: {value!r} must be a finite number")
        return float(value)

    if kind == "paper":
        return PaperReference(need("b"), need("c"), need("d"), need("omega"), float(params.get("offset", 0.0)))
    if kind == "constant":
        return ConstantReference(need("value"))
    if kind == "smooth_step":
        return SmoothStepReference(need("initial"), need("final"), need("start"), need("duration"))
    if kind == "sinusoid":
        return SinusoidReference(need("offset"), need("amplitude"), need("omega"),
                                 float(params.get("phase", 0.0)))
    if kind == "chirp":
        return ChirpReference(need("offset"), need("amplitude"), need("omega0"),
                              need("omega1"), need("duration"))
    if kind == "paper_chirp":
        return PaperChirpReference(
            PaperReference(need("b"), need("c"), need("d"), need("omega"), float(params.get("offset", 0.0))),
            ChirpReference(0.0, need("amplitude"), need("omega0"), need("omega1"), need("duration")))
    if kind == "table":
        path = Path(str(params.get("file", "")))
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        if not path.is_file():
            raise ValueError(f"reference parameter file: {str(path)!r} is not a readable file")
        return TableReference.from_csv(path, params.get("column") or None)
    raise ValueError(f"reference parameter type: {kind!r} is not one of {', '.join(REFERENCE_TYPES)}")
