"""Parameter files, validation errors that name the key, and the nbc command line."""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from neural_block_control.params import files as cfg
from neural_block_control.params.experiment import compose
from neural_block_control.params.schema import validate

from ros_helpers import nbc

ROOT = Path(__file__).resolve().parents[1]


def test_parameter_files_are_in_ros_form_and_flatten_like_rcl(tmp_path):
    for path in (ROOT / "config").rglob("*.yaml"):
        for node, values in cfg.read_parameter_file(path).items():
            assert all(isinstance(k, str) for k in values), path
    layer = cfg.read_parameter_file(ROOT / "config/controllers/neural.yaml")
    assert layer["shoulder_controller"]["ekf1.q"] == pytest.approx(0.01)
    merged = cfg.merge(layer, cfg.parse_overrides(["shoulder_controller.k1=0.25"]))
    assert merged["shoulder_controller"]["k1"] == 0.25
    assert cfg.for_node({"/**": {"sample_time": 0.001, "other": 1}, "x": {"k1": 0.1}}, "x",
                        ["sample_time", "k1"]) == {"sample_time": 0.001, "k1": 0.1}
    bad = tmp_path / "bad.yaml"
    bad.write_text("node:\n  parameters: {a: 1}\n")
    with pytest.raises(ValueError, match="no 'ros__parameters'"):
        cfg.read_parameter_file(bad)


def test_a_file_read_again_is_what_it_holds_now_and_the_callers_own_what_they_get(tmp_path):
    """Files are parsed once for their text: an edit is read, and a value a caller changes is
    not what the next reader of the file gets."""
    path = tmp_path / "p.yaml"
    path.write_text("n:\n  ros__parameters: {limits: [1.0, 2.0], k1: 0.5}\n")
    first = cfg.read_parameter_file(path)
    first["n"]["limits"].append(3.0)
    first["n"]["k1"] = 9.0
    assert cfg.read_parameter_file(path) == {"n": {"limits": [1.0, 2.0], "k1": 0.5}}
    path.write_text("n:\n  ros__parameters: {limits: [1.0, 2.0], k1: 0.7}\n")
    assert cfg.read_parameter_file(path)["n"]["k1"] == 0.7


def test_dumped_parameters_read_back_the_same(tmp_path):
    exp = compose("paper", "neural")
    path = tmp_path / "parameters.yaml"
    path.write_text(cfg.dump(exp.params))
    assert cfg.read_parameter_file(path) == exp.params


@pytest.mark.parametrize("key,value,message", [
    ("k1", 1.0, "parameter k1: 1.0 is not allowed; it must be > -1 and < 1"),
    ("beta", -2.0, "parameter beta: -2.0 is not allowed; it must be > 0"),
    ("activation", "relu", "one of logistic, tanh"),
    ("ekf1.q", "small", "must be a number"),
    ("block1_terms", "S(chi1)", "a list of strings"),
    ("velocity_source", "encoder", "one of measured, difference"),
])
def test_validation_names_the_node_key_value_and_what_is_allowed(key, value, message):
    with pytest.raises(ValueError) as error:
        validate("joint_controller", {key: value}, node="shoulder_controller")
    assert str(error.value).startswith("shoulder_controller: ")
    assert message in str(error.value)


def test_k1_of_exactly_one_is_rejected_in_composition_and_by_the_law():
    with pytest.raises(ValueError, match="shoulder_controller: parameter k1: 1.0"):
        compose("paper", "neural", overrides=["shoulder_controller.k1=1.0"])
    from neural_block_control.core.block_control import BlockGains
    with pytest.raises(ValueError, match=r"\|k1\| < 1"):
        BlockGains(k1=-1.0, k2=0.0, tau_max=1.0)


def test_a_window_too_short_for_its_publish_period_is_rejected_in_composition():
    """The same check as the reference_generator node's, so `nbc run` refuses it before
    any process starts."""
    with pytest.raises(ValueError, match=r"shoulder_reference: preview_points = 12 with publish_period = 10"):
        compose("paper", "neural", overrides=["shoulder_reference.preview_points=12"])


@pytest.mark.parametrize("overrides,message", [
    (["shoulder_controller.tau_max=200.0"], "exceeds the actuator limit 150.0"),
    (["elbow_reference.sample_time=0.001"], "sample_time 0.001 differs from plant_sim's 0.0025"),
    (["shoulder_controller.gain=3"], "unknown parameter 'gain'"),
    (["wrist_controller.k1=0.1"], "unknown node(s) wrist_controller"),
    (["plant_sim.shoulder.mass=-1"], "shoulder.mass"),
    (["shoulder_controller.block1_terms=[S(chi2)]"], "block 1 may only use chi1"),
    (["shoulder_controller.w1_initial=[0.1, 0.2]"], "w1_initial"),
    (["shoulder_reference.type=square"], "square"),
])
def test_composition_errors_are_clear(overrides, message):
    with pytest.raises(ValueError) as error:
        compose("paper", "neural", overrides=overrides)
    assert message in str(error.value)


@pytest.mark.slow
def test_cli_rejects_a_bad_option_before_anything_runs(tmp_path):
    out = tmp_path / "never"
    result = nbc("simulate", "--experiment", "paper", "--controller", "neural", "--out", str(out),
                 "--set", "elbow_controller.k2=-3")
    assert result.returncode == 2
    assert "elbow_controller: parameter k2: -3 is not allowed" in result.stderr
    assert not out.exists()
    result = nbc("simulate", "--experiment", "nonesuch", "--out", str(out))
    assert result.returncode == 2 and "--experiment 'nonesuch': no such file; known: paper" in result.stderr
    result = nbc("simulate", "--set", "k1", "--out", str(out))
    assert result.returncode == 2 and "expected node.parameter=value" in result.stderr


@pytest.mark.slow
def test_nbc_simulate_runs_the_paper_experiment_to_its_targets(tmp_path):
    """The whole 20 s experiment, in process: the figures of metrics.json and the experiment's targets."""
    result = nbc("simulate", "--experiment", "paper", "--controller", "neural", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["mode"] == "in_process" and metrics["steps"] == 8000
    assert metrics["sample_time_s"] == 0.0025 and metrics["sim_time_s"] == pytest.approx(20.0)
    assert metrics["metrics_from_s"] == 0.5
    sh, el = metrics["joints"]["shoulder"], metrics["joints"]["elbow"]
    assert sh["rms_tracking_error_rad"] <= 2e-3 and el["rms_tracking_error_rad"] <= 5e-3
    assert sh["peak_abs_effort_nm"] <= 150.0 and el["peak_abs_effort_nm"] <= 15.0
    assert sh["saturated_fraction"] <= 0.01 and el["saturated_fraction"] <= 0.01
    # identification errors bounded (Fig. 5): well below the tracking band
    assert sh["max_abs_identification_error_rad"] < 1e-3 and el["max_abs_identification_error_rad"] < 5e-3
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time" and "elbow_identification_error" in header and "shoulder_x1" in header
    assert len((tmp_path / "trajectory.csv").read_text().splitlines()) == 8001
    assert "shoulder" in result.stdout and "RMS track" in result.stdout
    for figure in ("fig3_shoulder_position", "fig4_elbow_position", "fig5_identification_error",
                   "fig6_tracking_error", "fig7_torque"):
        assert (tmp_path / f"{figure}.png").stat().st_size > 10_000
    assert "Fig. 7: torques and their limits" in (tmp_path / "report.html").read_text()
    used = cfg.read_parameter_file(tmp_path / "parameters.yaml")
    assert used["shoulder_controller"]["k1"] == compose("paper", "neural").controllers["shoulder"]["k1"]


def test_exponent_floats_read_as_numbers_as_rcl_reads_them(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("n:\n  ros__parameters:\n    a: 1e-6\n    b: 9.0e5\n    c: 3\n    d: [1e-3, 2.5]\n")
    assert cfg.read_parameter_file(path)["n"] == {"a": 1e-6, "b": 9.0e5, "c": 3, "d": [1e-3, 2.5]}
    assert cfg.parse_overrides(["n.q=1e-8"])["n"]["q"] == 1e-8


@pytest.mark.slow
def test_nbc_compare_writes_both_tables_without_retuning(tmp_path):
    result = nbc("compare", "--experiment", "paper", "--duration", "1.0", "--scenario", "nominal",
                 "--scenario", "friction_x2", "--controllers", "neural", "pid", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    document = json.loads((tmp_path / "compare.json").read_text())
    assert document["scenarios"] == ["nominal", "friction_x2"]
    nominal, friction = (document["results"][s]["neural"] for s in ("nominal", "friction_x2"))
    assert nominal["steps"] == 400 and friction["steps"] == 400
    # same gains, different plant: the figures differ, the recorded gains do not
    assert nominal["joints"]["elbow"] != friction["joints"]["elbow"]
    text = (tmp_path / "compare.md").read_text()
    assert "## shoulder" in text and "## elbow" in text and "neural / PID" in text


@pytest.mark.slow
def test_the_centralized_baseline_gets_the_same_figures(tmp_path):
    """computed torque reports no per-joint signals: its figures come from the run's log."""
    from neural_block_control.app.simulate import run_in_process, write_figures

    exp = compose("paper", "computed_torque", overrides=["plant_sim.duration=1.0"])
    log, metrics = run_in_process(exp)
    figures = write_figures(exp, log, metrics, tmp_path)
    assert "fig7_torque" in figures and "fig6_tracking_error" in figures
    assert (tmp_path / "fig7_torque.png").stat().st_size > 10_000


@pytest.mark.parametrize("effort", [0.0, -0.1, 1.5, math.nan])
def test_the_conformance_kits_direction_effort_is_a_fraction_of_the_limit(effort):
    """`nbc conform --direction-effort`: its directions rule's torque, a fraction of each
    joint's limit in (0, 1], refused before the probe joins the graph."""
    from neural_block_control.app.conform import Options, check

    with pytest.raises(ValueError, match="--direction-effort .*: must be > 0 and <= 1"):
        check(Options(direction_effort=effort))


def test_the_directions_rule_reads_a_lost_state_between_its_neighbours():
    """A best-effort state the probe did not receive is interpolated between the nearest
    received on each side (within 3 samples); further, or on one side only, it is unknown."""
    from neural_block_control.app.conform import _position_at

    q = {10: 1.0, 13: 1.6, 14: 1.8}
    assert _position_at(q, 13) == 1.6
    assert _position_at(q, 11) == pytest.approx(1.2) and _position_at(q, 12) == pytest.approx(1.4)
    assert math.isnan(_position_at(q, 15)) and math.isnan(_position_at({10: 1.0, 15: 2.0}, 12, reach=1))


#: (simulated, --max-effort, the refusal's text: None where the kit may probe); limits 15, 6 N m
REAL_ARM = [
    (True, [], None),                             # a simulation: any limits
    (False, [], "drives a real arm (it does not say simulated_drive: true)"),
    (False, [15.0], None),                        # one value for every joint, at the limits
    (False, [20.0, 6.0], None),                   # one per joint
    (False, [10.0], "shoulder 15 > 10"),          # the shoulder's limit is above it
    (False, [15.0, 5.0], "elbow 6 > 5"),
    (False, [1.0, 1.0, 1.0], "--max-effort has 3 values for 2 joints"),
]


@pytest.mark.parametrize("simulated, max_effort, refusal", REAL_ARM)
def test_the_kit_probes_a_real_arm_only_within_the_operators_max_effort(simulated, max_effort, refusal):
    """`nbc conform` on a bridge that does not say it drives a simulation: its clamp and chatter
    rules drive each joint at the bridge's effort limit, so the operator says the most a joint
    may apply (--max-effort) and the kit refuses limits above it, naming the joint."""
    from neural_block_control.app.conform import real_arm_refusal

    text = real_arm_refusal("udp_bridge", ["shoulder", "elbow"], [15.0, 6.0], simulated, max_effort)
    if refusal is None:
        assert text is None
    else:
        assert text is not None and refusal in text, text
    if refusal and not max_effort:   # what the kit would apply, per joint
        assert "(shoulder 15, elbow 6 N m;" in text, text


@pytest.mark.parametrize("text", ["0", "-1", "nan", "3,x", ","])
def test_max_effort_is_torques_above_zero(text):
    """--max-effort's values are finite torques > 0 (N m), refused by the parser, naming them."""
    from neural_block_control.app.conform import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    with pytest.raises(SystemExit):
        parser.parse_args(["--max-effort", text])
    assert parser.parse_args(["--max-effort", "5,2"]).max_effort == [5.0, 2.0]
    from neural_block_control.app.conform import Options, check

    with pytest.raises(ValueError, match="--max-effort .*: each must be a finite torque > 0"):
        check(Options(max_effort=[5.0, 0.0]))   # from pytest: refused before the probe joins the graph


def test_the_directions_measure_cancels_a_drift_and_a_constant_acceleration():
    """The doublets' bump (the first's less the second's, nbc conform's directions and scale
    rules): positions that only drift or accelerate uniformly (gravity, a hold) bump 0."""
    from neural_block_control.app.conform import DIRECTION_SAMPLES, doublet_bump

    assert doublet_bump(lambda k: 0.3 + 0.01 * k + 2e-4 * k * k, 7) == pytest.approx(0.0, abs=1e-12)
    first_only = doublet_bump(lambda k: 1.0 if 7 + DIRECTION_SAMPLES < k < 7 + 3 * DIRECTION_SAMPLES else 0.0, 7)
    assert first_only == pytest.approx(1.0)   # a bump out and back in the first doublet only


#: (ratios of (shoulder, elbow): bump as read over the model's; passes; in the line)
SCALES = [
    ((1.0, 1.02), True, "shoulder 1.00, elbow 1.02 x the predicted bump; within 1/1.6..1.6"),
    ((0.7, 1.5), True, "within"),                        # a model 40 % off
    ((1.0, 0.51), False, "elbow reads 0.51 x the bump its model predicts (its controller would drive it 2 x"),
    ((2.0, 1.0), False, "shoulder reads 2.00 x"),
    ((1.0, math.nan), False, "elbow reads nan x"),
]


@pytest.mark.parametrize("ratios, ok, said", SCALES)
def test_the_scale_rule_names_a_joint_read_at_the_wrong_scale(ratios, ok, said):
    from neural_block_control.app.conform import scale_verdict

    passed, message = scale_verdict(["shoulder", "elbow"], ratios)
    assert passed is ok and said in message, message
    if ratios[0] == 1.0:
        assert "shoulder reads" not in message, message   # only the joints outside are named


def test_the_scale_rules_model_is_the_bridges_and_predicts_what_a_scaled_reading_halves():
    """The model the scale rule replays the applied torques on: plant_sim's (its parameter
    table) steps as plant_sim does; a bridge with only effort limits has none, and the rule
    is reported, not judged. On that model, the doublets of the directions rule bump a joint
    as the replay predicts, and a reading at half scale gives half the ratio."""
    from neural_block_control.app.conform import (DIRECTION_LAG, DIRECTION_LEVELS, DIRECTION_SAMPLES,
                                                  doublet_bump, model_plant, replayed_bump)
    from neural_block_control.params import factory

    exp = compose("paper", "neural")
    values = exp.plant
    plant, why = model_plant(values, "plant_sim", exp.joints, exp.sample_time)
    assert plant is not None and why == "", why
    none, why = model_plant({"joints": ["shoulder", "elbow"], "shoulder.effort_limit": 150.0,
                             "elbow.effort_limit": 15.0}, "udp_bridge", exp.joints, exp.sample_time)
    assert none is None and "gives no model of the arm" in why
    _, arm = factory.plant(values)
    start, n = 5, len(DIRECTION_LEVELS) * DIRECTION_SAMPLES + DIRECTION_LAG + 1
    torques = [[0.0, 3.0 * DIRECTION_LEVELS[(k - start) // DIRECTION_SAMPLES]] if start <= k < start + n - 3
               else [0.0, 0.0] for k in range(n + start)]
    arm.reset([0.0, 0.0], [0.0, 0.0])
    q = {0: 0.0}
    for k, tau in enumerate(torques):
        arm.step(tau)
        q[k + 1] = float(arm.q[1])
    measured = doublet_bump(lambda k: q[k], start + DIRECTION_LAG)
    predicted = replayed_bump(plant, [0.0, 0.0], [0.0, 0.0], torques, 0, start + DIRECTION_LAG, 1)
    assert abs(measured) > 2e-3 and measured == pytest.approx(predicted, rel=1e-9)
    half = doublet_bump(lambda k: 0.5 * q[k], start + DIRECTION_LAG)
    assert half / predicted == pytest.approx(0.5, rel=1e-9)


#: (bumps read, bumps its model predicts or None, (directions' line starts, scale's line starts or None))
VERDICTS = [
    # the double pendulum on plant_sim: its elbow still swinging from the shoulder's doublets bumps
    # against its torque, as its model does (before, failed as wired the wrong way)
    ((19.5e-3, -28.3e-3), (19.5e-3, -30.5e-3), ("PASS directions: every joint moves", "PASS scale: each joint")),
    ((6.6e-3, -6.2e-3), (6.6e-3, 6.1e-3), ("FAIL directions: moves against its torque: elbow (-6.2 mrad, its model "
                                            "+6.1)", None)),
    ((6.6e-3, -6.2e-3), None, ("FAIL directions: moves against its torque: elbow (-6.2 mrad)", None)),
    ((6.6e-3, 6.2e-3), None, ("PASS directions", "INFO scale: not judged: no model")),
    ((6.6e-3, 1.0e-3), (6.6e-3, 6.1e-3), ("FAIL directions: not judged: elbow (+1 mrad) moved less than 2 mrad",
                                          "FAIL scale: not judged: elbow (+1 mrad)")),
    ((6.6e-3, 3.0e-3), (6.6e-3, 0.1e-3), ("PASS directions", "FAIL scale: not judged: the model predicts elbow "
                                                            "+0.1 mrad only")),
    ((6.6e-3, 3.1e-3), (6.6e-3, 6.1e-3), ("PASS directions", "FAIL scale: elbow reads 0.51 x")),
    # a model that could not replay a joint's doublets (no whole state read): not the bump's sign alone
    ((19.5e-3, -28.3e-3), (19.5e-3, math.nan), ("FAIL directions: not judged: elbow: no whole state",
                                                "FAIL scale: not judged: elbow")),
]


@pytest.mark.parametrize("bumps, predicted, lines", VERDICTS)
def test_the_directions_rule_judges_a_joint_against_its_models_bump(bumps, predicted, lines):
    """nbc conform's directions and scale lines from the bumps read and those the bridge's
    model predicts under the torques it applied."""
    from neural_block_control.app.conform import Result, directions_verdict

    out = [Result(*r) for r in directions_verdict(["shoulder", "elbow"], bumps, predicted, "no model", [30.0, 3.0])]
    assert out[0].line().startswith(lines[0]), out[0].line()
    if lines[1] is None:
        assert len(out) == 1   # the kit stops: scale is not reached
    else:
        assert out[1].line().startswith(lines[1]), out[1].line()


@pytest.mark.parametrize("robot", ["ur5", "panda"])
def test_where_gravity_outweighs_the_kits_hold_a_lighter_posture_is_found_on_the_model(robot):
    """At their home postures gravity needs 10.6 % of the UR5's shoulder and elbow limits and
    25 % of the Panda's joint 4, more than the kit's hold gives (10 %). The kit names a posture
    where the model says gravity needs at most 5 %, every joint a hold's sag (0.33 rad) inside
    its range. The Panda's descent from home alone stalls at 14 % on joint 4's range; from
    the seeded postures about home it reaches 5 %."""
    from neural_block_control.app.conform import HOLD_SHARE, HOLD_STIFFNESS, SUGGESTED_SHARE, lighter_posture
    from sim_plant.model import ArmModel
    from sim_plant.robot import load_robot

    arm = load_robot(cfg.for_node(cfg.read_parameter_file(ROOT / "config" / "robots" / f"{robot}.yaml"), "plant_sim"))
    model = ArmModel(arm.build_model(), gravity=arm.gravity, joints=arm.joint_names)
    limits = np.array([j.effort_limit for j in arm.joints])
    home = list(arm.home_positions)
    assert np.max(np.abs(model.gravity(home)) / limits) > HOLD_SHARE
    lower, upper = [j.position_lower for j in arm.joints], [j.position_upper for j in arm.joints]
    posture, worst = lighter_posture(model, limits, home, lower, upper)
    assert worst <= SUGGESTED_SHARE and worst == pytest.approx(np.max(np.abs(model.gravity(posture)) / limits))
    sag = HOLD_SHARE / HOLD_STIFFNESS
    assert all(a + sag - 1e-9 <= x <= b - sag + 1e-9 for x, a, b in zip(posture, lower, upper))
    assert lighter_posture(model, limits, home, lower, upper) == (posture, worst)   # seeded
    if robot == "ur5":   # the shoulder and the elbow move; the rest by less than 0.05 rad
        moved = [i for i, (x, h) in enumerate(zip(posture, home)) if abs(x - h) >= 0.05]
        assert moved == [1, 2] and np.linalg.norm(np.subtract(posture, home)) < 1.0, posture


def test_the_doublets_torque_is_chosen_on_the_model_for_a_bump_of_10_mrad():
    """nbc conform's direction doublets: each joint's torque is --direction-effort of its limit
    (20 %), or less where the bridge's model says that moves the joint further than 10 mrad
    (a light wrist: 20 % moved the UR5's last joint 0.26 rad in the model). The paper's arm
    keeps its 30 and 3 N m; without a model, the fraction of each limit."""
    from neural_block_control.app.conform import (DIRECTION_TARGET_BUMP, direction_efforts, model_plant,
                                                  simulated_bump)

    paper = compose("paper", "neural")
    plant, _ = model_plant(paper.plant, "plant_sim", paper.joints, paper.sample_time)
    assert direction_efforts(plant, [0.0, 0.0], [150.0, 15.0], 0.2) == [30.0, 3.0]
    assert direction_efforts(None, [0.0, 0.0], [150.0, 15.0], 0.2) == [30.0, 3.0]
    ur5 = compose("paper", "neural", plant="ur5")
    plant, _ = model_plant(ur5.plant, "plant_sim", ur5.joints, ur5.sample_time)
    upright = [0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0]
    limits = [j.effort_limit for j in plant.robot.joints]
    efforts = direction_efforts(plant, upright, limits, 0.2)
    assert all(0.0 < a <= 0.2 * lim for a, lim in zip(efforts, limits))
    assert abs(simulated_bump(plant, upright, limits, 5, 0.2 * limits[5])) > 10 * DIRECTION_TARGET_BUMP
    assert efforts[5] < 0.3 * 0.2 * limits[5]   # the last wrist joint: less than a third of 20 %
    for i, a in enumerate(efforts):   # between the target and twice it, where 20 % moved it further
        bump = abs(simulated_bump(plant, upright, limits, i, a))
        assert DIRECTION_TARGET_BUMP <= bump <= 2 * DIRECTION_TARGET_BUMP or a == 0.2 * limits[i], (i, a, bump)
