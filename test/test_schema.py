"""The one schema does the validating (params/schema.py): ranges with open bounds, non-zero
weights, the per-joint robot table, and the cross-field rules, each with an error that names
the node, the key and what is allowed; whatever it accepts, the core accepts (the core keeps
only its invariants). Unit layer: no ROS."""
from __future__ import annotations

import math

import pytest

from neural_block_control.params import factory
from neural_block_control.params import files as cfg
from neural_block_control.params.experiment import compose, controller_node, reference_node
from neural_block_control.params.schema import JOINT_CONTROLLER, REFERENCE_GENERATOR, RULES, validate


@pytest.fixture(scope="module")
def paper():
    return compose("paper", "neural")


@pytest.mark.parametrize("kind, key, value, says", [
    ("joint_controller", "w1_prime", 0.0, "other than 0"),
    ("joint_controller", "w2_prime", 0, "other than 0"),
    ("joint_controller", "k1", 1.0, "< 1"),
    ("joint_controller", "ekf2.eta", 0.0, "> 0"),
    ("reference_generator", "d", 0.0, "< 0"),
    ("reference_generator", "duration", 0.0, "> 0"),
    ("plant_sim", "coulomb_velocity", 0.0, "> 0"),
])
def test_a_bound_the_core_needs_is_the_schemas(kind, key, value, says):
    with pytest.raises(ValueError, match=rf"{kind}: parameter {key}: {value!r} is not allowed; it must be .*{says}"):
        validate(kind, {key: value}, node=kind)


def _inside(param) -> list[float]:
    """Values at or just inside each finite bound of a numeric parameter."""
    out = []
    for bound, direction, open_ in ((param.low, 1, param.open_low), (param.high, -1, param.open_high)):
        if math.isfinite(bound):
            out.append(bound + direction * (1e-6 * max(1.0, abs(bound)) if open_ else 0.0))
    return [v for v in out if not (param.nonzero and v == 0.0)]


@pytest.mark.parametrize("param", [p for p in JOINT_CONTROLLER if p.type in (float, int)
                                   and not p.name.startswith(("qos.", "pid.", "recovery", "guard", "divergence"))],
                         ids=lambda p: p.name)
def test_what_the_schema_accepts_the_controller_accepts(paper, param):
    base = dict(paper.controllers["elbow"])
    for value in _inside(param):
        values = {**base, param.name: param.type(value)}
        checked = validate("joint_controller", values, node="elbow_controller")
        factory.joint_controller(checked, "elbow_controller")  # must not raise


@pytest.mark.parametrize("param", [p for p in REFERENCE_GENERATOR if p.type is float], ids=lambda p: p.name)
def test_what_the_schema_accepts_the_reference_accepts(paper, param):
    base = dict(paper.references["elbow"])
    for kind in ("paper", "smooth_step", "chirp", "sinusoid"):
        for value in _inside(param):
            values = {**base, "type": kind, param.name: value}
            factory.reference(validate("reference_generator", values, node="elbow_reference"))


def test_the_robot_table_is_checked_per_joint_by_the_schema(paper):
    values = dict(paper.plant)
    for key, bad, says in (("elbow.mass", -1.0, "> 0"), ("shoulder.encoder_counts", 0, ">= 1"),
                           ("elbow.effort_limit", math.inf, "a finite number")):
        with pytest.raises(ValueError, match=rf"plant_sim: parameter {key}: .* it must be .*{says}"):
            factory.validate_plant({**values, key: bad}, "plant_sim")
    with pytest.raises(ValueError, match=r"plant_sim: parameter elbow.com = 0.5: must be <= elbow.length"):
        factory.validate_plant({**values, "elbow.com": 0.5}, "plant_sim")


@pytest.mark.parametrize("kind, node, change, says", [
    ("reference_generator", "elbow_reference", {"publish_period": 10, "preview_points": 12},
     "preview_points must be at least publish_period \\+ 3 = 13"),
    ("plant_sim", "plant_sim", {"fault.drop_state_every": 40, "mode": "lockstep"}, "dropped in realtime only"),
    ("plant_sim", "plant_sim", {"watchdog_periods": 41}, "at most 0.1 s \\(40 periods\\)"),
    ("plant_sim", "plant_sim", {"safety.damping": [1.0, 2.0, 3.0]}, "one value for every joint, or 2"),
    ("joint_controller", "elbow_controller", {"controller_type": "pid", "expected_delay": 0.002},
     "expected_delay = 0.002 is for the neural law"),
    ("joint_controller", "elbow_controller",
     {"controller_type": "pid", "pid.derivative": "velocity", "velocity_source": "difference"},
     "pid.derivative = velocity needs velocity_source measured, not 'difference'"),
])
def test_cross_field_rules(paper, kind, node, change, says):
    base = {"plant_sim": paper.plant, "reference_generator": paper.references["elbow"],
            "joint_controller": paper.controllers["elbow"]}[kind]
    validator = factory.validate_plant if kind == "plant_sim" else (lambda v, n: validate(kind, v, node=n))
    validator(dict(base), node)  # the experiment as shipped passes
    with pytest.raises(ValueError, match=rf"^{node}: .*{says}"):
        validator({**base, **change}, node)


def test_every_rule_belongs_to_a_schema():
    from neural_block_control.params.schema import SCHEMAS

    assert set(RULES) <= set(SCHEMAS) and all(RULES.values())


def test_one_override_reader_for_every_command():
    """`--set` of nbc simulate/run (node.param=value) and of a one-node command such as
    nbc identify (param=value) read values as a parameter file does: 1e-6 is a number."""
    assert cfg.parse_overrides(["elbow_controller.ekf1.r=1e-6"]) == {"elbow_controller": {"ekf1.r": 1e-6}}
    one = cfg.parse_overrides(["ekf1.r=1e-6", "elbow_controller.k1=0.5"], node="elbow_controller")
    assert one == {"elbow_controller": {"ekf1.r": 1e-6, "k1": 0.5}}
    from neural_block_control.bag.identify import controller_parameters

    assert controller_parameters("elbow", overrides=["ekf1.r=1e-6"])["ekf1.r"] == 1e-6
    with pytest.raises(ValueError, match="expected parameter=value"):
        cfg.parse_overrides(["ekf1.r"], node="elbow_controller")


def test_the_command_line_offers_what_config_holds():
    from neural_block_control.app.cli import build_parser
    from neural_block_control.params.experiment import available, comparison

    text = build_parser().format_help()
    assert "simulate" in text
    controllers, scenarios = comparison("paper")
    assert set(controllers) <= set(available("controllers")) and set(scenarios) <= set(available("scenarios"))
    run = build_parser()._subparsers._group_actions[0].choices["run"].format_help()  # noqa: SLF001
    assert "{lockstep,realtime}" in run and "{sim,udp,ros2_control}" in run
    assert controller_node("elbow") == "elbow_controller" and reference_node("elbow") == "elbow_reference"
