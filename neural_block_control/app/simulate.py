"""The closed loop of an experiment in one process (`nbc simulate`), in the order a lockstep
run over ROS uses, and what it writes: trajectory.csv and the paper's figures."""
from __future__ import annotations

import csv
import math
import time as _time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from neural_block_control.core.controllers import JointController
from neural_block_control.core.metrics import JointSeries, run_metrics
from neural_block_control.params import factory
from neural_block_control.params.experiment import Experiment, controller_node
from sim_plant.actuator import DelayLine


@dataclass
class RunLog:
    """Everything sampled during a run, one row per sample k (state before step k)."""

    joints: list[str]
    sample_time: float
    time: np.ndarray
    reference: np.ndarray        # (N, joints)
    position: np.ndarray         # measured
    velocity: np.ndarray         # as published (true, or NaN when not published)
    effort: np.ndarray
    saturated: np.ndarray
    refused: np.ndarray
    signals: dict[str, dict[str, np.ndarray]]  # joint -> signal -> (N,)

    def series(self, effort_limits: Mapping[str, float]) -> dict[str, JointSeries]:
        out = {}
        for i, joint in enumerate(self.joints):
            ident = self.signals.get(joint, {}).get("identification_error")
            out[joint] = JointSeries(
                reference=self.reference[:, i], position=self.position[:, i], effort=self.effort[:, i],
                identification_error=ident if ident is not None else np.full(self.time.size, np.nan),
                saturated=self.saturated[:, i], effort_limit=effort_limits[joint])
        return out


def run_in_process(exp: Experiment, progress: Callable[[int, int], None] | None = None
                   ) -> tuple[RunLog, dict[str, Any]]:
    """The closed loop in one process, in the order a lockstep ROS run uses: measure state k,
    each joint's controller answers from its own state and reference, the plant integrates."""
    robot, plant = factory.plant(exp.plant)
    T, N, joints = exp.sample_time, exp.steps, exp.joints
    refs = [factory.reference(exp.references[j]) for j in joints]
    n = len(joints)
    q0 = plant.measured_position()
    publish_velocity = bool(exp.plant["publish_velocity"])
    unmeasured = [math.nan] * n
    dq0 = plant.dq if publish_velocity else np.full(n, np.nan)
    # rows are appended as Python tuples and turned into arrays once at the end: per-sample
    # numpy item assignment would cost more than the controllers themselves
    rows: dict[str, list[Any]] = {"reference": [], "position": [], "velocity": [], "effort": [],
                                  "saturated": [], "refused": []}
    signal_rows: list[list[tuple[float, ...]]] = [[] for _ in joints]
    signal_names: list[tuple[str, ...]] = [() for _ in joints]
    if exp.centralized:
        ct = factory.computed_torque(exp.computed_torque, robot)  # type: ignore[arg-type]
        ct.reset(q0)
        step = _centralized_step(ct, refs, T, rows)
    else:
        controllers = [factory.joint_controller(exp.controllers[j], controller_node(j)) for j in joints]
        for i, c in enumerate(controllers):
            c.reset(float(q0[i]), float(dq0[i]))
            signal_names[i] = c.signal_names
        step = _decentralized_step(controllers, refs, T, rows, signal_rows)
    every = max(1, N // 100)
    actuate = _actuation(plant, n, T, float(exp.plant["actuation_delay"]))
    start = _time.perf_counter()
    applied = [0.0] * n  # what a state message carries: the torque of the previous sample
    for k in range(N):
        q, dq = plant.measured()
        if not publish_velocity:
            dq = unmeasured
        tau = step(k, q, dq, applied)
        rows["position"].append(q)
        rows["velocity"].append(dq)
        rows["effort"].append(tau)
        applied = actuate(k, tau)
        if progress is not None and (k % every == 0 or k == N - 1):
            progress(k + 1, N)
    wall = _time.perf_counter() - start
    shape = (N, n)
    arrays = {key: np.array(value, dtype=bool if key in ("saturated", "refused") else float).reshape(shape)
              for key, value in rows.items()}
    signals = {}
    for i, joint in enumerate(joints):
        names = signal_names[i]
        table = np.full((N, len(names)), np.nan)
        for k, values in enumerate(signal_rows[i]):
            table[k] = values
        signals[joint] = {name: table[:, c] for c, name in enumerate(names)}
    log = RunLog(joints, T, np.arange(N) * T, signals=signals, **arrays)
    limits = dict(exp.effort_limits)
    metrics = run_metrics(experiment=exp.name, controller=exp.controller, mode="in_process",
                          sample_time=T, time=log.time, joints=log.series(limits), wall_time_s=wall,
                          metrics_from=exp.runner["metrics_from"],
                          extra={"refused_samples": int(log.refused.sum())})
    return log, metrics


def _actuation(plant: Any, joints: int, T: float, delay: float) -> Callable[[int, list[float]], list[float]]:
    """How command k reaches the arm: with no delay it is held over sample k (the zero-order
    hold, `plant.step`); with `delay` (plant_sim's actuation_delay) it acts from k T + delay
    and the previous torque until then (sim_plant.actuator.DelayLine, `step_piecewise`).
    Returns the torque applied over the sample (its mean), which the next state reports."""
    if delay == 0.0:
        return lambda k, tau: plant.step(tau).tolist()
    line = DelayLine(joints, T)

    def actuate(k: int, tau: list[float]) -> list[float]:
        for j, value in enumerate(tau):
            line.push(j, k * T + delay, value)
        return plant.step_piecewise(line.segments(k * T)).tolist()

    return actuate


def _decentralized_step(controllers: list[JointController], refs: list[Any], T: float,
                        rows: dict[str, list[Any]], signal_rows: list[list[tuple[float, ...]]]):
    pairs = list(zip(controllers, refs, signal_rows))
    reference, saturated, refused = rows["reference"], rows["saturated"], rows["refused"]

    def step(k: int, q: Sequence[float], dq: Sequence[float], applied: list[float]) -> list[float]:
        tau, xd, sat, ref = [], [], [], []
        for i, (c, r, sig) in enumerate(pairs):
            preview = r.preview(k, T, c.preview_points)
            command = c.step(q[i], dq[i], preview, applied[i], k)
            xd.append(preview[0])
            sat.append(command.saturated)
            ref.append(command.refused)
            sig.append(command.signals)
            tau.append(command.effort)
        reference.append(xd)
        saturated.append(sat)
        refused.append(ref)
        return tau

    return step


def _centralized_step(ct: Any, refs: list[Any], T: float, rows: dict[str, list[Any]]):
    def step(k: int, q: Sequence[float], dq: Sequence[float], applied: list[float]) -> list[float]:
        samples = [r.evaluate(k * T) for r in refs]
        tau, saturated = ct.step(q, dq, samples)
        rows["reference"].append([s[0] for s in samples])
        rows["saturated"].append(saturated)
        rows["refused"].append([False] * len(samples))
        return [float(x) for x in tau]

    return step


def write_trajectory_csv(log: RunLog, path: Path) -> None:
    """time; per joint: reference, position, velocity, neural states, errors, effort."""
    columns: list[tuple[str, np.ndarray]] = [("time", log.time)]
    for i, j in enumerate(log.joints):
        sig = log.signals.get(j, {})
        nan = np.full(log.time.size, np.nan)
        columns += [
            (f"{j}_reference", log.reference[:, i]), (f"{j}_position", log.position[:, i]),
            (f"{j}_velocity", log.velocity[:, i]), (f"{j}_x1", sig.get("x1", nan)),
            (f"{j}_x2", sig.get("x2", nan)),
            (f"{j}_identification_error", sig.get("identification_error", nan)),
            (f"{j}_tracking_error", log.reference[:, i] - log.position[:, i]),
            (f"{j}_effort", log.effort[:, i]), (f"{j}_saturated", log.saturated[:, i].astype(float)),
        ]
    data = np.column_stack([c for _, c in columns])
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow([name for name, _ in columns])
        for row in data:
            writer.writerow(["" if math.isnan(v) else repr(float(v)) for v in row])


def write_figures(exp: Experiment, log: RunLog, metrics: dict[str, Any], out: Path) -> list[str]:
    """The paper's Figs. 3-7 and report.html of an in-process run: the same drawing code as
    `nbc report` of a bag, fed from the run's log instead of a bag."""
    from neural_block_control.bag.loader import BagRun
    from neural_block_control.bag.report import write_runs_report
    from neural_block_control.bag.series import RunSeries

    k = np.arange(log.time.size)
    # the common signals from the log's arrays: the centralized baseline reports no signals
    signals = {}
    for i, joint in enumerate(log.joints):
        signals[joint] = {"reference": log.reference[:, i], "position": log.position[:, i],
                          "tracking_error": log.reference[:, i] - log.position[:, i],
                          "effort": log.effort[:, i], "saturated": log.saturated[:, i].astype(float),
                          "refused": log.refused[:, i].astype(float), **log.signals.get(joint, {})}
    series = RunSeries(joints=list(log.joints), sample_time=log.sample_time, k=k, time=log.time,
                       signals=signals, timing={}, latencies=np.array([]), late_or_missing=0)
    limits = {j: m["effort_limit_nm"] for j, m in metrics["joints"].items()}
    run = BagRun(path=out, name=exp.name, custom={}, joints=list(log.joints), series=series,
                 experiment=exp.name, controller=exp.controller, source_mode="in_process",
                 metrics_from=float(exp.runner["metrics_from"]), effort_limits=limits,
                 wall_time_s=float(metrics["wall_time_s"]), metrics=metrics)
    return write_runs_report([run], out, formats=("png",), write_metrics=False)["figures"]
