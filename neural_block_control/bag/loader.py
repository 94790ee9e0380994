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
from typing import Any, Callable

import numpy as np

from neural_block_control.bag import reader
from neural_block_control.bag import metadata as meta
from neural_block_control.bag.series import Collector, RunSeries, metrics
from neural_block_control.loop import codec
from neural_block_control.loop.topics import STEP_TIMING, TRAJECTORY_TYPE, joint_topic, joints_in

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


def load(bag: Path | str, *, progress: Progress | None = None) -> BagRun:
    bag = Path(bag)
    custom = reader.custom_data(bag)
    channel_types = {t: v[0] for t, v in reader.channels(bag).items()}
    joints = _joint_order(joints_in(channel_types), custom)
    if not joints:
        raise ValueError(f"bag {bag}: no /<joint>/controller_signals or /<joint>/state topic in it "
                         f"(topics: {', '.join(sorted(channel_types))})")
    wanted = [STEP_TIMING] if STEP_TIMING in channel_types else []
    for j in joints:
        if joint_topic(j, "controller_signals") in channel_types:
            wanted.append(joint_topic(j, "controller_signals"))
        else:  # rebuilt from the loop's own topics
            wanted += [t for t in (joint_topic(j, "state"), joint_topic(j, "effort_command"),
                                   joint_topic(j, "reference")) if t in channel_types]
    try:
        info: dict[str, Any] = meta.read(bag)
    except (FileNotFoundError, ValueError, NotADirectoryError):
        info = {}
    counts = {t.name: t.message_count for t in meta.topics_of(info)}
    total = sum(counts.get(t, 0) for t in wanted)
    decoded: list[tuple[str, int, tuple[str, ...], np.ndarray]] = []
    decoders: dict[str, codec.JointStateDecoder] = {}
    windows: dict[str, list[tuple[int, list[tuple[int, float]]]]] = {}
    malformed: dict[str, int] = {}
    every = max(1, total // 50)
    nan = math.nan
    for n, msg in enumerate(reader.iter_messages(bag, topics=wanted, log_time_order=False), 1):
        if progress is not None and total and n % every == 0:
            progress(min(n, total), total)
        try:
            if channel_types.get(msg.topic) == TRAJECTORY_TYPE:
                traj = codec.decode_trajectory(msg.data)
                stamp = traj.stamp_ns
                windows.setdefault(msg.topic, []).append(
                    (stamp, [(stamp + offset, position)
                             for offset, position in zip(traj.time_from_start_ns, traj.positions)]))
                continue
            decoder = decoders.get(msg.topic)
            if decoder is None:
                decoder = decoders[msg.topic] = codec.JointStateDecoder()
            js = decoder(msg.data)
        except codec.CodecError:  # recorded as received: a malformed one is skipped, counted
            malformed[msg.topic] = malformed.get(msg.topic, 0) + 1
            continue
        if msg.topic.endswith("/state"):
            values = np.array([js.position[0] if js.position else nan,
                               js.velocity[0] if js.velocity else nan,
                               js.effort[0] if js.effort else nan])
        elif msg.topic.endswith("/effort_command"):
            values = np.array([js.effort[0] if js.effort else nan])
        else:
            values = np.array(js.position)
        decoded.append((msg.topic, js.stamp_ns, js.name, values))
    if progress is not None and total:
        progress(total, total)
    for topic, published in windows.items():
        decoded += _reference_points(topic, published)
    if "sample_time" in custom:
        T = float(custom["sample_time"])
    else:
        first_topic = wanted[-1] if wanted else ""
        T = infer_sample_time([d[1] for d in decoded if d[0] == first_topic])
    collector = Collector(joints, T)
    for item in decoded:
        collector.add(*item)
    series = collector.build()
    names = next((collector.streams[j].signals.names for j in joints if collector.streams[j].signals.names), ())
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
                 effort_limits=limits, wall_time_s=float(custom.get("wall_time_s", duration)),
                 malformed=malformed)
    extra: dict[str, Any] = {"bag": str(bag), "source_mode": run.source_mode} if run.source_mode else {"bag": str(bag)}
    if malformed:
        extra["malformed_messages"] = dict(malformed)
    run.metrics = metrics(series, experiment=run.experiment, controller=run.controller,
                          effort_limits=limits, metrics_from=run.metrics_from,
                          wall_time_s=run.wall_time_s, extra=extra)
    return run
