"""An experiment: which parameter files compose it, every node's validated parameters.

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

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

from neural_block_control.params import factory
from neural_block_control.params import files as cfg
from neural_block_control.params.schema import SCHEMAS, validate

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
    known = available(folder)
    raise ValueError(f"{what} {name!r}: no such file; known: {', '.join(known) or 'none'} "
                     f"(in {cfg.config_dir() / folder}), or give a path to a .yaml file")


def available(folder: str) -> list[str]:
    """The names of the files in config/<folder> (controllers, scenarios, robots,
    experiments): what the command line offers."""
    return sorted(p.stem for p in (cfg.config_dir() / folder).glob("*.yaml"))


def comparison(experiment: str) -> tuple[list[str], list[str]]:
    """The controllers and scenarios `nbc compare` runs by default: the experiment file's
    (nbc.compare_controllers, nbc.compare_scenarios), else the schema's defaults."""
    values = cfg.for_node(cfg.read_parameter_file(_resolve("experiments", experiment, "--experiment")),
                          RUNNER_NODE, [p.name for p in SCHEMAS["nbc"]])
    runner = validate("nbc", values, node=RUNNER_NODE)
    return list(runner["compare_controllers"]), list(runner["compare_scenarios"])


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
    #: each joint's actuator limit (N m), from the robot
    effort_limits: dict[str, float] = field(default_factory=dict)
    #: what compose generated for the robot (references, gains), for the command line to say
    notes: list[str] = field(default_factory=list)
    #: the joints whose controller gains compose derived from the model (no file gave them):
    #: adapted to a delay by the same rules (app/compare.py)
    derived: list[str] = field(default_factory=list)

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
    notes = _fit_to_robot(params, files[0].stem, experiment_layer, override_layer)
    # every node an experiment can have: scenario files may address all of them
    known = {RUNNER_NODE, PLANT_NODE, CT_NODE, cfg.WILDCARD}

    def node_values(node: str, kind: str) -> dict[str, Any]:
        values = cfg.for_node(params, node, [p.name for p in SCHEMAS[kind]])
        if kind == "plant_sim":
            return factory.validate_plant(values, node)
        return validate(kind, values, node=node)

    runner = node_values(RUNNER_NODE, "nbc")
    plant_values = node_values(PLANT_NODE, "plant_sim")
    joints = list(plant_values["joints"])
    arm = factory.robot(plant_values)
    derived: list[str] = []
    notes += _generate(params, arm, plant_values, controller_file, centralized,
                       lambda node, kind: node_values(node, kind), bool(runner["excitation"]), override_layer,
                       derived, float(runner["tuned_for_delay"]))
    if runner["excitation"] and not centralized:
        _share_excitation(params, joints, override_layer)
    exp = Experiment(name=runner["name"], controller=controller_file.stem, files=files, params=params,
                     joints=joints, runner=runner, plant=plant_values, references={},
                     effort_limits={j.name: j.effort_limit for j in arm.joints}, notes=notes, derived=derived)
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
            _fill_limits(values, params.setdefault(node, {}), arm.joints[joints.index(joint)])
            factory.joint_controller(values, node)
            exp.controllers[joint] = values
    _check_consistency(exp, arm)
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f"parameters given for unknown node(s) {', '.join(unknown)}; "
                         f"this experiment has {', '.join(sorted(known - {cfg.WILDCARD}))}")
    return exp


def _share_excitation(params: cfg.Params, joints: list[str], override_layer: cfg.Params) -> None:
    """An excitation run: joint i takes share i of the n joints' excitation grid
    (core/excitation.py), so no two joints' added torques share a frequency (or, for
    prbs, a seed); --set may still choose otherwise."""
    for i, joint in enumerate(joints):
        node = controller_node(joint)
        given = override_layer.get(node, {})
        section = params.setdefault(node, {})
        for key, value in (("excitation.index", i), ("excitation.joints", len(joints))):
            if key not in given:
                section[key] = value


def _fill_limits(values: dict[str, Any], layer: dict[str, Any], joint: Any) -> None:
    """A controller whose files set neither its joint's limits nor a robot description takes
    them from the experiment's robot, as the plant has them (the URDF's <limit> and the robot
    file's overlay); the values go into the parameters every node of the run gets
    (docs/robustness.md, "Where the limits come from"). A limit the robot does not have
    either stays unset: the controller then refuses to start, naming it."""
    if values["urdf_file"]:
        return
    filled: dict[str, Any] = {}
    lower, upper = joint.position_lower, joint.position_upper
    if not values["position_limits"] and not values["guard.position_unbounded"]:
        if math.isfinite(lower) and math.isfinite(upper):
            filled["position_limits"] = [float(lower), float(upper)]
        elif lower == -math.inf and upper == math.inf:  # a continuous joint
            filled["guard.position_unbounded"] = True
    if values["velocity_limit"] <= 0.0 and math.isfinite(joint.velocity_limit):
        filled["velocity_limit"] = float(joint.velocity_limit)
    values.update(filled)
    layer.update(filled)


def _check_consistency(exp: Experiment, arm: Any) -> None:
    T = exp.sample_time
    nodes: list[tuple[str, Mapping[str, Any]]] = [(reference_node(j), exp.references[j]) for j in exp.joints]
    nodes += [(controller_node(j), exp.controllers[j]) for j in exp.controllers]
    if exp.computed_torque is not None:
        nodes.append((CT_NODE, exp.computed_torque))
    for node, values in nodes:
        if not math.isclose(values["sample_time"], T, rel_tol=0, abs_tol=1e-12):
            raise ValueError(f"{node}: sample_time {values['sample_time']} differs from plant_sim's {T}")
    for joint, link in zip(exp.joints, arm.joints):
        for node, values in ((reference_node(joint), exp.references[joint]),
                             (controller_node(joint), exp.controllers.get(joint))):
            if values is not None and values["joint"] != joint:
                raise ValueError(f"{node}: parameter joint is {values['joint']!r}, expected {joint!r}")
        values = exp.controllers.get(joint)
        if values is not None and values["tau_max"] > link.effort_limit + 1e-12:
            raise ValueError(f"{controller_node(joint)}: tau_max {values['tau_max']} exceeds the "
                             f"actuator limit {link.effort_limit} of {joint}")


def _joint_of(node: str) -> str | None:
    """The joint a per-joint node is for (<joint>_reference, <joint>_controller), else None."""
    for suffix in ("_reference", "_controller"):
        if node.endswith(suffix) and node != CT_NODE:
            return node[: -len(suffix)]
    return None


def _fit_to_robot(params: cfg.Params, robot_name: str, experiment_layer: cfg.Params,
                  override_layer: cfg.Params) -> list[str]:
    """An experiment written for other joints (the paper's, for the ITL arm) run on this robot:
    its per-joint sections for joints the robot lacks and its initial state go (a per-joint
    section given by --set stays, and is then an error); compose generates the rest."""
    robot = factory.robot(cfg.for_node(params, PLANT_NODE))
    joints = set(robot.joint_names)
    written_for = {_joint_of(n) for n in experiment_layer if n.endswith("_reference")}
    experiment_robot = cfg.for_node(experiment_layer, RUNNER_NODE).get("robot")
    if experiment_robot == robot_name or (written_for and written_for == joints):
        return []  # written for this arm: every section must match (a typo is an error)
    dropped = sorted(n for n in params if _joint_of(n) is not None and _joint_of(n) not in joints
                     and n not in override_layer)
    for node in dropped:
        del params[node]
    plant = params.setdefault(PLANT_NODE, {})
    home = {"initial_positions": [float(x) for x in robot.home_positions], "initial_velocities": [0.0] * robot.n}
    for key, value in home.items():  # explicit: a node reading the experiment file gets them too
        if key not in override_layer.get(PLANT_NODE, {}):
            plant[key] = value
    params.setdefault(RUNNER_NODE, {}).setdefault("robot", robot_name)
    if params[RUNNER_NODE]["robot"] != robot_name and "robot" not in override_layer.get(RUNNER_NODE, {}):
        params[RUNNER_NODE]["robot"] = robot_name
    written = f"written for joints {', '.join(sorted(written_for))}" if written_for else "not written for one arm"
    return [f"the experiment is {written}: {robot_name} ({', '.join(robot.joint_names)}) starts from "
            "its home posture" + (f"; sections for other joints left out: {', '.join(dropped)}" if dropped else "")]


def _generate(params: cfg.Params, robot: Any, plant: Mapping[str, Any], controller_file: Path,
              centralized: bool, node_values: Any, excitation: bool = False,
              override_layer: cfg.Params | None = None, derived: list[str] | None = None,
              tuned_for_delay: float = 0.0) -> list[str]:
    """Per-joint sections the files do not give, derived for this robot (docs/robots.md):
    paper-like references scaled to each joint, then gains from the model along them
    (params/tuning.py: what `nbc tune` writes, without its check in simulation), and the
    computed-torque section sized to the joints. Written into `params`, so parameters.yaml
    and every node of `nbc run` see the same values."""
    from neural_block_control.params import robot_experiment, tuning

    notes: list[str] = []
    T, duration = float(plant["sample_time"]), float(plant["duration"]) or 20.0
    joints = list(robot.joint_names)
    given = override_layer or {}
    # a reference no file gives (what --set gives of it goes on top of the generated one)
    missing = [j for j in joints if set(params.get(reference_node(j), {})) <= set(given.get(reference_node(j), {}))]
    if missing:
        generated = robot_experiment.paper_like(robot, T, duration, coulomb_velocity=float(plant["coulomb_velocity"]))
        for joint in missing:
            params[reference_node(joint)] = {**generated[joint], **params.get(reference_node(joint), {})}
        notes.append(f"paper-like references generated for {', '.join(missing)} (scaled to each joint's "
                     "range, speed and torque limits)")
    if excitation:
        papers = {j: node_values(reference_node(j), "reference_generator") for j in joints}
        if any(p["type"] != "paper" for p in papers.values()):
            raise ValueError("nbc.excitation: every joint's reference must be of type paper (the chirp goes on top)")
        for joint, values in robot_experiment.excitation(robot, papers, duration).items():
            # the chirp's amplitude, band and length as designed, unless --set gives them (a
            # smaller chirp first on a real arm: docs/robots.md, "Recording safely")
            chosen = given.get(reference_node(joint), {})
            params[reference_node(joint)].update({k: values[k] for k in
                                                  ("type", "amplitude", "omega0", "omega1", "duration")
                                                  if k == "type" or k not in chosen})
        notes.append("excitation: a chirp on top of every joint's reference (for nbc tune --from-bag)")
    if centralized:
        ct = params.setdefault(CT_NODE, {})
        if list(ct.get("joints", [])) != joints:
            n = len(joints)
            first = lambda key, default: (list(ct.get(key) or [default]) + [default])[0]  # noqa: E731
            ct.update({"joints": joints, "kp": [float(first("kp", 6400.0))] * n,
                       "kd": [float(first("kd", 160.0))] * n,
                       "tau_max": [j.effort_limit for j in robot.joints]})
            notes.append(f"computed_torque_controller sized to {n} joints (kp, kd of its first joint; "
                         "tau_max the effort limits)")
        return notes
    # a controller no file gives (what --set gives of it, an expected_delay, a gain, goes on
    # top of the derived gains, as for the references)
    lacking = [j for j in joints
               if set(params.get(controller_node(j), {})) <= set(given.get(controller_node(j), {}))]
    if not lacking:
        return notes
    if derived is not None:
        derived.extend(lacking)
    sections = {node: values for node, values in cfg.read_parameter_file(controller_file).items()
                if node.endswith("_controller")}
    kinds = {str(values.get("controller_type", "neural")) for values in sections.values()}
    kind = "pid" if kinds == {"pid"} else "neural"
    # the delay the gains are derived for: the one --set gives the joint's controller (nbc run
    # --expected-delay), else the controller file's (nbc.tuned_for_delay: neural_delay.yaml's
    # and pid_delay.yaml's one sample; or its sections' expected_delay)
    file_delay = max([tuned_for_delay, *(float(v.get("expected_delay", 0.0)) for v in sections.values())])
    delays = {j: float(cfg.for_node(given, controller_node(j)).get("expected_delay", file_delay)) for j in lacking}
    refs = [factory.reference(node_values(reference_node(j), "reference_generator")) for j in joints]
    estimates, masses = tuning.from_model(robot, refs, T, duration)
    if kind == "pid":
        import numpy as np

        wn = tuning.largest_wn(masses, np.array([e.inertia for e in estimates]), T, delay=file_delay)
    for i, (joint, est) in enumerate(zip(joints, estimates)):
        if joint not in lacking:
            continue
        gains = tuning.neural(est, delays[joint])[0] if kind == "neural" else tuning.pid(est, float(wn[i]))
        params[controller_node(joint)] = {**cfg.flatten(gains), **params.get(controller_node(joint), {})}
    delayed = sorted({d for d in delays.values() if d > 0.0}) if kind == "neural" else []
    for_delay = (f", for the delay-aware law at expected_delay {', '.join(f'{1e3 * d:.3g}' for d in delayed)} ms"
                 if delayed else f", for a delay of {1e3 * file_delay:.3g} ms" if kind == "pid" and file_delay > 0.0
                 else "")
    notes.append(f"{kind} gains derived from the model for {', '.join(lacking)}{for_delay} (the rules of nbc "
                 f"tune; `nbc tune --plant ... --out DIR` writes and checks them)")
    return notes

