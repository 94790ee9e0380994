"""Bags without ROS processes: the writer's layout, repair of a killed writer's file at any
cut, metrics from a bag equal to the in-process run's, the report
and the offline identifier."""
from __future__ import annotations

import json
import math
import os
import random
import shutil

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from neural_block_control.app.simulate import run_in_process
from neural_block_control.bag import loader, qos, repair, synthetic
from neural_block_control.bag.writer import BagWriter
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose

from ros_helpers import nbc

JS = "sensor_msgs/msg/JointState"


@pytest.fixture(scope="module")
def paper_run():
    """The paper experiment, 2 s in process, and its bag as a lockstep run would record it."""
    exp = compose("paper", "neural", overrides=["plant_sim.duration=2.0"])
    log, metrics = run_in_process(exp)
    refs = {j: factory.reference(exp.references[j]) for j in exp.joints}
    return exp, log, metrics, refs


@pytest.fixture(scope="module")
def paper_bag(paper_run, tmp_path_factory):
    exp, log, metrics, refs = paper_run
    bag = tmp_path_factory.mktemp("paper") / "paper_neural"
    custom = {"experiment": "paper", "controller": "neural", "mode": "lockstep", "sample_time": "0.0025",
              "metrics_from": "0.5", "joints": "shoulder,elbow"}
    synthetic.write_bag(bag, synthetic.run_messages(log, refs), custom_data=custom, start_ns=1_700_000_000 * 10**9)
    return bag


def _written(tmp_path, n=600, flush_every=50):
    """A bag written without close (as a killed writer leaves it); returns what was written
    and, after each flush, (file size, messages written so far)."""
    bag = tmp_path / "killed"
    w = BagWriter(bag, chunk_time=1.0, custom_data={"experiment": "paper"})
    a = w.add_topic("/a", JS, qos_profiles=[qos.profile(reliability="best_effort")])
    b = w.add_topic("/b", "rosgraph_msgs/msg/Clock", qos_profiles=[qos.profile()])
    sent, flushes = [], []
    rng = random.Random(1)
    for i in range(n):
        channel, topic = (a, "/a") if i % 3 else (b, "/b")
        data = rng.randbytes(rng.randrange(8, 80))
        w.write(channel, 10_000 + i, data, 5_000 + i)
        sent.append((topic, 10_000 + i, data))
        if i % flush_every == flush_every - 1:
            w.flush()
            flushes.append((os.path.getsize(w.data_path), i + 1))
    w.flush()
    flushes.append((os.path.getsize(w.data_path), n))
    return bag, w.data_path, sent, flushes


def test_writer_layout_is_what_ros2_bag_expects(tmp_path):
    bag = tmp_path / "b1"
    with BagWriter(bag, custom_data={"controller": "neural"}) as w:
        c = w.add_topic("/x/state", JS, qos_profiles=[qos.profile(reliability=2, durability=2)])
        w.write(c, 5, b"\x00\x01\x00\x00" + bytes(28), 3)
    assert sorted(p.name for p in bag.iterdir()) == ["b1_0.mcap", "metadata.yaml"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["b1_0.mcap"]
    assert info["custom_data"] == {"controller": "neural"}
    topic = info["topics_with_message_count"][0]
    assert topic["message_count"] == 1
    assert topic["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert topic["topic_metadata"]["type_description_hash"] == \
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
    with Reader(bag) as r:
        (conn,) = r.connections
        assert conn.ext.offered_qos_profiles[0].reliability.name == "BEST_EFFORT"
        assert [(t, bytes(d)) for _, t, d in r.messages()] == [(5, b"\x00\x01\x00\x00" + bytes(28))]
    with open(bag / "b1_0.mcap", "rb") as stream:
        (_, _, msg), = list(make_reader(stream).iter_messages())
        assert (msg.log_time, msg.publish_time) == (5, 3)


@pytest.mark.parametrize("cut", [0.97, 0.8, 0.55, 0.31, 0.12])
def test_repair_recovers_every_complete_chunk_after_any_cut(tmp_path, cut):
    bag, data_path, sent, flushes = _written(tmp_path)
    size = os.path.getsize(data_path)
    cut_at = int(size * cut)
    os.truncate(data_path, cut_at)
    assert repair.needs_repair(bag)
    report = repair.repair(bag)
    assert report.rebuilt == [data_path] and (bag / "killed_0.mcap.bak").stat().st_size == cut_at
    with Reader(bag) as r:
        got = [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
    assert got == sent[:len(got)]  # nothing reordered or invented
    complete = max((n for end, n in flushes if end <= cut_at), default=0)
    assert len(got) >= complete
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == len(got)
    assert info["custom_data"] == {"experiment": "paper"}  # from the MCAP record written at start
    if got:
        by_name = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
        assert by_name["/a"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
        assert info["starting_time"]["nanoseconds_since_epoch"] == got[0][1]
        assert info["duration"]["nanoseconds"] == got[-1][1] - got[0][1]
    assert repair.verify(bag)["consistent"]
    assert not repair.needs_repair(bag)


def test_repair_of_a_complete_file_only_rewrites_metadata(tmp_path):
    bag, data_path, sent, _ = _written(tmp_path)
    w_size = os.path.getsize(data_path)
    # a complete file whose metadata.yaml was lost
    shutil.rmtree(bag)
    with BagWriter(bag) as w:
        c = w.add_topic("/a", JS)
        for topic, t, data in sent:
            w.write(c, t, data)
    (bag / "metadata.yaml").unlink()
    before = (bag / "killed_0.mcap").read_bytes()
    report = repair.repair(bag)
    assert report.rebuilt == [] and (bag / "killed_0.mcap").read_bytes() == before
    with Reader(bag) as r:
        assert r.message_count == len(sent)
    assert w_size > 0


@pytest.mark.slow   # the in-process runner end to end: an experiment composed, run and measured
def test_metrics_from_the_bag_equal_the_in_process_run(paper_run, paper_bag):
    _, _, live, _ = paper_run
    run = loader.load(paper_bag)
    got = run.metrics
    assert got["mode"] == "bag" and got["steps"] == live["steps"] and got["controller"] == "neural"
    assert got["sample_time_s"] == live["sample_time_s"] and got["metrics_from_s"] == live["metrics_from_s"]
    for joint, figures in live["joints"].items():
        for key, value in figures.items():
            assert got["joints"][joint][key] == pytest.approx(value, abs=1e-12, rel=1e-12), (joint, key)


@pytest.mark.slow   # the in-process runner end to end: an experiment composed, run and measured
def test_a_bag_without_run_description_gives_the_same_metrics(paper_run, paper_bag, tmp_path):
    """As `ros2 bag record` would leave it: no custom_data; T, joints, controller inferred."""
    _, log, live, refs = paper_run
    bag = tmp_path / "plain"
    topics = ["/shoulder/controller_signals", "/elbow/controller_signals", "/clock"]
    synthetic.write_bag(bag, synthetic.run_messages(log, refs, topics=topics))
    run = loader.load(bag)
    assert run.joints == ["shoulder", "elbow"] and run.controller == "neural"
    assert run.series.sample_time == pytest.approx(0.0025, abs=1e-12)
    for joint, figures in live["joints"].items():
        for key, value in figures.items():
            assert run.metrics["joints"][joint][key] == pytest.approx(value, abs=1e-12, rel=1e-12)


@pytest.mark.slow
def test_report_writes_metrics_figures_and_one_html(paper_bag, tmp_path):
    out = tmp_path / "report"
    result = nbc("report", str(paper_bag), "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["mode"] == "bag" and set(metrics["joints"]) == {"shoulder", "elbow"}
    for stem in ("fig3_shoulder_position", "fig4_elbow_position", "fig5_identification_error",
                 "fig6_tracking_error", "fig7_torque"):
        assert (out / f"{stem}.png").stat().st_size > 10_000
        assert (out / f"{stem}.svg").read_text().lstrip().startswith("<?xml")
    assert not (out / "latency_histogram.png").exists()  # no latencies in this bag
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 5 and "RMS tracking error" in page


@pytest.mark.slow
def test_report_overlays_several_bags_with_a_comparison(paper_run, paper_bag, tmp_path):
    exp = compose("paper", "pid", overrides=["plant_sim.duration=2.0"])
    log, _ = run_in_process(exp)
    pid_bag = tmp_path / "paper_pid"
    synthetic.write_bag(pid_bag, synthetic.run_messages(log, latency_s=0.0004),
                        custom_data={"controller": "pid", "experiment": "paper", "sample_time": "0.0025"})
    out = tmp_path / "cmp"
    result = nbc("report", str(paper_bag), str(pid_bag), "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert [r["controller"] for r in doc["runs"]] == ["neural", "pid"]
    assert (out / "metrics_paper_pid.json").is_file() and (out / "latency_histogram.png").is_file()
    page = (out / "report.html").read_text()
    assert "Comparison" in page and "pid (paper_pid)" in page and "neural (paper_neural)" in page
    assert doc["runs"][1]["timing"]["latency_p50_s"] == pytest.approx(0.0004)


@pytest.mark.slow
def test_offline_identification_reproduces_the_online_one(paper_bag, paper_run, tmp_path):
    _, _, live, _ = paper_run
    result = nbc("identify", str(paper_bag), "--joint", "elbow", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    doc = json.loads((tmp_path / "identification_elbow.json").read_text())
    assert doc["effort_source"] == "state" and doc["gaps"] == 0 and doc["samples"] == 800
    assert doc["rms_identification_error_rad"] == pytest.approx(
        live["joints"]["elbow"]["rms_identification_error_rad"], rel=1e-9)
    assert doc["max_abs_difference_to_online_identification_error_rad"] < 1e-12
    assert len(doc["weights_over_time"]["w2_1"]) == 800
    assert (tmp_path / "identification_elbow.png").stat().st_size > 10_000
    # other settings, other errors: --set reaches the identifier
    other = nbc("identify", str(paper_bag), "--joint", "elbow", "--out", str(tmp_path / "q"),
                "--set", "ekf1.q=0.5", "--effort-source", "command")
    assert other.returncode == 0, other.stderr
    doc2 = json.loads((tmp_path / "q" / "identification_elbow.json").read_text())
    assert doc2["effort_source"] == "command"
    assert doc2["max_abs_difference_to_online_identification_error_rad"] > 0
    assert math.isfinite(doc2["rms_identification_error_rad"])


@pytest.mark.slow   # the module's in-process run, as a bag
def test_every_joints_samples_come_from_one_pass_over_the_bag(paper_bag, monkeypatch):
    """read_joints (the tuning's and the estimator's input) reads the bag once for all the
    joints, and gives each joint what read_samples gives it alone. (It read the bag once per
    joint: on a 6-joint arm's bag most of `nbc tune --from-bag`'s time.)"""
    from neural_block_control.bag import identify

    alone = {j: identify.read_samples(paper_bag, j)[0] for j in ("shoulder", "elbow")}
    passes = []
    iter_messages = identify.reader.iter_messages

    def counted(*args, **kwargs):
        passes.append(kwargs.get("topics"))
        return iter_messages(*args, **kwargs)

    monkeypatch.setattr(identify.reader, "iter_messages", counted)
    T, k, q, v, u = identify.read_joints(paper_bag, ["shoulder", "elbow"])
    assert len(passes) == 1, passes
    assert T == 0.0025 and k.size == 800
    for i, joint in enumerate(("shoulder", "elbow")):
        s = alone[joint]
        assert np.array_equal(k, s.k)
        assert np.array_equal(q[:, i], s.position) and np.array_equal(u[:, i], s.applied)
        assert np.array_equal(v[:, i], s.velocity, equal_nan=True)


def test_reference_points_come_from_the_window_a_controller_pairs_with():
    """Windows every M samples, published ahead and overlapping: sample k takes its x_d from
    the newest window starting at or before k (the last window gives all its points)."""
    from neural_block_control.bag.loader import _reference_points

    T = 2_500_000

    def window(k0, n, offset):
        return (k0 * T, [((k0 + i) * T, offset + k0 + i) for i in range(n)])

    points = _reference_points("/j/reference", [window(3, 6, 100.0), window(0, 6, 0.0)])
    assert [(stamp // T, float(v[0])) for _, stamp, _, v in points] == [
        (0, 0.0), (1, 1.0), (2, 2.0), (3, 103.0), (4, 104.0), (5, 105.0), (6, 106.0), (7, 107.0), (8, 108.0)]
