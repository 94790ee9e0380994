"""`nbc run` over real DDS: every node a process, in an isolated domain.

The lockstep loop must reproduce the in-process run (experiment.run_in_process) to 1e-9 rad
at every sample, and two runs must give identical files."""
from __future__ import annotations

import json

import numpy as np
import pytest

from neural_block_control.app.simulate import run_in_process
from neural_block_control.params.experiment import compose

from ros_helpers import nbc, read_csv, ros_env

pytestmark = pytest.mark.ros

DURATION = 1.0


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    """Two 1 s lockstep runs of the paper experiment with the neural controllers."""
    outs = []
    for i in range(2):
        out = tmp_path_factory.mktemp(f"lockstep{i}")
        result = nbc("run", "--experiment", "paper", "--controller", "neural", "--mode", "lockstep",
                     "--duration", str(DURATION), "--out", str(out), "--quiet", env=ros_env())
        assert result.returncode == 0, result.stdout + result.stderr
        outs.append(out)
    return outs


def test_lockstep_equals_the_in_process_run(lockstep_runs):
    exp = compose("paper", "neural", overrides=[f"plant_sim.duration={DURATION}"])
    log, reference_metrics = run_in_process(exp)
    ros = read_csv(lockstep_runs[0] / "trajectory.csv")
    assert ros["time"].size == log.time.size == exp.steps
    for i, joint in enumerate(exp.joints):
        np.testing.assert_allclose(ros[f"{joint}_position"], log.position[:, i], rtol=0, atol=1e-9)
        np.testing.assert_allclose(ros[f"{joint}_effort"], log.effort[:, i], rtol=0, atol=1e-9)
        np.testing.assert_allclose(ros[f"{joint}_reference"], log.reference[:, i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ros[f"{joint}_x1"], log.signals[joint]["x1"], rtol=0, atol=1e-9)
    metrics = json.loads((lockstep_runs[0] / "metrics.json").read_text())
    for joint, figures in reference_metrics["joints"].items():
        for key, value in figures.items():
            assert metrics["joints"][joint][key] == pytest.approx(value, abs=1e-9), (joint, key)


def test_metrics_json_has_the_design_keys_and_timing(lockstep_runs):
    metrics = json.loads((lockstep_runs[0] / "metrics.json").read_text())
    for key in ("experiment", "controller", "mode", "sample_time_s", "steps", "sim_time_s", "wall_time_s",
                "metrics_from_s", "joints", "timing"):
        assert key in metrics
    assert metrics["mode"] == "lockstep" and metrics["steps"] == 400 and metrics["sim_time_s"] == 1.0
    timing = metrics["timing"]
    assert timing["late_or_missing_commands"] == 0
    assert 0 < timing["latency_p50_s"] <= timing["latency_p99_s"]
    processes = metrics["processes"]
    assert processes["plant_sim"] == {**processes["plant_sim"], "exit_code": 0, "stopped_by": "itself"}
    assert all(p["exit_code"] == 0 and p["stopped_by"] == "SIGINT"
               for name, p in processes.items() if name != "plant_sim"), processes
    assert (lockstep_runs[0] / "parameters.yaml").is_file()
    assert {p.name for p in (lockstep_runs[0] / "logs").iterdir()} == {
        *(f"{n}.log" for n in ("plant_sim", "shoulder_reference", "elbow_reference", "shoulder_controller",
                               "elbow_controller", "recorder")), "recorder.ready"}


def test_two_lockstep_runs_are_identical(lockstep_runs):
    a, b = lockstep_runs
    assert (a / "trajectory.csv").read_bytes() == (b / "trajectory.csv").read_bytes()
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    assert ma["joints"] == mb["joints"]


def test_a_bad_configuration_exits_2_before_any_process_starts(tmp_path):
    out = tmp_path / "never"
    result = nbc("run", "--experiment", "paper", "--controller", "neural", "--out", str(out),
                 "--set", "shoulder_controller.k1=1.5", env=ros_env(), timeout=60)
    assert result.returncode == 2
    assert "shoulder_controller" in result.stderr and "k1" in result.stderr and "1.5" in result.stderr
    assert not out.exists()


def test_a_short_realtime_run_reports_its_timing(tmp_path):
    """Realtime works end to end (its figures are benchmarks, not asserted here)."""
    result = nbc("run", "--controller", "pid", "--mode", "realtime", "--duration", "0.5",
                 "--out", str(tmp_path), "--quiet", env=ros_env())
    assert result.returncode == 0, result.stdout + result.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["mode"] == "realtime" and metrics["steps"] == 200
    assert metrics["timing"]["late_or_missing_commands"] >= 0
    assert metrics["processes"]["plant_sim"]["exit_code"] == 0


def test_every_run_is_recorded_and_its_bag_report_equals_the_live_metrics(lockstep_runs, tmp_path):
    """nbc run records into OUT/bag; `nbc report` of that bag, with no ROS running, gives the
    live run's figures to 1e-9 (the same decoding and the same metrics function)."""
    out = lockstep_runs[0]
    bag = out / "bag"
    assert (bag / "metadata.yaml").is_file() and (bag / "bag_0.mcap").is_file()
    result = nbc("report", str(bag), "--out", str(tmp_path), "--quiet", env=ros_env())
    assert result.returncode == 0, result.stdout + result.stderr
    live = json.loads((out / "metrics.json").read_text())
    offline = json.loads((tmp_path / "metrics.json").read_text())
    assert offline["mode"] == "bag" and offline["steps"] == live["steps"]
    assert offline["experiment"] == live["experiment"] and offline["controller"] == live["controller"]
    for joint, figures in live["joints"].items():
        for key, value in figures.items():
            assert offline["joints"][joint][key] == pytest.approx(value, abs=1e-9), (joint, key)
    for key in ("late_or_missing_commands", "latency_p50_s", "latency_p99_s"):
        assert offline["timing"][key] == pytest.approx(live["timing"][key], abs=1e-9)


def test_a_run_into_the_same_folder_keeps_the_previous_bag(tmp_path):
    for _ in range(2):
        result = nbc("run", "--controller", "pid", "--duration", "0.25", "--out", str(tmp_path), "--quiet",
                     env=ros_env())
        assert result.returncode == 0, result.stdout + result.stderr
    kept = [p for p in tmp_path.iterdir() if p.name.startswith("bag.")]
    assert len(kept) == 1 and (kept[0] / "metadata.yaml").is_file() and (tmp_path / "bag" / "metadata.yaml").is_file()
    assert "is kept as" in result.stderr


def test_a_lockstep_run_without_a_bag_gives_the_same_trajectory(lockstep_runs, tmp_path):
    """--no-bag: the monitor takes every topic live instead of reading the bag afterwards."""
    result = nbc("run", "--experiment", "paper", "--controller", "neural", "--mode", "lockstep",
                 "--duration", str(DURATION), "--no-bag", "--out", str(tmp_path), "--quiet", env=ros_env())
    assert result.returncode == 0, result.stdout + result.stderr
    assert not (tmp_path / "bag").exists()
    assert (tmp_path / "trajectory.csv").read_bytes() == (lockstep_runs[0] / "trajectory.csv").read_bytes()
    live = json.loads((tmp_path / "metrics.json").read_text())
    recorded = json.loads((lockstep_runs[0] / "metrics.json").read_text())
    assert live["joints"] == recorded["joints"]


def test_a_relative_out_folder_works(tmp_path):
    """The nodes run inside OUT: every path handed to them must not depend on the caller's cwd."""
    result = nbc("run", "--controller", "pid", "--duration", "0.25", "--no-bag", "--out", "rel/out",
                 "--quiet", env=ros_env(), cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert json.loads((tmp_path / "rel/out/metrics.json").read_text())["steps"] == 100


def test_lost_states_are_stepped_across_over_dds(tmp_path):
    """Realtime with every 40th state dropped by the plant (fault injection: a lost
    best-effort message): each controller steps across every gap, and tracking stays near
    lockstep (taking the next state for the lost one gave 13-17 N m of wrong torque)."""
    duration = 3.0
    result = nbc("run", "--controller", "neural", "--mode", "realtime", "--duration", str(duration),
                 "--set", "plant_sim.fault.drop_state_every=40", "--out", str(tmp_path), "--quiet",
                 env=ros_env())
    assert result.returncode == 0, result.stdout + result.stderr
    exp = compose("paper", "neural", overrides=[f"plant_sim.duration={duration}"])
    _, lockstep = run_in_process(exp)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    for joint in exp.joints:
        log = (tmp_path / "logs" / f"{joint}_controller.log").read_text()
        gaps = int(log.split("gaps stepped across ")[1].split()[0])
        assert gaps >= 20, log[-500:]
        rms, reference = (m["joints"][joint]["rms_tracking_error_rad"] for m in (metrics, lockstep))
        assert rms <= 1.5 * reference, (joint, rms, reference)


def test_dropping_states_in_lockstep_is_refused(tmp_path):
    result = nbc("run", "--controller", "pid", "--mode", "lockstep", "--set", "plant_sim.fault.drop_state_every=40",
                 "--out", str(tmp_path / "never"), env=ros_env(), timeout=60)
    assert result.returncode == 2 and "fault.drop_state_every" in result.stderr, result.stderr
