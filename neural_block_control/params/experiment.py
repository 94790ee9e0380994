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
