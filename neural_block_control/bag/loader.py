"""A run's bag, loaded: its series, what run it was, its metrics (ROS-free).

What the run was comes from metadata.yaml custom_data when the recorder was given it
(`nbc run` passes experiment, controller, mode, sample_time, metrics_from, joints and
effort_limit.<joint>); a bag made by `ros2 bag record` has none, and then: joints from the
topic names, sample time from the stamps (their most common difference), controller from the
signal names (x1: neural, integral: pid), effort limits from config/robots/<robot>.yaml,
metrics_from 0.5 s.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from neural_block_control.bag import reader
from neural_block_control.bag import metadata as meta
from neural_block_control.loop.series import Collector, RunSeries
from neural_block_control.loop import codec
from neural_block_control.loop.topics import JOINT_STATES, STEP_TIMING, TRAJECTORY_TYPE, joint_topic, joints_in

DEFAULT_JOINT_ORDER = ("shoulder", "elbow")
Progress = Callable[[int, int], None]


@dataclass
class BagRun:
    path: Path
    name: str
    custom: dict[str, str]
    joints: list[str]
    series: RunSeries
    experiment: str
    controller: str
    source_mode: str            # the run's own mode (lockstep, realtime), when known
    metrics_from: float
    effort_limits: dict[str, float]
    wall_time_s: float
    metrics: dict[str, Any] = field(default_factory=dict)
    #: messages that did not decode (codec.CodecError), by topic: skipped
    malformed: dict[str, int] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return self.custom.get("label") or f"{self.controller} ({self.name})"


def _joint_order(found: list[str], custom: dict[str, str]) -> list[str]:
    if custom.get("joints"):
        return [j.strip() for j in custom["joints"].split(",") if j.strip()]
    known = [j for j in DEFAULT_JOINT_ORDER if j in found]
    return known + [j for j in found if j not in known]


def _limits_from_config(joints: list[str], robot: str) -> dict[str, float]:
    from neural_block_control.params import files as cfg

    try:
        params = cfg.for_node(cfg.read_parameter_file(cfg.config_dir() / "robots" / f"{robot}.yaml"), "plant_sim")
    except (ValueError, FileNotFoundError):
        params = {}
    return {j: float(params.get(f"{j}.effort_limit", math.nan)) for j in joints}


def infer_sample_time(stamps: list[int]) -> float:
    """The most common difference of consecutive distinct stamps (s)."""
    values = np.unique(np.asarray(stamps, dtype=np.int64))
    if values.size < 2:
        raise ValueError("cannot infer the sample time: fewer than two samples")
    diffs = np.diff(values)
    common, _ = Counter(diffs.tolist()).most_common(1)[0]
    return common / 1e9


def _controller_from(names: tuple[str, ...]) -> str:
    if "x1" in names:
        return "neural"
    if "integral" in names:
        return "pid"
    return "unknown"


class MessageFeed:
    """A run's raw messages (CDR bytes, any order) decoded for a Collector: the one place a
    run's messages are decoded, for its bag (load) and live (app/monitor.py, `nbc run
    --no-bag`), so both give the same series."""

    def __init__(self, into: Collector | None = None) -> None:
        """into: the Collector to route each message to as it comes (the run's sample time
        known); else messages are kept until collector() (the sample time inferred)."""
        self.decoded: list[tuple[str, int, tuple[str, ...], Sequence[float], Sequence[float],
                                 Sequence[float]]] = []
        self.windows: dict[str, list[tuple[int, list[tuple[int, float]]]]] = {}
        #: messages that did not decode (codec.CodecError), by topic: skipped
        self.malformed: dict[str, int] = {}
        self._decoders: dict[str, codec.JointStateDecoder] = {}
        self._into = into

    def add(self, topic: str, msgtype: str, data: bytes) -> None:
        """One message of a JointState topic of the run, or a reference window; a malformed
        one is skipped and counted (recorded as received, it never ends a report)."""
        try:
            if msgtype == TRAJECTORY_TYPE:
                traj = codec.decode_trajectory(data)
                stamp = traj.stamp_ns
                self.windows.setdefault(topic, []).append(
                    (stamp, [(stamp + offset, position)
                             for offset, position in zip(traj.time_from_start_ns, traj.positions)]))
                return
            decoder = self._decoders.get(topic)
            if decoder is None:
                decoder = self._decoders[topic] = codec.JointStateDecoder()
            js = decoder(data)
        except codec.CodecError:
            self.malformed[topic] = self.malformed.get(topic, 0) + 1
            return
        if self._into is not None:
            self._into.add_joint_state_message(topic, js.stamp_ns, js.name, js.position, js.velocity, js.effort)
        else:
            self.decoded.append((topic, js.stamp_ns, js.name, js.position, js.velocity, js.effort))

    def stamps(self, topic: str) -> list[int]:
        return [d[1] for d in self.decoded if d[0] == topic]

    def collector(self, joints: list[str], sample_time: float) -> Collector:
        """Every message fed into a Collector of the run (the one given at the start, if)."""
        collector = self._into if self._into is not None else Collector(joints, sample_time)
        for item in self.decoded:
            collector.add_joint_state_message(*item)
        for topic, published in self.windows.items():
            joint = topic.strip("/").split("/")[0]
            for _, stamp, _, value in _reference_points(topic, published):
                collector.add_reference(joint, stamp, float(value[0]))
        return collector


def _reference_points(topic: str, windows: list[tuple[int, list[tuple[int, float]]]]
                      ) -> list[tuple[str, int, tuple[str, ...], np.ndarray]]:
    """x_d at each sample from the preview windows: a window's points up to the start of
    the next window (the one a controller pairs with them), the last window's all (a
    generator may publish a window per sample or one every M samples, ahead)."""
    windows = sorted(windows, key=lambda w: w[0])
    out = []
    for n, (start, points) in enumerate(windows):
        end = windows[n + 1][0] if n + 1 < len(windows) else None
        for stamp, position in points:
            if end is not None and stamp >= end:
                break
            out.append((topic, stamp, ("reference",), np.array([position])))
    return out


def wanted_topics(joints: list[str], channel_types: dict[str, str]) -> list[str]:
    """The topics a run's series is made of (loop/series.py), of those the bag has."""
    wanted = [t for t in (STEP_TIMING, JOINT_STATES) if t in channel_types]
    for j in joints:
        if joint_topic(j, "controller_signals") in channel_types:
            wanted.append(joint_topic(j, "controller_signals"))
        else:  # rebuilt from the loop's own topics
            wanted += [t for t in (joint_topic(j, "state"), joint_topic(j, "effort_command"),
                                   joint_topic(j, "reference")) if t in channel_types]
        if JOINT_STATES not in channel_types and joint_topic(j, "state") in channel_types \
                and joint_topic(j, "state") not in wanted:  # the velocity column
            wanted.append(joint_topic(j, "state"))
    return wanted


def load(bag: Path | str, *, progress: Progress | None = None) -> BagRun:
    bag = Path(bag)
    custom = reader.custom_data(bag)
    channel_types = {t: v[0] for t, v in reader.channels(bag).items()}
    joints = _joint_order(joints_in(channel_types), custom)
    if not joints:
        raise ValueError(f"bag {bag}: no /<joint>/controller_signals or /<joint>/state topic in it "
                         f"(topics: {', '.join(sorted(channel_types))})")
    wanted = wanted_topics(joints, channel_types)
    try:
        info: dict[str, Any] = meta.read(bag)
    except (FileNotFoundError, ValueError, NotADirectoryError):
        info = {}
    counts = {t.name: t.message_count for t in meta.topics_of(info)}
    total = sum(counts.get(t, 0) for t in wanted)
    known = float(custom["sample_time"]) if "sample_time" in custom else None
    feed = MessageFeed(Collector(joints, known) if known is not None else None)
    every = max(1, total // 50)
    for n, msg in enumerate(reader.iter_messages(bag, topics=wanted, log_time_order=False), 1):
        if progress is not None and total and n % every == 0:
            progress(min(n, total), total)
        feed.add(msg.topic, channel_types.get(msg.topic, ""), msg.data)
    if progress is not None and total:
        progress(total, total)
    if known is not None:
        T = known
    else:
        signal_topics = [t for t in wanted if t.endswith("/controller_signals") or t.endswith("/state")]
        T = infer_sample_time(feed.stamps(signal_topics[0] if signal_topics else wanted[-1] if wanted else ""))
    collector = feed.collector(joints, T)
    series = collector.build()
    names = next((collector.signal_names(j) for j in joints if collector.signal_names(j)), ())
    controller = custom.get("controller") or _controller_from(names)
    limits = _limits_from_config(joints, custom.get("robot", "itl_2dof"))
    for j in joints:
        if f"effort_limit.{j}" in custom:
            limits[j] = float(custom[f"effort_limit.{j}"])
    try:
        duration = info["duration"]["nanoseconds"] / 1e9
    except (KeyError, TypeError):
        duration = math.nan
    run = BagRun(path=bag, name=reader.bag_name(bag), custom=custom, joints=joints, series=series,
                 experiment=custom.get("experiment", "unknown"), controller=controller,
                 source_mode=custom.get("mode", ""), metrics_from=float(custom.get("metrics_from", 0.5)),
                 effort_limits=limits, wall_time_s=_wall_time(custom, series, duration),
                 malformed=dict(feed.malformed))
    extra: dict[str, Any] = {"bag": str(bag), "source_mode": run.source_mode} if run.source_mode else {"bag": str(bag)}
    if feed.malformed:
        extra["malformed_messages"] = dict(feed.malformed)
    run.metrics = series.metrics(experiment=run.experiment, controller=run.controller, mode="bag",
                                 effort_limits=limits, metrics_from=run.metrics_from,
                                 wall_time_s=run.wall_time_s, extra=extra)
    return run


def _wall_time(custom: dict[str, str], series: RunSeries, duration: float) -> float:
    """The run's wall time: as its recorder was told, else as the plant measured it (step
    timing), else the bag's duration."""
    if "wall_time_s" in custom:
        return float(custom["wall_time_s"])
    measured = series.wall_time()
    return measured if math.isfinite(measured) else duration
