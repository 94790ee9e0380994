"""The recorder node in real processes: nothing lost, rosbag2 layout, kill -9 + repair,
replay. Each test has its own ROS domain (localhost, UDP) and cleans up its processes."""
from __future__ import annotations

import signal
import time
from collections import defaultdict
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from neural_block_control.bag import qos
from neural_block_control.loop import codec

from bag_helpers import Processes, published, publisher, recorder, ros_env, stop
from ros_helpers import nbc

pytestmark = pytest.mark.ros

RATE = 400.0
DURATION = 2.0


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A lockstep-QoS run's topic set at 400 Hz for 2 s, recorded."""
    tmp = tmp_path_factory.mktemp("record")
    env = ros_env()
    procs = Processes()
    try:
        bag = tmp / "run"
        rec = recorder(procs, bag, env, tmp / "recorder.log")
        pub = publisher(procs, tmp / "published.json", env, tmp / "publisher.log", rate=RATE, duration=DURATION)
        assert pub.wait(timeout=90) == 0, (tmp / "publisher.log").read_text()
        exit_s = stop(rec)
        yield {"bag": bag, "published": published(tmp / "published.json"), "exit_s": exit_s,
               "returncode": rec.returncode, "log": (tmp / "recorder.log").read_text(), "tmp": tmp, "env": env}
    finally:
        procs.cleanup()


def _metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def test_every_published_message_is_recorded(recorded):
    pub = recorded["published"]
    info = _metadata(recorded["bag"])
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert pub["steps"] == int(RATE * DURATION)
    assert counts == pub["counts"]
    assert info["message_count"] == sum(pub["counts"].values()) == 11 * pub["steps"]


@pytest.mark.timing
def test_recorder_exits_on_sigint_within_2_s_and_logs_its_counts(recorded):
    assert recorded["returncode"] == 0
    assert recorded["exit_s"] < 2.0
    steps = recorded["published"]["steps"]
    assert f"recorded {11 * steps} messages on 11 topics" in recorded["log"]
    assert f"/shoulder/controller_signals: {steps}" in recorded["log"]


def test_metadata_is_rosbag2_version_9_mcap_with_qos(recorded):
    bag = recorded["bag"]
    info = _metadata(bag)
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run_0.mcap"]  # what `ros2 bag reindex` finds
    assert (bag / "run_0.mcap").is_file()
    assert info["files"][0]["path"] == "run_0.mcap"
    assert info["files"][0]["message_count"] == info["message_count"]
    for entry in info["topics_with_message_count"]:
        meta = entry["topic_metadata"]
        assert meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"].startswith("RIHS01_")
        profiles = meta["offered_qos_profiles"]
        assert len(profiles) == 1 and profiles[0]["reliability"] == "reliable"
        assert profiles[0]["durability"] == "volatile"
        assert profiles[0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    types = {e["topic_metadata"]["name"]: e["topic_metadata"]["type"] for e in info["topics_with_message_count"]}
    assert types["/clock"] == "rosgraph_msgs/msg/Clock"
    assert types["/elbow/reference"] == "trajectory_msgs/msg/JointTrajectory"
    assert types["/shoulder/state"] == "sensor_msgs/msg/JointState"


def test_rosbags_and_mcap_read_the_same_messages(recorded):
    bag = recorded["bag"]
    with Reader(bag) as r:
        by_rosbags = [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
        assert r.message_count == len(by_rosbags)
    with open(bag / "run_0.mcap", "rb") as stream:
        by_mcap = [(ch.topic, m.log_time, bytes(m.data)) for _, ch, m in make_reader(stream).iter_messages()]
    assert by_rosbags == by_mcap
    # every message decodes (rosbags' strict deserializer) and sample k is stamped k T
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as r:
        types = {c.topic: c.msgtype for c in r.connections}
    T_ns = recorded["published"]["T_ns"]
    stamps = defaultdict(list)
    for topic, _, data in by_mcap:
        msg = store.deserialize_cdr(data, types[topic])
        stamp = msg.clock if topic == "/clock" else msg.header.stamp
        stamps[topic].append(stamp.sec * 1_000_000_000 + stamp.nanosec)
    for topic, values in stamps.items():
        assert values == [k * T_ns for k in range(recorded["published"]["steps"])], topic


def test_mcap_channels_carry_the_offered_qos_and_schemas(recorded):
    bag = recorded["bag"]
    info = _metadata(bag)
    from_metadata = {e["topic_metadata"]["name"]: e["topic_metadata"]["offered_qos_profiles"]
                     for e in info["topics_with_message_count"]}
    with open(bag / "run_0.mcap", "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    for channel in summary.channels.values():
        assert qos.parse(channel.metadata["offered_qos_profiles"]) == from_metadata[channel.topic]
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "ros2msg" and schema.data
    names = [m.name for m in reader_metadata(bag)]
    assert "rosbag2" in names


def reader_metadata(bag: Path):
    with open(bag / "run_0.mcap", "rb") as stream:
        return list(make_reader(stream).iter_metadata())


@pytest.mark.timing
def test_kill_9_then_repair_loses_at_most_the_last_second(tmp_path):
    env = ros_env()
    procs = Processes()
    try:
        bag = tmp_path / "killed"
        rec = recorder(procs, bag, env, tmp_path / "recorder.log")
        pub = publisher(procs, tmp_path / "published.json", env, tmp_path / "publisher.log", rate=RATE,
                        duration=3.5, mode="realtime")
        deadline = time.monotonic() + 60
        while "publishing" not in (tmp_path / "publisher.log").read_text():
            assert time.monotonic() < deadline and pub.poll() is None, (tmp_path / "publisher.log").read_text()
            time.sleep(0.02)
        time.sleep(2.0)
        rec.send_signal(signal.SIGKILL)
        killed_at = time.time()
        rec.wait(timeout=10)
        assert pub.wait(timeout=60) == 0
    finally:
        procs.cleanup()
    assert not (bag / "metadata.yaml").exists()
    result = nbc("bag", "repair", str(bag))
    assert result.returncode == 0, result.stderr
    assert (bag / "killed_0.mcap.bak").is_file() and (bag / "metadata.yaml").is_file()
    info = _metadata(bag)
    pub_doc = published(tmp_path / "published.json")
    T_ns = pub_doc["T_ns"]
    before = [k for k, wall in enumerate(pub_doc["wall"]) if wall <= killed_at - 1.0]
    assert len(before) > 100
    with Reader(bag) as r:  # rosbags reads the repaired bag
        assert r.message_count == info["message_count"]
        stamps = defaultdict(set)
        for c, _, data in r.messages():
            stamps[c.topic].add(codec.decode_stamp(bytes(data)))
    assert len(stamps) == 11
    for topic, values in stamps.items():
        missing = [k for k in before if k * T_ns not in values]
        assert not missing, f"{topic}: lost samples {missing[:5]}... published more than 1 s before the kill"
    # the realtime run's state and command topics are best effort: recorded as offered
    qos_of = {e["topic_metadata"]["name"]: e["topic_metadata"]["offered_qos_profiles"][0]["reliability"]
              for e in info["topics_with_message_count"]}
    assert qos_of["/shoulder/state"] == "best_effort" and qos_of["/elbow/effort_command"] == "best_effort"
    assert qos_of["/shoulder/controller_signals"] == "reliable"


def test_replay_reproduces_the_recorded_stamps_and_order(recorded, tmp_path):
    env = recorded["env"]  # the recording's domain: its processes are gone
    procs = Processes()
    try:
        replayed = tmp_path / "replayed"
        rec = recorder(procs, replayed, env, tmp_path / "recorder.log")
        result = nbc("play", str(recorded["bag"]), "--wait-subscribers", "1", env=env)
        assert result.returncode == 0, result.stdout + result.stderr
        assert stop(rec) < 2.0
    finally:
        procs.cleanup()

    def read(bag):
        with Reader(bag) as r:
            return [(c.topic, t, bytes(d)) for c, t, d in r.messages()]

    original, again = read(recorded["bag"]), read(replayed)
    assert [(t, d) for t, _, d in again] == [(t, d) for t, _, d in original]  # order, bytes, stamps
    span = lambda msgs: (msgs[-1][1] - msgs[0][1]) / 1e9
    assert span(again) == pytest.approx(span(original), abs=0.25)  # the recorded timing, rate 1
