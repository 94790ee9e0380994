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
from neural_block_control.core.references import PreviewWindow, TrajectoryClock
from neural_block_control.loop import series
from neural_block_control.loop.bridge import BridgeCore
from neural_block_control.loop.safety import follow_arm, hold_trajectory
from neural_block_control.loop.series import RunSeries
from neural_block_control.params import factory
from neural_block_control.params.experiment import Experiment, controller_node


#: the in-process run's log is the one series model of every run (loop/series.py)
RunLog = RunSeries


def run_in_process(exp: Experiment, progress: Callable[[int, int], None] | None = None
                   ) -> tuple[RunSeries, dict[str, Any]]:
    """The closed loop in one process, in the order a lockstep ROS run uses: measure state k,
    each joint's controller answers from its own state and reference, the plant integrates.
    The plant side is the bridges' own (loop/bridge.BridgeCore over the simulated arm, armed
    at the start): every command passes the same safety layer, so a rule that fires over
    ROS (the chatter guard, a soft limit) fires here too, and lockstep equals this run then
    as well. What the layer did beyond arming is the metrics' `safety` entry."""
    robot, arm, safety = factory.simulated_bridge(exp.plant)
    core = BridgeCore(arm, safety, realtime=False)
    T, N, joints = exp.sample_time, exp.steps, exp.joints
    refs = [factory.reference(exp.references[j]) for j in joints]
    n = len(joints)
    publish_velocity = bool(exp.plant["publish_velocity"])
    unmeasured = [math.nan] * n
    sample = core.start(arm=True)
    q0, dq0 = sample.q, (sample.dq if publish_velocity else unmeasured)
    # rows are appended as Python tuples and turned into arrays once at the end: per-sample
    # numpy item assignment would cost more than the controllers themselves
    rows: dict[str, list[Any]] = {"reference": [], "position": [], "velocity": [], "effort": [],
                                  "saturated": [], "refused": []}
    signal_rows: list[list[tuple[float, ...]]] = [[] for _ in joints]
    signal_names: list[tuple[str, ...]] = [() for _ in joints]
    # while the arm takes no commands, as over ROS: the controllers suspended, the trajectory held
    followers: list[Any] = []   # the joint controllers, or the computed-torque baseline
    followed = core.safety.state
    clock = TrajectoryClock(max(round(exp.references[j]["resume_time"] / T) for j in joints))
    if exp.centralized:
        ct = factory.computed_torque(exp.computed_torque, robot)  # type: ignore[arg-type]
        ct.reset(np.array(q0))
        step = _centralized_step(ct, refs, T, rows, clock)
        followers = [ct]
    else:
        controllers = [factory.joint_controller(exp.controllers[j], controller_node(j)) for j in joints]
        for i, c in enumerate(controllers):
            c.reset(float(q0[i]), float(dq0[i]))
            signal_names[i] = c.signal_names
        step = _decentralized_step(controllers, refs, T, rows, signal_rows, clock)
        followers = controllers
    every = max(1, N // 100)
    names = [(joint,) for joint in joints]
    t_ns, on_decoded, advance = core.gate.t_ns, core.on_decoded, core.advance
    codes: list[float] = []   # the safety state each sample ended in, as step_timing's rows
    strikes: list[tuple[int, ...]] = []   # each joint's end-stop strikes so far, the same
    start = _time.perf_counter()
    for k in range(N):
        q = sample.q
        dq = sample.dq if publish_velocity else unmeasured
        tau = step(k, q, dq, sample.effort)   # a state carries the torque of the sample before
        rows["position"].append(q)
        rows["velocity"].append(dq)
        rows["effort"].append(tau)
        ns, now = k * t_ns, k * T
        for i, value in enumerate(tau):
            on_decoded(i, ns, names[i], (value,), now)
        closed = advance()
        codes.append(closed.safety_state)
        strikes.append(closed.end_stops)
        if core.safety.state != followed:   # as a bridge says each change
            followed = core.safety.state
            hold_trajectory(clock, followed, k + 1)
            for c in followers:
                follow_arm(c, followed)
        sample = closed.sample
        if progress is not None and (k % every == 0 or k == N - 1):
            progress(k + 1, N)
    wall = _time.perf_counter() - start
    log = series.from_rows(joints, T, _signals(joints, rows, signal_names, signal_rows, N),
                           np.array(rows["velocity"], dtype=float).reshape(N, n))
    limits = dict(exp.effort_limits)
    metrics = log.metrics(experiment=exp.name, controller=exp.controller, mode="in_process",
                          metrics_from=exp.runner["metrics_from"], effort_limits=limits, wall_time_s=wall)
    acted = safety_record(core, series.safety_summary(codes, T))
    if acted:
        metrics["safety"] = acted
    stops = series.end_stop_summary(np.array(strikes, dtype=float).reshape(N, n), joints, T)
    if stops is not None:   # the simulated arm reached an end stop: a real one would strike its hard stop
        metrics["end_stops"] = {**stops, "events": core.drain_backend_events()}
    return log, metrics


#: what the safety layer counts on every run that starts armed (not worth reporting)
_ROUTINE = {"to_armed", "to_active"}


def safety_record(core: BridgeCore, summary: dict[str, Any] | None) -> dict[str, Any] | None:
    """metrics.json's `safety` of an in-process run: what a ROS run's step timing gives
    (`summary`: the state at the end, when it left active; loop/series.safety_summary), and
    what only the layer itself knows here (why, its counts and events); None when the run went
    through it untouched."""
    layer = core.safety
    counts = {key: value for key, value in sorted(layer.counts.items()) if key not in _ROUTINE}
    if summary is None and not counts:
        return None
    events = [e for e in layer.drain_events() if "-> armed" not in e and "armed -> active" not in e]
    return {**(summary or {"state": layer.state, "left_active_at_s": None}), "reason": layer.reason,
            "counts": counts, "events": events}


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
                        rows: dict[str, list[Any]], signal_rows: list[list[tuple[float, ...]]],
                        clock: TrajectoryClock):
    windows = [PreviewWindow(r, T, c.preview_points, clock) for c, r in zip(controllers, refs)]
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


def _centralized_step(ct: Any, refs: list[Any], T: float, rows: dict[str, list[Any]], clock: TrajectoryClock):
    def step(k: int, q: Sequence[float], dq: Sequence[float], applied: list[float]) -> list[float]:
        samples = [clock.evaluate(r, k, T) for r in refs]
        tau, saturated = ct.step(q, dq, samples, k)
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
