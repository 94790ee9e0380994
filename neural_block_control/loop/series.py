"""One model of a run's sampled series, from its messages to its metrics (ROS-free).

Every run is described by the same RunSeries: the in-process loop (app/simulate.py) fills
it from its arrays; a run over ROS, live (app/monitor.py, `nbc run --no-bag`) or from its
bag (bag/loader.py: `nbc run`, `nbc report`), fills it from its decoded messages through a
Collector. trajectory.csv and metrics.json are written from it, so the figures of one run
agree whichever way it was read.

Messages (docs/ros_interface.md) are keyed by their sample index k = round(stamp / T).

Rows: one per sample, k = 0 .. N-1 with no gap (a sample no stream has is a row of NaN);
N is the run's step count when it is known (`build(steps)`), else one past the last sample
any stream has. A row starts at the first sample a stream has when no step count is given
(a bag recorded from the middle of a run).

Alignment, one rule for every stream: **the first message of a sample counts**, later ones
of the same sample are counted as repeated and ignored. The first is the one the loop acted
on: the plant integrates the first command of a sample in both modes (a second answer to a
re-published state is dropped), a controller publishes its signals with that command, and
a re-published state or step-timing row repeats its sample (same stamp). Taking the last
would let a late or spurious message rewrite a sample after the fact.

Late counts: step timing (one row per integrated sample, on a reliable topic) gives, per
sample, `late_or_missing` (joints whose command was late or missing) and the latencies.
**A sample without its step-timing row counts every joint's command as late or missing,
and the sample as not fresh**: nothing vouches that its commands were in time, and the
simulation must not be kinder than the hardware. A run with no step timing at all (in
process, or a bag recorded without it) has no `timing` block.

A sample missing for one joint (no controller_signals) is NaN in that joint's series and
counts as not saturated and not refused; the metrics skip NaN (core.metrics).
"""
from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from neural_block_control.core.guards import REFUSAL_NAMES
from neural_block_control.core.metrics import JointSeries, latency_summary, run_metrics
from neural_block_control.loop.safety import ACTIVE, ARMED, DISARMED, STATE_CODES, state_name
from neural_block_control.loop.stamps import period_ns, sample_index
from neural_block_control.loop.topics import JOINT_STATES, STEP_TIMING

NAN = math.nan
#: the common columns every joint has in a RunSeries (core.controllers.COMMON_SIGNALS)
COMMON = ("reference", "position", "tracking_error", "effort", "saturated", "refused")


# ------------------------------------------------------------------------------ the series
@dataclass
class RunSeries:
    """A run's samples, one row per sample k: what trajectory.csv holds, the figures plot and
    the metrics count."""

    joints: list[str]
    sample_time: float
    k: np.ndarray                                   # sample indices, consecutive
    signals: dict[str, dict[str, np.ndarray]]       # joint -> name -> (N,): controller_signals
    velocity: np.ndarray                            # (N, joints) as the plant published it
    timing: dict[str, np.ndarray] = field(default_factory=dict)  # step_timing name -> (N,); {}: none
    missing: dict[str, int] | None = None           # rows missing per stream (None: not from messages)
    repeated: int = 0                               # messages ignored as repeats of a sample

    @property
    def steps(self) -> int:
        return int(self.k.size)

    @property
    def time(self) -> np.ndarray:
        return self.k * self.sample_time

    def column(self, name: str) -> np.ndarray:
        """(N, joints) of one signal (NaN where a joint has none)."""
        nan = np.full(self.steps, NAN)
        return np.column_stack([self.signals[j].get(name, nan) for j in self.joints]) if self.joints \
            else np.zeros((self.steps, 0))

    @property
    def reference(self) -> np.ndarray:
        return self.column("reference")

    @property
    def position(self) -> np.ndarray:
        return self.column("position")

    @property
    def effort(self) -> np.ndarray:
        return self.column("effort")

    @property
    def saturated(self) -> np.ndarray:
        return np.nan_to_num(self.column("saturated"), nan=0.0) > 0.5

    @property
    def refused(self) -> np.ndarray:
        return np.nan_to_num(self.column("refused"), nan=0.0) > 0.5

    def joint_series(self, joint: str, effort_limit: float) -> JointSeries:
        s = self.signals[joint]
        nan = np.full(self.steps, NAN)
        saturated = np.nan_to_num(s.get("saturated", nan), nan=0.0) > 0.5
        return JointSeries(reference=s.get("reference", nan), position=s.get("position", nan),
                           effort=s.get("effort", nan), identification_error=s.get("identification_error", nan),
                           saturated=saturated, effort_limit=effort_limit)

    def refusal_reasons(self) -> dict[str, dict[str, int]]:
        """metrics.json's `refusals`: per joint, its refused samples counted by the guard
        that refused them (the controller's `guard_reason`, core.guards.REFUSAL_NAMES); only
        joints with any, and only controllers that report a reason."""
        out: dict[str, dict[str, int]] = {}
        for joint in self.joints:
            reason = self.signals[joint].get("guard_reason")
            if reason is None:
                continue
            codes, counts = np.unique(reason[np.isfinite(reason) & (reason > 0)], return_counts=True)
            if codes.size:
                out[joint] = {REFUSAL_NAMES.get(int(c), f"reason_{int(c)}"): int(n) for c, n in zip(codes, counts)}
        return out

    # ---------------------------------------------------------------------------- timing
    def latencies(self) -> np.ndarray:
        """Every finite state-to-command latency of step timing (s), all joints pooled."""
        values = [self.timing[f"{j}_latency_s"] for j in self.joints if f"{j}_latency_s" in self.timing]
        pooled = np.concatenate(values) if values else np.zeros(0)
        return pooled[np.isfinite(pooled)]

    def late_per_sample(self) -> np.ndarray:
        """Commands late or missing at each sample; a sample without its step-timing row (or
        with a non-finite count) counts every joint (see the module text)."""
        late = self.timing.get("late_or_missing")
        if late is None:
            return np.full(self.steps, float(len(self.joints)))
        return np.where(np.isfinite(late), late, float(len(self.joints)))

    def timing_summary(self) -> dict[str, Any] | None:
        """metrics.json's `timing`: commands late or missing, latency percentiles, the
        fraction of samples whose every command was fresh; None without step timing."""
        if not self.timing:
            return None
        late = self.late_per_sample()
        summary: dict[str, Any] = {"late_or_missing_commands": int(late.sum())}
        summary.update(latency_summary(self.latencies().tolist()))
        summary["fresh_command_fraction"] = float(np.mean(late == 0)) if late.size else NAN
        return summary

    def safety_summary(self) -> dict[str, Any] | None:
        """metrics.json's `safety` from step timing's safety_state (safety_summary)."""
        codes = self.timing.get("safety_state")
        return None if codes is None else safety_summary(codes, self.sample_time)

    def end_stop_summary(self) -> dict[str, Any] | None:
        """metrics.json's `end_stops` from step timing's `<joint>_end_stop_strikes`
        (end_stop_summary); None without them."""
        columns = [self.timing.get(f"{j}_end_stop_strikes") for j in self.joints]
        if any(c is None for c in columns):
            return None
        return end_stop_summary(np.stack(columns, axis=1), self.joints, self.sample_time)

    def wall_time(self) -> float:
        """Wall time of the run as the plant measured it (its last step-timing row), NaN
        without one."""
        wall = self.timing.get("wall_time_s")
        if wall is None:
            return NAN
        finite = wall[np.isfinite(wall)]
        return float(finite[-1]) if finite.size else NAN

    # ---------------------------------------------------------------------------- metrics
    def metrics(self, *, experiment: str, controller: str, mode: str, metrics_from: float,
                effort_limits: Mapping[str, float], wall_time_s: float | None = None,
                extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The metrics.json document of the run (core.metrics.run_metrics on these series)."""
        document_extra: dict[str, Any] = {"refused_samples": int(self.refused.sum())}
        refusals = self.refusal_reasons()
        if refusals:
            document_extra["refusals"] = refusals
        if self.missing is not None:
            document_extra["missing_messages"] = dict(self.missing)
            document_extra["repeated_messages"] = self.repeated
        safety = self.safety_summary()
        if safety is not None:
            document_extra["safety"] = safety
        stops = self.end_stop_summary()
        if stops is not None:
            document_extra["end_stops"] = stops
        document_extra.update(extra or {})
        # a run armed late (a bridge to an arm starts disarmed) is measured from its arming on
        metrics_from = metrics_from + (safety or {}).get("active_from_s", 0.0)
        return run_metrics(experiment=experiment, controller=controller, mode=mode,
                           sample_time=self.sample_time, time=self.time,
                           joints={j: self.joint_series(j, effort_limits[j]) for j in self.joints},
                           wall_time_s=self.wall_time() if wall_time_s is None else wall_time_s,
                           metrics_from=metrics_from, timing=self.timing_summary(), extra=document_extra)


def safety_summary(codes: Sequence[float] | np.ndarray, sample_time: float) -> dict[str, Any] | None:
    """metrics.json's `safety` from the safety state each sample ended in (loop/safety.py
    STATE_CODES; NaN: no row for it): None for a run that became active at its start and
    stayed so; else the state at the end, when the bridge left active (`left_active_at_s`,
    None if it never did or never got there, as a bridge nobody armed) and, for a bridge armed
    later than its start, when it first was (`active_from_s`: the metrics count from
    there). A run armed and disarmed again without going active (the armed wait:
    loop/safety.py SafetyLayer._arm_timeout) says when (`disarmed_while_armed_at_s`): over
    ROS the rows say only that, the bridge's log says why."""
    values = np.asarray(codes, dtype=float)
    known = np.flatnonzero(np.isfinite(values))
    if not known.size:
        return None
    active = STATE_CODES[ACTIVE]
    reached = np.flatnonzero(values == active)
    # first active (s) when the first row is disarmed (armed by a request, later); 0 for a run
    # armed at its start (auto_arm, in process), which counts from 0
    armed_late = float(reached[0] * sample_time) \
        if reached.size and values[known[0]] == STATE_CODES[DISARMED] else 0.0
    left = np.zeros(0, dtype=int)
    if reached.size:
        after = np.arange(values.size) > reached[0]
        left = np.flatnonzero(after & np.isfinite(values) & (values != active))
        if not left.size and not armed_late:
            return None
    summary: dict[str, Any] = {"state": state_name(values[known[-1]]), "left_active_at_s": float(left[0] * sample_time) if left.size else None}
    if armed_late:
        summary["active_from_s"] = armed_late
    if not reached.size:
        armed = np.flatnonzero(values == STATE_CODES[ARMED])
        ended = (np.flatnonzero((np.arange(values.size) > armed[0]) & (values == STATE_CODES[DISARMED]))
                 if armed.size else armed)
        if ended.size:
            summary["disarmed_while_armed_at_s"] = float(ended[0] * sample_time)
    return summary


def end_stop_summary(strikes: np.ndarray, joints: Sequence[str], sample_time: float) -> dict[str, Any] | None:
    """metrics.json's `end_stops` from each joint's end-stop strikes so far at the end of each
    sample (N, n; NaN: no row): None when no joint struck one; else the strikes of each joint
    that did and when the first came (the end of its sample, s)."""
    values = np.asarray(strikes, dtype=float)
    finite = np.where(np.isfinite(values), values, 0.0)
    if not finite.size or not finite.any():
        return None
    total = finite.max(axis=0)
    first = int(np.flatnonzero(finite.any(axis=1))[0])
    return {"strikes": {j: int(n) for j, n in zip(joints, total) if n}, "first_at_s": (first + 1) * sample_time}


def from_rows(joints: Sequence[str], sample_time: float, signals: Mapping[str, Mapping[str, np.ndarray]],
              velocity: np.ndarray) -> RunSeries:
    """A RunSeries of a run sampled in process (every row present, no step timing)."""
    n = int(np.asarray(velocity).shape[0])
    return RunSeries(list(joints), float(sample_time), np.arange(n), {j: dict(signals[j]) for j in joints},
                     np.asarray(velocity, dtype=float).reshape(n, len(joints)))


# ------------------------------------------------------------------------------ messages
class Stream:
    """One stamped, named vector stream, rows keyed by sample; the first message of a
    sample counts (module text). Rows are kept in one flat buffer of doubles (a 30 min run
    has millions of rows: a numpy array each would cost several times their data)."""

    def __init__(self) -> None:
        self.names: tuple[str, ...] = ()
        self.rows: dict[int, int] = {}      # sample index -> row in the buffer
        self._data = array("d")
        self.repeated = 0

    def add(self, k: int, names: Sequence[str], values: Sequence[float]) -> None:
        if k in self.rows:
            self.repeated += 1
            return
        names = tuple(names)
        if not self.names:
            self.names = names
        width = len(self.names)
        if names != self.names:  # a changed name list: mapped by name onto the first one
            lookup = dict(zip(names, np.asarray(values, dtype=float).tolist()))
            values = [lookup.get(n, NAN) for n in self.names]
        row = np.full(width, NAN)
        given = np.asarray(values, dtype=float)[:width]
        row[:given.size] = given
        self.rows[k] = len(self.rows)
        self._data.frombytes(row.tobytes())

    def table(self, ks: np.ndarray) -> dict[str, np.ndarray]:
        """name -> values at the samples ks (NaN where this stream has none)."""
        width = len(self.names)
        out = np.full((ks.size, width), NAN)
        if ks.size and self.rows and width:
            data = np.frombuffer(self._data, dtype=float).reshape(-1, width)
            first = int(ks[0])
            where = np.fromiter(self.rows.keys(), dtype=np.int64, count=len(self.rows)) - first
            which = np.fromiter(self.rows.values(), dtype=np.int64, count=len(self.rows))
            inside = (where >= 0) & (where < ks.size)
            out[where[inside]] = data[which[inside]]
        return {name: out[:, c] for c, name in enumerate(self.names)}

    def missing(self, ks: np.ndarray) -> int:
        return int(sum(1 for k in ks.tolist() if k not in self.rows))


def _first(values: Sequence[float]) -> float:
    return float(values[0]) if len(values) else NAN


class Collector:
    """A run's decoded messages, in any order; `build` gives its RunSeries.

    Per joint: `controller_signals` (everything Figs. 3-7 and the metrics need); for a joint
    whose controller publishes none, its state (position), effort_command (effort) and
    reference (x_d at each sample) instead. /joint_states (else each joint's state) gives the
    velocity column; /plant_sim/step_timing the timing."""

    def __init__(self, joints: Iterable[str], sample_time: float) -> None:
        self.joints = list(joints)
        self.sample_time = float(sample_time)
        self.t_ns = period_ns(self.sample_time)
        self.signals = {j: Stream() for j in self.joints}
        self.state = {j: Stream() for j in self.joints}       # position, velocity, effort (applied)
        self.command = {j: Stream() for j in self.joints}     # effort
        self.reference = {j: Stream() for j in self.joints}   # x_d(k)
        self.joint_states = Stream()                          # velocity per joint
        self.timing = Stream()

    def index(self, stamp_ns: int) -> int:
        return sample_index(int(stamp_ns), self.t_ns)

    # ---------------------------------------------------------------------------- input
    def add_signals(self, joint: str, stamp_ns: int, names: Sequence[str], values: Sequence[float]) -> None:
        """One controller_signals message (names, position)."""
        if joint in self.signals:
            self.signals[joint].add(self.index(stamp_ns), names, values)

    def add_step_timing(self, stamp_ns: int, names: Sequence[str], values: Sequence[float]) -> None:
        self.timing.add(self.index(stamp_ns), names, values)

    def add_joint_states(self, stamp_ns: int, names: Sequence[str], position: Sequence[float],
                         velocity: Sequence[float], effort: Sequence[float]) -> None:
        """One /joint_states message: its velocities are the velocity column."""
        row = [float(velocity[i]) if i < len(velocity) else NAN for i in range(len(names))]
        self.joint_states.add(self.index(stamp_ns), names, row)

    def add_state(self, joint: str, stamp_ns: int, position: Sequence[float], velocity: Sequence[float],
                  effort: Sequence[float]) -> None:
        if joint in self.state:
            self.state[joint].add(self.index(stamp_ns), ("position", "velocity", "effort"),
                                  (_first(position), _first(velocity), _first(effort)))

    def add_command(self, joint: str, stamp_ns: int, effort: Sequence[float]) -> None:
        if joint in self.command:
            self.command[joint].add(self.index(stamp_ns), ("effort",), (_first(effort),))

    def add_reference(self, joint: str, stamp_ns: int, value: float) -> None:
        """x_d at the sample stamped stamp_ns (a point of a preview window)."""
        if joint in self.reference:
            self.reference[joint].add(self.index(stamp_ns), ("reference",), (value,))

    def add_joint_state_message(self, topic: str, stamp_ns: int, names: Sequence[str],
                                position: Sequence[float], velocity: Sequence[float],
                                effort: Sequence[float]) -> bool:
        """Route one decoded sensor_msgs/JointState of the run by its topic; False if the
        topic is none of the run's JointState topics."""
        if topic == STEP_TIMING:
            self.add_step_timing(stamp_ns, names, position)
            return True
        if topic == JOINT_STATES:
            self.add_joint_states(stamp_ns, names, position, velocity, effort)
            return True
        parts = topic.strip("/").split("/")
        if len(parts) != 2 or parts[0] not in self.signals:
            return False
        joint, what = parts
        if what == "controller_signals":
            self.add_signals(joint, stamp_ns, names, position)
        elif what == "state":
            self.add_state(joint, stamp_ns, position, velocity, effort)
        elif what == "effort_command":
            self.add_command(joint, stamp_ns, effort)
        else:
            return False
        return True

    def signal_names(self, joint: str) -> tuple[str, ...]:
        return self.signals[joint].names

    # ---------------------------------------------------------------------------- output
    def _streams(self) -> list[Stream]:
        return [self.timing, self.joint_states, *self.signals.values(), *self.state.values(),
                *self.command.values()]

    def samples(self, steps: int | None = None) -> np.ndarray:
        """The rows: 0..steps-1, else from the first to the last sample any stream has."""
        if steps is not None:
            return np.arange(int(steps))
        seen = [k for s in self._streams() for k in (min(s.rows, default=None), max(s.rows, default=None))
                if k is not None]
        return np.arange(min(seen), max(seen) + 1) if seen else np.arange(0)

    def build(self, steps: int | None = None) -> RunSeries:
        ks = self.samples(steps)
        signals = {j: self.signals[j].table(ks) if self.signals[j].rows else self._rebuilt(j, ks)
                   for j in self.joints}
        if self.joint_states.rows:
            table = self.joint_states.table(ks)
            nan = np.full(ks.size, NAN)
            velocity = np.column_stack([table.get(j, nan) for j in self.joints])
        else:
            velocity = np.column_stack([self.state[j].table(ks).get("velocity", np.full(ks.size, NAN))
                                        for j in self.joints])
        missing = {f"{j}_controller_signals": self.signals[j].missing(ks) for j in self.joints
                   if self.signals[j].rows}
        if self.timing.rows:
            missing["step_timing"] = self.timing.missing(ks)
        repeated = sum(s.repeated for s in self._streams())
        return RunSeries(self.joints, self.sample_time, ks, signals, velocity.reshape(ks.size, len(self.joints)),
                         self.timing.table(ks) if self.timing.rows else {}, missing, repeated)

    def _rebuilt(self, joint: str, ks: np.ndarray) -> dict[str, np.ndarray]:
        """The common signals of a joint whose controller publishes none."""
        nan = np.full(ks.size, NAN)
        position = self.state[joint].table(ks).get("position", nan)
        reference = self.reference[joint].table(ks).get("reference", nan)
        effort = self.command[joint].table(ks).get("effort", nan)
        return {"reference": reference, "position": position, "tracking_error": reference - position,
                "effort": effort, "saturated": np.zeros(ks.size), "refused": np.zeros(ks.size)}
