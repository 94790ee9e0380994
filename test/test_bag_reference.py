"""The reference bag in bags/ (how it was made: bags/README.md): two independent readers
agree on it, `nbc report` reproduces the run's figures, `nbc identify` identifies it."""
from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from bag_helpers import ROOT
from ros_helpers import nbc

pytestmark = pytest.mark.slow

BAG = ROOT / "bags" / "paper_neural_lockstep"
LIVE = ROOT / "bags" / "paper_neural_lockstep.metrics.json"
TOPICS = {"/clock", "/joint_states", "/plant_sim/step_timing"} | {
    f"/{j}/{w}" for j in ("shoulder", "elbow") for w in ("state", "effort_command", "reference", "controller_signals")}


def test_the_reference_bag_is_small_and_complete():
    size = sum(p.stat().st_size for p in BAG.iterdir())
    assert size <= 10 * 2**20
    with Reader(BAG) as r:
        assert {c.topic for c in r.connections} == TOPICS
        # 20 s at T = 2.5 ms; /clock on every 10th sample, a reference window every 10 samples
        every_tenth = {"/clock", "/shoulder/reference", "/elbow/reference"}
        assert {c.topic: c.msgcount for c in r.connections} == {
            t: 800 if t in every_tenth else 8000 for t in TOPICS}


def test_rosbags_and_mcap_read_the_reference_bag_alike():
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(BAG) as r:
        by_rosbags = [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
        types = {c.topic: c.msgtype for c in r.connections}
    with open(BAG / "paper_neural_lockstep_0.mcap", "rb") as stream:
        by_mcap = [(ch.topic, m.log_time, bytes(m.data)) for _, ch, m in make_reader(stream).iter_messages()]
    assert by_rosbags == by_mcap
    for topic, _, data in by_mcap[:: 97]:  # a sample of messages, every type, decodes strictly
        store.deserialize_cdr(data, types[topic])


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference_report")
    result = nbc("report", str(BAG), "--out", str(out))
    assert result.returncode == 0, result.stderr
    return out, result


def test_report_of_the_reference_bag_equals_the_run(report):
    out, result = report
    got = json.loads((out / "metrics.json").read_text())
    live = json.loads(LIVE.read_text())
    assert got["mode"] == "bag" and got["steps"] == live["steps"] == 8000
    for joint, figures in live["joints"].items():
        for key, value in figures.items():
            assert got["joints"][joint][key] == pytest.approx(value, abs=1e-9, rel=0), (joint, key)
    # the paper experiment's figures themselves: tracking within a milliradian, torques
    # within the limits, never saturated
    for joint, limit in (("shoulder", 150.0), ("elbow", 15.0)):
        m = got["joints"][joint]
        assert m["rms_tracking_error_rad"] < 2e-4 and m["max_abs_tracking_error_rad"] < 1e-3
        assert m["rms_identification_error_rad"] < 1e-5
        assert m["peak_abs_effort_nm"] <= limit and m["saturated_fraction"] == 0.0
    assert "reading paper_neural_lockstep" in result.stderr  # the progress bar


def test_report_figures_of_the_reference_bag(report):
    out, _ = report
    for stem in ("fig3_shoulder_position", "fig4_elbow_position", "fig5_identification_error",
                 "fig6_tracking_error", "fig7_torque"):
        assert (out / f"{stem}.png").stat().st_size > 10_000 and (out / f"{stem}.svg").is_file()
    timing = json.loads((out / "metrics.json").read_text())["timing"]
    has_latencies = timing["latency_p50_s"] is not None  # a run over ROS measures them
    assert (out / "latency_histogram.png").exists() == has_latencies
    page = (out / "report.html").read_text()
    assert page.count("<figure>") == 5 + has_latencies


@pytest.mark.parametrize("joint,bound", [("shoulder", 1e-5), ("elbow", 1e-5)])
def test_offline_identification_of_the_reference_bag_is_bounded(joint, bound, tmp_path):
    result = nbc("identify", str(BAG), "--joint", joint, "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    doc = json.loads((tmp_path / f"identification_{joint}.json").read_text())
    assert doc["samples"] == 8000 and doc["gaps"] == 0
    assert doc["rms_identification_error_rad"] < bound
    assert doc["max_abs_identification_error_rad"] < 10 * bound
    # the online identifier of the run, reproduced offline from the recorded samples
    assert doc["max_abs_difference_to_online_identification_error_rad"] < 1e-12
