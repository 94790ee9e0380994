"""From the recorded topics of a run to its figures: ROS-free, so the live monitor of
`nbc run` and a report made from a bag use exactly the same function.

Feed it decoded messages (stamp in integer nanoseconds, names, values) of

    /<joint>/controller_signals   add_signals(joint, stamp_ns, names, values)
    /plant_sim/step_timing        add_step_timing(stamp_ns, names, values)
    /joint_states                 add_joint_states(stamp_ns, names, position, velocity, effort)

in any order (rows are keyed by the sample index k = round(stamp / T)); then run_log()
gives the experiment.RunLog of the in-process runner (so trajectory.csv is written by the same
code) and metrics() the metrics.json document of design §5 with the `timing` block.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from neural_block_control.app.simulate import RunLog
from neural_block_control.core.metrics import latency_summary, run_metrics
from neural_block_control.loop.stamps import period_ns, sample_index

NAN = math.nan


@dataclass
class RunData:
    """Rows of one run, by sample index."""

    joints: list[str]
    sample_time: float
    signals: dict[str, dict[int, tuple[tuple[str, ...], tuple[float, ...]]]] = field(default_factory=dict)
    timing: dict[int, dict[str, float]] = field(default_factory=dict)
    joint_states: dict[int, dict[str, tuple[float, float, float]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t_ns = period_ns(self.sample_time)
        for joint in self.joints:
            self.signals.setdefault(joint, {})

    def index(self, stamp_ns: int) -> int:
        return sample_index(int(stamp_ns), self.t_ns)

    # ---------------------------------------------------------------------------- input
    def add_signals(self, joint: str, stamp_ns: int, names: Sequence[str], values: Sequence[float]) -> None:
        """One controller_signals message (the last one of a sample wins)."""
        if joint in self.signals:
            self.signals[joint][self.index(stamp_ns)] = (tuple(names), tuple(float(v) for v in values))

    def add_step_timing(self, stamp_ns: int, names: Sequence[str], values: Sequence[float]) -> None:
        self.timing[self.index(stamp_ns)] = {n: float(v) for n, v in zip(names, values)}

    def add_joint_states(self, stamp_ns: int, names: Sequence[str], position: Sequence[float],
                         velocity: Sequence[float], effort: Sequence[float]) -> None:
        row = {}
        for i, name in enumerate(names):
            row[name] = (float(position[i]) if i < len(position) else NAN,
                         float(velocity[i]) if i < len(velocity) else NAN,
                         float(effort[i]) if i < len(effort) else NAN)
        self.joint_states[self.index(stamp_ns)] = row

    # ---------------------------------------------------------------------------- output
    def steps(self) -> int:
        """Samples 0..N-1 with N = one past the last integrated sample (step_timing), or the
        last answered one when there is no timing."""
        last = max(self.timing, default=-1)
        if last < 0:
            last = max((max(rows, default=-1) for rows in self.signals.values()), default=-1)
        return last + 1

    def missing(self, steps: int | None = None) -> dict[str, int]:
        n = self.steps() if steps is None else steps
        out = {f"{j}_controller_signals": sum(1 for k in range(n) if k not in rows)
               for j, rows in self.signals.items()}
        out["step_timing"] = sum(1 for k in range(n) if k not in self.timing)
        return out

    def run_log(self, steps: int | None = None) -> RunLog:
        """The run as experiment.RunLog (rows 0..steps-1; NaN where a message is missing)."""
        n = self.steps() if steps is None else steps
        joints = self.joints
        m = len(joints)
        reference = np.full((n, m), NAN)
        position = np.full((n, m), NAN)
        velocity = np.full((n, m), NAN)
        effort = np.full((n, m), NAN)
        saturated = np.zeros((n, m), dtype=bool)
        refused = np.zeros((n, m), dtype=bool)
        signals: dict[str, dict[str, np.ndarray]] = {}
        for c, joint in enumerate(joints):
            rows = self.signals[joint]
            names: tuple[str, ...] = next(iter(rows.values()))[0] if rows else ()
            table = np.full((n, len(names)), NAN)
            for k, (row_names, values) in rows.items():
                if 0 <= k < n and row_names == names:
                    table[k] = values
            columns = {name: table[:, i] for i, name in enumerate(names)}
            signals[joint] = columns
            if "reference" in columns:
                reference[:, c] = columns["reference"]
                position[:, c] = columns["position"]
                effort[:, c] = columns["effort"]
                saturated[:, c] = columns["saturated"] == 1.0
                refused[:, c] = columns["refused"] == 1.0
            for k, row in self.joint_states.items():
                if 0 <= k < n and joint in row:
                    velocity[k, c] = row[joint][1]
        return RunLog(joints, self.sample_time, np.arange(n) * self.sample_time, reference=reference,
                      position=position, velocity=velocity, effort=effort, saturated=saturated,
                      refused=refused, signals=signals)

    def timing_summary(self, steps: int | None = None) -> dict[str, Any]:
        """`timing` of metrics.json: commands late or missing, latency percentiles (all
        joints pooled), the fraction of samples whose every command was fresh."""
        n = self.steps() if steps is None else steps
        latencies: list[float] = []
        late = 0
        fresh_steps = 0
        for k in range(n):
            row = self.timing.get(k)
            if row is None:
                late += len(self.joints)
                continue
            values = [row.get(f"{j}_latency_s", NAN) for j in self.joints]
            latencies.extend(v for v in values if math.isfinite(v))
            count = int(row.get("late_or_missing", 0.0))
            late += count
            fresh_steps += count == 0
        summary: dict[str, Any] = {"late_or_missing_commands": late}
        summary.update(latency_summary(latencies))
        summary["fresh_command_fraction"] = fresh_steps / n if n else NAN
        return summary

    def wall_time(self) -> float:
        """Wall time of the run as the plant measured it (sample 0 to the last step)."""
        last = max(self.timing, default=None)
        return self.timing[last].get("wall_time_s", NAN) if last is not None else NAN

    def metrics(self, *, experiment: str, controller: str, mode: str, metrics_from: float,
                effort_limits: Mapping[str, float], steps: int | None = None,
                wall_time_s: float | None = None, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The metrics.json document (design §5) of the recorded run."""
        n = self.steps() if steps is None else steps
        log = self.run_log(n)
        document_extra = {"refused_samples": int(log.refused.sum()),
                          "missing_messages": self.missing(n)}
        document_extra.update(extra or {})
        return run_metrics(experiment=experiment, controller=controller, mode=mode,
                           sample_time=self.sample_time, time=log.time,
                           joints=log.series(effort_limits),
                           wall_time_s=self.wall_time() if wall_time_s is None else wall_time_s,
                           metrics_from=metrics_from, timing=self.timing_summary(n),
                           extra=document_extra)
