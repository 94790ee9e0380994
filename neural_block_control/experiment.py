"""An experiment: which parameter files compose it, and its closed loop run in one process.

Files, in the order they are layered (later wins), the same for `nbc simulate` and for every
node started by `nbc run`:

    config/robots/<robot>.yaml            the arm (plant_sim)
    config/controllers/<controller>.yaml  per-joint gains (<joint>_controller) or the
                                          centralized baseline (computed_torque_controller)
    config/experiments/<name>.yaml        T, duration, references, initial state, sensing
    scenario files                        e.g. config/scenarios/payload_2kg.yaml
    --set node.parameter=value            last
"""
from __future__ import annotations

import csv
import math
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from neural_block_control import config as cfg
from neural_block_control import factory
from neural_block_control.core.controllers import JointController
from neural_block_control.core.metrics import JointSeries, run_metrics
from neural_block_control.parameters import SCHEMAS, validate

#: the controller files shipped in config/controllers (any other file there, or a path, works)
CONTROLLERS = ("neural", "pid", "computed_torque")
PLANT_NODE = "plant_sim"
RUNNER_NODE = "nbc"
CT_NODE = "computed_torque_controller"


def controller_node(joint: str) -> str:
    return f"{joint}_controller"


def reference_node(joint: str) -> str:
    return f"{joint}_reference"


def _resolve(folder: str, name: str, what: str) -> Path:
    """A config file by name (config/<folder>/<name>.yaml) or by path."""
    path = Path(name)
    if path.suffix in (".yaml", ".yml") and path.is_file():
        return path.resolve()
    candidate = cfg.config_dir() / folder / f"{name}.yaml"
    if candidate.is_file():
        return candidate
    known = sorted(p.stem for p in (cfg.config_dir() / folder).glob("*.yaml"))
    raise ValueError(f"{what} {name!r}: no such file; known: {', '.join(known) or 'none'} "
                     f"(in {cfg.config_dir() / folder}), or give a path to a .yaml file")


@dataclass
class Experiment:
    """A composed, validated experiment: every node's parameters as it will see them."""

    name: str
    controller: str
    files: list[Path]
    params: cfg.Params
    joints: list[str]
    runner: dict[str, Any]
    plant: dict[str, Any]
    references: dict[str, dict[str, Any]]
    controllers: dict[str, dict[str, Any]] = field(default_factory=dict)
    computed_torque: dict[str, Any] | None = None

    @property
    def centralized(self) -> bool:
        """True for the computed-torque baseline (one node for all joints)."""
        return self.computed_torque is not None

    @property
    def sample_time(self) -> float:
        return float(self.plant["sample_time"])

    @property
    def steps(self) -> int:
        return int(round(self.plant["duration"] / self.sample_time))


def compose(experiment: str, controller: str, *, plant: str | None = None,
            scenarios: Iterable[str] = (), overrides: Iterable[str] = ()) -> Experiment:
    """Layer the files, validate every node's parameters, check they agree with each other.
    `controller` names a file of config/controllers (or is a path): per-joint controllers, or
    the centralized baseline when the file configures computed_torque_controller."""
    controller_file = _resolve("controllers", controller, "--controller")
    centralized = CT_NODE in cfg.read_parameter_file(controller_file)
    experiment_file = _resolve("experiments", experiment, "--experiment")
    experiment_layer = cfg.read_parameter_file(experiment_file)
    override_layer = cfg.parse_overrides(overrides)
    scenario_files = [_resolve("scenarios", s, "scenario") for s in scenarios]
    robot = plant or cfg.for_node(cfg.merge(experiment_layer, override_layer), RUNNER_NODE).get("robot", "itl_2dof")
    files = [_resolve("robots", str(robot), "--plant"),
             controller_file, experiment_file, *scenario_files]
    params = cfg.merge(*(cfg.read_parameter_file(f) for f in files), override_layer)
    # every node an experiment can have: scenario files may address all of them
    known = {RUNNER_NODE, PLANT_NODE, CT_NODE, cfg.WILDCARD}

    def node_values(node: str, kind: str) -> dict[str, Any]:
        values = cfg.for_node(params, node, [p.name for p in SCHEMAS[kind]])
        if kind == "plant_sim":
            return factory.validate_plant(values, node)
        if kind == "reference_generator":
            return factory.validate_reference_generator(values, node)
        return validate(kind, values, node=node)

    runner = node_values(RUNNER_NODE, "nbc")
    plant_values = node_values(PLANT_NODE, "plant_sim")
    joints = list(plant_values["joints"])
    arm = factory.arm(plant_values)
    exp = Experiment(name=runner["name"], controller=controller_file.stem, files=files, params=params,
                     joints=joints, runner=runner, plant=plant_values, references={})
    known.update(controller_node(j) for j in joints)
    for joint in joints:
        node = reference_node(joint)
        known.add(node)
        exp.references[joint] = node_values(node, "reference_generator")
        factory.reference(exp.references[joint], node)  # fail now, not mid-run
    if centralized:
        exp.computed_torque = node_values(CT_NODE, "computed_torque_controller")
        factory.computed_torque(exp.computed_torque, arm)
    else:
        for joint in joints:
            node = controller_node(joint)
            values = node_values(node, "joint_controller")
            factory.joint_controller(values, node)
            exp.controllers[joint] = values
    _check_consistency(exp, arm)
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f"parameters given for unknown node(s) {', '.join(unknown)}; "
                         f"this experiment has {', '.join(sorted(known - {cfg.WILDCARD}))}")
    return exp


def _check_consistency(exp: Experiment, arm: Any) -> None:
    T = exp.sample_time
    nodes: list[tuple[str, Mapping[str, Any]]] = [(reference_node(j), exp.references[j]) for j in exp.joints]
    nodes += [(controller_node(j), exp.controllers[j]) for j in exp.controllers]
    if exp.computed_torque is not None:
        nodes.append((CT_NODE, exp.computed_torque))
    for node, values in nodes:
        if not math.isclose(values["sample_time"], T, rel_tol=0, abs_tol=1e-12):
            raise ValueError(f"{node}: sample_time {values['sample_time']} differs from plant_sim's {T}")
    for joint, link in zip(exp.joints, arm.links):
        for node, values in ((reference_node(joint), exp.references[joint]),
                             (controller_node(joint), exp.controllers.get(joint))):
            if values is not None and values["joint"] != joint:
                raise ValueError(f"{node}: parameter joint is {values['joint']!r}, expected {joint!r}")
        values = exp.controllers.get(joint)
        if values is not None and values["tau_max"] > link.effort_limit + 1e-12:
            raise ValueError(f"{controller_node(joint)}: tau_max {values['tau_max']} exceeds the "
                             f"actuator limit {link.effort_limit} of {joint}")


# ------------------------------------------------------------------------------- the run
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
    arm, plant = factory.plant(exp.plant)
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
        ct = factory.computed_torque(exp.computed_torque, arm)  # type: ignore[arg-type]
        ct.reset(q0)
        step = _centralized_step(ct, refs, T, rows)
    else:
        controllers = [factory.joint_controller(exp.controllers[j], controller_node(j)) for j in joints]
        for i, c in enumerate(controllers):
            c.reset(float(q0[i]), float(dq0[i]))
            signal_names[i] = c.signal_names
        step = _decentralized_step(controllers, refs, T, rows, signal_rows)
    every = max(1, N // 100)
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
        applied = plant.step(tau).tolist()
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
    limits = {j: link.effort_limit for j, link in zip(joints, arm.links)}
    metrics = run_metrics(experiment=exp.name, controller=exp.controller, mode="in_process",
                          sample_time=T, time=log.time, joints=log.series(limits), wall_time_s=wall,
                          metrics_from=exp.runner["metrics_from"],
                          extra={"refused_samples": int(log.refused.sum())})
    return log, metrics


def _decentralized_step(controllers: list[JointController], refs: list[Any], T: float,
                        rows: dict[str, list[Any]], signal_rows: list[list[tuple[float, ...]]]):
    pairs = list(zip(controllers, refs, signal_rows))
    reference, saturated, refused = rows["reference"], rows["saturated"], rows["refused"]

    def step(k: int, q: Sequence[float], dq: Sequence[float], applied: list[float]) -> list[float]:
        tau, xd, sat, ref = [], [], [], []
        for i, (c, r, sig) in enumerate(pairs):
            preview = r.preview(k, T)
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
