"""The YAML launch interpreter on launch/paper_experiment.launch.yaml (no processes)."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from neural_block_control.app import launch_file as lf
from neural_block_control.app.runner import RunOptions, compose_run, launch_arguments

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "paper_experiment.launch.yaml"


def names(specs):
    return [s.name for s in specs]


@pytest.mark.parametrize("controller, nodes", [
    ("neural", ["plant_sim", "shoulder_reference", "elbow_reference", "shoulder_controller", "elbow_controller"]),
    ("pid", ["plant_sim", "shoulder_reference", "elbow_reference", "shoulder_controller", "elbow_controller"]),
    ("computed_torque", ["plant_sim", "shoulder_reference", "elbow_reference", "computed_torque_controller"]),
])
def test_the_node_list_follows_the_controller_argument(controller, nodes, tmp_path):
    specs = lf.load(LAUNCH, {"controller": controller, "mode": "realtime"}, params_dir=tmp_path)
    assert names(specs) == nodes
    for spec in specs:
        assert Path(spec.argv[0]).name == spec.executable and spec.argv[1:4] == ["--ros-args", "-r", f"__node:={spec.name}"]
        order, *files = [Path(f) for f in spec.param_files]
        assert order == ROOT / lf.WILDCARDS_FIRST          # once, first: see the next test
        assert [f.parent.name for f in files[:4]] == ["robots", "controllers", "experiments", "scenarios"]
        assert files[1].stem == controller
        generated = {k: v for f in files[4:] for k, v in yaml.safe_load(f.read_text())["/**"]["ros__parameters"].items()}
        if spec.name != "plant_sim":
            assert generated["use_sim_time"] is True
        assert generated["mode"] == "realtime"   # the generators too: their FIFO priority is realtime's
        # the reference generators publish ahead: niced (launch-prefix; in lockstep), the loop is not
        assert spec.prefix == (["nice", "-n", "10"] if spec.executable == "reference_generator" else [])
        assert spec.command == [*spec.prefix, *spec.argv]


def test_the_files_are_layered_as_compose_does(tmp_path):
    exp = compose_run(RunOptions(experiment="paper", controller="neural", scenarios=["payload_2kg", "quantized"]))
    specs = lf.load(LAUNCH, launch_arguments(exp, "lockstep"), params_dir=tmp_path)
    assert [Path(f) for f in specs[0].param_files[1:5]] == exp.files[:4]


def test_every_node_takes_an_empty_wildcard_section_first_even_from_a_launch_file_without_it(tmp_path):
    """rclpy applies the node entries of its parameter files in the order they first appear
    (test_ros_nodes.py measures it): an empty `/**` first makes a node's own entries win over
    `/**` ones, as compose layers them. A user's launch file that does not list it gets it."""
    assert yaml.safe_load((ROOT / lf.WILDCARDS_FIRST).read_text()) == {"/**": {"ros__parameters": {}}}
    own = tmp_path / "own.launch.yaml"
    own.write_text("launch:\n- node: {pkg: neural_block_control, exec: plant_sim, name: plant_sim, "
                   f"param: [{{from: {ROOT / 'config/robots/itl_2dof.yaml'}}}]}}\n")
    for launch in (own, LAUNCH):
        for spec in lf.load(launch, {}, params_dir=tmp_path):
            files = spec.argv[spec.argv.index("--params-file"):][1::2]
            assert files[0] == str(ROOT / lf.WILDCARDS_FIRST) and files.count(files[0]) == 1, files


@pytest.mark.parametrize("rt_priority, loop, generators", [(None, None, None), (30, 30, 20), (5, 5, 1), (0, 0, 0)])
def test_the_generators_run_below_the_loop_priority(rt_priority, loop, generators):
    """--rt-priority N: the loop's nodes at N, the reference generators at N - 10 (at least
    1; 0 stays off), so a generator's wake-up never takes a core from the loop; unset, each
    keeps its schema default (50 and 40)."""
    exp = compose_run(RunOptions(experiment="paper", controller="neural", mode="realtime", rt_priority=rt_priority))
    assert exp.params["/**"].get("thread_priority") == loop
    for joint in exp.joints:
        assert exp.params[f"{joint}_reference"].get("thread_priority") == generators


def test_substitutions_and_conditions():
    context = {"controller": "pid", "mode": "lockstep"}
    assert lf.substitute("$(eval '\"$(var controller)\" == \"computed_torque\"')", context) == "False"
    assert lf.substitute("$(eval \"'$(var mode)' in ('lockstep', 'realtime')\")", context) == "True"
    assert lf.substitute("a/$(var controller)/b", context) == "a/pid/b"
    assert lf.substitute("$(find-pkg-share neural_block_control)", context) == str(ROOT)
    assert lf.condition("$(eval '1 == 1 and not 2 == 3')", context) is True
    with pytest.raises(lf.LaunchError, match="no launch argument"):
        lf.substitute("$(var robot)", context)
    with pytest.raises(lf.LaunchError, match="only literals"):
        lf.substitute("$(eval '__import__(\"os\")')", context)
    with pytest.raises(lf.LaunchError, match="not supported"):
        lf.substitute("$(env HOME)", context)


def test_unknown_arguments_and_actions_are_errors(tmp_path):
    with pytest.raises(lf.LaunchError, match="unknown launch argument"):
        lf.load(LAUNCH, {"controler": "pid"}, params_dir=tmp_path)
    bad = tmp_path / "bad.launch.yaml"
    bad.write_text("launch:\n- include: {file: x}\n")
    with pytest.raises(lf.LaunchError, match="not supported"):
        lf.load(bad, {}, params_dir=tmp_path)


def test_executables_resolve_through_the_ament_layout(tmp_path, monkeypatch):
    prefix = tmp_path / "prefix"
    exe = prefix / "lib" / "neural_block_control" / "plant_sim"
    exe.parent.mkdir(parents=True)
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    assert lf.find_executable("neural_block_control", "plant_sim") == exe
    monkeypatch.delenv("AMENT_PREFIX_PATH")
    assert lf.find_executable("neural_block_control", "plant_sim").parent.parent.parent == Path(lf.sys.prefix)
    with pytest.raises(lf.LaunchError, match="not found"):
        lf.find_executable("neural_block_control", "no_such_node")


@pytest.mark.parametrize("source", ["committed", "generated"])
def test_the_plant_argument_swaps_in_a_bridge_to_hardware_as_the_node_plant_sim(source, tmp_path):
    """`plant:=udp_bridge` (or ros2_control_bridge) starts that bridge in plant_sim's place:
    the same node name and parameter layers, so the controllers and tools do not change (it
    ignores the experiment's auto_arm itself: test_plant_faults)."""
    launch = LAUNCH
    if source == "generated":
        launch = tmp_path / "itl_2dof.launch.yaml"
        launch.write_text(lf.generate(["shoulder", "elbow"]))
    default = lf.load(launch, {}, params_dir=tmp_path / "sim")
    assert (default[0].executable, default[0].name) == ("plant_sim", "plant_sim")
    for bridge in ("udp_bridge", "ros2_control_bridge"):
        specs = lf.load(launch, {"plant": bridge, "mode": "realtime"}, params_dir=tmp_path / bridge)
        assert (specs[0].executable, specs[0].name) == (bridge, "plant_sim")
        assert Path(specs[0].argv[0]).name == bridge
        assert specs[0].param_files[:5] == default[0].param_files[:5]
        assert names(specs) == names(default)


@pytest.mark.parametrize("plant", ["udp_bridge", "ros2_control_bridge"])
def test_nbc_run_refuses_a_bridge_to_hardware_it_would_start_without_a_drive(tmp_path, plant):
    """`--launch-arg plant=udp_bridge` alone started the bridge with no drive behind it: it
    waited for one to the end of the timeout. Refused before anything starts, naming --bridge."""
    from neural_block_control.app import runner

    options = RunOptions(mode="realtime", duration=1.0, out=tmp_path / "run", launch_arguments={"plant": plant})
    with pytest.raises(ValueError, match=f"plant={plant}: nbc run starts no drive for it; --bridge udp"):
        runner.run(options)
    assert not (tmp_path / "run").exists()
