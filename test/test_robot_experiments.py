"""Any arm end to end without ROS: an N-joint experiment in process, the feasibility warning,
`nbc tune` on the ITL arm and on a second 2-DOF arm, and tuning from a bag against tuning from
the model (docs/robots.md)."""
from __future__ import annotations

import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from neural_block_control.app import feasibility
from neural_block_control.app.cli import main as nbc_main
from neural_block_control.app.launch_file import generate, load
from neural_block_control.app.simulate import run_in_process
from neural_block_control.app.tune import TuneOptions, from_bag, from_model, tune
from neural_block_control.bag import synthetic
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose

ROOT = Path(__file__).resolve().parents[1]
UR5_3 = """plant_sim:
  ros__parameters:
    robot_name: ur5_3
    urdf_path: package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf
    locked_joints: [wrist_1_joint, wrist_2_joint, wrist_3_joint]
    locked_positions: [-1.5707963267948966, -1.5707963267948966, 0.0]
    home_positions: [0.0, -1.5707963267948966, 1.5707963267948966]
    shoulder_pan_joint: {coulomb_friction: 4.5, viscous_friction: 0.95}
    shoulder_lift_joint: {coulomb_friction: 4.5, viscous_friction: 0.95}
    elbow_joint: {coulomb_friction: 4.5, viscous_friction: 0.95}
"""


@pytest.fixture(scope="module")
def three_joints(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("robots") / "ur5_3.yaml"
    path.write_text(UR5_3)
    return path


def test_a_reference_that_leaves_its_joints_range_is_named_with_the_time_and_the_stop() -> None:
    """The paper's elbow reference peaks at 37 pi / 36 rad: against a range cut to 3 rad it
    leaves the range at 1.235 s, where the simulated arm strikes its end stop (test_end_stops)."""
    exp = compose("paper", "neural", plant="itl_2dof_urdf",
                  overrides=["plant_sim.elbow.position_upper=3.0", "plant_sim.duration=3"])
    needs = {n.joint: n for n in feasibility.needs(exp)}
    elbow = needs["elbow"]
    assert needs["shoulder"].feasible and elbow.within_torque and not elbow.within_range and not elbow.feasible
    assert elbow.first_out_time == pytest.approx(1.235, abs=1e-9) and elbow.farthest_out == pytest.approx(3.226, abs=5e-4)
    found = feasibility.warnings(exp)
    assert len(found) == 1 and "leaves the joint's range [-6.283, 3] rad at t = 1.235 s" in found[0], found
    assert "needs" not in found[0]   # the torque is within the limit
    assert feasibility.warnings(compose("paper", "neural", plant="itl_2dof_urdf",
                                        overrides=["plant_sim.duration=3"])) == []


SAFETY_CONTROLLER = ["plant_sim.safety.soft_lower_limit=[-1.5,-2.0]", "plant_sim.safety.soft_upper_limit=[1.5,2.9]",
                     "plant_sim.safety.k_position=[20.0]", "plant_sim.safety.k_velocity=[60.0,15.0]",
                     "plant_sim.duration=3"]


def test_a_reference_the_safety_controller_would_bound_is_named() -> None:
    """The elbow's reference runs on to 3.226 rad against a soft limit at 2.9 rad: the safety
    controller (loop/safety.py) would brake it before, so the check names the joint, the time,
    the torque needed and the one allowed; the shoulder stays clear of its soft limits."""
    exp = compose("paper", "neural", plant="itl_2dof_urdf", overrides=SAFETY_CONTROLLER)
    needs = {n.joint: n for n in feasibility.needs(exp)}
    elbow = needs["elbow"]
    assert needs["shoulder"].feasible and elbow.within_torque and elbow.within_range
    assert not elbow.within_safety_controller and not elbow.feasible
    assert 1.0 < elbow.first_bounded_time < 1.235   # braked before the reference passes 2.9 rad ...
    assert elbow.bounded_to < elbow.bounded_torque   # ... by a bound below what it needs
    assert 0.2 < elbow.bounded_fraction < 0.5
    found = feasibility.warnings(exp)
    assert len(found) == 1 and found[0].startswith("joint elbow: the reference needs") \
        and "where the safety layer's safety controller allows" in found[0], found
    off = compose("paper", "neural", plant="itl_2dof_urdf", overrides=[*SAFETY_CONTROLLER, "plant_sim.safety.k_velocity=[0.0]"])
    assert feasibility.warnings(off) == []


def test_a_controller_that_stops_short_of_the_effort_limit_is_named() -> None:
    """The safety layer stops a joint wired the wrong way when its torque brakes it at the
    effort limit; a controller whose tau_max is below it (10 of the elbow's 15 N m) never gets
    there, so the run says so, naming the joint. Equal (every shipped arm), it says nothing."""
    assert feasibility.below_limit(compose("paper", "neural")) == []
    found = feasibility.warnings(compose("paper", "pid", overrides=["elbow_controller.tau_max=10.0"]))
    assert found == ["joint elbow: tau_max 10 N m is below its effort limit 15 N m: the safety layer stops a joint "
                     "wired the wrong way when its torque brakes it at the effort limit, which this controller "
                     "never commands; give the bridge the same limit (docs/hardware_bridge.md, \"Before the first "
                     "arming\")"]
    assert feasibility.below_limit(compose("paper", "neural", overrides=["elbow_controller.tau_max=14.8"])) == []


@pytest.mark.slow   # a whole experiment in process (4 s of 3 joints)
def test_a_three_joint_arm_runs_the_paper_like_experiment_in_process(three_joints: Path) -> None:
    """UR5 with its wrists locked: 3 controllers, 3 generated references about the home
    posture, gains derived from the model; it tracks every joint without saturating."""
    exp = compose("paper", "neural", plant=str(three_joints), overrides=["plant_sim.duration=4.0"])
    assert exp.joints == ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint"]
    assert exp.plant["initial_positions"] == pytest.approx([0.0, -math.pi / 2, math.pi / 2])
    for joint in exp.joints:
        ref = exp.references[joint]
        assert ref["type"] == "paper" and ref["offset"] == exp.plant["initial_positions"][exp.joints.index(joint)]
        assert exp.controllers[joint]["w1_prime"] == exp.sample_time
    assert any("generated" in note for note in exp.notes)
    log, metrics = run_in_process(exp)
    assert log.position.shape == (1600, 3)
    for joint, m in metrics["joints"].items():
        assert m["rms_tracking_error_rad"] < 2e-3, joint
        assert m["saturated_fraction"] == 0.0
        assert m["max_abs_tracking_error_rad"] < 0.02
    moved = np.ptp(log.reference, axis=0)
    assert np.all(moved > 0.2)  # every joint really moves


@pytest.mark.parametrize("controller, key, value", [("neural", "k1", 0.3), ("neural", "ekf1.r", 2e-6),
                                                     ("pid", "pid.kp", 5.0)])
def test_a_parameter_set_on_a_derived_controller_goes_on_top_of_its_derived_gains(controller, key, value) -> None:
    """An arm whose controllers no file gives gets gains derived from its model; `--set` of
    one of its controllers' parameters changes that value and keeps the rest derived, as for
    the references (before, the section --set made counted as given, nothing was derived, and
    compose stopped: "parameter joint is empty"; so did `nbc run --expected-delay`, whose
    value the derivation now takes: test_delay.py)."""
    derived = compose("paper", controller, plant="double_pendulum")
    exp = compose("paper", controller, plant="double_pendulum", overrides=[f"joint1_controller.{key}={value!r}"])
    assert exp.controllers["joint1"][key] == value != derived.controllers["joint1"][key]
    assert exp.controllers["joint1"]["joint"] == "joint1"
    for name, given in derived.controllers["joint1"].items():
        if name != key:
            assert exp.controllers["joint1"][name] == given, name
    assert exp.controllers["joint2"] == derived.controllers["joint2"]
    assert exp.params["joint1_controller"][key] == value   # what the nodes of nbc run get


def test_the_generated_launch_file_starts_a_node_per_joint(tmp_path: Path) -> None:
    """The ITL arm's generated file starts what the hand-kept one starts; a 6-joint one a
    controller and a generator per joint (computed torque: one node instead)."""
    itl = tmp_path / "itl.launch.yaml"
    itl.write_text(generate(["shoulder", "elbow"]))
    kept = load(ROOT / "launch" / "paper_experiment.launch.yaml", {}, params_dir=tmp_path / "a")
    ours = load(itl, {}, params_dir=tmp_path / "b")
    assert [s.name for s in ours] == [s.name for s in kept]
    assert [[Path(f).name for f in s.param_files] for s in ours] == [[Path(f).name for f in s.param_files] for s in kept]
    joints = [f"j{i}" for i in range(6)]
    six = tmp_path / "six.launch.yaml"
    six.write_text(generate(joints, robot="ur5", parameters="$(dirname)/ur5.parameters.yaml"))
    names = [s.name for s in load(six, {"robot": "ur5"}, params_dir=tmp_path / "c")]
    assert names == ["plant_sim", *(f"{j}_reference" for j in joints), *(f"{j}_controller" for j in joints)]
    ct = load(six, {"robot": "ur5", "controller": "computed_torque"}, params_dir=tmp_path / "d")
    assert [s.name for s in ct][-1] == "computed_torque_controller" and len(ct) == 8
    assert all(str(tmp_path / "ur5.parameters.yaml") == s.param_files[5] for s in ct)   # after the order file and four layers


def test_infeasible_reference_is_named_with_joint_time_and_torque(capsys: pytest.CaptureFixture[str]) -> None:
    """2 kg at the tip: the paper's elbow trajectory needs 15.9 N m against 15 N m."""
    exp = compose("paper", "neural", scenarios=["payload_2kg"])
    needs = {n.joint: n for n in feasibility.needs(exp)}
    assert needs["shoulder"].feasible and not needs["elbow"].feasible
    assert needs["elbow"].peak_torque == pytest.approx(15.9, abs=0.05)
    assert 0.03 < needs["elbow"].over_fraction < 0.045
    stream = io.StringIO()
    found = feasibility.announce(exp, stream)
    assert len(found) == 1 and "elbow" in found[0] and "15.9 N m" in found[0] and "t = " in found[0]
    assert "warning" in stream.getvalue()
    assert feasibility.warnings(compose("paper", "neural", scenarios=["payload_1kg"])) == []


@pytest.mark.slow
def test_tune_the_itl_arm_meets_the_paper_targets(tmp_path: Path) -> None:
    """nbc tune on the ITL arm: the PID's wn is the README's 69 rad/s within 6 %, with a
    6 dB margin of the coupled loop; the neural file meets the paper's targets within 2x of
    the shipped gains' 0.0157 / 0.0583 mrad, and beats the tuned PID."""
    assert nbc_main(["tune", "--plant", "itl_2dof", "--out", str(tmp_path), "--quiet"]) == 0
    document = json.loads((tmp_path / "tune.json").read_text())
    derived = document["derived"]["joints"]
    assert document["derived"]["gain_margin_db"] >= 6.0
    for joint in ("shoulder", "elbow"):
        assert derived[joint]["pid_wn"] == pytest.approx(69.0, rel=0.06)
    check = document["check"]["joints"]
    for joint, shipped in (("shoulder", 0.0157e-3), ("elbow", 0.0583e-3)):
        assert check[joint]["neural"]["rms_tracking_error_rad"] <= 2.0 * shipped
        assert check[joint]["neural"]["saturated_fraction"] == 0.0
        assert check[joint]["neural_over_pid"] < 0.5
    text = (tmp_path / "neural.yaml").read_text()
    assert "w2_prime" in text and "# " in text and "loop gain" in text
    exp = compose("paper", str(tmp_path / "pid.yaml"))  # a file nbc simulate takes
    assert exp.controllers["elbow"]["controller_type"] == "pid"


@pytest.mark.slow
def test_tune_a_second_two_joint_arm(tmp_path: Path) -> None:
    """The double pendulum of example-robot-data (lighter links, its own limits): the tuned
    neural controller at most half the tuned PID's error on both joints, nothing saturated."""
    document = tune(TuneOptions(plant="double_pendulum", out=tmp_path, duration=10.0))
    for joint, row in document["check"]["joints"].items():
        assert row["no_chattering"], joint
        assert row["neural"]["saturated_fraction"] <= 0.01 and row["pid"]["saturated_fraction"] <= 0.01
        assert row["neural_over_pid"] <= 0.5, joint
        ident = document["check"]["metrics"]["neural"]["joints"][joint]["rms_identification_error_rad"]
        assert ident < 1e-3  # bounded


@pytest.mark.slow
def test_tune_for_a_delay_writes_the_delay_aware_law_and_checks_it_under_that_delay(tmp_path: Path) -> None:
    """`nbc tune --expected-delay 0.0025`: the neural file is the delay-aware law for 2.5 ms
    (k2 0.5, expected_delay 0.0025), the PID's bandwidth is lowered for the delayed loop, and
    the check runs the arm with that actuation delay: the double pendulum tracks within 10 mrad,
    the safety layer never ends a run, and the neural controller beats the PID."""
    plain = tune(TuneOptions(plant="double_pendulum", out=tmp_path / "plain", duration=10.0, check=False))
    document = tune(TuneOptions(plant="double_pendulum", out=tmp_path / "delay", duration=10.0,
                                expected_delay=0.0025))
    assert document["derived"]["expected_delay_s"] == 0.0025
    written = yaml.safe_load((tmp_path / "delay" / "neural.yaml").read_text())
    for joint in ("joint1", "joint2"):
        section = written[f"{joint}_controller"]["ros__parameters"]
        assert (section["k2"], section["expected_delay"]) == (0.5, 0.0025)
        assert document["derived"]["joints"][joint]["pid_wn"] < plain["derived"]["joints"][joint]["pid_wn"]
        row = document["check"]["joints"][joint]
        assert row["no_chattering"] and not row["safety_ended"], row
        assert row["neural"]["rms_tracking_error_rad"] < 10e-3 and row["neural_over_pid"] < 0.5, row
    assert "acts 2.5 ms after each sample instant" in (tmp_path / "delay" / "neural.yaml").read_text()
    assert document["check"]["metrics"]["neural"]["steps"] == 4000
    with pytest.raises(ValueError, match="--expected-delay"):
        tune(TuneOptions(plant="double_pendulum", out=tmp_path / "bad", expected_delay=-1e-3))
    # the delay-free gains told the delay instead: the check's run ends in the safety layer's
    # latch, and the verdict says so (before, "ok": nothing saturated)
    from neural_block_control.app.tune import check, verdict_table

    told = tmp_path / "plain" / "told.yaml"
    told.write_text((tmp_path / "plain" / "neural.yaml").read_text().replace(
        "    k2: 0.0\n", "    k2: 0.0\n    expected_delay: 0.0025\n"))
    result = check(TuneOptions(plant="double_pendulum", duration=10.0, expected_delay=0.0025), [told])
    assert all(row["safety_ended"] for row in result["joints"].values()), result["joints"]
    assert "SAFETY ENDED told: " in verdict_table(result)


def test_a_run_the_safety_layer_ended_fails_the_tune_check() -> None:
    """tune's verdict: a run whose safety layer left active (a joint run away, here) is named
    in the verdict, whatever its saturation; before, such a run passed as "ok"."""
    from neural_block_control.app.tune import verdict_table

    joints = {"joint1": {"neural": {"rms_tracking_error_rad": 0.33, "saturated_fraction": 0.0},
                         "pid": {"rms_tracking_error_rad": 0.12, "saturated_fraction": 0.0},
                         "feasible": True, "no_chattering": True, "neural_over_pid": 2.6,
                         "safety_ended": {"neural": "measurement: no finite, plausible position"}}}
    table = verdict_table({"joints": joints})
    assert "SAFETY ENDED neural: measurement: no finite, plausible position" in table
    assert " ok" not in table


@pytest.mark.slow
def test_tune_from_a_bag_agrees_with_the_model(tmp_path: Path) -> None:
    """An excitation run of the ITL arm (the paper's references with a chirp on top, under the
    tuned PID), written to a bag: the gains tuned from it are those tuned from the model
    (w2', the EKF's q, kp, kd and ki within 20 %), and the friction it estimates is the arm's."""
    exp = compose("paper", "pid", scenarios=["excitation"])
    log, _ = run_in_process(exp)
    refs = {j: factory.reference(exp.references[j]) for j in exp.joints}
    custom = {"joints": ",".join(exp.joints), "sample_time": repr(exp.sample_time),
              **{f"effort_limit.{j}": repr(v) for j, v in exp.effort_limits.items()}}
    bag = tmp_path / "bag"
    topics = [f"/{j}/{t}" for j in exp.joints for t in ("state", "effort_command")]
    synthetic.write_bag(bag, synthetic.run_messages(log, refs, topics=topics), custom_data=custom)
    bagged, modelled = from_bag(bag, "itl_2dof"), from_model(compose("paper", "neural"))
    for joint in exp.joints:
        nb, nm = bagged.neural[joint], modelled.neural[joint]
        assert nb["w2_prime"] == pytest.approx(nm["w2_prime"], rel=0.2)
        assert nb["ekf2"]["q"] == pytest.approx(nm["ekf2"]["q"], rel=0.2)
        pb, pm = bagged.pid[joint]["pid"], modelled.pid[joint]["pid"]
        for key in ("kp", "kd", "ki"):
            assert pb[key] == pytest.approx(pm[key], rel=0.2), (joint, key)
    est = {e.joint: e for e in bagged.estimates}
    assert est["shoulder"].coulomb_friction == pytest.approx(7.17, rel=0.1)
    assert est["elbow"].coulomb_friction == pytest.approx(1.734, rel=0.1)
    # and the file it writes tracks as well as the model's
    out = tmp_path / "gains"
    assert nbc_main(["tune", "--from-bag", str(bag), "--plant", "itl_2dof", "--out", str(out), "--quiet"]) == 0
    check = json.loads((out / "tune.json").read_text())["check"]["joints"]
    for joint, shipped in (("shoulder", 0.0157e-3), ("elbow", 0.0583e-3)):
        assert check[joint]["neural"]["rms_tracking_error_rad"] <= 2.0 * shipped
    # with the arm's kinematics (bag/rigid_body.py): the model's gains to 1 %, the friction to 2 %
    kin = tmp_path / "gains_kinematics"
    assert nbc_main(["tune", "--from-bag", str(bag), "--kinematics", "itl_2dof", "--out", str(kin), "--quiet",
                     "--no-check"]) == 0
    derived = json.loads((kin / "tune.json").read_text())["derived"]
    assert derived["source"] == "bag bag with itl_2dof's kinematics"
    assert "neural" in (kin / "neural.yaml").read_text() and "base parameters identified" in (kin / "neural.yaml").read_text()
    for joint, friction in (("shoulder", 7.17), ("elbow", 1.734)):
        row, pm = derived["joints"][joint], modelled.pid[joint]["pid"]
        for key in ("kp", "kd", "ki"):
            assert row[f"pid_{key}"] == pytest.approx(pm[key], rel=0.01), (joint, key)
        assert row["w2_prime"] == pytest.approx(modelled.neural[joint]["w2_prime"], rel=0.01)
        assert row["coulomb_friction"] == pytest.approx(friction, rel=0.02)
    # the same 400 Hz bag, gains for 1 kHz: the arm is identified at the bag's rate, tuned at the experiment's
    fast = tmp_path / "gains_1khz"
    assert nbc_main(["tune", "--from-bag", str(bag), "--kinematics", "itl_2dof", "--set", "/**.sample_time=0.001",
                     "--out", str(fast), "--quiet", "--no-check"]) == 0
    derived = json.loads((fast / "tune.json").read_text())["derived"]
    at_1khz = from_model(compose("paper", "neural", overrides=["/**.sample_time=0.001"]))
    assert derived["sample_time_s"] == 0.001
    for joint in exp.joints:
        assert derived["joints"][joint]["pid_kp"] == pytest.approx(at_1khz.pid[joint]["pid"]["kp"], rel=0.01)
        assert derived["joints"][joint]["w2_prime"] == pytest.approx(at_1khz.neural[joint]["w2_prime"], rel=0.01)
        assert at_1khz.neural[joint]["w2_prime"] != pytest.approx(modelled.neural[joint]["w2_prime"], rel=0.1)
    with pytest.raises(ValueError, match="--kinematics goes with --from-bag"):
        tune(TuneOptions(kinematics="itl_2dof", out=tmp_path / "none"))
    shutil.rmtree(bag)
