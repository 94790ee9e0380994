"""The closed loop of an experiment in one process (`nbc simulate`), in the order a lockstep
run over ROS uses, and what it writes: trajectory.csv and the paper's figures."""
from __future__ import annotations

import csv
import math
import time as _time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from neural_block_control.core.controllers import JointController
from neural_block_control.core.references import PreviewWindow
from neural_block_control.loop import series
from neural_block_control.loop.series import RunSeries
from neural_block_control.params import factory
from neural_block_control.params.experiment import Experiment, controller_node
from sim_plant.actuator import DelayLine


#: the in-process run's log is the one series model of every run (loop/series.py)
RunLog = RunSeries


def run_in_process(exp: Experiment, progress: Callable[[int, int], None] | None = None
                   ) -> tuple[RunSeries, dict[str, Any]]:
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
    log = series.from_rows(joints, T, _signals(joints, rows, signal_names, signal_rows, N),
                           np.array(rows["velocity"], dtype=float).reshape(N, n))
    limits = dict(exp.effort_limits)
    metrics = log.metrics(experiment=exp.name, controller=exp.controller, mode="in_process",
                          metrics_from=exp.runner["metrics_from"], effort_limits=limits, wall_time_s=wall)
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


def _signals(joints: Sequence[str], rows: dict[str, list[Any]], names: Sequence[tuple[str, ...]],
             signal_rows: Sequence[list[tuple[float, ...]]], N: int) -> dict[str, dict[str, np.ndarray]]:
    """Each joint's signals: its controller's (the common ones first), or for the
    centralized baseline, which reports none, the common ones from the loop's rows (as its
    node publishes them)."""
    out = {}
    for i, joint in enumerate(joints):
        if names[i]:
            table = np.array(signal_rows[i], dtype=float).reshape(N, len(names[i]))
            out[joint] = {name: table[:, c] for c, name in enumerate(names[i])}
            continue
        column = {key: np.array(rows[key], dtype=float).reshape(N, len(joints))[:, i]
                  for key in ("reference", "position", "effort", "saturated", "refused")}
        out[joint] = {"reference": column["reference"], "position": column["position"],
                      "tracking_error": column["reference"] - column["position"], "effort": column["effort"],
                      "saturated": column["saturated"], "refused": column["refused"]}
    return out


def _decentralized_step(controllers: list[JointController], refs: list[Any], T: float,
                        rows: dict[str, list[Any]], signal_rows: list[list[tuple[float, ...]]]):
    windows = [PreviewWindow(r, T, c.preview_points) for c, r in zip(controllers, refs)]
    pairs = list(zip(controllers, windows, signal_rows))
    reference, saturated, refused = rows["reference"], rows["saturated"], rows["refused"]

    def step(k: int, q: Sequence[float], dq: Sequence[float], applied: list[float]) -> list[float]:
        tau, xd, sat, ref = [], [], [], []
        for i, (c, window, sig) in enumerate(pairs):
            preview = window(k)    # = the reference's preview(k, T, c.preview_points)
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


def write_trajectory_csv(log: RunSeries, path: Path) -> None:
    """time; per joint: reference, position, velocity, neural states, errors, effort."""
    columns: list[tuple[str, np.ndarray]] = [("time", log.time)]
    nan = np.full(log.steps, np.nan)
    for i, j in enumerate(log.joints):
        sig = log.signals.get(j, {})
        reference, position = sig.get("reference", nan), sig.get("position", nan)
        saturated = (np.nan_to_num(sig.get("saturated", nan), nan=0.0) > 0.5).astype(float)
        columns += [
            (f"{j}_reference", reference), (f"{j}_position", position),
            (f"{j}_velocity", log.velocity[:, i]), (f"{j}_x1", sig.get("x1", nan)),
            (f"{j}_x2", sig.get("x2", nan)),
            (f"{j}_identification_error", sig.get("identification_error", nan)),
            (f"{j}_tracking_error", reference - position),
            (f"{j}_effort", sig.get("effort", nan)), (f"{j}_saturated", saturated),
        ]
    data = np.column_stack([c for _, c in columns])
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow([name for name, _ in columns])
        for row in data:
            writer.writerow(["" if math.isnan(v) else repr(float(v)) for v in row])


def write_figures(exp: Experiment, log: RunSeries, metrics: dict[str, Any], out: Path) -> list[str]:
    """The paper's Figs. 3-7 and report.html of an in-process run: the same drawing code as
    `nbc report` of a bag, fed from the run's series instead of a bag."""
    from neural_block_control.bag.loader import BagRun
    from neural_block_control.bag.report import write_runs_report

    limits = {j: m["effort_limit_nm"] for j, m in metrics["joints"].items()}
    run = BagRun(path=out, name=exp.name, custom={}, joints=list(log.joints), series=log,
                 experiment=exp.name, controller=exp.controller, source_mode="in_process",
                 metrics_from=float(exp.runner["metrics_from"]), effort_limits=limits,
                 wall_time_s=float(metrics["wall_time_s"]), metrics=metrics)
    return write_runs_report([run], out, formats=("png",), write_metrics=False)["figures"]
