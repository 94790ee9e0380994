"""From a run's messages to its sampled series and its metrics.json (ROS-free).

Input: decoded messages as (topic, header stamp in ns, names, values); sample k of period
T has the stamp k*T, so k = loop.stamps.sample_index(stamp, T_ns) (docs/ros_interface.md). Per joint, the
controller's `controller_signals` carry everything Figs. 3-7 and the metrics need
(reference, position, effort, saturated, refused, x1, identification_error, ...); a joint
without them (a controller that publishes none) is rebuilt from its state (position),
effort_command (effort) and reference (x_d at each sample, from the preview windows).
`/plant_sim/step_timing` gives the latencies and the late-or-missing count.

The metrics are core.metrics.run_metrics on these series: the same function as every other
run. NOTE for the merge with neural_block_control/app/monitor.py (the live runs' decoder): the
sample alignment (the union of the joints' sample indices, first message of a sample
wins), the treatment of a sample missing for one joint (NaN; not saturated) and the
late-or-missing total (sum over samples of step_timing's `late_or_missing`) must be one
function for live and bag metrics to agree.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np

from neural_block_control.core.metrics import JointSeries, latency_summary, run_metrics
from neural_block_control.loop.stamps import period_ns, sample_index


@dataclass
class Stream:
    """One stamped, named vector stream (JointState used as such), rows keyed by sample."""

    names: tuple[str, ...] = ()
    rows: dict[int, np.ndarray] = field(default_factory=dict)
    stamps: list[int] = field(default_factory=list)

    def add(self, stamp_ns: int, names: tuple[str, ...], values: np.ndarray, T_ns: int) -> None:
        k = sample_index(stamp_ns, T_ns)
        if k in self.rows:
            return  # a repeated sample (lockstep re-publication): the first one counts
        if not self.names:
            self.names = tuple(names)
        elif tuple(names) != self.names:
            # a changed name list: map by name onto the first one
            lookup = dict(zip(names, values))
            values = np.array([lookup.get(n, math.nan) for n in self.names])
        self.rows[k] = np.asarray(values, dtype=float)
        self.stamps.append(stamp_ns)

    def table(self, ks: np.ndarray) -> dict[str, np.ndarray]:
        """name -> values at the samples ks (NaN where this stream has none)."""
        out = np.full((ks.size, len(self.names)), np.nan)
        for i, k in enumerate(ks.tolist()):
            row = self.rows.get(k)
            if row is not None:
                out[i, :row.size] = row[:len(self.names)]
        return {name: out[:, c] for c, name in enumerate(self.names)}


@dataclass
class JointStreams:
    signals: Stream = field(default_factory=Stream)
    state: Stream = field(default_factory=Stream)         # position, velocity, effort (applied)
    command: Stream = field(default_factory=Stream)       # effort
    reference: Stream = field(default_factory=Stream)     # x_d(k)


@dataclass
class RunSeries:
    """A run's samples: what the report plots and the metrics count."""

    joints: list[str]
    sample_time: float
    k: np.ndarray                       # sample indices
    time: np.ndarray                    # k T
    signals: dict[str, dict[str, np.ndarray]]   # joint -> name -> values (controller_signals or rebuilt)
    timing: dict[str, np.ndarray]       # step_timing name -> values at k (may be empty)
    latencies: np.ndarray               # every finite latency of step_timing (s)
    late_or_missing: int

    def joint_series(self, joint: str, effort_limit: float) -> JointSeries:
        s = self.signals[joint]
        nan = np.full(self.k.size, np.nan)
        saturated = s.get("saturated", np.zeros(self.k.size))
        return JointSeries(reference=s.get("reference", nan), position=s.get("position", nan),
                           effort=s.get("effort", nan),
                           identification_error=s.get("identification_error", nan),
                           saturated=np.nan_to_num(saturated, nan=0.0) > 0.5, effort_limit=effort_limit)


class Collector:
    """Accumulates a run's decoded messages (any order); `build` gives the RunSeries."""

    def __init__(self, joints: Iterable[str], sample_time: float) -> None:
        self.joints = list(joints)
        self.sample_time = float(sample_time)
        self.T_ns = period_ns(self.sample_time)
        self.streams = {j: JointStreams() for j in self.joints}
        self.timing = Stream()

    def add(self, topic: str, stamp_ns: int, names: tuple[str, ...], values: np.ndarray) -> bool:
        """Route one decoded message (values: JointState position, or the effort for
        effort_command, or [x_d(k)] for a reference point stamped k T); False if the topic is not a run's."""
        if topic == "/plant_sim/step_timing":
            self.timing.add(stamp_ns, names, values, self.T_ns)
            return True
        parts = topic.strip("/").split("/")
        if len(parts) != 2 or parts[0] not in self.streams:
            return False
        joint, what = parts
        streams = self.streams[joint]
        if what == "controller_signals":
            streams.signals.add(stamp_ns, names, values, self.T_ns)
        elif what == "state":
            streams.state.add(stamp_ns, ("position", "velocity", "effort"), values, self.T_ns)
        elif what == "effort_command":
            streams.command.add(stamp_ns, ("effort",), values, self.T_ns)
        elif what == "reference":
            streams.reference.add(stamp_ns, ("reference",), values, self.T_ns)
        else:
            return False
        return True

    def build(self) -> RunSeries:
        ks: set[int] = set()
        for joint in self.joints:
            s = self.streams[joint]
            ks.update(s.signals.rows if s.signals.rows else s.state.rows)
        k = np.array(sorted(ks), dtype=np.int64)
        signals: dict[str, dict[str, np.ndarray]] = {}
        for joint in self.joints:
            s = self.streams[joint]
            if s.signals.rows:
                signals[joint] = s.signals.table(k)
            else:
                signals[joint] = _rebuilt(s, k)
        timing = self.timing.table(k) if self.timing.rows else {}
        latency_names = [n for n in self.timing.names if n.endswith("_latency_s")]
        latencies = np.concatenate([timing[n] for n in latency_names]) if latency_names else np.zeros(0)
        latencies = latencies[np.isfinite(latencies)]
        late = timing.get("late_or_missing")
        late_total = int(np.nansum(late)) if late is not None else 0
        return RunSeries(self.joints, self.sample_time, k, k * self.sample_time, signals, timing,
                         latencies, late_total)


def _rebuilt(s: JointStreams, k: np.ndarray) -> dict[str, np.ndarray]:
    """The common signals of a joint whose controller publishes none."""
    state = s.state.table(k) if s.state.rows else {}
    nan = np.full(k.size, np.nan)
    position = state.get("position", nan)
    reference = s.reference.table(k).get("reference", nan) if s.reference.rows else nan
    effort = s.command.table(k).get("effort", nan) if s.command.rows else nan
    return {"reference": reference, "position": position, "tracking_error": reference - position,
            "effort": effort, "saturated": np.zeros(k.size), "refused": np.zeros(k.size)}


def metrics(series: RunSeries, *, experiment: str, controller: str, effort_limits: Mapping[str, float],
            metrics_from: float, wall_time_s: float, mode: str = "bag",
            extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """metrics.json of a run from its series (core.metrics.run_metrics)."""
    joints = {j: series.joint_series(j, effort_limits[j]) for j in series.joints}
    timing = None
    if series.timing:
        timing = {"late_or_missing_commands": series.late_or_missing,
                  **latency_summary(series.latencies.tolist())}
    refused = sum(int(np.nansum(series.signals[j].get("refused", np.zeros(0)))) for j in series.joints)
    return run_metrics(experiment=experiment, controller=controller, mode=mode,
                       sample_time=series.sample_time, time=series.time, joints=joints,
                       wall_time_s=wall_time_s, metrics_from=metrics_from, timing=timing,
                       extra={"refused_samples": refused, **(extra or {})})
